"""Launching `python -m feltcli` under a real torchrun in tests, and finding its worker processes."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def torchrun(*args: str, nproc: int = 2) -> list[str]:
    """The command line of ``torchrun --standalone --nproc-per-node N -m feltcli ARGS``."""
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
            "-m", "feltcli", *args]  # fmt: skip


def worker_env() -> dict[str, str]:
    """One torch thread per worker (what torchrun gives) and a short collective timeout."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "FELT_DIST_TIMEOUT_S": "60"}


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def worker_pid(launcher: int, rank: int) -> int | None:
    """The pid of the worker of ``rank`` among the children of the torchrun process ``launcher``."""
    for child in _children(launcher):
        try:
            env = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in env and any(e.startswith(b"TORCHELASTIC_RUN_ID=") for e in env):
            return child
    return None
