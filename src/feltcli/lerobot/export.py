"""`felt export lerobot`: a replay-buffer store → a LeRobot v3.0 dataset (docs/lerobot.md).

Mapping (:func:`plan_export`)::

    camera<N>_rgb                (H, W, 3) uint8  → observation.images.camera<N>   video (mp4)
    camera<N>_tactile            (12, 64) float32 → observation.tactile.camera<N>  float32 [12, 64]
    camera<N>_tactile_latent     (2, 12, 32, C)   → observation.tactile.camera<N>_latent (dtype kept)
    camera<N>_tactile_<suffix>   any              → observation.tactile.camera<N>_<suffix>
    robot0_eef_pos, robot0_eef_rot_axis_angle, robot0_gripper_width
                                                  → observation.state float32 [7], one name per dimension
    --action next-state (default)                 → action[t] = observation.state[t + 1] (the episode's
                                                    last frame repeats its own state); state: = state[t];
                                                    none: no action feature
    any other numeric key                         → a feature of the same name (no observation. prefix:
                                                    LeRobot policies do not take it as an input)
    timestamp                                     → not a feature: LeRobot's timestamp is frame_index / fps

How it runs: episode by episode, in blocks of rows (memory bounded by a block and one episode's
low-dimensional keys). Each episode is written to ``OUT.partial/.feltcli-export/episode-<i>/``
(one mp4 per camera, a parquet file of its rows, its statistics) and marked complete by its
``episode.json``, written last; ``--resume`` continues after the last complete episode. When every
episode is done the dataset is assembled beside the target (episode videos joined by remuxing into
LeRobot's concatenated files, parquet row groups copied into the data files, rolled over at
LeRobot's file sizes; ``meta/``), and ``OUT.partial`` is renamed to ``OUT``: the target only ever
holds a complete dataset.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.base.outputs import check_no_overlap, check_replaceable, replace_path
from feltcli.base.prefetch import Prefetch
from feltcli.lerobot.arrow import data_schema, to_arrow
from feltcli.lerobot.layout import (
    DEFAULT_DATA_FILE_SIZE_IN_MB,
    DEFAULT_FEATURES,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    EPISODES_PATH,
    FELT_META_PATH,
    INFO_PATH,
    STATS_PATH,
    TASKS_PATH,
    new_info,
    next_chunk_file,
    read_felt_meta,
    write_json_atomically,
    write_tasks,
)
from feltcli.lerobot.names import IMAGE_NAMES, lerobot_name, tactile_names
from feltcli.lerobot.parquet_files import ParquetFileWriter, write_parquet
from feltcli.lerobot.stats import (
    FeatureStats,
    PixelStats,
    aggregate_stats,
    feature_stats,
    from_json,
    sample_indices,
    to_json,
)
from feltcli.lerobot.video_encoding import (
    DEFAULT_CRF,
    DEFAULT_GOP,
    DEFAULT_VCODEC,
    VideoEncoder,
    check_frame_size,
    check_vcodec,
    join_videos,
    video_info,
)
from feltcli.store.replay_buffer import ReplayBuffer, is_image_array

ActionMode = Literal["next-state", "state", "none"]
ACTION_MODES: tuple[str, ...] = ("next-state", "state", "none")
DEFAULT_STATE_KEYS: tuple[str, ...] = ("eef_pos", "eef_rot_axis_angle", "gripper_width")
"""Per robot ``robot<R>_<suffix>``, in this order: UMI's proprioception (position, axis-angle, gripper)."""
DIMENSION_NAMES: dict[str, tuple[str, ...]] = {
    "eef_pos": ("x", "y", "z"),
    "eef_rot_axis_angle": ("rx", "ry", "rz"),
}
DEFAULT_TASK = "demonstration"
WORK_DIR = ".feltcli-export"
SMALL_ROW_BYTES = 16 << 10
"""Keys with rows up to this size are read a whole episode at a time (state, action, tactile images)."""
DEFAULT_BLOCK_ROWS = 32
READ_WORKERS = 2
"""Threads decoding the store's blocks (JPEG-XL) ahead of the encoder."""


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
class ExportProgress:
    phase: Literal["episodes", "assemble"]
    done: int  # episodes (frames for the bar are in ``frames``)
    total: int
    frames: int = 0


