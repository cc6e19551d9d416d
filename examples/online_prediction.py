"""Online prediction: generated tactile images and latent features from a live RGB stream.

Paper §"Deploying the Tactile Generator" (online deployment): a visuo-tactile policy running at
10 Hz gets G(I_vis) in place of the physical tactile reading. This script plays that loop with a
video file (decoded with PyAV, as a camera driver would deliver frames) or the RGB frames of a
replay buffer, and prints per frame what a policy would receive and how long the call took.

    python examples/online_prediction.py --video demo/raw/episode_000/rgb.mp4
    python examples/online_prediction.py --store demo/synced.zarr --checkpoint runs/tiny/best.pt
    python examples/online_prediction.py --video clip.mp4 --device cuda --precision bf16 --cuda-graphs

With no --checkpoint, the latest ``felt train`` run is used (``$FELT_CHECKPOINT``, else
``runs/latest/best.pt``), like ``felt augment``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np

from feltcli.augment.run import resolve_checkpoint
from feltcli.model.inference import TactileGenerator
from feltcli.store.replay_buffer import ReplayBuffer

POLICY_HZ = 10.0  # paper §"Experiments" (baselines): "Policies are trained and deployed at 10 Hz"


def video_frames(path: Path) -> Iterator[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of a video file at the camera's resolution."""
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            yield frame.to_ndarray(format="rgb24")


def store_frames(path: Path, key: str) -> Iterator[np.ndarray]:
    with ReplayBuffer.open(path) as rb:
        for _, block in rb.iter_blocks(key):
            yield from block


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--video", type=Path, help="a video file standing in for the wrist camera")
    source.add_argument("--store", type=Path, help="a replay buffer whose RGB frames stand in for the camera")
    parser.add_argument("--rgb-key", default="camera0_rgb")
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"))
    parser.add_argument("--cuda-graphs", action="store_true")
    parser.add_argument("--frames", type=int, default=30, help="stop after this many frames")
    parser.add_argument("--realtime", action="store_true", help=f"pace the loop at {POLICY_HZ:g} Hz")
    args = parser.parse_args()

    generator = TactileGenerator.from_checkpoint(
        resolve_checkpoint(args.checkpoint),
        device=args.device,
        precision=args.precision,
        cuda_graphs=args.cuda_graphs,
    )
    frames = video_frames(args.video) if args.video else store_frames(args.store, args.rgb_key)
    latencies_ms = []
    for step, rgb in enumerate(frames):
        if step >= args.frames:
            break
        tick = time.perf_counter()
        # one forward for both outputs (predict(rgb) and features(rgb) each run the model once)
        out = generator.infer(rgb, ("pressure", "latent_mean"))
        tactile = out["pressure"][0]  # (12, 64): left pad = columns 0-31, right pad = 32-63
        feature = out["latent_mean"][0]  # (2C,): what the latent-feature policy consumes
        latency_ms = (time.perf_counter() - tick) * 1e3
        latencies_ms.append(latency_ms)
        left, right = tactile[:, :32], tactile[:, 32:]
        print(
            f"step {step:3d}  frame {rgb.shape[1]}x{rgb.shape[0]}  "
            f"contact cells L {int((left > 0).sum()):3d} R {int((right > 0).sum()):3d}  "
            f"total pressure {float(tactile.sum()):7.2f}  "
            f"|z| {float(np.linalg.norm(feature)):6.2f}  {latency_ms:6.1f} ms"
        )
        if args.realtime:
            time.sleep(max(0.0, 1.0 / POLICY_HZ - (time.perf_counter() - tick)))
    if latencies_ms:
        print(
            f"{len(latencies_ms)} frames, median {np.median(latencies_ms):.1f} ms per frame "
            f"(tactile + features, "
            f"{generator.device}, {generator.precision}); the policy budget at {POLICY_HZ:g} Hz is "
            f"{1e3 / POLICY_HZ:.0f} ms"
        )


if __name__ == "__main__":
    main()
