"""Fixtures of the sync tests: the example raw sets several test modules sync (read only)."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.raw.demo import generate_raw_dataset
from feltcli.sync.dataset import SyncSettings, sync_dataset
from helpers.sync_examples import BIMANUAL_RAW, EXAMPLE_RAW


@pytest.fixture(scope="session")
def example_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`EXAMPLE_RAW` written once a session; tests only read it (copy before changing)."""
    out = tmp_path_factory.mktemp("example_raw") / "json"
    generate_raw_dataset(out, EXAMPLE_RAW)
    return out


@pytest.fixture(scope="session")
def bimanual_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`BIMANUAL_RAW` written once a session; tests only read it (copy before changing)."""
    out = tmp_path_factory.mktemp("bimanual_raw") / "raw"
    generate_raw_dataset(out, BIMANUAL_RAW)
    return out


@pytest.fixture(scope="session")
def bimanual_store(bimanual_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`BIMANUAL_RAW` synced once a session with the default settings (read only)."""
    out = tmp_path_factory.mktemp("bimanual_store") / "bimanual.zarr"
    report = sync_dataset(bimanual_raw, out, SyncSettings(), workers=1)
    assert [e.status for e in report.episodes] == ["kept", "kept"], [e.reason for e in report.episodes]
    return out
