"""What `felt sync --clock auto`'s QR probe costs on a GoPro-style take that has a timecode and no QR.

    python bench/qr_probe_bench.py RAW/episode_000 --rounds 3

RAW/episode_000 is a take without ``rgb_timestamps.npy`` or ``video_start_time`` whose MP4 carries a
timecode and films no QR code, e.g. from
``python examples/make_demo_raw.py big --episodes 1 --duration 20 --width 1920 --height 1080
--clock timecode``.
Each round times, alternately: the probe as auto runs it (one frame in 0.2 s through the first
``--qr-search`` seconds, reduced grey), a bare threaded decode of the same window (the part no
probe can avoid), the every-frame search (`--clock qr`, the cost before the probe existed when the QR
was the only clock), and `felt sync -w 1` of the take as a whole process. Prints medians.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import av

from feltcli.base.defaults import QR_SEARCH_S
from feltcli.frames.video import probe_video
from feltcli.frames.video_clock import QR_PROBE_INTERVAL_S, read_qr


def _bare_decode(path: Path, search_s: float) -> int:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        horizon = search_s / float(stream.time_base)
        first = None
        n = 0
        for frame in container.decode(stream):
            first = frame.pts if first is None else first
            if frame.pts - first > horizon:
                break
            n += 1
    return n


def _timed(fn) -> float:  # noqa: ANN001 - a thunk
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("episode", type=Path)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--search", type=float, default=QR_SEARCH_S)
    args = parser.parse_args()
    video = args.episode / "rgb.mp4"
    info = probe_video(video)
    times: dict[str, list[float]] = {"probe": [], "decode": [], "every frame": [], "felt sync": []}
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw"
        raw.mkdir()
        (raw / args.episode.name).symlink_to(args.episode.resolve())
        for k in range(args.rounds):
            probe = lambda: read_qr(info, search_s=args.search, probe_interval_s=QR_PROBE_INTERVAL_S)  # noqa: E731
            assert probe() is None, "the take films a QR code"
            times["probe"].append(_timed(probe))
            times["decode"].append(_timed(lambda: _bare_decode(video, args.search)))
            times["every frame"].append(_timed(lambda: read_qr(info, search_s=args.search)))
            out = Path(tmp) / f"out{k}.zarr"
            command = [sys.executable, "-m", "feltcli", "sync", str(raw), str(out), "-w", "1", "-q"]
            times["felt sync"].append(
                _timed(lambda c=command: subprocess.run(c, check=True, capture_output=True))
            )
    print(
        f"{video}: {info.width}x{info.height}, {info.n_frames} frames, window {args.search:g} s; "
        f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}"
    )
    for name, values in times.items():
        each = ", ".join(f"{v:.2f}" for v in values)
        print(f"  {name:12s} median {statistics.median(values):6.2f} s  ({each})")
    probe, sync = statistics.median(times["probe"]), statistics.median(times["felt sync"])
    print(f"  probe / felt sync: {probe / sync:.2f}")


if __name__ == "__main__":
    main()
