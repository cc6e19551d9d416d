"""Training data for the generator: replay-buffer frames split by episode, batched, augmented.

Read → transform in worker processes → the training step:

* :func:`split_by_episode` checks the stores (paired ``camera0_rgb`` (H,W,3) uint8 and
  ``camera0_tactile`` (12,64) frames) and splits their episodes 80/20 with a seeded permutation
  (supplement "Generator Training and Test Data": an 80/20 train/evaluation split), or takes whole
  validation stores. With several wrist cameras (UMI's ``camera{i}_rgb`` / ``camera{i}_tactile``,
  :func:`training_cameras`) it pools every camera's pairs for the one generator; an episode goes
  to train or validation with all its cameras.
* :class:`BatchPlan` decides each batch's frames from ``(seed, epoch)`` alone, so an interrupted run
  resumes on exactly the batches it would have seen, and each batch carries its own augmentation
  seed, so the result does not depend on which worker decodes it.
* :class:`TactileBatches` is the dataset the workers run: it reads a whole batch with one
  row-selection read per key (JPEG-XL / Blosc chunks decoded in the worker), preprocesses it with
  the encoder's :func:`~feltcli.model.encoder.preprocess_images` (validity mask, resize, ImageNet
  normalisation: the same code ``felt augment`` uses) and augments it
  (:func:`feltcli.train.image_augment.augment_images`).
  Memory is bounded by the batch: nothing holds more than ``prefetch × workers`` batches.
* A **decoded-frame cache** (:func:`decode_frames`, opt-in with a memory limit: train setting
  ``frame_cache_gib``) decodes and preprocesses every frame of a split once into memory, so epochs
  after the first skip the JPEG-XL decode and the resize; the batches hold the same values.
* With a **feature cache** (:mod:`feltcli.train.feature_cache`) the batches hold the frozen encoder's
  cached tokens instead of images.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zarr
from torch import Tensor
from torch.utils.data import DataLoader, Dataset, Sampler

from feltcli.base.cameras import camera_of, cameras_with, key_for_camera
from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, TACTILE_SHAPE
from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.base.stop_signals import ignore_stop_signals
from feltcli.lerobot.readers import Readable, open_readable
from feltcli.model.encoder import preprocess_images
from feltcli.train.feature_cache import (
    FEATURE_CACHE_ATTR,
    FEATURE_CACHE_CHUNK_BYTES,
    FeatureCachePlan,
    build_feature_cache,
    encode_feature_cache_rows,
    encoder_fingerprint,
    feature_cache_path,
    finish_feature_cache,
    open_feature_cache,
    plan_feature_cache,
    read_cache_rows,
)
from feltcli.train.image_augment import ImageAugmentConfig, augment_images, denormalise, normalise


# ---------------------------------------------------------------------------------- frames and split
@dataclass(frozen=True)
class StoreInfo:
    path: Path
    n_episodes: int
    n_steps: int
    frame_shape: tuple[int, ...]


def check_training_store(path: str | os.PathLike[str], rgb_key: str, tactile_key: str) -> StoreInfo:
    """Check that a store holds paired RGB frames and 12×64 tactile images; :class:`InputError` if not."""
    path = Path(path)
    with open_readable(path) as rb:
        keys = rb.keys()
        for key in (rgb_key, tactile_key):
            if key not in keys:
                raise InputError(
                    f"has no key {key!r} (keys: {', '.join(keys) or 'none'})",
                    path=path,
                    hint="felt train needs paired RGB and tactile data, e.g. a store written by `felt sync`",
                )
        shape, dtype = rb.row_shape(rgb_key), rb.dtype(rgb_key)
        if len(shape) != 3 or shape[-1] != 3 or dtype != np.uint8:
            raise InputError(f"{rgb_key} rows are {dtype} {shape}, expected (H, W, 3) uint8 RGB", path=path)
        tshape, tdtype = rb.row_shape(tactile_key), rb.dtype(tactile_key)
        if tshape != TACTILE_SHAPE or tdtype.kind != "f":
            raise InputError(
                f"{tactile_key} rows are {tdtype} {tshape}, "
                f"expected float {TACTILE_SHAPE} (left | right pads)",
                path=path,
            )
        if rb.n_episodes == 0:
            raise InputError("has no episodes", path=path)
        return StoreInfo(path=path, n_episodes=rb.n_episodes, n_steps=rb.n_steps, frame_shape=shape)


@dataclass(frozen=True)
class CameraKeys:
    """One wrist camera's training pair: the RGB key a frame is read from and its tactile target."""

    camera: int
    rgb_key: str
    tactile_key: str


