"""The example raw dataset: synthetic wrist-camera demonstrations in the layout `felt sync` reads.

Each episode is a rendered wrist-camera scene (two gripper fingers closing on and releasing objects on
a textured table, printed ArUco tags, a fixed lens smudge), two 12x32 tactile pads that follow what
the video shows, and a 60 Hz robot log, all stamped with the host *receive* times of the paper's
supplement ("Timestamp Alignment": RGB lags by 0.315 s, tactile by 20 ms, robot by 1 ms). The layout
is docs/raw-format.md. Beside the contract each episode gets ``truth.npz`` (ignored by `felt sync`):
the physical, latency-free sample times and the true scene state, so tests can check synchronization.

The physical data depend only on ``seed``, the episode index, ``duration_s`` and the stream rates and
latencies: not on the file formats, the resolution or the codec, so readers can be compared format
against format. The MP4 bytes are not guaranteed to be identical between runs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from feltcli.base.defaults import QR_LATENCY_S, RGB_LATENCY_S, ROBOT_LATENCY_S, TACTILE_LATENCY_S
from feltcli.base.errors import ConfigError, FeltError
from feltcli.base.times import utc_text
from feltcli.raw.demo_cameras import further_cameras
from feltcli.raw.demo_clocks import host_clock, with_qr_clock
from feltcli.raw.demo_config import EPISODE_NAME, TRUTH_HZ, DemoConfig, check_config
from feltcli.raw.demo_frame_code import with_frame_codes
from feltcli.raw.demo_scene import PhysicalEpisode, robot_pose, sample_episode, scene_state
from feltcli.raw.demo_video import render_frames, smudge_alpha, write_video
from feltcli.raw.episode import robot_csv_columns, robot_npz_prefix, tactile_topics


def _write_episode(folder: Path, episode: PhysicalEpisode, config: DemoConfig, encoder: str,
                   shared_bag: dict[str, list] | None = None, camera: int = 0,
                   shared_log: dict[int, list] | None = None) -> None:
    """One episode (or camera) folder; with ``shared_bag`` its pads go into the session's bag instead,
    under camera ``camera``'s topics, and with ``shared_log`` its robot log into the session's log,
    as robot ``camera``'s stream."""
    folder.mkdir()
    host = host_clock(episode, config)
    clock = host.clock_s
    frames = render_frames(episode, config)
    if config.frame_clock == "qr":
        frames = with_qr_clock(frames, clock + episode.rgb_t - config.qr_latency_s, config)
    if config.frame_code:
        frames = with_frame_codes(frames)
    n = write_video(folder / "rgb.mp4", frames, config, encoder, host.video_tags)
    if n != len(episode.rgb_t):  # a bug, not a user error
        raise RuntimeError(f"wrote {n} frames, expected {len(episode.rgb_t)}")
    rgb_rx = clock + episode.rgb_t + config.rgb_latency_s
    if config.frame_clock == "timestamps":
        np.save(folder / "rgb_timestamps.npy", rgb_rx + episode.rgb_receive_jitter_s)
    left_rx = clock + episode.left_t + config.tactile_latency_s
    right_rx = clock + episode.right_t + config.right_pad_latency_s
    if shared_bag is not None:
        topics = tactile_topics(camera)
        shared_bag.setdefault(topics["left"], []).append((left_rx, episode.left))
        shared_bag.setdefault(topics["right"], []).append((right_rx, episode.right))
    elif config.tactile_format == "json":
        doc = {TACTILE_TOPICS[0]: _pad_topic(left_rx, episode.left, config),
               TACTILE_TOPICS[1]: _pad_topic(right_rx, episode.right, config)}
        (folder / "tactile.json").write_text(json.dumps(doc))
    else:
        np.savez(folder / "tactile.npz", left_times=left_rx, left=episode.left,
                 right_times=right_rx, right=episode.right)
    robot_rx = clock + episode.robot_t + config.robot_latency_s
    if shared_log is not None:
        shared_log.setdefault(camera, []).append(
            (robot_rx, episode.robot_pos, episode.robot_rotvec, episode.robot_width))
    else:
        _write_robot(folder, robot_rx, episode, config)
    _write_meta(folder, float(rgb_rx[0]), config)
    _write_truth(folder / "truth.npz", episode, config, clock)


TACTILE_TOPICS = ("topic:/tactile_input_left", "topic:/tactile_input_right")


def _pad_topic(times: np.ndarray, values: np.ndarray, config: DemoConfig) -> dict[str, list]:
    rows = values.reshape(len(times), -1).astype(np.float64).round(4)
    stamps = [utc_text(float(t)) for t in times] if config.iso_times else times.tolist()
    return {"times": stamps, "values": rows.tolist()}


