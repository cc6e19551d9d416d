"""`felt merge` and sharded `felt sync` against bounds measured in the same run.

- **merge**: ``merge_stores`` of K synced stores (folders) into one, as MiB of store per second,
  against ``cp -r`` of the same store folders on the same disk (the bound: moving the same bytes
  without looking at them). Target: merge ÷ copy ≥ 0.5. Rounds alternate copy / merge; medians.
- **sharded sync**: ``torchrun --nproc-per-node 2 -m feltcli sync`` (each rank ``-w 1``, then rank 0
  merges) against one process ``felt sync -w 1`` on the same raw set, with the cores each keeps
  busy (CPU seconds of the process tree ÷ wall seconds): two ranks can gain at most what one process
  leaves idle.

    python bench/merge_bench.py                  # ~8 min on 2 cores (generation cached)
    python bench/merge_bench.py --rounds 5 --no-sharded
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.store.merge import merge_stores
from feltcli.sync.dataset import SyncSettings, sync_dataset

RAW = DemoConfig(n_episodes=12, duration_s=10.0, width=640, height=480, seed=31)
"""Twelve 10 s episodes (≈ 7,000 frames, ≈ 245 MiB): opening the stores and making the output's arrays
(≈ 0.2 s in all here) weigh less in the figure."""


def cached_raw(config: DemoConfig, cache: Path) -> Path:
    key = hashlib.sha1(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:10]
    out = cache / f"raw-{key}"
    if not out.exists():
        generate_raw_dataset(out, config)
    return out


def folder_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall seconds and cores busy (CPU seconds of the process tree ÷ wall) of a command."""
    cpu0, t0 = children_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, (children_cpu() - cpu0) / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "felt-bench-cache")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-sharded", action="store_true", help="skip the torchrun sharded-sync run")
    args = parser.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    raw = cached_raw(RAW, args.cache)
    work = Path(tempfile.mkdtemp(dir=args.cache))
    try:
        # three "collection days" of four episodes each
        days = []
        for d in range(3):
            folder = work / f"raw_day{d}"
            folder.mkdir()
            for name in sorted(os.listdir(raw))[4 * d : 4 * d + 4]:
                os.symlink(raw / name, folder / name)
            sync_dataset(folder, work / f"day{d}.zarr", SyncSettings())
            days.append(work / f"day{d}.zarr")
        size = sum(folder_bytes(d) for d in days)
        print(f"== felt merge of 3 stores ({size / 2**20:.1f} MiB, {RAW.n_episodes} episodes at 224 px)")
        copies, merges = [], []
        for r in range(args.rounds):
            dest = work / f"copy{r}"
            dest.mkdir()
            t0 = time.perf_counter()
            subprocess.run(["cp", "-r", *map(str, days), str(dest)], check=True)
            copies.append(time.perf_counter() - t0)
            out = work / f"merged{r}.zarr"
            t0 = time.perf_counter()
            report = merge_stores(days, out, order="name")
            merges.append(time.perf_counter() - t0)
            mib = size / 2**20
            print(
                f"  round {r}: cp -r {mib / copies[-1]:7.1f} MiB/s, merge {mib / merges[-1]:7.1f} MiB/s"
                f" ({report.frames_written} frames): ratio {copies[-1] / merges[-1]:.2f}"
            )
            shutil.rmtree(dest)
            shutil.rmtree(out)
        ratio = float(np.median(copies) / np.median(merges))
        verdict = "met" if ratio >= 0.5 else "NOT met"
        print(f"  median ratio merge ÷ cp -r: {ratio:.2f} (target >= 0.5: {verdict})")

        if args.no_sharded:
            return
        print(
            "\n== sharded sync: torchrun 2 ranks (-w 1 each) + merge vs one process -w 1 "
            f"({RAW.n_episodes} x {RAW.duration_s:g} s {RAW.width}x{RAW.height})"
        )
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        felt = [sys.executable, "-m", "feltcli"]
        run = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc-per-node=2",
            "-m",
            "feltcli",
        ]
        for r in range(max(1, args.rounds - 1)):
            one, busy_one = timed([*felt, "sync", str(raw), str(work / f"one{r}.zarr"), "-w", "1", "-q"], env)
            two, busy_two = timed([*run, "sync", str(raw), str(work / f"two{r}.zarr"), "-w", "1", "-q"], env)
            bound = min(2.0, (os.cpu_count() or 1) / busy_one)
            print(
                f"  round {r}: one process {one:6.1f} s ({busy_one:.2f} cores busy), "
                f"2 ranks + merge {two:6.1f} s ({busy_two:.2f} cores busy): {one / two:.2f}x; "
                f"bound {bound:.2f}x"
            )
            shutil.rmtree(work / f"one{r}.zarr")
            shutil.rmtree(work / f"two{r}.zarr")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
