"""`felt export lerobot` end to end against the video encoder alone on the same frames, same run.

Encoding the camera frames is the floor of an export; everything else (reading the store, decoding
its JPEG-XL frames, parquet rows, LeRobot's statistics, joining the episode videos, meta/) should
hide behind it or cost little. The bound is :class:`feltcli.lerobot.format.VideoEncoder` alone, with
the export's settings, on the same frames already decoded in memory, one mp4 per episode. The figure
is export frames/s ÷ encoder-alone frames/s (target ≥ 0.8), median of interleaved pairs.

    python bench/lerobot_export_bench.py                         # 512 frames 224×224, libsvtav1
    python bench/lerobot_export_bench.py --vcodec h264 --frames 1024

The JPEG-XL decode rate alone is printed too, and the ratio expected when decoding has no spare core
and takes its CPU time from the encoder: 1 / (1 + encoder rate / decode rate).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.format import VideoEncoder
from feltcli.store.replay_buffer import ReplayBuffer


def camera_like_frames(n: int, size: int, seed: int) -> np.ndarray:
    """Smooth moving gradients plus texture: compresses like camera frames (random noise would not)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    out = np.empty((n, size, size, 3), np.uint8)
    phase = rng.uniform(0, 2 * np.pi, 3)
    for i in range(n):
        for c in range(3):
            wave = 110 + 70 * np.sin(xx / (17 + 5 * c) + phase[c] + i / 9) * np.cos(
                yy / 23 - phase[c] + i / 31
            )
            out[i, :, :, c] = np.clip(wave + rng.normal(0, 4, (size, size)), 0, 255)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=512)
    parser.add_argument("--episode", type=int, default=128, help="frames per episode")
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--vcodec", default="libsvtav1")
    parser.add_argument("--crf", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    config = ExportConfig(vcodec=args.vcodec, crf=args.crf, task="bench")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        store = work / "demos.zarr"
        rng = np.random.default_rng(0)
        with ReplayBuffer.create(store) as rb:
            for start in range(0, args.frames, args.episode):
                n = min(args.episode, args.frames - start)
                rb.add_episode(
                    {
                        "camera0_rgb": camera_like_frames(n, args.size, start),
                        "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
                        "robot0_eef_pos": rng.random((n, 3), dtype=np.float32),
                        "robot0_eef_rot_axis_angle": rng.random((n, 3), dtype=np.float32),
                        "robot0_gripper_width": rng.random((n, 1), dtype=np.float32),
                        "timestamp": np.arange(n) / 30.0,
                    }
                )
        with ReplayBuffer.open(store) as rb:
            t0 = time.perf_counter()
            frames = rb.read("camera0_rgb")
            decode_fps = args.frames / (time.perf_counter() - t0)
            ends = rb.episode_ends

        def encoder_alone(i: int) -> float:
            folder = work / f"enc_{i}"
            t = time.perf_counter()
            for e, (lo, hi) in enumerate(zip(np.concatenate([[0], ends[:-1]]), ends, strict=True)):
                encoder = VideoEncoder(folder / f"{e}.mp4", fps=30, width=args.size, height=args.size,
                                       vcodec=args.vcodec, crf=args.crf, gop=config.gop)  # fmt: skip
                encoder.encode(frames[lo:hi])
                encoder.close()
            fps = args.frames / (time.perf_counter() - t)
            shutil.rmtree(folder)
            return fps

        def export(i: int) -> tuple[float, float]:
            out = work / f"out_{i}"
            report = export_lerobot(store, out, config)
            shutil.rmtree(out)
            return report.frames / report.seconds, report.encode_seconds / report.seconds

        encoder_alone(-1)  # warm-up (encoder libraries, page cache)
        enc, exp = [], []
        for i in range(args.repeats):
            enc.append(encoder_alone(i))
            exp.append(export(i))
        ratios = [e[0] / a for e, a in zip(exp, enc, strict=True)]
        print(
            f"{args.frames} frames {args.size}x{args.size} in episodes of {args.episode}, "
            f"--vcodec {args.vcodec} --crf {args.crf}, {args.repeats} interleaved repeats"
        )
        print(f"JPEG-XL decode alone     {decode_fps:9.1f} frames/s")
        print(f"encoder alone (the bound){statistics.median(enc):9.1f} frames/s  runs: {_fmt(enc)}")
        print(
            f"felt export end to end   {statistics.median(e[0] for e in exp):9.1f} frames/s  "
            f"runs: {_fmt([e[0] for e in exp])}; encoding: {_fmt([100 * e[1] for e in exp], 0)} % of the time"
        )
        bound = 1 / (1 + statistics.median(enc) / decode_fps)
        print(
            f"export / encoder-alone = {statistics.median(ratios):.3f}  (median of pairs {_fmt(ratios, 3)}; "
            f"target >= 0.8; {bound:.3f} expected if JPEG-XL decoding has no spare core)"
        )


def _fmt(values: list[float], digits: int = 1) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


if __name__ == "__main__":
    main()
