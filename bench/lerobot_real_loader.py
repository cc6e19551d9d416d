"""The real LeRobot loads what felt writes: exports, and a LeRobot-recorded dataset felt augmented.

Needs a side environment with lerobot 0.4.4 (about 6 GB; recipe in docs/lerobot.md), named by
``$FELT_LEROBOT_PYTHON`` (or ``--lerobot-python``). This script (run with felt's own environment):

1. writes a small paired replay buffer (camera frames, tactile images, robot state) and exports it
   with ``felt export lerobot`` twice (``--vcodec h264`` and the default ``libsvtav1``);
2. has the real LeRobot write a vision-only dataset (``LeRobotDataset.create(..., vcodec="h264")``,
   128×96 camera frames), then runs ``felt augment`` on it (tactile mode: centre crop + resize as
   ``felt sync`` does) and on the h264 export (latent mode, ``--output``);
3. runs ``bench/lerobot_real_loader_check.py load`` in the side environment on all four:
   ``LeRobotDataset(repo_id, root=..., video_backend="torchcodec")`` offline, every index, the
   tactile columns equal to what felt wrote, frames against felt's own PyAV decode, ``delta_timestamps``
   with padding at both episode ends, a shuffled DataLoader pass over every frame.

    FELT_LEROBOT_PYTHON=/work/venvs/lerobot/bin/python python bench/lerobot_real_loader.py

Prints one JSON line per dataset and exits 1 when a check fails (2 without the side environment).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from feltcli.augment.run import AugmentConfig, augment_store
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.format import FramePrep, LeRobotDir, VideoFrameReader
from feltcli.model.checkpoint import save_checkpoint
from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import GeneratorConfig, build_model
from feltcli.store.replay_buffer import ReplayBuffer

CHECK = Path(__file__).with_name("lerobot_real_loader_check.py")
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}


def paired_store(path: Path, size: int = 96) -> Path:
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:size, 0:size]
    with ReplayBuffer.create(path) as rb:
        for e, n in enumerate([14, 10, 12]):
            t = np.arange(n)[:, None, None]
            base = (30 + x[None] + 2 * y[None] + 7 * t + 50 * e) % 256
            rgb = np.stack([base, 255 - base, (base * 3) % 256], axis=-1).astype(np.uint8)
            rb.add_episode(
                {
                    "camera0_rgb": rgb,
                    "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
                    "robot0_eef_pos": rng.random((n, 3), dtype=np.float32),
                    "robot0_eef_rot_axis_angle": rng.random((n, 3), dtype=np.float32),
                    "robot0_gripper_width": rng.random((n, 1), dtype=np.float32),
                    "timestamp": 50.0 + np.arange(n) / 15.0,
                },
                name=f"demo_{e}",
            )
    return path


def random_checkpoint(path: Path) -> Path:
    torch.manual_seed(0)
    encoder = EncoderConfig(img_size=56, patch_size=14, embed_dim=32, depth=2, num_heads=2, pretrain_grid=4,
                            feature_layers=(0, 1))  # fmt: skip
    generator = GeneratorConfig(token_dim=32, d_model=32, num_heads=2, num_layers=1, readout_channels=8,
                                conv_blocks=1)  # fmt: skip
    model = build_model(encoder, generator, freeze_encoder=False)
    config = {
        "encoder": encoder.to_dict(),
        "generator": generator.to_dict(),
        "train": {"freeze_encoder": False},
    }
    save_checkpoint(path, {"config": config, "model": model.state_dict()})
    return path


def expected(dataset: Path) -> None:
    """What felt wrote and reads: tactile columns, and every frame as felt's PyAV reader decodes it."""
    ds = LeRobotDir.open(dataset)
    arrays = {k: ds.read(k) for k in ds.features if k.startswith("observation.tactile.")}
    for camera in ds.video_keys:
        reader = VideoFrameReader(ds, camera, FramePrep(passthrough=True))
        arrays[f"{camera}.frames"] = reader.read(0, ds.n_frames)
        reader.close()
    np.savez(dataset.parent / f"{dataset.name}.expected.npz", **arrays)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lerobot-python", default=os.environ.get("FELT_LEROBOT_PYTHON"))
    parser.add_argument("--keep", type=Path, help="write the datasets here instead of a temporary folder")
    args = parser.parse_args()
    if not args.lerobot_python or not Path(args.lerobot_python).exists():
        print("no LeRobot environment: set FELT_LEROBOT_PYTHON (see docs/lerobot.md)", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        store = paired_store(work / "paired.zarr")
        export_lerobot(store, work / "export_h264", ExportConfig(vcodec="h264", task="grasp the box"))
        export_lerobot(store, work / "export_av1", ExportConfig(task="grasp the box"))
        checkpoint = random_checkpoint(work / "random.pt")
        recorded = work / "recorded_by_lerobot"
        made = subprocess.run([args.lerobot_python, str(CHECK), "create", str(recorded)], env=ENV,
                              capture_output=True, text=True)  # fmt: skip
        if made.returncode != 0:
            print(made.stderr[-3000:], file=sys.stderr)
            return 1
        augment_store(recorded, AugmentConfig(mode="tactile", batch_size=8), checkpoint=checkpoint)
        augment_store(
            work / "export_h264",
            AugmentConfig(mode="latent", batch_size=8, output=work / "export_h264_latent"),
            checkpoint=checkpoint,
        )
        datasets = [work / "export_h264", work / "export_av1", recorded, work / "export_h264_latent"]
        for dataset in datasets:
            expected(dataset)
        run = subprocess.run([args.lerobot_python, str(CHECK), "load", *map(str, datasets)], env=ENV,
                             capture_output=True, text=True)  # fmt: skip
        lines = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
        for line in lines:
            print(json.dumps(line))
        if run.returncode != 0 or len(lines) != len(datasets):
            print(run.stderr[-3000:], file=sys.stderr)
            return 1
        problems = sum(len(line["problems"]) for line in lines)
        print(f"real LeRobot loaded {len(lines)} datasets felt wrote: {problems} problems")
        return 0 if problems == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
