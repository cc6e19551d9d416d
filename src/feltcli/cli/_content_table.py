"""The content report of `felt inspect --content` as a table (80 columns), and ``--threshold``
parsing shared by `felt inspect` and `felt select`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from rich.markup import escape
from rich.table import Table

from feltcli.base.errors import ConfigError

if TYPE_CHECKING:
    from feltcli.eval.content import ContentReport

THRESHOLD_HELP = (
    "Change a content threshold, NAME=VALUE (repeatable), e.g. hot_fraction=0.6 or frozen_s=1; "
    "names and defaults: docs/view.md."
)


def parse_thresholds(pairs: list[str]) -> dict[str, str]:
    """``["frozen_s=1", …]`` → ``{"frozen_s": "1", …}`` (checked and converted by ContentThresholds)."""
    values = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--threshold {pair!r}: expected NAME=VALUE, e.g. frozen_s=1")
        values[name.strip().replace("-", "_")] = value.strip()
    return values


def _pair(values: list[float], digits: int = 2) -> str:
    return " / ".join(f"{v:.{digits}f}" for v in values)


DROPPED_FIRST = ("peak L/R", "mean L/R", "contact L/R")  # what a narrow terminal loses first


def content_table(report: ContentReport, *, max_rows: int = 200) -> Table:
    """One row per episode (flagged ones first when there are more than ``max_rows``), then the store."""
    table = Table(title=f"content of {escape(report.key)}", title_justify="left")
    # names and numbers whole (print_fitted drops DROPPED_FIRST rather than fold them); the flags wrap
    table.add_column("#", justify="right", no_wrap=True)
    table.add_column("episode", no_wrap=True)
    table.add_column("frames", justify="right", no_wrap=True)
    table.add_column("contact L/R", justify="right", no_wrap=True)
    table.add_column("mean L/R", justify="right", no_wrap=True)
    table.add_column("peak L/R", justify="right", no_wrap=True)
    table.add_column("flags", overflow="fold", min_width=5)
    episodes = report.episodes
    if len(episodes) > max_rows:
        episodes = (report.flagged + [e for e in episodes if not e.flags])[:max_rows]
    for e in episodes:
        flags = ", ".join(f"[red]{f}[/red]" for f in e.flags) or "[green]—[/green]"
        table.add_row(
            str(e.index),
            escape(e.name),
            f"{e.frames:,}",
            _pair(e.contact_fraction),
            _pair(e.mean_pressure, 3),
            _pair(e.peak_pressure),
            flags,
        )
    store = report.store_summary()
    store_flags = ", ".join(f"[red]{f}[/red]" for f in report.store_flags) or "—"
    table.add_section()
    table.add_row(
        "",
        "[bold]store[/bold]",
        f"{store['frames']:,}",
        _pair(store["contact_fraction"]),
        _pair(store["mean_pressure"], 3),
        _pair(store["peak_pressure"]),
        store_flags,
    )
    return table


def content_notes(report: ContentReport, *, limit: int = 20) -> list[str]:
    """One line per flag that tripped: which episode, and what was seen."""
    lines = []
    if report.dead_cells:
        cells = ", ".join(f"pad {p} row {r} col {c}" for p, r, c in report.dead_cells[:8])
        more = f" and {len(report.dead_cells) - 8} more" if len(report.dead_cells) > 8 else ""
        lines.append(f"dead-cells: {cells}{more}")
    for e in report.flagged:
        for flag in e.flags:
            lines.append(f"{e.index} {e.name}: {flag}: {e.notes.get(flag, '')}")
    if len(lines) > limit:
        lines = [*lines[:limit], f"… {len(lines) - limit} more (--json lists all)"]
    return [escape(line) for line in lines]


__all__ = ["DROPPED_FIRST", "THRESHOLD_HELP", "content_notes", "content_table", "parse_thresholds"]
