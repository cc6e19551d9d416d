"""Inputs built once for the whole test run, shared by every pytest-xdist worker.

A session fixture is built once per worker process; under ``pytest -n 2`` an expensive input (a raw
set, a synced store) used by tests on both workers would be built twice. :func:`built_once` builds it
once in the run's common temporary folder, under a file lock, and hands the same folder to every
worker. Without xdist it is an ordinary session folder. Tests only read what it returns (copy
before changing).
"""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest


def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary folder of this test run: the workers' common parent under xdist, else pytest's own."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """The folder ``name`` of this run, filled by ``build(folder)`` by the first worker that asks.

    The others wait on the lock and get the finished folder; a build that raised leaves no ``.built``
    marker, so the next worker builds it again (from an empty folder) and fails the same way.
    """
    folder = run_folder(tmp_path_factory) / f"shared-{name}"
    marker = folder.with_name(folder.name + ".built")
    with open(folder.with_name(folder.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not marker.exists():
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir()
            build(folder)
            marker.touch()
    return folder
