"""Encoder throughput against the machine's matmul bound, measured in the same run.

The frozen DINOv2 forward is the heavy step of training, augmenting and the nearest-neighbour
baseline: every frame goes through it. Nearly all of its work is dense matmuls, so the bound is
the GEMM throughput torch reaches on this machine (a large square matmul, same dtype and threads);
the figure is the encoder's achieved FLOP rate as a fraction of it.

    python bench/encoder_bench.py                 # ViT-B/14 at 224, fp32, batch 4
    python bench/encoder_bench.py --bf16 --batch 8
    python bench/encoder_bench.py --preset tiny

Random weights: the speed does not depend on their values and nothing is downloaded.
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from feltcli.model.encoder import DinoV2Encoder, EncoderConfig


def forward_flops(config: EncoderConfig, n_blocks: int) -> float:
    """Multiply-adds x 2 of one image through the patch embedding and ``n_blocks`` blocks."""
    dim, tokens = config.embed_dim, config.num_patches + 1
    patch = config.num_patches * dim * 3 * config.patch_size**2
    hidden = int(dim * config.mlp_ratio)
    linear = tokens * (3 * dim * dim + dim * dim + 2 * dim * hidden)  # qkv, proj, fc1, fc2
    attention = 2 * tokens * tokens * dim  # q k^T and attn v
    return 2.0 * (patch + n_blocks * (linear + attention))


def interleaved_best_seconds(fns: list, repeats: int) -> list[float]:
    """Best time of each function, the runs interleaved so that load from other processes on a shared
    machine hits the encoder and the bound alike."""
    for fn in fns:
        fn()  # warm-up (allocations, kernel selection)
    best = [math.inf] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            start = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("vitb14", "tiny"), default="vitb14")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--bf16", action="store_true", help="run under torch.autocast(bfloat16)")
    parser.add_argument("--gemm-size", type=int, default=2048)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    config = EncoderConfig.tiny() if args.preset == "tiny" else EncoderConfig.dinov2_vitb14()
    encoder = DinoV2Encoder(config).eval().requires_grad_(False)
    images = torch.randn(args.batch, 3, config.img_size, config.img_size)
    dtype = torch.bfloat16 if args.bf16 else torch.float32

    def forward() -> None:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
            encoder(images)

    a = torch.randn(args.gemm_size, args.gemm_size, dtype=dtype)
    b = torch.randn(args.gemm_size, args.gemm_size, dtype=dtype)
    encoder_s, gemm_s = interleaved_best_seconds([forward, lambda: a @ b], args.repeats)
    bound = 2.0 * args.gemm_size**3 / gemm_s
    n_blocks = max(config.feature_layers) + 1  # blocks after the last feature layer are skipped
    achieved = args.batch * forward_flops(config, n_blocks) / encoder_s
    precision = "bf16" if args.bf16 else "fp32"
    print(
        f"encoder {args.preset} {precision} batch {args.batch}, {args.threads} threads: "
        f"{args.batch / encoder_s:.2f} images/s, {achieved / 1e9:.1f} GFLOP/s"
    )
    print(f"bound: {args.gemm_size}^3 {dtype} matmul {bound / 1e9:.1f} GFLOP/s")
    print(f"ratio achieved/bound: {achieved / bound:.2f}")


if __name__ == "__main__":
    main()
