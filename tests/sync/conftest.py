"""Fixtures of the sync tests: the example raw set several test modules sync (read only); the
bimanual raw set and store are the whole suite's (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.raw.demo import generate_raw_dataset
from helpers.sync_examples import EXAMPLE_RAW


@pytest.fixture(scope="session")
def example_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`EXAMPLE_RAW` written once a session; tests only read it (copy before changing)."""
    out = tmp_path_factory.mktemp("example_raw") / "json"
    generate_raw_dataset(out, EXAMPLE_RAW)
    return out
