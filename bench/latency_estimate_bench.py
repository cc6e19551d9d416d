"""`felt latency`: its run time against a bare decode of the same videos, and its error over a grid of
true latencies and noise levels (issue 25).

- **speed**: example episodes at ``--width``×``--height`` (cached by their settings); in one run, a
  bare PyAV decode of the videos (threaded, no conversion), then ``measure_latencies`` with one
  worker, then the decode again (averaged: load from other processes hits both); the ratio
  estimator ÷ decode (target ≤ 1.5) for ``--rounds`` rounds and their median.
- **accuracy**: for each true (RGB, tactile) latency, small example episodes whose meta.json
  latencies are removed (the search starts from the paper's 0.315 / 0.020 s); for each noise level,
  a copy whose robot gripper width and pad values get Gaussian noise; the pooled error (ms), whether
  the 95 % interval holds the truth, and how many episodes were used.

    python bench/latency_estimate_bench.py                       # ~6 min with generation on 2 cores
    python bench/latency_estimate_bench.py --skip-accuracy --width 1920 --height 1080
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices; see latency/run.py

import av  # noqa: E402
import numpy as np  # noqa: E402

from feltcli.latency.run import measure_latencies  # noqa: E402
from feltcli.raw.demo import DemoConfig, generate_raw_dataset  # noqa: E402

TRUTHS = ((0.20, 0.005), (0.315, 0.020), (0.45, 0.060))
NOISE = {"none": (0.0, 0.0), "low": (0.0005, 0.01), "high": (0.002, 0.03)}  # width σ (m), pad σ


def dataset(config: DemoConfig, cache: Path) -> Path:
    key = hashlib.sha1(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:10]
    raw = cache / f"raw-{key}"
    if not raw.exists():
        generate_raw_dataset(raw, config)
    return raw


def forget_latencies(raw: Path) -> None:
    for meta_path in raw.glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        for key in ("rgb_latency_s", "tactile_latency_s", "robot_latency_s"):
            meta.pop(key, None)
        meta_path.write_text(json.dumps(meta))


def add_noise(raw: Path, out: Path, width_sigma: float, pad_sigma: float, seed: int = 0) -> Path:
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(raw, out)
    rng = np.random.default_rng(seed)
    for episode in sorted(out.iterdir()):
        robot = dict(np.load(episode / "robot.npz"))
        robot["gripper_width"] = robot["gripper_width"] + width_sigma * rng.standard_normal(
            robot["gripper_width"].shape
        )
        np.savez(episode / "robot.npz", **robot)
        pads = dict(np.load(episode / "tactile.npz"))
        for side in ("left", "right"):
            noisy = pads[side] + pad_sigma * rng.standard_normal(pads[side].shape)
            pads[side] = np.clip(noisy, 0.0, 1.0).astype(np.float32)
        np.savez(episode / "tactile.npz", **pads)
    return out


def bare_decode_seconds(videos: list[Path]) -> float:
    started = time.perf_counter()
    for video in videos:
        with av.open(str(video)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for _ in container.decode(stream):
                pass
    return time.perf_counter() - started


def speed(args: argparse.Namespace, cache: Path) -> None:
    config = DemoConfig(
        n_episodes=args.episodes, duration_s=args.duration, width=args.width, height=args.height, seed=21
    )
    raw = dataset(config, cache)
    videos = sorted(raw.glob("*/rgb.mp4"))
    ratios = []
    for _ in range(args.rounds):
        before = bare_decode_seconds(videos)
        started = time.perf_counter()
        measure_latencies(raw, workers=1)
        estimator = time.perf_counter() - started
        decode = (before + bare_decode_seconds(videos)) / 2
        ratios.append(estimator / decode)
        print(f"  decode {decode:.2f} s, felt latency {estimator:.2f} s, ratio {estimator / decode:.2f}")
    frames = sum(len(np.load(v.with_name("rgb_timestamps.npy"))) for v in videos)
    print(
        f"speed {args.width}x{args.height}, {len(videos)} episodes, {frames} frames: "
        f"estimator / bare decode = {statistics.median(ratios):.2f} (median of {len(ratios)}; target <= 1.5)"
    )


def accuracy(args: argparse.Namespace, cache: Path) -> None:
    print("| true RGB (s) | true tactile (s) | noise | RGB error (ms) | RGB CI holds | tactile error (ms) "
          "| tactile CI holds | episodes (rgb / tactile) |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for rgb_truth, tactile_truth in TRUTHS:
        config = DemoConfig(
            n_episodes=args.accuracy_episodes, duration_s=6.0, width=320, height=240, seed=31,
            rgb_latency_s=rgb_truth, tactile_latency_s=tactile_truth, tactile_format="npz",
            robot_format="npz", with_mask=False,
        )  # fmt: skip
        raw = dataset(config, cache)
        for level, (width_sigma, pad_sigma) in NOISE.items():
            noisy = add_noise(raw, cache / "noisy", width_sigma, pad_sigma)
            forget_latencies(noisy)
            report = measure_latencies(noisy, workers=args.workers)
            cells = []
            for stream, truth in (("rgb", rgb_truth), ("tactile", tactile_truth)):
                pooled = report.pooled[stream]
                if not pooled.episodes_used:
                    cells += ["undetermined", "—"]
                    continue
                holds = pooled.ci95_s[0] <= truth <= pooled.ci95_s[1]
                cells += [f"{(pooled.estimate_s - truth) * 1000:+.1f}", "yes" if holds else "no"]
            used = f"{report.pooled['rgb'].episodes_used} / {report.pooled['tactile'].episodes_used}"
            row = [f"{rgb_truth:.3f}", f"{tactile_truth:.3f}", level, *cells, used]
            print("| " + " | ".join(row) + " |")
            sys.stdout.flush()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "felt-latency-bench")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--accuracy-episodes", type=int, default=6)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--skip-accuracy", action="store_true")
    args = p.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    if not args.skip_speed:
        speed(args, args.cache)
    if not args.skip_accuracy:
        accuracy(args, args.cache)


if __name__ == "__main__":
    main()
