"""The line a command stopped by a signal prints: the reason, what it kept, the command with --resume."""

from __future__ import annotations

import shlex
import signal

import pytest
import typer

from feltcli.base.stop_signals import Interrupted
from feltcli.cli._stopping import polite_stop, resume_command, stopped_message


def test_the_resume_command_is_the_command_as_given_with_resume_in_place_of_overwrite() -> None:
    argv = ["merge", "day 1.zarr", "day2.zarr", "all.zarr", "--overwrite", "--order", "name"]
    command = resume_command({"argv": argv}, "merge")
    assert shlex.split(command) == ["felt", "merge", "day 1.zarr", "day2.zarr", "all.zarr", "--order", "name",
                                    "--resume"]  # fmt: skip
    assert (
        resume_command({"argv": ["sync", "raw", "o.zarr", "--resume"]}, "sync")
        == "felt sync raw o.zarr --resume"
    )
    assert resume_command(None, "sync") == "felt sync ... --resume"


def test_the_message_names_the_signal_and_what_was_kept() -> None:
    stopped = Interrupted(signal.SIGTERM, resumable=True, step=2)
    message = stopped_message(stopped, {"argv": ["sync", "raw", "o.zarr"]}, kept="the store holds 2 episodes",
                              fallback="sync")  # fmt: skip
    assert message == (
        "[bold yellow]stopped[/bold yellow] by SIGTERM after the episode in progress; the store holds 2 "
        "episodes; continue with:\n  felt sync raw o.zarr --resume"
    )


def test_a_stop_exits_with_128_plus_the_signal_after_printing(capsys: pytest.CaptureFixture[str]) -> None:
    with (
        pytest.raises(typer.Exit) as info,
        polite_stop({"argv": ["select", "s.zarr", "o.zarr"]}, kept=lambda n: f"kept {n}", fallback="select"),
    ):
        raise Interrupted(signal.SIGTERM, resumable=True, step=3)
    assert info.value.exit_code == 143
    err = capsys.readouterr().err
    assert "stopped by SIGTERM" in err and "kept 3" in err and "felt select s.zarr o.zarr --resume" in err


def test_under_torchrun_there_is_no_stop_request_and_the_handlers_stay() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with polite_stop(None, kept=str, fallback="sync", enabled=False) as stop:
        assert stop is None and signal.getsignal(signal.SIGTERM) is before


def test_a_stopped_augment_that_overwrote_a_key_prints_a_command_that_is_not_refused() -> None:
    from feltcli.cli.augment import _stopped_message

    stopped = Interrupted(signal.SIGTERM, resumable=True)
    argv = ["augment", "vo.zarr", "--mode", "latent", "--overwrite"]
    message = _stopped_message(stopped, {"argv": argv})
    command = message.rsplit("\n", 1)[1].strip()
    # --resume and --overwrite exclude each other (AugmentConfig refuses both)
    assert shlex.split(command) == ["felt", "augment", "vo.zarr", "--mode", "latent", "--resume"]
