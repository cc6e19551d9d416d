"""Every table, progress line and help text reads at 80 columns (and at 200): no cell cut with ``…``,
no line past the terminal's width (issue 27, case 1)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from feltcli.cli import main
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.episode import EpisodeReport
from feltcli.sync.report import SyncReport
from feltcli.train.events import TrainEvent

WIDTHS = (80, 200)
LONG_REASON = (
    "raw/episode_003/tactile.json: a gap of 0.412 s between tactile samples at 3.2 s exceeds "
    "--max-tactile-gap 0.1 (the pad was unplugged?)"
)


def assert_fits(text: str, width: int) -> None:
    assert "…" not in text, text
    too_long = [line for line in text.splitlines() if len(line.rstrip()) > width]
    assert not too_long, "\n".join(too_long)


def run_at(width: int, args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.MonkeyPatch.context() as env:
        env.setenv("COLUMNS", str(width))
        with pytest.raises(SystemExit) as info:
            main(args)
    out, err = capsys.readouterr()
    return int(info.value.code or 0), out + err


def sync_report() -> SyncReport:
    kept = [
        EpisodeReport(
            f"episode_{i:03d}", "kept", frames_total=171, frames_kept=163, max_tactile_gap_ms=25.8,
            tags_inpainted=324, seconds=1.3, clock="timestamps",
        )
        for i in range(3)
    ]  # fmt: skip
    rejected = EpisodeReport("episode_003", "rejected", reason=LONG_REASON, clock="timestamps")
    shared = EpisodeReport(
        "episode_004", "kept", frames_total=12_345, frames_kept=12_000, max_tactile_gap_ms=41.0,
        tags_inpainted=9_999, seconds=80.0, clock="timecode", shared_streams=["tactile", "robot"],
    )  # fmt: skip
    return SyncReport("raw", "out.zarr", {}, 2, [*kept, rejected, shared], 5.0, 4)


@pytest.mark.parametrize("width", WIDTHS)
def test_the_sync_table_fits_and_prints_a_long_reason_under_it(width: int, capsys) -> None:
    from feltcli.cli.sync import _print_report

    with pytest.MonkeyPatch.context() as env:
        env.setenv("COLUMNS", str(width))
        _print_report(sync_report())
    out = capsys.readouterr().out
    assert_fits(out, width)
    assert "episode_003 rejected: raw/episode_003/tactile.json: a gap" in " ".join(out.split())
    assert "12,000/12,345" not in out and "12000/12345" in out  # one line per episode
    assert "synced/s" in out or width == 80  # the processing rate, not a video frame rate
    assert " fps " not in out


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "out.zarr"
    rng = np.random.default_rng(0)
    with ReplayBuffer.create(path) as rb:
        for name, n in (("episode_000", 413), ("episode_001", 52)):
            rb.add_episode(
                {
                    "camera0_rgb": rng.integers(0, 255, (n, 8, 8, 3), dtype=np.uint8),
                    "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
                    "robot0_eef_rot_axis_angle": rng.random((n, 3), dtype=np.float32),
                    "robot0_demo_start_pose": rng.random((n, 6), dtype=np.float32),
                    "timestamp": np.arange(n, dtype=np.float64),
                },
                name=name,
            )
    return path


@pytest.mark.parametrize("width", WIDTHS)
def test_inspect_fits_with_compact_shapes_and_whole_dtypes_and_codecs(
    width: int, store: Path, capsys
) -> None:
    _, out = run_at(width, ["inspect", str(store)], capsys)
    assert_fits(out, width)
    assert "465×12×64" in out and "float32" in out and "blosc" in out and "jpegxl" in out


@pytest.mark.parametrize("width", WIDTHS)
def test_train_progress_line_keeps_its_eta_and_the_validation_table_fits(width: int) -> None:
    import feltcli.cli.train as train_cli

    console = Console(file=io.StringIO(), width=width)
    with pytest.MonkeyPatch.context() as env:
        env.setattr(train_cli, "console", console)
        display = train_cli.TrainDisplay()
        display(TrainEvent("epoch", epoch=0, epochs=40, batches=1_234))
        step = TrainEvent(
            "step", epoch=0, epochs=40, batch=321, batches=1_234, frames_per_s=9.0,
            losses={"total": 0.1234, "contact": 0.4567, "intensity": 0.01234},
        )  # fmt: skip
        display(step)
        display(TrainEvent("validation", epoch=2, step=2_468, metrics={"mae": 0.07, "improved": 1}))
        console.print(display.progress.make_tasks_table(display.progress.tasks))
        console.print(display.table)
        display.live.stop()  # type: ignore[union-attr]
    text = console.file.getvalue()  # type: ignore[attr-defined]
    assert_fits(text, width)
    assert "321/1234" in text and "9 fr/s" in text and ("intensity" in text) == (width == 200)


@pytest.mark.parametrize("width", WIDTHS)
def test_augment_progress_keeps_frames_per_second_on_its_line(width: int) -> None:
    from feltcli.augment.config import AugmentProgress
    from feltcli.cli import augment as augment_cli

    console = Console(file=io.StringIO(), width=width)
    with pytest.MonkeyPatch.context() as env:
        env.setattr(augment_cli, "console", console)
        bars = augment_cli._ProgressBars("tactile → camera0_tactile_latent")
        bars(AugmentProgress(phase="infer", done=50_000, total=100_000, committed=49_152))
        line = bars._bar.make_tasks_table(bars._bar.tasks)
        bars.stop()
    assert_fits(console.file.getvalue(), width)  # type: ignore[attr-defined]  # the log's plain lines too
    bar_console = Console(file=io.StringIO(), width=width)
    bar_console.print(line)
    text = bar_console.file.getvalue()  # type: ignore[attr-defined]
    assert_fits(text, width)
    assert len(text.strip().splitlines()) == 1 and "frames/s" in text


HELP_COMMANDS = (
    [], ["sync"], ["train"], ["augment"], ["metrics"], ["baseline", "nn"], ["inspect"], ["merge"],
    ["export", "lerobot"], ["latency"], ["view"], ["select"],
)  # fmt: skip


@pytest.mark.parametrize("command", HELP_COMMANDS, ids=lambda c: " ".join(["felt", *c]))
def test_help_is_reflowed_and_no_default_is_cut(command: list[str], capsys) -> None:
    code, out = run_at(80, [*command, "--help"], capsys)
    assert code == 0
    assert_fits(out, 80)
    _, wide = run_at(200, [*command, "--help"], capsys)
    description = wide.split("╭")[0]
    lines = [line.strip() for line in description.splitlines() if line.strip()]
    # no hard break left from the source's wrapping: no line stops mid-sentence
    assert not any(line.endswith((";", ",", "=", "/")) for line in lines), lines


def test_reflow_joins_a_paragraphs_lines_and_keeps_list_items_and_the_example() -> None:
    from feltcli.cli._help import reflow

    text = "One paragraph\nwrapped here;\nand here.\n\n- an item\n- another\n\n[bold]Example:[/bold] felt x"
    assert reflow(text) == (
        "One paragraph wrapped here; and here.\n\n- an item\n- another\n\n[bold]Example:[/bold] felt x"
    )


def test_json_dash_is_stdout_for_every_command_that_writes_json(tmp_path: Path, store: Path, capsys) -> None:
    # issue 27, case 4: `--json -` wrote a file named `-`
    import json

    from feltcli.base.outputs import write_json_report

    code, out = run_at(80, ["select", str(store), str(tmp_path / "copy.zarr"), "--json", "-", "-q"], capsys)
    assert code == 0
    with pytest.raises(SystemExit):
        main(["select", str(store), str(tmp_path / "copy2.zarr"), "--json", "-", "-q"])
    stdout, stderr = capsys.readouterr()
    assert json.loads(stdout)["felt"]["command"] == "select" and "felt select" in stderr  # tables: stderr
    write_json_report("-", {"x": 1}, command="metrics")  # what felt metrics --json - now does
    assert json.loads(capsys.readouterr().out) == {
        "felt": {"command": "metrics", "version": __import__("feltcli").__version__},
        "x": 1,
    }
    assert not (Path.cwd() / "-").exists() and not (tmp_path / "-").exists()


@pytest.fixture
def long_names_store(tmp_path: Path) -> Path:
    """GoPro-named episodes and host-clock timestamps (issue 38: names and numbers broken at 80)."""
    path = tmp_path / "gp.zarr"
    rng = np.random.default_rng(1)
    with ReplayBuffer.create(path) as rb:
        for name, n in (("gp0_karma", 30), ("gp1_max_heromode", 26), ("gp2_another_very_long_take_name", 20)):
            pose = rng.random((n, 3), dtype=np.float32)
            pose[0, 0] = np.nan
            rb.add_episode(
                {
                    "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
                    "timestamp": 1574091932.0086668 + np.arange(n) / 29.97,
                    "robot0_eef_rot_axis_angle": -1e-7 * pose,
                },
                name=name,
            )
    return path


@pytest.mark.parametrize("width", WIDTHS)
def test_inspect_content_keeps_names_and_numbers_whole(width: int, long_names_store: Path, capsys) -> None:
    # was: `gp1_max_her` / `o`, `0.993 /` / `1.003`, and `15740919…` in the values table
    _, out = run_at(width, ["inspect", str(long_names_store), "--content"], capsys)
    assert_fits(out, width)
    lines = out.splitlines()
    for name in ("gp0_karma", "gp1_max_heromode", "gp2_another_very_long_take_name"):
        assert any(name in line for line in lines), name
    [stamp] = [line for line in lines if line.startswith("│ timestamp") and "1574" in line]
    assert stamp.count("157409193") == 3  # min, max and mean whole
    assert any("robot0_eef_rot_axis_angle" in line and "e-08" in line for line in lines)
    rows = [line for line in lines if line.startswith("│ ") and "gp" in line]
    assert all(" / " in row for row in rows if "1.00 / " in row)  # the L/R pairs on one line
    assert len([line for line in lines if line.startswith("│   │") and "store" not in line]) == 0
    if width == 200:
        assert "not shown at this width" not in out


@pytest.mark.parametrize("width", WIDTHS)
def test_latency_reasons_go_under_the_table_a_paragraph_each(width: int) -> None:
    # was: the reason column took seven lines an episode at 80 columns
    from feltcli.cli.latency import _reasons, _table
    from feltcli.latency.report import EpisodeLatency, LatencyReport
    from feltcli.latency.search import LagFit

    reason = "the tactile pressure never rises above its noise floor: no contact to time (0.3 % of frames)"
    episodes = [
        EpisodeLatency(f"gp{i}_max_heromode", LagFit.undetermined(reason), LagFit.undetermined(reason))
        for i in range(3)
    ]
    report = LatencyReport.pool({"rgb": 0.0, "tactile": 0.0, "robot": 0.0}, episodes)
    console = Console(width=width, file=io.StringIO(), highlight=False)
    console.print(_table(report))
    table_lines = console.file.getvalue().splitlines()  # type: ignore[attr-defined]
    for line in _reasons(report):
        console.print(line)
    out = console.file.getvalue()  # type: ignore[attr-defined]
    assert_fits(out, width)
    assert len(table_lines) == 4 + 3 + 1  # title, rules and header, a line an episode, the bottom
    flat = " ".join(out.split())
    assert all(f"• gp{i}_max_heromode: {reason}" in flat for i in range(3))
