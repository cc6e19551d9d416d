"""The paper's prediction-ablation table at the tiny scale: the full model against its three ablations.

Trains the ``tiny`` preset and each of its ablations (``feltcli.base.defaults.ABLATIONS``: no panel
exchange, single decoder, no conv head) on the example dataset that ``make demo`` builds (240
training episodes, 24 held-out episodes of another seed), for ``--seeds`` seeds each, with the same
data and the same budget (the preset's epochs, or ``--epochs`` for every run); writes each run's
prediction for the held-out episodes with ``felt augment`` and scores it with ``felt metrics``'s
core (the four metrics of the paper, MAE and the contact events). Prints the table in the layout
of the paper's Table "prediction ablation" (``tab:prediction_ablation``), mean ± standard
deviation over seeds, with the paper's xArm numbers beside it, and which orderings hold.

Every step is a ``felt`` command in a subprocess (what a user runs) except the scoring, which calls
:func:`feltcli.eval.metrics.evaluate_stores`. Steps already done in ``--work`` are skipped, so an
interrupted bench continues where it stopped and ``--score-only`` re-scores finished runs.

    nice -n 15 python bench/ablation_bench.py                    # 4 variants x 3 seeds, demo/ablation
    nice -n 15 python bench/ablation_bench.py --epochs 1         # the same at a 1-epoch budget
    python bench/ablation_bench.py --seeds 1 --variants none,no-conv-head
    python bench/ablation_bench.py --score-only --json demo/ablation/table.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from feltcli.base.defaults import ABLATIONS, DEFAULT_TACTILE_KEY
from feltcli.eval.metrics import MetricsConfig, MetricsReport, evaluate_stores
from feltcli.store.replay_buffer import KEY_STATE_ATTR, ReplayBuffer

REPO = Path(__file__).resolve().parents[1]
RAW_OPTS = ["--duration", "2.5", "--fps", "6"]  # examples/demo.sh

LABELS = {
    "none": "FELT (tiny)",
    "no-panel-exchange": "w/o Panel Exchange",
    "single-decoder": "w/o Dual-Branch Decoder",
    "no-conv-head": "w/o Conv Head",
}
# The paper's Table "prediction ablation" (xArm test set): LPIPS, energy ratio, frame accuracy,
# panel asymmetry error.
PAPER = {
    "none": (0.191, 1.123, 0.816, 0.738),
    "no-panel-exchange": (0.192, 0.661, 0.774, 1.175),
    "single-decoder": (0.216, 0.122, 0.616, 2.225),
    "no-conv-head": (0.213, 0.259, 0.665, 1.225),
}


def felt(*args: str | os.PathLike[str]) -> None:
    """One ``felt`` command, in this interpreter (the tree on PYTHONPATH), output shown, failure fatal."""
    subprocess.run([sys.executable, "-m", "feltcli", *map(str, args)], check=True, cwd=REPO)


def build_data(work: Path) -> tuple[Path, Path]:
    """The demo's stores: 240 training episodes, 24 held-out episodes of seed 1 (examples/demo.sh)."""
    train, heldout = work / "train.zarr", work / "heldout.zarr"
    make_raw = [sys.executable, str(REPO / "examples" / "make_demo_raw.py")]
    if not train.exists():
        subprocess.run([*make_raw, work / "raw", "--episodes", "240", *RAW_OPTS, "--overwrite"], check=True)
        felt("sync", work / "raw", train, "--overwrite")
    if not heldout.exists():
        subprocess.run(
            [*make_raw, work / "raw_heldout", "--episodes", "24", "--seed", "1", *RAW_OPTS, "--overwrite"],
            check=True,
        )
        felt("sync", work / "raw_heldout", heldout, "--overwrite")
    return train, heldout


@dataclass
class Run:
    """One trained variant: its run folder and the prediction key it writes into the held-out store."""

    variant: str
    seed: int
    work: Path
    epochs: int | None = None  # None: the preset's budget

    @property
    def budget(self) -> str:
        return "" if self.epochs is None else f"_e{self.epochs}"

    @property
    def out(self) -> Path:
        return self.work / "runs" / f"{self.variant}-s{self.seed}{self.budget}"

    @property
    def key(self) -> str:
        return f"{DEFAULT_TACTILE_KEY}_pred_{self.variant.replace('-', '_')}_s{self.seed}{self.budget}"

    def trained(self) -> bool:
        return (self.out / "summary.json").is_file()


