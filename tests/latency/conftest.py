"""Fixtures of the latency tests: the example recordings, generated once a run."""

from __future__ import annotations

import pytest

from helpers.latency_recordings import Recordings


@pytest.fixture(scope="session")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Recordings:
    return Recordings(tmp_path_factory)
