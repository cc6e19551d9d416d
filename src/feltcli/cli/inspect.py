"""`felt inspect`:
call :func:`feltcli.store.inspection.inspect_and_fix`, print."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from feltcli.base.plurals import counted
from feltcli.cli._content_table import THRESHOLD_HELP


def inspect(
    store: Path = typer.Argument(..., help="Replay buffer (.zarr folder or .zarr.zip).", show_default=False),
    json_path: Path | None = typer.Option(
        None,
        "--json",
        help="Write the inspection as JSON here (- for stdout; the tables then go to stderr).",
        show_default=False,
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --json report."),
    fix: bool = typer.Option(
        False, "--fix", help="Rewrite what is only metadata (JPEG-XL codec configs of feltcli 0.1.0 stores)."
    ),
    loader: list[str] = typer.Option(
        [],
        "--loader",
        help="Loader families whose verdict sets the exit code: umi, diffusion_policy, touch_in_the_wild "
        "(repeatable; default: all).",
        show_default=False,
    ),
    content: bool = typer.Option(
        False,
        "--content",
        help="Also check the tactile data: contact, pressure, quality flags (docs/view.md).",
    ),
    strict: bool = typer.Option(
        False, "--strict", help="With --content: exit code 1 when anything is flagged."
    ),
    threshold: list[str] = typer.Option([], "--threshold", help=THRESHOLD_HELP, show_default=False),
) -> None:
    """Show a store's episodes, keys, value ranges, provenance, and whether UMI / Diffusion Policy /
    Touch-in-the-Wild training code opens it: "opens", "opens after" a one-command fix (zipping,
    --fix), or "fails" with the reason. Exit code 1 only when a loader asked for fails.

    [bold]Example:[/bold] felt inspect demo/train.zarr --loader diffusion_policy
    """
    from feltcli.base.errors import ConfigError
    from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
    from feltcli.cli._tables import report_console
    from feltcli.lerobot.input_kind import require_kind
    from feltcli.store.inspection import LOADER_FAMILIES, inspect_and_fix

    families = tuple(loader) or LOADER_FAMILIES
    unknown = sorted(set(families) - set(LOADER_FAMILIES))
    if unknown:
        raise ConfigError(f"--loader {', '.join(unknown)}: choose from {', '.join(LOADER_FAMILIES)}")
    if json_path is not None:
        check_no_overlap(json_path, [store], what="--json path")
    check_json_report(json_path, allowed=overwrite)
    with json_report_lock(json_path, "felt inspect"):  # one writer per --json file, for the whole run
        console = report_console(json_path)
        kind = require_kind(
            store, ("replay_buffer", "lerobot", "zarr3"), "a replay buffer or a LeRobot dataset"
        )
        reports = _content(store, threshold) if content else []
        flagged = any(report.exit_code(strict) != 0 for report in reports)
        if kind == "lerobot":
            _inspect_lerobot(console, store, reports, json_path)
            raise typer.Exit(1 if flagged else 0)
        ins, fixed = inspect_and_fix(store, fix=fix)
        _print(console, ins, fixed, families)
        for report in reports:
            _print_content(console, report)
        if json_path is not None:
            extra = _content_json(reports)
            write_json_report(json_path, {**ins.to_dict(), "fixed": fixed, **extra}, command="inspect")
    raise typer.Exit(0 if ins.passed(families) and not flagged else 1)


def _content_json(reports: list) -> dict:  # noqa: ANN001  (ContentReports)
    """``content``: camera 0's report (a single camera's, as always); with several cameras
    ``content_per_camera`` too, every camera's by its key."""
    if not reports:
        return {}
    extra = {"content": reports[0].to_dict()}
    if len(reports) > 1:
        extra["content_per_camera"] = {report.key: report.to_dict() for report in reports}
    return extra


