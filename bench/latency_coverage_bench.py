"""Do `felt latency`'s 95 % intervals hold the truth? Coverage over a grid of generated datasets
(issue 36, "Intervals that cover").

The grid is seeds × true latencies × frame clocks × conditions; each cell is one small example
dataset (``--episodes`` takes of ``--duration`` s at 160×120), its true latencies forgotten from
meta.json (the search starts from the paper's values, as on a rig nobody measured), measured by
``measure_latencies`` with its defaults. Per stream it prints the *coverage* (the share of the
datasets the stream was determined on whose pooled 95 % interval holds the truth), how many
datasets left it undetermined, the error (median, max |error|) and the interval widths, then the
machine and the date.

- RGB: the truth is the lag L the estimator measures for the clock (docs/latency.md, "Capture
  clocks"): the RGB latency for ``timestamps``; ``−offset`` for a ``timecode`` whose camera clock
  offset meta.json forgets; ``default QR latency − true QR latency`` for a ``qr`` clock.
- tactile: the pads' latency (both pads share it).

A condition is one more entry of :data:`CONDITIONS` (DemoConfig fields it overrides).

    python bench/latency_coverage_bench.py             # 24 plain datasets, a few minutes on 2 cores
    python bench/latency_coverage_bench.py --seeds 1 2 --conditions hysteresis compliant normalised \
        already-grasping off-centre                   # the generator's conditions, 12 datasets each
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices; see latency/run.py

import numpy as np  # noqa: E402

from feltcli.base.defaults import QR_LATENCY_S  # noqa: E402
from feltcli.latency.estimate import Pooled  # noqa: E402
from feltcli.latency.report import LatencyReport  # noqa: E402
from feltcli.latency.run import measure_latencies  # noqa: E402
from feltcli.raw.demo import DemoConfig, generate_raw_dataset  # noqa: E402

TRUTHS = ((0.22, 0.008), (0.42, 0.045))
"""(RGB, tactile) true latencies (s), either side of the paper's 0.315 / 0.020."""
CAMERA_OFFSET_S = 0.2  # timecode: host time = camera clock + this; meta.json forgets it
QR_TRUE_LATENCY_S = 0.15  # qr: the phone's true latency; meta.json forgets it (sync uses QR_LATENCY_S)
CLOCKS: dict[str, dict[str, object]] = {
    "timestamps": {},
    "timecode": {"clock": "timecode", "camera_clock_offset_s": CAMERA_OFFSET_S},
    "qr": {"clock": "qr", "qr_latency_s": QR_TRUE_LATENCY_S},
}
CONDITIONS: dict[str, dict[str, object]] = {
    "plain": {},
    "hysteresis": {"pressure": "hysteresis"},  # higher pressure while opening than while closing
    "compliant": {"pressure": "compliant"},  # pressure keeps rising after the width stops
    "normalised": {"normalised_tactile": True},  # each contact frame scaled to peak 1 (TitW's driver)
    "already-grasping": {"start_grasping": True},  # each take starts holding its first object
    "off-centre": {"off_centre_touch": True},  # one pad touches first, at an edge row
}
"""The generator's conditions (DemoConfig overrides): each is one more row of the grid."""
STREAMS = ("rgb", "tactile")
FORGOTTEN = ("rgb_latency_s", "tactile_latency_s", "robot_latency_s", "camera_clock_offset_s", "qr_latency_s")


@dataclass(frozen=True)
class Cell:
    seed: int
    truth: tuple[float, float]
    clock: str
    condition: str

    @property
    def generator_seed(self) -> int:
        """Every (seed, truth, clock) its own recordings, so the datasets' errors are independent;
        the conditions of one of them share its takes (a condition changes what the pads feel)."""
        return 100 * self.seed + 10 * TRUTHS.index(self.truth) + list(CLOCKS).index(self.clock)

    def config(self, episodes: int, duration_s: float) -> DemoConfig:
        overrides = {**CLOCKS[self.clock], **CONDITIONS[self.condition]}
        return DemoConfig(
            n_episodes=episodes, duration_s=duration_s, width=160, height=120, seed=self.generator_seed,
            rgb_latency_s=self.truth[0], tactile_latency_s=self.truth[1], tactile_format="npz",
            robot_format="npz", with_mask=False, **overrides,  # type: ignore[arg-type]
        )  # fmt: skip

    def rgb_truth(self) -> float:
        """The lag L the RGB estimator measures under this clock."""
        if self.clock == "timecode":
            return -CAMERA_OFFSET_S
        if self.clock == "qr":
            return QR_LATENCY_S - QR_TRUE_LATENCY_S
        return self.truth[0]


def dataset(config: DemoConfig, cache: Path) -> Path:
    """The generated dataset of ``config`` (cached by its settings), its latencies forgotten."""
    key = hashlib.sha1(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:10]
    raw = cache / f"raw-{key}"
    if not raw.exists():
        partial = cache / f".partial-{key}"
        shutil.rmtree(partial, ignore_errors=True)
        generate_raw_dataset(partial, config)
        for meta_path in partial.glob("*/meta.json"):
            meta = json.loads(meta_path.read_text())
            meta_path.write_text(json.dumps({k: v for k, v in meta.items() if k not in FORGOTTEN}))
        os.replace(partial, raw)
    return raw


