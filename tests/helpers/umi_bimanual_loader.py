"""What UMI's bimanual training code does with a replay buffer: its ``umi_bimanual`` task's
shape_meta, its ``SequenceSampler`` and ``UmiDataset.__getitem__`` with the ``wrt`` relative poses.

Run with the zarr-python 2.x interpreter of ``make test`` (``FELT_ZARR2_PYTHON``); it imports
nothing of feltcli, and no scipy or torch (numpy only). Written from
real-stanford/universal_manipulation_interface: ``diffusion_policy/config/task/umi_bimanual.yaml``
(horizon 2 of every observation, every 3rd frame, an action of 16 steps, every 3rd; the latencies
become 0 steps at its ``dataset_frequeny: 0``), ``diffusion_policy/common/sampler.py`` and
``diffusion_policy/dataset/umi_dataset.py`` (``obs_pose_repr`` / ``action_pose_repr``
``relative``), ``diffusion_policy/common/pose_repr_util.py`` and ``umi/common/pose_util.py``:

- the store is opened as :mod:`umi_like_loader` does (their codec class, ``copy_from_store``);
- a sample's index is a row with 46 rows of its episode from it on (no action padding);
- an RGB key's observation is rows ``current - 3`` and ``current`` (the first row repeated before
  the episode's start), as float32 in [0, 1], channels first; a low-dim key's is the same rows (the
  sampler's interpolation at whole steps, with 0 latency steps, gives the rows themselves);
- ``robot{i}_eef_pos_wrt{j}`` / ``robot{i}_eef_rot_axis_angle_wrt{j}``: robot i's pose in robot j's
  frame at the current row (``inv(T_j[-1]) @ T_i``), as position and UMI's 6D rotation (the first
  two rows of the rotation matrix);
- each robot's own pose relative to its current pose, and the action (per robot: the 16 future
  poses relative to the current one in 10D, then the gripper width): 20 numbers for two robots.

Usage: ``python umi_bimanual_loader.py OUT.json STORE``; the JSON holds ``ok`` (or ``error``), the
number of samples, and for the first, a middle and the last sample its current row, every
observation (RGB as the sum of each frame) and the action.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path

import numpy as np
from umi_like_loader import open_like_the_loaders

OBS_HORIZON, OBS_STEP = 2, 3  # umi_bimanual: img_obs_horizon, low_dim_obs_horizon, obs_down_sample_steps
ACTION_HORIZON, ACTION_STEP = 16, 3  # action_horizon, the action's down_sample_steps
ROBOTS = (0, 1)


def shape_meta() -> dict:
    """``umi_bimanual``'s observation keys and shapes (the shapes a sample has after __getitem__)."""
    obs: dict[str, dict] = {}
    for i in ROBOTS:
        obs[f"camera{i}_rgb"] = {"shape": [3, 224, 224], "type": "rgb"}
        obs[f"robot{i}_eef_pos"] = {"shape": [3], "type": "low_dim"}
        obs[f"robot{i}_eef_rot_axis_angle"] = {"raw_shape": [3], "shape": [6], "type": "low_dim"}
        obs[f"robot{i}_gripper_width"] = {"shape": [1], "type": "low_dim"}
    for i, j in ((0, 1), (1, 0)):
        obs[f"robot{i}_eef_pos_wrt{j}"] = {"shape": [3], "type": "low_dim"}
        obs[f"robot{i}_eef_rot_axis_angle_wrt{j}"] = {"raw_shape": [3], "shape": [6], "type": "low_dim"}
    return {"obs": obs, "action": {"shape": [10 * len(ROBOTS)]}}


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """``scipy.spatial.transform.Rotation.from_rotvec(r).as_matrix()`` (Rodrigues), for (..., 3)."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    axis = np.divide(r, angle, out=np.zeros_like(r), where=angle > 0)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*r.shape[:-1], 3, 3)
    s, c = np.sin(angle)[..., None], np.cos(angle)[..., None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def pose_to_mat(pos: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """UMI's ``pose_to_mat``: (..., 4, 4) homogeneous transforms, in the position's dtype."""
    mat = np.zeros((*pos.shape[:-1], 4, 4), dtype=pos.dtype)
    mat[..., :3, 3] = pos
    mat[..., :3, :3] = rotvec_to_matrix(rotvec)
    mat[..., 3, 3] = 1
    return mat


def mat_to_pose10d(mat: np.ndarray) -> np.ndarray:
    """UMI's ``mat_to_pose10d``: position, then the first two rows of the rotation matrix."""
    rot6d = mat[..., :2, :3].copy().reshape(*mat.shape[:-2], 6)
    return np.concatenate([mat[..., :3, 3], rot6d], axis=-1)


