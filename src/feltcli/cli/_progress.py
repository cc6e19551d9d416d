"""The one progress-bar layout of the `felt` commands: what, bar, done/total, extras, time, ETA.

Every line fits the terminal (80 columns is the default of many terminals and of every CI log):
when it would not, the bar shrinks to :data:`MIN_BAR_WIDTH`, then the columns marked droppable
go (the least needed first, elapsed time last), so the ETA and the counts are never cut.

When the output is not a terminal (a log file, a pipe, a batch job), a live bar would print nothing
until the end: the same progress is then written as plain lines, one per task every
:data:`PLAIN_INTERVAL_S` seconds (even when nothing advanced) or every :data:`PLAIN_STEP` of its
total, and when it completes, each with the counts, the rate, the elapsed time and the ETA.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

MIN_BAR_WIDTH = 10
PLAIN_INTERVAL_S = 10.0
"""Longest silence of a task's plain progress lines (output that is not a terminal)."""
PLAIN_STEP = 0.05
"""A plain progress line at least every this fraction of a task's total."""
_MEASURE_FREE_WIDTH = 10_000  # while rich builds the Progress (no console yet): nothing to fit


class FittedProgress(Progress):
    """A ``Progress`` whose task lines fit the console: a narrower bar, then fewer columns."""

    def __init__(self, *columns: ProgressColumn, droppable: Sequence[ProgressColumn] = (), **kwargs: object):
        self._all_columns = tuple(columns)
        self._droppable = tuple(droppable)
        self._bars = [c for c in columns if isinstance(c, BarColumn)]
        self._bar_widths = [c.bar_width for c in self._bars]
        super().__init__(*columns, **kwargs)  # type: ignore[arg-type]

    def make_tasks_table(self, tasks: Sequence[Task]) -> Table:
        from feltcli.cli._tables import natural_width

        width = self.live.console.width if hasattr(self, "live") else _MEASURE_FREE_WIDTH
        shown = list(self._all_columns)
        for dropping in (None, *self._droppable):
            if dropping is not None:
                shown.remove(dropping)
            for bar, full in zip(self._bars, self._bar_widths, strict=True):
                bar.bar_width = full
            self.columns = tuple(shown)
            table = super().make_tasks_table(tasks)
            excess = natural_width(table) - width
            if excess <= 0:
                return table
            for bar, full in zip(self._bars, self._bar_widths, strict=True):
                bar.bar_width = max(MIN_BAR_WIDTH, (full or 40) - excess)
            table = super().make_tasks_table(tasks)
            if natural_width(table) <= width:
                return table
        return table


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def plain_line(task: Task) -> str:
    """One task's progress as a plain line: counts, share, rate, elapsed time and ETA."""
    parts = [f"{task.description}: {task.completed:,.0f}"]
    if task.total is not None:
        parts[0] += f"/{task.total:,.0f} ({task.percentage:.0f} %)"
    speed = task.finished_speed or task.speed
    if speed is not None:
        parts.append(f"{speed:,.1f}/s")
    parts.append(f"elapsed {_clock(task.elapsed)}")
    if not task.finished:
        parts.append(f"ETA {_clock(task.time_remaining)}")
    return ", ".join(parts)


