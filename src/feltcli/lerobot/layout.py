"""The LeRobot v3.0 dataset layout: its paths, ``meta/info.json``, the tasks table, and a dataset read
from disk (:class:`LeRobotDir`). With :mod:`~feltcli.lerobot.arrow` (the data columns),
:mod:`~feltcli.lerobot.video_decoding` and :mod:`~feltcli.lerobot.video_encoding` it is the only code
that knows the layout (read and write).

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from feltcli.base import atomic_file
from feltcli.base.contained_paths import check_no_escaping_links, check_writable
from feltcli.base.errors import InputError
from feltcli.lerobot.arrow import from_arrow, row_shape
from feltcli.lerobot.paths import (  # noqa: F401  (the layout's names, here with the rest of it)
    CHUNK_FILE,
    CODEBASE_VERSION,
    DATA_PATH,
    EPISODES_DIR,
    EPISODES_PATH,
    FELT_META_PATH,
    INFO_PATH,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_PATH,
    dataset_file,
)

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
    """A ``meta/`` JSON file as LeRobot writes them (``indent=4``, UTF-8 text kept), replaced atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_file.write_json_atomically(path, value, indent=indent, ensure_ascii=False)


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
        dataset = cls(root, info, episodes, tasks)
        for episode in episodes:  # every file the metadata names is checked before anything is read
            for key, span in episode.videos.items():
                dataset.video_path(key, span)
        return dataset

    # ------------------------------------------------------------------ metadata
    @property
    def fps(self) -> int:
        return int(self.info["fps"])

    @property
    def episode_names(self) -> list[str]:
        """The episodes' names: the replay buffer's a felt export kept (``meta/feltcli.json``'s
        ``episode_names``), else ``episode_<index>``."""
        kept = (read_felt_meta(self.root) or {}).get("episode_names")
        if isinstance(kept, list) and len(kept) == len(self.episodes):
            return [str(name) for name in kept]
        return [f"episode_{e.index}" for e in self.episodes]

    @property
    def store_fps(self) -> float | None:
        """The exact frame rate of the store a felt export came from (``info.json``'s fps is an
        integer: 29.97 is written 30), or None."""
        value = (read_felt_meta(self.root) or {}).get("store_fps")
        return float(value) if isinstance(value, int | float) else None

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
        """Every ``meta/episodes`` file with its full table (stats columns included), for a writer
        that rewrites them: refused when the dataset holds a symlink out of it
        (:meth:`check_rewritable`)."""
        self.check_rewritable()
        return [(p, pq.read_table(p)) for p in sorted((self.root / EPISODES_DIR).glob("*/*.parquet"))]

    def data_path(self, chunk: int, file: int) -> Path:
        """The data file ``(chunk, file)``; refused when ``data_path`` leads outside the dataset."""
        return dataset_file(
            self.root, self.info["data_path"], what="data_path", chunk_index=chunk, file_index=file
        )

    def video_path(self, key: str, span: VideoSpan) -> Path:
        """A camera's video file; refused when ``video_path`` (or the camera's name) leads outside."""
        return dataset_file(
            self.root,
            self.info.get("video_path"),
            what="video_path",
            video_key=key,
            chunk_index=span.chunk_index,
            file_index=span.file_index,
        )

    def data_files(self) -> list[tuple[Path, int, int]]:
        """``(path, first index, end index)`` of every data file, in index order, for a writer that
        rewrites them (``felt augment``): refused when the dataset holds a symlink out of it
        (:meth:`check_rewritable`). Reading goes through :meth:`read`, which follows links."""
        self.check_rewritable()
        return list(self._files)

    def check_rewritable(self) -> None:
        """Refuse to rewrite a dataset holding a symlink that leads outside it (a data file, a video,
        a folder): a rewrite would write through it, or hard-link a file that is not the dataset's
        into the new one. Reading such a dataset is fine (the links are the user's)."""
        for path, _, _ in self._files:
            check_writable(self.root, path, what="data file")
        check_no_escaping_links(self.root)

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


__all__ = [
    "CODEBASE_VERSION",
    "DEFAULT_FEATURES",
    "FELT_META_PATH",
    "TIMESTAMP_TOLERANCE_S",
    "Episode",
    "LeRobotDir",
    "VideoSpan",
    "is_lerobot_dataset",
    "new_info",
    "next_chunk_file",
    "read_felt_meta",
    "read_tasks",
    "write_json_atomically",
    "write_tasks",
]
