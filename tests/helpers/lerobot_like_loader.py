"""A test-only reader of LeRobot v3.0 datasets that follows LeRobot's own rules, not felt's code.

Written from ``lerobot/datasets/lerobot_dataset.py``, ``utils.py`` and ``video_utils.py`` of
lerobot 0.4.4 (``LeRobotDataset`` with ``root=``, offline), so CI checks what felt writes against what
LeRobot does without its 6 GB environment:

- ``meta/info.json``: ``codebase_version`` v3.x; features with dtype / shape / names;
- data: every ``data/*/*.parquet`` in path order is one table; each file's columns must be exactly
  the non-video features (``datasets`` casts to the declared features and refuses other columns);
  shape ``[1]`` is a scalar, 1-D a fixed-length list, 2-D to 5-D nested lists; row ``i`` has
  ``index == i`` (``hf_dataset[abs_idx]``);
- episodes: ``meta/episodes/*/*.parquet`` rows indexed by ``episode_index``; ``dataset_from_index`` /
  ``dataset_to_index`` bound the episode's rows; tasks from ``meta/tasks.parquet``'s pandas index;
- ``delta_timestamps``: indices clamped to the episode, ``<key>_is_pad`` where they fall outside;
- video frames at ``from_timestamp + timestamp``: LeRobot's pyav rule (seek to the key frame before
  the first time, decode up to the last, nearest frame) and its torchcodec rule (frame index
  ``round(t · average_fps)``); both must lie within ``tolerance_s`` (1e-4 s) or it raises.
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

TOLERANCE_S = 1e-4


class FrameTimestampError(ValueError):
    pass


def _column(array: pa.ChunkedArray, feature: dict[str, Any]) -> np.ndarray:
    shape = tuple(feature["shape"])
    array = array.combine_chunks()
    kind = array.type
    if shape == (1,):
        assert not pa.types.is_list(kind) and not pa.types.is_fixed_size_list(kind), kind
        return np.asarray(array.to_numpy(zero_copy_only=False), dtype=feature["dtype"])
    depth = 0
    while pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind) or pa.types.is_large_list(kind):
        kind = kind.value_type
        depth += 1
    assert depth == len(shape), f"{depth}-level lists for shape {shape}"
    rows = np.array(array.to_pylist(), dtype=feature["dtype"])  # nested Python lists, as datasets decodes
    assert rows.shape[1:] == shape, (rows.shape, shape)
    return rows


class LeRobotLikeDataset:
    def __init__(self, root: Path, *, delta_timestamps: dict[str, list[float]] | None = None, backend="pyav"):
        self.root = Path(root)
        self.info = json.loads((self.root / "meta/info.json").read_text())
        assert str(self.info["codebase_version"]).startswith("v3."), self.info["codebase_version"]
        self.fps = int(self.info["fps"])
        self.features = self.info["features"]
        self.video_keys = [k for k, f in self.features.items() if f["dtype"] == "video"]
        columns = [k for k, f in self.features.items() if f["dtype"] not in ("video", "image")]
        self.data: dict[str, list[np.ndarray]] = {k: [] for k in columns}
        for path in sorted((self.root / "data").glob("*/*.parquet")):
            table = pq.read_table(path)
            assert sorted(table.column_names) == sorted(columns), (path, table.column_names, columns)
            for k in columns:
                self.data[k].append(_column(table[k], self.features[k]))
        self.columns = {k: np.concatenate(v) for k, v in self.data.items()}
        self.n = len(self.columns["index"])
        assert self.n == self.info["total_frames"]
        assert (self.columns["index"] == np.arange(self.n)).all(), "index is not the row position"
        rows = []
        for path in sorted((self.root / "meta/episodes").glob("*/*.parquet")):
            rows += pq.read_table(path).to_pylist()
        self.episodes = sorted(rows, key=lambda r: r["episode_index"])
        assert [r["episode_index"] for r in self.episodes] == list(range(len(self.episodes)))
        assert len(self.episodes) == self.info["total_episodes"]
        tasks = pq.read_table(self.root / "meta/tasks.parquet")
        index_name = json.loads(tasks.schema.metadata[b"pandas"])["index_columns"][0]
        self.tasks = dict(zip(tasks["task_index"].to_pylist(), tasks[index_name].to_pylist(), strict=True))
        self.stats = json.loads((self.root / "meta/stats.json").read_text())
        self.delta_indices = None
        if delta_timestamps:
            for key, deltas in delta_timestamps.items():
                for d in deltas:
                    assert abs(d * self.fps - round(d * self.fps)) / self.fps <= TOLERANCE_S, (key, d)
            self.delta_indices = {k: [round(d * self.fps) for d in v] for k, v in delta_timestamps.items()}
        self.backend = backend

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, idx: int) -> dict[str, Any]:
        item = {k: v[idx] for k, v in self.columns.items()}
        ep_idx = int(item["episode_index"])
        ep = self.episodes[ep_idx]
        query = None
        if self.delta_indices is not None:
            start, end = ep["dataset_from_index"], ep["dataset_to_index"]
            query = {
                k: [max(start, min(end - 1, idx + d)) for d in deltas]
                for k, deltas in self.delta_indices.items()
            }
            for k, deltas in self.delta_indices.items():
                item[f"{k}_is_pad"] = np.array([(idx + d < start) or (idx + d >= end) for d in deltas])
                if k not in self.video_keys:
                    item[k] = self.columns[k][query[k]]
        for key in self.video_keys:
            if query is not None and key in query:
                stamps = [float(self.columns["timestamp"][i]) for i in query[key]]
            else:
                stamps = [float(item["timestamp"])]
            path = self.root / self.info["video_path"].format(
                video_key=key,
                chunk_index=ep[f"videos/{key}/chunk_index"],
                file_index=ep[f"videos/{key}/file_index"],
            )
            times = [ep[f"videos/{key}/from_timestamp"] + t for t in stamps]
            frames = decode_frames(path, times, backend=self.backend)
            item[key] = frames if query is not None and key in query else frames[0]
        item["task"] = self.tasks[int(item["task_index"])]
        return item


def decode_frames(path: Path, timestamps: list[float], *, backend: str = "pyav") -> np.ndarray:
    """(n, H, W, 3) uint8 frames at ``timestamps`` by LeRobot's pyav or torchcodec rule."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        tb = Fraction(stream.time_base)
        if backend == "torchcodec":
            frames = [(float(f.pts * tb), f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
            rate = float(stream.average_rate)
            picked = [frames[min(round(t * rate), len(frames) - 1)] for t in timestamps]
            loaded = np.array([p[0] for p in picked])
            images = [p[1] for p in picked]
            dist = np.abs(np.asarray(timestamps)[:, None] - loaded[None, :])
        else:
            container.seek(int(min(timestamps) / tb), stream=stream, backward=True, any_frame=False)
            loaded_list, images_all = [], []
            for frame in container.decode(stream):
                t = float(frame.pts * tb)
                loaded_list.append(t)
                images_all.append(frame.to_ndarray(format="rgb24"))
                if t >= max(timestamps):
                    break
            loaded = np.array(loaded_list)
            dist = np.abs(np.asarray(timestamps)[:, None] - loaded[None, :])
            images = images_all
    best = dist.argmin(axis=1)
    within = dist[np.arange(len(timestamps)), best] < TOLERANCE_S
    if not within.all():
        raise FrameTimestampError(f"{path}: query times {timestamps} violate the tolerance (loaded {loaded})")
    if backend == "torchcodec":
        return np.stack(images)
    return np.stack([images[i] for i in best])
