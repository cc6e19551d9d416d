"""The `felt` CLI skeleton: help, version, error reporting."""

from __future__ import annotations

import subprocess
import sys

import pytest

from feltcli import __version__
from feltcli.cli import main


def run_felt(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    out, err = capsys.readouterr()
    return int(exit_info.value.code or 0), out, err


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_felt(["--help"], capsys)
    assert code == 0
    for command in ("sync", "train", "augment", "metrics", "baseline"):
        assert command in out


def test_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_felt(["--version"], capsys)
    assert code == 0 and out.strip() == f"felt {__version__}"


def test_python_dash_m_feltcli_is_the_same_cli() -> None:
    out = subprocess.run([sys.executable, "-m", "feltcli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"felt {__version__}"


def test_user_errors_are_one_red_line_and_exit_code_2(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_felt(["metrics", str(tmp_path / "nope.zarr"), str(tmp_path / "nope2.zarr")], capsys)
    assert code == 2
    assert "error:" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
