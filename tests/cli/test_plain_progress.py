"""Progress on output that is not a terminal (a log, a pipe, `make demo | cat`): plain lines at a
steady pace, not a live bar that prints nothing until the end (issue 38)."""

from __future__ import annotations

import io
import time

from rich.console import Console

from feltcli.cli._progress import FittedProgress, PlainLineProgress, felt_progress


def log_console() -> Console:
    return Console(file=io.StringIO(), width=80)  # a file: not a terminal


def lines(console: Console) -> list[str]:
    return console.file.getvalue().splitlines()  # type: ignore[attr-defined]


def test_a_terminal_gets_the_live_bar_and_a_log_gets_plain_lines() -> None:
    assert type(felt_progress(Console(file=io.StringIO(), force_terminal=True))) is FittedProgress
    assert type(felt_progress(log_console())) is PlainLineProgress


def test_plain_lines_come_every_five_percent_with_counts_rate_and_eta() -> None:
    console = log_console()
    with felt_progress(console) as progress:
        task = progress.add_task("syncing", total=200)
        for _ in range(200):
            progress.advance(task)
    out = lines(console)
    assert 19 <= len(out) <= 21  # a line per 5 % (10 rows), the last when complete
    assert out[0].startswith("syncing: 10/200 (5 %), ") and "/s" in out[0] and "ETA " in out[0]
    assert out[-1].startswith("syncing: 200/200 (100 %)") and "ETA" not in out[-1]
    assert all(len(line) <= 80 for line in out)


def test_a_task_that_does_not_advance_still_prints_a_line_every_interval() -> None:
    console = log_console()
    progress = felt_progress(console)
    assert isinstance(progress, PlainLineProgress)
    progress._interval_s = 0.2
    with progress:
        progress.add_task("training", total=1_008)
        time.sleep(0.9)
    out = lines(console)
    assert 2 <= len(out) <= 5
    assert all(line.startswith("training: 0/1,008 (0 %), elapsed ") for line in out)


def test_quiet_prints_no_progress_line() -> None:
    console = log_console()
    progress = felt_progress(console, quiet=True)
    progress._interval_s = 0.05  # type: ignore[attr-defined]
    with progress:
        task = progress.add_task("syncing", total=10)
        for _ in range(10):
            progress.advance(task)
        time.sleep(0.2)
    assert lines(console) == []
