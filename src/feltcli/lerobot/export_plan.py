"""What a ``felt export lerobot`` run will write: its settings (:class:`ExportConfig`) and the LeRobot
features of a store's keys (:func:`plan_export`, the mapping in :mod:`feltcli.lerobot.export`), with
the pure pieces the episodes need: the frame rate of the store's timestamps, actions from states, and
each episode's task.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from feltcli.base.errors import ConfigError, InputError
from feltcli.lerobot.layout import DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_VIDEO_FILE_SIZE_IN_MB
from feltcli.lerobot.names import IMAGE_NAMES, lerobot_name, tactile_names
from feltcli.lerobot.video_encoding import DEFAULT_CRF, DEFAULT_GOP, DEFAULT_VCODEC, check_vcodec
from feltcli.store.layout import is_image_array

ActionMode = Literal["next-state", "state", "none"]
ACTION_MODES: tuple[str, ...] = ("next-state", "state", "none")
DEFAULT_STATE_KEYS: tuple[str, ...] = ("eef_pos", "eef_rot_axis_angle", "gripper_width")
"""Per robot ``robot<R>_<suffix>``, in this order: UMI's proprioception (position, axis-angle, gripper)."""
DIMENSION_NAMES: dict[str, tuple[str, ...]] = {
    "eef_pos": ("x", "y", "z"),
    "eef_rot_axis_angle": ("rx", "ry", "rz"),
}
DEFAULT_TASK = "demonstration"
DEFAULT_BLOCK_ROWS = 32


@dataclass(frozen=True)
class ExportConfig:
    """Settings of one ``felt export lerobot`` run (recorded in ``meta/feltcli.json``)."""

    fps: int | None = None  # None: from the store's timestamps
    task: str | None = None  # one task for every episode (default "demonstration")
    task_file: Path | None = None  # one task per line (episode order), or JSON {episode name: task}
    action: ActionMode = "next-state"
    state_keys: tuple[str, ...] | None = None  # None: robot<R>_eef_pos, _eef_rot_axis_angle, _gripper_width
    vcodec: str = DEFAULT_VCODEC
    crf: int = DEFAULT_CRF
    gop: int = DEFAULT_GOP
    robot_type: str | None = None
    resume: bool = False
    overwrite: bool = False
    data_file_size_mb: int = DEFAULT_DATA_FILE_SIZE_IN_MB
    video_file_size_mb: int = DEFAULT_VIDEO_FILE_SIZE_IN_MB
    block_rows: int = DEFAULT_BLOCK_ROWS

    def validate(self) -> None:
        if self.action not in ACTION_MODES:
            raise ConfigError(
                f"unknown --action {self.action!r}", hint=f"choose one of {', '.join(ACTION_MODES)}"
            )
        if self.fps is not None and self.fps < 1:
            raise ConfigError(f"--fps must be a positive integer (got {self.fps})")
        if self.task is not None and self.task_file is not None:
            raise ConfigError("--task and --task-file exclude each other")
        if self.resume and self.overwrite:
            raise ConfigError("--resume and --overwrite exclude each other")
        if not 0 <= self.crf <= 63 or self.gop < 1 or self.block_rows < 1:
            raise ConfigError("--crf must be 0..63, --gop and the block size at least 1")
        check_vcodec(self.vcodec)


@dataclass(frozen=True)
class Column:
    """One LeRobot feature and where its rows come from."""

    name: str
    feature: dict[str, Any]
    keys: tuple[str, ...]  # store keys concatenated along the last axis (one key but for state/action)
    kind: Literal["video", "data", "action"]


@dataclass(frozen=True)
class ExportPlan:
    columns: tuple[Column, ...]
    state_keys: tuple[str, ...]

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        return {c.name: c.feature for c in self.columns}

    def sources(self) -> dict[str, str]:
        out = {}
        for c in self.columns:
            if c.kind == "action":
                out[c.name] = f"{c.feature['felt_action']} of observation.state"
            else:
                out[c.name] = " + ".join(c.keys)
        return out


def dimension_names(key: str, width: int) -> list[str]:
    """Per-dimension names of a robot vector key (``robot0_eef_pos`` → ``robot0_eef_pos_x`` …)."""
    if width == 1:
        return [key]
    suffix = key.split("_", 1)[1] if key.startswith("robot") and "_" in key else key
    names = DIMENSION_NAMES.get(suffix)
    if names is not None and len(names) == width:
        return [f"{key}_{n}" for n in names]
    return [f"{key}_{i}" for i in range(width)]


def default_state_keys(keys: Sequence[str]) -> tuple[str, ...]:
    robots = sorted({m.group(1) for k in keys if (m := re.match(r"^(robot\d+)_", k))})
    return tuple(f"{r}_{s}" for r in robots for s in DEFAULT_STATE_KEYS if f"{r}_{s}" in keys)


