"""Launching `python -m feltcli` under a real torchrun in tests, and finding its worker processes."""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from functools import cache
from pathlib import Path

FORKED = Path(__file__).with_name("torchrun_forked.py")


def torchrun(*args: str, nproc: int = 2, forked: bool = True) -> list[str]:
    """``torchrun --standalone --nproc-per-node N -m feltcli ARGS``. ``forked`` (the default): the
    same torchrun as :mod:`helpers.forked_felt` runs it (``forked_felt.run`` / ``forked_felt.start``:
    forked from a server that imported torch, ``argv[0]`` "torchrun"), each worker forked from it in
    turn (torchrun's own ``--run-path --start-method fork``, :mod:`helpers.torchrun_forked`), which
    saves three interpreters importing torch a launch. ``forked=False``: the command line of a new
    ``python -m torch.distributed.run`` whose workers are new ``python -m feltcli`` interpreters, as a
    user's torchrun starts them (for ``subprocess``: the train refusal and the failed-rank sync are
    launched so, whose messages and exit codes come from new interpreters)."""
    if not forked:
        return [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
                "-m", "feltcli", *args]  # fmt: skip
    return ["torchrun", "--standalone", f"--nproc-per-node={nproc}", "--run-path", "--start-method", "fork",
            str(FORKED), *args]  # fmt: skip


@cache
def _rank_pids() -> str:
    folder = tempfile.mkdtemp(prefix="felt-rank-pids-")
    atexit.register(shutil.rmtree, folder, True)
    return folder


def worker_env() -> dict[str, str]:
    """One torch thread per worker (what torchrun gives), a short collective timeout, and where a
    forked worker leaves its pid (:func:`worker_pid`)."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "FELT_DIST_TIMEOUT_S": "60",
            "FELT_TEST_RANK_PIDS": _rank_pids()}  # fmt: skip


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def worker_pid(launcher: int, rank: int) -> int | None:
    """The pid of the worker of ``rank`` among the children of the torchrun process ``launcher``
    (a forked worker: the one that left its pid, see :mod:`helpers.torchrun_forked`)."""
    left = Path(_rank_pids(), f"{launcher}.{rank}")
    if left.exists() and left.read_text():  # (and from this launcher, not one whose pid it reuses)
        return next((pid for pid in _children(launcher) if pid == int(left.read_text())), None)
    for child in _children(launcher):
        try:
            env = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in env and any(e.startswith(b"TORCHELASTIC_RUN_ID=") for e in env):
            return child
    return None
