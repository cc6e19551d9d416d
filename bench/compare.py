"""Compare two versions of feltcli on one command: both checked out, run alternately, same machine.

    python bench/compare.py OLD NEW -- {python} bench/view_bench.py --rounds 1
    python bench/compare.py HEAD~1 HEAD --rounds 6 --figure 'whole .* ratio ([0-9.]+)' \\
        -- {python} bench/view_bench.py --store /data/example.zarr --rounds 1

OLD and NEW are any commits (``HEAD~3``, a tag, a sha). Each is checked out into a temporary git
worktree of this repository, and the command runs in that worktree with its ``src/`` first on
``PYTHONPATH``, so the command's own files (``bench/…``) and the feltcli it imports are that
version's. The rounds alternate ABBA (old, new, new, old, …) so that a drift of the machine's speed
hits both alike. Each run's figure is its wall time, or with ``--figure REGEX`` the first group of
the last match in its stdout. Printed: every run's figure, the medians, new ÷ old, and the machine
(cores, the CPU model as ``lscpu`` names it) and the date, to quote beside the result.

``{python}`` in the command is this interpreter; ``{side}`` is ``old`` or ``new``. The worktrees
are removed at the end; ``--keep`` leaves them.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Side:
    name: str
    commit: str
    tree: Path
    figures: list[float] = field(default_factory=list)


def git(*args: str, cwd: Path = REPO) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def machine() -> str:
    """Cores and the CPU model as lscpu names it (os.cpu_count() and /proc/cpuinfo without lscpu)."""
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(
            (ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), ""
        )
    except (OSError, subprocess.CalledProcessError):
        cpuinfo = Path("/proc/cpuinfo")
        if cpuinfo.exists():
            model = next((ln.split(":", 1)[1].strip() for ln in cpuinfo.read_text().splitlines()
                          if ln.startswith("model name")), "")  # fmt: skip
    return f"{os.cpu_count()} cores, {model or 'CPU model unknown'}"


def run_once(side: Side, command: list[str], figure: re.Pattern[str] | None) -> float:
    argv = [part.replace("{python}", sys.executable).replace("{side}", side.name) for part in command]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(side.tree / "src"), *filter(None, [env.get("PYTHONPATH")])])
    started = time.perf_counter()
    done = subprocess.run(argv, cwd=side.tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(
            f"{side.name} ({side.commit[:10]}): {' '.join(argv)} exited {done.returncode}\n"
            f"{done.stdout[-2000:]}{done.stderr[-2000:]}"
        )
    if figure is None:
        return wall
    matches = figure.findall(done.stdout)
    if not matches:
        raise SystemExit(
            f"{side.name}: --figure {figure.pattern!r} matched nothing in:\n{done.stdout[-2000:]}"
        )
    last = matches[-1]
    return float(last[0] if isinstance(last, tuple) else last)


def order(rounds: int) -> list[int]:
    """ABBA: 0 1 1 0 0 1 1 0 … (``rounds`` runs of each side)."""
    pattern = [0, 1, 1, 0]
    return [pattern[i % 4] for i in range(2 * rounds)]


def main(argv: list[str] | None = None) -> None:
    args_in = sys.argv[1:] if argv is None else argv
    if "--" not in args_in:
        raise SystemExit("usage: bench/compare.py OLD NEW [options] -- COMMAND ...")
    split = args_in.index("--")
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("old")
    parser.add_argument("new")
    parser.add_argument("--rounds", type=int, default=4, help="runs of each version (default 4)")
    parser.add_argument("--figure", help="regex whose first group in stdout is the figure (default: wall s)")
    parser.add_argument("--keep", action="store_true", help="leave the worktrees")
    args = parser.parse_args(args_in[:split])
    command = args_in[split + 1 :]
    if not command:
        raise SystemExit("no command after --")
    figure = re.compile(args.figure) if args.figure else None
    work = Path(tempfile.mkdtemp(prefix="felt-compare-"))
    sides = []
    try:
        for name, ref in (("old", args.old), ("new", args.new)):
            commit = git("rev-parse", "--verify", f"{ref}^{{commit}}")
            tree = work / name
            git("worktree", "add", "--detach", str(tree), commit)
            sides.append(Side(name, commit, tree))
        for k, index in enumerate(order(args.rounds)):
            side = sides[index]
            value = run_once(side, command, figure)
            side.figures.append(value)
            print(f"run {k + 1:2d}  {side.name} {side.commit[:10]}  {value:.4g}", flush=True)
    finally:
        if not args.keep:
            for side in sides:
                subprocess.run(
                    ["git", "worktree", "remove", "--force", str(side.tree)], cwd=REPO, check=False
                )
            shutil.rmtree(work, ignore_errors=True)
    what = f"figure {figure.pattern!r}" if figure else "wall seconds"
    old, new = (statistics.median(s.figures) for s in sides)
    print(f"\n{what}, {args.rounds} runs each, alternating ABBA; command: {' '.join(command)}")
    for side, med in zip(sides, (old, new), strict=True):
        spread = ", ".join(f"{v:.4g}" for v in side.figures)
        print(f"  {side.name} {side.commit[:10]}  median {med:.4g}  ({spread})")
    print(f"  new / old {new / old:.3f}" if old else "  new / old: old median is 0")
    print(f"  machine: {machine()}; {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC")


if __name__ == "__main__":
    main()
