"""The LeRobot v3.0 dataset layout: the only module that knows it (read and write).

Written from LeRobot's own code (``lerobot/datasets/utils.py``, ``lerobot_dataset.py``,
``video_utils.py``, ``compute_stats.py`` of lerobot 0.4.4, and ``docs/source/lerobot-dataset-v3.mdx``)::

    DATASET/
      meta/info.json                        codebase_version "v3.0", fps, features (dtype/shape/names),
                                            totals, chunks_size, file sizes, data_path / video_path
      meta/stats.json                       per-feature min/max/mean/std/count/q01…q99
      meta/tasks.parquet                    task_index, indexed by the task text (pandas index)
      meta/episodes/chunk-000/file-000.parquet
                                            episode_index, tasks, length, data/chunk_index, data/file_index,
                                            dataset_from_index, dataset_to_index,
                                            videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp},
                                            stats/<feature>/<stat>, meta/episodes/{chunk_index,file_index}
      data/chunk-000/file-000.parquet       one row per frame, many episodes per file: timestamp (float32
                                            frame_index / fps), frame_index, episode_index, index, task_index,
                                            one column per non-video feature (N-D arrays as nested lists)
      videos/<key>/chunk-000/file-000.mp4   the episodes of a camera, one after the other
      meta/feltcli.json                     felt's own record (LeRobot ignores it): how the dataset was made

What the loader relies on, and so what this module keeps: the data files' columns are exactly the
non-video features (``datasets`` casts each file to the declared features and refuses any other
column); the ``index`` column is the row's position in the concatenation of the data files in path
order (``hf_dataset[index]``); the episodes table is indexed by ``episode_index``; a frame is read at
``from_timestamp + timestamp`` and must lie within ``TIMESTAMP_TOLERANCE_S`` of a frame's time.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from feltcli.base.errors import ConfigError, InputError
from feltcli.frames.cleanup import CropBox
from feltcli.frames.video import crop_resize_graph

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
FELT_META_PATH = "meta/feltcli.json"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
TIMESTAMP_TOLERANCE_S = 1e-4
"""LeRobotDataset's default ``tolerance_s``: a decoded frame must lie this close to the queried time."""

DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
IMAGE_NAMES = ["height", "width", "channels"]
FORWARD_SEEK_S = 2.0
"""A query this far past the last decoded frame seeks instead of decoding every frame in between."""

VIDEO_CODECS: dict[str, str] = {"h264": "libx264", "hevc": "libx265", "libsvtav1": "libsvtav1"}
"""``--vcodec`` (LeRobot's names) → the FFmpeg encoder PyAV opens."""
DEFAULT_VCODEC = "libsvtav1"  # LeRobot's own default
DEFAULT_CRF = 30
DEFAULT_GOP = 2
"""LeRobot's encoder settings (``g=2``: a key frame every 2 frames, so any frame decodes after at most
one other; ``crf=30``; yuv420p)."""
X265_PARAMS = "bframes=0:log-level=error"
HEVC_MIN_SIDE_PX = 64
"""libx265 (the build PyAV ships) corrupts its heap on frames smaller than its 64-px coding tree unit
(measured: 48×48 gradients abort the process, with ``ctu=32`` and ``ctu=16`` too); such frames are refused."""


def is_lerobot_dataset(path: str | os.PathLike[str]) -> bool:
    """A folder with ``meta/info.json`` (what LeRobotDataset opens)."""
    return (Path(path) / INFO_PATH).is_file()


def read_felt_meta(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """felt's record of a dataset it wrote (``meta/feltcli.json``), or None."""
    file = Path(path) / FELT_META_PATH
    try:
        value = json.loads(file.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) and "feltcli_version" in value else None


def write_json_atomically(path: Path, value: Any, *, indent: int | None = 4) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(value, indent=indent, ensure_ascii=False))
    os.replace(tmp, path)


