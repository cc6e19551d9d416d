"""Baseline tactile predictors, written as prediction keys next to the real data of a target store.

- **Nearest neighbour** (supplement, "Nearest Neighbor Tactile Retrieval", ``ssec:supp_nn``): for
  each target RGB frame, the training frame most similar in frozen-encoder feature space gives its
  tactile image. The descriptor is the mean over patch tokens of the encoder's output (the same
  layer-averaged tokens the generator reads), then L2-normalised; similarity is the cosine (a dot
  product of unit vectors); ties go to the lowest training row.
- **Zeros**: an all-zero tactile image (the "Zero Tactile" deployment of supplement
  ``ssec:supp_deployment_comparisons``; it scores frame accuracy = fraction of GT non-contact pads).
- **Mean training frame**: the per-cell mean of every training tactile frame.

The retrieval core (:func:`nearest_neighbours`) works on descriptor arrays and the store-level
functions take any descriptor function, so they are testable with any encoder. Retrieval is a
chunked matrix product: memory is ``query_block x bank_block`` similarities plus the bank of
descriptors (``n_train x dim`` float32, e.g. 100k x 768 → 307 MB).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from feltcli.base.defaults import BASELINE_KEYS, DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, TACTILE_SHAPE
from feltcli.base.errors import CheckpointError, ConfigError, StoreError
from feltcli.base.write_lock import WriteLock
from feltcli.store.replay_buffer import ReplayBuffer

DEFAULT_TACTILE_SHAPE = TACTILE_SHAPE  # the row shape without a reference key (the old name, kept)
WRITE_BLOCK_ROWS = 4096

ProgressCallback = Callable[[str, int, int], None]  # (stage, done, total)
DescriptorFn = Callable[[np.ndarray], np.ndarray]  # uint8 (B, H, W, 3) frames -> (B, D) unit vectors


@dataclass
class BaselineResult:
    """What a baseline wrote: where, how many rows, and the settings stored on the key."""

    target: str
    key: str
    n_rows: int
    attrs: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """What ``felt baseline --json`` writes."""
        return {"target": self.target, "key": self.key, "n_rows": self.n_rows, "attrs": self.attrs}


# ---------------------------------------------------------------------------------------- retrieval core
def l2_normalize(x: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Rows scaled to unit L2 norm (an all-zero row stays zero)."""
    x = np.asarray(x, dtype=np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), eps)


def nearest_neighbours(
    queries: np.ndarray, bank: np.ndarray, *, query_block: int = 1024, bank_block: int = 16384
) -> tuple[np.ndarray, np.ndarray]:
    """Top-1 cosine neighbour in ``bank`` of each query row: ``(indices (Q,), similarities (Q,))``.

    Both inputs are unit vectors (:func:`l2_normalize`), so the cosine is the dot product. Computed
    as ``query_block x bank_block`` matrix products; a later bank block wins only when strictly
    more similar, so ties keep the lowest bank row.
    """
    queries = np.ascontiguousarray(queries, dtype=np.float32)
    bank = np.ascontiguousarray(bank, dtype=np.float32)
    if queries.ndim != 2 or bank.ndim != 2 or queries.shape[1] != bank.shape[1]:
        raise ConfigError(f"descriptor shapes do not match: queries {queries.shape}, bank {bank.shape}")
    if len(bank) == 0:
        raise ConfigError("the training bank of descriptors is empty")
    best_index = np.zeros(len(queries), dtype=np.int64)
    best_sim = np.full(len(queries), -np.inf, dtype=np.float32)
    for qlo in range(0, len(queries), query_block):
        q = queries[qlo : qlo + query_block]
        top_sim = np.full(len(q), -np.inf, dtype=np.float32)
        top_index = np.zeros(len(q), dtype=np.int64)
        for blo in range(0, len(bank), bank_block):
            sims = q @ bank[blo : blo + bank_block].T
            local = sims.argmax(axis=1)
            local_sim = sims[np.arange(len(q)), local]
            better = local_sim > top_sim
            top_sim[better] = local_sim[better]
            top_index[better] = blo + local[better]
        best_index[qlo : qlo + len(q)] = top_index
        best_sim[qlo : qlo + len(q)] = top_sim
    return best_index, best_sim


