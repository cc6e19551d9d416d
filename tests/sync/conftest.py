"""Fixtures of the sync tests: the example raw set several test modules sync (read only); the
bimanual raw set and store are the whole suite's (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.raw.demo import generate_raw_dataset
from helpers.shared_inputs import built_once
from helpers.sync_examples import EXAMPLE_RAW


@pytest.fixture(scope="session")
def example_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`EXAMPLE_RAW` written once a run for every xdist worker; tests only read it (copy before
    changing)."""

    def build(folder: Path) -> None:
        generate_raw_dataset(folder / "json", EXAMPLE_RAW)

    return built_once(tmp_path_factory, "example_raw", build) / "json"
