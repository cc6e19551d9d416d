"""Stopping a run: SIGTERM and SIGUSR1 (a scheduler's signals) stop `felt train` as Ctrl-C does,
finish the step, save ``last.pt`` and exit with 128 + the signal; a stop before the first checkpoint
leaves nothing that blocks starting again."""

from __future__ import annotations

import csv
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from feltcli.base.stop_signals import Interrupted, StopRequest, stop_exit_code
from feltcli.cli import main
from feltcli.model.checkpoint import read_checkpoint
from feltcli.train.loop import TrainEvent, train
from helpers import forked_felt
from helpers.synthetic_tactile import micro_config, micro_toml, write_store

torch.set_num_threads(1)

needs_sigusr1 = pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="SIGUSR1 is a POSIX signal")


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_store(
        tmp_path_factory.mktemp("data") / "data.zarr", n_episodes=5, frames_per_episode=16, frame=56
    )


def _state(run: Path) -> dict[str, torch.Tensor]:
    state = read_checkpoint(run / "last.pt")
    tensors = {f"model.{k}": v for k, v in state["model"].items()}
    tensors.update({f"ema.{k}": v for k, v in state["ema"].items()})
    return tensors


def _cli(*args: str) -> int:
    with pytest.raises(SystemExit) as info:
        main(list(args))
    return int(info.value.code)


# ---------------------------------------------------------------------------------- the handler
def test_exit_codes_are_128_plus_the_signal() -> None:
    assert stop_exit_code(signal.SIGINT) == 130 and stop_exit_code(signal.SIGTERM) == 143
    stopped = Interrupted(signal.SIGTERM, resumable=True, step=3)
    assert isinstance(stopped, KeyboardInterrupt) and stopped.exit_code == 143
    assert stopped.signal_name == "SIGTERM"


@needs_sigusr1
def test_sigusr1_exit_code_is_138_on_linux() -> None:
    assert stop_exit_code(signal.SIGUSR1) == 128 + signal.SIGUSR1 == (138 if sys.platform == "linux" else 158)


def test_stop_request_notes_sigterm_and_puts_the_handlers_back() -> None:
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with StopRequest() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested and stop.signum == signal.SIGTERM
        with pytest.raises(Interrupted) as info:
            stop.check(resumable=False)
        assert info.value.exit_code == 143 and not info.value.resumable
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_second_ctrl_c_interrupts_at_once() -> None:
    with StopRequest() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)  # the handler runs between bytecodes: at once, not after this


# ---------------------------------------------------------------------------------- in this process
def test_sigterm_during_the_steps_saves_and_resume_reaches_the_uninterrupted_weights(
    store: Path, tmp_path: Path
) -> None:
    def terminate(event: TrainEvent) -> None:
        if event.kind == "step" and event.step == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    config = micro_config(epochs=1, deterministic=True, log_every_steps=1)  # 8 steps
    train(config, [store], tmp_path / "straight")
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Interrupted) as info:
        train(config, [store], tmp_path / "run", on_event=terminate)
    assert (info.value.signum, info.value.resumable, info.value.step) == (signal.SIGTERM, True, 3)
    assert read_checkpoint(tmp_path / "run" / "last.pt")["step"] == 3
    assert signal.getsignal(signal.SIGTERM) is before
    assert train(None, [store], tmp_path / "run", resume=True).steps == 8
    a, b = _state(tmp_path / "straight"), _state(tmp_path / "run")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _terminate_on_first(kind: str) -> tuple[list[TrainEvent], Callable[[TrainEvent], None]]:
    """The events seen, and a callback that sends this process SIGTERM at the first one of ``kind``."""
    seen: list[TrainEvent] = []

    def on_event(event: TrainEvent) -> None:
        seen.append(event)
        if event.kind == kind and sum(e.kind == kind for e in seen) == 1:
            os.kill(os.getpid(), signal.SIGTERM)

    return seen, on_event


def test_sigterm_while_frames_go_into_memory_leaves_no_run_folder_and_the_same_call_starts_again(
    store: Path, tmp_path: Path
) -> None:
    config = micro_config(max_steps=2, frame_cache_gib=1.0)
    seen, on_event = _terminate_on_first("cache")
    with pytest.raises(Interrupted) as info:
        train(config, [store], tmp_path / "runs" / "run", on_event=on_event)
    assert not info.value.resumable and info.value.exit_code == 143
    assert not [e for e in seen if e.kind in ("start", "step")]  # stopped in the cache, before any step
    assert not (tmp_path / "runs" / "run").exists()  # the half-made run folder is gone
    assert train(config, [store], tmp_path / "runs" / "run").steps == 2


