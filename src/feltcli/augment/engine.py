"""Kept for scripts of feltcli 0.2 (goes away in 0.3): the single-rank engine of ``felt augment`` is now
its phases, stated in order by :mod:`feltcli.augment.run`: the checks and the model in
:mod:`feltcli.augment.inputs`, the key opened and its rows planned and committed in
:mod:`feltcli.augment.rows`."""

from __future__ import annotations

import os

from feltcli.augment.config import AugmentConfig
from feltcli.augment.inputs import Inputs, choose_checkpoint, open_target, stored_dtype
from feltcli.augment.rows import OUTPUT_CHUNK_BYTES, Opened, open_key, output_chunk_rows
from feltcli.model.inference import TactileGenerator


def inspect_inputs(
    store: str | os.PathLike[str],
    config: AugmentConfig,
    checkpoint: str | os.PathLike[str] | None,
    runs_dir: str | os.PathLike[str] | None,
    generator: TactileGenerator | None,
) -> Inputs:
    """Phases 1 and 2: :func:`~feltcli.augment.inputs.open_target`, then
    :func:`~feltcli.augment.inputs.choose_checkpoint`."""
    return choose_checkpoint(open_target(store, config), checkpoint, runs_dir, generator)


__all__ = [
    "OUTPUT_CHUNK_BYTES",
    "Inputs",
    "Opened",
    "inspect_inputs",
    "open_key",
    "output_chunk_rows",
    "stored_dtype",
]