def training_cameras(
    stores: Sequence[str | os.PathLike[str]],
    cameras: Sequence[int] | None = None,
    *,
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
) -> tuple[tuple[CameraKeys, ...], tuple[int, ...]]:
    """The cameras a run trains on, and those it skips (RGB but no tactile in some store).

    ``cameras`` None with the default keys: every camera with both ``camera{i}_rgb`` and
    ``camera{i}_tactile`` in every store (a single-camera store: camera 0 alone, as before).
    ``cameras`` None with other keys: that one pair. Named cameras: ``rgb_key`` / ``tactile_key``
    for each (``camera0_tactile`` → ``camera1_tactile``); a named camera a store lacks is refused
    by :func:`check_training_store`.
    """
    if cameras is not None:
        if not cameras:
            raise ConfigError("no camera to train on (cameras is empty)")
        try:
            pairs = tuple(
                CameraKeys(c, key_for_camera(rgb_key, c), key_for_camera(tactile_key, c)) for c in cameras
            )
        except ValueError as exc:
            raise ConfigError(str(exc), hint="name keys camera{i}_... to train on several cameras") from exc
        return pairs, ()
    if (rgb_key, tactile_key) != (DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY):
        return (CameraKeys(camera_of(rgb_key) or 0, rgb_key, tactile_key),), ()
    key_sets = []
    for path in stores:
        with open_readable(Path(path)) as rb:
            key_sets.append(set(rb.keys()))
    paired = [set(cameras_with(keys, "rgb")) & set(cameras_with(keys, "tactile")) for keys in key_sets]
    found = sorted(set.intersection(*paired)) if paired else []
    with_rgb = set().union(*(cameras_with(keys, "rgb") for keys in key_sets)) if key_sets else set()
    skipped = tuple(sorted(with_rgb - set(found)))
    if not found:  # check_training_store names what camera 0 lacks
        return (CameraKeys(0, rgb_key, tactile_key),), ()
    pairs = tuple(CameraKeys(c, key_for_camera(rgb_key, c), key_for_camera(tactile_key, c)) for c in found)
    return pairs, skipped


