"""Checkpoints: what train writes loads back alone, EMA by default; anything else is a clear error."""

from __future__ import annotations

import csv
import pickletools
import zipfile
from pathlib import Path

import pytest
import torch

from feltcli.base.errors import CheckpointError
from feltcli.model.checkpoint import (
    CHECKPOINT_FORMAT,
    check_checkpoint_path,
    latest_checkpoint,
    latest_run,
    load_model,
    read_checkpoint,
    save_checkpoint,
    update_latest,
)
from feltcli.model.generator import FeltModel, predicted_pressure
from feltcli.model.losses import felt_loss
from feltcli.train.loop import train
from feltcli.train.validation import READOUTS, ValidationSums, readout_args, readout_name
from helpers.synthetic_tactile import micro_config, write_store

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ckpt")
    store = write_store(root / "data.zarr", n_episodes=3, frames_per_episode=8, frame=56)
    train(micro_config(epochs=1, ema_decay=0.5), [store], root / "runs" / "micro")
    return root / "runs" / "micro"


def test_train_writes_a_feltcli_generator_checkpoint(run_dir: Path) -> None:
    state = read_checkpoint(run_dir / "last.pt")
    assert state["format"] == CHECKPOINT_FORMAT and state["format_version"] == 1
    for key in ("model", "ema", "optimizer", "scheduler", "step", "epoch", "rng", "feltcli_version"):
        assert key in state
    assert set(state["config"]) >= {"encoder", "generator", "train", "loss", "augment", "data"}
    assert state["ema_scope"] == "model"  # the micro run trains its encoder too
    assert not list(run_dir.glob("*.tmp"))


def test_a_checkpoint_names_no_class_so_renamed_modules_load_it(run_dir: Path) -> None:
    """The generator module was renamed (TactileGenerator -> TactileDecoder, issue 19): a checkpoint is
    tensors and plain values under the module-tree keys, so no class name can be in it."""
    with zipfile.ZipFile(run_dir / "last.pt") as archive:
        pickles = [archive.read(n) for n in archive.namelist() if n.endswith(".pkl")]
    globals_named = {
        str(arg) for data in pickles for op, arg, _ in pickletools.genops(data) if op.name == "GLOBAL"
    }
    assert pickles and globals_named and not any("feltcli" in g for g in globals_named)  # torch's only
    keys = read_checkpoint(run_dir / "last.pt")["model"]
    assert {k.split(".")[0] for k in keys} == {"encoder", "generator"}
    assert "generator.heads.intensity.weight" in keys and "generator.branches.0.queries.queries" in keys


def test_load_model_rebuilds_the_architecture_from_the_config_alone(run_dir: Path, tmp_path: Path) -> None:
    state = read_checkpoint(run_dir / "best.pt")
    slim = {k: state[k] for k in ("config", "model", "ema", "ema_scope")}
    save_checkpoint(tmp_path / "slim.pt", slim)  # no optimiser, scheduler, step or RNG state
    model, config = load_model(tmp_path / "slim.pt")
    assert isinstance(model, FeltModel) and not model.training
    assert config["generator"]["d_model"] == 32 and model.input_size == 56
    out = model(torch.zeros(1, 3, 56, 56))
    assert out.pressure.shape == (1, 12, 64)


def test_a_checkpoint_from_before_the_conv_encoder_and_decoder_settings_loads_as_it_was(
    run_dir: Path, tmp_path: Path
) -> None:
    """Configs written before `architecture`, `conv_*`, `dense_query_*`, `weight_init` existed (the old
    tiny preset) get those fields' defaults: the ViT, no dense query init, so the same model."""
    from feltcli.model.encoder import DinoV2Encoder

    state = read_checkpoint(run_dir / "best.pt")
    config = {**state["config"]}
    config["encoder"] = {
        k: v for k, v in config["encoder"].items() if k not in ("architecture", "conv_widths", "conv_stem")
    }
    new = ("dense_query_init", "dense_query_scale", "weight_init")
    config["generator"] = {k: v for k, v in config["generator"].items() if k not in new}
    save_checkpoint(tmp_path / "old.pt", {**state, "config": config})
    old, _ = load_model(tmp_path / "old.pt")
    now, _ = load_model(run_dir / "best.pt")
    assert isinstance(old.encoder, DinoV2Encoder) and old.generator.branches[0].query_init is None
    x = torch.rand(2, 3, 56, 56)
    torch.testing.assert_close(old(x).pressure, now(x).pressure, rtol=0, atol=0)


def test_load_model_uses_the_ema_weights_by_default(run_dir: Path) -> None:
    state = read_checkpoint(run_dir / "last.pt")
    ema_model, _ = load_model(run_dir / "last.pt")
    raw_model, _ = load_model(run_dir / "last.pt", use_ema=False)
    name = "generator.heads.intensity.weight"
    torch.testing.assert_close(raw_model.state_dict()[name], state["model"][name])
    torch.testing.assert_close(ema_model.state_dict()[name], state["ema"]["module." + name])
    assert not torch.equal(ema_model.state_dict()[name], raw_model.state_dict()[name])


def test_frozen_encoder_checkpoint_keeps_ema_for_the_generator_only(tmp_path: Path) -> None:
    store = write_store(tmp_path / "data.zarr", n_episodes=2, frames_per_episode=8, frame=56)
    run = tmp_path / "runs" / "frozen"
    train(micro_config(epochs=1, freeze_encoder=True), [store], run)
    state = read_checkpoint(run / "last.pt")
    assert state["ema_scope"] == "generator"
    assert not any(k.startswith("module.encoder") for k in state["ema"])
    model, _ = load_model(run / "last.pt")
    name = "heads.contact.weight"
    torch.testing.assert_close(model.generator.state_dict()[name], state["ema"]["module." + name])
    torch.testing.assert_close(
        model.encoder.state_dict()["norm.weight"], state["model"]["encoder.norm.weight"]
    )


