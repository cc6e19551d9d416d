"""Another felt process holding an output's write lock, as a second writer meets it."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_HOLDER = """
import sys, time
from feltcli.base.write_lock import WriteLock
WriteLock(sys.argv[1], sys.argv[2]).acquire()
print("held", flush=True)
time.sleep(600)
"""


def start_holder(output: Path, command: str = "felt sync") -> subprocess.Popen[str]:
    """A process that takes ``output``'s write lock as ``command`` and keeps it until killed."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(output), command], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


@contextmanager
def held_by_another_process(output: Path, command: str = "felt sync") -> Iterator[subprocess.Popen[str]]:
    """``output``'s write lock held by another live process for the block (then it is killed)."""
    proc = start_holder(output, command)
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()
