"""The names of the replay-buffer layout (groups, files, attributes) and how its keys are chunked.

:class:`~feltcli.store.replay_buffer.ReplayBuffer` describes the layout and is the only code that
writes it; the other store modules take the names from here so each has one definition.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

EPISODE_ENDS = "meta/episode_ends"
STAGING_GROUP = "feltcli_staging"
JOURNAL_FILE = "feltcli_journal.json"
STORE_FORMAT_ATTR = "feltcli_store_format"
STORE_FORMAT = 2
"""1: feltcli 0.1.0 (rows visible before their commit); 2: consistent at every moment."""
KEY_STATE_ATTR = "feltcli_key"
LOW_DIM_CHUNK_BYTES = 1 << 20
DEFAULT_IMAGE_BLOCK_ROWS = 64

ImageCodecName = Literal["jpegxl", "jpegxl-lossy", "blosc-zstd"]


def is_image_array(row_shape: Sequence[int], dtype: np.dtype) -> bool:
    """An (H, W, 3) uint8 row is an image: one frame per chunk, image codec."""
    return len(row_shape) == 3 and row_shape[-1] == 3 and np.dtype(dtype) == np.uint8


def default_chunk_rows(row_shape: Sequence[int], dtype: np.dtype) -> int:
    """One frame per chunk for images; about 1 MiB chunks for everything else."""
    if is_image_array(row_shape, dtype):
        return 1
    row_bytes = max(1, int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    return int(min(65536, max(1, LOW_DIM_CHUNK_BYTES // row_bytes)))


def staged_key_folder(store: str | os.PathLike[str], key: str) -> Path:
    """Where a key being added to the folder store ``store`` lives until it is complete."""
    return Path(store) / STAGING_GROUP / key


__all__ = [
    "DEFAULT_IMAGE_BLOCK_ROWS",
    "EPISODE_ENDS",
    "JOURNAL_FILE",
    "KEY_STATE_ATTR",
    "LOW_DIM_CHUNK_BYTES",
    "STAGING_GROUP",
    "STORE_FORMAT",
    "STORE_FORMAT_ATTR",
    "ImageCodecName",
    "default_chunk_rows",
    "is_image_array",
    "staged_key_folder",
]
