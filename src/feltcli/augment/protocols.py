"""The two interfaces a format implements for ``felt augment``: a frame source and a key target.

A format (:mod:`feltcli.augment.formats` lists them) is a module with ``recognises(path)`` and
``open_format(path, config)``, which returns a **frame source** (:class:`FrameSource`: rows of uint8
RGB frames) and a **key target** (:class:`KeyTarget`: the :class:`ReplayBuffer` the new key is
built in, and what happens when it is complete). The pipeline knows only these two interfaces.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

from feltcli.augment.config import AugmentConfig, ProgressCallback
from feltcli.store.replay_buffer import KeyWriter, ReplayBuffer


class FrameSource(Protocol):
    """Rows of uint8 RGB frames for the model, in row order of the key being written."""

    path: Path  # the input (messages, the report)
    max_readers: int  # reader threads that help (a video decoder reads forward: one)

    @property
    def n_rows(self) -> int: ...

    @property
    def frame_hw(self) -> tuple[int, int]: ...

    @property
    def synced(self) -> bool:  # frames go to the encoder's preprocessing as they are (no crop/resize)
        ...

    def settings(self) -> dict[str, Any]: ...  # recorded with the key (and checked on --resume)

    def set_frame_size(self, size: int) -> None: ...  # the generator's synced frame size

    def read(self, start: int, stop: int) -> np.ndarray: ...

    def close(self) -> None: ...


class KeyTarget(Protocol):
    """Where the new key goes: the replay buffer it is built in, and what its completion does."""

    path: Path  # where the result is (the report)
    format: str  # its name in the report ("zarr", "lerobot")

    def check(self, config: AugmentConfig) -> None: ...  # refusals before anything is written

    def open(
        self, config: AugmentConfig, progress: ProgressCallback | None
    ) -> tuple[ReplayBuffer | None, int]:
        """The replay buffer holding the key (and the episodes copied into it), or None when the
        output already holds the finished key (its settings: :meth:`recorded`)."""
        ...

    def recorded(self) -> dict[str, Any]: ...

    def finish(self, rb: ReplayBuffer, writer: KeyWriter) -> None: ...  # every row is written

    def close(self, rb: ReplayBuffer | None, key: str) -> dict[str, Any]: ...  # → the key's attributes


__all__ = ["FrameSource", "KeyTarget"]