def train_run(run: Run, train: Path, timings: dict[str, float], timings_path: Path) -> None:
    if run.trained():
        return
    start = time.perf_counter()
    budget = [] if run.epochs is None else ["--epochs", str(run.epochs)]
    felt(
        "train", train, "--out", run.out, "--preset", "tiny", "--ablation", run.variant,
        "--seed", str(run.seed), "--overwrite", *budget,
    )  # fmt: skip
    timings[run.out.name] = time.perf_counter() - start
    timings_path.write_text(json.dumps(timings, indent=2) + "\n")


def has_prediction(store: Path, key: str) -> bool:
    with ReplayBuffer.open(store, "r") as rb:
        return key in rb and KEY_STATE_ATTR in rb.key_attrs(key) and rb.key_state(key).complete


def predict(run: Run, heldout: Path) -> None:
    if not has_prediction(heldout, run.key):
        # --force: an ablation no better than all zeros is a result to score, not a checkpoint to
        # refuse (augment refuses such a run by default)
        checkpoint = run.out / "best.pt"
        felt("augment", heldout, "--checkpoint", checkpoint, "--key", run.key, "--overwrite", "--force")


@dataclass
class Scores:
    """Every figure of one run on the held-out episodes."""

    values: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, report: MetricsReport) -> Scores:
        values = {name: v.value for name, v in report.overall.items()}
        events = report.events
        if events is not None:
            values["onset_ms"] = events.onset_ms.mean_signed.value
            values["onset_abs_ms"] = events.onset_ms.median_abs.value
            values["release_ms"] = events.release_ms.mean_signed.value
            values["release_abs_ms"] = events.release_ms.median_abs.value
            values["event_precision"] = events.precision.value
            values["event_recall"] = events.recall.value
            values["event_f1"] = events.f1.value
            values["contact_coverage"] = events.coverage.value
        return cls(values)


def score(heldout: Path, key: str) -> Scores:
    config = MetricsConfig(bootstrap_resamples=0)  # the spread reported is over seeds
    return Scores.of(evaluate_stores(heldout, heldout, pred_key=key, config=config))


COLUMNS = (  # (score name, header, digits)
    ("lpips", "LPIPS", 3),
    ("energy_ratio", "Energy", 3),
    ("frame_accuracy", "FrameAcc", 3),
    ("panel_asymmetry_error", "PanelAsym", 3),
    ("mae", "MAE", 4),
    ("onset_ms", "onset ms", 0),
    ("onset_abs_ms", "median abs onset ms", 0),
    ("release_ms", "release ms", 0),
    ("event_f1", "event F1", 3),
)


def finite_mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def mean_spread(values: list[float], digits: int) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    mean = float(np.mean(finite))
    if len(finite) < 2:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f}±{float(np.std(finite, ddof=1)):.{digits}f}"


