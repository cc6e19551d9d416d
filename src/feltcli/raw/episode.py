"""Readers for the raw demonstration layout (``/work/shared/raw-format.md``, ``docs/raw-format.md``).

One folder per episode::

    <episode>/rgb.mp4 [rgb_timestamps.npy] tactile.json|tactile.npz robot.csv|robot.npz [meta.json] [mask]

Every reader checks what it reads and raises :class:`~feltcli.base.errors.InputError` naming the file and
the problem (bad JSON, a missing column, a pad that is not 12×32, NaN values …), so `felt sync` can
reject that one episode with a reason and carry on with the others.
"""

from __future__ import annotations

import csv
import json
import math
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from feltcli.base.contained_paths import contained
from feltcli.base.defaults import PAD_SHAPE
from feltcli.base.errors import InputError
from feltcli.base.settings import reject_unknown
from feltcli.base.times import read_time, read_times

TACTILE_JSON_TOPICS = {"left": "topic:/tactile_input_left", "right": "topic:/tactile_input_right"}
ROBOT_CSV_COLUMNS = ("timestamp", "x", "y", "z", "rx", "ry", "rz", "gripper_width")
META_KEYS = {
    "video_start_time",
    "rgb_latency_s",
    "tactile_latency_s",
    "robot_latency_s",
    "mask",
    "clock",
    "camera_clock_offset_s",
    "qr_latency_s",
}
META_CLOCKS = ("timestamps", "meta", "timecode", "qr")
"""The frame clocks a ``meta.json`` may force for its episode (``felt sync --clock`` for all)."""


@dataclass(frozen=True)
class PadStream:
    """One tactile pad: received times (s) and 12×32 frames."""

    times: np.ndarray  # (T,) float64
    values: np.ndarray  # (T, 12, 32) float32


@dataclass(frozen=True)
class TactileStreams:
    left: PadStream
    right: PadStream


@dataclass(frozen=True)
class RobotLog:
    """End-effector pose and gripper width at received times."""

    times: np.ndarray  # (R,) float64
    eef_pos: np.ndarray  # (R, 3) float64, m
    eef_rot_axis_angle: np.ndarray  # (R, 3) float64, rotation vector (rad)
    gripper_width: np.ndarray  # (R,) float64, m


@dataclass(frozen=True)
class EpisodeMeta:
    """Per-episode overrides from ``meta.json`` (``None`` where the file does not set a key)."""

    video_start_time: float | None = None
    rgb_latency_s: float | None = None
    tactile_latency_s: float | None = None
    robot_latency_s: float | None = None
    mask: str | None = None
    clock: str | None = None  # force this frame clock for the episode (one of META_CLOCKS)
    camera_clock_offset_s: float | None = None  # seconds added to the camera clock to get host time
    qr_latency_s: float | None = None  # the QR clock's display-to-capture latency


@dataclass(frozen=True)
class RawEpisode:
    """Where one episode's files are. Which optional files exist is decided by :func:`find_episodes`."""

    name: str
    folder: Path

    def check_folder(self) -> None:
        """Raise :class:`InputError` when the episode folder is a link to something that is not there."""
        if self.folder.is_symlink() and not self.folder.exists():
            target = os.readlink(self.folder)
            raise InputError(
                f"is a link to {target}, which does not exist (a drive or share that is not mounted?)",
                path=self.folder,
            )

    @property
    def video(self) -> Path:
        return self.folder / "rgb.mp4"

    @property
    def rgb_timestamps(self) -> Path:
        return self.folder / "rgb_timestamps.npy"

    @property
    def meta(self) -> Path:
        return self.folder / "meta.json"

    def tactile(self) -> Path:
        """The episode's tactile file (exactly one of tactile.json / tactile.npz)."""
        return self._one_of("tactile.json", "tactile.npz")

    def robot(self) -> Path:
        """The episode's robot log (exactly one of robot.csv / robot.npz)."""
        return self._one_of("robot.csv", "robot.npz")

    def own_tactile(self) -> Path | None:
        """The episode's own tactile file, ``None`` when it has none (it may use the session's)."""
        return self._one_of("tactile.json", "tactile.npz", required=False)

    def own_robot(self) -> Path | None:
        """The episode's own robot log, ``None`` when it has none (it may use the session's)."""
        return self._one_of("robot.csv", "robot.npz", required=False)

    def _one_of(self, *names: str, required: bool = True) -> Path:
        present = [self.folder / n for n in names if (self.folder / n).is_file()]
        if not present and required:
            raise InputError(f"missing {' or '.join(names)}", path=self.folder)
        if len(present) > 1:
            raise InputError(f"has both {' and '.join(names)}; keep one", path=self.folder)
        return present[0] if present else None  # type: ignore[return-value]


