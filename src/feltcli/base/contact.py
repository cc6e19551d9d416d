"""The paper's contact rule on the stored tactile layout, for every stage that asks "is this pad touching?".

Tactile images are ``(N, H, W)``: two pads side by side, the left pad columns ``0 … W/2 − 1``, the right
pad the rest (12 × 64 for two 12 × 32 FlexiTac pads). Supplement, "Frame Accuracy": "a panel is
marked as in contact if at least 12 cells exceed intensity 0.2" (the paper's panel is our pad).
`felt metrics` (frame accuracy, contact events), `felt inspect --content` and the report all count
contact with these functions.
"""

from __future__ import annotations

import numpy as np

from feltcli.base.renamed_names import renamed_getattr

CONTACT_TAU = 0.20
"""A cell is active above this intensity (supplement, "Frame Accuracy")."""
CONTACT_MIN_CELLS = 12
"""A pad is in contact with at least this many active cells (supplement, "Frame Accuracy")."""


def pad_view(tactile: np.ndarray) -> np.ndarray:
    """``(N, H, W)`` → ``(N, H, 2, W/2)``: axis 2 is the pad (0 = left, 1 = right). No copy."""
    n, h, w = tactile.shape
    return tactile.reshape(n, h, 2, w // 2)


def pad_active_cells(tactile: np.ndarray, tau: float = CONTACT_TAU) -> np.ndarray:
    """Number of cells per pad whose value exceeds ``tau`` (strictly), ``(N, 2)``."""
    return np.count_nonzero(pad_view(tactile) > tau, axis=(1, 3))


def pad_contact(
    tactile: np.ndarray, tau: float = CONTACT_TAU, min_cells: int = CONTACT_MIN_CELLS
) -> np.ndarray:
    """Contact state per pad, ``(N, 2)`` bool: at least ``min_cells`` cells exceed ``tau``."""
    return pad_active_cells(tactile, tau) >= min_cells


__getattr__ = renamed_getattr(
    __name__,
    {"panel_view": "pad_view", "panel_active_cells": "pad_active_cells", "panel_contact": "pad_contact"},
)  # the names of feltcli 0.2, deprecated
