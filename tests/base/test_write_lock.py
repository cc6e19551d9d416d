"""One writer per output: the write lock beside an output, its refusal, its take-over and its removal."""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from feltcli.base import write_lock as write_lock_module
from feltcli.base.errors import FeltError, OutputInUse
from feltcli.base.write_lock import WriteLock, lock_path, write_lock
from helpers.write_locks import held_by_another_process, start_holder


def test_the_lock_is_a_file_beside_the_output_removed_on_a_clean_exit(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with WriteLock(out, "felt sync"):
        assert lock_path(out) == tmp_path / "out.zarr.lock"
        record = json.loads(lock_path(out).read_text())
        assert (record["command"], record["pid"]) == ("felt sync", os.getpid())
        assert record["host"] == socket.gethostname()
        assert not out.exists()  # nothing inside (or at) the output itself
    assert sorted(tmp_path.iterdir()) == []


def test_the_lock_is_removed_when_the_command_fails(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with pytest.raises(RuntimeError), WriteLock(out, "felt sync"):
        raise RuntimeError("boom")
    assert not lock_path(out).exists()


def test_a_second_writer_is_refused_at_once_naming_the_first(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with held_by_another_process(out, "felt sync") as holder:
        with pytest.raises(OutputInUse) as refused:
            WriteLock(out, "felt merge").acquire()
        message = str(refused.value)
        assert message.startswith(f"{out}: is being written by felt sync (pid {holder.pid}, started ")
        assert f"on host {socket.gethostname()})" in message
        assert "wait for it or stop it" in message
        assert isinstance(refused.value, FeltError)  # a user error: one line, exit code 2
        assert json.loads(lock_path(out).read_text())["pid"] == holder.pid  # the holder's record kept


@contextmanager
def _locked_then_named(out: Path, left: dict[str, object] | None, after_s: float | None) -> Iterator[None]:
    """``out``'s lock taken (on a descriptor of its own, as another process would) with the file
    holding ``left`` (None: empty), and this process's record written ``after_s`` later (None: never):
    a holder between its ``flock`` and its record, as a run started a moment before is."""
    path = lock_path(out)
    path.write_text("" if left is None else json.dumps(left) + "\n")
    fd = os.open(path, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    mine = {"command": "felt sync", "pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}

    def name_itself() -> None:
        time.sleep(after_s or 0)
        data = (json.dumps(mine) + "\n").encode()
        os.pwrite(fd, data, 0)
        os.ftruncate(fd, len(data))

    writer = threading.Thread(target=name_itself)
    if after_s is not None:
        writer.start()
    try:
        yield
    finally:
        if after_s is not None:
            writer.join()
        os.close(fd)


def test_a_writer_refused_before_the_holder_wrote_its_record_waits_and_names_it(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with _locked_then_named(out, None, after_s=0.3), pytest.raises(OutputInUse) as refused:
        WriteLock(out, "felt sync").acquire()
    assert f"is being written by felt sync (pid {os.getpid()}, " in str(refused.value)


def test_a_record_left_by_a_process_that_is_gone_is_not_named_as_the_holder(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    gone = subprocess.Popen(["true"])  # noqa: S607
    gone.wait()  # reaped: its pid names no process
    dead_pid = gone.pid
    left = {"command": "felt augment", "pid": dead_pid, "host": socket.gethostname(), "started": 0.0}
    with _locked_then_named(out, left, after_s=0.3), pytest.raises(OutputInUse) as refused:
        WriteLock(out, "felt sync").acquire()
    assert f"is being written by felt sync (pid {os.getpid()}, " in str(refused.value)


def test_a_holder_that_never_names_itself_is_called_another_felt_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(write_lock_module, "HOLDER_RECORD_WAIT_S", 0.05)
    out = tmp_path / "out.zarr"
    with _locked_then_named(out, None, after_s=None), pytest.raises(OutputInUse) as refused:
        WriteLock(out, "felt sync").acquire()
    assert "is being written by another felt process" in str(refused.value)


def test_a_lock_left_by_a_killed_process_is_taken_over_with_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.zarr"
    holder = start_holder(out, "felt augment")
    os.kill(holder.pid, signal.SIGKILL)  # kill -9: no clean-up, the lock file stays
    holder.wait()
    assert lock_path(out).exists()
    with WriteLock(out, "felt sync"):
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        assert f"taking over the write lock left by felt augment (pid {holder.pid}, " in err
        assert "a process that no longer exists" in err
        assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()
    assert not lock_path(out).exists()


def test_the_lock_is_reentrant_in_one_process(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with WriteLock(out, "felt sync"):
        with WriteLock(out, "felt merge"):  # a sharded sync's rank 0 merging into the output it holds
            pass
        assert json.loads(lock_path(out).read_text())["command"] == "felt sync"  # the outer one still holds
        with held_by_another_process(tmp_path / "other.zarr"):
            pass
    assert not lock_path(out).exists()


def test_folders_made_for_the_lock_are_removed_when_nothing_was_written(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "out.zarr"
    with write_lock(out, "felt sync"):
        assert lock_path(out).is_file()
    assert not (tmp_path / "a").exists()
    with write_lock(out, "felt sync"):
        out.mkdir()  # the command wrote its output: its folders stay
    assert out.is_dir() and not lock_path(out).exists()


def test_the_lock_is_free_again_once_its_holder_released_it(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with held_by_another_process(out):
        pass  # the holder is killed: the OS releases its flock
    with WriteLock(out, "felt sync"):
        pass
    with WriteLock(out, "felt sync"):
        pass
    assert not lock_path(out).exists()


def test_two_paths_to_one_output_share_one_lock(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    (tmp_path / "alias").symlink_to(tmp_path / "real")
    with held_by_another_process(tmp_path / "real" / "out.zarr"), pytest.raises(OutputInUse):
        WriteLock(tmp_path / "alias" / "out.zarr", "felt sync").acquire()
