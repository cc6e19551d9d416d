"""LPIPS (AlexNet v0.1) written in the project: weight loading, the reference computation, unavailability."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from feltcli.base.errors import CheckpointError, ConfigError
from feltcli.cli import main
from feltcli.eval.lpips import (
    ALEXNET_FILENAME,
    LPIPS_CHANNELS,
    AlexNetFeatures,
    LpipsScorer,
    load_lpips,
    load_lpips_scorer,
    tactile_to_lpips_input,
)
from helpers.tactile_stores import noisy_prediction, synthetic_tactile, write_store


def write_random_weights(folder: Path, seed: int = 0) -> tuple[Path, Path]:
    """A torchvision-format AlexNet file and an LPIPS-format heads file, random but deterministic."""
    torch.manual_seed(seed)
    folder.mkdir(parents=True, exist_ok=True)
    trunk = AlexNetFeatures().state_dict()  # keys features.{0,3,6,8,10}.{weight,bias}
    trunk["classifier.1.weight"] = torch.randn(8, 16)  # torchvision files carry classifier.* keys too
    trunk["classifier.1.bias"] = torch.zeros(8)
    alexnet = folder / ALEXNET_FILENAME
    torch.save(trunk, alexnet)
    heads = {f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1) for i, c in enumerate(LPIPS_CHANNELS)}
    heads_path = folder / "alex.pth"
    torch.save(heads, heads_path)
    return alexnet, heads_path


def reference_lpips(x0: torch.Tensor, x1: torch.Tensor, alexnet: Path, heads: Path) -> torch.Tensor:
    """LPIPS v0.1 written out from the published recipe with functional ops on the raw state dicts."""
    w = torch.load(alexnet, weights_only=True)
    h = torch.load(heads, weights_only=True)
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)

    def taps(x: torch.Tensor) -> list[torch.Tensor]:
        x = (x - shift) / scale
        r1 = F.relu(F.conv2d(x, w["features.0.weight"], w["features.0.bias"], stride=4, padding=2))
        r2 = F.relu(F.conv2d(F.max_pool2d(r1, 3, 2), w["features.3.weight"], w["features.3.bias"], padding=2))
        r3 = F.relu(F.conv2d(F.max_pool2d(r2, 3, 2), w["features.6.weight"], w["features.6.bias"], padding=1))
        r4 = F.relu(F.conv2d(r3, w["features.8.weight"], w["features.8.bias"], padding=1))
        r5 = F.relu(F.conv2d(r4, w["features.10.weight"], w["features.10.bias"], padding=1))
        return [r1, r2, r3, r4, r5]

    total = torch.zeros(x0.shape[0])
    for k, (a, b) in enumerate(zip(taps(x0), taps(x1), strict=True)):
        a = a / (torch.sqrt((a**2).sum(1, keepdim=True)) + 1e-10)
        b = b / (torch.sqrt((b**2).sum(1, keepdim=True)) + 1e-10)
        total += (((a - b) ** 2) * h[f"lin{k}.model.1.weight"]).sum(1).mean(dim=(1, 2))
    return total


def test_lpips_equals_the_reference_recipe_and_is_zero_for_identical_and_symmetric(tmp_path: Path) -> None:
    alexnet, heads = write_random_weights(tmp_path / "w")
    scorer, status = load_lpips_scorer(alexnet, heads)
    assert status == "ok" and isinstance(scorer, LpipsScorer)
    rng = np.random.default_rng(0)
    gt = synthetic_tactile(6, rng)
    pred = noisy_prediction(gt, rng)
    d = scorer.distances(pred, gt)
    x0, x1 = tactile_to_lpips_input(pred), tactile_to_lpips_input(gt)
    np.testing.assert_allclose(d, reference_lpips(x0, x1, alexnet, heads).numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(scorer.distances(gt, pred), d, rtol=1e-5, atol=1e-7)
    assert np.all(scorer.distances(gt, gt) == 0.0)
    assert np.all(d > 0)  # nonnegative heads, different images


def test_scorer_batches_give_the_same_values(tmp_path: Path) -> None:
    alexnet, heads = write_random_weights(tmp_path / "w")
    rng = np.random.default_rng(1)
    gt = synthetic_tactile(9, rng)
    pred = noisy_prediction(gt, rng)
    big, _ = load_lpips_scorer(alexnet, heads, batch_size=64)
    small, _ = load_lpips_scorer(alexnet, heads, batch_size=2)
    np.testing.assert_allclose(big.distances(pred, gt), small.distances(pred, gt), rtol=1e-5, atol=1e-7)


def test_tactile_input_is_clipped_scaled_to_minus_one_one_and_upsampled() -> None:
    tactile = np.zeros((2, 12, 64), dtype=np.float32)
    tactile[0] = 1.7  # a prediction above the sensor range is clipped to 1
    tactile[1, :, :32] = -0.3  # below 0 -> 0
    x = tactile_to_lpips_input(tactile)
    assert x.shape == (2, 3, 48, 256)
    assert torch.all(x[0] == 1.0) and torch.all(x[1] == -1.0)
    assert torch.equal(x[:, 0], x[:, 2])  # the channel is repeated


def test_defaults_find_the_torch_hub_cache_and_an_installed_lpips_package_without_importing_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    torch_home = tmp_path / "torch_home"
    alexnet, heads = write_random_weights(torch_home / "hub" / "checkpoints")
    monkeypatch.setenv("TORCH_HOME", str(torch_home))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    scorer, status = load_lpips_scorer()
    assert scorer is None and "LPIPS v0.1 heads not found" in status and "--lpips-heads" in status
    package = tmp_path / "site" / "lpips"
    (package / "weights" / "v0.1").mkdir(parents=True)
    (package / "__init__.py").write_text("raise RuntimeError('lpips must not be imported')\n")
    heads.rename(package / "weights" / "v0.1" / "alex.pth")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    scorer, status = load_lpips_scorer()
    assert status == "ok" and scorer is not None
    assert scorer.settings["heads"] == str(package / "weights" / "v0.1" / "alex.pth")
    assert scorer.settings["alexnet_weights"] == str(alexnet)


def test_without_weights_lpips_is_unavailable_with_the_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    scorer, status = load_lpips_scorer()
    assert scorer is None
    assert "AlexNet weights not found" in status and ALEXNET_FILENAME in status


def test_wrong_weight_files_name_the_file_and_the_keys(tmp_path: Path) -> None:
    alexnet, heads = write_random_weights(tmp_path / "w")
    broken = tmp_path / "broken.pth"
    state = torch.load(heads, weights_only=True)
    del state["lin3.model.1.weight"]
    torch.save(state, broken)
    with pytest.raises(CheckpointError, match="missing keys lin3.model.1.weight") as info:
        load_lpips(alexnet, broken)
    assert str(broken) in str(info.value)
    with pytest.raises(CheckpointError, match="shape mismatch features.0.weight"):
        load_lpips(_wrong_trunk(tmp_path), heads)
    with pytest.raises(CheckpointError, match="not found"):
        load_lpips_scorer(tmp_path / "nope.pth", heads)  # an explicit path that is missing is an error
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="not a torch weights file"):
        load_lpips(garbage, heads)


def _wrong_trunk(tmp_path: Path) -> Path:
    state = AlexNetFeatures().state_dict()
    state["features.0.weight"] = torch.zeros(64, 3, 7, 7)
    path = tmp_path / "wrong_trunk.pth"
    torch.save(state, path)
    return path


def test_too_small_upsample_size_is_refused(tmp_path: Path) -> None:
    alexnet, heads = write_random_weights(tmp_path / "w")
    with pytest.raises(ConfigError, match="at least 31 pixels"):
        load_lpips_scorer(alexnet, heads, size=(24, 128))


def test_felt_metrics_reports_lpips_with_given_weights(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    alexnet, heads = write_random_weights(tmp_path / "w")
    rng = np.random.default_rng(2)
    gt = [synthetic_tactile(12, rng), synthetic_tactile(8, rng)]
    gt_path = write_store(tmp_path / "gt.zarr", gt)
    same_path = write_store(tmp_path / "same.zarr", gt)
    out_json = tmp_path / "m.json"
    args = [
        "metrics",
        str(same_path),
        str(gt_path),
        "--lpips-weights",
        str(alexnet),
        "--lpips-heads",
        str(heads),
    ]
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--json", str(out_json)])
    _, err = capsys.readouterr()
    assert exit_info.value.code in (0, None), err
    data = json.loads(out_json.read_text())
    assert data["lpips_status"] == "ok"
    assert data["overall"]["lpips"]["value"] == 0.0 and data["overall"]["lpips"]["count"] == 20
    assert data["settings"]["lpips"]["size"] == [48, 256]
    assert data["per_episode"][1]["lpips"] == 0.0
