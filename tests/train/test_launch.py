"""`felt train` in the core: options resolved into a run config and a device, the resume policy."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from feltcli.base.errors import ConfigError
from feltcli.train.launch import TrainLaunch, TrainRequest
from feltcli.train.resume import run_device


def test_a_new_run_takes_the_preset_then_the_config_file_then_the_flags(tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text("[train]\nepochs = 3\nlr = 0.01\n")
    request = TrainRequest(
        data=[tmp_path / "data.zarr"],
        out=tmp_path / "run",
        preset="paper",
        config_file=toml,
        overrides={"train": {"lr": 0.02, "device": "cpu"}, "generator": {"ablation": "single-decoder"}},
    )
    launch = TrainLaunch.prepare(request)
    assert launch.config is not None and launch.config.preset == "paper"
    assert (launch.config.train.epochs, launch.config.train.lr) == (3, 0.02)
    assert launch.config.generator.ablation == "single-decoder" and launch.device == "cpu"


def test_resume_refuses_settings_other_than_how_the_run_runs(tmp_path: Path) -> None:
    out = tmp_path / "run"
    for request in (
        TrainRequest(data=[], out=out, resume=True, overrides={"train": {"lr": 0.1}}),
        TrainRequest(data=[], out=out, resume=True, overrides={"augment": {"enabled": False}}),
        TrainRequest(data=[], out=out, resume=True, preset="paper"),
        TrainRequest(data=[], out=out, resume=True, config_file=tmp_path / "run.toml"),
    ):
        with pytest.raises(
            ConfigError, match="--resume continues a run with the settings in its config.json"
        ):
            TrainLaunch.prepare(request)


def test_a_resumed_run_without_runtime_flags_runs_on_the_device_of_its_config_json(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"train": {"device": "cpu"}}))
    launch = TrainLaunch.prepare(TrainRequest(data=[], out=out, resume=True, overrides={"train": {}}))
    assert launch.config is None and launch.device == "cpu"
    assert run_device(None, tmp_path / "elsewhere") == "auto"  # train() says what is missing


def test_a_device_or_precision_the_machine_cannot_run_is_refused_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match="unsupported device 'meta'"):
        TrainLaunch.prepare(TrainRequest(data=[], out=out, overrides={"train": {"device": "meta"}}))
    with pytest.raises(ConfigError, match="fp16 autocast is for GPUs"):
        TrainLaunch.prepare(
            TrainRequest(data=[], out=out, overrides={"train": {"device": "cpu", "precision": "fp16"}})
        )
    assert not out.exists()
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA is not available"):
            TrainLaunch.prepare(TrainRequest(data=[], out=out, overrides={"train": {"device": "cuda"}}))


def test_a_model_no_better_than_all_zeros_is_called_out_in_the_summary() -> None:
    from pathlib import Path

    from feltcli.train.events import TrainResult

    def result(mae: float) -> TrainResult:
        best = {"mae": mae, "zeros_mae": 0.07137, "step": 10.0}
        run = Path("run")
        return TrainResult(run, "done", 10, 1, run / "best.pt", run / "last.pt", best, best, {})

    [warning] = result(0.07137).warnings()
    assert "no better than predicting all zeros" in warning and "0.07137" in warning
    assert result(0.0713).warnings() == []
    assert result(0.08).to_dict()["warnings"] == result(0.08).warnings()


def test_the_start_line_counts_the_steps_that_will_run_and_the_summary_the_epoch_in_progress() -> None:
    # issue 38: "1008 steps" announced under --max-steps 120, then "steps / epochs 120 / 0"
    from feltcli.train.events import TrainEvent, TrainResult

    assert TrainEvent("start", total_steps=1008, stop_step=120).start_words() == (
        "120 steps, to --max-steps 120 of the schedule's 1008"
    )
    assert TrainEvent("start", total_steps=1008, stop_step=1008).start_words() == "1008 steps"
    resumed = TrainEvent("start", step=120, total_steps=1008, stop_step=1008)
    assert resumed.start_words() == "888 steps (steps 121..1008)"

    def result(steps: int, epochs: int, batch: int) -> TrainResult:
        run = Path("run")
        return TrainResult(run, "stopped", steps, epochs, None, run / "last.pt", {}, {}, {}, 126, batch)

    assert result(120, 0, 120).progress_words() == "120 steps, 0.95 of epoch 1"
    assert result(300, 2, 48).progress_words() == "300 steps, 2 epochs and 0.38 of epoch 3"
    assert result(1008, 8, 0).progress_words() == "1008 steps, 8 epochs"
    assert result(126, 1, 0).progress_words() == "126 steps, 1 epoch"