def find_episodes(raw_dir: str | Path) -> list[RawEpisode]:
    """The episode folders of ``raw_dir`` in sorted name order (hidden entries and plain files are skipped).

    A symbolic link whose target is missing (a drive that is not mounted) is an episode too: felt
    sync rejects it with that reason instead of passing over it without a word.
    """
    root = Path(raw_dir)
    if not root.is_dir():
        raise InputError("no such raw-data folder" if not root.exists() else "is not a folder", path=root)
    episodes = [
        RawEpisode(p.name, p)
        for p in sorted(root.iterdir())
        if not p.name.startswith(".") and (p.is_dir() or (p.is_symlink() and not p.exists()))
    ]
    if not episodes:
        raise InputError(
            "holds no episode folders", path=root, hint="expected raw/<episode>/rgb.mp4, tactile.*, robot.*"
        )
    return episodes


def _finite(values: np.ndarray, path: Path, what: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        raise InputError(f"{what} has {int(bad.sum())} NaN or infinite values", path=path)


def read_meta(path: Path) -> EpisodeMeta:
    """``meta.json`` if it exists (all keys optional), else no overrides."""
    if not path.exists():
        return EpisodeMeta()
    data = _load_json(path)
    if not isinstance(data, dict):
        raise InputError("meta.json must hold a JSON object", path=path)
    reject_unknown(data, META_KEYS, what="keys", path=path, error=InputError)
    numbers: dict[str, float | None] = {}
    if isinstance(data.get("video_start_time"), str):  # an ISO-8601 time, as epoch seconds
        start = read_time(data["video_start_time"], what="video_start_time", path=path)
        data = {**data, "video_start_time": start}
    for key in ("video_start_time", "rgb_latency_s", "tactile_latency_s", "robot_latency_s",
                "camera_clock_offset_s", "qr_latency_s"):  # fmt: skip
        value = data.get(key)
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value)
        ):
            raise InputError(f"{key} must be a finite number, got {value!r}", path=path)
        if key.endswith("latency_s") and value is not None and value < 0:
            raise InputError(
                f"{key} must be >= 0 s, got {value!r} (a latency is how long after the event the sample "
                "arrived; a negative one would shift the stream the wrong way)",
                path=path,
            )
        numbers[key] = None if value is None else float(value)
    mask = data.get("mask")
    if mask is not None and not isinstance(mask, str):
        raise InputError(f"mask must be a file name, got {mask!r}", path=path)
    if mask is not None:  # the episode's own file: metadata names nothing outside its folder
        contained(
            path.parent,
            mask,
            what="meta.json mask",
            within="the episode folder",
            hint="a mask meta.json names lies in its episode folder; one mask for all episodes: --mask FILE",
        )
    clock = data.get("clock")
    if clock is not None and clock not in META_CLOCKS:
        raise InputError(f"clock must be one of {', '.join(META_CLOCKS)}, got {clock!r}", path=path)
    return EpisodeMeta(mask=mask, clock=clock, **numbers)


def _refuse_empty(path: Path) -> None:
    """A 0-byte file is named as such (as an empty rgb.mp4 is), not as its parser's first error."""
    if path.stat().st_size == 0:
        raise InputError("empty (0 bytes): the recording did not finish writing?", path=path)


