"""`felt sync` speed and memory against the bound measured in the same run: decoding the video.

For each case (640×480 H.264, 1920×1080 H.264, 2704×1520 HEVC) the example generator
(``feltcli.raw.demo``) writes a raw set once (cached by its settings); then, in one run:

- **bound**: a bare PyAV decode of the same videos (threaded, no conversion), measured before and
  after the sync and averaged, so that load from other processes on the machine hits both figures;
- **figure**: ``sync_dataset`` with one worker, frames written per second, and the ratio
  sync-fps ÷ decode-fps; ``--rounds`` rounds of decode / sync / decode, the median ratio and each
  round's (the shared VM's speed drifts by ±15 % within a minute);
- ``--workers 2`` against one worker on the scaling case and on two longer 1080p episodes
  (``--scaling-seconds``, where the workers' start-up does not dominate), and the cores one
  worker keeps busy (CPU seconds ÷ wall seconds): a second worker can add at most what the first
  leaves idle;
- the per-frame cost of each stage (single thread): decode, crop + area resize (swscale), luma
  reduction, ArUco detection, tag fill, JPEG-XL encode + store write;
- ArUco detection recall on the reduced luma against OpenCV's default detector on the full frame.
- ``felt sync -w 1`` as a whole process (start-up, imports, store creation and exit included) on one
  1080p episode, against the bare decode and against the bound, every figure of which is measured
  again in each round: the CPU a synced frame needs (its decode as the bare decode spends it, plus
  the per-frame work of every stage, the store write included) spread over every core the process
  may use, plus the start-up floor (an interpreter importing what `felt sync` runs).

``--rss`` runs `felt sync` as a subprocess on 1080p episodes of two lengths and samples the summed
RSS of its process tree (writer + workers): peak memory must not grow with the episode length.

    python bench/sync_bench.py                   # all cases, ~10 min with generation on 2 cores
    python bench/sync_bench.py --cases 1080 --rss-seconds 5,20
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from feltcli.base.cores import usable_cores
from feltcli.frames.cleanup import TagDetector, inpaint_quads
from feltcli.frames.video import FrameReader, luma_plane
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import find_episodes
from feltcli.store.chunk_writer import EncodedRows, encode_row
from feltcli.store.compressors import make_compressor
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.dataset import SyncSettings, prepare_episode, sync_dataset

CASES = {
    "480": DemoConfig(n_episodes=2, duration_s=6.0, width=640, height=480, codec="h264", seed=11),
    "1080": DemoConfig(n_episodes=3, duration_s=4.0, width=1920, height=1080, codec="h264", seed=12),
    "2704": DemoConfig(n_episodes=2, duration_s=3.0, width=2704, height=1520, codec="hevc", seed=13),
}


def dataset(config: DemoConfig, cache: Path) -> Path:
    key = hashlib.sha1(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:10]
    folder = cache / f"raw-{config.width}x{config.height}-{config.codec}-{key}"
    if not folder.exists():
        started = time.perf_counter()
        generate_raw_dataset(folder, config)
        print(f"  generated {folder.name} in {time.perf_counter() - started:.0f} s", flush=True)
    return folder


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (sync workers), all threads."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


LAST_CORES_BUSY: dict[str, float] = {}  # CPU seconds / wall seconds of the last measurement of each kind


def bare_decode_fps(videos: list[Path]) -> float:
    frames, started, cpu = 0, time.perf_counter(), cpu_seconds()
    for video in videos:
        with av.open(str(video)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for _ in container.decode(stream):
                frames += 1
    wall = time.perf_counter() - started
    LAST_CORES_BUSY["decode"] = (cpu_seconds() - cpu) / wall
    return frames / wall


def timed_sync(raw: Path, out: Path, workers: int) -> tuple[float, int]:
    shutil.rmtree(out, ignore_errors=True)  # removing a big earlier store is not sync time
    started, cpu = time.perf_counter(), cpu_seconds()
    report = sync_dataset(raw, out, workers=workers)
    LAST_CORES_BUSY[f"sync{workers}"] = (cpu_seconds() - cpu) / (time.perf_counter() - started)
    return report.frames_written / report.seconds, report.frames_written


@dataclass
class StageTimes:
    decode: float
    crop_resize: float
    luma: float
    detect: float
    inpaint: float
    encode: float
    write: float

    @property
    def work(self) -> float:
        """What a synced frame costs beyond decoding it: crop + resize, tags, JPEG-XL, the store write."""
        return self.crop_resize + self.luma + self.detect + self.inpaint + self.encode + self.write


def stage_times(raw: Path, n_frames: int = 90) -> tuple[StageTimes, float]:
    """Milliseconds per frame of each stage on one thread, and ArUco recall vs full-resolution detection."""
    cv2.setNumThreads(1)
    episode = prepare_episode(find_episodes(raw)[0], SyncSettings())
    frames = []
    with av.open(str(episode.video.path)) as container:
        stream = container.streams.video[0]
        stream.thread_type, stream.thread_count = "NONE", 1
        started = time.perf_counter()
        for frame in container.decode(stream):
            frames.append(frame)
            if len(frames) == n_frames:
                break
        decode = (time.perf_counter() - started) / len(frames)
    reader = FrameReader(episode.video, size=224)
    started = time.perf_counter()
    images = [reader._converter(i, f).image for i, f in enumerate(frames)]
    crop_resize = (time.perf_counter() - started) / len(frames)
    search = episode.tag_search
    factor = search.factor
    started = time.perf_counter()
    lumas = [search.reduce(luma_plane(f)) for f in frames]
    luma = (time.perf_counter() - started) / len(frames)
    detector = TagDetector()
    started = time.perf_counter()
    for y in lumas:
        detector.detect(y, factor)
    detect = (time.perf_counter() - started) / len(frames)
    crop = episode.cleaner.crop
    quads = [[crop.to_output(q, 224) for q in detector.detect(y, factor)] for y in lumas]
    started = time.perf_counter()
    for image, frame_quads in zip(images, quads, strict=True):
        inpaint_quads(image, frame_quads, method=episode.cleaner.method)
    inpaint = (time.perf_counter() - started) / len(frames)
    compressor = make_compressor(SyncSettings().image_codec)
    started = time.perf_counter()
    chunks = tuple(encode_row(compressor, image) for image in images)
    encode = (time.perf_counter() - started) / len(frames)
    rows = EncodedRows.of(chunks, compressor, images[0].shape, np.uint8)  # as sync hands them to the store
    with tempfile.TemporaryDirectory() as tmp:
        rb = ReplayBuffer.create(Path(tmp) / "w.zarr")
        block = {"camera0_rgb": rows} | {k: v[: len(images)] for k, v in episode.lowdim.items()}
        block["camera0_tactile"] = np.zeros((len(images), 12, 64), np.float32)
        started = time.perf_counter()
        rb.add_episode(block, name="x")
        write = (time.perf_counter() - started) / len(frames)
    reference = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters()
    )
    found = wanted = 0
    for frame, y in zip(frames, lumas, strict=True):
        _, ids, _ = reference.detectMarkers(frame.to_ndarray(format="gray"))
        truth = set() if ids is None else {int(i) for i in np.ravel(ids)}
        wanted += len(truth)
        found += len(truth & set(detector.ids(y)))
    ms = StageTimes(*(1000 * x for x in (decode, crop_resize, luma, detect, inpaint, encode, write)))
    return ms, (found / wanted if wanted else float("nan"))


def tree_rss_bytes(pid: int) -> int:
    """Summed VmRSS of a process and all its descendants."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1]) * 1024
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total


