"""Batch-1 latency of the online API (``TactileGenerator.predict``) against the model forward alone.

Paper §"Results" (policy deployment): the generator runs in ~20 ms on an RTX 4090 per frame, fast
enough for 10 Hz closed-loop control; our target on a modern GPU is ≤ 5 ms for the paper preset.
For each setting this prints the median and 90th-percentile latency of

* ``predict(camera frame)``: centre crop + area resize (CPU), upload, normalise, model, download;
* ``predict(synced 224 frame)``: the same without the crop/resize;
* the bound: the model forward alone on an input already preprocessed on the device;

and the bound ÷ ``predict(synced)`` (how much of a call is the model itself).

    python bench/latency_bench.py                                     # tiny, CPU, fp32 + bf16
    python bench/latency_bench.py --preset paper --precision fp32
    python bench/latency_bench.py --preset paper --device cuda --precision bf16 --compile --cuda-graphs

Random weights (speed does not depend on them; nothing is downloaded). The CUDA settings have not
been run on a GPU in this project yet: a GPU user should run the last line and report the figures.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import GeneratorConfig, build_model
from feltcli.model.inference import TactileGenerator

TARGET_MS = 5.0


def interleaved_ms(
    fns: list[Callable[[], object]], iters: int, warmup: int, sync: Callable[[], None]
) -> list[tuple[float, float]]:
    """Median and p90 latency of each function; the calls interleave so that load from other processes
    on a shared machine hits them alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    sync()
    samples: list[list[float]] = [[] for _ in fns]
    for _ in range(iters):
        for fn, out in zip(fns, samples, strict=True):
            start = time.perf_counter()
            fn()
            sync()
            out.append((time.perf_counter() - start) * 1e3)
    return [(statistics.median(v), float(np.percentile(v, 90))) for v in samples]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("tiny", "paper"), default="tiny")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"], choices=("fp32", "bf16", "fp16"))
    parser.add_argument("--compile", action="store_true", help="also time torch.compile'd forwards")
    parser.add_argument("--cuda-graphs", action="store_true", help="also time CUDA-graph replay (GPU)")
    parser.add_argument("--iters", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--camera", default="1080x1920", help="camera frame HxW for the raw-frame latency")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    torch.manual_seed(0)
    if args.preset == "paper":
        model = build_model(EncoderConfig.dinov2_vitb14(), GeneratorConfig.paper())
    else:
        model = build_model(EncoderConfig.tiny(), GeneratorConfig.tiny())
    height, width = (int(v) for v in args.camera.lower().split("x"))
    rng = np.random.default_rng(0)
    camera = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    synced = rng.integers(0, 255, (224, 224, 3), dtype=np.uint8)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    settings: list[tuple[str, dict[str, object]]] = []
    for precision in args.precision:
        settings.append((f"{precision} eager", {"precision": precision}))
        if args.cuda_graphs:
            settings.append((f"{precision} cuda-graphs", {"precision": precision, "cuda_graphs": True}))
        if args.compile:
            settings.append((f"{precision} compile", {"precision": precision, "compile": True}))
            if args.cuda_graphs:
                settings.append(
                    (
                        f"{precision} compile+graphs",
                        {"precision": precision, "compile": True, "cuda_graphs": True},
                    )
                )

    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"CPU, {torch.get_num_threads()} threads"
    )
    print(f"preset {args.preset} on {name}; batch 1; camera frame {height}x{width}; {args.iters} iterations")
    print(
        f"{'setting':<22}{'camera frame':>20}{'synced frame':>20}{'forward (bound)':>20}{'bound/synced':>14}"
    )
    for label, kwargs in settings:
        gen = TactileGenerator(model, device=device, **kwargs)  # type: ignore[arg-type]
        images, _ = gen.prepare(synced)
        warmup = args.warmup + (3 if kwargs.get("compile") or kwargs.get("cuda_graphs") else 0)
        raw, syn, fwd = interleaved_ms(
            [
                lambda gen=gen: gen.predict(camera),
                lambda gen=gen: gen.predict(synced),
                lambda gen=gen, images=images: gen.run(images),
            ],
            args.iters,
            warmup,
            sync,
        )
        cells = [f"{m:8.2f} / {p:8.2f} ms" for m, p in (raw, syn, fwd)]
        print(f"{label:<22}{cells[0]:>24}{cells[1]:>24}{cells[2]:>24}{fwd[0] / syn[0]:>14.3f}")
    print(
        f"(median / p90; target on a modern GPU for the paper preset: <= {TARGET_MS:.0f} ms per synced frame)"
    )


if __name__ == "__main__":
    main()
