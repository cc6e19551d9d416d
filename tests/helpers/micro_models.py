"""Micro random-weight generators and their checkpoints, and small vision-only stores, for the tests
of every stage that runs a model (augment, loaders, readers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from feltcli.model.checkpoint import save_checkpoint
from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import GeneratorConfig, build_model
from feltcli.store.replay_buffer import ReplayBuffer

MICRO_ENCODER = EncoderConfig(
    img_size=56, patch_size=14, embed_dim=32, depth=2, num_heads=2, pretrain_grid=4, feature_layers=(0, 1)
)
MICRO_GENERATOR = GeneratorConfig(
    token_dim=32, d_model=32, num_heads=2, num_layers=1, readout_channels=8, conv_blocks=1
)


def make_checkpoint(path: Path, encoder: EncoderConfig, generator: GeneratorConfig, seed: int = 0) -> Path:
    """A real feltcli generator checkpoint of a random-weight model, written with the train helper's API."""
    torch.manual_seed(seed)
    model = build_model(encoder, generator, freeze_encoder=False)
    with torch.no_grad():  # contact bias 0 instead of logit(0.01): about half the cells in contact
        model.generator.heads.contact.bias.zero_()
    config = {
        "encoder": encoder.to_dict(),
        "generator": generator.to_dict(),
        "train": {"freeze_encoder": False},
    }
    save_checkpoint(path, {"config": config, "model": model.state_dict()})
    return path


def frames(n: int, size: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0, 180, size, dtype=np.float32)[None, :, None, None]
    return (ramp + rng.integers(0, 75, (n, size, size, 3))).clip(0, 255).astype(np.uint8)


def make_store(
    path: Path, lengths: list[int], size: int, *, extra: dict[str, np.ndarray] | None = None
) -> Path:
    with ReplayBuffer.create(path) as rb:
        start = 0
        for i, n in enumerate(lengths):
            episode = {"camera0_rgb": frames(n, size, seed=i), "timestamp": np.arange(n, dtype=np.float64)}
            for key, values in (extra or {}).items():
                episode[key] = values[start : start + n]
            rb.add_episode(episode, name=f"demo_{i}")
            start += n
    return path
