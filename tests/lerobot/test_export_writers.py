"""`felt export lerobot` into an output another felt process is writing: refused at once, naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers.cli import run_felt
from helpers.micro_models import make_store
from helpers.write_locks import held_by_another_process


def test_an_export_into_an_output_being_written_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = make_store(tmp_path / "s.zarr", [5, 4], 16)
    out = tmp_path / "ds"
    with held_by_another_process(out, "felt export lerobot") as holder:
        code, _, err = run_felt(["export", "lerobot", str(store), str(out)], capsys)
    assert code == 2
    assert f"{out}: is being written by felt export lerobot (pid {holder.pid}, " in err
    assert not out.exists() and not out.with_name("ds.partial").exists()
