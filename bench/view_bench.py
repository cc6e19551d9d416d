"""`felt view` and `felt inspect --content` on the example dataset, against bounds measured in the
same run.

- **view**: frames per second of ``felt view STORE --episode 0`` as a whole, in process (opening the
  store and the episode, the first pass, the MP4 write: read, compose, H.264) ÷ frames per second
  at which the same episode's ``camera0_rgb`` frames decode from the store (opening it and
  ``ReplayBuffer.read`` in blocks, nothing else). Target ≥ 0.5. The MP4 write alone (leaving out
  opening and the first pass) is reported too, and the same write with every picture
  redrawn whole and converted whole (``EpisodeView.frame``, as before the video drew in place):
  the before / after of drawing in place, in the same run. The bound, in the same run: the same
  read beside the same encoder fed pictures drawn beforehand (nothing drawn or converted while it
  runs): no viewer that decodes these frames and encodes this picture with this x264 preset can
  beat it on the same cores. Rounds alternate; medians.
- **inspect --content**: wall time of ``python -m feltcli inspect STORE --content --json -`` (a fresh
  process: imports, opening the store, every episode's tactile key, gripper width, timestamps and RGB
  chunk comparisons). Target < 2 s. Its floor, in the same run: a fresh ``python -c "import zarr"``.

    python bench/view_bench.py                     # builds the example dataset (6 × 8 s) once
    python bench/view_bench.py --store demo/out.zarr --rounds 5
    python bench/view_bench.py --x264-threads 0    # x264 picks its threads (1.5 a core)
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np

from feltcli.eval.content import content_report
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.dataset import SyncSettings, sync_dataset
from feltcli.view.episode_video import EpisodeView, LiveCanvas, ViewSettings, write_video
from feltcli.view.sources import open_source
from feltcli.view.writers import H264_THREADS, I420Frame, Mp4Writer

BLOCK = 64


def example_store(work: Path) -> Path:
    """The example dataset (examples/make_demo_raw.py defaults) synced with felt sync's defaults."""
    store = work / "example.zarr"
    if not store.exists():
        generate_raw_dataset(work / "raw", DemoConfig())
        sync_dataset(work / "raw", store, SyncSettings())
    return store


def decode_rate(store: Path, episode: int) -> float:
    """Frames/s of decoding the episode's ``camera0_rgb`` from the store, opening the store included."""
    started = time.perf_counter()
    with ReplayBuffer.open(store) as rb:
        sl = rb.episode_slice(episode)
        for lo in range(sl.start, sl.stop, BLOCK):
            rb.read("camera0_rgb", lo, min(lo + BLOCK, sl.stop))
        return (sl.stop - sl.start) / (time.perf_counter() - started)


def view_rates(store: Path, episode: int, out: Path, settings: ViewSettings) -> tuple[float, float]:
    """(frames/s of the MP4 write, frames/s of the whole view including its first pass)."""
    started = time.perf_counter()
    view = EpisodeView(open_source(store, episode), settings)
    prepared = time.perf_counter()
    frames = write_video(view, out)
    done = time.perf_counter()
    view.source.close()
    out.unlink()
    return frames / (done - prepared), frames / (done - started)


def full_redraw_rate(store: Path, episode: int, out: Path, settings: ViewSettings) -> float:
    """Frames/s of the MP4 write with each picture drawn whole and converted whole."""
    view = EpisodeView(open_source(store, episode), settings)
    started = time.perf_counter()
    size = {"width": view.canvas.width, "height": view.canvas.body_height + view.chart.height}
    with Mp4Writer(out, fps=view.fps, **size, threads=settings.x264_threads) as writer:
        index = 0
        for rows in _rows(view):
            writer.write(view.frame(index, rows))
            index += 1
    seconds = time.perf_counter() - started
    view.source.close()
    out.unlink()
    return index / seconds


FLOOR_FRAMES = 600
"""Pictures held in memory for the floor run (an episode longer than this cycles through them)."""


def floor_rate(store: Path, episode: int, out: Path, settings: ViewSettings) -> float:
    """Frames/s of the MP4 write with nothing drawn: the episode's pictures are drawn and converted
    to ``yuv420p`` beforehand, then the same read (look-ahead thread, same blocks) runs beside the
    same encoder fed those frames. What any viewer that decodes these frames and encodes this
    picture with this x264 preset cannot beat, measured with the same cores busy."""
    view = EpisodeView(open_source(store, episode), settings)
    live = LiveCanvas(view)
    height, width = live.image.shape[:2]
    frames: list[av.VideoFrame] = []
    for index, rows in enumerate(_rows(view)):
        if index == FLOOR_FRAMES:
            break
        live.draw(index, rows)
        picture = I420Frame(width, height)
        picture.update(live.image)
        frames.append(picture.frame)
    started = time.perf_counter()
    index = 0
    with Mp4Writer(out, fps=view.fps, width=width, height=height, threads=settings.x264_threads) as writer:
        for block in view.source.blocks(view.read_keys, view.settings.block_rows):
            for _ in range(len(block[view.read_keys[0]])):
                writer.write_frame(frames[index % len(frames)])
                index += 1
    seconds = time.perf_counter() - started
    view.source.close()
    out.unlink()
    return index / seconds


