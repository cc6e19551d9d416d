"""bench/ablation_bench.py's orderings: "better" means a smaller loss (the energy ratio's distance to
1), and a difference within the seeds' spread is called so."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "ablation_bench.py"


@pytest.fixture(scope="module")
def ablation_bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("ablation_bench", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["ablation_bench"] = module
    spec.loader.exec_module(module)
    return module


def energy_verdict(bench: ModuleType, full: list[float], other: list[float]) -> str:
    return bench.verdict(full, other, bench.LOSSES["energy_ratio"][1])


def test_energy_ratio_farther_from_one_on_the_other_side_is_within_spread(ablation_bench: ModuleType) -> None:
    # Raw means 0.8 and 1.25 differ by 0.45 (> spread 0.1), but the distances to 1 are 0.20 and
    # 0.25: within the spread of the distances (0.1).
    verdict = energy_verdict(ablation_bench, [0.7, 0.8, 0.9], [1.15, 1.25, 1.35])
    assert verdict.startswith("within spread")
    assert "0.2 vs 0.25" in verdict


def test_energy_ratio_closer_to_one_by_more_than_the_spread_is_better(ablation_bench: ModuleType) -> None:
    assert energy_verdict(ablation_bench, [0.98, 1.0, 1.02], [1.3, 1.32, 1.34]).startswith("full better")
    assert energy_verdict(ablation_bench, [0.6, 0.62, 0.64], [1.1, 1.12, 1.1]).startswith("full WORSE")


def test_an_ablation_predicting_zeros_in_some_seeds_is_judged_by_distance(ablation_bench: ModuleType) -> None:
    # Seeds at 0 (all zeros) are distance 1; one trained seed at 1.03 is distance 0.03: the mean
    # distance 0.677 against the full model's 0.333, with a spread of 0.56 over the ablation's seeds.
    verdict = energy_verdict(ablation_bench, [1.2, 1.333, 1.466], [0.0, 0.0, 1.03])
    assert verdict.startswith("within spread")


def test_accuracy_scores_are_better_when_higher(ablation_bench: ModuleType) -> None:
    loss = ablation_bench.LOSSES["frame_accuracy"][1]
    assert ablation_bench.verdict([0.90, 0.91, 0.92], [0.80, 0.81, 0.82], loss).startswith("full better")
    assert ablation_bench.verdict([0.90, 0.91, 0.92], [0.895, 0.92, 0.93], loss).startswith("within spread")


def test_orderings_name_the_loss_they_compare(ablation_bench: ModuleType) -> None:
    def scores(energy: float) -> object:
        return ablation_bench.Scores(values={"energy_ratio": energy})

    results = {
        "none": [scores(v) for v in (0.7, 0.8, 0.9)],
        "single-decoder": [scores(v) for v in (1.15, 1.25, 1.35)],
    }
    (line,) = ablation_bench.orderings(results)
    assert line.startswith("energy_ratio (by |ER - 1|): single-decoder: within spread")


def test_an_ablation_no_better_than_zeros_is_still_predicted_and_scored(
    ablation_bench: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # felt augment refuses a run that recorded "no better than all zeros" unless forced; a 1-epoch
    # ablation can be such a run, and the bench stopped with CalledProcessError on it
    calls: list[tuple[object, ...]] = []
    monkeypatch.setattr(ablation_bench, "has_prediction", lambda store, key: False)
    monkeypatch.setattr(ablation_bench, "felt", lambda *args: calls.append(args))
    run = ablation_bench.Run("single-decoder", 0, tmp_path, epochs=1)
    ablation_bench.predict(run, tmp_path / "heldout.zarr")
    (args,) = calls
    assert args[0] == "augment" and "--force" in args and "--overwrite" in args