def _load_json(path: Path) -> Any:
    try:
        _refuse_empty(path)
        with path.open("rb") as f:
            return json.load(f)
    except json.JSONDecodeError as exc:
        where = f"at line {exc.lineno} column {exc.colno}"
        if exc.pos >= len(exc.doc.rstrip()):  # the text stops mid-value: cut off while written or copied
            where += ", the end of the file: truncated?"
        raise InputError(f"bad JSON: {exc.msg} {where}", path=path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", path=path) from exc


def _pad_values(values: np.ndarray, path: Path, what: str) -> np.ndarray:
    if values.ndim != 3 or values.shape[1:] != PAD_SHAPE:
        raise InputError(
            f"{what} has shape {values.shape}, expected (T, {PAD_SHAPE[0]}, {PAD_SHAPE[1]}): wrong pad shape",
            path=path,
        )
    _finite(values, path, what)
    return values.astype(np.float32, copy=False)


def _times(times: np.ndarray, n: int, path: Path, what: str) -> np.ndarray:
    if times.ndim != 1:
        raise InputError(f"{what} has shape {times.shape}, expected one time per sample", path=path)
    if len(times) != n:
        raise InputError(f"{what} has {len(times)} times for {n} samples", path=path)
    check_time_precision(times, path, what)
    return times.astype(np.float64, copy=False)


TIME_RESOLUTION_S = 1e-3
"""Stored times must resolve at least this (a tactile sample every ~43 ms, a frame every ~17 ms)."""


def check_time_precision(times: np.ndarray, path: Path, what: str) -> None:
    """Refuse times too coarse for their size: float32 epoch seconds step by 128 s.

    A float32 holds 24 significant bits, so at 1.7e9 s consecutive values are 128 s apart: every
    sample of a recording collapses onto a few values, which later reads as duplicated timestamps.
    """
    if not np.issubdtype(times.dtype, np.floating) or np.finfo(times.dtype).bits >= 64 or not len(times):
        return
    finite = times[np.isfinite(times)]
    largest = float(np.max(np.abs(finite.astype(np.float64)))) if len(finite) else 0.0
    spacing = float(np.spacing(np.asarray(largest, dtype=times.dtype)))
    if spacing > TIME_RESOLUTION_S:
        epoch = " epoch seconds need float64" if largest >= 1e6 else " use float64"
        raise InputError(
            f"{what} are {times.dtype}: at {largest:.6g} s they step by {spacing:g} s;{epoch}",
            path=path,
            hint="save the times as float64",
        )


def read_tactile(path: Path) -> TactileStreams:
    """``tactile.json`` (Touch-in-the-Wild recorder layout) or ``tactile.npz``."""
    if path.suffix == ".json":
        return _read_tactile_json(path)
    if path.suffix == ".npz":
        return _read_tactile_npz(path)
    raise InputError("tactile data must be tactile.json or tactile.npz", path=path)


def tactile_topics(camera: int = 0) -> dict[str, str]:
    """The two pads' topics of camera ``camera`` in a ``tactile.json``: camera0's are Touch-in-the-Wild's
    (:data:`TACTILE_JSON_TOPICS`); a session bag carrying several grippers names camera i's
    ``topic:/camera{i}/tactile_input_left|right`` (docs/raw-format.md, "A session's shared streams")."""
    if camera == 0:
        return dict(TACTILE_JSON_TOPICS)
    return {side: f"topic:/camera{camera}/tactile_input_{side}" for side in ("left", "right")}


def tactile_npz_prefix(camera: int = 0) -> str:
    """What camera ``camera``'s arrays in a ``tactile.npz`` start with: none for camera0, ``camera{i}_``."""
    return "" if camera == 0 else f"camera{camera}_"


def read_session_tactile(path: Path, cameras: range = range(4)) -> dict[int, TactileStreams]:
    """A session's tactile bag, parsed once: camera0's pads (required, as in an episode's file) and
    those of every further camera in ``cameras`` whose topics (or ``camera{i}_`` arrays) it holds."""
    if path.suffix == ".json":
        data = _load_json(path)
        if not isinstance(data, dict):
            raise InputError("tactile.json must hold a JSON object keyed by topic", path=path)
        present = [c for c in cameras if c == 0 or any(t in data for t in tactile_topics(c).values())]
        return {c: _tactile_from_json(data, path, tactile_topics(c)) for c in present}
    if path.suffix == ".npz":
        return _npz_streams(path, cameras, tactile_npz_prefix, _read_tactile_npz)
    raise InputError("tactile data must be tactile.json or tactile.npz", path=path)


def _read_tactile_json(path: Path) -> TactileStreams:
    return _tactile_from_json(_load_json(path), path, TACTILE_JSON_TOPICS)


def _tactile_from_json(data: object, path: Path, topics: dict[str, str]) -> TactileStreams:
    if not isinstance(data, dict):
        raise InputError("tactile.json must hold a JSON object keyed by topic", path=path)
    pads = {}
    for side, topic in topics.items():
        stream = data.get(topic)
        if not isinstance(stream, dict) or "times" not in stream or "values" not in stream:
            raise InputError(f'missing "{topic}" with "times" and "values"', path=path)
        rows = stream["values"]
        if not isinstance(rows, list):
            raise InputError(f"{topic} values must be a list of rows", path=path)
        cells = PAD_SHAPE[0] * PAD_SHAPE[1]
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) != cells:
                got = len(row) if isinstance(row, list) else type(row).__name__
                raise InputError(
                    f"{topic} row {i} has {got} values, expected {cells} (a 12×32 pad; wrong pad shape)",
                    path=path,
                )
        try:
            values = np.asarray(rows, dtype=np.float32).reshape(len(rows), *PAD_SHAPE)
            times = read_times(stream["times"], what=f"{topic} times", path=path)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{topic} holds non-numeric data ({exc})", path=path) from exc
        pads[side] = PadStream(
            _times(times, len(values), path, f"{topic} times"), _pad_values(values, path, topic)
        )
    return TactileStreams(**pads)


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        _refuse_empty(path)
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in keys if k not in npz.files]
            if missing:
                raise InputError(f"missing arrays {missing} (has {sorted(npz.files)})", path=path)
            return {k: np.asarray(npz[k]) for k in keys}
    except InputError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"not a readable .npz file ({exc})", path=path) from exc