def _inspect_lerobot(console: Console, store: Path, reports, json_path: Path | None) -> None:  # noqa: ANN001
    """A LeRobot dataset: its episodes and features with their statistics (and the content report)."""
    from feltcli.base.outputs import write_json_report
    from feltcli.cli._tables import compact_shape, print_fitted
    from feltcli.lerobot.inspection import inspect_lerobot

    ins = inspect_lerobot(store)
    console.print(f"[bold]felt inspect[/bold] {escape(ins.path)}")
    summary = Table(show_header=False)
    summary.add_column(style="bold")
    summary.add_column()
    exact = f" (the store's {ins.store_fps:.3f})" if ins.store_fps is not None else ""
    summary.add_row(
        "dataset", f"LeRobot {ins.codebase_version}, {ins.fps} fps{exact}, robot {ins.robot_type}"
    )
    lengths = ins.episode_lengths
    summary.add_row(
        "episodes",
        f"{ins.n_episodes:,} ({ins.n_frames:,} frames; length min {lengths['min']:,.0f} / median "
        f"{lengths['median']:,.0f} / max {lengths['max']:,.0f})",
    )
    if ins.episode_names:
        summary.add_row("episode names", escape(_names(ins.episode_names)))
    if ins.tasks:
        summary.add_row("tasks", escape(_names(ins.tasks)))
    summary.add_row("read by", "felt train, augment, metrics, view; LeRobot's LeRobotDataset")
    console.print(summary)
    features = Table(title="features (statistics: meta/stats.json)", title_justify="left")
    for header in ("feature", "dtype", "shape", "min", "max", "mean", "std"):
        justify = "right" if header in ("min", "max", "mean", "std") else "left"
        features.add_column(header, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for f in ins.features:
        numbers = ["" if f.stats is None else _number(f.stats[n]) for n in ("min", "max", "mean", "std")]
        features.add_row(f.name, f.dtype, compact_shape(f.shape), *numbers)
    print_fitted(console, features, ("std", "mean"))
    for report in reports:
        _print_content(console, report)
    if json_path is not None:
        write_json_report(json_path, {**ins.to_dict(), **_content_json(reports)}, command="inspect")


def _content(store: Path, threshold: list[str]):  # noqa: ANN202  (ContentReports, one per camera)
    from feltcli.cli._content_table import parse_thresholds
    from feltcli.eval.content import ContentThresholds, camera_content_reports

    return camera_content_reports(store, ContentThresholds.from_values(parse_thresholds(threshold)))


def _print_content(console: Console, report) -> None:  # noqa: ANN001  (a ContentReport)
    from feltcli.cli._content_table import DROPPED_FIRST, content_notes, content_table
    from feltcli.cli._tables import print_fitted

    _say_dropped(console, print_fitted(console, content_table(report), DROPPED_FIRST))
    for line in content_notes(report):
        console.print(f"[yellow]•[/yellow] {line}")


def _say_dropped(console: Console, dropped: list[str]) -> None:
    """Under a table that lost columns to the terminal's width: which, and where they are."""
    if dropped:
        console.print(f"[dim]({', '.join(dropped)}: not shown at this width; --json has them)[/dim]")


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:,.0f} {unit}" if unit == "B" else f"{n:,.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return str(n)


def _print(console: Console, ins, fixed: list[str], families: tuple[str, ...]) -> None:  # noqa: ANN001
    from feltcli.cli._tables import print_fitted

    console.print(f"[bold]felt inspect[/bold] {escape(ins.path)}")
    console.print(_summary(ins, fixed))
    if ins.unfinished:
        console.print(f"[bold yellow]note:[/bold yellow] {escape(ins.unfinished)}")
    print_fitted(console, _keys(ins), KEY_COLUMNS_DROPPED_FIRST)
    values = _values(ins)
    if values is not None:
        _say_dropped(console, print_fitted(console, values, ("std", "mean")))
    console.print(_verdicts(ins, families))
    for line in _problems(ins):
        console.print(line)


def _summary(ins, fixed: list[str]) -> Table:  # noqa: ANN001  (an Inspection)
    summary = Table(show_header=False)  # the title (a path of any length) is a line above it
    summary.add_column(style="bold")
    summary.add_column()
    summary.add_row("store", f"{ins.container}, zarr format {ins.zarr_format}")
    lengths = ins.episode_lengths
    summary.add_row(
        "episodes",
        f"{ins.n_episodes:,} ({ins.n_steps:,} steps; length min {lengths['min']:,.0f} / median "
        f"{lengths['median']:,.0f} / max {lengths['max']:,.0f}); episode_ends {ins.episode_ends_dtype}",
    )
    prov = ins.provenance
    if ins.episode_names:
        summary.add_row("episode names", escape(_names(ins.episode_names)))
    if prov.get("feltcli_version"):
        summary.add_row(
            "written by",
            f"feltcli {prov['feltcli_version']} (store format {prov['store_format']}), "
            f"image codec {prov.get('image_codec')}",
        )
    if "sync_settings" in prov:
        settings = ", ".join(f"{k} {v}" for k, v in prov["sync_settings"].items())
        rejected = prov.get("rejected_episodes") or {}
        kept = counted(prov["synced_episodes"], "episode")
        summary.add_row("felt sync", f"{kept} kept, {len(rejected)} rejected; {escape(settings)}")
        if prov.get("rgb_latency_note"):
            summary.add_row("rgb latency applied", escape(prov["rgb_latency_note"]))
    if prov.get("copied_from"):
        summary.add_row("copied from", escape(str(prov["copied_from"])))
    for key, made in prov.get("augmented_keys", {}).items():
        sha = (made.get("checkpoint_sha256") or "")[:12]
        summary.add_row(
            f"augment {key}",
            f"{made.get('mode')} from {escape(str(made.get('checkpoint')))} (sha256 {sha}), "
            f"{made.get('precision')}, {made.get('runs')} run(s)",
        )
    if ins.write_in_flight:
        summary.add_row("[yellow]interrupted[/yellow]", escape(json.dumps(ins.write_in_flight)))
    if fixed:
        summary.add_row("[green]fixed[/green]", "codec configs of " + ", ".join(fixed))
    return summary


KEY_COLUMNS_DROPPED_FIRST = ("chunk rows", "stored")
"""Narrow columns dropped, in this order, when the keys table is wider than the terminal."""


def _names(names: list[str], shown: int = 4) -> str:
    """The first names and the last one: ``a, b, c, d, (20 more), z``."""
    if len(names) <= shown + 1:
        return ", ".join(names)
    return ", ".join([*names[:shown], f"({len(names) - shown - 1} more)", names[-1]])


def _number(value: float) -> str:
    """Four significant digits; a large value (a timestamp) whole, so its spread stays visible."""
    if value != value:  # noqa: PLR0124  (NaN is not equal to itself)
        return "n/a"
    return f"{value:.10g}" if abs(value) >= 1e5 else f"{value:.4g}"


def _values(ins) -> Table | None:  # noqa: ANN001  (an Inspection)
    """min / max / mean / std of each key's values; image keys are not read."""
    if not ins.value_stats:
        return None
    table = Table(title="values (image keys not read)", title_justify="left")
    table.add_column("key", no_wrap=True)
    for header in ("min", "max", "mean", "std"):
        table.add_column(header, justify="right", no_wrap=True)
    nonfinite = any(s and s["nonfinite"] for s in ins.value_stats.values())
    if nonfinite:
        table.add_column("NaN/inf", justify="right", no_wrap=True)
    for key, stats in ins.value_stats.items():
        if stats is None:
            continue
        cells = [_number(stats[name]) for name in ("min", "max", "mean", "std")]
        table.add_row(key, *cells, *([f"{stats['nonfinite']:,}"] if nonfinite else []))
    return table


def _keys(ins) -> Table:  # noqa: ANN001  (an Inspection)
    from feltcli.cli._tables import compact_shape

    keys = Table(title="keys", title_justify="left")
    for header, justify in (
        ("key", "left"),
        ("shape", "left"),
        ("dtype", "left"),
        ("chunk rows", "right"),
        ("codec", "left"),
        ("stored", "right"),
    ):
        keys.add_column(header, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    listed = [*ins.keys, *ins.staged_keys]
    if any(key.status != "complete" for key in listed):  # "complete" on every row says nothing
        keys.add_column("status")
    for key in listed:
        cells = [
            key.name if key in ins.keys else f"(staged) {key.name}",
            compact_shape(key.shape),
            key.dtype,
            f"{key.chunks[0]:,}" if key.chunks else "?",
            key.codec.removeprefix("imagecodecs_"),
            _size(key.stored_bytes),
        ]
        keys.add_row(*cells, *([key.status] if len(keys.columns) > len(cells) else []))
    return keys


def _verdicts(ins, families: tuple[str, ...]) -> Table:  # noqa: ANN001  (an Inspection)
    from feltcli.store.inspection import FAMILY_NAMES

    verdicts = Table(title="loaders", title_justify="left")
    verdicts.add_column("loader", no_wrap=True)
    verdicts.add_column("verdict")
    for family in ins.verdicts:
        text = ins.verdict(family)
        colour = "red" if text.startswith("fails") else "yellow" if text != "opens" else "green"
        asked = "" if family in families else " (not asked)"
        verdicts.add_row(FAMILY_NAMES[family], f"[{colour}]{escape(text)}[/{colour}]{asked}")
    return verdicts


def _problems(ins) -> list[str]:  # noqa: ANN001  (an Inspection)
    """Each problem once, with the loaders it stops and its fix: lines printed under the table."""
    from feltcli.store.inspection import FAMILY_NAMES

    who: dict[int, list[str]] = {}
    checks: dict[int, object] = {}
    for family, family_checks in ins.verdicts.items():
        for check in family_checks:
            if not check.ok:
                key = id(check)
                checks[key] = check
                who.setdefault(key, []).append(FAMILY_NAMES[family])
    lines = []
    for key, check in checks.items():
        mark = "[red]•[/red]" if check.fails else "[yellow]•[/yellow]"  # type: ignore[attr-defined]
        line = f"{mark} {', '.join(who[key])}: {escape(check.problem)}"  # type: ignore[attr-defined]
        fix = check.fix  # type: ignore[attr-defined]
        lines.append(line + (f"\n  → {escape(fix)}" if fix else ""))
    return lines


def register(app: typer.Typer) -> None:
    from feltcli.cli._help import FeltCommand

    app.command(name="inspect", cls=FeltCommand)(inspect)
