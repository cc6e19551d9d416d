"""The formats ``felt augment`` reads and writes, in the order they are tried: a LeRobot v3.0 dataset
(:mod:`feltcli.augment.lerobot_target`), else a replay buffer (:mod:`feltcli.augment.zarr_target`).

Each implements :class:`~feltcli.augment.protocols.FrameSource` and
:class:`~feltcli.augment.protocols.KeyTarget`; a new format is a third module in :data:`FORMATS`.
"""

from __future__ import annotations

from pathlib import Path

# imported as submodules, not `from feltcli.augment import ...`: the package's __getattr__ (0.1 names)
# would import augment.run first, which imports this module
import feltcli.augment.lerobot_target as lerobot_target
import feltcli.augment.zarr_target as zarr_target
from feltcli.augment.config import AugmentConfig
from feltcli.augment.protocols import FrameSource, KeyTarget
from feltcli.base.errors import InputError
from feltcli.lerobot.input_kind import require_kind

FORMATS = (lerobot_target, zarr_target)
"""Modules with ``recognises(path)`` and ``open_format(path, config)``, tried in order (a replay
buffer is what no other format recognises)."""


def open_format(path: Path, config: AugmentConfig) -> tuple[AugmentConfig, FrameSource, KeyTarget]:
    """The frame source and key target of ``path``, and the config with the format's key names."""
    require_kind(path, ("replay_buffer", "lerobot"), "a replay buffer or a LeRobot dataset")
    for module in FORMATS:
        if module.recognises(path):
            return module.open_format(path, config)
    raise InputError("is neither a replay buffer nor a LeRobot dataset", path=path)  # pragma: no cover


__all__ = ["FORMATS", "open_format"]
