"""`felt latency` (cli/latency.py): the printed flags, the --json schema, the exit codes. Here beside
the recordings it shares with the other latency tests, not in tests/cli/."""

from __future__ import annotations

import json
import shlex
import shutil
from pathlib import Path

import pytest

from helpers.cli import run_felt
from helpers.latency_recordings import Recordings, write_static_take


def test_felt_latency_prints_the_sync_flags_and_writes_the_schema(
    recordings: Recordings, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = recordings.raw("above")
    code, out, _ = run_felt(
        ["latency", str(raw), "-q", "-w", "1", "--json", str(tmp_path / "l.json")], capsys
    )
    assert code == 0
    data = json.loads((tmp_path / "l.json").read_text())
    stated = ["reference", "rgb_latency_s", "tactile_latency_s", "configured", "episodes"]
    assert list(data) == ["felt", *stated, "detail"]  # the keys, then ONE extra key
    assert data["felt"]["command"] == "latency" and data["reference"] == "robot"
    for stream in ("rgb_latency_s", "tactile_latency_s"):
        assert list(data[stream]) == ["estimate", "ci95", "episodes_used"]
    assert data["configured"] == {"rgb": 0.315, "tactile": 0.02, "robot": 0.001}
    for episode in data["episodes"]:
        assert list(episode) == [
            "name",
            "status",
            "reason",
            "rgb_latency_s",
            "tactile_latency_s",
            "confidence",
        ]
    rgb, tactile = data["rgb_latency_s"]["estimate"], data["tactile_latency_s"]["estimate"]
    assert f"--rgb-latency {rgb:.3f} --tactile-latency {tactile:.3f}" in out


def test_felt_latency_exits_1_when_no_episode_determines_a_latency(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_static_take(tmp_path / "raw" / "still")
    code, out, _ = run_felt(["latency", str(tmp_path / "raw"), "-q", "-w", "1"], capsys)
    assert code == 1
    assert "undetermined" in out and "no episode determined a latency" in out and "--rgb-latency" not in out


def test_felt_latency_refuses_a_json_path_inside_the_raw_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_static_take(tmp_path / "raw" / "still")
    code, _, err = run_felt(
        ["latency", str(tmp_path / "raw"), "--json", str(tmp_path / "raw" / "l.json")], capsys
    )
    assert code == 2 and "--json path" in err


def test_the_suggested_sync_command_is_shell_quoted(
    recordings: Recordings, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = tmp_path / "my raw"  # issue 38: a path with a space pasted as two words
    shutil.copytree(recordings.raw("above"), raw)
    code, out, _ = run_felt(["latency", str(raw), "-q", "-w", "1"], capsys)
    assert code == 0
    use = next(line for line in out.splitlines() if line.startswith("use: "))
    assert shlex.split(use.removeprefix("use: ").removesuffix("\\")) == ["felt", "sync", str(raw), "OUT.zarr"]
