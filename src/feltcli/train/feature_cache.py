"""The feature cache (``felt train --cache-features``): the frozen encoder's tokens of every frame.

A run without image augmentation and with a frozen encoder sees the same tokens for a frame every
epoch, so each store's frames are encoded once into a float16 Zarr array ``(N, T, D)`` in the run
folder (``feature_cache/NN-<store>.zarr``) and the decoder trains from those tokens
(:class:`feltcli.train.data.TactileBatches` reads them). A cache belongs to one store and one encoder
(the array's attributes hold the source, the key, the encoder's weights fingerprint and the
validity mask) and is resumable: one process commits its progress in a ``rows_done`` counter,
several ranks in range markers (:mod:`feltcli.store.key_ranges`) that either kind of run finishes.
A run builds its caches with :func:`build_feature_caches`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zarr

from feltcli.base.defaults import DEFAULT_RGB_KEY
from feltcli.base.distributed import SINGLE_PROCESS, DistContext, on_rank, run_everywhere, run_on_main
from feltcli.base.errors import FeltError, StoreError
from feltcli.lerobot.readers import Readable, open_readable
from feltcli.model.encoder import Encoder, EncoderConfig, preprocess_images
from feltcli.store.key_ranges import (
    RANGES_FOLDER,
    RangeWriter,
    RowRange,
    done_intervals,
    missing_intervals,
    plan_shares,
    read_markers,
    remove_markers,
)

FEATURE_CACHE_ATTR = "feltcli_feature_cache"
FEATURE_CACHE_CHUNK_BYTES = 4 << 20


def encoder_fingerprint(encoder: Encoder) -> str:
    """SHA-256 of the encoder's config and weights: a cache is only reused for the same encoder."""
    digest = hashlib.sha256(json.dumps(encoder.config.to_dict(), sort_keys=True).encode())
    for name, value in sorted(encoder.state_dict().items()):
        digest.update(name.encode())
        digest.update(value.detach().cpu().contiguous().float().numpy().tobytes())
    return digest.hexdigest()


def feature_cache_path(cache_dir: Path, store_index: int, store: Path) -> Path:
    return (
        Path(cache_dir)
        / f"{store_index:02d}-{Path(store).name.removesuffix('.zip').removesuffix('.zarr')}.zarr"
    )


