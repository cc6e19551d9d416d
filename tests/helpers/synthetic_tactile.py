"""A small, learnable image → tactile mapping written as real replay buffers (test helper).

Each frame shows a coloured disc on a textured background. The disc's horizontal half decides
which finger pad is in contact (left half → left pad) and its vertical position sets where
along the pad (the 32-cell axis) the contact blob lies; its size sets the pressure. Frames
without a disc have no contact. This is what the generator has to learn, from pixels alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from feltcli.base.defaults import TACTILE_SHAPE
from helpers.tactile_stores import write_episodes

FRAME = 224


def synthetic_episode(n: int, rng: np.random.Generator, frame: int = FRAME) -> dict[str, np.ndarray]:
    yy, xx = np.mgrid[0:frame, 0:frame].astype(np.float32)
    background = rng.integers(20, 70, size=(frame, frame, 3)).astype(np.uint8)
    images = np.repeat(background[None], n, axis=0)
    tactile = np.zeros((n, *TACTILE_SHAPE), np.float32)
    rows, cols = np.mgrid[0 : TACTILE_SHAPE[0], 0 : TACTILE_SHAPE[1] // 2].astype(np.float32)
    for i in range(n):
        if rng.random() < 0.25:
            continue  # no object: no contact
        cx = rng.uniform(0.15, 0.85) * frame
        cy = rng.uniform(0.15, 0.85) * frame
        radius = rng.uniform(0.08, 0.14) * frame
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 < radius**2
        images[i][disc] = (230, 60, 40)
        col = (cy / frame - 0.15) / 0.7 * 31
        amplitude = 0.3 + 0.6 * (radius / frame - 0.08) / 0.06
        blob = amplitude * np.exp(-((rows - 5.5) ** 2 / 8.0 + (cols - col) ** 2 / 6.0))
        blob[blob < 0.02] = 0.0
        pad = 0 if cx < frame / 2 else 1
        tactile[i, :, pad * 32 : (pad + 1) * 32] = blob
    return {
        "camera0_rgb": images,
        "camera0_tactile": tactile,
        "timestamp": np.arange(n, dtype=np.float64) / 30.0,
    }


def write_store(
    path: Path, n_episodes: int = 4, frames_per_episode: int = 24, seed: int = 0, frame: int = FRAME
) -> Path:
    """A store of ``n_episodes`` synthetic episodes (``episode_000`` …), generated as they are written."""
    rng = np.random.default_rng(seed)
    episodes = (synthetic_episode(frames_per_episode, rng, frame) for _ in range(n_episodes))
    return write_episodes(path, episodes, [f"episode_{e:03d}" for e in range(n_episodes)])


def micro_config(
    *, augment: bool = False, ablation: str = "none", freeze_encoder: bool = False, **train: object
):
    """A run config small enough for a test: 56 px input (16 tokens), a 32-wide one-layer decoder."""
    from feltcli.model.encoder import EncoderConfig
    from feltcli.model.generator import GeneratorConfig
    from feltcli.model.losses import LossConfig
    from feltcli.train.image_augment import ImageAugmentConfig
    from feltcli.train.loop import RunConfig, TrainConfig

    encoder = EncoderConfig(
        img_size=56, patch_size=14, embed_dim=32, depth=2, num_heads=2, pretrain_grid=4, feature_layers=(0, 1)
    )
    generator = GeneratorConfig(
        token_dim=32,
        d_model=32,
        num_heads=2,
        num_layers=1,
        readout_channels=16,
        conv_blocks=1,
        ablation=ablation,
    )
    settings = dict(
        epochs=2, batch_size=8, lr=3e-3, warmup_epochs=0.5, ema_decay=0.9, val_every_epochs=1,
        precision="fp32",
        freeze_encoder=freeze_encoder, num_workers=0, log_every_steps=2, grad_clip_norm=1.0,
    )  # fmt: skip
    settings.update(train)
    augment_config = ImageAugmentConfig(enabled=augment)
    return RunConfig("micro", TrainConfig(**settings), augment_config, encoder, generator, LossConfig())