def rgb_pooled(report: LatencyReport, clock: str) -> Pooled:
    family = "receive" if clock == "timestamps" else clock
    pool = report.rgb_clocks.get(family)
    return pool.latency if pool is not None else Pooled(None, None, 0)


@dataclass
class Outcome:
    """One stream on one dataset: the error (s) and the interval, or None when undetermined."""

    error_s: float | None = None
    width_s: float | None = None
    holds: bool = False


def outcome(pooled: Pooled, truth: float) -> Outcome:
    if not pooled.episodes_used or pooled.estimate_s is None or pooled.ci95_s is None:
        return Outcome()
    low, high = pooled.ci95_s
    return Outcome(pooled.estimate_s - truth, high - low, low <= truth <= high)


def machine() -> str:
    """Cores and the CPU model as lscpu names it."""
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(
            (ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), ""
        )
    except (OSError, subprocess.CalledProcessError):
        pass
    return f"{os.cpu_count()} cores, {model or 'CPU model unknown'}"


def summary_row(condition: str, stream: str, items: list[Outcome]) -> str:
    done = [o for o in items if o.error_s is not None]
    if not done:
        return f"| {condition} | {stream} | {len(items)} | {len(items)} | — | — | — | — | — |"
    errors = np.array([o.error_s for o in done]) * 1000
    widths = np.array([o.width_s for o in done]) * 1000
    covered = sum(o.holds for o in done)
    return (
        f"| {condition} | {stream} | {len(items)} | {len(items) - len(done)} | {covered}/{len(done)} = "
        f"{covered / len(done):.0%} | {np.median(errors):+.1f} | {np.abs(errors).max():.1f} "
        f"| {np.median(widths):.1f} | {widths.min():.1f} |"
    )


def summary(outcomes: dict[tuple[str, str], list[Outcome]]) -> list[str]:
    """One row per condition and stream (coverage among the datasets that determined the stream),
    and the whole grid's when it has several conditions."""
    lines = [
        "| condition | stream | datasets | undetermined | coverage | median error (ms) "
        "| max abs error (ms) | median CI width (ms) | min CI width (ms) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    conditions = list(dict.fromkeys(c for c, _ in outcomes))
    for condition in conditions:
        lines += [summary_row(condition, stream, outcomes[condition, stream]) for stream in STREAMS]
    if len(conditions) > 1:
        for stream in STREAMS:
            every = [o for (_, s), items in outcomes.items() if s == stream for o in items]
            lines.append(summary_row("all", stream, every))
    return lines


def cell_text(o: Outcome) -> str:
    if o.error_s is None or o.width_s is None:
        return "undetermined | —"
    return f"{o.error_s * 1000:+.1f} | {o.width_s * 1000:.1f}{'' if o.holds else ' MISS'}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "felt-latency-coverage")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    p.add_argument("--clocks", nargs="+", default=list(CLOCKS), choices=list(CLOCKS))
    p.add_argument("--conditions", nargs="+", default=["plain"], choices=list(CONDITIONS))
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--per-dataset", action="store_true", help="print one row per dataset too")
    args = p.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    cells = [
        Cell(seed, truth, clock, condition)
        for condition in args.conditions
        for clock in args.clocks
        for truth in TRUTHS
        for seed in args.seeds
    ]
    started = time.perf_counter()
    outcomes: dict[tuple[str, str], list[Outcome]] = {}
    rows = []
    for k, cell in enumerate(cells):
        raw = dataset(cell.config(args.episodes, args.duration), args.cache)
        report = measure_latencies(raw, workers=args.workers)
        rgb = outcome(rgb_pooled(report, cell.clock), cell.rgb_truth())
        tactile = outcome(report.pooled["tactile"], cell.truth[1])
        outcomes.setdefault((cell.condition, "rgb"), []).append(rgb)
        outcomes.setdefault((cell.condition, "tactile"), []).append(tactile)
        rows.append(
            f"| {cell.condition} | {cell.clock} | {cell.generator_seed} "
            f"| {cell.truth[0]:.3f} / {cell.truth[1]:.3f} | {cell_text(rgb)} | {cell_text(tactile)} |"
        )
        print(f"  [{k + 1}/{len(cells)}] {rows[-1]}", file=sys.stderr, flush=True)
    if args.per_dataset:
        print("| condition | clock | seed | true RGB / tactile (s) | RGB error (ms) | RGB CI width (ms) "
              "| tactile error (ms) | tactile CI width (ms) |")  # fmt: skip
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        print("\n".join(rows))
        print()
    grid = (
        f"{len(cells)} datasets: seeds {args.seeds} × truths {list(TRUTHS)} × clocks {args.clocks} "
        f"× conditions {args.conditions}; {args.episodes} takes of {args.duration:g} s at 160×120 each"
    )
    print(grid)
    print("\n".join(summary(outcomes)))
    print(f"machine: {machine()}; {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; "
          f"{time.perf_counter() - started:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()