class EncoderDescriptor:
    """Descriptor function of an encoder (:class:`~feltcli.model.encoder.DinoV2Encoder`):
    mean-pooled tokens, L2-normalised.

    Frames are preprocessed exactly as for the generator (:func:`feltcli.model.encoder.preprocess_images`
    at the encoder's input size, ImageNet normalisation).
    """

    def __init__(self, encoder: torch.nn.Module, *, device: str = "cpu"):
        from feltcli.model.encoder import preprocess_images

        self.preprocess = preprocess_images
        self.encoder = encoder.to(device).eval()
        self.device = device
        self.img_size = int(encoder.config.img_size)

    @torch.inference_mode()
    def __call__(self, frames: np.ndarray) -> np.ndarray:
        tokens = self.encoder(self.preprocess(frames, self.img_size, device=self.device))  # (B, patches, dim)
        pooled = torch.nn.functional.normalize(tokens.float().mean(dim=1), dim=1)
        return pooled.cpu().numpy()


def encoder_descriptor_fn(encoder: torch.nn.Module, *, device: str = "cpu") -> DescriptorFn:
    """The :class:`EncoderDescriptor` of ``encoder`` (the function's old name, kept)."""
    return EncoderDescriptor(encoder, device=device)


def store_descriptors(
    rb: ReplayBuffer,
    rgb_key: str,
    describe: DescriptorFn,
    *,
    batch_rows: int = 64,
    stage: str = "descriptors",
    progress: ProgressCallback | None = None,
) -> np.ndarray:
    """Unit descriptors ``(n_steps, D)`` float32 of every frame of ``rgb_key``, ``batch_rows`` at a time."""
    if rgb_key not in rb:
        raise StoreError(
            f"has no RGB key {rgb_key!r} for nearest-neighbour retrieval",
            path=rb.path,
            hint=f"keys: {', '.join(rb.keys())}; pass --rgb-key",
        )
    out: np.ndarray | None = None
    for lo, frames in rb.iter_blocks(rgb_key, batch_rows):
        desc = l2_normalize(describe(frames))
        if out is None:
            out = np.empty((rb.n_steps, desc.shape[1]), dtype=np.float32)
        out[lo : lo + len(frames)] = desc
        if progress is not None:
            progress(stage, lo + len(frames), rb.n_steps)
    if out is None:
        raise StoreError("has no frames", path=rb.path)
    return out


def gather_rows(rb: ReplayBuffer, key: str, rows: np.ndarray) -> np.ndarray:
    """``rb.read(key)[rows]`` reading only the chunks that hold the requested rows."""
    rows = np.asarray(rows, dtype=np.int64)
    out = np.empty((len(rows), *rb.row_shape(key)), dtype=rb.dtype(key))
    chunk = rb.chunk_rows(key)
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    chunk_ids = sorted_rows // chunk
    starts = np.flatnonzero(np.r_[True, chunk_ids[1:] != chunk_ids[:-1]])
    for s, e in zip(starts, np.r_[starts[1:], len(rows)], strict=True):
        c = int(chunk_ids[s])
        block = rb.read(key, c * chunk, (c + 1) * chunk)
        out[order[s:e]] = block[sorted_rows[s:e] - c * chunk]
    return out


# ---------------------------------------------------------------------------------------- writing
def check_prediction_key(rb: ReplayBuffer, key: str, overwrite: bool) -> None:
    """Refuse before any work: an existing key without ``overwrite``, or recorded (episode) data."""
    if key not in rb:
        return
    if not rb.is_added_key(key):
        raise StoreError(
            f"key {key!r} was written with the episodes; refusing to replace recorded data",
            path=rb.path,
            hint="pass --key to write the prediction under another name",
        )
    if not overwrite:
        state = rb.key_state(key)
        what = "already exists" if state.complete else f"is partly written ({state.rows_done} rows)"
        raise StoreError(f"key {key!r} {what}", path=rb.path, hint="pass --overwrite to replace it")