def new_info(fps: int, features: Mapping[str, Mapping[str, Any]], *, robot_type: str | None = None) -> dict:
    """``meta/info.json`` for a new dataset (LeRobot's ``create_empty_dataset_info``)."""
    has_video = any(f["dtype"] == "video" for f in features.values())
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": DEFAULT_CHUNK_SIZE,
        "data_files_size_in_mb": DEFAULT_DATA_FILE_SIZE_IN_MB,
        "video_files_size_in_mb": DEFAULT_VIDEO_FILE_SIZE_IN_MB,
        "fps": int(fps),
        "splits": {},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if has_video else None,
        "features": {**{k: dict(v) for k, v in features.items()}, **DEFAULT_FEATURES},
    }


def next_chunk_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    """The file after ``(chunk, file)``: a chunk folder holds ``chunks_size`` files."""
    return (chunk + 1, 0) if file == chunks_size - 1 else (chunk, file + 1)


def row_shape(feature: Mapping[str, Any]) -> tuple[int, ...]:
    """The numpy row shape of a feature: ``[1]`` is a scalar column."""
    shape = tuple(int(s) for s in feature["shape"])
    return () if shape == (1,) else shape


# ---------------------------------------------------------------------- names
_CAMERA_RGB = re.compile(r"^(camera\d+)_rgb$")
_CAMERA_TACTILE = re.compile(r"^(camera\d+)_tactile(?:_(.+))?$")
TACTILE_NAMES = ["rows", "columns"]
"""Axis names of a (12, 64) tactile image: 12 taxel rows; columns 0–31 the left pad, 32–63 the right."""
LATENT_NAMES = ["panel", "rows", "columns", "channels"]


def lerobot_name(key: str) -> str:
    """The LeRobot feature of a replay-buffer key: ``camera0_rgb`` → ``observation.images.camera0``,
    ``camera0_tactile[_x]`` → ``observation.tactile.camera0[_x]``; other keys keep their name."""
    if match := _CAMERA_RGB.match(key):
        return f"observation.images.{match.group(1)}"
    if match := _CAMERA_TACTILE.match(key):
        return f"observation.tactile.{match.group(1)}" + (f"_{match.group(2)}" if match.group(2) else "")
    return key


def tactile_names(shape: Sequence[int]) -> list[str] | None:
    """``names`` of a tactile feature: axis names of an image or latent maps, one per pooled dimension."""
    shape = tuple(shape)
    if shape == (12, 64):
        return list(TACTILE_NAMES)
    if len(shape) == 4 and shape[:3] == (2, 12, 32):
        return list(LATENT_NAMES)
    if len(shape) == 1 and shape[0] % 2 == 0:  # the pooled latent: left panel's mean, then the right's
        half = shape[0] // 2
        return [f"left_{i}" for i in range(half)] + [f"right_{i}" for i in range(half)]
    return [f"axis_{i}" for i in range(len(shape))] if len(shape) > 1 else None


# ---------------------------------------------------------------------- parquet columns
def to_arrow(values: np.ndarray, feature: Mapping[str, Any]) -> pa.Array:
    """A feature's rows as the Arrow column LeRobot writes: scalars, fixed-size lists for vectors,
    nested lists for 2-D to 5-D arrays (``datasets.Array2D`` … ``Array5D`` storage)."""
    shape = row_shape(feature)
    values = np.ascontiguousarray(values, dtype=np.dtype(feature["dtype"]))
    if values.shape[1:] != shape:
        raise InputError(f"rows of shape {values.shape[1:]} for a feature of shape {list(shape)}")
    flat = pa.array(values.reshape(-1))
    if not shape:
        return flat
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(flat, shape[0])
    array: pa.Array = flat
    for size in reversed(shape):
        n = len(array) // size
        array = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * size), array)
    return array


def arrow_type(feature: Mapping[str, Any]) -> pa.DataType:
    shape = row_shape(feature)
    value = pa.from_numpy_dtype(np.dtype(feature["dtype"]))
    if not shape:
        return value
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    for _ in shape:
        value = pa.list_(value)
    return value


def data_schema(features: Mapping[str, Mapping[str, Any]]) -> pa.Schema:
    """The data files' schema: one column per non-video feature, in the declared order."""
    return pa.schema(
        [pa.field(k, arrow_type(f)) for k, f in features.items() if f["dtype"] not in ("video", "image")]
    )


