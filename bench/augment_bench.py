"""`felt augment` end to end against the model's own speed on the same frames, measured in the same run.

The pipeline's job is to hide I/O: decoding JPEG-XL frames (reader threads) and writing chunks
(writer thread) overlap the model. The bound is the model alone, called exactly as the pipeline
calls it (``TactileGenerator.infer``, preprocessing included, same batch size) on the same frames
already decoded in memory. The figure is augment frames/s ÷ model-alone frames/s (target ≥ 0.9).
The decode rate of the RGB key alone is printed as well: I/O can only be hidden if it is faster.

    python bench/augment_bench.py                              # tiny preset, CPU, 256 frames × 5
    python bench/augment_bench.py --mode latent --frames 1024
    python bench/augment_bench.py --preset paper --device cuda --precision bf16 --batch-size 128 --frames 4096

Random weights (speed does not depend on them; nothing is downloaded); the store is synthetic
224×224 frames written with the default lossless JPEG-XL codec, in a temporary folder.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from feltcli.augment.run import AugmentConfig, augment_store
from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import GeneratorConfig, build_model
from feltcli.model.inference import TactileGenerator
from feltcli.store.replay_buffer import ReplayBuffer


def camera_like_frames(n: int, size: int, seed: int) -> np.ndarray:
    """Smooth gradients plus texture: compresses like camera frames (random noise would not)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    out = np.empty((n, size, size, 3), np.uint8)
    for i in range(n):
        phase = rng.uniform(0, 2 * np.pi, 3)
        for c in range(3):
            wave = 110 + 70 * np.sin(xx / (17 + 5 * c) + phase[c] + i / 9) * np.cos(yy / 23 - phase[c])
            out[i, :, :, c] = np.clip(wave + rng.normal(0, 6, (size, size)), 0, 255)
    return out


def build_generator(preset: str, device: str, precision: str) -> TactileGenerator:
    torch.manual_seed(0)
    if preset == "paper":
        encoder, generator = EncoderConfig.dinov2_vitb14(), GeneratorConfig.paper()
    else:
        encoder, generator = EncoderConfig.tiny(), GeneratorConfig.tiny()
    return TactileGenerator(build_model(encoder, generator), device=device, precision=precision)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("tiny", "paper"), default="tiny")
    parser.add_argument("--mode", choices=("tactile", "latent"), default="tactile")
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", choices=("fp32", "bf16", "fp16"), default="fp32")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch intra-op threads")
    parser.add_argument("--read-workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5, help="interleaved model-alone / augment runs")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    gen = build_generator(args.preset, args.device, args.precision)
    kind = "pressure" if args.mode == "tactile" else "latent"
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "vision_only.zarr"
        with ReplayBuffer.create(store) as rb:
            for start in range(0, args.frames, 256):
                n = min(256, args.frames - start)
                rb.add_episode(
                    {"camera0_rgb": camera_like_frames(n, 224, start), "t": np.arange(n, dtype=np.float64)}
                )
        rb = ReplayBuffer.open(store)
        t0 = time.perf_counter()
        in_memory = rb.read("camera0_rgb")
        decode_fps = args.frames / (time.perf_counter() - t0)

        def model_alone() -> float:
            t = time.perf_counter()
            for lo in range(0, args.frames, args.batch_size):
                gen.infer(in_memory[lo : lo + args.batch_size], (kind,), synced=True)
            return args.frames / (time.perf_counter() - t)

        def end_to_end(i: int) -> tuple[float, float, float, float]:
            cfg = AugmentConfig(
                mode=args.mode, key=f"bench_{i}", batch_size=args.batch_size, read_workers=args.read_workers
            )
            r = augment_store(store, cfg, generator=gen)
            return (
                r.frames_per_s,
                r.rows_computed / r.model_seconds,
                r.read_wait_seconds,
                r.write_wait_seconds,
            )

        gen.infer(in_memory[: args.batch_size], (kind,), synced=True)  # warm-up
        model_fps: list[float] = []
        runs: list[tuple[float, float, float, float]] = []
        for i in range(args.repeats):  # interleaved, so slow load changes on a shared machine hit both
            model_fps.append(model_alone())
            runs.append(end_to_end(i))
        pair_ratios = [r[0] / m for r, m in zip(runs, model_fps, strict=True)]
        print(
            f"preset {args.preset}, mode {args.mode}, {args.frames} frames 224x224, batch {args.batch_size}, "
            f"{gen.device} {args.precision}, {torch.get_num_threads()} torch threads, "
            f"{args.read_workers} reader threads, {args.repeats} interleaved repeats"
        )
        print(f"RGB decode alone         {decode_fps:9.1f} frames/s  (JPEG-XL, one read of the whole key)")
        print(
            f"model alone (the bound)  {statistics.median(model_fps):9.1f} frames/s  runs: {_fmt(model_fps)}"
        )
        print(
            f"felt augment end to end  {statistics.median(r[0] for r in runs):9.1f} frames/s  "
            f"runs: {_fmt([r[0] for r in runs])}"
        )
        print(
            f"  model inside the pipeline {_fmt([r[1] for r in runs])} frames/s; waited for frames "
            f"{_fmt([r[2] for r in runs], 2)} s, for the writer {_fmt([r[3] for r in runs], 2)} s"
        )
        no_spare_core = 1 / (1 + statistics.median(model_fps) / decode_fps)
        print(
            f"augment / model-alone = {statistics.median(pair_ratios):.3f}  (median of the {args.repeats} "
            f"back-to-back pairs {_fmt(pair_ratios, 3)}; target >= 0.9; {no_spare_core:.3f} expected if "
            "decoding has no spare core and takes its CPU time from the model)"
        )


def _fmt(values: list[float], digits: int = 1) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


if __name__ == "__main__":
    main()
