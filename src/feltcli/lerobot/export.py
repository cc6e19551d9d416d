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

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from feltcli.base.disk_space import check_free_space
from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.base.outputs import check_no_overlap, check_replaceable, replace_path
from feltcli.base.plurals import counted
from feltcli.base.stop_signals import StopRequest
from feltcli.base.write_lock import WriteLock
from feltcli.lerobot.export_assembly import assemble
from feltcli.lerobot.export_episodes import READ_WORKERS, SMALL_ROW_BYTES, WORK_DIR, EpisodeExporter
from feltcli.lerobot.export_plan import (
    ACTION_MODES,
    DEFAULT_BLOCK_ROWS,
    DEFAULT_STATE_KEYS,
    DEFAULT_TASK,
    DIMENSION_NAMES,
    ActionMode,
    Column,
    ExportConfig,
    ExportPlan,
    action_rows,
    default_state_keys,
    dimension_names,
    episode_tasks,
    fps_from_timestamps,
    plan_export,
)
from feltcli.lerobot.input_kind import require_kind
from feltcli.lerobot.layout import FELT_META_PATH, read_felt_meta, write_json_atomically
from feltcli.lerobot.video_encoding import check_frame_size
from feltcli.store.replay_buffer import ReplayBuffer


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
    store_fps: float | None = None  # the store's exact rate when it is not the integer fps written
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


# ---------------------------------------------------------------------- paths and refusals
def is_felt_dataset(path: Path) -> bool:
    """A LeRobot dataset felt wrote (``meta/feltcli.json``): what ``--overwrite`` may replace."""
    return path.is_dir() and not path.is_symlink() and read_felt_meta(path) is not None


def check_output(store: Path, out: Path, config: ExportConfig) -> None:
    """Refusals before anything is written: an output that equals, contains or lies inside the
    input; an existing output without ``--overwrite``, or one felt did not write. ``--resume`` of
    an unfinished ``--overwrite`` export (its ``OUT.partial``) replaces the output as that run would."""
    check_no_overlap(out, [store])
    replacing = config.overwrite or (config.resume and is_felt_dataset(partial_dir(out)))
    check_replaceable(out, allowed=replacing, is_ours=is_felt_dataset, kind="LeRobot dataset")


def partial_dir(out: Path) -> Path:
    return out.with_name(out.name + ".partial")


def check_export_space(out: Path, rb: ReplayBuffer, plan: ExportPlan, writer: EpisodeExporter) -> None:
    """Warn when the export may not fit on ``out``'s disk. The estimate: the exported keys' stored
    bytes for the episodes still to export, twice, since the episodes' own files stay until
    LeRobot's joined files are written beside them (the re-encoded video is usually smaller than the
    store's frames: a rough upper bound)."""
    keys = sorted({key for column in plan.columns for key in column.keys})
    todo = [i for i in range(rb.n_episodes) if not writer.finished(i)]
    frames = sum(int(rb.episode_lengths[i]) for i in todo)
    per_frame = rb.stored_bytes(keys) / max(rb.n_steps, 1)
    what = f"exporting {counted(len(todo), 'episode')} ({counted(frames, 'frame')})"
    check_free_space(out, int(2 * frames * per_frame), what=what)


# ---------------------------------------------------------------------- the command
def export_lerobot(
    store: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: ExportConfig = ExportConfig(),
    *,
    progress: ExportProgressCallback | None = None,
    stop: StopRequest | None = None,
) -> ExportReport:
    """Write the store as a LeRobot v3.0 dataset at ``out_dir`` (see the module docstring).

    ``stop``: once a stop is asked for (a signal), the episode being exported is finished, then
    :class:`~feltcli.base.stop_signals.Interrupted` is raised (before the assembly at the latest,
    which then runs to its end once started); ``resume`` continues from the finished episodes."""
    with WriteLock(out_dir, "felt export lerobot"):  # one writer per output, before anything is touched
        return _export(store, out_dir, config, progress, stop)


def _export(
    store: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    config: ExportConfig,
    progress: ExportProgressCallback | None,
    stop: StopRequest | None = None,
) -> ExportReport:
    config.validate()
    started = time.perf_counter()
    store_path, out = Path(store), Path(out_dir)
    require_kind(store_path, ("replay_buffer",), "a replay buffer")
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
        fps, measured = _resolve_fps(rb, config)
        store_fps = round(measured, 3) if measured is not None and abs(measured - fps) >= 0.01 else None
        tasks = episode_tasks(config, rb.episode_names)
        felt_meta = _felt_meta(rb, store_path, plan, config, fps, tasks) | {"store_fps": store_fps}
        recorded = read_felt_meta(out) if config.resume and is_felt_dataset(out) else None
        if (
            recorded is not None
            and recorded.get("complete")
            and all(recorded.get(k) == felt_meta[k] for k in ("source", "settings"))
        ):
            return ExportReport(
                store=str(store_path), output=str(out), episodes=rb.n_episodes, frames=rb.n_steps, fps=fps,
                features=plan.sources(), already_complete=True, store_fps=store_fps,
                seconds=time.perf_counter() - started,
            )  # fmt: skip
        check_output(store_path, out, config)
        work = partial_dir(out)
        resumed = _prepare_partial(work, felt_meta, config)
        writer = EpisodeExporter(rb, plan, fps, config, work / WORK_DIR)
        check_export_space(out, rb, plan, writer)
        total = rb.n_episodes

        def episode_done(done: int, frames: int) -> None:
            if progress:
                progress(ExportProgress("episodes", done, total, frames))
            if stop is not None:  # the episode is complete (its episode.json): resumable from here
                stop.check(resumable=True, step=done)

        done_before, frames_done = writer.export_all(tasks, episode_done)
        if stop is not None:
            stop.check(resumable=True, step=total)
    if progress:
        progress(ExportProgress("assemble", 0, 1))
    assembled = assemble(work, plan, fps, config, total, tasks, felt_meta)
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
        store_fps=store_fps,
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
        "episode_names": rb.episode_names,  # LeRobot's episodes have an index only: felt's readers show these
        "complete": False,
    }


def _resolve_fps(rb: ReplayBuffer, config: ExportConfig) -> tuple[int, float | None]:
    """The integer frame rate info.json declares (LeRobot v3.0's ``fps`` is an int), and the
    store's own, measured from its timestamps (None without them)."""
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
        return int(config.fps), measured
    if measured is None:
        raise ConfigError(
            "the store has no timestamps to take the frame rate from", path=rb.path, hint="pass --fps N"
        )
    return max(1, int(round(measured))), measured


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


__all__ = [  # with the settings and the mapping of export_plan, re-exported from here
    "ACTION_MODES",
    "DEFAULT_BLOCK_ROWS",
    "DEFAULT_STATE_KEYS",
    "DEFAULT_TASK",
    "DIMENSION_NAMES",
    "READ_WORKERS",
    "SMALL_ROW_BYTES",
    "WORK_DIR",
    "ActionMode",
    "Column",
    "ExportConfig",
    "ExportPlan",
    "ExportProgress",
    "ExportProgressCallback",
    "ExportReport",
    "action_rows",
    "check_export_space",
    "check_output",
    "default_state_keys",
    "dimension_names",
    "episode_tasks",
    "export_lerobot",
    "fps_from_timestamps",
    "is_felt_dataset",
    "partial_dir",
    "plan_export",
]
