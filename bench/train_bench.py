"""Training throughput: does the data loader keep the model fed, and what does --cache-features buy?

Figures (all measured in this run, same model, same process):

1. **Loader efficiency** = steps/s with the real pipeline (JPEG-XL decode in worker processes,
   preprocessing, augmentation) ÷ steps/s on batches already in memory. The in-memory rate is the
   physical bound: the model's own compute. Target ≥ 0.9 for the tiny preset. Also the same ratio
   with the frames decoded once into memory (``frame_cache_gib``, what the tiny preset does when the
   split fits), batches taken in the training process.
2. **Decode bound**: frames/s one core decodes (JPEG-XL, 224×224) vs the frames/s training
   consumes, i.e. how many worker cores the loader needs.
3. **Feature-cache speed-up** = steps/s training the decoder from cached tokens ÷ steps/s from
   images, with a *frozen* encoder (the only case where caching is valid): the tiny preset's
   architecture with its encoder frozen (``--frozen tiny``), or the paper-shaped model (DINOv2-B/14
   with random weights, 768-wide decoder) at a small batch (``--frozen paper``).

    python bench/train_bench.py                      # tiny preset, synthetic 224×224 store
    python bench/train_bench.py --store demo/synced.zarr --steps 30 --workers 1
    python bench/train_bench.py --frozen paper --paper-batch 4
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from feltcli.model.generator import build_model
from feltcli.model.losses import felt_loss
from feltcli.store.replay_buffer import ReplayBuffer, make_compressor
from feltcli.train.data import (
    BatchPlan,
    TactileBatches,
    build_feature_cache,
    decode_frames,
    make_loader,
    split_by_episode,
)
from feltcli.train.loop import parameter_groups, preset_config


def synthetic_store(path: Path, n_episodes: int, frames: int, seed: int = 0) -> Path:
    """Frames that compress like camera images (smooth texture + noise), JPEG-XL lossless as sync writes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:224, 0:224]
    with ReplayBuffer.create(path) as rb:
        for _ in range(n_episodes):
            base = (127 + 60 * np.sin(xx / 9.0)[..., None] * np.cos(yy / 13.0)[..., None]).astype(np.float32)
            images = np.clip(base + rng.normal(0, 6, (frames, 224, 224, 3)), 0, 255).astype(np.uint8)
            tactile = np.clip(rng.normal(0, 0.2, (frames, 12, 64)), 0, 1).astype(np.float32)
            rb.add_episode({"camera0_rgb": images, "camera0_tactile": tactile})
    return path


def make_step(model, optimizer, from_tokens: bool):
    def step(batch: dict[str, torch.Tensor]) -> None:
        out = model.forward_tokens(batch["tokens"]) if from_tokens else model(batch["images"])
        loss = felt_loss(out.contact_logits, out.intensity, batch["tactile"]).total
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return step


def timed_steps(step, batches, n_steps: int, warmup: int = 2) -> float:
    """Steps per second over ``n_steps`` steps after ``warmup`` untimed ones."""
    iterator = iter(batches)
    for _ in range(warmup):
        step(next(iterator))
    start = time.perf_counter()
    for _ in range(n_steps):
        step(next(iterator))
    return n_steps / (time.perf_counter() - start)


def loader_batches(dataset, n_frames: int, batch: int, workers: int, seed: int = 0):
    """Endless real-loader batches, epoch after epoch."""
    for epoch in itertools.count():
        augment = dataset.augment is not None
        plan = BatchPlan(n_frames, batch, shuffle=True, seed=seed, epoch=epoch, augment=augment)
        yield from make_loader(dataset, plan, num_workers=workers, prefetch_batches=2)


def decode_rate(store: Path, n: int = 64) -> float:
    codec = make_compressor("jpegxl")
    with ReplayBuffer.open(store) as rb:
        frames = rb.read("camera0_rgb", 0, min(n, rb.n_steps))
    encoded = [codec.encode(f) for f in frames]
    start = time.perf_counter()
    for blob in encoded:
        codec.decode(blob)
    return len(encoded) / (time.perf_counter() - start)