def _write_prediction(
    rb: ReplayBuffer,
    key: str,
    rows_fn: Callable[[int, int], np.ndarray],
    *,
    row_shape: tuple[int, ...],
    attrs: dict[str, Any],
    overwrite: bool,
    progress: ProgressCallback | None,
) -> None:
    writer = rb.add_key(key, row_shape=row_shape, dtype=np.float32, attrs=attrs, overwrite=overwrite)
    block = writer.chunk_rows * max(1, WRITE_BLOCK_ROWS // writer.chunk_rows)
    try:
        for lo in range(0, rb.n_steps, block):
            hi = min(lo + block, rb.n_steps)
            writer.append(np.asarray(rows_fn(lo, hi), dtype=np.float32))
            if progress is not None:
                progress("write", hi, rb.n_steps)
    except BaseException:  # a full disk, Ctrl-C: no --resume here, so no partly written key is left
        writer.discard()
        raise
    writer.finish()


@contextmanager
def _writing_target(target: str | os.PathLike[str], baseline: str) -> Iterator[ReplayBuffer]:
    """The target store opened for adding the prediction key, its write lock held (one writer)."""
    with WriteLock(target, f"felt baseline {baseline}"):
        rb = ReplayBuffer.open(target, "a")
        try:
            if rb.n_steps == 0:
                raise StoreError("has no episodes to predict for", path=target)
            yield rb
        finally:
            rb.close()


def _tactile_row_shape(rb: ReplayBuffer, key: str) -> tuple[int, ...]:
    shape = rb.row_shape(key)
    if len(shape) != 2 or shape[1] % 2:
        raise StoreError(f"key {key!r} has rows of shape {shape}, not (H, W) tactile images", path=rb.path)
    return shape


def zeros_baseline(
    target: str | os.PathLike[str],
    *,
    key: str = BASELINE_KEYS["zeros"],
    tactile_key: str = DEFAULT_TACTILE_KEY,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
) -> BaselineResult:
    """Write an all-zero prediction for every step of ``target`` (shaped like ``tactile_key``, or 12x64)."""
    with _writing_target(target, "zeros") as rb:
        check_prediction_key(rb, key, overwrite)
        shape = _tactile_row_shape(rb, tactile_key) if tactile_key in rb else DEFAULT_TACTILE_SHAPE
        attrs = {"baseline": "zeros", "row_shape": list(shape)}
        _write_prediction(
            rb,
            key,
            lambda lo, hi: np.zeros((hi - lo, *shape), np.float32),
            row_shape=shape,
            attrs=attrs,
            overwrite=overwrite,
            progress=progress,
        )
        return BaselineResult(str(target), key, rb.n_steps, attrs)


def mean_tactile_frame(rb: ReplayBuffer, key: str = DEFAULT_TACTILE_KEY) -> np.ndarray:
    """Per-cell mean of every frame of ``key`` (float64 sums over blocks, float32 result)."""
    _tactile_row_shape(rb, key)
    total = np.zeros(rb.row_shape(key), dtype=np.float64)
    for _, block in rb.iter_blocks(key, 8192):
        total += block.sum(axis=0, dtype=np.float64)
    if rb.n_steps == 0:
        raise StoreError("has no frames to average", path=rb.path)
    return (total / rb.n_steps).astype(np.float32)


def mean_train_frame_baseline(
    train: str | os.PathLike[str],
    target: str | os.PathLike[str],
    *,
    key: str = BASELINE_KEYS["mean-train-frame"],
    tactile_key: str = DEFAULT_TACTILE_KEY,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
) -> BaselineResult:
    """Write the mean training tactile frame as the prediction for every step of ``target``."""
    with _writing_target(target, "mean-train-frame") as rb:
        check_prediction_key(rb, key, overwrite)
        with ReplayBuffer.open(train, "r") as train_rb:
            if tactile_key not in train_rb:
                raise StoreError(f"has no tactile key {tactile_key!r}", path=train, hint="pass --tactile-key")
            mean = mean_tactile_frame(train_rb, tactile_key)
            n_train = train_rb.n_steps
        attrs = {
            "baseline": "mean-train-frame",
            "train_store": str(Path(train).resolve()),
            "tactile_key": tactile_key,
            "train_frames": n_train,
        }
        _write_prediction(
            rb,
            key,
            lambda lo, hi: np.broadcast_to(mean, (hi - lo, *mean.shape)),
            row_shape=mean.shape,
            attrs=attrs,
            overwrite=overwrite,
            progress=progress,
        )
        return BaselineResult(str(target), key, rb.n_steps, attrs)


def nearest_neighbour_baseline(
    train: str | os.PathLike[str],
    target: str | os.PathLike[str],
    describe: DescriptorFn,
    *,
    key: str = BASELINE_KEYS["nn"],
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    batch_rows: int = 64,
    overwrite: bool = False,
    encoder_info: dict[str, Any] | None = None,
    progress: ProgressCallback | None = None,
) -> BaselineResult:
    """Nearest-neighbour retrieval: each target frame gets its most similar training frame's tactile image.

    The key's attributes record the settings, the encoder and the mean top-1 cosine similarity.
    ``train`` and ``target`` must differ: retrieving from the target's own frames would return
    every frame's own tactile image.
    """
    if os.path.realpath(train) == os.path.realpath(target):
        raise ConfigError(
            "the training store and the target store are the same",
            hint="retrieval from the target's own frames returns each frame's own tactile image",
        )
    with _writing_target(target, "nn") as rb:
        check_prediction_key(rb, key, overwrite)
        with ReplayBuffer.open(train, "r") as train_rb:
            if tactile_key not in train_rb:
                raise StoreError(f"has no tactile key {tactile_key!r}", path=train, hint="pass --tactile-key")
            shape = _tactile_row_shape(train_rb, tactile_key)
            bank = store_descriptors(
                train_rb, rgb_key, describe, batch_rows=batch_rows, stage="train", progress=progress
            )
            queries = store_descriptors(
                rb, rgb_key, describe, batch_rows=batch_rows, stage="target", progress=progress
            )
            if bank.shape[1] != queries.shape[1]:
                raise ConfigError(
                    f"descriptor sizes differ: train {bank.shape[1]}, target {queries.shape[1]}"
                )
            index, similarity = nearest_neighbours(queries, bank)
            del bank, queries
            attrs = {
                "baseline": "nn",
                "train_store": str(Path(train).resolve()),
                "rgb_key": rgb_key,
                "tactile_key": tactile_key,
                "descriptor": "mean-pooled encoder tokens, L2-normalised; cosine top-1",
                "encoder": encoder_info or {},
                "train_frames": train_rb.n_steps,
                "mean_cosine_similarity": float(similarity.mean()),
            }
            _write_prediction(
                rb,
                key,
                lambda lo, hi: gather_rows(train_rb, tactile_key, index[lo:hi]),
                row_shape=shape,
                attrs=attrs,
                overwrite=overwrite,
                progress=progress,
            )
        return BaselineResult(str(target), key, rb.n_steps, attrs)


def nearest_neighbour_from_encoder(
    train: str | os.PathLike[str],
    target: str | os.PathLike[str],
    *,
    encoder_weights: str | os.PathLike[str] | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    encoder_size: str = "vitb14",
    device: str = "auto",
    key: str = BASELINE_KEYS["nn"],
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    batch_rows: int = 64,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
) -> BaselineResult:
    """``felt baseline nn``: load the frozen encoder (:func:`load_retrieval_encoder`), then
    :func:`nearest_neighbour_baseline` with its descriptors (``device`` ``auto``: a GPU when there is one)."""
    from feltcli.model.inference import resolve_device

    device = str(resolve_device(device))
    encoder, info = load_retrieval_encoder(
        encoder_weights=encoder_weights, checkpoint=checkpoint, encoder_size=encoder_size, device=device
    )
    return nearest_neighbour_baseline(
        train,
        target,
        EncoderDescriptor(encoder, device=device),
        key=key,
        rgb_key=rgb_key,
        tactile_key=tactile_key,
        batch_rows=batch_rows,
        overwrite=overwrite,
        encoder_info=info,
        progress=progress,
    )


def load_retrieval_encoder(
    *,
    encoder_weights: str | os.PathLike[str] | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    encoder_size: str = "vitb14",
    device: str = "cpu",
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The frozen encoder for retrieval and a description of it for the key's attributes.

    Exactly one source: ``encoder_weights`` (a Meta ``dinov2_vitb14_pretrain.pth`` or a Hugging
    Face ``facebook/dinov2-base`` folder; ``encoder_size="tiny"`` reads a tiny-preset file) or
    ``checkpoint`` (the encoder inside a ``felt train`` checkpoint). Never random weights.
    """
    if (encoder_weights is None) == (checkpoint is None):
        raise CheckpointError(
            "nearest-neighbour retrieval needs exactly one encoder source",
            hint="pass --encoder-weights dinov2_vitb14_pretrain.pth (or a facebook/dinov2-base folder), "
            "or --checkpoint runs/<run>/best.pt",
        )
    if checkpoint is not None:
        try:
            from feltcli.model.checkpoint import load_model
        except ImportError as exc:  # the train helper's module; guard until it is installed
            raise CheckpointError(
                f"reading felt train checkpoints is not available ({exc})", path=checkpoint
            ) from exc
        model, _ = load_model(Path(checkpoint), device=device)
        encoder = model.encoder
        info = {
            "source": "checkpoint",
            "path": str(Path(checkpoint).resolve()),
            "config": encoder.config.to_dict(),
        }
        return encoder.eval().requires_grad_(False), info
    from feltcli.model.encoder import EncoderConfig, build_encoder

    presets = {"vitb14": EncoderConfig.dinov2_vitb14, "tiny": EncoderConfig.tiny}
    if encoder_size not in presets:
        raise ConfigError(f"--encoder-size {encoder_size!r} is not one of {', '.join(presets)}")
    config = presets[encoder_size]()
    encoder = build_encoder(config, Path(encoder_weights), require_weights=True, freeze=True)  # type: ignore[arg-type]
    info = {"source": "weights", "path": str(Path(encoder_weights).resolve()), "config": config.to_dict()}  # type: ignore[arg-type]
    return encoder.to(device), info
