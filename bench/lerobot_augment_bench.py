"""`felt augment` on a LeRobot dataset end to end against the model alone on the same frames, same run.

Decoding the camera's video by timestamp (one reader thread, PyAV's threaded decoder) and writing the
rows overlap the model; the dataset is then rewritten with the new column (parquet, meta; videos
hard-linked). The bound is the model alone, called as the pipeline calls it (``TactileGenerator.infer``,
preprocessing included, same batch size), on the same frames already decoded in memory. The figure
is augment frames/s ÷ model-alone frames/s over the *whole command* (video decode, the rewritten
dataset and the swap included; target ≥ 0.85), median of interleaved pairs.

    python bench/lerobot_augment_bench.py --threads 1            # tiny preset, 256 frames 224×224, libsvtav1
    python bench/lerobot_augment_bench.py --vcodec h264 --mode latent

The video decode rate alone is printed too, and the ratio expected when decoding has no spare core:
1 / (1 + model rate / decode rate).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from feltcli.augment.run import AugmentConfig, augment_store
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.format import FramePrep, LeRobotDir, VideoFrameReader
from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import GeneratorConfig, build_model
from feltcli.model.inference import TactileGenerator
from feltcli.store.replay_buffer import ReplayBuffer
from lerobot_export_bench import camera_like_frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("tiny", "paper"), default="tiny")
    parser.add_argument("--mode", choices=("tactile", "latent"), default="tactile")
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--vcodec", default="libsvtav1")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.preset == "paper":
        encoder, generator = EncoderConfig.dinov2_vitb14(), GeneratorConfig.paper()
    else:
        encoder, generator = EncoderConfig.tiny(), GeneratorConfig.tiny()
    gen = TactileGenerator(build_model(encoder, generator))
    kind = "pressure" if args.mode == "tactile" else "latent"
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        store = work / "vision_only.zarr"
        with ReplayBuffer.create(store) as rb:
            for start in range(0, args.frames, 128):
                n = min(128, args.frames - start)
                rb.add_episode(
                    {"camera0_rgb": camera_like_frames(n, 224, start), "timestamp": np.arange(n) / 30.0}
                )
        dataset = work / "vision_only_lerobot"
        export_lerobot(store, dataset, ExportConfig(vcodec=args.vcodec, task="bench"))
        reader = VideoFrameReader(
            LeRobotDir.open(dataset), "observation.images.camera0", FramePrep(passthrough=True)
        )
        t0 = time.perf_counter()
        in_memory = reader.read(0, args.frames)
        decode_fps = args.frames / (time.perf_counter() - t0)
        reader.close()

        def model_alone() -> float:
            t = time.perf_counter()
            for lo in range(0, args.frames, args.batch_size):
                gen.infer(in_memory[lo : lo + args.batch_size], (kind,), synced=True)
            return args.frames / (time.perf_counter() - t)

        def end_to_end(i: int) -> tuple[float, float, float]:
            out = work / f"augmented_{i}"
            config = AugmentConfig(mode=args.mode, batch_size=args.batch_size, output=out)
            t = time.perf_counter()
            report = augment_store(dataset, config, generator=gen)
            seconds = time.perf_counter() - t
            shutil.rmtree(out)
            return args.frames / seconds, report.frames_per_s, report.read_wait_seconds

        gen.infer(in_memory[: args.batch_size], (kind,), synced=True)  # warm-up
        model, runs = [], []
        for i in range(args.repeats):
            model.append(model_alone())
            runs.append(end_to_end(i))
        ratios = [r[0] / m for r, m in zip(runs, model, strict=True)]
        print(
            f"preset {args.preset}, mode {args.mode}, {args.frames} frames 224x224 ({args.vcodec}), batch "
            f"{args.batch_size}, {torch.get_num_threads()} torch threads, {args.repeats} interleaved repeats"
        )
        print(f"video decode alone        {decode_fps:9.1f} frames/s  (by timestamp, PyAV, one reader)")
        print(f"model alone (the bound)   {statistics.median(model):9.1f} frames/s  runs: {_fmt(model)}")
        print(
            f"felt augment, whole command {statistics.median(r[0] for r in runs):7.1f} frames/s  "
            f"runs: {_fmt([r[0] for r in runs])}"
        )
        print(
            f"  inference phase {_fmt([r[1] for r in runs])} frames/s; the model waited for frames "
            f"{_fmt([r[2] for r in runs], 2)} s"
        )
        bound = 1 / (1 + statistics.median(model) / decode_fps)
        print(
            f"augment / model-alone = {statistics.median(ratios):.3f}  (median of pairs {_fmt(ratios, 3)}; "
            f"target >= 0.85; {bound:.3f} expected if video decoding has no spare core)"
        )


def _fmt(values: list[float], digits: int = 1) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


if __name__ == "__main__":
    main()
