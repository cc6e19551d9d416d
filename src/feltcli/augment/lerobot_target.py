"""`felt augment` on a LeRobot v3.0 dataset: its frame source and its feature target.

Frames: the camera's video (``--camera observation.images.X``, default ``observation.images.camera0``)
decoded at ``from_timestamp + timestamp`` of every row, the nearest frame within 1e-4 s as LeRobot
reads it (:class:`feltcli.lerobot.format.VideoFrameReader`), then prepared as ``felt sync`` prepares
camera frames: square frames go to the model as they are (like a synced store's); other frames are
centre-cropped with sync's geometry (``--crop center``, or ``--crop X0,Y0,SIDE``) and area-resized
to the generator's frame size in swscale, on the decoded frame; ``--crop none`` hands frames over
as decoded.

Target: a new feature (``observation.tactile.camera0`` for ``--mode tactile``, ``…_latent`` for
``--mode latent``) in the data parquet files, ``info.json`` and ``stats.json`` (and the per-episode
``stats/<feature>/…`` columns of ``meta/episodes``), as LeRobot computes them. While the rows are
computed they go into a replay buffer inside the staging folder (``<target>.partial/feltcli_rows.zarr``,
one episode per dataset episode), so resume after ``kill -9`` and torchrun's row ranges work exactly as
for a Zarr store. When every row is there, the dataset is written anew in the staging folder (data
files rewritten with the new column, meta updated, videos and every other file hard-linked: never
re-encoded, never copied where a link can be made) and moved into place: over the dataset itself, the
old one moved aside and deleted only once the new one is there, or to ``--output NEW_DIR``.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from feltcli.augment.config import (
    AUGMENT_ATTR,
    AugmentConfig,
    ProgressCallback,
)
from feltcli.base.defaults import DEFAULT_RGB_KEY
from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.base.outputs import check_no_overlap, check_replaceable, replace_path
from feltcli.lerobot.format import (
    DEFAULT_FEATURES,
    FELT_META_PATH,
    INFO_PATH,
    STATS_PATH,
    FramePrep,
    LeRobotDir,
    VideoFrameReader,
    arrow_type,
    is_lerobot_dataset,
    lerobot_name,
    parse_crop,
    read_felt_meta,
    tactile_names,
    to_arrow,
    write_json_atomically,
)
from feltcli.lerobot.parquet_files import ParquetFileWriter
from feltcli.lerobot.stats import FeatureStats, aggregate_stats, from_json, to_json
from feltcli.store.replay_buffer import KeyWriter, ReplayBuffer

ROWS_STORE = "feltcli_rows.zarr"
ROW_INDEX_KEY = "index"
PARQUET_BATCH_ROWS = 256


def recognises(path: Path) -> bool:
    return is_lerobot_dataset(path)


def default_names(config: AugmentConfig) -> AugmentConfig:
    """Replay-buffer default names → LeRobot's: ``camera0_rgb`` → ``observation.images.camera0``, the
    key → ``observation.tactile.camera0`` (``_latent`` in latent mode) unless ``--key`` names one."""
    camera = lerobot_name(config.rgb_key) if config.rgb_key == DEFAULT_RGB_KEY else config.rgb_key
    if config.key:
        return replace(config, rgb_key=camera)
    stem = camera.removeprefix("observation.images.")
    key = f"observation.tactile.{stem}" + ("" if config.mode == "tactile" else "_latent")
    return replace(config, rgb_key=camera, key=key)


def open_format(path: Path, config: AugmentConfig) -> tuple[AugmentConfig, LeRobotFrames, LeRobotTarget]:
    dataset = LeRobotDir.open(path)
    config = default_names(config)
    frames = LeRobotFrames(dataset, config.rgb_key, config.crop)
    return config, frames, LeRobotTarget(dataset, config)


def is_felt_feature(feature: dict[str, Any] | None) -> bool:
    return isinstance(feature, dict) and isinstance(feature.get(AUGMENT_ATTR), dict)


class LeRobotFrames:
    """A camera of a LeRobot dataset, frame by row, prepared as ``felt sync`` prepares camera frames."""

    max_readers = 1  # one decoder reads the videos forward; a second would decode the same frames again

    def __init__(self, dataset: LeRobotDir, camera: str, crop: str):
        if camera not in dataset.video_keys:
            raise InputError(
                f"has no camera {camera!r}",
                path=dataset.root,
                hint=f"video features: {', '.join(dataset.video_keys) or 'none'}; choose one with --camera",
            )
        if dataset.n_frames == 0:
            raise InputError("the dataset has no frames to augment", path=dataset.root)
        self.dataset, self.camera, self.crop = dataset, camera, crop
        self._box = None if crop == "none" else parse_crop(crop)
        height, width = (int(s) for s in dataset.features[camera]["shape"][:2])
        self._camera_hw = (height, width)
        self._frame_size: int | None = None
        self._reader: VideoFrameReader | None = None

    def set_frame_size(self, size: int) -> None:
        """The generator's synced frame size: what non-square camera frames are resized to."""
        self._frame_size = size

    @property
    def prep(self) -> FramePrep:
        height, width = self._camera_hw
        if self.crop == "none" or (self._box is None and height == width):
            return FramePrep(passthrough=True)  # square frames are used as they are, like a synced store's
        return FramePrep(size=self._frame_size, crop=self._box)

    @property
    def path(self) -> Path:
        return self.dataset.root

    @property
    def n_rows(self) -> int:
        return self.dataset.n_frames

    @property
    def frame_hw(self) -> tuple[int, int]:
        height, width = self._camera_hw
        return self.prep.output_hw(width, height)

    @property
    def synced(self) -> bool:
        return True  # prepared here; the model's own preprocessing does the rest, as for a synced store

    def settings(self) -> dict[str, Any]:
        return {"crop": self.crop}

    def read(self, start: int, stop: int) -> np.ndarray:
        if self._reader is None:
            self._reader = VideoFrameReader(self.dataset, self.camera, self.prep)
        return self._reader.read(start, stop)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None