@dataclass
class ExportReport:
    store: str
    output: str
    episodes: int
    frames: int
    fps: int
    features: dict[str, str]  # LeRobot feature ← store key (or how it was made)
    resumed_episodes: int = 0
    already_complete: bool = False  # --resume found the finished dataset: nothing was done
    seconds: float = 0.0
    frames_per_s: float = 0.0  # frames exported by this run / wall time
    encode_seconds: float = 0.0
    video_bytes: int = 0
    data_files: int = 0
    video_files: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


ExportProgressCallback = Callable[[ExportProgress], None]


# ---------------------------------------------------------------------- the mapping (pure)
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


# ---------------------------------------------------------------------- paths and refusals
def is_felt_dataset(path: Path) -> bool:
    """A LeRobot dataset felt wrote (``meta/feltcli.json``): what ``--overwrite`` may replace."""
    return path.is_dir() and not path.is_symlink() and read_felt_meta(path) is not None


def check_output(store: Path, out: Path, config: ExportConfig) -> None:
    """Refusals before anything is written: an output that equals, contains or lies inside the
    input; an existing output without ``--overwrite``, or one felt did not write."""
    check_no_overlap(out, [store])
    check_replaceable(out, allowed=config.overwrite, is_ours=is_felt_dataset, kind="LeRobot dataset")


def partial_dir(out: Path) -> Path:
    return out.with_name(out.name + ".partial")


# ---------------------------------------------------------------------- the command
def export_lerobot(
    store: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: ExportConfig = ExportConfig(),
    *,
    progress: ExportProgressCallback | None = None,
) -> ExportReport:
    """Write the store as a LeRobot v3.0 dataset at ``out_dir`` (see the module docstring)."""
    config.validate()
    started = time.perf_counter()
    store_path, out = Path(store), Path(out_dir)
    check_no_overlap(out, [store_path])
    with ReplayBuffer.open(store_path, "r") as rb:
        if rb.n_episodes == 0:
            raise InputError("the store has no episodes to export", path=store_path)
        keys = rb.keys()
        plan = plan_export({k: (rb.row_shape(k), rb.dtype(k)) for k in keys}, config)
        for column in plan.columns:
            if column.kind == "video":
                height, width = column.feature["shape"][:2]
                check_frame_size(config.vcodec, int(width), int(height))
        fps = _resolve_fps(rb, config)
        tasks = episode_tasks(config, rb.episode_names)
        felt_meta = _felt_meta(rb, store_path, plan, config, fps, tasks)
        recorded = read_felt_meta(out) if config.resume and is_felt_dataset(out) else None
        if (
            recorded is not None
            and recorded.get("complete")
            and all(recorded.get(k) == felt_meta[k] for k in ("source", "settings"))
        ):
            return ExportReport(
                store=str(store_path), output=str(out), episodes=rb.n_episodes, frames=rb.n_steps, fps=fps,
                features=plan.sources(), already_complete=True,
                seconds=time.perf_counter() - started,
            )  # fmt: skip
        check_output(store_path, out, config)
        work = partial_dir(out)
        resumed = _prepare_partial(work, felt_meta, config)
        writer = _EpisodeExporter(rb, plan, fps, config, work / WORK_DIR)
        total = rb.n_episodes
        done_before, frames_done = writer.export_all(tasks, progress)
    if progress:
        progress(ExportProgress("assemble", 0, 1))
    assembled = _assemble(work, plan, fps, config, total, tasks, felt_meta)
    replace_path(work, out, is_felt_dataset)
    if progress:
        progress(ExportProgress("assemble", 1, 1))
    seconds = time.perf_counter() - started
    return ExportReport(
        store=str(store_path),
        output=str(out),
        episodes=total,
        frames=assembled["frames"],
        fps=fps,
        features=plan.sources(),
        resumed_episodes=done_before if resumed else 0,
        seconds=seconds,
        frames_per_s=frames_done / seconds if seconds > 0 else 0.0,
        encode_seconds=writer.encode_seconds,
        video_bytes=assembled["video_bytes"],
        data_files=assembled["data_files"],
        video_files=assembled["video_files"],
    )


def _felt_meta(
    rb: ReplayBuffer, store_path: Path, plan: ExportPlan, config: ExportConfig, fps: int, tasks: list[str]
) -> dict[str, Any]:
    """felt's record of the export (``meta/feltcli.json``): its source and the settings that decide
    its bytes (a resumed export must have the same), ``complete`` once it is assembled."""
    from feltcli.base.version import __version__

    settings = {
        "fps": fps,
        "action": config.action,
        "state_keys": list(plan.state_keys),
        "vcodec": config.vcodec,
        "crf": config.crf,
        "gop": config.gop,
        "tasks": tasks,
        "robot_type": config.robot_type,
        "data_file_size_mb": config.data_file_size_mb,
        "video_file_size_mb": config.video_file_size_mb,
    }
    return {
        "feltcli_version": __version__,
        "kind": "export",
        "source": {
            "store": str(store_path.resolve()),
            "n_steps": rb.n_steps,
            "n_episodes": rb.n_episodes,
        },
        "settings": settings,
        "features": plan.sources(),
        "complete": False,
    }