@dataclass
class FrameSet:
    """The frames of one split: for each frame, which store, which row and which camera.

    ``cameras`` empty: one pair, the keys the dataset is given (``camera_index`` all 0). Frames run
    camera by camera, each camera's in episode order.
    """

    stores: tuple[Path, ...]
    store_index: np.ndarray  # (N,) int32
    rows: np.ndarray  # (N,) int64
    episodes: list[tuple[int, int]]  # (store index, episode index), in split order
    cameras: tuple[CameraKeys, ...] = ()
    camera_index: np.ndarray | None = None  # (N,) int32 into cameras; None: all camera 0

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def n_cameras(self) -> int:
        return max(1, len(self.cameras))

    def camera_of_frames(self) -> np.ndarray:
        """(N,) int32: each frame's position in ``cameras`` (0 with one pair)."""
        if self.camera_index is None:
            return np.zeros(len(self.rows), np.int32)
        return self.camera_index

    @classmethod
    def from_episodes(
        cls,
        stores: Sequence[Path],
        episodes: Sequence[tuple[int, int]],
        cameras: Sequence[CameraKeys] = (),
    ) -> FrameSet:
        ordered = sorted(episodes)
        store_index: list[np.ndarray] = []
        rows: list[np.ndarray] = []
        buffers: dict[int, Readable] = {}
        try:
            for s, e in ordered:
                if s not in buffers:
                    buffers[s] = open_readable(stores[s])
                sl = buffers[s].episode_slice(e)
                rows.append(np.arange(sl.start, sl.stop, dtype=np.int64))
                store_index.append(np.full(sl.stop - sl.start, s, dtype=np.int32))
        finally:
            for rb in buffers.values():
                rb.close()
        one_store_index = np.concatenate(store_index) if store_index else np.zeros(0, np.int32)
        one_rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        if len(cameras) <= 1:
            return cls(
                stores=tuple(stores),
                store_index=one_store_index,
                rows=one_rows,
                episodes=list(ordered),
                cameras=tuple(cameras),
            )
        n = len(one_rows)
        return cls(
            stores=tuple(stores),
            store_index=np.tile(one_store_index, len(cameras)),
            rows=np.tile(one_rows, len(cameras)),
            episodes=list(ordered),
            cameras=tuple(cameras),
            camera_index=np.repeat(np.arange(len(cameras), dtype=np.int32), n),
        )

    def describe(self) -> dict[str, list[int]]:
        """{store path: [episode indices]} for the run's resolved config."""
        out: dict[str, list[int]] = {}
        for s, e in self.episodes:
            out.setdefault(str(self.stores[s]), []).append(int(e))
        return out


def split_by_episode(
    train_stores: Sequence[str | os.PathLike[str]],
    *,
    val_stores: Sequence[str | os.PathLike[str]] = (),
    val_fraction: float = 0.2,
    seed: int = 0,
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    cameras: Sequence[int] | None = None,
) -> tuple[FrameSet, FrameSet, tuple[int, ...]]:
    """Train and validation frames, split by whole episodes; also returns the stored frame shape.

    Without ``val_stores`` the episodes of all stores are pooled and ``round(val_fraction · E)``
    of them (at least one) chosen by a permutation seeded with ``seed`` go to validation. The
    frames are every episode's frames of each camera :func:`training_cameras` picks (``cameras``);
    the split is of episodes, so an episode's cameras all go the same way.
    """
    train_paths = [Path(p).resolve() for p in train_stores]
    val_paths = [Path(p).resolve() for p in val_stores]
    if not train_paths:
        raise ConfigError("no training store given")
    overlap = sorted(set(map(str, train_paths)) & set(map(str, val_paths)))
    if overlap:
        raise ConfigError(f"{overlap[0]} is both a training and a validation store")
    if len(set(train_paths)) != len(train_paths) or len(set(val_paths)) != len(val_paths):
        raise ConfigError("a store is listed twice")
    all_paths = train_paths + val_paths
    pairs, _ = training_cameras(all_paths, cameras, rgb_key=rgb_key, tactile_key=tactile_key)
    infos = [check_training_store(p, pairs[0].rgb_key, pairs[0].tactile_key) for p in all_paths]
    first = infos[0]
    other = next((i for i in infos if i.frame_shape != first.frame_shape), None)
    if other is not None:
        raise InputError(
            f"{pairs[0].rgb_key} frames are {other.frame_shape} here but {first.frame_shape} in {first.path}",
            path=other.path,
            hint="train on stores synced at the same frame size",
        )
    for pair in pairs[1:]:
        for path in all_paths:
            info = check_training_store(path, pair.rgb_key, pair.tactile_key)
            if info.frame_shape != first.frame_shape:
                raise InputError(
                    f"{pair.rgb_key} frames are {info.frame_shape} but {pairs[0].rgb_key} frames are "
                    f"{first.frame_shape} in {first.path}",
                    path=path,
                    hint="one generator trains on every camera: sync the cameras at the same frame size",
                )
    stores = train_paths + val_paths
    n_train_stores = len(train_paths)
    pooled = [(s, e) for s in range(n_train_stores) for e in range(infos[s].n_episodes)]
    if val_paths:
        train_eps = pooled
        val_eps = [(s, e) for s in range(n_train_stores, len(stores)) for e in range(infos[s].n_episodes)]
    else:
        if not 0 < val_fraction < 1:
            raise ConfigError(f"val_fraction must be between 0 and 1 (got {val_fraction})")
        if len(pooled) < 2:
            raise InputError(
                f"only {len(pooled)} episode: cannot split by episode",
                path=train_paths[0],
                hint="record more episodes or pass a validation store with --val",
            )
        n_val = min(len(pooled) - 1, max(1, round(val_fraction * len(pooled))))
        order = np.random.default_rng(seed).permutation(len(pooled))
        val_eps = [pooled[i] for i in order[:n_val]]
        train_eps = [pooled[i] for i in order[n_val:]]
    return (
        FrameSet.from_episodes(stores, train_eps, pairs),
        FrameSet.from_episodes(stores, val_eps, pairs),
        infos[0].frame_shape,
    )