class LeRobotTarget:
    """The new feature: rows built in a replay buffer beside the dataset, then the dataset rewritten."""

    format = "lerobot"

    def __init__(self, dataset: LeRobotDir, config: AugmentConfig):
        self.dataset = dataset
        self.config = config
        self.path = Path(config.output) if config.output is not None else dataset.root
        self.stage = self.path.with_name(self.path.name + ".partial")
        self._recorded: dict[str, Any] = {}

    # ------------------------------------------------------------------ deciding
    def _published(self) -> LeRobotDir | None:
        """The dataset the key ends up in, as it is now (the output may not exist yet)."""
        if self.config.output is None:
            return self.dataset
        return LeRobotDir.open(self.path) if is_lerobot_dataset(self.path) else None

    def check(self, config: AugmentConfig) -> None:
        key, ds = config.output_key, self.dataset
        if key == config.rgb_key:
            raise ConfigError(f"--key {key!r} is the camera; choose another name")
        if config.output is not None:
            check_no_overlap(config.output, [ds.root], what="--output")
        feature = ds.features.get(key)
        if feature is not None and not is_felt_feature(feature):
            raise StoreError(
                f"already has recorded data under {key!r}; felt augment never modifies existing features",
                path=ds.root,
                hint=f"write next to it with --key {key}_generated",
            )
        if "/" in key:
            raise ConfigError(f"--key {key!r}: LeRobot feature names cannot contain '/'")
        ds.check_rewritable()  # before any row is generated, not when the new dataset is written

    def open(
        self, config: AugmentConfig, progress: ProgressCallback | None
    ) -> tuple[ReplayBuffer | None, int]:
        """The replay buffer holding the rows (created or continued), or None when the output already
        has the finished feature (``--resume`` after it was published)."""
        key = config.output_key
        stage_meta = read_felt_meta(self.stage) if self.stage.is_dir() else None
        if self.stage.exists() and (stage_meta is None or stage_meta.get("kind") != "augment"):
            raise StoreError(
                "is in the way of felt's output and was not made by felt augment", path=self.stage,
                hint="move it away; felt builds the new dataset here before moving it into place",
            )  # fmt: skip
        if stage_meta is not None and stage_meta.get("key") != key:
            raise StoreError(
                f"an unfinished felt augment of {stage_meta.get('key')!r} is here", path=self.stage,
                hint="finish it with --resume (and its --key), or delete this folder",
            )  # fmt: skip
        if stage_meta is not None and config.overwrite:
            shutil.rmtree(self.stage)
            stage_meta = None
        if stage_meta is not None:
            if not config.resume:
                raise StoreError(
                    f"feature {key!r} is partly written (an interrupted felt augment)", path=self.stage,
                    hint="pass --resume to continue it or --overwrite to start again",
                )  # fmt: skip
            if stage_meta.get("complete"):  # killed while moving the finished dataset into place
                self._recorded = stage_meta.get("augment", {})
                return None, 0
            rows = self._open_rows()
            if rows is not None:
                return rows, 0
        published = self._published()
        feature = None if published is None else published.features.get(key)
        if self.config.output is not None and published is not None and not config.resume:
            check_replaceable(
                self.path, allowed=config.overwrite, is_ours=_is_felt_dataset, kind="LeRobot dataset"
            )
        if is_felt_feature(feature):
            assert feature is not None
            if config.resume:
                self._recorded = feature[AUGMENT_ATTR]
                return None, 0
            if not config.overwrite:
                raise StoreError(
                    f"feature {key!r} already exists (written by an earlier felt augment)",
                    path=self.path,
                    hint="pass --overwrite to replace it, or --key NAME to write another",
                )
        if self.config.output is not None and published is not None and feature is None and config.resume:
            raise StoreError(
                "--output exists but holds no feature of this run", path=self.path,
                hint="pass --overwrite to replace it, or choose another --output",
            )  # fmt: skip
        return self._new_rows(key), 0

    def recorded(self) -> dict[str, Any]:
        return dict(self._recorded)

    def _rows_path(self) -> Path:
        return self.stage / ROWS_STORE

    def _open_rows(self) -> ReplayBuffer | None:
        path = self._rows_path()
        if not path.is_dir():
            return None
        rows = ReplayBuffer.open(path, "a")
        if rows.n_steps != self.dataset.n_frames or rows.n_episodes != self.dataset.n_episodes:
            rows.close()
            shutil.rmtree(path)
            return None
        return rows

    def _new_rows(self, key: str) -> ReplayBuffer:
        """The staging folder with a replay buffer of the dataset's episodes (one ``index`` key)."""
        from feltcli.base.version import __version__

        if self.stage.exists():
            shutil.rmtree(self.stage)
        self.stage.mkdir(parents=True)
        meta = {
            "feltcli_version": __version__,
            "kind": "augment",
            "source": str(self.dataset.root.resolve()),
            "key": key,
            "complete": False,
        }
        write_json_atomically(self.stage / FELT_META_PATH, meta)
        rows = ReplayBuffer.create(self._rows_path(), visible="close")
        for episode in self.dataset.episodes:
            rows.add_episode(
                {ROW_INDEX_KEY: np.arange(episode.from_index, episode.to_index, dtype=np.int64)},
                name=f"episode_{episode.index}",
            )
        rows.close()
        return ReplayBuffer.open(self._rows_path(), "a")

    # ------------------------------------------------------------------ finishing
    def finish(self, rows: ReplayBuffer, writer: KeyWriter) -> None:
        writer.finish()

    def close(self, rows: ReplayBuffer | None, key: str) -> dict[str, Any]:
        """Write the dataset with the new feature beside the target and move it into place."""
        if rows is None:
            if self.stage.is_dir() and (read_felt_meta(self.stage) or {}).get("complete"):
                self._swap()
            published = self._published()
            return {} if published is None else dict(published.features.get(key, {}))
        if key not in rows.keys():  # the rows are not all there (an interrupted run)
            rows.close()
            return {}
        feature = self._write_dataset(rows, key)
        rows.close()
        shutil.rmtree(self._rows_path())
        self._swap()
        return feature

    def _swap(self) -> None:
        replace_path(self.stage, self.path, is_lerobot_dataset)

    def _write_dataset(self, rows: ReplayBuffer, key: str) -> dict[str, Any]:
        ds, stage = self.dataset, self.stage
        attrs = rows.public_key_attrs(key)
        shape, dtype = rows.row_shape(key), rows.dtype(key)
        feature = {
            "dtype": str(dtype),
            "shape": list(shape) or [1],
            "names": tactile_names(shape),
            AUGMENT_ATTR: attrs.get(AUGMENT_ATTR, {}),
        }
        features = {k: v for k, v in ds.features.items() if k != key and k not in DEFAULT_FEATURES}
        features |= {key: feature} | {k: ds.features[k] for k in DEFAULT_FEATURES if k in ds.features}
        rewritten: set[Path] = set()
        # data files: the same files, the same rows, one column more (streamed by batches)
        for path, lo, hi in ds.data_files():
            rel = path.relative_to(ds.root)
            _add_column(path, stage / rel, key, feature, rows, lo, hi)
            rewritten.add(rel)
        # per-episode statistics of the new feature, as LeRobot computes them
        episode_stats = []
        for episode in ds.episodes:
            stats = FeatureStats()
            for lo in range(episode.from_index, episode.to_index, PARQUET_BATCH_ROWS):
                stats.add(rows.read(key, lo, min(lo + PARQUET_BATCH_ROWS, episode.to_index)))
            episode_stats.append(stats.result())
        for path, table in ds.episodes_tables():
            rel = path.relative_to(ds.root)
            table = table.drop_columns([c for c in table.column_names if c.startswith(f"stats/{key}/")])
            order = table["episode_index"].to_numpy()
            for name in episode_stats[0]:
                values = [np.asarray(episode_stats[int(i)][name]).tolist() for i in order]
                table = table.append_column(f"stats/{key}/{name}", pa.array(values))
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, stage / rel, compression="snappy")
            rewritten.add(rel)
        stats = from_json(ds.stats() or {})
        stats[key] = aggregate_stats([{key: s} for s in episode_stats])[key]
        write_json_atomically(stage / STATS_PATH, to_json(stats))
        write_json_atomically(stage / INFO_PATH, {**ds.info, "features": features})
        rewritten |= {Path(STATS_PATH), Path(INFO_PATH), Path(FELT_META_PATH)}
        _link_tree(ds.root, stage, skip=rewritten | {Path(ROWS_STORE)})
        previous = read_felt_meta(ds.root) or {}
        augments = [a for a in previous.get("augments", []) if a.get("key") != key]
        record = {
            **previous,
            **(read_felt_meta(stage) or {}),
            "augments": [*augments, {"key": key, **feature[AUGMENT_ATTR]}],
            "augment": feature[AUGMENT_ATTR],
            "complete": True,
        }
        write_json_atomically(stage / FELT_META_PATH, record)
        return feature