def _resolve_fps(rb: ReplayBuffer, config: ExportConfig) -> int:
    measured = None
    if "timestamp" in rb.keys():
        measured = fps_from_timestamps(rb.read("timestamp").astype(np.float64), rb.episode_ends)
    if config.fps is not None:
        if measured is not None and abs(measured - config.fps) > 0.05 * config.fps:
            raise ConfigError(
                f"--fps {config.fps} but the store's timestamps say {measured:.2f} frames/s; felt export "
                "does not resample (every row becomes one frame)",
                path=rb.path,
                hint=f"drop --fps (it defaults to {round(measured)}) or resample the store first",
            )
        return int(config.fps)
    if measured is None:
        raise ConfigError(
            "the store has no timestamps to take the frame rate from", path=rb.path, hint="pass --fps N"
        )
    return max(1, int(round(measured)))


def _prepare_partial(work: Path, felt_meta: dict[str, Any], config: ExportConfig) -> bool:
    """Start ``OUT.partial`` (or continue it with ``--resume``); returns whether it was continued."""
    if work.exists() or work.is_symlink():
        if not is_felt_dataset(work):
            raise StoreError(
                "is in the way of the new dataset and was not made by felt",
                path=work,
                hint="move it away; felt builds the dataset here before moving it into place",
            )
        recorded = read_felt_meta(work) or {}
        same = (
            recorded.get("source") == felt_meta["source"]
            and recorded.get("settings") == felt_meta["settings"]
        )
        if config.resume and same:
            return True
        if config.resume:
            raise StoreError(
                "an unfinished export with other settings or another source is here",
                path=work,
                hint="re-run with the same settings, or without --resume to start again",
            )
        shutil.rmtree(work)
    elif config.resume:
        pass  # nothing to continue: start
    work.mkdir(parents=True)
    write_json_atomically(work / FELT_META_PATH, felt_meta)
    return False


# ---------------------------------------------------------------------- one episode
class _EpisodeExporter:
    """Writes one episode's videos, rows and statistics into its own folder of the work area."""

    def __init__(self, rb: ReplayBuffer, plan: ExportPlan, fps: int, config: ExportConfig, work: Path):
        self.rb, self.plan, self.fps, self.config, self.work = rb, plan, fps, config, work
        self.encode_seconds = 0.0
        self._schema = data_schema(
            {c.name: c.feature for c in plan.columns if c.kind != "video"} | _default_features()
        )
        shapes = {k: (rb.row_shape(k), rb.dtype(k)) for k in rb.keys()}  # zarr metadata: read once
        self._needed = sorted({k for c in plan.columns for k in c.keys})
        row_bytes = {
            k: int(np.prod(shapes[k][0], dtype=np.int64)) * shapes[k][1].itemsize for k in self._needed
        }
        self._small = {k for k in self._needed if row_bytes[k] <= SMALL_ROW_BYTES}

    def folder(self, index: int) -> Path:
        return self.work / f"episode-{index:06d}"

    def finished(self, index: int) -> bool:
        """Whether the episode is exported; a folder a killed run left half written is removed."""
        done = (self.folder(index) / "episode.json").is_file()
        if not done and self.folder(index).exists():
            shutil.rmtree(self.folder(index))
        return done

    def export_all(self, tasks: list[str], progress: ExportProgressCallback | None) -> tuple[int, int]:
        """Every episode not exported yet, in order; returns (episodes done before, frames done now)."""
        rb = self.rb
        names, total = rb.episode_names, rb.n_episodes
        frames_done = 0
        done_before = 0
        for index in range(total):
            if self.finished(index):
                done_before += 1
                continue
            self.export_episode(index, tasks[index], names[index])
            frames_done += int(rb.episode_lengths[index])
            if progress:
                progress(ExportProgress("episodes", index + 1, total, frames_done))
        return done_before, frames_done

    def export_episode(self, index: int, task: str, name: str) -> None:
        rb = self.rb
        sl = rb.episode_slice(index)
        folder = self.folder(index)
        folder.mkdir(parents=True)
        whole = {k: rb.read(k, sl.start, sl.stop) for k in self._small}
        episode = _EpisodeFiles(self, index, sl, folder, whole)
        starts = list(range(sl.start, sl.stop, self.config.block_rows))
        blocks = _prefetched(partial(self._read_block, sl.stop), starts)
        try:
            for lo, values in zip(starts, blocks, strict=True):
                episode.write_block(lo, values)
        finally:
            blocks.close()
            episode.close()
            self.encode_seconds += episode.encode_seconds
        record = episode.record(task, name)
        write_json_atomically(folder / "episode.json", record, indent=None)  # last: the episode is done

    def _read_block(self, stop: int, lo: int) -> dict[str, np.ndarray]:
        """Rows ``lo`` to the block's end of the keys too big to read a whole episode at once."""
        hi = min(lo + self.config.block_rows, stop)
        return {k: self.rb.read(k, lo, hi) for k in self._needed if k not in self._small}

    def _features(self) -> dict[str, dict[str, Any]]:
        return {c.name: c.feature for c in self.plan.columns} | _default_features()