def loader_efficiency(store: Path, args: argparse.Namespace) -> None:
    config = preset_config("tiny")
    batch = args.batch or config.train.batch_size
    train_frames, _, _ = split_by_episode([store], seed=0)
    torch.manual_seed(0)
    model = build_model(config.encoder, config.generator, freeze_encoder=False)
    model.train()
    optimizer = torch.optim.AdamW(parameter_groups(model, 0.003), lr=1e-4)
    step = make_step(model, optimizer, from_tokens=False)
    dataset = TactileBatches(train_frames, img_size=config.encoder.img_size, augment=config.augment)

    plan = BatchPlan(len(train_frames), batch, shuffle=True, augment=True)
    in_memory = [dataset[r] for r in itertools.islice(plan, 4)]
    bound = timed_steps(step, itertools.cycle(in_memory), args.steps)
    real = timed_steps(step, loader_batches(dataset, len(train_frames), batch, args.workers), args.steps)
    t0 = time.perf_counter()
    decoded = decode_frames(TactileBatches(train_frames, img_size=config.encoder.img_size))
    decode_s = time.perf_counter() - t0
    cached_set = TactileBatches(
        train_frames, img_size=config.encoder.img_size, augment=config.augment, decoded=decoded
    )
    cached = timed_steps(step, loader_batches(cached_set, len(train_frames), batch, 0), args.steps)
    bound_again = timed_steps(step, itertools.cycle(in_memory), args.steps)  # the machine may be shared
    bound = max(bound, bound_again)
    decode = decode_rate(store)
    threads = torch.get_num_threads()
    print(f"tiny preset, batch {batch}, {args.workers} loader worker(s), torch threads {threads}")
    print(f"  in-memory batches (bound)  {bound:7.3f} steps/s = {bound * batch:7.1f} frames/s")
    print(f"  real loader                {real:7.3f} steps/s = {real * batch:7.1f} frames/s")
    print(f"  loader efficiency          {real / bound:7.3f}  (target >= 0.9)")
    print(
        f"  frames decoded into memory {cached:7.3f} steps/s: efficiency {cached / bound:5.3f} "
        f"(the preset's frame_cache_gib; {len(train_frames)} frames decoded once in {decode_s:.1f} s)"
    )
    print(
        f"  JPEG-XL decode, one core   {decode:7.1f} frames/s = "
        f"{decode / (bound * batch):5.1f}x what training consumes"
    )


def cache_speedup(store: Path, args: argparse.Namespace) -> None:
    config = preset_config("paper" if args.frozen == "paper" else "tiny")
    batch = args.paper_batch if args.frozen == "paper" else (args.batch or config.train.batch_size)
    steps = max(3, args.steps // (4 if args.frozen == "paper" else 1))
    train_frames, _, _ = split_by_episode([store], seed=0)
    torch.manual_seed(0)
    model = build_model(config.encoder, config.generator, freeze_encoder=True)
    model.train()
    optimizer = torch.optim.AdamW(parameter_groups(model, 0.003), lr=1e-4)
    no_aug = dataclasses.replace(config.augment, enabled=False)
    images = TactileBatches(train_frames, img_size=config.encoder.img_size, augment=no_aug)
    image_batches = loader_batches(images, len(train_frames), batch, args.workers)
    from_images = timed_steps(make_step(model, optimizer, False), image_batches, steps)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        cache = build_feature_cache(store, Path(tmp) / "cache.zarr", model.encoder, batch_size=32)
        build_s = time.perf_counter() - start
        tokens = TactileBatches(train_frames, img_size=config.encoder.img_size, feature_caches=[cache])
        token_batches = loader_batches(tokens, len(train_frames), batch, args.workers)
        from_cache = timed_steps(make_step(model, optimizer, True), token_batches, steps)
    with ReplayBuffer.open(store) as rb:
        n = rb.n_steps
    name = "paper-shaped (DINOv2-B/14, random weights)" if args.frozen == "paper" else "tiny, encoder frozen"
    print(f"feature cache, {name}, batch {batch}")
    print(f"  from images (real loader)  {from_images:7.3f} steps/s")
    print(f"  from cached tokens         {from_cache:7.3f} steps/s")
    speedup = from_cache / from_images
    print(f"  speed-up                   {speedup:7.2f}x  (cache built once: {n} frames in {build_s:.1f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", type=Path, help="a synced store to read (default: a synthetic one)")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per measurement")
    parser.add_argument("--batch", type=int, default=0, help="batch size (default: the tiny preset's)")
    parser.add_argument("--workers", type=int, default=1, help="loader worker processes")
    parser.add_argument("--threads", type=int, default=0, help="torch threads for training (0: default)")
    parser.add_argument("--frozen", choices=("tiny", "paper", "none"), default="tiny", help="cache model")
    parser.add_argument("--paper-batch", type=int, default=4)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        store = args.store or synthetic_store(Path(tmp) / "bench.zarr", n_episodes=4, frames=128)
        loader_efficiency(store, args)
        if args.frozen != "none":
            cache_speedup(store, args)


if __name__ == "__main__":
    main()