def _rows(view: EpisodeView) -> Iterator[dict[str, np.ndarray]]:
    for block in view.source.blocks(view.read_keys, view.settings.block_rows):
        for k in range(len(block[view.read_keys[0]])):
            yield {key: rows[k] for key, rows in block.items()}


def inspect_seconds(store: Path, *extra: str) -> tuple[float, float]:
    """(wall, CPU) seconds of a fresh `felt inspect STORE --json -` process with ``extra`` flags."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    cmd = [sys.executable, "-m", "feltcli", "inspect", str(store), "--json", "-", *extra]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    seconds = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if extra:
        flags = [e["flags"] for e in json.loads(result.stdout)["content"]["episodes"]]
        if any(flags):
            print(f"note: the example dataset has flags {flags}", file=sys.stderr)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return seconds, cpu


def zarr_import_seconds() -> float:
    """Wall seconds of a fresh ``python -c "import zarr"``: the floor of any command that reads a
    Zarr store with zarr-python (the interpreter, numpy and zarr's own imports)."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import zarr"], check=True, timeout=300)
    return time.perf_counter() - started


def content_seconds(store: Path) -> float:
    started = time.perf_counter()
    content_report(store)
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, help="a synced store (default: build the example dataset)")
    parser.add_argument("--episode", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--x264-threads", type=int, default=H264_THREADS, help="0: x264's choice")
    args = parser.parse_args(argv)
    settings = ViewSettings(x264_threads=args.x264_threads)
    with tempfile.TemporaryDirectory(prefix="felt-view-bench-") as tmp:
        work = Path(tmp)
        store = args.store or example_store(work)
        decode, write, whole, redraw, floor, inspect, plain, content, zarr_import = ([] for _ in range(9))
        for _ in range(args.rounds):
            decode.append(decode_rate(store, args.episode))
            w, a = view_rates(store, args.episode, work / "bench.mp4", settings)
            write.append(w)
            whole.append(a)
            floor.append(floor_rate(store, args.episode, work / "bench.mp4", settings))
            redraw.append(full_redraw_rate(store, args.episode, work / "bench.mp4", settings))
            inspect.append(inspect_seconds(store, "--content"))
            plain.append(inspect_seconds(store))
            content.append(content_seconds(store))
            zarr_import.append(zarr_import_seconds())
        med = statistics.median
        print(f"store {store}, episode {args.episode}, {args.rounds} rounds (medians)")
        print(f"x264 threads {args.x264_threads or 'auto'}")

        def line(name: str, rate: float, ratio: str = "") -> None:
            print(f"{name:26s}{rate:7.1f} frames/s {1e3 / rate:5.2f} ms/frame{ratio}")

        line("decode camera0_rgb", med(decode))
        print("  (opening the store included; every ratio below is against this)")
        for name, rates, target in [
            ("felt view, whole", whole, " (>= 0.5)"),
            ("MP4 write alone", write, ""),
            ("full redraws (reference)", redraw, ""),
            ("floor: nothing drawn", floor, " (the bound of the MP4 write)"),
        ]:
            line(name, med(rates), f"  ratio {med(rates) / med(decode):.2f}{target}")
        print(
            "  whole: what `felt view STORE -e N` does in process (opening the store and the episode,\n"
            "  the first pass over it, the MP4 write); it leaves out the interpreter's start-up and\n"
            "  imports. MP4 write alone leaves out opening and the first pass, as do the two below it."
        )
        for name, rates in (("whole", whole), ("MP4 write", write)):
            per_round = sorted(round(w / d, 2) for w, d in zip(rates, decode, strict=True))
            print(f"{name} / decode, each round: {', '.join(map(str, per_round))}")
        print(f"MP4 write / floor: {med(write) / med(floor):.2f} (how much of the bound is reached)")
        wall, cpu = med([w for w, _ in inspect]), med([c for _, c in inspect])
        zarr_s = med(zarr_import)
        print(
            f"felt inspect --content    {wall:8.2f} s wall, {cpu:.2f} s CPU   (< 2 s)"
            f"  {wall / zarr_s:.1f}× a bare `import zarr` ({zarr_s:.2f} s, the floor)"
        )
        wall, cpu = med([w for w, _ in plain]), med([c for _, c in plain])
        print(f"felt inspect (no content) {wall:8.2f} s wall, {cpu:.2f} s CPU")
        print(f"content_report in-process {med(content):8.2f} s")


if __name__ == "__main__":
    main()