def relative(pose_mat: np.ndarray, base_pose_mat: np.ndarray) -> np.ndarray:
    """``convert_pose_mat_rep(pose_mat, base_pose_mat, pose_rep='relative')``."""
    return np.linalg.inv(base_pose_mat) @ pose_mat


def sample_indices(episode_ends: np.ndarray) -> list[tuple[int, int, int]]:
    """``SequenceSampler``'s (current, start, end) rows, without action padding."""
    indices = []
    for i, end in enumerate(episode_ends):
        start = 0 if i == 0 else int(episode_ends[i - 1])
        for current in range(start, int(end)):
            if int(end) >= current + (ACTION_HORIZON - 1) * ACTION_STEP + 1:
                indices.append((current, start, int(end)))
    return indices


def obs_rows(current: int, start: int) -> np.ndarray:
    """The rows of an observation (oldest first), the episode's first row repeated before it."""
    valid = min(OBS_HORIZON, (current - start) // OBS_STEP + 1)
    rows = list(range(current - (valid - 1) * OBS_STEP, current + 1, OBS_STEP))
    return np.array([rows[0]] * (OBS_HORIZON - valid) + rows)


def get_item(data: dict[str, np.ndarray], index: tuple[int, int, int]) -> dict:
    """``UmiDataset.__getitem__`` of one sample: its ``obs`` and ``action``."""
    current, start, end = index
    rows = obs_rows(current, start)
    obs = {}
    for i in ROBOTS:
        obs[f"camera{i}_rgb"] = np.moveaxis(data[f"camera{i}_rgb"][rows], -1, 1).astype(np.float32) / 255.0
        for key in ("eef_pos", "eef_rot_axis_angle", "gripper_width"):
            obs[f"robot{i}_{key}"] = data[f"robot{i}_{key}"][rows].astype(np.float32)
    poses = {i: pose_to_mat(obs[f"robot{i}_eef_pos"], obs[f"robot{i}_eef_rot_axis_angle"]) for i in ROBOTS}
    for i in ROBOTS:
        for j in ROBOTS:
            if i != j:
                rel = mat_to_pose10d(relative(poses[i], poses[j][-1]))
                obs[f"robot{i}_eef_pos_wrt{j}"], obs[f"robot{i}_eef_rot_axis_angle_wrt{j}"] = (
                    rel[:, :3],
                    rel[:, 3:],
                )
    action_rows = np.arange(current, min(end, current + (ACTION_HORIZON - 1) * ACTION_STEP + 1), ACTION_STEP)
    actions = []
    for i in ROBOTS:
        future = pose_to_mat(
            data[f"robot{i}_eef_pos"][action_rows], data[f"robot{i}_eef_rot_axis_angle"][action_rows]
        )
        own = mat_to_pose10d(relative(poses[i], poses[i][-1]))
        actions.append(mat_to_pose10d(relative(future, poses[i][-1])))
        actions.append(data[f"robot{i}_gripper_width"][action_rows])
        obs[f"robot{i}_eef_pos"], obs[f"robot{i}_eef_rot_axis_angle"] = own[:, :3], own[:, 3:]
    return {"obs": obs, "action": np.concatenate(actions, axis=-1).astype(np.float32)}


def load(path: Path) -> dict:
    result: dict = {"path": str(path)}
    try:
        _, root = open_like_the_loaders(path)[0]
        episode_ends = root["meta"]["episode_ends"][:]
        data = {key: value[:] for key, value in root["data"].items()}
        missing = sorted(k for k in shape_meta()["obs"] if "wrt" not in k and k not in data)
        if missing:
            raise KeyError(f"the store lacks {missing}")
        indices = sample_indices(episode_ends)
        result["len"] = len(indices)
        for idx in (0, len(indices) // 2, len(indices) - 1):
            item = get_item(data, indices[idx])
            result[str(idx)] = {
                "current": indices[idx][0],
                "shapes": {k: list(v.shape) for k, v in item["obs"].items()},
                "obs": {k: v.tolist() for k, v in item["obs"].items() if "rgb" not in k},
                "rgb_sum": {
                    k: [float(frame.sum()) for frame in v] for k, v in item["obs"].items() if "rgb" in k
                },
                "action": item["action"].tolist(),
            }
        result["ok"] = True
    except Exception as exc:  # what a user of UMI's loader would see
        result["ok"] = False
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc(limit=4)
    return result


if __name__ == "__main__":
    out, store = Path(sys.argv[1]), Path(sys.argv[2])
    out.write_text(json.dumps(load(store)))
