"""Write the example raw dataset (docs/raw-format.md) that `felt sync` reads.

    python examples/make_demo_raw.py demo/raw
    python examples/make_demo_raw.py big/raw --episodes 40 --duration 12 --codec hevc --dropout 2,4
    python examples/make_demo_raw.py rig/raw --rgb-latency 0.262 --tactile-latency 0.047
    python examples/make_demo_raw.py titw-pads/raw --normalised-tactile --pressure hysteresis
    python examples/make_demo_raw.py titw/raw --clock qr --qr-seconds 1 --black-seconds 0.5 \
        --qr-timecode --camera-clock-offset 2
    python examples/make_demo_raw.py bimanual/raw --cameras 2

The logic lives in feltcli.raw.demo; this script parses flags and draws a progress bar.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rich.console import Console

from feltcli.base.errors import USER_ERROR_EXIT_CODE, FeltError
from feltcli.cli._progress import felt_progress
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_config import PRESSURE_MODELS

DEFAULTS = DemoConfig()


def parse_episode_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated episode indices, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out_dir", type=Path, help="folder to create (the `raw/` folder given to felt sync)")
    p.add_argument("--episodes", type=int, default=DEFAULTS.n_episodes, help="number of episodes")
    p.add_argument("--duration", type=float, default=DEFAULTS.duration_s, help="seconds per episode")
    p.add_argument("--fps", type=float, default=DEFAULTS.fps, help="video frame rate")
    p.add_argument("--width", type=int, default=DEFAULTS.width, help="video width (px, even)")
    p.add_argument("--height", type=int, default=DEFAULTS.height, help="video height (px, even)")
    p.add_argument("--codec", choices=("h264", "hevc"), default=DEFAULTS.codec)
    p.add_argument("--tactile-format", choices=("json", "npz"), default=DEFAULTS.tactile_format)
    p.add_argument("--robot-format", choices=("csv", "npz"), default=DEFAULTS.robot_format)
    p.add_argument("--dropout", type=parse_episode_list, default=DEFAULTS.dropout_episodes,
                   help="episodes that get a 250 ms tactile gap, e.g. 2,4")
    p.add_argument("--seed", type=int, default=DEFAULTS.seed)
    p.add_argument("--rgb-latency", type=float, default=DEFAULTS.rgb_latency_s,
                   help="true RGB latency (s) of the recordings (felt latency measures it back)")
    p.add_argument("--tactile-latency", type=float, default=DEFAULTS.tactile_latency_s,
                   help="true tactile latency (s) of the recordings (both pads, or the left one)")
    p.add_argument("--tactile-latency-right", type=float, default=None,
                   help="true latency (s) of the right pad where it differs from the left's")
    p.add_argument("--no-timestamps", action="store_true",
                   help="omit rgb_timestamps.npy (frame times come from meta.json video_start_time + PTS)")
    p.add_argument("--clock", choices=("timestamps", "meta", "timecode", "qr"), default=DEFAULTS.clock,
                   help="how frames are timed: rgb_timestamps.npy (+ video_start_time), video_start_time "
                        "only, a GoPro MP4 timecode + creation_time, or a filmed QR clock (handheld)")
    p.add_argument("--camera-clock-offset", type=float, default=DEFAULTS.camera_clock_offset_s,
                   help="timecode: host time = camera clock + this (s); written to meta.json")
    p.add_argument("--qr-text", choices=("epoch", "iso"), default=DEFAULTS.qr_text,
                   help="qr: the filmed phone shows epoch seconds or ISO-8601 UTC text")
    p.add_argument("--qr-seconds", type=float, default=DEFAULTS.qr_shown_s,
                   help="qr: how long the QR clock is filmed at the start (s)")
    p.add_argument("--black-seconds", type=float, default=DEFAULTS.qr_black_s,
                   help="qr: then the lens is covered this long (s; Touch-in-the-Wild's cut marker)")
    p.add_argument("--qr-timecode", action="store_true",
                   help="qr: the MP4 also carries a GoPro timecode, the camera clock "
                        "--camera-clock-offset behind the host (the QR measures it)")
    p.add_argument("--iso-times", action="store_true", help="tactile.json times as ISO-8601 UTC text")
    p.add_argument("--shared-tactile", type=parse_episode_list, default=DEFAULTS.shared_tactile_episodes,
                   help="episodes whose pads (every camera's, camera{i} under topic:/camera{i}/...) go to "
                        "one session bag, RAW/tactile.json, e.g. 0,2")
    p.add_argument("--shared-robot", type=parse_episode_list, default=DEFAULTS.shared_robot_episodes,
                   help="episodes whose robot logs (every camera's, robot{i} under robot{i}_ columns) go to "
                        "one session log, RAW/robot.csv (or .npz), e.g. 0,2")
    p.add_argument("--cameras", type=int, default=DEFAULTS.cameras,
                   help="wrist cameras per take (1..4): camera1.. in <episode>/camera{i}/, each with its "
                        "own gripper, pads and robot log")
    p.add_argument("--extra-camera-clock", choices=("timestamps", "meta", "timecode"),
                   default=DEFAULTS.extra_camera_clock, help="how camera1.. are timed")
    p.add_argument("--extra-camera-clock-offset", type=float, default=DEFAULTS.extra_camera_clock_offset_s,
                   help="timecode: camera1..'s clock runs this far from the host (s; in its meta.json)")
    p.add_argument("--no-mask", action="store_true", help="omit mask.png")
    p.add_argument("--pressure", choices=PRESSURE_MODELS, default=DEFAULTS.pressure,
                   help="pads' pressure: a function of the width, higher while opening (hysteresis), "
                        "or rising while the width holds (compliant object)")
    p.add_argument("--normalised-tactile", action="store_true",
                   help="scale each contact frame to peak 1.0, as Touch-in-the-Wild's driver writes")
    p.add_argument("--start-grasping", action="store_true",
                   help="each take starts holding its first object (no closing onset)")
    p.add_argument("--off-centre-touch", action="store_true",
                   help="objects far off-centre: one pad touches first, at an edge row of the pad")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at OUT_DIR")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    config = DemoConfig(
        n_episodes=args.episodes, duration_s=args.duration, fps=args.fps,
        width=args.width, height=args.height, codec=args.codec,
        tactile_format=args.tactile_format, robot_format=args.robot_format,
        dropout_episodes=args.dropout, write_rgb_timestamps=not args.no_timestamps,
        with_mask=not args.no_mask, seed=args.seed,
        rgb_latency_s=args.rgb_latency, tactile_latency_s=args.tactile_latency,
        tactile_latency_right_s=args.tactile_latency_right,
        clock=args.clock, camera_clock_offset_s=args.camera_clock_offset, qr_text=args.qr_text,
        qr_shown_s=args.qr_seconds, qr_black_s=args.black_seconds, qr_timecode=args.qr_timecode,
        iso_times=args.iso_times, shared_tactile_episodes=args.shared_tactile,
        shared_robot_episodes=args.shared_robot,
        pressure=args.pressure, normalised_tactile=args.normalised_tactile,
        start_grasping=args.start_grasping, off_centre_touch=args.off_centre_touch,
        cameras=args.cameras, extra_camera_clock=args.extra_camera_clock,
        extra_camera_clock_offset_s=args.extra_camera_clock_offset,
    )
    console = Console(stderr=True)
    start = time.perf_counter()
    try:  # felt's progress: a bar on a terminal, plain lines every 10 s / 5 % in a log or a pipe
        with felt_progress(console) as bar:
            task = bar.add_task("writing episodes", total=config.n_episodes)
            folders = generate_raw_dataset(args.out_dir, config, overwrite=args.overwrite,
                                           progress=lambda done, total: bar.update(task, completed=done))
    except FeltError as error:
        console.print(f"[red]error:[/red] {error.one_line()}", highlight=False)
        return USER_ERROR_EXIT_CODE
    console.print(f"wrote {len(folders)} episodes to {args.out_dir} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
