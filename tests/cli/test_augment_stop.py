"""`felt augment` stopped by SIGTERM or SIGUSR1 (a scheduler's signals): it ends after the batch in
progress with 128 + the signal, keeps whole chunks, and prints the command that resumes it."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pytest

from feltcli.cli import main
from feltcli.store.replay_buffer import ReplayBuffer
from helpers import forked_felt
from helpers.augment_checks import assert_key_equals_an_uninterrupted_run
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint, make_store

# 128 rows: the signal goes at 16 rows, so 112 rows (56 batches of 2) are left to stop in; the
# resume and the uninterrupted reference each write them all again, so more rows only cost time.
LENGTHS = [64, 64]


@pytest.fixture(scope="module")
def micro_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


def _signal_after_some_rows(store: Path, checkpoint: Path, signum: int) -> tuple[int, str, int]:
    """``felt augment`` in a process, sent ``signum`` once it has written 16 rows: its exit code,
    stderr, and the rows written when the signal went."""
    args = ["augment", str(store), "--checkpoint", str(checkpoint), "--batch-size", "2", "--chunk-rows", "8"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200"}
    proc = forked_felt.start(["felt", *args], env=env, stdout=subprocess.DEVNULL, text=True)
    signalled_at = -1
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        with ReplayBuffer.open(store) as rb:
            if "camera0_tactile" in rb and rb.key_state("camera0_tactile").rows_done >= 16:
                signalled_at = rb.key_state("camera0_tactile").rows_done
                proc.send_signal(signum)
                break
        time.sleep(0.02)
    _, err = proc.communicate(timeout=60)
    assert signalled_at >= 0, f"augment finished or failed before the signal: {err[-3000:]!r}"
    return proc.returncode, err, signalled_at


@pytest.mark.slow
def test_sigterm_stops_augment_after_a_batch_and_its_resume_command_equals_an_uninterrupted_run(
    tmp_path: Path, micro_checkpoint: Path
) -> None:
    """Slow: a `felt augment` process (forked, helpers/forked_felt); the signal comes from outside, as a
    scheduler sends it."""
    store = make_store(tmp_path / "big.zarr", LENGTHS, 56)
    code, err, signalled_at = _signal_after_some_rows(store, micro_checkpoint, signal.SIGTERM)
    assert code == 143, err[-3000:]
    assert "Traceback" not in err and "Task was destroyed" not in err and "stopped by SIGTERM" in err
    state = ReplayBuffer.open(store).key_state("camera0_tactile")
    assert not state.complete and signalled_at <= state.rows_done < sum(LENGTHS) and state.rows_done % 8 == 0
    command = shlex.split(next(line for line in err.splitlines() if line.strip().startswith("felt augment")))
    assert command[-1] == "--resume" and command[1:3] == ["augment", str(store)]
    with pytest.raises(SystemExit) as exit_info:
        main(command[1:])
    assert exit_info.value.code == 0
    assert_key_equals_an_uninterrupted_run(store, micro_checkpoint)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="SIGUSR1 is a POSIX signal")
def test_sigusr1_stops_augment_with_128_plus_sigusr1(tmp_path: Path, micro_checkpoint: Path) -> None:
    """Slow: a `felt augment` process (forked, helpers/forked_felt); the signal comes from outside, as
    `sbatch --signal=USR1@120` sends it."""
    store = make_store(tmp_path / "big.zarr", LENGTHS, 56)
    code, err, _ = _signal_after_some_rows(store, micro_checkpoint, signal.SIGUSR1)
    assert code == 128 + signal.SIGUSR1 and "stopped by SIGUSR1" in err and "--resume" in err, err[-3000:]
    assert not ReplayBuffer.open(store).key_state("camera0_tactile").complete