_DEFAULT = ("timestamp", "frame_index", "episode_index", "index", "task_index")


class _EpisodeFiles:
    """One episode's files in the work area as its blocks arrive: an mp4 per camera, a parquet file
    of its rows, and the statistics of both (pixels on LeRobot's sampled frames)."""

    def __init__(
        self,
        exporter: _EpisodeExporter,
        index: int,
        sl: slice,
        folder: Path,
        whole: dict[str, np.ndarray],
    ):
        plan = exporter.plan
        self.plan, self.fps, self.config = plan, exporter.fps, exporter.config
        self.index, self.sl, self.folder, self.whole = index, sl, folder, whole
        n = sl.stop - sl.start
        self.state = None
        if plan.state_keys:
            self.state = np.concatenate(
                [whole[k].astype(np.float32).reshape(n, -1) for k in plan.state_keys], axis=1
            )
        self.samples = np.bincount(sample_indices(n), minlength=n)
        self.encoders: dict[str, VideoEncoder] = {}
        self.pixels = {c.name: PixelStats() for c in plan.columns if c.kind == "video"}
        names = [*(c.name for c in plan.columns if c.kind != "video"), *_DEFAULT]
        self.stats = {name: FeatureStats() for name in names if name != "task_index"}
        self.schema = exporter._schema
        self.features = exporter._features()
        self.encode_seconds = 0.0
        self.parquet = ParquetFileWriter(folder / "data.parquet", self.schema)

    def write_block(self, lo: int, values: dict[str, np.ndarray]) -> None:
        sl, fps, index = self.sl, self.fps, self.index
        hi = min(lo + self.config.block_rows, sl.stop)
        rel = slice(lo - sl.start, hi - sl.start)
        rows = {k: v[rel] for k, v in self.whole.items()} | values
        columns: dict[str, np.ndarray] = {}
        for c in self.plan.columns:
            if c.kind == "video":
                self._encode(c, rows[c.keys[0]], rel)
            elif c.kind == "action":
                assert self.state is not None
                columns[c.name] = action_rows(self.state, c.feature["felt_action"])[rel]
            elif c.name == "observation.state":
                assert self.state is not None
                columns[c.name] = self.state[rel]
            else:
                columns[c.name] = rows[c.keys[0]]
        frame_index = np.arange(lo - sl.start, hi - sl.start, dtype=np.int64)
        columns["timestamp"] = (frame_index / fps).astype(np.float32)
        columns["frame_index"] = frame_index
        columns["episode_index"] = np.full(hi - lo, index, dtype=np.int64)
        columns["index"] = np.arange(lo, hi, dtype=np.int64)
        columns["task_index"] = np.zeros(hi - lo, dtype=np.int64)  # set at assembly
        features = self.features
        arrays = [to_arrow(np.asarray(columns[f.name]), features[f.name]) for f in self.schema]
        self.parquet.write(pa.Table.from_arrays(arrays, schema=self.schema))
        for key, values_ in columns.items():
            if key not in ("timestamp", "task_index"):  # task_index: known at assembly
                self.stats[key].add(np.asarray(values_, dtype=np.dtype(features[key]["dtype"])))
        # LeRobot holds frame times as Python floats until the parquet file: float64 statistics
        self.stats["timestamp"].add(frame_index / fps)

    def _encode(self, column: Column, frames: np.ndarray, rel: slice) -> None:
        encoder = self.encoders.get(column.name)
        if encoder is None:
            encoder = self.encoders[column.name] = VideoEncoder(
                self.folder / f"{column.name}.mp4",
                fps=self.fps,
                width=frames.shape[2],
                height=frames.shape[1],
                vcodec=self.config.vcodec,
                crf=self.config.crf,
                gop=self.config.gop,
            )
        t0 = time.perf_counter()
        encoder.encode(frames)
        self.encode_seconds += time.perf_counter() - t0
        samples = self.samples[rel]
        for j in np.flatnonzero(samples):
            self.pixels[column.name].add(frames[j], times=int(samples[j]))

    def close(self) -> None:
        self.parquet.close()
        for encoder in self.encoders.values():
            encoder.close()

    def record(self, task: str, name: str) -> dict[str, Any]:
        """``episode.json``: what assembly needs of the episode, its statistics included."""
        episode_stats = {k: s.result() for k, s in self.stats.items()}
        episode_stats |= {k: p.result() for k, p in self.pixels.items()}
        return {
            "index": self.index,
            "name": name,
            "length": self.sl.stop - self.sl.start,
            "task": task,
            "stats": to_json(episode_stats),
            "video_frames": {k: e.frames for k, e in self.encoders.items()},
        }