def test_a_missing_file_is_a_checkpoint_error(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist") as info:
        load_model(tmp_path / "nope.pt")
    assert "nope.pt" in str(info.value)


def test_a_file_that_is_not_a_torch_checkpoint_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "notes.pt"
    path.write_text("hello")
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint") as info:
        load_model(path)
    assert str(path) in str(info.value)


def test_a_foreign_torch_file_is_refused_by_its_format(tmp_path: Path) -> None:
    path = tmp_path / "weights.pth"
    torch.save({"cls_token": torch.zeros(1)}, path)
    with pytest.raises(CheckpointError, match="not a feltcli generator checkpoint"):
        load_model(path)


def test_a_newer_format_version_is_refused(run_dir: Path, tmp_path: Path) -> None:
    state = read_checkpoint(run_dir / "last.pt")
    state["format_version"] = 99
    path = tmp_path / "future.pt"
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="format version 99 is not supported"):
        load_model(path)


def test_missing_model_weights_are_refused(run_dir: Path, tmp_path: Path) -> None:
    state = read_checkpoint(run_dir / "last.pt")
    del state["model"]
    torch.save(state, tmp_path / "nomodel.pt")
    with pytest.raises(CheckpointError, match="missing model"):
        load_model(tmp_path / "nomodel.pt")


def test_weights_that_do_not_fit_the_config_are_refused(run_dir: Path, tmp_path: Path) -> None:
    state = read_checkpoint(run_dir / "last.pt")
    state["config"]["generator"]["readout_channels"] = 24
    torch.save(state, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="do not fit|do not match") as info:
        load_model(tmp_path / "mismatch.pt")
    assert "mismatch.pt" in str(info.value)


def test_latest_points_at_the_newest_run(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for name in ("a", "b"):
        (runs / name).mkdir(parents=True)
        (runs / name / "best.pt").write_bytes(b"x")
        update_latest(runs / name)
    assert (runs / "latest").is_symlink()
    assert latest_run(runs) == (runs / "b").resolve()
    assert latest_checkpoint(runs) == (runs / "b").resolve() / "best.pt"


def test_latest_as_a_text_file_is_followed(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    (runs / "r1").mkdir(parents=True)
    (runs / "latest").write_text("r1\n")
    assert latest_run(runs) == (runs / "r1").resolve()
    with pytest.raises(CheckpointError, match="no best.pt"):
        latest_checkpoint(runs)


def test_no_latest_run_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no latest run"):
        latest_run(tmp_path)


def test_validation_stores_the_readout_with_the_lowest_mae_and_load_model_applies_it(run_dir: Path) -> None:
    state = read_checkpoint(run_dir / "best.pt")
    readout = state["readout"]
    assert (readout["pressure_readout"], readout["contact_threshold"]) in READOUTS
    model, config = load_model(run_dir / "best.pt")
    assert model.generator.config.pressure_readout == readout["pressure_readout"]
    assert model.generator.config.contact_threshold == readout["contact_threshold"]
    assert config["generator"]["pressure_readout"] == readout["pressure_readout"]
    with torch.no_grad():
        out = model(torch.rand(2, 3, 56, 56, generator=torch.Generator().manual_seed(0)))
    expected = predicted_pressure(out.contact_logits, out.intensity, **readout_args(readout))
    assert torch.equal(out.pressure, expected)
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    val = [r for r in rows if r["phase"] == "val"]
    assert val[-1]["readout"] == readout_name(**readout_args(readout))


def test_the_chosen_readout_is_the_one_with_the_lowest_validation_mae() -> None:
    target = torch.zeros(2, 12, 64)
    target[:, :4, :8] = 0.6  # a contact blob on each left pad
    logits = torch.full_like(target, -4.0)
    logits[:, :4, :8] = 1.5  # σ ≈ 0.82 on the blob
    logits[:, 6:, 40:] = 0.8  # σ ≈ 0.69 where nothing touches: a 0.5-0.65 gate would paint it
    intensity = torch.full_like(target, 0.6)
    terms = felt_loss(logits, intensity, target)
    sums = ValidationSums()
    sums.add_batch(terms, predicted_pressure(logits, intensity), target, logits, intensity)
    readout, threshold = READOUTS[sums.best_readout()]
    assert readout == "gated" and 0.69 < threshold <= 0.82  # gates out σ 0.69, keeps σ 0.82
    metrics = sums.metrics()
    assert metrics["readout_mae"] == pytest.approx(0.0, abs=1e-7)  # that gate reproduces the target
    assert metrics["readout_frame_accuracy"] == 1.0
    assert metrics["mae"] > 0.05  # σ·intensity: the default readout, before calibration
    again = ValidationSums.from_vector(sums.vector())
    assert again.readout_abs_error == pytest.approx(sums.readout_abs_error)
    assert again.readout_pad_matches == sums.readout_pad_matches


def test_a_run_folder_with_a_space_is_suggested_shell_quoted(tmp_path: Path) -> None:
    # issue 38: "is a run folder: pass my runs/a/best.pt" failed when pasted
    run = tmp_path / "my runs" / "a"
    run.mkdir(parents=True)
    (run / "best.pt").write_bytes(b"weights")
    with pytest.raises(CheckpointError) as refused:
        check_checkpoint_path(run)
    assert refused.value.problem == f"is a run folder: pass '{run}/best.pt'"
    update_latest(run)
    with pytest.raises(CheckpointError) as refused:
        check_checkpoint_path(run.parent)
    runs = run.parent
    said = f"is a folder of runs: pass '{runs}/latest/best.pt' (or --runs-dir '{runs}')"
    assert refused.value.problem == said