def from_arrow(column: pa.Array | pa.ChunkedArray, feature: Mapping[str, Any]) -> np.ndarray:
    """A data column back to ``(N, *shape)`` numpy rows of the feature's dtype."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    n = len(column)
    shape = row_shape(feature)
    array = column
    while (
        pa.types.is_list(array.type)
        or pa.types.is_fixed_size_list(array.type)
        or pa.types.is_large_list(array.type)
    ):
        array = array.flatten()
    flat = array.to_numpy(zero_copy_only=False)
    return np.asarray(flat, dtype=np.dtype(feature["dtype"])).reshape(n, *shape)


def write_tasks(path: Path, tasks: Sequence[str]) -> None:
    """``meta/tasks.parquet``: ``task_index`` indexed by the task text, with the pandas metadata
    that makes ``pd.read_parquet`` restore that index (LeRobot looks tasks up by it)."""
    table = pa.table(
        {"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": pa.array(list(tasks))}
    )
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def read_tasks(path: Path) -> list[str]:
    """Task texts by task_index, from a tasks.parquet written by LeRobot (pandas index) or by hand."""
    table = pq.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(b"pandas", b"{}") or b"{}")
    names = [c for c in meta.get("index_columns", []) if isinstance(c, str)]
    text_column = next((c for c in [*names, "task", "__index_level_0__"] if c in table.column_names), None)
    if text_column is None or "task_index" not in table.column_names:
        raise InputError("has no task text and task_index columns", path=path)
    order = np.argsort(table["task_index"].to_numpy())
    texts = table[text_column].to_pylist()
    return [str(texts[i]) for i in order]


# ---------------------------------------------------------------------- reading a dataset
@dataclass(frozen=True)
class VideoSpan:
    """Where an episode's frames of one camera are: a file and the span inside it."""

    chunk_index: int
    file_index: int
    from_timestamp: float
    to_timestamp: float


@dataclass(frozen=True)
class Episode:
    index: int
    length: int
    tasks: tuple[str, ...]
    data_chunk: int
    data_file: int
    from_index: int
    to_index: int
    videos: dict[str, VideoSpan] = field(default_factory=dict)


