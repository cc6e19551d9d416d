"""`felt merge` and `felt select` into an output another felt process is writing: refused at once,
naming it, with nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.base.write_lock import lock_path
from helpers.cli import run_felt
from helpers.micro_models import make_store
from helpers.write_locks import held_by_another_process


@pytest.fixture
def stores(tmp_path: Path) -> tuple[Path, Path]:
    return make_store(tmp_path / "a.zarr", [5, 4], 16), make_store(tmp_path / "b.zarr", [3], 16)


def test_a_merge_into_an_output_a_sync_is_writing_is_refused(
    stores: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.zarr"
    with held_by_another_process(out, "felt sync") as holder:
        code, _, err = run_felt(["merge", str(stores[0]), str(stores[1]), str(out), "--prefix-names"], capsys)
        assert code == 2
        assert err.strip().startswith(f"error: {out}: is being written by felt sync (pid {holder.pid}, ")
        assert len(err.strip().splitlines()) == 1
        assert not out.exists() and not out.with_name("out.zarr.partial").exists()
    code, _, err = run_felt(["merge", str(stores[0]), str(stores[1]), str(out), "--prefix-names"], capsys)
    assert code == 0, err  # once the writer is gone (killed: its lock file left) the merge runs
    assert not lock_path(out).exists()


def test_a_select_into_an_output_another_select_is_writing_is_refused(
    stores: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "first.zarr"
    with held_by_another_process(out, "felt select") as holder:
        code, _, err = run_felt(["select", str(stores[0]), str(out), "--episodes", "0"], capsys)
        assert code == 2
        assert f"is being written by felt select (pid {holder.pid}, " in err
        assert not out.exists()
