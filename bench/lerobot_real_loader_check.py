"""Run by the real LeRobot's Python (``$FELT_LEROBOT_PYTHON``): load datasets felt wrote, check values.

Not part of feltcli and imports none of it: ``bench/lerobot_real_loader.py`` writes the datasets and
an ``expected.npz`` per dataset (arrays felt put in), then runs this file in the side environment
(lerobot 0.4.4, torch 2.14.1, torchvision 0.29.1, torchcodec; see docs/lerobot.md).

    python lerobot_real_loader_check.py create OUT_DIR          # a dataset written by LeRobotDataset.create
    python lerobot_real_loader_check.py load DATASET [DATASET …] # load, index, delta_timestamps, DataLoader

``load`` prints one JSON line per dataset and exits 1 if any check fails.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def create(root: Path) -> None:
    """A vision-only LeRobot dataset written by LeRobot itself (h264), for felt augment to read."""
    features = {
        "observation.images.camera0": {
            "dtype": "video", "shape": (96, 128, 3), "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        "action": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
    }  # fmt: skip
    ds = LeRobotDataset.create(
        "felt/recorded", fps=10, features=features, root=root, use_videos=True, vcodec="h264"
    )
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:96, 0:128]
    for e, n in enumerate([12, 9]):
        for i in range(n):
            base = (40 + x + y // 2 + 5 * i + 40 * e) % 256
            image = np.stack([base, 255 - base, (base * 2) % 256], axis=-1).astype(np.uint8)
            state = rng.random(3, dtype=np.float32)
            ds.add_frame({"observation.images.camera0": image, "observation.state": state, "action": state,
                          "task": "push the block"})  # fmt: skip
        ds.save_episode()
    ds.finalize()


def load(root: Path) -> dict:
    started = time.perf_counter()
    expected = (
        dict(np.load(root.parent / f"{root.name}.expected.npz"))
        if (root.parent / f"{root.name}.expected.npz").exists()
        else {}
    )
    problems: list[str] = []
    ds = LeRobotDataset("felt/check", root=root, video_backend="torchcodec")
    fps = ds.fps
    cameras = ds.meta.video_keys
    tactile = [k for k in ds.features if k.startswith("observation.tactile.")]
    # every frame by index: columns equal what felt wrote, frames near felt's own decode
    frame_diff = 0.0
    for i in range(len(ds)):
        item = ds[i]
        for key in tactile:
            if key in expected and not np.array_equal(item[key].numpy(), expected[key][i].astype(np.float32)):
                problems.append(f"{key} row {i} differs")
        for cam in cameras:
            if f"{cam}.frames" in expected:
                ours = expected[f"{cam}.frames"][i].astype(np.float32) / 255.0
                theirs = item[cam].permute(1, 2, 0).numpy()
                frame_diff = max(frame_diff, float(np.abs(theirs - ours).max()))
    deltas = {cam: [-1 / fps, 0.0] for cam in cameras}
    deltas |= {k: [-2 / fps, -1 / fps, 0.0] for k in tactile}
    if "action" in ds.features:
        deltas["action"] = [i / fps for i in range(4)]
    windowed = LeRobotDataset("felt/check", root=root, video_backend="torchcodec", delta_timestamps=deltas)
    first = windowed[0]
    pads = {f"{k}_is_pad": first[f"{k}_is_pad"].tolist() for k in deltas}
    for key in tactile:
        if first[f"{key}_is_pad"].tolist() != [True, True, False]:
            problems.append(f"{key}_is_pad at the first frame is {first[f'{key}_is_pad'].tolist()}")
    end = int(ds.meta.episodes[0]["dataset_to_index"]) - 1
    if "action" in deltas and windowed[end]["action_is_pad"].tolist() != [False, True, True, True]:
        problems.append("action is not padded past the episode's end")
    loader = torch.utils.data.DataLoader(windowed, batch_size=8, shuffle=True, num_workers=0)
    seen = 0
    shapes = {}
    for batch in loader:
        seen += batch["index"].shape[0]
        shapes = {k: list(v.shape) for k, v in batch.items() if hasattr(v, "shape")}
    if seen != len(ds):
        problems.append(f"the DataLoader gave {seen} frames of {len(ds)}")
    stats = {k: list(np.asarray(v["mean"]).shape) for k, v in ds.meta.stats.items() if k in tactile + cameras}
    return {
        "dataset": str(root),
        "frames": len(ds),
        "episodes": ds.num_episodes,
        "fps": fps,
        "features": sorted(k for k in ds.features if k not in BOOKKEEPING),
        "codec": {c: ds.meta.features[c]["info"]["video.codec"] for c in cameras},
        "task": first["task"],
        "max_frame_diff_vs_pyav": round(frame_diff, 6),
        "first_item_pads": pads,
        "batch_shapes": shapes,
        "stats_mean_shapes": stats,
        "seconds": round(time.perf_counter() - started, 2),
        "problems": problems,
    }  # fmt: skip


def main() -> int:
    if sys.argv[1] == "create":
        create(Path(sys.argv[2]))
        return 0
    failed = False
    for path in sys.argv[2:]:
        result = load(Path(path))
        failed |= bool(result["problems"])
        print(json.dumps(result), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