def table(results: dict[str, list[Scores]], zeros: Scores | None) -> str:
    """Markdown rows in the paper's layout: measured mean ± std over seeds, then the paper's numbers."""
    header = ["variant", "seeds", *(h for _, h, _ in COLUMNS), "paper (LPIPS, Energy, FrameAcc, PanelAsym)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for variant, runs in results.items():
        cells = [mean_spread([r.values.get(n, math.nan) for r in runs], d) for n, _, d in COLUMNS]
        paper = ", ".join(f"{v:.3f}" for v in PAPER[variant])
        lines.append(f"| {LABELS[variant]} | {len(runs)} | " + " | ".join(cells) + f" | {paper} |")
    if zeros is not None:
        cells = [mean_spread([zeros.values.get(n, math.nan)], d) for n, _, d in COLUMNS]
        lines.append("| all zeros (reference) | - | " + " | ".join(cells) + " | - |")
    return "\n".join(lines)


# What each ordered score loses: lower is better. The energy ratio's target is 1, so a run is better
# when it is closer to 1 (an ablation at 1.25 is not "better" than the full model at 0.8).
LOSSES: dict[str, tuple[str, Callable[[float], float]]] = {
    "energy_ratio": ("|ER - 1|", lambda v: abs(v - 1.0)),
    "frame_accuracy": ("1 - accuracy", lambda v: 1.0 - v),
    "panel_asymmetry_error": ("error", lambda v: v),
    "mae": ("MAE", lambda v: v),
    "event_f1": ("1 - F1", lambda v: 1.0 - v),
}


def orderings(results: dict[str, list[Scores]]) -> list[str]:
    """For each paper column, MAE and event F1: is the full model better than each ablation?

    Each seed's score is turned into its loss first (``LOSSES``: the energy ratio's distance to 1,
    one minus an accuracy), then "better" / "WORSE" compares the mean losses over seeds, and
    "within spread" says the mean losses differ by no more than the larger standard deviation over
    seeds of the two runs' losses.
    """
    if "none" not in results:
        return []
    lines = []
    for name, (loss_name, loss) in LOSSES.items():
        full = [r.values.get(name, math.nan) for r in results["none"]]
        if not math.isfinite(finite_mean(full)):
            continue
        verdicts = []
        for variant, runs in results.items():
            if variant == "none":
                continue
            other = [r.values.get(name, math.nan) for r in runs]
            verdicts.append(f"{variant}: {verdict(full, other, loss)}")
        lines.append(f"{name} (by {loss_name}): " + "; ".join(verdicts))
    return lines


def verdict(full: list[float], other: list[float], loss: Callable[[float], float]) -> str:
    """The full model against one ablation, on the losses of their seeds (lower is better)."""
    full_loss = [loss(v) for v in full if math.isfinite(v)]
    other_loss = [loss(v) for v in other if math.isfinite(v)]
    a, b = finite_mean(full_loss), finite_mean(other_loss)
    if not (math.isfinite(a) and math.isfinite(b)):
        return "n/a"
    spread = max(finite_std(full_loss), finite_std(other_loss))
    figures = f"({a:.3g} vs {b:.3g}, spread {spread:.2g})"
    if abs(a - b) <= spread:
        return f"within spread {figures}"
    return f"full better {figures}" if a < b else f"full WORSE {figures}"


def finite_std(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.std(finite, ddof=1)) if len(finite) > 1 else 0.0


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=REPO / "demo" / "ablation", help="data, runs and timings")
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per variant")
    p.add_argument("--variants", default=",".join(ABLATIONS), help="comma-separated ablation names")
    p.add_argument("--epochs", type=int, default=None, help="budget for every run (default: the preset's 7)")
    p.add_argument("--score-only", action="store_true", help="score the runs already trained, train nothing")
    p.add_argument("--train-only", action="store_true", help="train and predict, score later (--score-only)")
    p.add_argument("--json", type=Path, default=None, help="write every run's scores here")
    args = p.parse_args()
    args.variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = sorted(set(args.variants) - set(ABLATIONS))
    if unknown:
        p.error(f"unknown variants {unknown}; known: {', '.join(ABLATIONS)}")
    return args


def main() -> None:
    args = parse_args()
    work: Path = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    train, heldout = build_data(work)
    timings_path = work / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    runs = [
        Run(v, s, work, args.epochs) for s in range(args.seeds) for v in args.variants
    ]  # seed-major: whole seeds first
    for run in runs:
        if not args.score_only:
            train_run(run, train, timings, timings_path)
        if run.trained():
            predict(run, heldout)
    if args.train_only:
        return
    results: dict[str, list[Scores]] = {}
    per_run: dict[str, dict[str, float]] = {}
    for run in runs:
        if run.trained():
            scores = score(heldout, run.key)
            results.setdefault(run.variant, []).append(scores)
            per_run[run.out.name] = scores.values
    if not has_prediction(heldout, "camera0_tactile_pred_zeros"):
        felt("baseline", "zeros", heldout, "--overwrite")
    zeros = score(heldout, "camera0_tactile_pred_zeros")
    print("\nheld-out episodes of seed 1 (24 episodes); mean ± std over seeds; LPIPS needs weights (n/a)")
    print(table(results, zeros))
    print("\ntraining wall time per run (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()))
    print("\nordering (mean over seeds; the paper: the full model better than each ablation)")
    print("\n".join(orderings(results)))
    if args.json is not None:
        payload = {"runs": per_run, "zeros": zeros.values, "train_wall_s": timings}
        args.json.write_text(json.dumps(payload, indent=2, allow_nan=True) + "\n")


if __name__ == "__main__":
    main()