def _prefetched(
    read: Callable[[int], dict[str, np.ndarray]], starts: list[int], workers: int = READ_WORKERS
) -> Iterator[dict[str, np.ndarray]]:
    """``read(lo)`` for every start, in order, decoded ahead in ``workers`` threads (at most
    ``2 × workers`` blocks in flight: memory stays bounded by a few blocks)."""
    return iter(Prefetch(read, starts, workers=workers, depth=2 * workers, name="felt-export-read"))


def _default_features() -> dict[str, dict[str, Any]]:
    return {k: dict(v) for k, v in DEFAULT_FEATURES.items()}


# ---------------------------------------------------------------------- assembly
def _assemble(
    work: Path,
    plan: ExportPlan,
    fps: int,
    config: ExportConfig,
    n_episodes: int,
    tasks: list[str],
    felt_meta: dict[str, Any],
) -> dict[str, int]:
    """Join the episodes' files into LeRobot's layout inside ``work`` (``OUT.partial``)."""
    parts = work / WORK_DIR
    records = [
        json.loads((parts / f"episode-{i:06d}" / "episode.json").read_text()) for i in range(n_episodes)
    ]
    task_list = list(dict.fromkeys(tasks))
    task_index = {t: i for i, t in enumerate(task_list)}
    features = {c.name: {k: v for k, v in c.feature.items() if k != "felt_action"} for c in plan.columns}
    info = new_info(fps, features, robot_type=config.robot_type)
    episodes_rows, data_files = _write_data_files(work, records, info, task_index, config)
    video_bytes, video_files = 0, 0
    for column in [c for c in plan.columns if c.kind == "video"]:
        size, files = _join_camera_videos(work, column.name, records, info, fps, config, episodes_rows)
        video_bytes, video_files = video_bytes + size, video_files + files
    index_at = sum(int(r["length"]) for r in records)
    _write_meta(work, records, episodes_rows, task_list)
    info |= {
        "total_episodes": n_episodes,
        "total_frames": index_at,
        "total_tasks": len(task_list),
        "splits": {"train": f"0:{n_episodes}"},
    }
    write_json_atomically(work / INFO_PATH, info)
    write_json_atomically(work / FELT_META_PATH, felt_meta | {"complete": True})
    shutil.rmtree(parts)
    return {
        "frames": index_at,
        "video_bytes": video_bytes,
        "data_files": data_files,
        "video_files": video_files,
    }


