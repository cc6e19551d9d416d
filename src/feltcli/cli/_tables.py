"""Tables that read at 80 columns: compact cells, columns that never cut, narrow columns dropped first.

A cell rich has to squeeze is cut with ``…`` or folded over lines (``413 ×`` / ``12 ×`` / ``64``),
both unreadable. So values are written compactly (:func:`compact_shape`), columns whose values must
stay whole (names, dtypes, codecs, numbers) are ``no_wrap``, and when the table is still wider than
the terminal :func:`fit_columns` drops the columns a reader misses least, in the order given; text
that would not fit a column at all (rejection reasons) is printed under the table instead.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from rich.console import Console
from rich.table import Table

_MEASURE_WIDTH = 10_000  # wide enough that a measured table is never squeezed


def report_console(json_path: object = None) -> Console:
    """Where a command prints its tables: stdout, or stderr when ``--json -`` takes stdout."""
    from feltcli.base.outputs import is_stdout

    return Console(highlight=False, stderr=is_stdout(json_path))  # type: ignore[arg-type]


def compact_shape(shape: Iterable[int]) -> str:
    """``(413, 12, 64)`` → ``413×12×64`` (thousands separated: ``43,690×6``)."""
    return "×".join(f"{n:,}" for n in shape) or "()"


def natural_width(table: Table) -> int:
    """The width the table takes when nothing is squeezed."""
    return Console(width=_MEASURE_WIDTH).measure(table).maximum


def fit_columns(table: Table, width: int, droppable: Sequence[str]) -> list[str]:
    """Drop columns named in ``droppable`` (headers, in that order) until ``table`` fits ``width``.

    Returns the headers dropped, so a caller can say so under the table.
    """
    dropped = []
    for header in droppable:
        if natural_width(table) <= width:
            break
        column = next((c for c in table.columns if str(c.header) == header), None)
        if column is not None:
            table.columns.remove(column)
            dropped.append(header)
    return dropped


def print_fitted(console: Console, table: Table, droppable: Sequence[str] = ()) -> list[str]:
    """Print ``table`` at the console's width, dropping ``droppable`` columns as needed."""
    dropped = fit_columns(table, console.width, droppable)
    console.print(table)
    return dropped
