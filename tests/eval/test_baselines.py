"""Baselines: nearest-neighbour retrieval (chunked top-1 cosine), zeros, mean training frame, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from feltcli.base.errors import CheckpointError, ConfigError, StoreError
from feltcli.eval.baselines import (
    encoder_descriptor_fn,
    gather_rows,
    l2_normalize,
    load_retrieval_encoder,
    mean_train_frame_baseline,
    nearest_neighbour_baseline,
    nearest_neighbours,
    zeros_baseline,
)
from feltcli.eval.metrics import evaluate_stores
from feltcli.model.encoder import DinoV2Encoder, EncoderConfig
from feltcli.store.replay_buffer import ReplayBuffer
from helpers.cli import run_felt
from helpers.tactile_stores import synthetic_tactile, write_store


def colour_frames(n: int, rng: np.random.Generator, size: int = 28) -> np.ndarray:
    """Frames of one random colour each plus a random bright square (distinct frames)."""
    frames = np.broadcast_to(rng.integers(0, 256, (n, 1, 1, 3), dtype=np.uint8), (n, size, size, 3)).copy()
    for i in range(n):
        r, c = rng.integers(0, size - 6, 2)
        frames[i, r : r + 6, c : c + 6] = 255
    return frames


def mean_colour(frames: np.ndarray) -> np.ndarray:
    """A simple descriptor (centred per-channel means + square position cues), enough to tell frames apart."""
    x = frames.astype(np.float32) / 255.0
    return np.concatenate([x.mean(axis=(1, 2)) - 0.5, x.reshape(len(x), -1)[:, ::7] - 0.5], axis=1)


@pytest.fixture()
def train_and_target(tmp_path: Path) -> tuple[Path, Path, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    train_rgb = colour_frames(45, rng)
    train_tactile = synthetic_tactile(45, rng)
    train = write_store(
        tmp_path / "train.zarr",
        [train_tactile[:20], train_tactile[20:]],
        rgb_episodes=[train_rgb[:20], train_rgb[20:]],
    )
    source = rng.permutation(45)[:30]  # each target frame is a copy of one training frame
    target_tactile = synthetic_tactile(30, rng)
    target = write_store(
        tmp_path / "target.zarr",
        [target_tactile[:12], target_tactile[12:]],
        rgb_episodes=[train_rgb[source[:12]], train_rgb[source[12:]]],
    )
    return train, target, source, train_tactile, target_tactile


# ------------------------------------------------------------------------------------------- retrieval core
def test_chunked_top1_equals_the_brute_force_argmax_and_ties_keep_the_lowest_row() -> None:
    rng = np.random.default_rng(0)
    bank = l2_normalize(rng.normal(size=(37, 16)))
    queries = l2_normalize(rng.normal(size=(11, 16)))
    index, sim = nearest_neighbours(queries, bank, query_block=3, bank_block=5)
    full = queries @ bank.T
    np.testing.assert_array_equal(index, full.argmax(axis=1))
    np.testing.assert_allclose(sim, full.max(axis=1), rtol=1e-6)
    duplicated = np.concatenate([bank[:7], bank[:7]])  # rows 7..13 repeat rows 0..6
    index, _ = nearest_neighbours(bank[:7], duplicated, bank_block=7)
    np.testing.assert_array_equal(index, np.arange(7))


def test_gather_rows_reads_arbitrary_rows_across_chunks(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    tactile = synthetic_tactile(800, rng)  # 341 rows per chunk -> 3 chunks
    path = write_store(tmp_path / "s.zarr", [tactile])
    rows = np.array([799, 0, 341, 5, 5, 340, 682])
    with ReplayBuffer.open(path) as rb:
        assert rb.chunk_rows("camera0_tactile") < 400
        np.testing.assert_array_equal(gather_rows(rb, "camera0_tactile", rows), tactile[rows])


# ------------------------------------------------------------------------------------- nearest neighbour
def test_nn_baseline_returns_the_tactile_image_of_the_matching_training_frame(train_and_target) -> None:
    train, target, source, train_tactile, _ = train_and_target
    result = nearest_neighbour_baseline(train, target, mean_colour, batch_rows=8)
    assert result.key == "camera0_tactile_pred_nn" and result.n_rows == 30
    with ReplayBuffer.open(target) as rb:
        np.testing.assert_array_equal(rb.read("camera0_tactile_pred_nn"), train_tactile[source])
        attrs = rb.key_attrs("camera0_tactile_pred_nn")
    assert attrs["baseline"] == "nn" and attrs["mean_cosine_similarity"] == pytest.approx(1.0, abs=1e-5)
    report = evaluate_stores(target, target, pred_key="camera0_tactile_pred_nn")
    assert 0.0 <= report.overall["frame_accuracy"].value <= 1.0


def test_nn_with_the_tiny_encoder_retrieves_exact_duplicates(train_and_target) -> None:
    train, target, source, train_tactile, _ = train_and_target
    torch.manual_seed(0)
    encoder = DinoV2Encoder(EncoderConfig.tiny()).eval()  # random weights: test only
    describe = encoder_descriptor_fn(encoder)
    frames = ReplayBuffer.open(train).read("camera0_rgb", 0, 4)
    desc = describe(frames)
    assert desc.shape == (4, 128)
    np.testing.assert_allclose(np.linalg.norm(desc, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(describe(frames[:1]), desc[:1], rtol=1e-4, atol=1e-5)
    nearest_neighbour_baseline(train, target, describe, key="nn_tiny", batch_rows=16)
    with ReplayBuffer.open(target) as rb:
        np.testing.assert_array_equal(rb.read("nn_tiny"), train_tactile[source])


def test_nn_refuses_the_same_store_and_an_existing_key(train_and_target) -> None:
    train, target, *_ = train_and_target
    with pytest.raises(ConfigError, match="are the same"):
        nearest_neighbour_baseline(target, target, mean_colour)
    nearest_neighbour_baseline(train, target, mean_colour)
    with pytest.raises(StoreError, match="already exists") as info:
        nearest_neighbour_baseline(train, target, mean_colour)
    assert "--overwrite" in str(info.value)
    nearest_neighbour_baseline(train, target, mean_colour, overwrite=True)
    with pytest.raises(StoreError, match="refusing to replace recorded data"):
        nearest_neighbour_baseline(train, target, mean_colour, key="camera0_tactile", overwrite=True)


def test_an_encoder_needs_exactly_one_weight_source(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="exactly one encoder source"):
        load_retrieval_encoder()
    with pytest.raises(CheckpointError, match="exactly one encoder source"):
        load_retrieval_encoder(encoder_weights=tmp_path / "a.pth", checkpoint=tmp_path / "b.pt")
    with pytest.raises(CheckpointError):
        load_retrieval_encoder(encoder_weights=tmp_path / "missing.pth", encoder_size="tiny")


# ------------------------------------------------------------------------------------- trivial baselines
def test_zeros_baseline_writes_zeros_shaped_like_the_tactile_key(train_and_target) -> None:
    _, target, *_ = train_and_target
    result = zeros_baseline(target)
    with ReplayBuffer.open(target) as rb:
        pred = rb.read("camera0_tactile_pred_zeros")
        gt = rb.read("camera0_tactile")
    assert pred.shape == (30, 12, 64) and pred.dtype == np.float32 and not pred.any()
    assert result.attrs["baseline"] == "zeros"
    report = evaluate_stores(target, target, pred_key="camera0_tactile_pred_zeros")
    from feltcli.eval.metrics import pad_contact

    expected = 1.0 - pad_contact(gt).mean()  # zeros are right exactly on the GT non-contact pads
    assert report.overall["frame_accuracy"].value == pytest.approx(expected)
    with pytest.raises(StoreError, match="already exists"):
        zeros_baseline(target)


def test_mean_train_frame_baseline_predicts_the_per_cell_training_mean(train_and_target) -> None:
    train, target, _, train_tactile, _ = train_and_target
    mean_train_frame_baseline(train, target)
    with ReplayBuffer.open(target) as rb:
        pred = rb.read("camera0_tactile_pred_mean")
    np.testing.assert_allclose(
        pred, np.broadcast_to(train_tactile.mean(axis=0), pred.shape), rtol=1e-6, atol=1e-7
    )


# ------------------------------------------------------------------------------------------- CLI


def test_felt_baseline_nn_with_tiny_encoder_weights_then_felt_metrics(
    tmp_path: Path, train_and_target, capsys: pytest.CaptureFixture[str]
) -> None:
    train, target, source, train_tactile, _ = train_and_target
    torch.manual_seed(0)
    weights = tmp_path / "tiny_encoder.pth"
    torch.save(DinoV2Encoder(EncoderConfig.tiny()).state_dict(), weights)  # Meta key names
    report_json = tmp_path / "nn.json"
    code, out, err = run_felt(
        ["baseline", "nn", str(train), str(target), "--encoder-weights", str(weights),
         "--encoder-size", "tiny", "--batch-size", "16", "--json", str(report_json)],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    assert "camera0_tactile_pred_nn" in out
    info = json.loads(report_json.read_text())
    assert info["attrs"]["encoder"]["config"]["embed_dim"] == 128 and info["n_rows"] == 30
    with ReplayBuffer.open(target) as rb:
        np.testing.assert_array_equal(rb.read("camera0_tactile_pred_nn"), train_tactile[source])
    code, out, err = run_felt(
        ["metrics", str(target), str(target), "--pred-key", "camera0_tactile_pred_nn", "--no-lpips"], capsys
    )
    assert code == 0, err
    assert "Frame accuracy" in out
    code, _, err = run_felt(["baseline", "nn", str(train), str(target), "--encoder-weights", str(weights),
                             "--encoder-size", "tiny"], capsys)  # fmt: skip
    assert code == 2 and "already exists" in err


def test_felt_baseline_trivial_commands_and_missing_encoder_error(
    train_and_target, capsys: pytest.CaptureFixture[str]
) -> None:
    train, target, *_ = train_and_target
    assert run_felt(["baseline", "zeros", str(target)], capsys)[0] == 0
    assert run_felt(["baseline", "mean-train-frame", str(train), str(target)], capsys)[0] == 0
    with ReplayBuffer.open(target) as rb:
        assert {"camera0_tactile_pred_zeros", "camera0_tactile_pred_mean"} <= set(rb.keys())
    code, _, err = run_felt(["baseline", "nn", str(train), str(target)], capsys)
    assert code == 2 and "exactly one encoder source" in err


def test_nn_can_use_the_encoder_inside_a_felt_train_checkpoint(tmp_path: Path, train_and_target) -> None:
    checkpoint = pytest.importorskip(
        "feltcli.model.checkpoint", reason="the felt train checkpoint module is not installed"
    )
    generator = pytest.importorskip("feltcli.model.generator", reason="the generator module is not installed")
    train, target, source, train_tactile, _ = train_and_target
    encoder_config = EncoderConfig(
        img_size=56, patch_size=14, embed_dim=32, depth=2, num_heads=2, pretrain_grid=4, feature_layers=(0, 1)
    )
    generator_config = generator.GeneratorConfig(
        token_dim=32, d_model=32, num_heads=2, num_layers=1, readout_channels=8, conv_blocks=1
    )
    torch.manual_seed(0)
    model = generator.build_model(encoder_config, generator_config, freeze_encoder=False)
    path = tmp_path / "best.pt"
    config = {"encoder": encoder_config.to_dict(), "generator": generator_config.to_dict()}
    checkpoint.save_checkpoint(path, {"config": config, "model": model.state_dict()})
    encoder, info = load_retrieval_encoder(checkpoint=path)
    assert info["source"] == "checkpoint" and info["config"]["embed_dim"] == 32
    nearest_neighbour_baseline(train, target, encoder_descriptor_fn(encoder), key="nn_ckpt")
    with ReplayBuffer.open(target) as rb:
        np.testing.assert_array_equal(rb.read("nn_ckpt"), train_tactile[source])
