"""What `felt latency` says on tactile data it was not built on: the example generator's conditions
(docs/raw-format.md) on a few takes with known latencies, one table row per condition.

    python bench/latency_conditions_bench.py WORK_DIR                      # 3 takes x 5 s, seed 7
    python bench/latency_conditions_bench.py WORK_DIR --episodes 8 --seed 11

Each row: the pooled tactile estimate and its 95 % interval, how many takes it pools, whether the
interval holds the truth ("yes", "NO": a confident wrong number, or "—": undetermined); then the
first undetermined take's reason of each condition that has one. docs/latency.md ("Data the
estimator cannot time") shows its table.
"""

from __future__ import annotations

import argparse
import json
import shutil
import textwrap
from pathlib import Path

from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset

TRUTH_RGB_S, TRUTH_TACTILE_S = 0.262, 0.047
CONDITIONS: dict[str, dict[str, object]] = {
    "width (default)": {},
    "hysteresis": {"pressure": "hysteresis"},
    "compliant": {"pressure": "compliant"},
    "normalised": {"normalised_tactile": True},
    "already grasping": {"start_grasping": True},
    "off-centre touch": {"off_centre_touch": True},
}


def forget_latencies(raw: Path) -> None:
    """The search starts from the paper's latencies, as on a rig nobody measured."""
    for meta_path in raw.glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        for key in ("rgb_latency_s", "tactile_latency_s", "robot_latency_s"):
            meta.pop(key, None)
        meta_path.write_text(json.dumps(meta))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("work_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    takes = f"{args.episodes} takes x {args.duration:g} s"
    print(f"truth: tactile {TRUTH_TACTILE_S:.3f} s; {takes}, seed {args.seed}")
    print(f"{'condition':<17} {'tactile s':>9} {'95 % interval':>17} {'ok':>3} {'holds':>5}")
    notes = []
    for name, condition in CONDITIONS.items():
        raw = args.work_dir / name.split()[0]
        shutil.rmtree(raw, ignore_errors=True)
        config = DemoConfig(
            n_episodes=args.episodes, duration_s=args.duration, width=160, height=120,
            rgb_latency_s=TRUTH_RGB_S, tactile_latency_s=TRUTH_TACTILE_S, tactile_format="npz",
            robot_format="npz", with_mask=False, seed=args.seed, **condition,
        )  # fmt: skip
        generate_raw_dataset(raw, config)
        forget_latencies(raw)
        report = measure_latencies(raw)
        pooled = report.pooled["tactile"]
        reasons = [e.tactile.reason for e in report.episodes if e.tactile.status != "ok"]
        if pooled.episodes_used and pooled.ci95_s is not None and pooled.estimate_s is not None:
            lo, hi = pooled.ci95_s
            figures = f"{pooled.estimate_s:>9.4f} {f'[{lo:.4f}, {hi:.4f}]':>17}"
            holds = "yes" if lo <= TRUTH_TACTILE_S <= hi else "NO"
        else:
            figures, holds = f"{'—':>9} {'—':>17}", "—"
        print(f"{name:<17} {figures} {pooled.episodes_used:>3} {holds:>5}")
        if reasons:
            notes.append(textwrap.fill(f"{name}: {reasons[0]}", 80, subsequent_indent="    "))
    print("\n".join(notes))


if __name__ == "__main__":
    main()
