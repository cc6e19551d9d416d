"""`felt metrics` speed: the non-LPIPS metrics over 100k frames against bounds measured in the same run.

In memory: the figure is the streaming accumulator's time (energy ratio, frame accuracy, pad
asymmetry error, temporal stability, per-episode sums, bootstrap CIs) over one pass reading both
arrays block by block (``block.sum()`` of prediction and GT: the least any metric must do).

Contact events (in memory): the per-block contact states, then runs, one-to-one matching and the
episode bootstrap (what ``evaluate_stores`` adds when the stores have timestamps).

In a store (``--store``, default on): both keys written to real Zarr stores (blosc-zstd, the
replay buffer's low-dim codec) in a temporary folder; the bound is reading and decompressing both
keys with ``ReplayBuffer.iter_blocks`` alone, the figure ``evaluate_stores`` end to end.

LPIPS (``--lpips-frames``): frames/s of the AlexNet LPIPS on random weights (speed does not depend
on the values; random weights are never used for a reported LPIPS), against the two AlexNet trunk
forwards it needs.

    python bench/metrics_bench.py                      # 100k frames, in memory and in a store
    python bench/metrics_bench.py --frames 20000 --no-store --lpips-frames 512
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from feltcli.eval.bootstrap import episode_resample_weights
from feltcli.eval.events import ContactTimeline
from feltcli.eval.frame_metrics import pad_contact
from feltcli.eval.lpips import Lpips, LpipsScorer, tactile_to_lpips_input
from feltcli.eval.metrics import DEFAULT_BLOCK_ROWS, MetricAccumulator, MetricsConfig, evaluate_stores
from feltcli.store.replay_buffer import ReplayBuffer


def synthetic(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sparse GT (5% of cells pressed) and a noisy, nonnegative prediction, (n, 12, 64) float32."""
    rng = np.random.default_rng(seed)
    gt = np.zeros((n, 12, 64), np.float32)
    for lo in range(0, n, 8192):
        block = gt[lo : lo + 8192]
        mask = rng.random(block.shape) < 0.05
        block[mask] = rng.random(int(mask.sum()), dtype=np.float32)
    pred = np.maximum(gt * 0.9 + rng.normal(0.0, 0.02, gt.shape).astype(np.float32), 0.0)
    return pred, gt


def seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def accumulate(pred: np.ndarray, gt: np.ndarray, episode: np.ndarray, sweep: bool) -> None:
    acc = MetricAccumulator(int(episode[-1]) + 1, MetricsConfig(), sweep=sweep)
    for lo in range(0, len(gt), DEFAULT_BLOCK_ROWS):
        hi = lo + DEFAULT_BLOCK_ROWS
        acc.update(pred[lo:hi], gt[lo:hi], episode[lo:hi])
    acc.result()


def score_events(pred: np.ndarray, gt: np.ndarray, episode: np.ndarray, fps: float = 30.0) -> None:
    """Contact states block by block, then events, matching and bootstrap CIs (1000 resamples)."""
    n_eps = int(episode[-1]) + 1
    timeline = ContactTimeline(n_eps)
    for lo in range(0, len(gt), DEFAULT_BLOCK_ROWS):
        hi = lo + DEFAULT_BLOCK_ROWS
        rows = np.arange(lo, min(hi, len(gt)))
        timeline.add(rows, episode[lo:hi], pad_contact(gt[lo:hi]), pad_contact(pred[lo:hi]))
    times = np.arange(len(gt)) / fps
    timeline.result(times, weights=episode_resample_weights(n_eps, 1000, 0))


def read_both(pred: np.ndarray, gt: np.ndarray) -> float:
    total = 0.0
    for lo in range(0, len(gt), DEFAULT_BLOCK_ROWS):
        total += float(pred[lo : lo + DEFAULT_BLOCK_ROWS].sum()) + float(
            gt[lo : lo + DEFAULT_BLOCK_ROWS].sum()
        )
    return total