def peak_rss(raw: Path, out: Path, workers: int) -> tuple[float, float]:
    cmd = [
        sys.executable,
        "-m",
        "feltcli",
        "sync",
        str(raw),
        str(out),
        "--overwrite",
        "-q",
        "-w",
        str(workers),
    ]
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, tree_rss_bytes(proc.pid))
        time.sleep(0.02)
    if proc.returncode != 0:
        raise SystemExit(f"felt sync failed with exit code {proc.returncode}")
    return peak / 2**20, time.perf_counter() - started


def felt_sync_process(raw: Path, out: Path, workers: int = 1) -> float:
    """Wall seconds of `felt sync` as a whole process (interpreter start-up and exit included)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "feltcli", "sync", str(raw), str(out), "-q", "-w", str(workers)]
    started = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def start_up_seconds(rounds: int = 3) -> float:
    """The least start-up a `felt sync` process can have today: an interpreter importing what it runs."""
    cmd = [sys.executable, "-c", "import feltcli.cli.sync, feltcli.sync.command"]
    walls = []
    for _ in range(rounds):
        started = time.perf_counter()
        subprocess.run(cmd, check=True)
        walls.append(time.perf_counter() - started)
    return float(np.median(walls))


def whole_process(seconds: float, rounds: int, cache: Path) -> None:
    """`felt sync` as a whole process on one 1080p H.264 episode against a bare decode and the bound."""
    config = DemoConfig(n_episodes=1, duration_s=seconds, width=1920, height=1080, codec="h264", seed=21)
    raw = dataset(config, cache)
    out = cache / "whole.zarr"
    videos = [e.video for e in find_episodes(raw)]
    print(f"\n== `felt sync -w 1` as a whole process, 1 x {seconds:g} s 1920x1080 H.264 episode")
    cores = float(usable_cores())
    bare_decode_fps(videos)  # warm the page cache
    rows = []
    for k in range(rounds):
        # Every figure of the bound is measured again in each round, beside the ratio it bounds.
        ms, _ = stage_times(raw)
        start_up = start_up_seconds()
        bare = bare_decode_fps(videos)
        busy = LAST_CORES_BUSY["decode"]
        wall = felt_sync_process(raw, out)
        with ReplayBuffer.open(out) as rb:
            frames = rb.n_steps
        decode_cpu = busy / bare * 1000  # ms of CPU per decoded frame
        # The bound: the CPU a synced frame needs (its decode, as the bare decode spends it, plus the
        # per-frame work, store write included) spread over every core this process may use, plus
        # the start-up floor on top.
        fps = frames / wall
        bound = frames / (frames / (cores / ((decode_cpu + ms.work) / 1000)) + start_up)
        rows.append((fps / bare, fps / bound, bound / bare))
        print(
            f"  round {k + 1}: per frame (ms, one thread) crop + resize {ms.crop_resize:.2f}, luma "
            f"{ms.luma:.2f}, detect {ms.detect:.2f}, fill {ms.inpaint:.2f}, JPEG-XL {ms.encode:.2f}, "
            f"write {ms.write:.2f}: work {ms.work:.2f}; start-up {start_up:.2f} s"
        )
        print(
            f"           bare decode {bare:4.0f} fps ({decode_cpu:.2f} ms CPU/frame, {busy:.2f} cores "
            f"busy); felt sync {fps:4.0f} fps ({wall:.2f} s); bound {bound:4.0f} fps over {cores:.0f} cores"
        )
    ratio, of_bound, bound_ratio = (float(np.median([r[i] for r in rows])) for i in range(3))
    spread = ", ".join(f"{r[0]:.2f}" for r in rows)
    print(f"  felt sync / bare decode   {ratio:5.2f}  (median of {rounds} rounds: {spread}; target >= 0.6)")
    print(f"  felt sync / bound         {of_bound:5.2f}  (bound / bare decode {bound_ratio:.2f})")


def long_episode(source: Path, minutes: float, dest: Path) -> Path:
    """A ``minutes``-long 1080p episode: the source video's packets remuxed end to end (no re-encode),
    with a regular 23 Hz tactile.json, a 60 Hz robot.csv and rgb_timestamps.npy over the whole span."""
    folder = dest / "episode_000"
    if (folder / "robot.csv").exists():
        return dest
    folder.mkdir(parents=True, exist_ok=True)
    with av.open(str(source / "rgb.mp4")) as src, av.open(str(folder / "rgb.mp4"), "w") as out:
        video = src.streams.video[0]
        stream = out.add_stream_from_template(video)
        packets = [p for p in src.demux(video) if p.size]
        step = max(p.pts for p in packets) - min(p.pts for p in packets) + (packets[1].pts - packets[0].pts)
        frames_per_copy = len(packets)
        copies = max(1, round(minutes * 60 * 60 / frames_per_copy))
        for k in range(copies):
            for p in packets:
                p.stream = stream
                p.pts += step if k else 0
                p.dts += step if k else 0
                out.mux(p)
    n = copies * frames_per_copy
    t0 = 1.7e9
    np.save(folder / "rgb_timestamps.npy", t0 + 0.315 + np.arange(n) / 60.0)
    rng = np.random.default_rng(0)
    span = n / 60.0
    times = t0 + 0.02 + np.arange(-0.5, span + 0.5, 1 / 23.0)
    pad = {"times": times.tolist(), "values": np.round(rng.random((len(times), 384)), 4).tolist()}
    (folder / "tactile.json").write_text(
        json.dumps({"topic:/tactile_input_left": pad, "topic:/tactile_input_right": pad})
    )
    rt = np.arange(-0.5, span + 0.5, 1 / 60.0)
    table = np.column_stack(
        [t0 + 0.001 + rt, 0.4 + 0.01 * np.sin(rt), np.zeros((len(rt), 5)), np.full(len(rt), 0.05)]
    )
    np.savetxt(
        folder / "robot.csv",
        table,
        fmt="%.17g",
        delimiter=",",
        header="timestamp,x,y,z,rx,ry,rz,gripper_width",
        comments="",
    )
    return dest


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cases", default="480,1080,2704", help="comma-separated subset of 480, 1080, 2704")
    parser.add_argument("--rounds", type=int, default=3, help="decode / sync / decode rounds per case")
    parser.add_argument("--scaling-case", default="1080", help="case for --workers 2 vs 1")
    parser.add_argument(
        "--scaling-seconds",
        type=float,
        default=20.0,
        help="also --workers 2 vs 1 on 2 episodes this long (0: skip)",
    )
    parser.add_argument(
        "--rss-seconds", default="5,20", help="1080p episode lengths for the RSS check ('' = skip)"
    )
    parser.add_argument(
        "--rss-long-minutes", type=float, default=0.0, help="also a remuxed long 1080p episode"
    )
    parser.add_argument(
        "--whole-seconds",
        type=float,
        default=20.0,
        help="`felt sync` as a whole process on a 1080p episode this long (0: skip)",
    )
    parser.add_argument(
        "--whole-rounds", type=int, default=5, help="alternating bare decode / felt sync rounds"
    )
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "felt-sync-bench")
    args = parser.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    out = args.cache / "out.zarr"
    print(f"felt sync bench on {os.cpu_count()} cores; raw data cached in {args.cache}")
    if args.whole_seconds:
        whole_process(args.whole_seconds, args.whole_rounds, args.cache)
    for name in [c for c in args.cases.split(",") if c]:
        config = CASES[name]
        what = f"{config.width}x{config.height} {config.codec}: {config.n_episodes} x {config.duration_s:g} s"
        print(f"\n== {what}")
        raw = dataset(config, args.cache)
        videos = [e.video for e in find_episodes(raw)]
        bare_decode_fps(videos)  # warm the page cache
        # The VM's speed drifts by ±15 % within a minute, so each round brackets one sync with a
        # bare decode before and after, and the figure is the median ratio over the rounds.
        ratios, syncs, decodes, busy = [], [], [], []
        for _ in range(args.rounds):
            before = bare_decode_fps(videos)
            busy_decode = LAST_CORES_BUSY["decode"]
            sync1, frames = timed_sync(raw, out, workers=1)
            after = bare_decode_fps(videos)
            busy_decode = (busy_decode + LAST_CORES_BUSY["decode"]) / 2
            ratios.append(sync1 / ((before + after) / 2))
            syncs.append(sync1)
            decodes.append((before + after) / 2)
            busy.append((busy_decode, LAST_CORES_BUSY["sync1"]))
        k = int(np.argsort(ratios)[len(ratios) // 2])  # the median round
        decode, sync1, (busy_decode, busy1) = decodes[k], syncs[k], busy[k]
        print(f"  decode-only (PyAV, threaded)  {decode:8.0f} fps   ({busy_decode:.2f} cores busy)")
        print(f"  felt sync --workers 1         {sync1:8.0f} fps   ({frames} frames; {busy1:.2f} cores busy)")
        spread = ", ".join(f"{r:.2f}" for r in ratios)
        print(f"  ratio sync / decode           {np.median(ratios):8.2f}   (median of rounds {spread})")
        if name == args.scaling_case:
            sync2, _ = timed_sync(raw, out, workers=2)
            again, _ = timed_sync(raw, out, workers=1)
            one = (sync1 + again) / 2
            scaling = f"{sync2 / one:.2f}x one worker ({one:.0f} fps)"
            print(f"  felt sync --workers 2         {sync2:8.0f} fps   = {scaling}")
            # A second worker can only add what one worker leaves idle: at most cores / busy.
            bound = min(2.0, (os.cpu_count() or 1) / busy1)
            print(f"  scaling bound for --workers 2 {bound:8.2f}x  (cores / cores one worker keeps busy)")
        ms, recall = stage_times(raw)
        stages = ", ".join(f"{k} {v:.2f}" for k, v in asdict(ms).items())
        print(f"  per frame, one thread (ms): {stages}")
        print(f"  ArUco recall on the reduced luma vs full-frame OpenCV default: {recall:.1%}")
    if args.scaling_seconds:
        config = DemoConfig(n_episodes=2, duration_s=args.scaling_seconds, width=1920, height=1080, seed=21)
        raw = dataset(config, args.cache)
        print(f"\n== --workers 2 against 1 on 2 x {args.scaling_seconds:g} s 1080p episodes (alternating)")
        ratios = []
        for _ in range(2):
            one, _ = timed_sync(raw, out, workers=1)
            busy_one = LAST_CORES_BUSY["sync1"]
            two, _ = timed_sync(raw, out, workers=2)
            ratios.append(two / one)
            print(
                f"  --workers 1 {one:5.0f} fps ({busy_one:.2f} cores busy), --workers 2 {two:5.0f} fps "
                f"({LAST_CORES_BUSY['sync2']:.2f} cores busy): {two / one:.2f}x"
            )
        bound = min(2.0, (os.cpu_count() or 1) / busy_one)
        median = float(np.median(ratios))
        verdict = "met" if median >= 0.9 * bound else "NOT met"
        print(
            f"  median {median:.2f}x; bound {bound:.2f}x (cores / cores one worker keeps busy); "
            f"target >= 0.9 x bound = {0.9 * bound:.2f}x: {verdict}"
        )
    if args.rss_long_minutes:
        source = dataset(
            DemoConfig(n_episodes=1, duration_s=20.0, width=1920, height=1080, seed=21), args.cache
        )
        raw = long_episode(
            source / "episode_000", args.rss_long_minutes, args.cache / f"long-{args.rss_long_minutes:g}min"
        )
        rss, wall = peak_rss(raw, out, 1)
        frames = ReplayBuffer.open(out).n_steps
        what = (
            f"{args.rss_long_minutes:g}-minute 1080p episode ({frames} frames, remuxed video, tactile.json)"
        )
        print(f"\n== {what}")
        print(f"  --workers 1: peak RSS {rss:.0f} MiB ({wall:.0f} s, {frames / wall:.0f} fps)")
    lengths = [float(s) for s in args.rss_seconds.split(",") if s]
    if lengths:
        print("\n== peak RSS of `felt sync` (process tree: writer + workers), 1920x1080 H.264, 2 episodes")
        for seconds in lengths:
            config = DemoConfig(n_episodes=2, duration_s=seconds, width=1920, height=1080, seed=21)
            raw = dataset(config, args.cache)
            for workers in (1, 2):
                rss, wall = peak_rss(raw, out, workers)
                print(
                    f"  {seconds:5.0f} s episode, --workers {workers}: peak RSS {rss:6.0f} MiB ({wall:.1f} s)"
                )


if __name__ == "__main__":
    main()