# ---------------------------------------------------------------------------------- batches
@dataclass(frozen=True)
class BatchRequest:
    """One batch to load: positions in a :class:`FrameSet` and the augmentation seed (None: none).

    In a multi-process run a request is one rank's slice of a global batch: its frames are
    frames ``offset …`` of a batch of ``global_size`` (None: the request is the whole batch), so
    augmentation draws the global batch's random parameters and takes the slice.
    """

    frames: np.ndarray
    seed: int | None
    offset: int = 0
    global_size: int | None = None


SHARDS = ("frames", "batches")


class BatchPlan(Sampler[BatchRequest]):
    """The batches of one epoch, a pure function of ``(seed, epoch)``.

    Training plans shuffle and drop the last partial batch (unless the split is smaller than one
    batch); validation plans keep frame order (contiguous reads) and every frame.
    ``start_batch`` skips the batches an interrupted run already trained on.

    With ``world_size`` > 1 the plan is rank ``rank``'s part of the single-process plan:
    ``shard="frames"`` (training) gives every rank its contiguous slice of each global batch
    (``batch_size / world_size`` frames; the global batch must divide evenly, so each rank's mean
    loss weighs the same); ``shard="batches"`` (validation) gives every rank a contiguous block of
    whole batches. Either way the ranks together see exactly the frames of one process.
    """

    def __init__(
        self,
        n_frames: int,
        batch_size: int,
        *,
        shuffle: bool,
        seed: int = 0,
        epoch: int = 0,
        start_batch: int = 0,
        augment: bool = False,
        rank: int = 0,
        world_size: int = 1,
        shard: str = "frames",
    ):
        if batch_size < 1:
            raise ConfigError(f"batch size must be at least 1 (got {batch_size})")
        if shard not in SHARDS or not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} of {world_size}, shard {shard!r}: not a valid part of a plan")
        if world_size > 1 and shard == "frames":
            check_global_batch(n_frames, batch_size, world_size, shuffle=shuffle)
        self.n_frames, self.batch_size = n_frames, batch_size
        self.shuffle, self.seed, self.epoch = shuffle, seed, epoch
        self.start_batch, self.augment = start_batch, augment
        self.rank, self.world_size, self.shard = rank, world_size, shard

    @staticmethod
    def batches_per_epoch(n_frames: int, batch_size: int, *, shuffle: bool) -> int:
        if n_frames == 0:
            return 0
        if shuffle and n_frames >= batch_size:
            return n_frames // batch_size
        return math.ceil(n_frames / batch_size)

    def _batch_indices(self) -> range:
        total = self.batches_per_epoch(self.n_frames, self.batch_size, shuffle=self.shuffle)
        if self.world_size > 1 and self.shard == "batches":
            lo, hi = rank_block(total, self.rank, self.world_size)
            return range(max(lo, self.start_batch), hi)
        return range(self.start_batch, total)

    def __len__(self) -> int:
        return len(self._batch_indices())

    def __iter__(self) -> Iterator[BatchRequest]:
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(self.n_frames)
        else:
            order = np.arange(self.n_frames)
        for b in self._batch_indices():
            seed = None
            if self.augment:
                seed = int(np.random.default_rng([self.seed, self.epoch, b, 1]).integers(2**62))
            frames = order[b * self.batch_size : (b + 1) * self.batch_size]
            if self.world_size > 1 and self.shard == "frames":
                per_rank = len(frames) // self.world_size
                offset = self.rank * per_rank
                yield BatchRequest(frames[offset : offset + per_rank], seed, offset, len(frames))
            else:
                yield BatchRequest(frames=frames, seed=seed)


