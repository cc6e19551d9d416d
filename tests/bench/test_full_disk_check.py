"""bench/full_disk_check.py parses its options and refuses a folder that is not a tmpfs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "full_disk_check.py"


def check(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(SCRIPT.parents[1] / "src")}
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env)


def test_its_help_lists_the_options() -> None:
    done = check("--help")
    assert done.returncode == 0, done.stderr
    for option in ("--mount", "--room", "--episodes", "--duration", "--keep"):
        assert option in done.stdout


def test_a_mount_that_is_not_a_tmpfs_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    done = check("--mount", str(tmp_path))
    assert done.returncode == 2
    assert (
        done.stderr.strip()
        == f"error: {tmp_path} is not a tmpfs mount point (mount -t tmpfs -o size=300m tmpfs DIR)"
    )
    assert list(tmp_path.iterdir()) == []