def _is_felt_dataset(path: Path) -> bool:
    return is_lerobot_dataset(path) and read_felt_meta(path) is not None


def _add_column(
    source: Path, dest: Path, key: str, feature: dict[str, Any], rows: ReplayBuffer, lo: int, hi: int
) -> None:
    """``dest``: the data file ``source`` (rows ``lo:hi``) with the feature's column added or replaced."""
    file = pq.ParquetFile(source)
    schema = file.schema_arrow
    if key in schema.names:
        schema = schema.remove(schema.get_field_index(key))
    schema = schema.append(pa.field(key, arrow_type(feature)))
    if file.metadata.num_rows != hi - lo:
        raise InputError(f"has {file.metadata.num_rows} rows, the episodes say {hi - lo}", path=source)
    at = lo
    with ParquetFileWriter(dest, schema, atomic=True) as writer:
        for batch in file.iter_batches(batch_size=PARQUET_BATCH_ROWS):
            table = pa.Table.from_batches([batch])
            if key in table.column_names:
                table = table.drop_columns([key])
            values = rows.read(key, at, at + table.num_rows)
            table = table.append_column(key, to_arrow(values, feature))
            writer.write(table.select(schema.names).cast(writer.schema))
            at += table.num_rows


def _link_tree(source: Path, dest: Path, *, skip: set[Path]) -> None:
    """Hard-link every file of ``source`` not in ``skip`` into ``dest`` (a copy where links fail)."""
    for file in sorted(source.rglob("*")):
        rel = file.relative_to(source)
        if file.is_dir() or rel in skip or any(p in skip for p in rel.parents):
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            target.unlink()
        try:
            os.link(file, target)
        except OSError:
            shutil.copy2(file, target)


__all__ = ["LeRobotFrames", "LeRobotTarget", "default_names", "open_format", "recognises"]