def rank_block(n: int, rank: int, world_size: int) -> tuple[int, int]:
    """Items ``[lo, hi)`` of ``n`` that rank ``rank`` owns: contiguous, sizes differing by at most one."""
    return rank * n // world_size, (rank + 1) * n // world_size


def check_global_batch(n_frames: int, batch_size: int, world_size: int, *, shuffle: bool = True) -> None:
    """Refuse a global batch that ``world_size`` ranks cannot split into equal slices.

    Equal slices make DDP's average of the ranks' gradients the gradient of the global batch.
    """
    if batch_size % world_size:
        raise ConfigError(
            f"batch size {batch_size} is not divisible by the {world_size} processes of this run",
            hint=f"the batch size is the global batch, split evenly across processes: use a multiple "
            f"of {world_size} (e.g. --batch-size {max(world_size, batch_size // world_size * world_size)})",
        )
    if shuffle and 0 < n_frames < batch_size:
        raise ConfigError(
            f"the training split has {n_frames} frames, fewer than one global batch of {batch_size}",
            hint="use a smaller --batch-size (a multiple of the number of processes) or more data",
        )


def read_rows(buffer: Readable, key: str, rows: np.ndarray) -> np.ndarray:
    """Rows ``rows`` (any order) of a key, with one selection read per call.

    ``ReplayBuffer`` reads contiguous ranges only, and zarr's per-call overhead would dominate a
    batch of random rows read one by one. Until it offers a row-selection
    read, this uses zarr's orthogonal selection on the array the buffer hands out for a complete
    key (the layout knowledge stays in ``ReplayBuffer``).
    """
    rows = np.asarray(rows, dtype=np.int64)
    own = getattr(buffer, "read_rows", None)
    if callable(own):
        return np.asarray(own(key, rows))
    if rows.size and (rows.min() < 0 or rows.max() >= buffer.n_steps):
        raise StoreError(f"rows outside 0..{buffer.n_steps - 1} requested from {key!r}", path=buffer.path)
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    unique, inverse = np.unique(sorted_rows, return_inverse=True)
    data = np.asarray(buffer._readable(key).oindex[unique])
    out = np.empty((len(rows), *data.shape[1:]), dtype=data.dtype)
    out[order] = data[inverse]
    return out


@dataclass(frozen=True)
class DecodedFrames:
    """Every frame of one :class:`FrameSet` in memory, in its order: what :class:`TactileBatches`
    would read and preprocess for it (:func:`decode_frames`)."""

    images: Tensor  # (N, 3, S, S) float32, preprocessed (mask, resize, ImageNet normalisation)
    tactile: Tensor  # (N, 12, 64) float32


def decoded_frames_bytes(n_frames: int, img_size: int) -> int:
    """Memory :func:`decode_frames` takes for ``n_frames`` frames at the encoder's input size."""
    return n_frames * (3 * img_size * img_size + TACTILE_SHAPE[0] * TACTILE_SHAPE[1]) * 4


