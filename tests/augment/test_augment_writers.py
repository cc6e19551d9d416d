"""`felt augment` of a store another felt process is writing (a sync, another augment): refused at
once, naming it, before any checkpoint is loaded or any key started."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.store.replay_buffer import ReplayBuffer
from helpers import forked_felt
from helpers.cli import run_felt
from helpers.micro_models import make_store
from helpers.torchrun_launch import torchrun, worker_env
from helpers.write_locks import held_by_another_process


@pytest.mark.parametrize("holder_command", ["felt sync", "felt augment"])
def test_augment_of_a_store_being_written_is_refused_naming_the_writer(
    holder_command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = make_store(tmp_path / "vision_only.zarr", [5, 4], 16)
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    with held_by_another_process(store, holder_command) as holder:
        code, _, err = run_felt(["augment", str(store), "--checkpoint", str(tmp_path / "none.pt")], capsys)
    assert code == 2
    assert f"{store}: is being written by {holder_command} (pid {holder.pid}, " in err
    assert len(err.strip().splitlines()) == 1  # refused before the (missing) checkpoint was looked at
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before
    assert ReplayBuffer.open(store).keys() == ["camera0_rgb", "timestamp"]


def test_augment_into_a_copy_locks_the_copy_not_the_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = make_store(tmp_path / "vision_only.zarr", [5, 4], 16)
    out = tmp_path / "copy.zarr"
    with held_by_another_process(out, "felt augment") as holder:
        code, _, err = run_felt(
            ["augment", str(store), "--output", str(out), "--checkpoint", str(tmp_path / "none.pt")], capsys
        )
    assert code == 2 and f"{out}: is being written by felt augment (pid {holder.pid}, " in err
    assert not out.exists()


@pytest.mark.slow
def test_a_torchrun_augment_of_a_store_being_written_is_refused_once_by_rank_0(tmp_path: Path) -> None:
    """Slow by nature: a real torchrun launch (forked, helpers/forked_felt, its two workers forked
    from it); the exit codes and messages checked are torchrun's. (`torchrun -m feltcli` with new
    interpreters is launched by the train refusal and the failed-rank sync.)"""
    store = make_store(tmp_path / "vision_only.zarr", [5, 4], 16)
    with held_by_another_process(store, "felt sync") as holder:
        run = forked_felt.run(
            torchrun("augment", str(store), "--checkpoint", str(tmp_path / "none.pt")),
            env=worker_env(), capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    output = run.stdout + run.stderr
    assert run.returncode != 0
    assert output.count(f"is being written by felt sync (pid {holder.pid}, ") == 1, output[-3000:]
    assert "feltcli/" not in output  # no traceback from a worker
    assert "exitcode  : 2" in output
    assert ReplayBuffer.open(store).keys() == ["camera0_rgb", "timestamp"]
