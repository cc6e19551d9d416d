"""The one progress-bar layout of the `felt` commands: what, bar, done/total, extras, time, ETA."""

from __future__ import annotations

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
from rich.text import Text


def felt_progress(
    console: Console,
    *extra: ProgressColumn,
    quiet: bool = False,
    elapsed: bool = True,
    bar_width: int | None = 40,
    transient: bool = True,
) -> Progress:
    """A rich ``Progress`` with the task's description, a bar, N/M, ``extra`` columns, time and ETA.

    ``transient``: the bars vanish when done, so the summary table (or an error's one line) follows
    directly, not under a finished bar.
    """
    columns: list[ProgressColumn] = [
        TextColumn("[bold]{task.description}"),
        BarColumn(bar_width),
        MofNCompleteColumn(),
    ]
    columns += extra
    if elapsed:
        columns.append(TimeElapsedColumn())
    columns.append(TimeRemainingColumn())
    return Progress(*columns, console=console, disable=quiet, transient=transient)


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