def plan_export(shapes: Mapping[str, tuple[tuple[int, ...], np.dtype]], config: ExportConfig) -> ExportPlan:
    """The LeRobot features of a store with these keys (``{key: (row shape, dtype)}``)."""
    keys = list(shapes)
    state_keys = tuple(config.state_keys) if config.state_keys is not None else default_state_keys(keys)
    for key in state_keys:
        if key not in shapes:
            raise ConfigError(
                f"--state-keys names {key!r}, which the store does not have", hint=f"keys: {', '.join(keys)}"
            )
        shape, dtype = shapes[key]
        if len(shape) != 1 or not np.issubdtype(dtype, np.number):
            raise ConfigError(f"state key {key!r} holds {dtype} rows of shape {shape}, not numeric vectors")
    columns: list[Column] = []
    for key in keys:
        shape, dtype = shapes[key]
        if key == "timestamp" or key in state_keys:
            continue
        name = lerobot_name(key)
        if is_image_array(shape, dtype):
            feature = {"dtype": "video", "shape": list(shape), "names": list(IMAGE_NAMES)}
            columns.append(Column(name, feature, (key,), "video"))
            continue
        if not np.issubdtype(dtype, np.number) and dtype != np.bool_:
            continue  # strings and objects have no LeRobot counterpart
        store_dtype = "float32" if dtype == np.float64 else str(np.dtype(dtype))
        if name.startswith("observation.tactile."):
            names: Any = tactile_names(shape)
        elif len(shape) == 1:
            names = dimension_names(key, shape[0])
        elif not shape:
            names = None
        else:
            names = [f"axis_{i}" for i in range(len(shape))]
        feature = {"dtype": store_dtype, "shape": list(shape) or [1], "names": names}
        columns.append(Column(name, feature, (key,), "data"))
    if state_keys:
        names = [n for k in state_keys for n in dimension_names(k, shapes[k][0][0])]
        state = {"dtype": "float32", "shape": [len(names)], "names": names}
        columns.append(Column("observation.state", state, state_keys, "data"))
        if config.action != "none":
            action = {
                "dtype": "float32",
                "shape": [len(names)],
                "names": list(names),
                "felt_action": config.action,
            }
            columns.append(Column("action", action, state_keys, "action"))
    names_seen: set[str] = set()
    for c in columns:
        if c.name in names_seen:
            raise ConfigError(f"two store keys map to the LeRobot feature {c.name!r}")
        names_seen.add(c.name)
    return ExportPlan(tuple(columns), state_keys)


def fps_from_timestamps(times: np.ndarray, episode_ends: np.ndarray) -> float | None:
    """The median frame rate within episodes (None when there are no two frames in one episode)."""
    starts = np.concatenate([[0], episode_ends[:-1]])
    steps = [np.diff(times[s:e]) for s, e in zip(starts, episode_ends, strict=True) if e - s > 1]
    steps = np.concatenate(steps) if steps else np.empty(0)
    steps = steps[steps > 0]
    return None if not len(steps) else float(1.0 / np.median(steps))


def action_rows(state: np.ndarray, mode: str) -> np.ndarray:
    """One episode's actions from its states: the next state (the last repeats), or the state."""
    if mode == "state" or len(state) == 0:
        return state.copy()
    return np.concatenate([state[1:], state[-1:]])


def episode_tasks(config: ExportConfig, names: Sequence[str]) -> list[str]:
    """The task of every episode: ``--task``, or ``--task-file``, else "demonstration"."""
    if config.task_file is None:
        return [config.task or DEFAULT_TASK] * len(names)
    path = Path(config.task_file)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read the task file ({exc})", path=path) from exc
    if text.lstrip().startswith("{"):
        try:
            mapping = json.loads(text)
        except ValueError as exc:
            raise InputError(f"not valid JSON ({exc})", path=path) from exc
        missing = [n for n in names if n not in mapping]
        if missing:
            raise InputError(f"has no task for episode(s) {', '.join(missing[:5])}", path=path)
        tasks = [str(mapping[n]) for n in names]
    else:
        tasks = [line.strip() for line in text.splitlines() if line.strip()]
        if len(tasks) != len(names):
            raise InputError(
                f"has {len(tasks)} task lines for {len(names)} episodes",
                path=path,
                hint="one line per episode, in store order, or a JSON object {episode name: task}",
            )
    if any(not t for t in tasks):
        raise InputError("has an empty task", path=path)
    return tasks


__all__ = [
    "ACTION_MODES",
    "DEFAULT_BLOCK_ROWS",
    "DEFAULT_STATE_KEYS",
    "DEFAULT_TASK",
    "DIMENSION_NAMES",
    "ActionMode",
    "Column",
    "ExportConfig",
    "ExportPlan",
    "action_rows",
    "default_state_keys",
    "dimension_names",
    "episode_tasks",
    "fps_from_timestamps",
    "plan_export",
]
