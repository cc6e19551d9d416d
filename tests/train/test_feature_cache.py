"""The feature cache: the frozen encoder's tokens of every frame, resumable, rebuilt for another encoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from feltcli.model.encoder import DinoV2Encoder, EncoderConfig, preprocess_images
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.train.data import BatchRequest, TactileBatches, split_by_episode
from feltcli.train.feature_cache import (
    FEATURE_CACHE_ATTR,
    build_feature_cache,
    feature_cache_bytes_to_write,
    feature_cache_path,
)
from helpers.synthetic_tactile import write_store

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_store(
        tmp_path_factory.mktemp("data") / "data.zarr", n_episodes=5, frames_per_episode=6, frame=56
    )


def _encoder(seed: int = 0) -> DinoV2Encoder:
    torch.manual_seed(seed)
    config = EncoderConfig(
        img_size=28, patch_size=14, embed_dim=16, depth=1, num_heads=2, pretrain_grid=2, feature_layers=(0,)
    )
    return DinoV2Encoder(config).eval()


def test_feature_cache_holds_the_encoder_tokens_of_every_frame(store: Path, tmp_path: Path) -> None:
    encoder = _encoder()
    path = build_feature_cache(store, tmp_path / "cache.zarr", encoder, batch_size=8)
    cached = zarr.open_array(zarr.storage.LocalStore(path), mode="r")
    assert cached.shape == (30, 4, 16) and cached.dtype == np.float16
    with ReplayBuffer.open(store) as rb, torch.no_grad():
        tokens = encoder(preprocess_images(rb.read("camera0_rgb", 0, 30), 28)).numpy()
    np.testing.assert_allclose(cached[:].astype(np.float32), tokens, atol=2e-3, rtol=2e-3)
    assert cached.attrs[FEATURE_CACHE_ATTR]["complete"] is True

    train, _, _ = split_by_episode([store], seed=0)
    data = TactileBatches(train, img_size=28, feature_caches=[path])
    batch = data[BatchRequest(np.array([3, 1]), seed=None)]
    np.testing.assert_allclose(batch["tokens"].numpy(), cached.oindex[train.rows[[3, 1]]].astype(np.float32))


def test_feature_cache_resumes_and_is_reused(store: Path, tmp_path: Path) -> None:
    encoder = _encoder()
    path = tmp_path / "cache.zarr"
    seen: list[int] = []
    build_feature_cache(store, path, encoder, batch_size=8, progress=lambda done, total: seen.append(done))
    assert seen[-1] == 30
    cached = zarr.open_array(zarr.storage.LocalStore(path), mode="r+")
    reference = cached[:]
    state = dict(cached.attrs[FEATURE_CACHE_ATTR])
    cached[16:] = 0  # pretend the run stopped after 16 rows
    cached.attrs[FEATURE_CACHE_ATTR] = {**state, "rows_done": 16, "complete": False}
    seen.clear()
    build_feature_cache(store, path, encoder, batch_size=8, progress=lambda done, total: seen.append(done))
    assert seen == [24, 30]  # only the missing rows were encoded
    np.testing.assert_array_equal(zarr.open_array(zarr.storage.LocalStore(path), mode="r")[:], reference)
    seen.clear()
    build_feature_cache(store, path, encoder, batch_size=8, progress=lambda done, total: seen.append(done))
    assert seen == [30]  # complete: reused as it is


def test_feature_cache_of_another_encoder_is_rebuilt(store: Path, tmp_path: Path) -> None:
    path = tmp_path / "cache.zarr"
    build_feature_cache(store, path, _encoder(0), batch_size=8)
    first = zarr.open_array(zarr.storage.LocalStore(path), mode="r")[:]
    build_feature_cache(store, path, _encoder(1), batch_size=8)
    second = zarr.open_array(zarr.storage.LocalStore(path), mode="r")[:]
    assert not np.array_equal(first, second)


def test_the_space_a_feature_cache_still_needs_is_its_tokens_less_what_is_written(
    store: Path, tmp_path: Path
) -> None:
    """The free-space estimate of `felt train --cache-features`: 30 frames × 4 tokens × 16 × 2 bytes
    (float16) before the cache is built; within its metadata of the bytes built; nothing after."""
    encoder, cache_dir = _encoder(), tmp_path / "feature_cache"
    assert feature_cache_bytes_to_write(encoder.config, [store], cache_dir) == 30 * 4 * 16 * 2
    path = build_feature_cache(store, feature_cache_path(cache_dir, 0, store), encoder, batch_size=8)
    written = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    assert 30 * 4 * 16 * 2 <= written <= 30 * 4 * 16 * 2 + 4096  # the tokens, and the array's metadata
    assert feature_cache_bytes_to_write(encoder.config, [store], cache_dir) == 0