def _numeric(array: np.ndarray, path: Path, what: str) -> np.ndarray:
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise InputError(f"{what} has dtype {array.dtype}, expected numbers", path=path)
    return array


def _npz_streams(
    path: Path, ids: range, prefix_of: Callable[[int], str], read: Callable[..., Any]
) -> dict[int, Any]:
    """A session ``.npz`` holding camera 0's / robot 0's arrays and, under ``prefix_of(i)``, those of
    every further ``i`` in ``ids`` it carries: ``read(path)`` (which checks the file first) and
    ``read(path, prefix)`` for each of them."""
    streams = {0: read(path)}
    with np.load(path, allow_pickle=False) as npz:
        names = set(npz.files)
    for i in ids:
        if i > 0 and any(n.startswith(prefix_of(i)) for n in names):
            streams[i] = read(path, prefix_of(i))
    return streams


def _read_tactile_npz(path: Path, prefix: str = "") -> TactileStreams:
    arrays = _load_npz(path, tuple(prefix + n for n in ("left_times", "left", "right_times", "right")))
    pads = {}
    for side in ("left", "right"):
        name, times_name = prefix + side, f"{prefix}{side}_times"
        values = _pad_values(_numeric(arrays[name], path, name), path, name)
        times = _times(_numeric(arrays[times_name], path, times_name), len(values), path, times_name)
        pads[side] = PadStream(times, values)
    return TactileStreams(**pads)


def read_robot(path: Path) -> RobotLog:
    """``robot.csv`` (header ``timestamp,x,y,z,rx,ry,rz,gripper_width``) or ``robot.npz``."""
    if path.suffix == ".csv":
        table = _read_robot_csv(path)
        return _robot_log(table[:, 0], table[:, 1:4], table[:, 4:7], table[:, 7], path)
    if path.suffix == ".npz":
        return _robot_from_npz(path)
    raise InputError("robot log must be robot.csv or robot.npz", path=path)