def build_feature_cache(
    store_path: str | os.PathLike[str],
    cache_path: str | os.PathLike[str],
    encoder: Encoder,
    *,
    rgb_key: str = DEFAULT_RGB_KEY,
    validity_mask: np.ndarray | None = None,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    autocast_dtype: torch.dtype | None = None,
    fingerprint: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Encode every frame of a store once into ``cache_path`` (float16 tokens (N, T, D)).

    Resumable: progress is committed in the array's attributes after each block, and a complete
    cache for the same store and encoder is reused as it is. A cache of another encoder or store
    is replaced (it lives in the run folder and belongs to no one else). A cache a multi-process
    run left unfinished (range markers, see :func:`plan_feature_cache`) is finished from them.
    """
    store_path, cache_path = Path(store_path), Path(cache_path)
    fingerprint = fingerprint or encoder_fingerprint(encoder)
    if (cache_path / RANGES_FOLDER).is_dir():
        plan = plan_feature_cache(
            store_path,
            cache_path,
            encoder.config,
            fingerprint=fingerprint,
            rgb_key=rgb_key,
            validity_mask=validity_mask,
            batch_size=batch_size,
        )
        encode_feature_cache_rows(
            store_path,
            plan,
            list(plan.missing),
            encoder,
            rgb_key=rgb_key,
            validity_mask=validity_mask,
            device=device,
            autocast_dtype=autocast_dtype,
            progress=progress,
        )
        finish_feature_cache(plan)
        if progress:
            progress(plan.n_rows, plan.n_rows)
        return cache_path
    cfg = encoder.config
    with open_readable(store_path) as rb:
        n = rb.n_steps
        array = _open_or_create_cache(
            store_path, cache_path, cfg, n, fingerprint, rgb_key, validity_mask, batch_size
        )
        state = dict(array.attrs[FEATURE_CACHE_ATTR])
        done = int(state["rows_done"])
        if state["complete"]:
            if progress:
                progress(n, n)
            return cache_path
        block = int(array.chunks[0]) * max(1, batch_size // int(array.chunks[0]))
        was_training = encoder.training
        encoder.eval()
        try:
            for lo in range(done, n, block):
                hi = min(lo + block, n)
                tokens = _encode_rows(rb, lo, hi, encoder, rgb_key, validity_mask, device, autocast_dtype)
                array[lo:hi] = tokens
                state["rows_done"] = hi
                array.attrs[FEATURE_CACHE_ATTR] = state
                if progress:
                    progress(hi, n)
        finally:
            encoder.train(was_training)
        state["complete"] = True
        array.attrs[FEATURE_CACHE_ATTR] = state
    return cache_path


def _encode_rows(
    rb: Readable,
    lo: int,
    hi: int,
    encoder: Encoder,
    rgb_key: str,
    validity_mask: np.ndarray | None,
    device: torch.device | str,
    autocast_dtype: torch.dtype | None,
) -> np.ndarray:
    images = preprocess_images(
        rb.read(rgb_key, lo, hi), encoder.config.img_size, validity_mask=validity_mask, device=device
    )
    with (
        torch.no_grad(),
        torch.autocast(
            torch.device(device).type,
            dtype=autocast_dtype or torch.float32,
            enabled=autocast_dtype is not None,
        ),
    ):
        tokens = encoder(images)
    return tokens.float().cpu().numpy().astype(np.float16)


def _open_or_create_cache(
    store_path: Path,
    cache_path: Path,
    cfg: EncoderConfig,
    n: int,
    fingerprint: str,
    rgb_key: str,
    validity_mask: np.ndarray | None,
    batch_size: int,
) -> zarr.Array:
    """The cache array for this store and encoder: reused if it matches, else (re)created empty."""
    identity = {
        "source": str(store_path.resolve()),
        "n_steps": n,
        "rgb_key": rgb_key,
        "encoder": fingerprint,
        "validity_mask": None
        if validity_mask is None
        else hashlib.sha256(validity_mask.tobytes()).hexdigest(),
    }
    shape = (n, cfg.num_patches, cfg.embed_dim)
    row_bytes = cfg.num_patches * cfg.embed_dim * 2
    chunk_rows = max(1, min(batch_size, FEATURE_CACHE_CHUNK_BYTES // row_bytes))
    array = _open_cache(cache_path, identity, shape)
    if array is None:
        if cache_path.exists():
            shutil.rmtree(cache_path)
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        array = zarr.create_array(
            zarr.storage.LocalStore(cache_path),
            shape=shape,
            chunks=(chunk_rows, *shape[1:]),
            dtype="float16",
            compressors=None,
            fill_value=0,
            zarr_format=2,
        )
        array.attrs[FEATURE_CACHE_ATTR] = {**identity, "rows_done": 0, "complete": False}
    return array


def feature_cache_bytes_to_write(
    encoder_config: EncoderConfig, stores: Sequence[Path], cache_dir: Path
) -> int:
    """Roughly the bytes the caches of ``stores`` in ``cache_dir`` still add to the disk: float16
    tokens of every frame, uncompressed, less what a cache holds already (a resumed run's)."""
    row_bytes = encoder_config.num_patches * encoder_config.embed_dim * 2
    needed = 0
    for i, store in enumerate(stores):
        with open_readable(store) as rb:
            full = rb.n_steps * row_bytes
        path = feature_cache_path(cache_dir, i, store)
        there = sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else 0
        needed += max(full - there, 0)
    return needed


# ---------------------------------------------------------------------------------- reading
def open_feature_cache(path: str | os.PathLike[str]) -> zarr.Array:
    """A finished cache, read-only (each loader worker opens its own)."""
    return zarr.open_array(zarr.storage.LocalStore(Path(path), read_only=True), mode="r")


def read_cache_rows(array: zarr.Array, rows: np.ndarray) -> np.ndarray:
    """Rows ``rows`` (any order, repeats allowed) of a cache, with one selection read."""
    order = np.argsort(rows, kind="stable")
    unique, inverse = np.unique(rows[order], return_inverse=True)
    data = np.asarray(array.oindex[unique])
    out = np.empty((len(rows), *data.shape[1:]), data.dtype)
    out[order] = data[inverse]
    return out


# ------------------------------------------------------------ feature cache, several processes
@dataclass(frozen=True)
class FeatureCachePlan:
    """A feature cache being built by several ranks: the rows still missing, in chunk-aligned ranges."""

    path: Path
    n_rows: int
    chunk_rows: int
    block_rows: int  # rows encoded per model call (whole chunks)
    missing: tuple[RowRange, ...]

    @property
    def complete(self) -> bool:
        return not self.missing

    def shares(self, world_size: int) -> list[list[RowRange]]:
        """Rank r's rows: ``shares(world_size)[r]``; chunk-aligned, so no chunk has two writers."""
        return plan_shares(list(self.missing), world_size, self.chunk_rows)


def plan_feature_cache(
    store_path: str | os.PathLike[str],
    cache_path: str | os.PathLike[str],
    encoder_config: EncoderConfig,
    *,
    fingerprint: str,
    rgb_key: str = DEFAULT_RGB_KEY,
    validity_mask: np.ndarray | None = None,
    batch_size: int = 64,
) -> FeatureCachePlan:
    """Rank 0: open (or create) the cache and list the rows no one has written yet.

    The same cache array as :func:`build_feature_cache` (same chunks, so either can finish the
    other's). Several writers commit progress in range markers (:mod:`feltcli.store.key_ranges`) in
    ``<cache>/.feltcli_ranges/`` instead of the single ``rows_done`` counter; the written rows are
    that counter's prefix plus every marker's part, whatever the number of ranks that wrote them.
    """
    store_path, cache_path = Path(store_path), Path(cache_path)
    with open_readable(store_path) as rb:
        n = rb.n_steps
    array = _open_or_create_cache(
        store_path, cache_path, encoder_config, n, fingerprint, rgb_key, validity_mask, batch_size
    )
    state = dict(array.attrs[FEATURE_CACHE_ATTR])
    chunk_rows = int(array.chunks[0])
    block_rows = chunk_rows * max(1, batch_size // chunk_rows)
    if state["complete"]:
        missing: list[RowRange] = []
    else:
        folder = cache_path / RANGES_FOLDER
        folder.mkdir(exist_ok=True)
        done = done_intervals(read_markers(folder), prefix_rows=int(state["rows_done"]))
        missing = missing_intervals(done, n)
    return FeatureCachePlan(cache_path, n, chunk_rows, block_rows, tuple(missing))


def encode_feature_cache_rows(
    store_path: str | os.PathLike[str],
    plan: FeatureCachePlan,
    share: Sequence[RowRange],
    encoder: Encoder,
    *,
    rgb_key: str = DEFAULT_RGB_KEY,
    validity_mask: np.ndarray | None = None,
    device: torch.device | str = "cpu",
    autocast_dtype: torch.dtype | None = None,
    rank: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Every rank: encode the rows of its ``share`` (chunk-aligned ranges), marking progress per block."""
    array = zarr.open_array(zarr.storage.LocalStore(plan.path), mode="r+")
    folder = plan.path / RANGES_FOLDER
    total = sum(len(r) for r in share)
    written = 0
    was_training = encoder.training
    encoder.eval()
    try:
        with open_readable(store_path) as rb:
            for row_range in share:
                writer = RangeWriter(array, folder, row_range, rank=rank)
                for lo in range(row_range.lo, row_range.hi, plan.block_rows):
                    hi = min(lo + plan.block_rows, row_range.hi)
                    writer.append(
                        _encode_rows(rb, lo, hi, encoder, rgb_key, validity_mask, device, autocast_dtype)
                    )
                    written += hi - lo
                    if progress:
                        progress(written, total)
    finally:
        encoder.train(was_training)


def finish_feature_cache(plan: FeatureCachePlan) -> None:
    """Rank 0, once every rank is done: check that every row is written, mark the cache complete."""
    array = zarr.open_array(zarr.storage.LocalStore(plan.path), mode="r+")
    state = dict(array.attrs[FEATURE_CACHE_ATTR])
    if state["complete"]:
        return
    folder = plan.path / RANGES_FOLDER
    done = done_intervals(read_markers(folder), prefix_rows=int(state["rows_done"]))
    if missing_intervals(done, plan.n_rows):
        raise StoreError(
            f"feature cache rows {missing_intervals(done, plan.n_rows)[0].name} were not written",
            path=plan.path,
            hint="--resume encodes the missing rows",
        )
    array.attrs[FEATURE_CACHE_ATTR] = {**state, "rows_done": plan.n_rows, "complete": True}
    remove_markers(folder)


def _open_cache(path: Path, identity: dict[str, Any], shape: tuple[int, ...]) -> zarr.Array | None:
    if not path.exists():
        return None
    try:
        array = zarr.open_array(zarr.storage.LocalStore(path), mode="r+")
        state = dict(array.attrs.get(FEATURE_CACHE_ATTR, {}))
    except Exception:  # a torn or foreign folder: rebuild it
        return None
    if tuple(array.shape) != shape or any(state.get(k) != v for k, v in identity.items()):
        return None
    return array


# ---------------------------------------------------------------------------------- a run's caches
CacheProgress = Callable[[int, int, str], None]
"""``progress(done, total, label)``: rows encoded so far of the cache named by ``label``."""


@dataclass(frozen=True)
class CacheSettings:
    """How a run encodes its frames: the run's key, validity mask, batch size, device and autocast."""

    rgb_key: str
    validity_mask: np.ndarray | None
    batch_size: int
    device: torch.device
    autocast_dtype: torch.dtype | None


def build_feature_caches(
    encoder: Encoder,
    stores: Sequence[Path],
    cache_dir: Path,
    settings: CacheSettings,
    *,
    dist: DistContext = SINGLE_PROCESS,
    progress: CacheProgress | None = None,
) -> list[Path]:
    """One cache per store in ``cache_dir`` (``NN-<store>.zarr``), built or finished; their paths."""
    if dist.is_distributed:
        return _RankCaches(encoder, settings, dist, progress).build(stores, cache_dir)
    fingerprint = encoder_fingerprint(encoder)
    paths = []
    for i, store in enumerate(stores):
        path = feature_cache_path(cache_dir, i, store)
        build_feature_cache(
            store,
            path,
            encoder,
            rgb_key=settings.rgb_key,
            validity_mask=settings.validity_mask,
            batch_size=settings.batch_size,
            device=settings.device,
            autocast_dtype=settings.autocast_dtype,
            fingerprint=fingerprint,
            progress=None if progress is None else _Labelled(progress, Path(store).name),
        )
        paths.append(path)
    return paths


class _Labelled:
    """A cache's ``progress(done, total)`` reported as the run's ``progress(done, total, label)``."""

    def __init__(self, progress: CacheProgress, label: str):
        self.progress, self.label = progress, label

    def __call__(self, done: int, total: int) -> None:
        self.progress(done, total, self.label)


class _RankCaches:
    """Every rank encodes its own chunk-aligned rows of each cache; rank 0 creates and finishes them.

    The cache is the one a single process builds (same chunks), so a run may resume with another
    number of processes. Progress reports rank 0's share.
    """

    def __init__(
        self, encoder: Encoder, settings: CacheSettings, dist: DistContext, progress: CacheProgress | None
    ):
        self.encoder, self.settings, self.dist, self.progress = encoder, settings, dist, progress
        self._fingerprint: str | None = None  # rank 0's, computed once

    def build(self, stores: Sequence[Path], cache_dir: Path) -> list[Path]:
        paths = []
        for i, store in enumerate(stores):
            path = feature_cache_path(cache_dir, i, store)
            plan = run_on_main(self.dist, functools.partial(self._plan_on_main, store, path))
            if not plan.complete:
                # run_everywhere is a barrier too: every rank's rows are written before rank 0 finishes
                run_everywhere(self.dist, functools.partial(self._encode, store, plan))
                run_on_main(self.dist, functools.partial(finish_feature_cache, plan))
            paths.append(path)
        return paths

    def _plan_on_main(self, store: Path, path: Path) -> FeatureCachePlan:
        if self._fingerprint is None:
            self._fingerprint = encoder_fingerprint(self.encoder)
        return plan_feature_cache(
            store,
            path,
            self.encoder.config,
            fingerprint=self._fingerprint,
            rgb_key=self.settings.rgb_key,
            validity_mask=self.settings.validity_mask,
            batch_size=self.settings.batch_size,
        )

    def _encode(self, store: Path, plan: FeatureCachePlan) -> None:
        dist, settings = self.dist, self.settings
        report = None
        if dist.is_main and self.progress is not None:
            report = _Labelled(self.progress, f"{Path(store).name} (rank 0's share)")
        try:
            encode_feature_cache_rows(
                store,
                plan,
                plan.shares(dist.world_size)[dist.rank],
                self.encoder,
                rgb_key=settings.rgb_key,
                validity_mask=settings.validity_mask,
                device=settings.device,
                autocast_dtype=settings.autocast_dtype,
                rank=dist.rank,
                progress=report,
            )
        except FeltError as exc:
            raise on_rank(exc, dist) from exc