def _write_data_files(
    work: Path,
    records: list[dict[str, Any]],
    info: dict[str, Any],
    task_index: dict[str, int],
    config: ExportConfig,
) -> tuple[list[dict[str, Any]], int]:
    """The data files: episodes' row groups copied in order (their ``task_index`` set), a new file
    when the size limit is reached. Returns the episodes table's rows so far and the file count."""
    parts = work / WORK_DIR
    schema = data_schema(info["features"])
    limit_data = config.data_file_size_mb * (1 << 20)
    chunks_size = int(info["chunks_size"])
    episodes_rows: list[dict[str, Any]] = []
    data_at, data_bytes, writer, data_files = (0, 0), 0, None, 0
    index_at = 0
    try:
        for record in records:
            folder = parts / f"episode-{record['index']:06d}"
            size = (folder / "data.parquet").stat().st_size
            if writer is not None and data_bytes + size >= limit_data:
                writer.close()
                writer, data_bytes = None, 0
                data_at = next_chunk_file(*data_at, chunks_size)
            if writer is None:
                path = work / info["data_path"].format(chunk_index=data_at[0], file_index=data_at[1])
                writer = ParquetFileWriter(path, schema)
                data_files += 1
            source = pq.ParquetFile(folder / "data.parquet")
            for g in range(source.num_row_groups):
                table = source.read_row_group(g)
                column = table.schema.get_field_index("task_index")
                table = table.set_column(
                    column,
                    "task_index",
                    pa.array(np.full(table.num_rows, task_index[record["task"]], dtype=np.int64)),
                )
                writer.write(table)
            data_bytes += size
            length = int(record["length"])
            episodes_rows.append(
                {
                    "episode_index": int(record["index"]),
                    "tasks": [record["task"]],
                    "length": length,
                    "data/chunk_index": data_at[0],
                    "data/file_index": data_at[1],
                    "dataset_from_index": index_at,
                    "dataset_to_index": index_at + length,
                }
            )
            index_at += length
    finally:
        if writer is not None:
            writer.close()
    return episodes_rows, data_files


def _join_camera_videos(
    work: Path,
    name: str,
    records: list[dict[str, Any]],
    info: dict[str, Any],
    fps: int,
    config: ExportConfig,
    episodes_rows: list[dict[str, Any]],
) -> tuple[int, int]:
    """One camera's episode videos joined into files rolled over at the size limit; each episode's
    row gets where its frames are, the feature its video ``info``. Returns (bytes, files) written."""
    parts = work / WORK_DIR
    limit_video = config.video_file_size_mb * (1 << 20)
    chunks_size = int(info["chunks_size"])
    groups: list[list[int]] = [[]]
    size = 0
    for record in records:
        part = parts / f"episode-{record['index']:06d}" / f"{name}.mp4"
        part_size = part.stat().st_size
        if groups[-1] and size + part_size >= limit_video:
            groups.append([])
            size = 0
        groups[-1].append(int(record["index"]))
        size += part_size
    video_bytes, video_files = 0, 0
    at = (0, 0)
    for k, group in enumerate(groups):
        if k:
            at = next_chunk_file(*at, chunks_size)
        path = work / info["video_path"].format(video_key=name, chunk_index=at[0], file_index=at[1])
        spans = join_videos([parts / f"episode-{i:06d}" / f"{name}.mp4" for i in group], path, fps)
        video_bytes += path.stat().st_size
        video_files += 1
        for i, (t0, t1) in zip(group, spans, strict=True):
            episodes_rows[i] |= {
                f"videos/{name}/chunk_index": at[0],
                f"videos/{name}/file_index": at[1],
                f"videos/{name}/from_timestamp": t0,
                f"videos/{name}/to_timestamp": t1,
            }
    info["features"][name]["info"] = video_info(
        work / info["video_path"].format(video_key=name, chunk_index=0, file_index=0)
    )
    return video_bytes, video_files


def _write_meta(
    work: Path,
    records: list[dict[str, Any]],
    episodes_rows: list[dict[str, Any]],
    task_list: list[str],
) -> None:
    """The episodes table (with each episode's statistics), the tasks table and ``meta/stats.json``."""
    task_index = {t: i for i, t in enumerate(task_list)}
    episode_stats = [from_json(r["stats"]) for r in records]
    for record, stats in zip(records, episode_stats, strict=True):
        stats["task_index"] = feature_stats(
            np.full(int(record["length"]), task_index[record["task"]], np.int64)
        )
    for row, stats in zip(episodes_rows, episode_stats, strict=True):
        for feature, values in stats.items():
            for name, value in values.items():
                row[f"stats/{feature}/{name}"] = np.asarray(value).tolist()
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
    write_parquet(
        work / EPISODES_PATH.format(chunk_index=0, file_index=0), pa.Table.from_pylist(episodes_rows)
    )
    write_tasks(work / TASKS_PATH, task_list)
    write_json_atomically(work / STATS_PATH, to_json(aggregate_stats(episode_stats)))


__all__ = [
    "ACTION_MODES",
    "ExportConfig",
    "ExportPlan",
    "ExportProgress",
    "ExportReport",
    "action_rows",
    "dimension_names",
    "export_lerobot",
    "fps_from_timestamps",
    "plan_export",
]