def write_store(path: Path, data: np.ndarray, episode_len: int) -> None:
    with ReplayBuffer.create(path) as rb:
        for lo in range(0, len(data), episode_len):
            rb.add_episode({"camera0_tactile": data[lo : lo + episode_len]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--episode-len", type=int, default=500)
    parser.add_argument("--no-store", action="store_true", help="skip the in-store benchmark")
    parser.add_argument("--lpips-frames", type=int, default=256, help="0 skips the LPIPS timing")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    pred, gt = synthetic(args.frames)
    episode = np.arange(args.frames) // args.episode_len
    n_eps = int(episode[-1]) + 1
    size_mib = 2 * pred.nbytes / 2**20
    print(f"{args.frames:,} frames of 12x64 float32 ({size_mib:.0f} MiB for both), {n_eps} episodes")

    bound = min(seconds(lambda: read_both(pred, gt)) for _ in range(3))
    metrics_s = min(seconds(lambda: accumulate(pred, gt, episode, sweep=False)) for _ in range(2))
    sweep_s = seconds(lambda: accumulate(pred, gt, episode, sweep=True))
    events_s = seconds(lambda: score_events(pred, gt, episode))
    print(f"in memory: one read of both arrays {bound:.3f} s ({2 * pred.nbytes / bound / 1e9:.1f} GB/s)")
    print(
        f"in memory: metrics {metrics_s:.2f} s = {metrics_s / bound:.1f}x the read bound "
        f"({args.frames / metrics_s:,.0f} frames/s); with the 8x5 sweep {sweep_s:.2f} s"
    )
    print(f"in memory: contact events (runs, matching, 1000 bootstrap resamples) {events_s:.2f} s")

    if not args.no_store:
        with tempfile.TemporaryDirectory(prefix="felt_metrics_bench_") as tmp:
            pred_path, gt_path = Path(tmp) / "pred.zarr", Path(tmp) / "gt.zarr"
            write_s = seconds(
                lambda: (
                    write_store(pred_path, pred, args.episode_len),
                    write_store(gt_path, gt, args.episode_len),
                )
            )
            del pred, gt

            def read_stores() -> None:
                for path in (pred_path, gt_path):
                    with ReplayBuffer.open(path) as rb:
                        chunk = rb.chunk_rows("camera0_tactile")
                        for _ in rb.iter_blocks(
                            "camera0_tactile", chunk * max(1, DEFAULT_BLOCK_ROWS // chunk)
                        ):
                            pass

            store_bound = min(seconds(read_stores) for _ in range(2))
            store_s = min(
                seconds(lambda: evaluate_stores(pred_path, gt_path, config=MetricsConfig())) for _ in range(2)
            )
            on_disk = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file()) / 2**20
            print(f"in store: wrote both stores in {write_s:.1f} s ({on_disk:.0f} MiB on disk, blosc-zstd)")
            print(f"in store: read + decompress both keys {store_bound:.2f} s (the bound)")
            print(
                f"in store: evaluate_stores {store_s:.2f} s = {store_s / store_bound:.2f}x the read bound "
                f"({args.frames / store_s:,.0f} frames/s)"
            )

    if args.lpips_frames:
        torch.manual_seed(0)
        model = Lpips().eval()
        scorer = LpipsScorer(model)
        p, g = synthetic(args.lpips_frames, seed=1)
        scorer.distances(p[:8], g[:8])  # warm-up
        lpips_s = seconds(lambda: scorer.distances(p, g))
        x0, x1 = tactile_to_lpips_input(p), tactile_to_lpips_input(g)
        with torch.inference_mode():
            trunk_s = seconds(lambda: (model.trunk(x0), model.trunk(x1)))
        print(
            f"LPIPS ({torch.get_num_threads()} threads): {args.lpips_frames / lpips_s:,.0f} frames/s, "
            f"{lpips_s / trunk_s:.2f}x the two AlexNet trunk forwards alone; "
            f"100k frames would take {1e5 / (args.lpips_frames / lpips_s) / 60:.1f} min"
        )


if __name__ == "__main__":
    main()
