"""Print the demo's closing table from `felt metrics --json` files: one row per predictor.

    python examples/demo_summary.py zeros=demo/metrics_zeros.json nn=demo/metrics_nn.json \
        "FELT tiny=demo/metrics_felt.json" --report demo/report/index.html

Each argument is NAME=PATH; the rows keep the order given. The figures are the files' pooled values
(``overall``); LPIPS shows as "n/a" where `felt metrics` had no weights for it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

COLUMNS = (
    ("mae", "MAE", "lower"),
    ("frame_accuracy", "frame accuracy", "higher"),
    ("energy_ratio", "energy ratio", "1 is right"),
    ("panel_asymmetry_error", "panel asymmetry", "lower"),
    ("lpips", "LPIPS", "lower"),
)


def read_figures(path: Path) -> dict[str, float]:
    """The pooled value of each metric in a `felt metrics --json` file (NaN where it has none)."""
    overall = json.loads(path.read_text())["overall"]
    figures = {}
    for key, _, _ in COLUMNS:
        value = (overall.get(key) or {}).get("value")
        figures[key] = math.nan if value is None else float(value)
    return figures


def summary_table(rows: list[tuple[str, dict[str, float]]], *, title: str) -> Table:
    table = Table(title=title, title_justify="left")
    table.add_column("predictor", style="bold")
    for _, label, better in COLUMNS:
        table.add_column(f"{label}\n[dim]{better}[/dim]", justify="right")
    for name, figures in rows:
        table.add_row(name, *(_fmt(figures[key]) for key, _, _ in COLUMNS))
    return table


def _fmt(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.4f}" if abs(value) < 1 else f"{value:.3f}"


def parse_row(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rows", nargs="+", type=parse_row, help="NAME=metrics.json, one per predictor")
    p.add_argument("--title", default="held-out episodes (another seed)")
    p.add_argument("--report", type=Path, help="the visual report to point at")
    args = p.parse_args(argv)
    console = Console(highlight=False)
    try:
        rows = [(name, read_figures(path)) for name, path in args.rows]
    except (OSError, KeyError, ValueError) as exc:
        console.print(f"[red]error:[/red] cannot read a metrics file: {exc}")
        return 2
    console.print(summary_table(rows, title=args.title))
    if args.report is not None:
        console.print(f"visual report: {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