def robot_csv_columns(robot: int = 0) -> tuple[str, ...]:
    """Robot ``robot``'s columns in a ``robot.csv``: robot0's are :data:`ROBOT_CSV_COLUMNS`; a session
    log carrying several robots adds ``robot{i}_timestamp,robot{i}_x,…,robot{i}_gripper_width``."""
    return ROBOT_CSV_COLUMNS if robot == 0 else tuple(f"robot{robot}_{c}" for c in ROBOT_CSV_COLUMNS)


def robot_npz_prefix(robot: int = 0) -> str:
    """What robot ``robot``'s arrays in a ``robot.npz`` start with: none for robot0, ``robot{i}_``."""
    return "" if robot == 0 else f"robot{robot}_"


def read_session_robot(path: Path, robots: range = range(4)) -> dict[int, RobotLog]:
    """A session's robot log, parsed once: robot0's stream (required, as in an episode's file) and
    those of every further robot in ``robots`` whose ``robot{i}_`` columns (or arrays) it holds.

    In a ``robot.csv`` each robot's columns are a stream of their own (its own ``timestamp``): a robot
    with fewer samples leaves its columns empty in the last rows."""
    if path.suffix == ".npz":
        return _npz_streams(path, robots, robot_npz_prefix, _robot_from_npz)
    if path.suffix != ".csv":
        raise InputError("robot log must be robot.csv or robot.npz", path=path)
    width = len(ROBOT_CSV_COLUMNS)
    header = _read_csv_rows(path, header_only=True)[0]
    if tuple(header[:width]) != ROBOT_CSV_COLUMNS or len(header) == width:
        return {0: read_robot(path)}  # robot0's columns only (or not even those): an episode's log
    header, rows = _read_csv_rows(path)
    for line_no, row in rows:
        if len(row) != len(header):
            raise InputError(f"line {line_no} has {len(row)} fields, expected {len(header)}", path=path)
    groups = [tuple(header[i : i + width]) for i in range(0, len(header), width)]
    by_columns = {robot_csv_columns(r): r for r in robots}
    numbers = [by_columns.get(group) for group in groups]
    if len(header) % width or numbers[0] != 0 or None in numbers or len(set(numbers)) < len(numbers):
        raise InputError(
            f"header is {','.join(header) or '(empty)'}, expected {','.join(ROBOT_CSV_COLUMNS)} (then "
            "robot{i}_timestamp,robot{i}_x,…,robot{i}_gripper_width for each further robot i = 1..3)",
            path=path,
        )
    logs = {}
    for g, robot in enumerate(numbers):
        assert robot is not None
        table = _csv_group(rows, g * width, width, path, groups[g][0])
        logs[robot] = _robot_log(table[:, 0], table[:, 1:4], table[:, 4:7], table[:, 7], path, robot)
    return dict(sorted(logs.items()))


def _csv_group(
    rows: list[tuple[int, list[str]]], start: int, width: int, path: Path, first: str
) -> np.ndarray:
    """One robot's columns of a session ``robot.csv`` as numbers; its empty last rows are no samples."""
    values = []
    ended = False
    for line_no, row in rows:
        fields = [f.strip() for f in row[start : start + width]]
        if not any(fields):
            ended = True
            continue
        if ended or not all(fields):
            raise InputError(
                f"line {line_no}: the columns from {first} are partly empty or follow empty rows (a robot's "
                "columns may only be empty, all of them, in the last rows)",
                path=path,
            )
        try:
            values.append([float(v) for v in fields])
        except ValueError as exc:
            raise InputError(f"line {line_no}: {exc}", path=path) from exc
    return np.asarray(values, dtype=np.float64).reshape(-1, width)