class LeRobotDir:
    """A LeRobot v3.0 dataset on disk, read with pyarrow and PyAV (no LeRobot, no torch).

    >>> ds = LeRobotDir.open("data/my_dataset")                    # doctest: +SKIP
    >>> ds.read("observation.state", 0, 100)                        # doctest: +SKIP
    """

    def __init__(self, root: Path, info: dict[str, Any], episodes: list[Episode], tasks: list[str]):
        self.root = root
        self.info = info
        self.episodes = episodes
        self.tasks = tasks
        self._files: list[tuple[Path, int, int]] = self._data_files()
        self._cache: tuple[int, str, np.ndarray] | None = None

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> LeRobotDir:
        root = Path(path)
        if not is_lerobot_dataset(root):
            raise InputError("not a LeRobot dataset (no meta/info.json)", path=root)
        try:
            info = json.loads((root / INFO_PATH).read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"unreadable meta/info.json ({exc})", path=root) from exc
        version = str(info.get("codebase_version", ""))
        if not version.startswith("v3."):
            raise InputError(
                f"is a LeRobot {version or 'unknown-version'} dataset; felt reads v3.0",
                path=root,
                hint="convert it with lerobot's convert_dataset_v21_to_v30 first",
            )
        for key in ("fps", "features", "data_path"):
            if key not in info:
                raise InputError(f"meta/info.json has no {key!r}", path=root)
        files = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
        if not files:
            raise InputError("has no meta/episodes/*/*.parquet", path=root)
        rows: list[dict[str, Any]] = []
        for file in files:
            table = pq.read_table(file)
            keep = [c for c in table.column_names if not c.startswith("stats/")]
            rows += table.select(keep).to_pylist()
        rows.sort(key=lambda r: int(r["episode_index"]))
        video_keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
        episodes = []
        for i, r in enumerate(rows):
            if int(r["episode_index"]) != i:
                raise InputError(f"episode indices are not 0..{len(rows) - 1}", path=root / EPISODES_DIR)
            videos = {
                key: VideoSpan(
                    int(r[f"videos/{key}/chunk_index"]),
                    int(r[f"videos/{key}/file_index"]),
                    float(r[f"videos/{key}/from_timestamp"]),
                    float(r[f"videos/{key}/to_timestamp"]),
                )
                for key in video_keys
            }
            episodes.append(
                Episode(
                    index=i,
                    length=int(r["length"]),
                    tasks=tuple(r.get("tasks") or ()),
                    data_chunk=int(r["data/chunk_index"]),
                    data_file=int(r["data/file_index"]),
                    from_index=int(r["dataset_from_index"]),
                    to_index=int(r["dataset_to_index"]),
                    videos=videos,
                )
            )
        tasks = read_tasks(root / TASKS_PATH) if (root / TASKS_PATH).is_file() else []
        return cls(root, info, episodes, tasks)

    # ------------------------------------------------------------------ metadata
    @property
    def fps(self) -> int:
        return int(self.info["fps"])

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        return self.info["features"]

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    @property
    def n_frames(self) -> int:
        return self.episodes[-1].to_index if self.episodes else 0

    @property
    def episode_ends(self) -> np.ndarray:
        return np.array([e.to_index for e in self.episodes], dtype=np.int64)

    def stats(self) -> dict[str, Any] | None:
        path = self.root / STATS_PATH
        return json.loads(path.read_text()) if path.is_file() else None

    def episodes_tables(self) -> list[tuple[Path, pa.Table]]:
        """Every ``meta/episodes`` file with its full table (stats columns included)."""
        return [(p, pq.read_table(p)) for p in sorted((self.root / EPISODES_DIR).glob("*/*.parquet"))]

    def data_path(self, chunk: int, file: int) -> Path:
        return self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)

    def video_path(self, key: str, span: VideoSpan) -> Path:
        return self.root / self.info["video_path"].format(
            video_key=key, chunk_index=span.chunk_index, file_index=span.file_index
        )

    def data_files(self) -> list[tuple[Path, int, int]]:
        """``(path, first index, end index)`` of every data file, in index order."""
        return list(self._files)

    def _data_files(self) -> list[tuple[Path, int, int]]:
        spans: dict[tuple[int, int], list[int]] = {}
        for e in self.episodes:
            span = spans.setdefault((e.data_chunk, e.data_file), [e.from_index, e.to_index])
            span[0], span[1] = min(span[0], e.from_index), max(span[1], e.to_index)
        files = sorted((lo, hi, self.data_path(*key)) for key, (lo, hi) in spans.items())
        at = 0
        for lo, hi, path in files:
            if lo != at:
                raise InputError(f"rows {at}..{lo} are in no data file", path=path.parent)
            at = hi
        return [(path, lo, hi) for lo, hi, path in files]

    def episode_of_row(self, rows: np.ndarray | int) -> np.ndarray:
        return np.searchsorted(self.episode_ends, np.asarray(rows), side="right")

    # ------------------------------------------------------------------ reading columns
    def read(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` (global index) of a non-video feature, as numpy."""
        feature = self.features.get(name)
        if feature is None or feature["dtype"] in ("video", "image"):
            raise InputError(f"has no data column {name!r}", path=self.root)
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        parts = []
        for i, (path, lo, hi) in enumerate(self._files):
            if hi <= start or lo >= stop:
                continue
            values = self._file_column(i, path, name, feature)
            parts.append(values[max(start, lo) - lo : min(stop, hi) - lo])
        if not parts:
            return np.empty((0, *row_shape(feature)), dtype=np.dtype(feature["dtype"]))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _file_column(self, i: int, path: Path, name: str, feature: Mapping[str, Any]) -> np.ndarray:
        if self._cache is not None and self._cache[:2] == (i, name):
            return self._cache[2]
        try:
            column = pq.read_table(path, columns=[name])[name]
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"cannot read column {name!r} ({exc})", path=path) from exc
        values = from_arrow(column, feature)
        self._cache = (i, name, values)
        return values

    def timestamps(self, start: int, stop: int) -> np.ndarray:
        return self.read("timestamp", start, stop).astype(np.float64)


# ---------------------------------------------------------------------- video frames by timestamp
class TimestampDecoder:
    """Frames of one mp4 at given times, the nearest within ``tolerance_s`` (LeRobot's rule).

    Reading forward (the usual case: blocks of an episode, episodes in order) decodes each frame
    once; a time before the last one decoded seeks back to the key frame before it, as LeRobot's
    pyav backend does.
    """

    def __init__(self, path: Path, tolerance_s: float = TIMESTAMP_TOLERANCE_S):
        if not path.is_file():
            raise InputError("missing video file", path=path)
        self.path = path
        self.tolerance_s = tolerance_s
        try:
            self._container = av.open(str(path))
        except av.error.FFmpegError as exc:
            raise InputError(f"not a readable video ({exc})", path=path) from exc
        if not self._container.streams.video:
            raise InputError("has no video stream", path=path)
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._time_base = Fraction(self._stream.time_base)
        self._frames: Iterator[av.VideoFrame] | None = None
        self._last: av.VideoFrame | None = None  # the last decoded frame (not yet consumed)
        self._last_time = -np.inf

    def close(self) -> None:
        self._container.close()

    def _seek(self, seconds: float) -> None:
        target = int(max(0.0, seconds) / self._time_base)
        self._container.seek(target, stream=self._stream, backward=True, any_frame=False)
        self._frames = self._container.decode(self._stream)
        self._last, self._last_time = None, -np.inf

    def _next(self) -> av.VideoFrame | None:
        assert self._frames is not None
        try:
            frame = next(self._frames)
        except StopIteration:
            return None
        except av.error.FFmpegError as exc:
            raise InputError(f"decoding failed ({exc}); truncated or corrupt video", path=self.path) from exc
        return frame

    def _time(self, frame: av.VideoFrame) -> float:
        return float(frame.pts * self._time_base)

    def frames_at(self, times: Sequence[float]) -> list[av.VideoFrame]:
        """One decoded frame per query time (ascending times decode in one pass)."""
        out = []
        for t in times:
            behind = t < self._last_time - self.tolerance_s
            if self._frames is None or behind or t > self._last_time + FORWARD_SEEK_S:
                self._seek(t - self.tolerance_s)  # the key frame at or before t
            out.append(self._frame_near(float(t)))
        return out

    def _frame_near(self, t: float) -> av.VideoFrame:
        best: av.VideoFrame | None = None
        best_dist = np.inf
        if self._last is not None:
            best, best_dist = self._last, abs(self._last_time - t)
        while self._last is None or self._last_time < t + self.tolerance_s:
            frame = self._next()
            if frame is None:
                break
            self._last, self._last_time = frame, self._time(frame)
            dist = abs(self._last_time - t)
            if dist < best_dist:
                best, best_dist = frame, dist
            if self._last_time > t:
                break
        if best is None or not best_dist < self.tolerance_s:
            nearest = "no frame" if best is None else f"the nearest frame is {best_dist:.6f} s away"
            raise InputError(
                f"no frame within {self.tolerance_s} s of t = {t:.6f} s ({nearest})",
                path=self.path,
                hint="the episode's from_timestamp / timestamps do not match the video",
            )
        return best


@dataclass(frozen=True)
class FramePrep:
    """What happens to a decoded camera frame before the model: as ``felt sync`` does it, a square
    crop then an area resize to ``size`` (in swscale, on the decoded YUV frame), then RGB.

    ``crop`` None: the centred square of :meth:`CropBox.centered` (sync's geometry). ``size`` None:
    no resize. ``passthrough``: the frame as decoded (RGB), untouched.
    """

    size: int | None = None
    crop: CropBox | None = None
    passthrough: bool = False

    def box(self, width: int, height: int) -> CropBox:
        return self.crop if self.crop is not None else CropBox.centered(width, height)

    def output_hw(self, width: int, height: int) -> tuple[int, int]:
        if self.passthrough:
            return height, width
        side = self.size or self.box(width, height).side
        return side, side


def parse_crop(text: str) -> CropBox | None:
    """``--crop center`` (None: sync's centred square) or ``X0,Y0,SIDE`` in full-frame pixels."""
    if text in ("center", "centre"):
        return None
    try:
        x0, y0, side = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(
            f"--crop {text!r} is not 'center' or X0,Y0,SIDE", hint="e.g. --crop 420,0,1080"
        ) from exc
    if x0 < 0 or y0 < 0 or side < 1:
        raise ConfigError(f"--crop {text!r}: offsets must be >= 0 and the side >= 1")
    return CropBox(x0=x0, y0=y0, side=side)


class FrameConverter:
    """Decoded frames → uint8 RGB arrays by :class:`FramePrep` (one filter graph per frame format)."""

    def __init__(self, prep: FramePrep, path: Path | None = None):
        self.prep = prep
        self.path = path
        self._graph: av.filter.Graph | None = None
        self._key: tuple[int, int, str] | None = None

    def __call__(self, frame: av.VideoFrame) -> np.ndarray:
        prep = self.prep
        box = prep.box(frame.width, frame.height)
        whole = box.x0 == 0 and box.y0 == 0 and box.side == frame.width == frame.height
        if prep.passthrough or (whole and prep.size in (None, frame.width)):
            return frame.to_ndarray(format="rgb24")
        if box.x0 + box.side > frame.width or box.y0 + box.side > frame.height:
            raise InputError(
                f"crop {box.x0},{box.y0},{box.side} does not fit {frame.width}×{frame.height} frames",
                path=self.path,
            )
        key = (frame.width, frame.height, frame.format.name)
        if self._graph is None or self._key != key:
            self._graph = crop_resize_graph(frame, box, prep.size or box.side, Fraction(1, 1000))
            self._key = key
        self._graph.push(frame)
        return self._graph.pull().to_ndarray()


class VideoFrameReader:
    """Frames of one camera of a dataset by row, decoded by timestamp and prepared (:class:`FramePrep`).

    One decoder per video file is kept open; rows are read in any order (forward is fastest).
    """

    def __init__(self, dataset: LeRobotDir, key: str, prep: FramePrep = FramePrep(passthrough=True)):
        if key not in dataset.video_keys:
            raise InputError(
                f"has no video feature {key!r}",
                path=dataset.root,
                hint=f"video features: {', '.join(dataset.video_keys) or 'none'}",
            )
        self.dataset, self.key, self.prep = dataset, key, prep
        self._decoders: dict[Path, TimestampDecoder] = {}
        self._converter = FrameConverter(prep)

    def close(self) -> None:
        for decoder in self._decoders.values():
            decoder.close()
        self._decoders.clear()

    def frame_hw(self) -> tuple[int, int]:
        """(height, width) of the frames this reader returns."""
        shape = self.dataset.features[self.key]["shape"]
        return self.prep.output_hw(int(shape[1]), int(shape[0]))

    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames of rows ``start:stop`` as (n, H, W, 3) uint8."""
        return self.read_rows(np.arange(start, stop))

    def read_rows(self, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows, dtype=np.int64)
        height, width = self.frame_hw()
        out = np.empty((len(rows), height, width, 3), dtype=np.uint8)
        if not len(rows):
            return out
        ds = self.dataset
        episodes = ds.episode_of_row(rows)
        order = np.argsort(rows, kind="stable")
        lo, hi = int(rows.min()), int(rows.max()) + 1
        stamps = ds.timestamps(lo, hi)
        for ep in np.unique(episodes[order]):
            sel = order[episodes[order] == ep]
            span = ds.episodes[int(ep)].videos[self.key]
            path = ds.video_path(self.key, span)
            decoder = self._decoders.get(path)
            if decoder is None:
                decoder = self._decoders[path] = TimestampDecoder(path)
            self._converter.path = path
            times = [span.from_timestamp + float(stamps[r - lo]) for r in rows[sel]]
            for i, frame in zip(sel, decoder.frames_at(times), strict=True):
                out[i] = self._converter(frame)
        return out


# ---------------------------------------------------------------------- writing videos
def check_vcodec(vcodec: str) -> str:
    """The FFmpeg encoder for ``--vcodec`` (LeRobot's names), if this PyAV build has it."""
    encoder = VIDEO_CODECS.get(vcodec)
    if encoder is None:
        raise ConfigError(f"unknown --vcodec {vcodec!r}", hint=f"choose one of {', '.join(VIDEO_CODECS)}")
    try:
        av.codec.Codec(encoder, "w")
    except Exception as exc:  # PyAV raises UnknownCodecError or ValueError by version
        raise ConfigError(
            f"this PyAV/FFmpeg build has no {encoder} encoder for --vcodec {vcodec}",
            hint="try --vcodec h264",
        ) from exc
    return encoder


def check_frame_size(vcodec: str, width: int, height: int) -> None:
    """Refuse frames an encoder cannot take (before anything is written)."""
    if vcodec == "hevc" and min(width, height) < HEVC_MIN_SIDE_PX:
        raise ConfigError(
            f"--vcodec hevc cannot encode {width}×{height} frames (libx265 needs at least "
            f"{HEVC_MIN_SIDE_PX} px a side)",
            hint="use --vcodec h264 or libsvtav1",
        )
    if min(width, height) < 2 or width % 2 or height % 2:
        raise ConfigError(f"{width}×{height} frames cannot be encoded as yuv420p (sides must be even)")


def encoder_options(vcodec: str, crf: int, gop: int) -> dict[str, str]:
    """LeRobot's options (``g``, ``crf``, svtav1 ``preset 12``) with B-frames off, so that every
    packet's decode time equals its presentation time and episodes can be joined by shifting both."""
    options = {"g": str(gop), "crf": str(crf)}
    if vcodec == "h264":
        options["bf"] = "0"
    elif vcodec == "hevc":
        options["x265-params"] = X265_PARAMS
    elif vcodec == "libsvtav1":
        options["preset"] = "12"
    return options


class VideoEncoder:
    """Encodes RGB frames at a constant frame rate into an mp4 (frame ``i`` at ``i / fps``)."""

    def __init__(self, path: Path, *, fps: int, width: int, height: int, vcodec: str, crf: int, gop: int):
        check_frame_size(vcodec, width, height)
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration otherwise
        self.path = path
        self.frames = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream(
            check_vcodec(vcodec), rate=fps, options=encoder_options(vcodec, crf, gop)
        )
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"

    def encode(self, frames: np.ndarray) -> None:
        for image in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            for packet in self._stream.encode(frame):
                self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def join_videos(parts: Sequence[Path], out: Path, fps: int) -> list[tuple[float, float]]:
    """Join episode videos into one mp4 by remuxing (no re-encode): part ``k`` starts where the
    frames before it end. Returns each part's ``(from_timestamp, to_timestamp)`` in the joined file.

    The parts come from :class:`VideoEncoder` (same codec, size and rate, no B-frames): their packets
    are copied with times shifted by the frames before them.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.mp4")
    spans = []
    frames_before = 0
    with av.open(str(tmp), "w", format="mp4") as output:
        stream_out = None
        for part in parts:
            with av.open(str(part)) as source:
                stream_in = source.streams.video[0]
                if stream_out is None:
                    stream_out = output.add_stream_from_template(stream_in, opaque=True)
                tb = Fraction(stream_in.time_base)
                shift = int(round(Fraction(frames_before, fps) / tb))
                n = 0
                for packet in source.demux(stream_in):
                    if packet.size == 0 or packet.pts is None:
                        continue
                    packet.pts += shift
                    packet.dts = packet.pts if packet.dts is None else packet.dts + shift
                    packet.stream = stream_out
                    output.mux(packet)
                    n += 1
            spans.append((frames_before / fps, (frames_before + n) / fps))
            frames_before += n
    os.replace(tmp, out)
    return spans


def video_info(path: Path) -> dict[str, Any]:
    """The ``info`` entry of a video feature (LeRobot's ``get_video_info``)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {
            "video.height": stream.height,
            "video.width": stream.width,
            "video.codec": stream.codec.canonical_name,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(stream.base_rate),
            "video.channels": 3,
            "has_audio": bool(container.streams.audio),
        }


__all__ = [
    "CODEBASE_VERSION",
    "DEFAULT_FEATURES",
    "FELT_META_PATH",
    "TIMESTAMP_TOLERANCE_S",
    "Episode",
    "FrameConverter",
    "FramePrep",
    "LeRobotDir",
    "TimestampDecoder",
    "VideoEncoder",
    "VideoFrameReader",
    "VideoSpan",
    "check_frame_size",
    "check_vcodec",
    "data_schema",
    "from_arrow",
    "is_lerobot_dataset",
    "join_videos",
    "new_info",
    "parse_crop",
    "read_felt_meta",
    "read_tasks",
    "to_arrow",
    "video_info",
    "write_tasks",
]
