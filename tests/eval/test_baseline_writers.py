"""`felt baseline` on a store another felt process is writing: refused at once, naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.store.replay_buffer import ReplayBuffer
from helpers.cli import run_felt
from helpers.micro_models import make_store
from helpers.write_locks import held_by_another_process


def test_a_baseline_into_a_store_being_written_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = make_store(tmp_path / "s.zarr", [5, 4], 16)
    with held_by_another_process(store, "felt augment") as holder:
        code, _, err = run_felt(["baseline", "zeros", str(store)], capsys)
    assert code == 2
    assert f"{store}: is being written by felt augment (pid {holder.pid}, " in err
    assert "pred_zeros" not in " ".join(ReplayBuffer.open(store).keys())
    code, _, err = run_felt(["baseline", "zeros", str(store)], capsys)
    assert code == 0, err
    assert len(ReplayBuffer.open(store).keys()) == 3  # the prediction key, once the writer is gone
