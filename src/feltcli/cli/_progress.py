"""The one progress-bar layout of the `felt` commands: what, bar, done/total, extras, time, ETA.

Every line fits the terminal (80 columns is the default of many terminals and of every CI log):
when it would not, the bar shrinks to :data:`MIN_BAR_WIDTH`, then the columns marked droppable
go (the least needed first, elapsed time last), so the ETA and the counts are never cut.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

MIN_BAR_WIDTH = 10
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


def felt_progress(
    console: Console,
    *extra: ProgressColumn,
    quiet: bool = False,
    elapsed: bool = True,
    bar_width: int | None = 40,
    transient: bool = True,
    droppable: Sequence[ProgressColumn] = (),
) -> Progress:
    """A rich ``Progress`` with the task's description, a bar, N/M, ``extra`` columns, time and ETA.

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
    return FittedProgress(
        *columns, droppable=dropped_first, console=console, disable=quiet, transient=transient
    )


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
