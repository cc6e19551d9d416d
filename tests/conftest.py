"""Shared pytest configuration: keep torch to one thread so the 2-core CI machine is not oversubscribed;
the bimanual example raw set and its synced store, built once a session for every folder that reads
them (tests/sync, tests/cli)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

try:  # torch is a runtime dependency, but keep conftest importable without it
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass


@pytest.fixture(scope="session")
def bimanual_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`helpers.sync_examples.BIMANUAL_RAW` written once a session; tests only read it (copy
    before changing)."""
    from feltcli.raw.demo import generate_raw_dataset
    from helpers.sync_examples import BIMANUAL_RAW

    out = tmp_path_factory.mktemp("bimanual_raw") / "raw"
    generate_raw_dataset(out, BIMANUAL_RAW)
    return out


@pytest.fixture(scope="session")
def bimanual_store(bimanual_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`helpers.sync_examples.BIMANUAL_RAW` synced once a session with the default settings
    (read only)."""
    from feltcli.sync.dataset import SyncSettings, sync_dataset

    out = tmp_path_factory.mktemp("bimanual_store") / "bimanual.zarr"
    report = sync_dataset(bimanual_raw, out, SyncSettings(), workers=1)
    assert [e.status for e in report.episodes] == ["kept", "kept"], [e.reason for e in report.episodes]
    return out
