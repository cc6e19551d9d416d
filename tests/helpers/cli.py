"""The `felt` command run in the test's process, as a user would run it from a shell."""

from __future__ import annotations

import pytest

from feltcli.cli import main


def run_felt(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run ``felt ARGS`` through the real Typer app; return its exit code, stdout and stderr."""
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    out, err = capsys.readouterr()
    return int(exit_info.value.code or 0), out, err
