"""Datasets that ``felt train``, ``felt metrics`` and the report read: a replay buffer or a LeRobot dataset.

:func:`open_readable` opens either, read-only; both offer the same reading interface (episodes,
keys, rows, blocks, rows in any order; :class:`~feltcli.lerobot.store.LeRobotStore` for LeRobot).
Importing this module costs nothing: the LeRobot reader (PyAV, pyarrow) loads only for a LeRobot dataset.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, TypeAlias

from feltcli.base.defaults import OUTPUT_SIZE
from feltcli.store.replay_buffer import ReplayBuffer

if TYPE_CHECKING:
    from feltcli.lerobot.store import LeRobotStore

Readable: TypeAlias = "ReplayBuffer | LeRobotStore"


def open_readable(path: str | os.PathLike[str], *, frame_size: int = OUTPUT_SIZE) -> Readable:
    """A replay buffer (opened read-only) or a LeRobot v3.0 dataset (a folder with meta/info.json)."""
    if (Path(path) / "meta" / "info.json").is_file():
        from feltcli.lerobot.layout import LeRobotDir
        from feltcli.lerobot.store import LeRobotStore

        return LeRobotStore(LeRobotDir.open(path), frame_size=frame_size)
    return ReplayBuffer.open(path, "r")


__all__ = ["Readable", "open_readable"]
