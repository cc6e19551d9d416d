"""Datasets that ``felt train``, ``felt metrics`` and the report read: a replay buffer or a LeRobot dataset.

:func:`open_readable` opens either, read-only; both offer the same reading interface (episodes,
keys, rows, blocks, rows in any order; :class:`~feltcli.lerobot.store.LeRobotStore` for LeRobot).
Importing this module costs nothing: the LeRobot reader (PyAV, pyarrow) loads only for a LeRobot dataset.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, TypeAlias

from feltcli.base.defaults import OUTPUT_SIZE
from feltcli.store.replay_buffer import ReplayBuffer

if TYPE_CHECKING:
    from feltcli.lerobot.store import LeRobotStore

Readable: TypeAlias = "ReplayBuffer | LeRobotStore"


def open_readable(path: str | os.PathLike[str], *, frame_size: int = OUTPUT_SIZE) -> Readable:
    """A replay buffer (opened read-only) or a LeRobot v3.0 dataset (a folder with meta/info.json).

    Another kind of input (a raw-data folder, a run folder …) is refused with what it is and the
    command that takes it (:func:`~feltcli.lerobot.input_kind.require_kind`)."""
    from feltcli.lerobot.input_kind import require_kind

    if require_kind(path, ("replay_buffer", "lerobot"), "a replay buffer or a LeRobot dataset") == "lerobot":
        from feltcli.lerobot.layout import LeRobotDir
        from feltcli.lerobot.store import LeRobotStore

        return LeRobotStore(LeRobotDir.open(path), frame_size=frame_size)
    return ReplayBuffer.open(path, "r")


__all__ = ["Readable", "open_readable"]