def _write_session_bag(path: Path, bag: dict[str, list], config: DemoConfig) -> None:
    """The session's one tactile bag (Touch-in-the-Wild records one per session), in time order."""
    doc = {}
    for topic, parts in bag.items():
        times = np.concatenate([t for t, _ in parts])
        values = np.concatenate([v for _, v in parts])
        order = np.argsort(times, kind="stable")
        doc[topic] = _pad_topic(times[order], values[order], config)
    path.write_text(json.dumps(doc))


def _write_robot(folder: Path, robot_rx: np.ndarray, episode: PhysicalEpisode, config: DemoConfig) -> None:
    if config.robot_format == "csv":
        table = np.column_stack([robot_rx, episode.robot_pos, episode.robot_rotvec, episode.robot_width])
        np.savetxt(folder / "robot.csv", table, fmt="%.17g", delimiter=",",
                   header="timestamp,x,y,z,rx,ry,rz,gripper_width", comments="")
    else:
        np.savez(folder / "robot.npz", timestamp=robot_rx, eef_pos=episode.robot_pos,
                 eef_rot_axis_angle=episode.robot_rotvec, gripper_width=episode.robot_width)


def _write_session_robot(raw_dir: Path, log: dict[int, list], config: DemoConfig) -> None:
    """The session's one robot log: robot i's stream under its ``robot{i}_`` columns (arrays), each
    in time order; in a CSV a robot with fewer samples leaves its columns empty in the last rows."""
    streams = {}
    for robot, parts in sorted(log.items()):
        arrays = [np.concatenate([part[k] for part in parts]) for k in range(4)]
        order = np.argsort(arrays[0], kind="stable")
        streams[robot] = [a[order] for a in arrays]
    if config.robot_format == "npz":
        named = {}
        for robot, (times, pos, rot, width) in streams.items():
            prefix = robot_npz_prefix(robot)
            named.update({f"{prefix}timestamp": times, f"{prefix}eef_pos": pos,
                          f"{prefix}eef_rot_axis_angle": rot, f"{prefix}gripper_width": width})
        np.savez(raw_dir / "robot.npz", **named)
        return
    rows = max(len(times) for times, *_ in streams.values())
    columns, cells = [], []
    for robot, (times, pos, rot, width) in streams.items():
        columns += robot_csv_columns(robot)
        table = np.column_stack([times, pos, rot, width])
        text = [[f"{v:.17g}" for v in row] for row in table]
        cells.append(text + [[""] * table.shape[1]] * (rows - len(text)))
    lines = [",".join(columns)] + [",".join(sum((group[r] for group in cells), [])) for r in range(rows)]
    (raw_dir / "robot.csv").write_text("\n".join(lines) + "\n")


