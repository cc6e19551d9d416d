"""`felt latency` (cli/latency.py): the printed flags, the --json schema, the exit codes. Here beside
the recordings it shares with the other latency tests, not in tests/cli/."""

from __future__ import annotations

import contextlib
import io
import json
import shlex
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from feltcli.cli import main
from helpers.cli import run_felt
from helpers.latency_recordings import Recordings, write_static_take


@dataclass(frozen=True)
class LatencyRun:
    raw: Path
    code: int
    out: str
    json_path: Path


@pytest.fixture(scope="module")
def above_run(recordings: Recordings, tmp_path_factory: pytest.TempPathFactory) -> LatencyRun:
    """`felt latency RAW -q -w 1 --json l.json` once, on a copy of the "above" recordings in a folder
    whose path has a space (issue 38: a path pasted as two words): the run the printout tests read."""
    root = tmp_path_factory.mktemp("latency_command")
    raw = root / "my raw"
    shutil.copytree(recordings.raw("above"), raw)
    json_path = root / "l.json"
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
        main(["latency", str(raw), "-q", "-w", "1", "--json", str(json_path)])
    return LatencyRun(raw, int(exit_info.value.code or 0), out.getvalue(), json_path)


def test_felt_latency_prints_the_sync_flags_and_writes_the_schema(above_run: LatencyRun) -> None:
    code, out = above_run.code, above_run.out
    assert code == 0
    data = json.loads(above_run.json_path.read_text())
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


def test_the_suggested_sync_command_is_shell_quoted(above_run: LatencyRun) -> None:
    raw, code, out = above_run.raw, above_run.code, above_run.out
    assert " " in str(raw)  # issue 38: a path with a space pasted as two words
    assert code == 0
    use = next(line for line in out.splitlines() if line.startswith("use: "))
    assert shlex.split(use.removeprefix("use: ").removesuffix("\\")) == ["felt", "sync", str(raw), "OUT.zarr"]
