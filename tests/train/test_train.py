"""The training loop and `felt train`: presets, run folder, learning, exact resume, refusals."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from feltcli.base.errors import CheckpointError, ConfigError
from feltcli.cli import main
from feltcli.model.checkpoint import read_checkpoint
from feltcli.model.generator import ABLATIONS
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.train.loop import (
    TrainEvent,
    apply_overrides,
    load_config_file,
    preset_config,
    train,
)
from feltcli.train.run_folder import METRIC_COLUMNS
from helpers.synthetic_tactile import micro_config, micro_toml, synthetic_episode, write_store

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_store(
        tmp_path_factory.mktemp("data") / "data.zarr", n_episodes=5, frames_per_episode=16, frame=56
    )


def _rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------------------- configuration
def test_paper_preset_is_the_supplement_protocol() -> None:
    c = preset_config("paper")
    t = c.train
    assert (t.lr, t.weight_decay, t.batch_size, t.epochs, t.warmup_epochs) == (2e-4, 0.003, 128, 40, 2.0)
    assert (t.precision, t.ema_decay, t.val_every_epochs, t.freeze_encoder) == ("bf16", 0.9999, 2, True)
    assert c.encoder.embed_dim == 768 and c.encoder.feature_layers == (3, 7, 11)
    assert c.generator.d_model == 768 and c.generator.readout_channels == 256 and c.augment.noise_std == 0.03


def test_tiny_preset_trains_its_small_conv_encoder_without_augmentation() -> None:
    c = preset_config("tiny")
    assert (c.encoder.architecture, c.encoder.img_size, c.encoder.conv_widths) == ("conv", 128, (32, 64, 128))
    assert (c.train.epochs, c.train.batch_size, c.train.lr, c.train.frame_cache_gib) == (7, 16, 2e-3, 2.0)
    assert not c.train.freeze_encoder and c.train.precision == "fp32" and not c.augment.enabled
    g = c.generator
    assert (g.d_model, g.num_heads, g.num_layers, g.readout_channels, g.conv_blocks) == (32, 2, 1, 32, 2)
    assert c.generator.token_dim == c.encoder.embed_dim == 128
    assert g.position_bias and g.num_tokens == c.encoder.num_patches == 64
    assert g.dense_query_init and g.dense_query_scale == 10.0 and g.weight_init == "xavier"
    paper = preset_config("paper")
    assert not paper.generator.position_bias and not paper.generator.dense_query_init
    assert paper.generator.weight_init == "trunc_normal" and paper.encoder.architecture == "vit"
    assert paper.augment.enabled


def test_unknown_preset_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        preset_config("huge")


def test_config_files_override_sections(tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text('[train]\nepochs = 3\nlr = 0.01\n[generator]\nablation = "no-conv-head"\n')
    config = apply_overrides(preset_config("tiny"), load_config_file(toml))
    assert (config.train.epochs, config.train.lr, config.generator.ablation) == (3, 0.01, "no-conv-head")
    js = tmp_path / "run.json"
    js.write_text(json.dumps({"encoder": {"embed_dim": 64, "conv_widths": [16, 32, 64]}}))
    config = apply_overrides(preset_config("tiny"), load_config_file(js))
    assert config.encoder.embed_dim == 64 and config.generator.token_dim == 64
    config = apply_overrides(preset_config("tiny"), {"encoder": {"img_size": 256}})
    assert config.generator.num_tokens == 256  # the position bias follows the encoder's token grid
    (tmp_path / "bad.toml").write_text("[optimizer]\nlr = 1\n")
    with pytest.raises(ConfigError, match="unknown config section"):
        load_config_file(tmp_path / "bad.toml")
    with pytest.raises(ConfigError, match="unknown train settings: learning_rate"):
        apply_overrides(preset_config("tiny"), {"train": {"learning_rate": 1.0}})


def test_cache_features_needs_a_frozen_encoder_and_no_augmentation() -> None:
    with pytest.raises(ConfigError, match="needs a frozen encoder"):
        apply_overrides(
            preset_config("tiny"), {"train": {"cache_features": True}, "augment": {"enabled": False}}
        )
    with pytest.raises(ConfigError, match="image augmentation"):
        apply_overrides(preset_config("paper"), {"train": {"cache_features": True}})
    config = apply_overrides(
        preset_config("paper"), {"train": {"cache_features": True}, "augment": {"enabled": False}}
    )
    assert config.train.cache_features


def test_training_takes_the_generators_devices_and_precisions() -> None:
    import feltcli.model.inference as inference
    import feltcli.train.loop as loop

    assert loop.PRECISIONS is inference.PRECISIONS == ("fp32", "bf16", "fp16")
    assert (
        loop.resolve_device is inference.resolve_device
        and loop.autocast_context is inference.autocast_context
    )
    assert apply_overrides(preset_config("paper"), {"train": {"precision": "fp16"}}).train.precision == "fp16"
    with pytest.raises(ConfigError, match="unknown precision 'fp8'"):
        apply_overrides(preset_config("paper"), {"train": {"precision": "fp8"}})


def test_fp16_training_on_the_cpu_is_refused(store: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="fp16 autocast is for GPUs"):
        train(micro_config(precision="fp16", device="cpu"), [store], tmp_path / "run")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="fp16 autocast needs a GPU")
def test_fp16_training_scales_its_loss_and_resumes_exactly(store: Path, tmp_path: Path) -> None:
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS
    config = micro_config(epochs=2, precision="fp16", device="cuda", deterministic=True)
    straight = train(config, [store], tmp_path / "straight")
    assert straight.status == "done" and all(np.isfinite(v) for v in straight.last_val.values())
    state = read_checkpoint(tmp_path / "straight" / "last.pt")
    assert state["grad_scaler"]["scale"] > 0
    train(replace(config, train=replace(config.train, max_steps=5)), [store], tmp_path / "resumed")
    train(None, [store], tmp_path / "resumed", resume=True)
    a, b = _state(tmp_path / "straight"), _state(tmp_path / "resumed")
    assert all(torch.equal(a[k], b[k]) for k in a)


# ---------------------------------------------------------------------------------- a run
AUGMENTED = {"epochs": 2, "augment": True, "deterministic": True, "val_at_start": True}  # 8 steps an epoch


@pytest.fixture(scope="module")
def finished_run(store: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[TrainEvent]]:
    """The uninterrupted :data:`AUGMENTED` run (frames read from the store in one loader worker, so the
    streamed, augmented, worker path runs) and its events: what the run folder holds, and what a
    stopped and resumed run, and a run on frames decoded into memory, must each reach exactly."""
    events: list[TrainEvent] = []
    run = tmp_path_factory.mktemp("runs") / "micro"
    train(micro_config(**AUGMENTED, num_workers=1), [store], run, on_event=events.append)
    return run, events


def test_run_folder_holds_config_metrics_and_checkpoints(finished_run: tuple[Path, list[TrainEvent]]) -> None:
    run, _ = finished_run
    assert {p.name for p in run.iterdir()} == {
        "config.json",
        "metrics.csv",
        "last.pt",
        "best.pt",
        "summary.json",
    }
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "micro" and config["train"]["epochs"] == 2
    split = config["data"]["split"]
    assert len(next(iter(split["val"].values()))) == 1 and len(next(iter(split["train"].values()))) == 4
    assert config["data"]["frame_size"] == 56
    assert (run.parent / "latest").resolve() == run.resolve()
    rows = _rows(run)
    assert list(rows[0]) == list(METRIC_COLUMNS)
    assert [r["step"] for r in rows if r["phase"] == "val"] == ["0", "8", "16"]
    last = read_checkpoint(run / "last.pt")
    assert (last["step"], last["epoch"], last["batch_in_epoch"]) == (16, 2, 0)


def test_summary_records_the_runs_warnings_for_felt_augment(
    finished_run: tuple[Path, list[TrainEvent]],
) -> None:
    # issue 38: the no-better-than-zeros warning was only printed, so felt augment could not see it
    run, _ = finished_run
    summary = json.loads((run / "summary.json").read_text())
    best = summary["best_val"]
    expected = (
        [
            f"the model is no better than predicting all zeros: validation MAE {best['mae']:.5f}, "
            f"all-zeros MAE {best['zeros_mae']:.5f} (train longer, or check the data's pairing)"
        ]
        if best["mae"] >= best["zeros_mae"]
        else []
    )
    assert summary["warnings"] == expected


def test_best_checkpoint_has_the_lowest_validation_mae(finished_run: tuple[Path, list[TrainEvent]]) -> None:
    run, _ = finished_run
    val = [r for r in _rows(run) if r["phase"] == "val"]
    best_row = min(val, key=lambda r: float(r["mae"]))
    best = read_checkpoint(run / "best.pt")
    assert best["step"] == int(best_row["step"])
    assert best["best_val_mae"] == pytest.approx(float(best_row["mae"]), rel=1e-5)


def test_progress_events_report_steps_losses_and_throughput(
    finished_run: tuple[Path, list[TrainEvent]],
) -> None:
    _, events = finished_run
    kinds = [e.kind for e in events]
    assert kinds[:2] == ["start", "validation"] and kinds[-1] == "done"
    steps = [e for e in events if e.kind == "step"]
    assert steps and all(
        e.frames_per_s > 0 and {"total", "contact", "intensity"} <= set(e.losses) for e in steps
    )
    assert all(e.batches == 8 for e in steps) and steps[-1].step == 16


def test_validation_loss_falls_well_below_its_start(store: Path, tmp_path: Path) -> None:
    # frames in memory train exactly as read from the store (tested below), without the reads; the
    # validations at the start and the end are the ones compared
    config = micro_config(
        epochs=6, batch_size=8, lr=3e-3, val_at_start=True, val_every_epochs=6, frame_cache_gib=1.0
    )
    train(config, [store], tmp_path / "run")
    val = [r for r in _rows(tmp_path / "run") if r["phase"] == "val"]
    start, end = float(val[0]["total"]), float(val[-1]["total"])
    assert end < 0.6 * start


@pytest.mark.slow
def test_overfits_a_few_frames(tmp_path: Path) -> None:
    """Slow: 150 optimiser steps, what it takes the micro model to fit four frames this far (fewer
    steps at a higher learning rate fit less); frames in memory save the store reads."""
    rng = np.random.default_rng(5)
    frames = synthetic_episode(40, rng, frame=56)
    keep = np.nonzero(frames["camera0_tactile"].max(axis=(1, 2)) > 0.3)[0][:4]
    episode = {k: v[keep] for k, v in frames.items()}
    for name in ("train", "val"):  # the validation store is a copy: validation measures the fit
        with ReplayBuffer.create(tmp_path / f"{name}.zarr") as rb:
            rb.add_episode(episode)
    config = micro_config(
        epochs=150, batch_size=4, lr=5e-3, val_every_epochs=150, val_at_start=True, ema_decay=0.0,
        frame_cache_gib=1.0,
    )  # 150 steps at lr 5e-3 fit as far as 300 at 3e-3 did: total 0.18x the start, mae 0.11x zeros
    train(config, [tmp_path / "train.zarr"], tmp_path / "run", val_data=[tmp_path / "val.zarr"])
    val = [r for r in _rows(tmp_path / "run") if r["phase"] == "val"]
    start, end = val[0], val[-1]
    assert float(end["total"]) < 0.25 * float(start["total"])
    assert float(end["mae"]) < 0.2 * float(end["zeros_mae"])
    assert float(end["frame_accuracy"]) == 1.0


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_every_ablation_trains(store: Path, tmp_path: Path, ablation: str) -> None:
    result = train(micro_config(ablation=ablation, max_steps=2), [store], tmp_path / "run")
    assert result.status == "stopped" and result.steps == 2
    assert read_checkpoint(tmp_path / "run" / "last.pt")["config"]["generator"]["ablation"] == ablation


def test_training_from_cached_features(store: Path, tmp_path: Path) -> None:
    config = micro_config(freeze_encoder=True, cache_features=True, epochs=1)
    result = train(config, [store], tmp_path / "run")
    assert result.status == "done" and result.steps == 8
    cache = list((tmp_path / "run" / "feature_cache").iterdir())
    assert [p.name for p in cache] == ["00-data.zarr"]
    assert result.best_val["frames"] == 16


# ---------------------------------------------------------------------------------- resume
def _state(run: Path) -> dict[str, torch.Tensor]:
    state = read_checkpoint(run / "last.pt")
    tensors = {f"model.{k}": v for k, v in state["model"].items()}
    tensors.update({f"ema.{k}": v for k, v in state["ema"].items()})
    return tensors


def test_resume_reaches_the_uninterrupted_weights_exactly(
    store: Path, finished_run: tuple[Path, list[TrainEvent]], tmp_path: Path
) -> None:
    straight_run, _ = finished_run
    stopped = train(micro_config(**AUGMENTED, max_steps=5), [store], tmp_path / "resumed")
    assert stopped.status == "stopped" and stopped.steps == 5
    result = train(None, [store], tmp_path / "resumed", resume=True)
    assert result.status == "done" and result.steps == 16
    a, b = _state(straight_run), _state(tmp_path / "resumed")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    rows = _rows(tmp_path / "resumed")
    # the same rows, and the one validation the stopped run made at its last step (it leaves a best.pt)
    straight = [(r["phase"], int(r["step"])) for r in _rows(straight_run)]
    resumed = [(r["phase"], int(r["step"])) for r in rows]
    assert [row for row in resumed if row != ("val", 5)] == straight and resumed.count(("val", 5)) == 1


def test_a_run_stopped_by_max_steps_before_its_first_validation_validates_and_leaves_best_pt(
    store: Path, tmp_path: Path
) -> None:
    # issue 27, case 5: `--max-steps` before the first validation left no best.pt for felt augment
    events: list[TrainEvent] = []
    result = train(micro_config(epochs=2, max_steps=2), [store], tmp_path / "run", on_event=events.append)
    assert result.status == "stopped" and result.steps == 2
    assert result.best_checkpoint == tmp_path / "run" / "best.pt" and result.best_checkpoint.is_file()
    assert [e.step for e in events if e.kind == "validation"] == [2]
    assert read_checkpoint(tmp_path / "run" / "last.pt")["best_val_mae"] == result.best_val["mae"]
    # issue 38: announced the schedule's 16 steps, and summed up "steps / epochs 2 / 0"
    [start] = [e for e in events if e.kind == "start"]
    assert start.start_words() == "2 steps, to --max-steps 2 of the schedule's 16"
    assert result.progress_words() == "2 steps, 0.25 of epoch 1"


@pytest.mark.parametrize("augment", [False, True])
def test_frames_decoded_into_memory_train_exactly_as_frames_read_from_the_store(
    store: Path, tmp_path: Path, augment: bool, request: pytest.FixtureRequest
) -> None:
    # The streamed run reads the store in a loader worker (num_workers 1); the run in memory augments
    # in one (without augmentation it needs none). The augmented case's streamed run is the module's
    # reference run.
    events: list[TrainEvent] = []
    settings = {**AUGMENTED, "augment": augment, "num_workers": 1}
    if augment:
        streamed: Path = request.getfixturevalue("finished_run")[0]
    else:
        settings["val_at_start"] = False  # one validation (and loader worker) fewer; the rows still match
        streamed = tmp_path / "streamed"
        train(micro_config(**settings), [store], streamed)
    train(micro_config(**settings, frame_cache_gib=1.0), [store], tmp_path / "cached", on_event=events.append)
    a, b = _state(streamed), _state(tmp_path / "cached")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    timing = {"time_s", "frames_per_s"}
    strip = [{k: v for k, v in r.items() if k not in timing} for r in _rows(streamed)]
    assert strip == [{k: v for k, v in r.items() if k not in timing} for r in _rows(tmp_path / "cached")]
    cache = [e for e in events if e.kind == "cache"]
    assert cache and cache[-1].batch == cache[-1].batches == 80 and cache[-1].message == "frames into memory"


def test_frames_too_large_for_the_memory_limit_are_read_from_the_store(store: Path, tmp_path: Path) -> None:
    events: list[TrainEvent] = []
    config = micro_config(max_steps=1, frame_cache_gib=1e-4)  # 80 frames of 56 px need ~3 MiB
    train(config, [store], tmp_path / "run", on_event=events.append)
    notes = [e.message for e in events if e.kind == "note"]
    assert len(notes) == 1 and "80 frames at 56 px need 3 MiB, more than frame_cache_gib 0.0001" in notes[0]
    assert not [e for e in events if e.kind == "cache"]
    # a resumed run may change the limit: it does not change what is learned
    result = train(micro_config(max_steps=2, frame_cache_gib=1.0), [store], tmp_path / "run", resume=True)
    assert result.steps == 2


def test_ctrl_c_finishes_the_step_saves_and_stops(store: Path, tmp_path: Path) -> None:
    def interrupt(event: TrainEvent) -> None:
        if event.kind == "step" and event.step == 4:
            os.kill(os.getpid(), signal.SIGINT)

    # Whatever SIGINT handling the test process inherited (a shell's background job starts with
    # SIGINT ignored), train installs its own handler and puts the previous one back.
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):  # at step 4 of the epoch's 8
        train(micro_config(epochs=1, log_every_steps=1), [store], tmp_path / "run", on_event=interrupt)
    state = read_checkpoint(tmp_path / "run" / "last.pt")
    assert (state["step"], state["batch_in_epoch"]) == (4, 4)
    assert (tmp_path / "run" / "best.pt").is_file()  # Ctrl-C after a step: validated once more
    assert signal.getsignal(signal.SIGINT) is before
    assert train(None, [store], tmp_path / "run", resume=True).steps == 8


def test_resume_refuses_other_settings_or_data(store: Path, tmp_path: Path) -> None:
    train(micro_config(max_steps=1), [store], tmp_path / "run")
    with pytest.raises(ConfigError, match="differ from the ones given"):
        train(micro_config(lr=1.0), [store], tmp_path / "run", resume=True)
    other = shutil.copytree(store, tmp_path / "other.zarr")
    with pytest.raises(ConfigError, match="same data stores"):
        train(None, [other], tmp_path / "run", resume=True)
    with pytest.raises(ConfigError, match="nothing to resume"):
        train(None, [store], tmp_path / "empty", resume=True)
    # Only how the run is executed may change: here its stopping point.
    assert train(micro_config(max_steps=3), [store], tmp_path / "run", resume=True).steps == 3


def test_an_existing_run_folder_needs_resume_or_overwrite(store: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(micro_config(max_steps=1), [store], run)
    with pytest.raises(ConfigError, match="run folder already exists"):
        train(micro_config(max_steps=1), [store], run)
    train(micro_config(max_steps=2), [store], run, overwrite=True)
    assert read_checkpoint(run / "last.pt")["step"] == 2
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"x")
    with pytest.raises(ConfigError, match="not a felt run"):
        train(micro_config(max_steps=1), [store], foreign, overwrite=True)
    assert (foreign / "cat.jpg").exists()


def test_paper_preset_without_weights_says_where_to_get_them(store: Path, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="DINOv2 weights are required") as info:
        train(preset_config("paper"), [store], tmp_path / "run")
    assert "dinov2_vitb14_pretrain.pth" in str(info.value)


# ---------------------------------------------------------------------------------- the command
def _cli(*args: str) -> int:
    with pytest.raises(SystemExit) as info:
        main(list(args))
    return int(info.value.code)


def test_felt_train_end_to_end(store: Path, tmp_path: Path) -> None:
    toml = micro_toml(tmp_path / "micro.toml", log_every_steps=2, ema_decay=0.9, lr=0.003)
    run = tmp_path / "runs" / "cli"
    code = _cli("train", str(store), "--out", str(run), "--config", str(toml), "--epochs", "1",
                "--batch-size", "8", "--no-augment", "--json", str(tmp_path / "summary.json"))  # fmt: skip
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "done" and summary["steps"] == 8
    assert summary["config"]["train"]["batch_size"] == 8 and summary["config"]["augment"]["enabled"] is False
    assert Path(summary["best_checkpoint"]).is_file()
    assert _cli("train", str(store), "--out", str(run), "--config", str(toml)) == 2  # exists
    assert (
        _cli("train", str(store), "--out", str(run), "--resume", "--epochs", "3") == 2
    )  # settings are the run's


def test_felt_train_quiet_max_steps_prints_no_bars_and_json_dash_is_stdout(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = micro_toml(tmp_path / "micro.toml", log_every_steps=2, ema_decay=0.9, lr=0.003)
    run = tmp_path / "runs" / "quiet"
    code = _cli("train", str(store), "--out", str(run), "--config", str(toml), "--max-steps", "1",
                "--batch-size", "8", "--no-augment", "--quiet", "--json", "-")  # fmt: skip
    out, err = capsys.readouterr()
    assert code == 0 and json.loads(out)["status"] == "stopped"  # stdout: the JSON alone
    assert "epoch 1/" not in err and "validation (EMA model)" in err and (run / "best.pt").is_file()


def test_felt_train_missing_store_is_one_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _cli("train", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "run")) == 2
    err = capsys.readouterr().err
    assert "missing.zarr" in err and "no such store" in err and "Traceback" not in err
    assert _cli("train", str(tmp_path / "x.zarr"), "--out", str(tmp_path / "r"), "--ablation", "nope") == 2
