"""The tactile estimator's bias and its per-episode intervals on the example generator's physical
streams (no files, no video): docs/latency.md, "Resolution".

For each tactile rate, ``--episodes`` physical episodes (raw.demo_scene.sample_episode, 6 s) are
stamped with a known tactile latency and timed against their own robot log by the squeeze
(:func:`tactile_latency`) and by each pad alone (:func:`pad_latency`). Printed per estimator: the
mean error with its standard error, the spread, the median stated standard error and resolution,
and the share of episodes whose ±1.96 standard errors hold the truth.

    python bench/latency_bias_bench.py                  # 40 episodes at 23 and 92 Hz, ~1 min
"""

from __future__ import annotations

import argparse
import datetime as dt
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from feltcli.latency.estimate import Reference, pad_latency, tactile_latency  # noqa: E402
from feltcli.latency.search import LagFit, LagWindow  # noqa: E402
from feltcli.raw.demo_config import DemoConfig  # noqa: E402
from feltcli.raw.demo_scene import sample_episode  # noqa: E402

TRUE_LATENCY_S = 0.020


def fits(config: DemoConfig, index: int) -> dict[str, LagFit]:
    ep = sample_episode(config, index)
    reference = Reference(ep.robot_t, ep.robot_width, ep.robot_pos, ep.robot_rotvec)
    window = LagWindow(TRUE_LATENCY_S)
    left_s, right_s = ep.left_t + TRUE_LATENCY_S, ep.right_t + TRUE_LATENCY_S
    return {
        "squeeze": tactile_latency(left_s, ep.left, right_s, ep.right, reference, window),
        "left pad": pad_latency(left_s, ep.left, reference, window),
        "right pad": pad_latency(right_s, ep.right, reference, window),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--seed", type=int, default=31)
    p.add_argument("--rates", type=float, nargs="+", default=[23.0, 92.0], help="tactile rates (Hz)")
    args = p.parse_args()
    print("| tactile Hz | estimator | episodes | mean error (ms) | sd (ms) | median se (ms) "
          "| median resolution (ms) | ±1.96 se holds |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for hz in args.rates:
        config = DemoConfig(n_episodes=args.episodes, duration_s=6.0, seed=args.seed, tactile_hz=hz)
        by_estimator: dict[str, list[LagFit]] = {}
        for i in range(args.episodes):
            for name, fit in fits(config, i).items():
                by_estimator.setdefault(name, []).append(fit)
        for name, all_fits in by_estimator.items():
            ok = [f for f in all_fits if f.status == "ok"]
            errors = np.array([(f.latency_s or 0.0) - TRUE_LATENCY_S for f in ok]) * 1000
            se = np.array([f.standard_error_s or 0.0 for f in ok]) * 1000
            resolution = np.array([f.resolution_s for f in ok]) * 1000
            holds = float(np.mean(np.abs(errors) <= 1.96 * se)) if len(ok) else float("nan")
            mean_se = errors.std() / np.sqrt(len(ok))
            print(
                f"| {hz:g} | {name} | {len(ok)} | {errors.mean():+.2f} ± {mean_se:.2f} "
                f"| {errors.std():.2f} | {np.median(se):.2f} | {np.median(resolution):.2f} | {holds:.0%} |"
            )
    print(f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