def _write_meta(folder: Path, first_frame_rx: float, config: DemoConfig) -> None:
    meta: dict[str, object] = {}
    if config.frame_clock in ("timestamps", "meta"):
        meta["video_start_time"] = first_frame_rx
    # Latencies go into meta.json only when they differ from the paper's, so that a `felt sync` latency
    # flag is not silently overridden by the per-episode file. A clock read from the video gives capture
    # times: there is no RGB streaming latency to write.
    latencies = [("tactile_latency_s", TACTILE_LATENCY_S), ("robot_latency_s", ROBOT_LATENCY_S)]
    if config.frame_clock in ("timestamps", "meta"):
        latencies.insert(0, ("rgb_latency_s", RGB_LATENCY_S))
    for key, paper in latencies:
        if getattr(config, key) != paper:
            meta[key] = getattr(config, key)
    if config.frame_clock == "timecode" and config.camera_clock_offset_s:
        meta["camera_clock_offset_s"] = config.camera_clock_offset_s
    if config.frame_clock == "qr" and config.qr_latency_s != QR_LATENCY_S:
        meta["qr_latency_s"] = config.qr_latency_s
    if config.with_mask:
        _, _, mask = smudge_alpha(config.width, config.height)
        cv2.imwrite(str(folder / "mask.png"), mask)
        meta["mask"] = "mask.png"
    (folder / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")


def _write_truth(path: Path, episode: PhysicalEpisode, config: DemoConfig, clock: float) -> None:
    plan = episode.plan
    grid = np.arange(0.0, plan.duration_s, 1.0 / TRUTH_HZ)
    state = scene_state(plan, grid)
    eef_pos, eef_rotvec = robot_pose(plan, grid)
    left_state = scene_state(plan, episode.left_t)
    right_state = scene_state(plan, episode.right_t)
    region, _, _ = smudge_alpha(config.width, config.height)
    np.savez(
        path,
        time=clock + grid,
        **{key: value for key, value in state.items()},
        eef_pos=eef_pos,
        eef_rot_axis_angle=eef_rotvec,
        rgb_time=clock + episode.rgb_t,
        left_time=clock + episode.left_t,
        right_time=clock + episode.right_t,
        robot_time=clock + episode.robot_t,
        left_sample_contact=left_state["left_contact"],
        right_sample_contact=right_state["right_contact"],
        left_sample_pressure=left_state["left_pressure"],
        right_sample_pressure=right_state["right_pressure"],
        latency_s=np.array([config.rgb_latency_s, config.tactile_latency_s, config.robot_latency_s]),
        right_pad_latency_s=np.array(config.right_pad_latency_s),
        grasp_shapes=np.array([g.shape for g in plan.grasps]),
        grasp_size_m=np.array([g.size_m for g in plan.grasps]),
        grasp_length_m=np.array([g.length_m for g in plan.grasps]),
        grasp_offset0_m=np.array([g.offset0_m for g in plan.grasps]),
        grasp_along_u=np.array([g.along_u for g in plan.grasps]),
        grasp_times=clock + np.array([[g.close_s, g.touch_s, g.squeezed_s, g.release_s, g.open_s]
                                      for g in plan.grasps]),
        aruco_ids=plan.aruco_ids,
        aruco_centers=plan.aruco_centers,
        smudge_box_px=np.array([region[1].start, region[0].start, region[1].stop, region[0].stop]),
        dropout_time=(clock + np.array(episode.dropout_s)) if episode.dropout_s else np.zeros(0),
        dropout_pads=np.array(episode.dropout_pads),
        config_json=np.array(json.dumps(dataclasses.asdict(config))),
    )


def generate_raw_dataset(out_dir: Path, config: DemoConfig = DemoConfig(), *, overwrite: bool = False,
                         progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Writes the episodes, returns the episode folders. Refuses an existing non-empty out_dir unless
    overwrite.

    The dataset is written into a hidden sibling folder and moved into place at the end, so an
    interrupted run leaves no half-written dataset at ``out_dir``. ``overwrite`` only replaces a folder
    that holds nothing but ``episode_*`` folders (a dataset this function wrote). ``progress(done,
    total)`` is called after each episode.
    """
    out_dir = Path(out_dir)
    encoder = check_config(config)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise ConfigError("exists and is not a folder", path=out_dir)
        entries = list(out_dir.iterdir())
        if entries and not overwrite:
            raise ConfigError("folder is not empty", path=out_dir, hint="pass --overwrite to replace it")
        foreign = [e.name for e in entries
                   if not (e.is_dir() and EPISODE_NAME.match(e.name))
                   and e.name not in ("tactile.json", "robot.csv", "robot.npz")]
        if foreign:
            raise ConfigError(f"refusing to overwrite: holds {foreign[:3]}, not only episode_* folders",
                              path=out_dir)
    digits = max(3, len(str(config.n_episodes - 1)))
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        partial = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    except OSError as exc:
        raise FeltError(f"cannot create the dataset here: {exc.strerror}", path=out_dir.parent) from exc
    try:
        names = []
        bag: dict[str, list] = {topic: [] for topic in TACTILE_TOPICS}
        log: dict[int, list] = {}
        for i in range(config.n_episodes):
            name = f"episode_{i:0{digits}d}"
            shared = bag if i in config.shared_tactile_episodes else None
            shared_log = log if i in config.shared_robot_episodes else None
            episode = sample_episode(config, i)
            _write_episode(partial / name, episode, config, encoder, shared, shared_log=shared_log)
            for c, camera in enumerate(further_cameras(config, i, episode), 1):  # a bimanual take's camera1..
                folder = partial / name / camera.folder_name
                _write_episode(folder, camera.episode, camera.config, encoder, shared, camera=c,
                               shared_log=shared_log)
            names.append(name)
            if progress is not None:
                progress(i + 1, config.n_episodes)
        if config.shared_tactile_episodes:
            _write_session_bag(partial / "tactile.json", bag, config)
        if config.shared_robot_episodes:
            _write_session_robot(partial, log, config)
        if out_dir.exists():  # swap by renames, so the old dataset is never half-deleted in place
            old = partial.with_name(partial.name + "-old")
            os.replace(out_dir, old)
            os.replace(partial, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(partial, out_dir)
    except OSError as exc:  # disk full, permissions: a user problem, and nothing half-written stays
        shutil.rmtree(partial, ignore_errors=True)
        raise FeltError(f"could not write the dataset: {exc.strerror or exc}",
                        path=exc.filename or out_dir) from exc
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return [out_dir / name for name in names]