class PlainLineProgress(FittedProgress):
    """Progress for output that is not a terminal: plain lines at a steady pace instead of a bar.

    The live display stays off (it would show nothing until the end); a line per task is printed
    when the task has not had one for ``interval_s`` seconds (a ticker thread: a step that takes
    long still shows the run is alive), when it crossed another ``step`` of its total, and once
    when it completes.
    """

    def __init__(
        self,
        *columns: ProgressColumn,
        interval_s: float = PLAIN_INTERVAL_S,
        step: float = PLAIN_STEP,
        **kwargs: object,
    ):
        super().__init__(*columns, **kwargs)  # type: ignore[arg-type]
        self._plain_console: Console = kwargs["console"]  # type: ignore[assignment]
        self._quiet = bool(kwargs.get("disable"))
        self.disable = True  # the live bar; the lines are this class's
        self._interval_s = interval_s
        self._step = step
        self._shown: dict[TaskID, tuple[float, float, bool]] = {}  # last line: time, fraction, final
        self._stopping = threading.Event()
        self._ticker: threading.Thread | None = None

    def start(self) -> None:
        super().start()
        if not self._quiet and self._ticker is None:
            self._stopping.clear()
            self._ticker = threading.Thread(target=self._tick, name="felt-progress-lines", daemon=True)
            self._ticker.start()

    def stop(self) -> None:
        self._stopping.set()
        if self._ticker is not None:
            self._ticker.join()
            self._ticker = None
        super().stop()

    def add_task(self, *args: object, **kwargs: object) -> TaskID:
        task_id = super().add_task(*args, **kwargs)  # type: ignore[arg-type]
        self._shown[task_id] = (time.monotonic(), 0.0, False)
        return task_id

    def update(self, task_id: TaskID, **kwargs: object) -> None:
        super().update(task_id, **kwargs)  # type: ignore[arg-type]
        self._report(task_id, by_time=False)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._report(task_id, by_time=False)

    def _tick(self) -> None:
        while not self._stopping.wait(min(1.0, self._interval_s / 4)):
            for task_id in list(self._shown):
                self._report(task_id, by_time=True)

    def _report(self, task_id: TaskID, *, by_time: bool) -> None:
        if self._quiet:
            return
        with self._lock:
            task = self._tasks.get(task_id)
            if task is None or task_id not in self._shown or not task.visible:
                return
            last_time, last_fraction, final = self._shown[task_id]
            if final:
                return
            now = time.monotonic()
            fraction = task.completed / task.total if task.total else 0.0
            due = (
                task.finished
                or (by_time and now - last_time >= self._interval_s)
                or (not by_time and fraction >= last_fraction + self._step)
            )
            if not due:
                return
            self._shown[task_id] = (now, fraction, task.finished)
            line = plain_line(task)
        self._plain_console.print(line, markup=False, highlight=False, soft_wrap=True)


def felt_progress(
    console: Console,
    *extra: ProgressColumn,
    quiet: bool = False,
    elapsed: bool = True,
    bar_width: int | None = 40,
    transient: bool = True,
    droppable: Sequence[ProgressColumn] = (),
) -> Progress:
    """A rich ``Progress`` with the task's description, a bar, N/M, ``extra`` columns, time and ETA;
    on a console that is not a terminal, a :class:`PlainLineProgress` (plain lines at a steady pace).

    ``transient``: the bars vanish when done, so the summary table (or an error's one line) follows
    directly, not under a finished bar. ``droppable``: ``extra`` columns that go first, in this
    order, when a line would not fit the terminal (then the elapsed time).
    """
    columns: list[ProgressColumn] = [
        TextColumn("[bold]{task.description}"),
        BarColumn(bar_width),
        MofNCompleteColumn(),
    ]
    columns += extra
    dropped_first = list(droppable)
    if elapsed:
        columns.append(TimeElapsedColumn())
        dropped_first.append(columns[-1])
    columns.append(TimeRemainingColumn())
    kind = FittedProgress if console.is_terminal else PlainLineProgress
    return kind(*columns, droppable=dropped_first, console=console, disable=quiet, transient=transient)


class FramesPerSecondColumn(ProgressColumn):
    """Frames (rows) per second of a task; rich's own speed columns count bytes.

    ``only_marked``: show the rate only on tasks added with ``rate=True`` (e.g. frames, not episodes).
    """

    def __init__(self, *, only_marked: bool = False) -> None:
        super().__init__()
        self.only_marked = only_marked

    def render(self, task: Task) -> Text:
        if self.only_marked and not task.fields.get("rate"):
            return Text("")
        speed = task.finished_speed or task.speed
        return Text("-- frames/s" if speed is None else f"{speed:,.1f} frames/s", style="cyan")