class TactileBatches(Dataset):
    """Loads a :class:`BatchRequest`: images (or cached tokens) and tactile targets.

    Returns ``{"images": (B, 3, S, S) float32}`` (or ``{"tokens": (B, T, D) float32}`` with a
    feature cache) and ``{"tactile": (B, 12, 64) float32}``. Stores are opened lazily in each
    process (a zarr handle is not shared across a fork). Each frame is read from its camera's keys
    (the frame set's ``cameras``; without them ``rgb_key`` / ``tactile_key``); ``feature_caches``
    lists one cache per store for each camera in turn.
    """

    def __init__(
        self,
        frames: FrameSet,
        *,
        img_size: int,
        rgb_key: str = DEFAULT_RGB_KEY,
        tactile_key: str = DEFAULT_TACTILE_KEY,
        validity_mask: np.ndarray | None = None,
        augment: ImageAugmentConfig | None = None,
        feature_caches: Sequence[Path] | None = None,
        decoded: DecodedFrames | None = None,
    ):
        if decoded is not None and (feature_caches is not None or len(decoded.images) != len(frames)):
            raise ValueError("decoded frames are for image batches of the same FrameSet")
        self.frames = frames
        self.decoded = decoded
        self.img_size = img_size
        self.rgb_key, self.tactile_key = rgb_key, tactile_key
        self.validity_mask = validity_mask
        self.augment = augment if augment is not None and augment.enabled else None
        self.feature_caches = None if feature_caches is None else tuple(Path(p) for p in feature_caches)
        self._pid: int | None = None
        self._buffers: dict[int, Readable] = {}
        self._caches: dict[int, zarr.Array] = {}

    def __len__(self) -> int:
        return len(self.frames)

    def _buffer(self, s: int) -> Readable:
        if self._pid != os.getpid():
            self._pid, self._buffers, self._caches = os.getpid(), {}, {}
        if s not in self._buffers:
            self._buffers[s] = open_readable(self.frames.stores[s])
        return self._buffers[s]

    def _cache(self, source: int) -> zarr.Array:
        """The feature cache of ``source`` (camera position × number of stores + store)."""
        self._buffer(source % len(self.frames.stores))  # resets per process
        if source not in self._caches:
            assert self.feature_caches is not None
            self._caches[source] = open_feature_cache(self.feature_caches[source])
        return self._caches[source]

    def _keys(self, camera: int) -> tuple[str, str]:
        """The RGB and tactile keys of the frame set's camera ``camera`` (its position)."""
        if not self.frames.cameras:
            return self.rgb_key, self.tactile_key
        pair = self.frames.cameras[camera]
        return pair.rgb_key, pair.tactile_key

    def __getitem__(self, request: BatchRequest) -> dict[str, Tensor]:
        positions = np.asarray(request.frames)
        if self.decoded is not None:
            index = torch.from_numpy(positions.astype(np.int64))
            return self._augmented(self.decoded.images[index], self.decoded.tactile[index], request)
        n_stores = len(self.frames.stores)
        # a source is one camera of one store; feature caches are listed camera by camera
        source = self.frames.camera_of_frames()[positions].astype(np.int64) * n_stores
        source += self.frames.store_index[positions]
        rows = self.frames.rows[positions]
        tactile = np.empty((len(positions), *TACTILE_SHAPE), np.float32)
        visual: np.ndarray | None = None
        for src in np.unique(source):
            sel = np.nonzero(source == src)[0]
            camera, s = divmod(int(src), n_stores)
            rgb_key, tactile_key = self._keys(camera)
            buffer = self._buffer(s)
            tactile[sel] = read_rows(buffer, tactile_key, rows[sel])
            if self.feature_caches is not None:
                block = read_cache_rows(self._cache(int(src)), rows[sel])
            else:
                block = read_rows(buffer, rgb_key, rows[sel])
            if visual is None:
                visual = np.empty((len(positions), *block.shape[1:]), block.dtype)
            visual[sel] = block
        assert visual is not None
        out = {"tactile": torch.from_numpy(tactile)}
        if self.feature_caches is not None:
            out["tokens"] = torch.from_numpy(visual).float()
            return out
        images = preprocess_images(visual, self.img_size, validity_mask=self.validity_mask)
        return self._augmented(images, out["tactile"], request)

    def _augmented(self, images: Tensor, tactile: Tensor, request: BatchRequest) -> dict[str, Tensor]:
        out = {"tactile": tactile}
        if self.augment is not None and request.seed is not None:
            generator = torch.Generator().manual_seed(request.seed)
            images = normalise(
                augment_images(
                    denormalise(images),
                    self.augment,
                    generator,
                    offset=request.offset,
                    global_size=request.global_size,
                )
            )
        out["images"] = images.contiguous()
        return out


