"""`felt augment` on N torchrun processes against one process, measured in the same run.

The bound for N processes on N cores is N times one process on one core (perfect scaling: the ranks
share nothing but the store). The figure is N-process frames/s ÷ 1-process-1-thread frames/s
(target ≥ 1.6 for N = 2 on 2 cores, i.e. ≥ 80 % of the bound). One process using all the cores
with torch threads instead is printed too: that is what a user without torchrun gets.

    python bench/distributed_augment_bench.py                         # tiny preset, 2 processes, CPU
    python bench/distributed_augment_bench.py --frames 1024 --repeats 5
    python bench/distributed_augment_bench.py --preset paper --device cuda --nproc 1 --frames 4096 \\
        --batch-size 128 --precision bf16                              # single-GPU frames/s

Every run is a real command in a subprocess (``python -m feltcli augment`` or ``python -m
torch.distributed.run -m feltcli augment``) on a synthetic store of 224×224 JPEG-XL frames and a
random-weight checkpoint, in a temporary folder; the runs are interleaved so that load from other
jobs on a shared machine hits all of them. frames/s is the report's: rows over the compute phase
(model loaded, key created); the wall time with process start is printed next to it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from augment_bench import camera_like_frames  # noqa: E402
from feltcli.model.checkpoint import save_checkpoint  # noqa: E402
from feltcli.model.encoder import EncoderConfig  # noqa: E402
from feltcli.model.generator import GeneratorConfig, build_model  # noqa: E402
from feltcli.store.replay_buffer import ReplayBuffer  # noqa: E402


def write_checkpoint(path: Path, preset: str) -> Path:
    torch.manual_seed(0)
    if preset == "paper":
        encoder, generator = EncoderConfig.dinov2_vitb14(), GeneratorConfig.paper()
    else:
        encoder, generator = EncoderConfig.tiny(), GeneratorConfig.tiny()
    model = build_model(encoder, generator, freeze_encoder=False)
    config = {
        "encoder": encoder.to_dict(),
        "generator": generator.to_dict(),
        "train": {"freeze_encoder": False},
    }
    save_checkpoint(path, {"config": config, "model": model.state_dict()})
    return path


def run_augment(
    store: Path,
    checkpoint: Path,
    key: str,
    args: argparse.Namespace,
    nproc: int,
    threads: int,
    cores: set[int],
) -> tuple[float, float]:
    """(report frames/s, wall seconds) of one ``felt augment`` command, run on ``cores`` only."""
    report = store.parent / f"{key}.json"
    command = [
        "augment", str(store), "-c", str(checkpoint), "--key", key, "--batch-size", str(args.batch_size),
        "--device", args.device, "--precision", args.precision, "--threads", str(threads),
        "--json", str(report),
    ]  # fmt: skip
    if nproc == 1:
        launch = [sys.executable, "-m", "feltcli", *command]
    else:
        launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
                  "-m", "feltcli", *command]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    started = time.perf_counter()
    done = subprocess.run(
        launch, env=env, capture_output=True, text=True, preexec_fn=lambda: os.sched_setaffinity(0, cores)
    )
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"felt augment failed ({' '.join(launch)}):\n{done.stderr[-4000:]}")
    return float(json.loads(report.read_text())["frames_per_s"]), wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("tiny", "paper"), default="tiny")
    # The tactile key is chunked by 512 rows (2 MiB) and each chunk has one writer: with 512 frames
    # a single rank would get all the work. 2048 frames = 4 chunks, 2 per rank.
    parser.add_argument("--frames", type=int, default=2048)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--nproc", type=int, default=2, help="processes of the torchrun run")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", choices=("fp32", "bf16", "fp16"), default="fp32")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        store, checkpoint = Path(tmp) / "vision_only.zarr", write_checkpoint(Path(tmp) / "ck.pt", args.preset)
        with ReplayBuffer.create(store) as rb:
            for start in range(0, args.frames, 128):  # 128-frame episodes: several per rank
                n = min(128, args.frames - start)
                rb.add_episode(
                    {"camera0_rgb": camera_like_frames(n, 224, start), "t": np.arange(n, dtype=np.float64)}
                )
        available = sorted(os.sched_getaffinity(0))
        if len(available) < args.nproc:
            raise SystemExit(
                f"{args.nproc} processes need {args.nproc} cores; this process may use {available}"
            )
        # The bound's unit is one process on ONE core: its reader threads (JPEG-XL decoding) share
        # that core with the model, as they do in each rank of the N-process run on N cores.
        one_core, n_cores = set(available[:1]), set(available[: args.nproc])
        setups = {"1 process on 1 core": (1, 1, one_core)}
        if args.nproc > 1:
            setups[f"1 process, {args.nproc} threads"] = (1, args.nproc, n_cores)
            setups[f"{args.nproc} processes, 1 thread each"] = (args.nproc, 1, n_cores)
        results: dict[str, list[tuple[float, float]]] = {name: [] for name in setups}
        for i in range(args.repeats):
            for name, (nproc, threads, cores) in setups.items():
                key = f"k{i}_{nproc}x{threads}"
                results[name].append(run_augment(store, checkpoint, key, args, nproc, threads, cores))

        print(
            f"preset {args.preset}, {args.frames} frames 224x224, batch {args.batch_size}, {args.device} "
            f"{args.precision}, cores {sorted(n_cores)}, load average {os.getloadavg()[0]:.1f}, "
            f"{args.repeats} interleaved repeats"
        )
        for name, runs in results.items():
            fps = [r[0] for r in runs]
            print(
                f"{name:<28} {statistics.median(fps):8.1f} frames/s  runs {_fmt(fps)};  "
                f"wall with start-up {_fmt([r[1] for r in runs])} s"
            )
        if args.nproc > 1:
            one = [r[0] for r in results["1 process on 1 core"]]
            many = [r[0] for r in results[f"{args.nproc} processes, 1 thread each"]]
            threaded = [r[0] for r in results[f"1 process, {args.nproc} threads"]]
            ratios = [m / o for m, o in zip(many, one, strict=True)]
            print(
                f"{args.nproc} processes / 1 process = {statistics.median(ratios):.2f}  "
                f"(bound {args.nproc}.00: {args.nproc} x one process on one core; "
                f"per repeat {_fmt(ratios, 2)}; target >= 1.6 for 2)"
            )
            versus = [m / t for m, t in zip(many, threaded, strict=True)]
            print(
                f"{args.nproc} processes / 1 process with {args.nproc} threads = "
                f"{statistics.median(versus):.2f}  (per repeat {_fmt(versus, 2)})"
            )


def _fmt(values: list[float], digits: int = 1) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


if __name__ == "__main__":
    main()
