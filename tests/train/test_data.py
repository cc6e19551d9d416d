"""The training data pipeline: episode split, batch plans, row reads, the dataset, the in-memory frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from feltcli.base.errors import ConfigError, InputError
from feltcli.frames.cleanup import load_validity_mask
from feltcli.model.encoder import preprocess_images
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.train.data import (
    BatchPlan,
    BatchRequest,
    ImageAugmentConfig,
    TactileBatches,
    check_training_store,
    decode_frames,
    decoded_frames_bytes,
    make_loader,
    read_rows,
    split_by_episode,
)
from helpers.synthetic_tactile import write_store

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_store(
        tmp_path_factory.mktemp("data") / "data.zarr", n_episodes=5, frames_per_episode=6, frame=56
    )


def _episodes_of(frames) -> set[tuple[int, int]]:
    return set(frames.episodes)


# ---------------------------------------------------------------------------------- split
def test_split_is_by_whole_episode_and_80_20(store: Path) -> None:
    train, val, shape = split_by_episode([store], seed=3)
    assert shape == (56, 56, 3)
    assert len(_episodes_of(val)) == 1 and len(_episodes_of(train)) == 4
    assert not _episodes_of(train) & _episodes_of(val)
    assert len(train) + len(val) == 30
    with ReplayBuffer.open(store) as rb:
        for frames in (train, val):
            episodes = set(rb.episode_of_row(frames.rows).tolist())
            assert episodes == {e for _, e in frames.episodes}


def test_split_is_seeded(store: Path) -> None:
    first = [split_by_episode([store], seed=s)[1].episodes for s in range(6)]
    assert first[0] == split_by_episode([store], seed=0)[1].episodes
    assert len({tuple(v) for v in first}) > 1


def test_split_pools_episodes_of_several_stores(store: Path, tmp_path: Path) -> None:
    other = write_store(tmp_path / "other.zarr", n_episodes=5, frames_per_episode=4, frame=56, seed=1)
    train, val, _ = split_by_episode([store, other], seed=0)
    assert len(val.episodes) == 2 and len(train.episodes) == 8
    assert len(train) + len(val) == 30 + 20


def test_validation_stores_replace_the_split(store: Path, tmp_path: Path) -> None:
    other = write_store(tmp_path / "val.zarr", n_episodes=2, frames_per_episode=4, frame=56, seed=1)
    train, val, _ = split_by_episode([store], val_stores=[other])
    assert len(train) == 30 and len(val) == 8
    assert {s for s, _ in val.episodes} == {1}
    with pytest.raises(ConfigError, match="both a training and a validation store"):
        split_by_episode([store], val_stores=[store])


def test_one_episode_cannot_be_split(tmp_path: Path) -> None:
    single = write_store(tmp_path / "one.zarr", n_episodes=1, frames_per_episode=4, frame=56)
    with pytest.raises(InputError, match="cannot split by episode") as info:
        split_by_episode([single])
    assert "one.zarr" in str(info.value) and "--val" in str(info.value)


def test_a_store_without_tactile_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "vision_only.zarr"
    with ReplayBuffer.create(path) as rb:
        rb.add_episode({"camera0_rgb": np.zeros((3, 56, 56, 3), np.uint8)})
    with pytest.raises(InputError, match="has no key 'camera0_tactile'") as info:
        split_by_episode([path])
    assert "vision_only.zarr" in str(info.value)


def test_wrong_tactile_shape_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.zarr"
    with ReplayBuffer.create(path) as rb:
        for _ in range(2):
            rb.add_episode(
                {"camera0_rgb": np.zeros((3, 56, 56, 3), np.uint8), "camera0_tactile": np.zeros((3, 24, 32))}
            )
    with pytest.raises(InputError, match=r"expected float \(12, 64\)"):
        split_by_episode([path])


def test_stores_of_different_frame_sizes_are_refused(store: Path, tmp_path: Path) -> None:
    big = write_store(tmp_path / "big.zarr", n_episodes=2, frames_per_episode=2, frame=64)
    with pytest.raises(InputError, match="same frame size"):
        split_by_episode([store, big])


# ---------------------------------------------------------------------------------- plans
def test_batch_plan_is_a_pure_function_of_seed_and_epoch() -> None:
    a = [r.frames.tolist() for r in BatchPlan(50, 8, shuffle=True, seed=1, epoch=2)]
    b = [r.frames.tolist() for r in BatchPlan(50, 8, shuffle=True, seed=1, epoch=2)]
    c = [r.frames.tolist() for r in BatchPlan(50, 8, shuffle=True, seed=1, epoch=3)]
    assert a == b and a != c
    assert len(a) == 6 and all(len(batch) == 8 for batch in a)  # the partial batch is dropped
    flat = sum(a, [])
    assert len(set(flat)) == len(flat)


def test_batch_plan_resumes_inside_an_epoch() -> None:
    full = list(BatchPlan(40, 8, shuffle=True, seed=0, epoch=1, augment=True))
    tail = list(BatchPlan(40, 8, shuffle=True, seed=0, epoch=1, start_batch=3, augment=True))
    assert len(tail) == 2
    assert [r.frames.tolist() for r in tail] == [r.frames.tolist() for r in full[3:]]
    assert [r.seed for r in tail] == [r.seed for r in full[3:]]


def test_validation_plan_keeps_order_and_every_frame() -> None:
    plan = list(BatchPlan(19, 8, shuffle=False))
    assert [r.frames.tolist() for r in plan] == [list(range(8)), list(range(8, 16)), [16, 17, 18]]
    assert all(r.seed is None for r in plan)


def test_a_split_smaller_than_a_batch_still_gives_one_batch() -> None:
    assert BatchPlan.batches_per_epoch(5, 8, shuffle=True) == 1
    assert [len(r.frames) for r in BatchPlan(5, 8, shuffle=True)] == [5]


# ---------------------------------------------------------------------------------- reads
def test_read_rows_returns_any_order_and_repeats(store: Path) -> None:
    with ReplayBuffer.open(store) as rb:
        rows = np.array([17, 2, 29, 2, 0])
        got = read_rows(rb, "camera0_tactile", rows)
        expected = np.stack([rb.read("camera0_tactile", r, r + 1)[0] for r in rows])
        np.testing.assert_array_equal(got, expected)
        images = read_rows(rb, "camera0_rgb", rows)
        np.testing.assert_array_equal(images[1], rb.read("camera0_rgb", 2, 3)[0])


def test_batches_match_the_store_and_the_encoder_preprocessing(store: Path) -> None:
    train, _, _ = split_by_episode([store], seed=0)
    data = TactileBatches(train, img_size=28)
    request = BatchRequest(frames=np.array([5, 0, 11]), seed=None)
    batch = data[request]
    rows = train.rows[[5, 0, 11]]
    with ReplayBuffer.open(store) as rb:
        frames = np.stack([rb.read("camera0_rgb", r, r + 1)[0] for r in rows])
        tactile = np.stack([rb.read("camera0_tactile", r, r + 1)[0] for r in rows])
    np.testing.assert_array_equal(batch["tactile"].numpy(), tactile)
    torch.testing.assert_close(batch["images"], preprocess_images(frames, 28))


def test_augmented_batches_depend_on_the_seed_only(store: Path) -> None:
    train, _, _ = split_by_episode([store], seed=0)
    data = TactileBatches(train, img_size=28, augment=ImageAugmentConfig())
    frames = np.array([1, 2, 3, 4])
    a = data[BatchRequest(frames, seed=7)]["images"]
    b = data[BatchRequest(frames, seed=7)]["images"]
    c = data[BatchRequest(frames, seed=8)]["images"]
    plain = TactileBatches(train, img_size=28)[BatchRequest(frames, seed=None)]["images"]
    assert torch.equal(a, b) and not torch.equal(a, c) and not torch.allclose(a, plain)


def test_worker_processes_load_the_same_batches(store: Path) -> None:
    train, _, _ = split_by_episode([store], seed=0)
    data = TactileBatches(train, img_size=28, augment=ImageAugmentConfig())
    plan = BatchPlan(len(train), 4, shuffle=True, seed=0, epoch=0, augment=True)
    inline = [b["images"] for b in make_loader(data, plan, num_workers=0)]
    workers = [b["images"] for b in make_loader(data, plan, num_workers=2, prefetch_batches=1)]
    assert len(inline) == len(workers) == 6
    for x, y in zip(inline, workers, strict=True):
        assert torch.equal(x, y)


def test_decoded_frames_give_exactly_the_batches_read_from_the_store(store: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.zarr"
    write_store(other, n_episodes=3, frames_per_episode=4, frame=56, seed=5)
    train, _, _ = split_by_episode([store, other], seed=0)  # rows of two stores
    assert len(set(train.store_index.tolist())) == 2
    mask = np.full((56, 56), 255, np.uint8)
    mask[:10, :20] = 0
    mask_path = tmp_path / "mask.png"
    cv2.imwrite(str(mask_path), mask)
    validity = load_validity_mask(mask_path, (56, 56))
    seen: list[int] = []
    decoded = decode_frames(
        TactileBatches(train, img_size=28, validity_mask=validity),
        block_rows=7,
        progress=lambda d, t: seen.append(d),
    )
    assert decoded.images.shape == (len(train), 3, 28, 28) and decoded.tactile.shape == (len(train), 12, 64)
    assert seen[-1] == len(train) and seen == sorted(seen)
    assert decoded_frames_bytes(len(train), 28) == decoded.images.nbytes + decoded.tactile.nbytes
    for augment in (None, ImageAugmentConfig()):
        streamed = TactileBatches(train, img_size=28, validity_mask=validity, augment=augment)
        cached = TactileBatches(train, img_size=28, validity_mask=validity, augment=augment, decoded=decoded)
        for frames, seed in ((np.array([5, 0, 11, 5]), 3), (np.arange(len(train))[::-1], 4)):
            a, b = streamed[BatchRequest(frames, seed=seed)], cached[BatchRequest(frames, seed=seed)]
            assert torch.equal(a["images"], b["images"]) and torch.equal(a["tactile"], b["tactile"])
    with pytest.raises(ValueError, match="same FrameSet"):
        TactileBatches(split_by_episode([store], seed=0)[1], img_size=28, decoded=decoded)


def test_validity_mask_blacks_pixels_before_augmentation(store: Path, tmp_path: Path) -> None:
    import cv2

    mask = np.full((56, 56), 255, np.uint8)
    mask[:, :10] = 0
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    valid = load_validity_mask(tmp_path / "mask.png", (56, 56))
    assert valid.dtype == bool and not valid[:, :10].any() and valid[:, 10:].all()
    train, _, _ = split_by_episode([store], seed=0)
    data = TactileBatches(train, img_size=56, validity_mask=valid)
    images = data[BatchRequest(np.array([0, 1]), seed=None)]["images"]
    black = preprocess_images(np.zeros((1, 56, 56, 3), np.uint8), 56)
    torch.testing.assert_close(images[:, :, :, :10], black[:, :, :, :10].expand(2, -1, -1, -1))
    with pytest.raises(InputError, match="mask is 56x56 but the stored frames are 64x64"):
        load_validity_mask(tmp_path / "mask.png", (64, 64))


def test_the_old_names_still_resolve_with_a_deprecation_warning() -> None:
    import feltcli.train.data as data

    with pytest.warns(DeprecationWarning, match="ImageAugmentConfig"):
        assert data.AugmentConfig is ImageAugmentConfig
    with pytest.warns(DeprecationWarning, match="check_training_store"):
        assert data.inspect_store is check_training_store


def test_the_store_keys_and_the_tactile_shape_are_the_pipelines_own() -> None:
    import feltcli.train.data as data
    from feltcli.base import defaults

    assert data.TACTILE_SHAPE is defaults.TACTILE_SHAPE == (12, 64)
    assert (data.DEFAULT_RGB_KEY, data.DEFAULT_TACTILE_KEY) == (
        defaults.DEFAULT_RGB_KEY,
        defaults.DEFAULT_TACTILE_KEY,
    )
