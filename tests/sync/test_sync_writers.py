"""Two `felt sync` runs into one output: the second is refused at once naming the first, and the
first's store is the one a lone run writes, every chunk present.

The reported failures came at two points of the first run: before its store existed (it was being
built as ``out.zarr.partial``; the second run started that again and the first died) and while it
was writing episodes (the second's writes left the first's store missing chunks). Each is reached
by watching the first run, not by a wall-clock delay, so the test means the same on any machine;
runs started at the same instant make the third case.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any, NamedTuple

import pytest

from feltcli.base.write_lock import lock_path
from feltcli.cli import main
from feltcli.store.replay_buffer import JOURNAL_FILE
from feltcli.sync.dataset import sync_dataset
from helpers import forked_felt
from helpers.arrays import assert_same_store, read_store

SYNC_ARGS = ["-w", "1", "--block-frames", "8", "-q"]


class Lone(NamedTuple):
    chunk_files: list[str]
    rows: dict[str, Any]


@pytest.fixture(scope="module")
def raw(example_raw: Path) -> Path:
    return example_raw  # tests/sync/conftest.py: the same set test_sync.py syncs


@pytest.fixture(scope="module")
def lone(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Lone:
    """The store one run alone writes: its chunk files and every row (read once)."""
    out = tmp_path_factory.mktemp("lone") / "out.zarr"
    sync_dataset(raw, out, workers=1, block_frames=8)
    return Lone(_chunk_files(out), read_store(out))


def _start_sync(raw: Path, out: Path, *extra: str) -> forked_felt.ForkedProcess:
    return forked_felt.start(
        ["felt", "sync", str(raw), str(out), *SYNC_ARGS, *extra], stdout=subprocess.DEVNULL, text=True
    )


def _wait_for(condition, proc: forked_felt.ForkedProcess, what: str) -> None:
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            if condition():
                return
        except (OSError, ValueError, KeyError):
            pass  # a file being written: look again
        time.sleep(0.002)
    raise AssertionError(f"the first run finished before {what}")


def _second_sync_in_process(raw: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    started = time.monotonic()
    with pytest.raises(SystemExit) as info:
        main(["sync", str(raw), str(out), *SYNC_ARGS, *extra])
    seconds = time.monotonic() - started
    err = capsys.readouterr().err
    assert info.value.code == 2, err
    assert seconds < 5  # refused at once, not after a sync of its own
    return err


def _chunk_files(store: Path) -> list[str]:
    return sorted(str(p.relative_to(store)) for p in (store / "data").rglob("*") if p.is_file())


def _assert_same_store_every_chunk(out: Path, lone: Lone) -> None:
    assert _chunk_files(out) == lone.chunk_files  # every chunk file present
    assert_same_store(out, lone.rows)  # the same episode names and ends, every key's rows equal


def _finish(first: forked_felt.ForkedProcess) -> str:
    _, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    return err


def test_a_sync_started_while_the_first_builds_its_partial_store_is_refused(
    raw: Path, lone: Lone, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.zarr"
    first = _start_sync(raw, out)
    try:
        holds = lambda: json.loads(lock_path(out).read_text())["pid"] == first.pid  # noqa: E731
        _wait_for(holds, first, "it took the lock")
        err = _second_sync_in_process(raw, out, capsys, "--overwrite")  # would remove out.zarr.partial
        assert f"{out}: is being written by felt sync (pid {first.pid}, started " in err
        assert "wait for it or stop it" in err and len(err.strip().splitlines()) == 1
        _finish(first)
    finally:
        first.kill()
    _assert_same_store_every_chunk(out, lone)
    assert not lock_path(out).exists()


def test_a_sync_started_while_the_first_writes_an_episode_is_refused(
    raw: Path, lone: Lone, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.zarr"
    first = _start_sync(raw, out)

    def mid_episode() -> bool:
        journal = json.loads(((out.with_name(out.name + ".partial")) / JOURNAL_FILE).read_text())
        return journal["op"] == "append" and journal["rows_high_water"] > journal["rows_from"]

    try:
        _wait_for(mid_episode, first, "it was writing an episode")
        err = _second_sync_in_process(raw, out, capsys)
        assert f"is being written by felt sync (pid {first.pid}, " in err
        _finish(first)
    finally:
        first.kill()
    _assert_same_store_every_chunk(out, lone)


def test_two_syncs_started_at_once_one_writes_the_other_is_refused_naming_it(
    raw: Path, lone: Lone, tmp_path: Path
) -> None:
    out = tmp_path / "out.zarr"
    runs = [_start_sync(raw, out), _start_sync(raw, out)]
    try:
        errs = [run.communicate(timeout=180)[1] for run in runs]
    finally:
        for run in runs:
            run.kill()
    codes = sorted(run.returncode for run in runs)
    assert codes == [0, 2], errs
    winner = next(run for run in runs if run.returncode == 0)
    refused = errs[[run.returncode for run in runs].index(2)]
    assert f"is being written by felt sync (pid {winner.pid}, " in refused or "already exists" in refused
    _assert_same_store_every_chunk(out, lone)