def _robot_from_npz(path: Path, prefix: str = "") -> RobotLog:
    names = tuple(prefix + n for n in ("timestamp", "eef_pos", "eef_rot_axis_angle", "gripper_width"))
    arrays = _load_npz(path, names)
    times, pos, rot, width = (_numeric(arrays[n], path, n).astype(np.float64) for n in names)
    if width.ndim == 2 and width.shape[1] == 1:
        width = width[:, 0]
    for what, arr, shape in ((names[1], pos, 3), (names[2], rot, 3)):
        if arr.ndim != 2 or arr.shape[1] != shape:
            raise InputError(f"{what} has shape {arr.shape}, expected (R, {shape})", path=path)
    if width.ndim != 1:
        raise InputError(f"{names[3]} has shape {width.shape}, expected (R,)", path=path)
    n = len(pos)
    if len(rot) != n or len(width) != n:
        raise InputError(
            f"{names[1]}, {names[2]} and {names[3]} have {n}, {len(rot)}, {len(width)} rows",
            path=path,
        )
    times = _times(times, n, path, names[0])
    return _robot_log(times, pos, rot, width, path)


def _robot_log(
    times: np.ndarray, pos: np.ndarray, rot: np.ndarray, width: np.ndarray, path: Path, robot: int = 0
) -> RobotLog:
    whose = "" if robot == 0 else f"robot{robot} "
    if len(times) == 0:
        raise InputError(f"{whose}robot log has no samples", path=path)
    for what, arr in (("eef_pos", pos), ("eef_rot_axis_angle", rot), ("gripper_width", width)):
        _finite(arr, path, f"{whose}{what}")
    return RobotLog(times=times, eef_pos=pos, eef_rot_axis_angle=rot, gripper_width=width)


def _read_csv_rows(path: Path, *, header_only: bool = False) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """A CSV's stripped header and its non-blank rows with their line numbers (none: ``header_only``)."""
    try:
        _refuse_empty(path)
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            rows = (
                []
                if header_only
                else [
                    (line_no, row)
                    for line_no, row in enumerate(reader, start=2)
                    if row and not (len(row) == 1 and not row[0].strip())
                ]
            )
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", path=path) from exc
    return header, rows


def _read_robot_csv(path: Path) -> np.ndarray:
    try:
        _refuse_empty(path)
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            if tuple(header) != ROBOT_CSV_COLUMNS:
                raise InputError(
                    f"header is {','.join(header) or '(empty)'}, expected {','.join(ROBOT_CSV_COLUMNS)}",
                    path=path,
                )
            rows = []
            for line_no, row in enumerate(reader, start=2):
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                if len(row) != len(ROBOT_CSV_COLUMNS):
                    raise InputError(
                        f"line {line_no} has {len(row)} fields, expected {len(ROBOT_CSV_COLUMNS)}", path=path
                    )
                try:
                    rows.append([float(v) for v in row])
                except ValueError as exc:
                    raise InputError(f"line {line_no}: {exc}", path=path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", path=path) from exc
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(ROBOT_CSV_COLUMNS))


def read_rgb_timestamps(path: Path) -> np.ndarray:
    """``rgb_timestamps.npy``: float (n_frames,) host receive time of each frame."""
    try:
        times = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"not a readable .npy file ({exc})", path=path) from exc
    if times.ndim != 1 or not np.issubdtype(times.dtype, np.number):
        raise InputError(
            f"has shape {times.shape} and dtype {times.dtype}, expected float64 (n_frames,)", path=path
        )
    check_time_precision(times, path, "frame times")
    return times.astype(np.float64, copy=False)


def read_mask(path: Path, frame_size: tuple[int, int]) -> np.ndarray:
    """A fixed-artifact mask image as a boolean (H, W) *keep* map (white = keep, black = paint out).

    ``frame_size`` is (width, height) of the video; the mask must have the same size.
    """
    if not path.is_file():
        raise InputError("mask file does not exist", path=path)
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError("not a readable image", path=path)
    width, height = frame_size
    if image.shape != (height, width):
        raise InputError(
            f"mask is {image.shape[1]}×{image.shape[0]} but the video frames are {width}×{height}", path=path
        )
    return image >= 128
