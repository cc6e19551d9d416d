"""Shared pytest configuration: keep torch to one thread so the 2-core CI machine is not oversubscribed;
run the modules holding slow tests first; the bimanual example raw set and its synced store, built once
a run for every folder and xdist worker that reads them (tests/sync, tests/cli)."""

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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Modules holding tests marked ``slow`` run first, the most slow tests first, each module's tests
    kept together and in order (their module fixtures are built once).

    ``make test`` runs ``pytest -n 2 --dist worksteal``: each worker starts on half of this order and
    an idle worker takes the unstarted end of the other's half. With the long tests at the start,
    what is left for the end is short, so the two workers finish close together; in file order the
    torchrun and training tests of tests/train came last and one worker waited on them alone.
    """
    modules: dict[str, list[pytest.Item]] = {}
    for item in items:
        modules.setdefault(item.nodeid.split("::")[0], []).append(item)
    slow = {name: sum(i.get_closest_marker("slow") is not None for i in its) for name, its in modules.items()}
    order = sorted(modules, key=lambda name: -slow[name])  # stable: file order among equals
    items[:] = [item for name in order for item in modules[name]]


@pytest.fixture(scope="session")
def bimanual_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`helpers.sync_examples.BIMANUAL_RAW` written once a run for every xdist worker; tests
    only read it (copy before changing)."""
    from feltcli.raw.demo import generate_raw_dataset
    from helpers.shared_inputs import built_once
    from helpers.sync_examples import BIMANUAL_RAW

    def build(folder: Path) -> None:
        generate_raw_dataset(folder / "raw", BIMANUAL_RAW)

    return built_once(tmp_path_factory, "bimanual_raw", build) / "raw"


@pytest.fixture(scope="session")
def bimanual_store(bimanual_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:data:`helpers.sync_examples.BIMANUAL_RAW` synced once a run with the default settings (read
    only)."""
    from feltcli.sync.dataset import SyncSettings, sync_dataset
    from helpers.shared_inputs import built_once

    def build(folder: Path) -> None:
        report = sync_dataset(bimanual_raw, folder / "bimanual.zarr", SyncSettings(), workers=1)
        assert [e.status for e in report.episodes] == ["kept", "kept"], [e.reason for e in report.episodes]

    return built_once(tmp_path_factory, "bimanual_store", build) / "bimanual.zarr"
