"""The episodes of ``felt export lerobot``, each written on its own into the work area
(``OUT.partial/.feltcli-export/episode-<i>/``): one mp4 per camera, a parquet file of its rows, its
statistics, and last its ``episode.json``, which marks it complete (``--resume`` skips it).

Memory stays bounded by a block of rows and one episode's low-dimensional keys: keys with small rows
are read a whole episode at a time, the others block by block, decoded ahead in a few threads.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from feltcli.base.prefetch import Prefetch
from feltcli.lerobot.arrow import data_schema, to_arrow
from feltcli.lerobot.export_plan import Column, ExportConfig, ExportPlan, action_rows
from feltcli.lerobot.layout import DEFAULT_FEATURES, write_json_atomically
from feltcli.lerobot.parquet_files import ParquetFileWriter
from feltcli.lerobot.stats import FeatureStats, PixelStats, sample_indices, to_json
from feltcli.lerobot.video_encoding import VideoEncoder
from feltcli.store.replay_buffer import ReplayBuffer

WORK_DIR = ".feltcli-export"
SMALL_ROW_BYTES = 16 << 10
"""Keys with rows up to this size are read a whole episode at a time (state, action, tactile images)."""
READ_WORKERS = 2
"""Threads decoding the store's blocks (JPEG-XL) ahead of the encoder."""


def episode_folder(work: Path, index: int) -> Path:
    """Episode ``index``'s folder in the work area ``work`` (``OUT.partial/.feltcli-export``)."""
    return work / f"episode-{index:06d}"


class EpisodeExporter:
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
        return episode_folder(self.work, index)

    def finished(self, index: int) -> bool:
        """Whether the episode is exported; a folder a killed run left half written is removed."""
        done = (self.folder(index) / "episode.json").is_file()
        if not done and self.folder(index).exists():
            shutil.rmtree(self.folder(index))
        return done

    def export_all(
        self, tasks: list[str], on_episode: Callable[[int, int], None] | None = None
    ) -> tuple[int, int]:
        """Every episode not exported yet, in order; returns (episodes done before, frames done now).

        ``on_episode(episodes done, frames done now)`` is called after each episode this run exports.
        """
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
            if on_episode:
                on_episode(index + 1, frames_done)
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
        exporter: EpisodeExporter,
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


__all__ = ["READ_WORKERS", "SMALL_ROW_BYTES", "WORK_DIR", "EpisodeExporter", "episode_folder"]
