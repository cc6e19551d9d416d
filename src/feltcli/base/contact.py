"""The paper's contact rule on the stored tactile layout, for every stage that asks "is this pad touching?".

Tactile images are ``(N, H, W)``: two pads side by side, the left pad columns ``0 … W/2 − 1``, the right
pad the rest (12 × 64 for two 12 × 32 FlexiTac pads). Supplement, "Frame Accuracy": "a panel is
marked as in contact if at least 12 cells exceed intensity 0.2" (the paper's panel is our pad).
`felt metrics` (frame accuracy, contact events), `felt inspect --content` and the report all count
contact with these functions; `felt inspect --content` and `felt latency` tell per-frame peak-normalised
pads (:func:`peak_normalised`) with one rule.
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


NORMALISED_MIN_FRAMES = 10
"""Per-frame peak normalisation is told from a pad's data only over at least this many contact frames."""
NORMALISED_PEAK_SPREAD = 1e-3
"""Contact frames whose peaks all lie within this share of the highest one were scaled to one peak."""


def peak_normalised(lowest_peak: float, highest_peak: float, contact_frames: int) -> bool:
    """Whether a pad's contact frames were each scaled to one peak value, as Touch-in-the-Wild's
    driver writes them (every contact frame's highest cell is 1.0): at least NORMALISED_MIN_FRAMES
    contact frames whose peaks (lowest and highest given) differ by at most NORMALISED_PEAK_SPREAD of
    the highest. Such data keep where and when a pad touches, not how hard: pressure sums, energy
    ratios and pressure-against-width fits mean nothing on them."""
    if contact_frames < NORMALISED_MIN_FRAMES or not highest_peak > 0:
        return False
    return highest_peak - lowest_peak <= NORMALISED_PEAK_SPREAD * highest_peak


__getattr__ = renamed_getattr(
    __name__,
    {"panel_view": "pad_view", "panel_active_cells": "pad_active_cells", "panel_contact": "pad_contact"},
)  # the names of feltcli 0.2, deprecated
