"""`felt train` on a disk that fills: `--resume` is suggested only once a `last.pt` exists.

Before the first `last.pt` there is nothing to resume: the line says to start again with the same
command, what the run wrote is removed (nothing blocks that) and the printed command does start
it. After a `last.pt` the line gives the `--resume` command (without the flags a resumed run takes
from its folder), and that command finishes the run.
"""

from __future__ import annotations

import errno
import os
import shlex
from pathlib import Path
from typing import Any

import pytest
import torch

from feltcli.cli import main
from feltcli.train import loop
from helpers.synthetic_tactile import micro_toml, write_store

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_store(
        tmp_path_factory.mktemp("data") / "data.zarr", n_episodes=4, frames_per_episode=8, frame=56
    )


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        main(args)
    return int(info.value.code or 0), capsys.readouterr().err


def _the_line(err: str) -> str:
    """The one "error:" line (train's tables go to stderr too), with no traceback."""
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[0]


def _printed_command(line: str, before: str) -> list[str]:
    args = shlex.split(line.split(before, 1)[1])
    assert args[0] == "felt"
    return args[1:]


def _full_disk(*args: Any, **kwargs: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_before_the_first_last_pt_says_start_again_and_the_same_command_does(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    toml = micro_toml(tmp_path / "m.toml", epochs=1)
    args = ["train", str(store), "--out", str(run), "--config", str(toml), "-q"]
    with monkeypatch.context() as patched:
        patched.setattr(loop, "save_checkpoint", _full_disk)  # no checkpoint can be written
        code, err = _run(args, capsys)
    line = _the_line(err)
    assert code == 1
    assert line.startswith(f"error: {run}: the disk is full (") and "before the run saved anything" in line
    assert "--resume" not in line and "nothing blocks a new start" in line
    assert _printed_command(line, "start it again with ") == args  # the same command
    assert not run.exists()  # config.json and metrics.csv were removed: nothing blocks the re-run
    code, err = _run(args, capsys)
    assert code == 0, err
    assert (run / "last.pt").is_file() and (run / "summary.json").is_file()


def test_a_full_disk_before_the_first_last_pt_of_an_overwrite_puts_the_old_run_back(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    toml = micro_toml(tmp_path / "m.toml", max_steps=1)
    assert _run(["train", str(store), "--out", str(run), "--config", str(toml), "-q"], capsys)[0] == 0
    old = (run / "last.pt").read_bytes()
    args = ["train", str(store), "--out", str(run), "--config", str(toml), "--overwrite", "-q"]
    with monkeypatch.context() as patched:
        patched.setattr(loop, "save_checkpoint", _full_disk)
        code, err = _run(args, capsys)
    line = _the_line(err)
    assert code == 1 and _printed_command(line, "start it again with ") == args
    assert (run / "last.pt").read_bytes() == old  # the run it was replacing, as it was
    assert not (tmp_path / "run.replaced").exists()


def test_a_full_disk_after_a_last_pt_gives_the_resume_command_which_finishes_the_run(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    toml = micro_toml(tmp_path / "m.toml", epochs=1)
    args = ["train", str(store), "--out", str(run), "--config", str(toml), "-q"]
    write_run_json = loop.write_run_json

    def summary_on_a_full_disk(out_dir: Path, name: str, value: Any) -> None:
        if name == "summary.json":  # the end of the run: last.pt is there
            _full_disk()
        write_run_json(out_dir, name, value)

    with monkeypatch.context() as patched:
        patched.setattr(loop, "write_run_json", summary_on_a_full_disk)
        code, err = _run(args, capsys)
    line = _the_line(err)
    assert code == 1 and (run / "last.pt").is_file()
    assert line.startswith(f"error: {run}: the disk is full (") and "nothing already written is lost" in line
    resume = _printed_command(line, "then run ")
    assert resume == ["train", str(store), "--out", str(run), "--resume"]  # the settings: the run's own
    code, err = _run(resume, capsys)
    assert code == 0, err
    assert (run / "summary.json").is_file()
