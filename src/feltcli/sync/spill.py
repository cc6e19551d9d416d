"""Blocks of episodes that are ahead of the writer in a multi-worker sync, kept on disk till their turn.

The spill folder sits next to the output (``.<output>.sync-spill-<pid>-…``) so that it is on the same
disk; a folder whose process is gone (a killed run) is removed by the next run into that output.
"""

from __future__ import annotations

import os
import pickle
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from feltcli.base.write_lock import pid_alive


class Spill:
    """Blocks of an episode that is ahead of the writer, appended to a file and replayed in order."""

    def __init__(self, path: Path):
        self.path = path
        self._file = path.open("wb")
        self.blocks = 0

    def append(self, block: dict[str, np.ndarray]) -> None:
        pickle.dump(block, self._file, protocol=pickle.HIGHEST_PROTOCOL)
        self.blocks += 1

    def replay(self) -> Iterator[dict[str, np.ndarray]]:
        self._file.close()
        with self.path.open("rb") as f:
            for _ in range(self.blocks):
                yield pickle.load(f)
        self.path.unlink()

    def discard(self) -> None:
        self._file.close()
        self.path.unlink(missing_ok=True)


def spill_prefix(output: Path) -> str:
    return f".{output.name}.sync-spill-"


def remove_stale_spills(output: Path) -> None:
    """Remove the spill folders of runs into ``output`` whose process is gone."""
    prefix = spill_prefix(output)
    for folder in output.parent.glob(prefix + "*"):
        pid = folder.name[len(prefix) :].split("-")[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def new_spill_folder(output: Path) -> Path:
    """A fresh spill folder for this process's run into ``output`` (stale ones removed first)."""
    remove_stale_spills(output)
    return Path(tempfile.mkdtemp(prefix=f"{spill_prefix(output)}{os.getpid()}-", dir=output.parent))


__all__ = ["Spill", "new_spill_folder", "remove_stale_spills", "spill_prefix"]