def decode_frames(
    batches: TactileBatches, *, block_rows: int = 256, progress: Callable[[int, int], None] | None = None
) -> DecodedFrames:
    """Every frame of ``batches`` read and preprocessed once, through its own batch reads (blocks of
    ``block_rows`` consecutive positions, no augmentation), so a batch taken from the result equals
    the batch it would read. ``progress(done, total)`` after each block."""
    n = len(batches)
    images = torch.empty((n, 3, batches.img_size, batches.img_size), dtype=torch.float32)
    tactile = torch.empty((n, *TACTILE_SHAPE), dtype=torch.float32)
    for lo in range(0, n, block_rows):
        hi = min(n, lo + block_rows)
        batch = batches[BatchRequest(np.arange(lo, hi), seed=None)]
        images[lo:hi], tactile[lo:hi] = batch["images"], batch["tactile"]
        if progress is not None:
            progress(hi, n)
    return DecodedFrames(images=images, tactile=tactile)


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)  # workers decode and preprocess; the training step owns the cores
    # Ctrl-C, SIGTERM and SIGUSR1 are the training process's to handle (finish the step, save,
    # stop); a worker killed by one (a scheduler signals every process of the job) would make the
    # loader fail instead. The training process ends its workers itself.
    ignore_stop_signals()


def make_loader(
    dataset: TactileBatches,
    plan: BatchPlan,
    *,
    num_workers: int = 0,
    prefetch_batches: int = 2,
    pin_memory: bool = False,
) -> DataLoader:
    """A DataLoader whose items are whole batches (``batch_size=None``: the plan yields batches)."""
    kwargs: dict[str, Any] = {}
    if num_workers > 0:
        kwargs = {"prefetch_factor": max(1, prefetch_batches), "worker_init_fn": _worker_init}
    return DataLoader(
        dataset, batch_size=None, sampler=plan, num_workers=num_workers, pin_memory=pin_memory, **kwargs
    )


_DEPRECATED = {"AugmentConfig": ImageAugmentConfig, "inspect_store": check_training_store}
"""feltcli 0.2 names, kept for one release: ``AugmentConfig`` read like ``felt augment``'s config and
``inspect_store`` like :func:`feltcli.store.inspection.inspect_store`."""


def __getattr__(name: str) -> Any:
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        warnings.warn(
            f"feltcli.train.data.{name} is now {new.__module__}.{new.__name__}; "
            "the old name goes away in 0.3",
            DeprecationWarning,
            stacklevel=2,
        )
        return new
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEFAULT_RGB_KEY",
    "DEFAULT_TACTILE_KEY",
    "FEATURE_CACHE_ATTR",
    "FEATURE_CACHE_CHUNK_BYTES",
    "SHARDS",
    "TACTILE_SHAPE",
    "BatchPlan",
    "BatchRequest",
    "CameraKeys",
    "DecodedFrames",
    "FeatureCachePlan",
    "FrameSet",
    "ImageAugmentConfig",
    "StoreInfo",
    "TactileBatches",
    "augment_images",
    "build_feature_cache",
    "check_global_batch",
    "check_training_store",
    "decode_frames",
    "decoded_frames_bytes",
    "denormalise",
    "encode_feature_cache_rows",
    "encoder_fingerprint",
    "feature_cache_path",
    "finish_feature_cache",
    "make_loader",
    "normalise",
    "plan_feature_cache",
    "rank_block",
    "read_rows",
    "split_by_episode",
    "training_cameras",
]
