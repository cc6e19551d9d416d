"""Checks the augment tests share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from feltcli.augment.config import AugmentConfig
from feltcli.augment.run import augment_store
from feltcli.store.replay_buffer import ReplayBuffer


def assert_key_equals_an_uninterrupted_run(
    store: Path, checkpoint: Path, key: str = "camera0_tactile"
) -> None:
    """``key`` (finished by a resumed run) equals the rows an uninterrupted run writes as ``ref``
    (batch 2, 8-row chunks, one torch thread)."""
    torch.set_num_threads(1)
    augment_store(store, AugmentConfig(key="ref", batch_size=2, chunk_rows=8), checkpoint=checkpoint)
    rb = ReplayBuffer.open(store)
    assert rb.key_state(key).complete
    np.testing.assert_array_equal(rb.read(key), rb.read("ref"))