def test_sigterm_before_the_first_step_of_an_overwrite_puts_the_old_run_back(
    store: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    train(micro_config(max_steps=1), [store], run)
    old = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    seen, on_event = _terminate_on_first("cache")
    with pytest.raises(Interrupted):
        train(micro_config(max_steps=2, frame_cache_gib=1.0), [store], run, overwrite=True, on_event=on_event)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == old
    assert not (tmp_path / "run.replaced").exists()
    assert train(micro_config(max_steps=2), [store], run, resume=True).steps == 2  # the old run goes on


def test_sigterm_while_a_resumed_run_fills_its_cache_keeps_last_pt(store: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(micro_config(max_steps=2, frame_cache_gib=1.0), [store], run)
    saved = (run / "last.pt").read_bytes()
    seen, on_event = _terminate_on_first("cache")
    with pytest.raises(Interrupted) as info:
        train(micro_config(max_steps=4, frame_cache_gib=1.0), [store], run, resume=True, on_event=on_event)
    assert info.value.resumable and (run / "last.pt").read_bytes() == saved
    assert train(micro_config(max_steps=4), [store], run, resume=True).steps == 4


# ---------------------------------------------------------------------------------- `felt train`, a process
def _felt_train(store: Path, run: Path, *args: str) -> forked_felt.ForkedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200"}  # one thread: as this process trains
    command = [
        "felt",
        "train",
        str(store),
        "--out",
        str(run),
        "--preset",
        "tiny",
        *args,
    ]
    return forked_felt.start(command, env=env, text=True)


def _train_rows(run: Path) -> int:
    try:
        with (run / "metrics.csv").open(newline="") as f:
            return sum(r["phase"] == "train" for r in csv.DictReader(f))
    except (OSError, KeyError):
        return 0


def _signal_after_the_first_steps(
    process: forked_felt.ForkedProcess, run: Path, signum: int
) -> tuple[int, str]:
    deadline = time.monotonic() + 90
    while _train_rows(run) == 0 and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    process.send_signal(signum)
    _, err = process.communicate(timeout=90)
    return process.returncode, err


def _resume_command(err: str) -> list[str]:
    line = next(line.strip() for line in err.splitlines() if line.strip().startswith("felt train"))
    return shlex.split(line)


def _toml(path: Path) -> Path:
    """Exact resume on the CPU needs deterministic algorithms; a step logs a row (the test's cue)."""
    path.write_text("[train]\ndeterministic = true\nlog_every_steps = 1\nepochs = 100\n")
    return path


@pytest.mark.slow
def test_felt_train_stopped_by_sigterm_exits_143_and_its_resume_command_finishes_the_run_exactly(
    store: Path, tmp_path: Path
) -> None:
    """Slow: a `felt train` process (forked, helpers/forked_felt) and two runs here, of the tiny
    preset's 128 px model; the signal comes from outside, as a scheduler sends it."""
    run, toml = tmp_path / "run", _toml(tmp_path / "t.toml")
    code, err = _signal_after_the_first_steps(
        _felt_train(store, run, "--config", str(toml)), run, signal.SIGTERM
    )
    assert code == 143, err[-3000:]
    assert "Traceback" not in err and "stopped by SIGTERM" in err and "last.pt saved" in err
    stopped_at = read_checkpoint(run / "last.pt")["step"]
    assert 0 < stopped_at < 400  # after the first steps, long before the end
    command = _resume_command(err)
    assert command == ["felt", "train", str(store), "--out", str(run), "--resume"]
    # the printed command goes on; a few steps past the stop, compared with a run never stopped
    assert _cli(*command[1:], "--max-steps", str(stopped_at + 2), "--quiet") == 0
    assert _cli("train", str(store), "--out", str(tmp_path / "straight"), "--preset", "tiny",
                "--config", str(toml), "--max-steps", str(stopped_at + 2), "--quiet") == 0  # fmt: skip
    a, b = _state(tmp_path / "straight"), _state(run)
    assert read_checkpoint(run / "last.pt")["step"] == stopped_at + 2
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
@needs_sigusr1
def test_felt_train_stopped_by_sigusr1_exits_128_plus_sigusr1_with_last_pt(
    store: Path, tmp_path: Path
) -> None:
    """Slow: a `felt train` process (forked, the tiny preset); the signal comes from outside, as
    `sbatch --signal=USR1@120` sends it."""
    run, toml = tmp_path / "run", _toml(tmp_path / "t.toml")
    code, err = _signal_after_the_first_steps(
        _felt_train(store, run, "--config", str(toml)), run, signal.SIGUSR1
    )
    assert code == 128 + signal.SIGUSR1, err[-3000:]
    assert "stopped by SIGUSR1" in err and "--resume" in err and (run / "last.pt").is_file()


@pytest.mark.slow
def test_felt_train_stopped_before_its_first_step_says_start_again_and_the_same_command_does(
    store: Path, tmp_path: Path
) -> None:
    """Slow: a `felt train` process (forked, the tiny preset) and a run here; the signal comes
    from outside while the run is being set up."""
    run = tmp_path / "run"
    process = _felt_train(store, run, "--max-steps", "1")
    deadline = time.monotonic() + 90
    while not (run / "config.json").exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=90)
    if process.returncode == 0 or "last.pt saved" in err:  # a machine far faster than a test's
        pytest.skip("the run reached its step before the signal came")
    assert process.returncode == 143, err[-3000:]
    assert "Traceback" not in err and "Task was destroyed" not in err
    assert "start again with the same command" in err and not run.exists()
    assert (
        _cli("train", str(store), "--out", str(run), "--preset", "tiny", "--max-steps", "1", "--quiet") == 0
    )


def test_ctrl_c_during_the_steps_of_felt_train_prints_the_resume_command(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"

    def press_ctrl_c() -> None:
        deadline = time.monotonic() + 60
        while _train_rows(run) == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)  # the main thread's handler gets it, as from a terminal

    toml = micro_toml(tmp_path / "m.toml", log_every_steps=1, epochs=100, batch_size=8)  # long enough to stop
    presser = threading.Thread(target=press_ctrl_c)
    presser.start()
    try:
        code = _cli("train", str(store), "--out", str(run), "--config", str(toml))
    finally:
        presser.join()
    err = capsys.readouterr().err
    assert code == 130 and "stopped by SIGINT at step" in err and "Traceback" not in err
    assert _resume_command(err) == ["felt", "train", str(store), "--out", str(run), "--resume"]
    assert read_checkpoint(run / "last.pt")["step"] > 0
