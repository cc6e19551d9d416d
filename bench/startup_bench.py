"""`felt` start-up: `--version` and every command's `--help` against importing the CLI libraries alone.

Issue 18: `felt --version` took 2.8 s because every command module imported torch, matplotlib and
zarr at start-up. The commands now import their core modules only when they run. The target is
≤ 0.5 s for each line below on the 2-core machine.

The bound, measured in the same run, is ``python -c "import typer, rich"``: what any Typer + Rich
CLI pays before its own code. Every round runs the bound and each `felt` line once, in turn, so
that load from other processes on a shared machine hits them alike; the figures are medians over
the rounds (the ratio is the median of each round's ratio to that round's bound).

    python bench/startup_bench.py                # 7 rounds
    python bench/startup_bench.py --rounds 15
    PYTHONPATH=OTHER/src python bench/startup_bench.py --module    # another source tree, e.g. before
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

TARGET_S = 0.5
BOUND = ("import typer, rich", [sys.executable, "-c", "import typer, rich"])
LINES = (
    "--version",
    "--help",
    "sync --help",
    "train --help",
    "augment --help",
    "metrics --help",
    "baseline --help",
    "baseline nn --help",
    "baseline zeros --help",
    "baseline mean-train-frame --help",
)


def felt_command(module: bool) -> list[str]:
    """The `felt` console script beside this Python (else, or with ``module``, `python -m feltcli`)."""
    script = Path(sys.executable).with_name("felt")
    return [str(script)] if script.is_file() and not module else [sys.executable, "-m", "feltcli"]


def seconds(argv: list[str]) -> float:
    start = time.perf_counter()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--module", action="store_true", help="time python -m feltcli (the same CLI)")
    args = parser.parse_args()

    felt = felt_command(args.module)
    runs = [BOUND] + [(f"felt {line}", [*felt, *line.split()]) for line in LINES]
    for _, argv in runs:  # warm the file cache and the bytecode
        seconds(argv)
    times: dict[str, list[float]] = {name: [] for name, _ in runs}
    for _ in range(args.rounds):
        for name, argv in runs:
            times[name].append(seconds(argv))

    bound = times[BOUND[0]]
    print(f"{' '.join(felt)}: {args.rounds} rounds, medians; target ≤ {TARGET_S * 1e3:.0f} ms each")
    print(f"{'bound: ' + BOUND[0]:36s} {statistics.median(bound) * 1e3:6.0f} ms")
    slowest = 0.0
    for name, _ in runs[1:]:
        median_s = statistics.median(times[name])
        ratio = statistics.median(t / b for t, b in zip(times[name], bound, strict=True))
        slowest = max(slowest, median_s)
        print(f"{name:36s} {median_s * 1e3:6.0f} ms = {ratio:4.1f}x the bound")
    verdict = "within" if slowest <= TARGET_S else "OVER"
    print(f"slowest median {slowest * 1e3:.0f} ms: {verdict} the {TARGET_S * 1e3:.0f} ms target")


if __name__ == "__main__":
    main()
