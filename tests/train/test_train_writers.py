"""`felt train` into a run folder another felt process is writing: refused at once, naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers.cli import run_felt
from helpers.micro_models import make_store
from helpers.write_locks import held_by_another_process


@pytest.mark.parametrize("resume", [False, True])
def test_a_run_folder_being_written_is_refused(
    resume: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = make_store(tmp_path / "s.zarr", [5, 4], 16)
    run = tmp_path / "runs" / "tiny"
    with held_by_another_process(run, "felt train") as holder:
        args = ["train", str(store), "--out", str(run), *(["--resume"] if resume else ["--preset", "tiny"])]
        code, _, err = run_felt(args, capsys)
    assert code == 2
    assert f"{run}: is being written by felt train (pid {holder.pid}, " in err
    assert not run.exists()
