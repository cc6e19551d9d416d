"""`felt inspect`:
call :func:`feltcli.store.inspection.inspect_and_fix`, print."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from feltcli.cli._content_table import THRESHOLD_HELP


def inspect(
    store: Path = typer.Argument(..., help="Replay buffer (.zarr folder or .zarr.zip).", show_default=False),
    json_out: bool = typer.Option(
        False, "--json", help="Print the inspection as JSON on stdout (nothing else)."
    ),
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
    """Show a store's episodes, keys, provenance, and whether UMI / Diffusion Policy / Touch-in-the-Wild
    training code opens it. Exit code 0 when every check passes, 1 otherwise.

    [bold]Example:[/bold] felt inspect demo/train.zarr --loader diffusion_policy
    """
    from feltcli.base.errors import ConfigError
    from feltcli.store.inspection import LOADER_FAMILIES, inspect_and_fix

    families = tuple(loader) or LOADER_FAMILIES
    unknown = sorted(set(families) - set(LOADER_FAMILIES))
    if unknown:
        raise ConfigError(f"--loader {', '.join(unknown)}: choose from {', '.join(LOADER_FAMILIES)}")
    report = _content(store, threshold) if content else None
    if report is not None and (store / "meta" / "info.json").is_file():  # a LeRobot dataset: content only
        if json_out:
            typer.echo(json.dumps({"path": str(store), "content": report.to_dict()}, indent=2))
        else:
            _print_content(report)
        raise typer.Exit(report.exit_code(strict))
    ins, fixed = inspect_and_fix(store, fix=fix)
    extra = {} if report is None else {"content": report.to_dict()}
    if json_out:
        typer.echo(json.dumps({**ins.to_dict(), "fixed": fixed, **extra}, indent=2, default=str))
    else:
        _print(ins, fixed, families)
        if report is not None:
            _print_content(report)
    flagged = report is not None and report.exit_code(strict) != 0
    raise typer.Exit(0 if ins.passed(families) and not flagged else 1)


def _content(store: Path, threshold: list[str]):  # noqa: ANN202  (a ContentReport)
    from feltcli.cli._content_table import parse_thresholds
    from feltcli.view.content import ContentThresholds, content_report

    return content_report(store, ContentThresholds.from_values(parse_thresholds(threshold)))


def _print_content(report) -> None:  # noqa: ANN001  (a ContentReport)
    from feltcli.cli._content_table import content_notes, content_table

    console = Console(highlight=False)
    console.print(content_table(report))
    for line in content_notes(report):
        console.print(f"[yellow]•[/yellow] {line}")


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:,.0f} {unit}" if unit == "B" else f"{n:,.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return str(n)


def _print(ins, fixed: list[str], families: tuple[str, ...]) -> None:  # noqa: ANN001  (an Inspection)
    console = Console(highlight=False)
    console.print(_summary(ins, fixed))
    console.print(_keys(ins))
    console.print(_verdicts(ins, families))


def _summary(ins, fixed: list[str]) -> Table:  # noqa: ANN001  (an Inspection)
    summary = Table(title=f"felt inspect {escape(ins.path)}", show_header=False, title_justify="left")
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
    if prov.get("feltcli_version"):
        summary.add_row(
            "written by",
            f"feltcli {prov['feltcli_version']} (store format {prov['store_format']}), "
            f"image codec {prov.get('image_codec')}",
        )
    if "sync_settings" in prov:
        settings = ", ".join(f"{k} {v}" for k, v in prov["sync_settings"].items())
        rejected = prov.get("rejected_episodes") or {}
        summary.add_row(
            "felt sync",
            f"{prov['synced_episodes']} episodes kept, {len(rejected)} rejected; {escape(settings)}",
        )
    if prov.get("copied_from"):
        summary.add_row("copied from", escape(str(prov["copied_from"])))
    for key, made in prov.get("augmented_keys", {}).items():
        sha = (made.get("checkpoint_sha256") or "")[:12]
        summary.add_row(
            f"augment {key}",
            f"{made.get('mode')} from {escape(str(made.get('checkpoint')))} (sha256 {sha}…), "
            f"{made.get('precision')}, {made.get('runs')} run(s)",
        )
    if ins.write_in_flight:
        summary.add_row("[yellow]interrupted[/yellow]", escape(json.dumps(ins.write_in_flight)))
    if fixed:
        summary.add_row("[green]fixed[/green]", "codec configs of " + ", ".join(fixed))
    return summary


def _keys(ins) -> Table:  # noqa: ANN001  (an Inspection)
    keys = Table(title="keys", title_justify="left")
    keys.add_column("key", no_wrap=True)
    keys.add_column("shape")
    keys.add_column("dtype")
    keys.add_column("chunk rows", justify="right")
    keys.add_column("codec")
    keys.add_column("stored", justify="right", no_wrap=True)
    keys.add_column("status")
    for key in [*ins.keys, *ins.staged_keys]:
        keys.add_row(
            key.name if key in ins.keys else f"(staged) {key.name}",
            " × ".join(f"{n:,}" for n in key.shape),
            key.dtype,
            f"{key.chunks[0]:,}" if key.chunks else "?",
            key.codec.removeprefix("imagecodecs_"),
            _size(key.stored_bytes),
            key.status,
        )
    return keys


def _verdicts(ins, families: tuple[str, ...]) -> Table:  # noqa: ANN001  (an Inspection)
    from feltcli.store.inspection import FAMILY_NAMES

    verdicts = Table(title="loaders", title_justify="left")
    verdicts.add_column("loader")
    verdicts.add_column("verdict")
    verdicts.add_column("problems and fixes")
    shown: list[object] = []  # a problem listed for one family is not repeated for the next
    for family, checks in ins.verdicts.items():
        failed = [c for c in checks if not c.ok]
        mark = "[green]opens[/green]" if not failed else "[red]fails[/red]"
        if family not in families:
            mark += " (not asked)"
        new = [c for c in failed if c not in shown]
        lines = [f"• {escape(c.problem)}" + (f"\n  → {escape(c.fix)}" if c.fix else "") for c in new]
        if len(new) < len(failed):
            lines.insert(0, "• the problems listed above")
        shown += failed
        verdicts.add_row(FAMILY_NAMES[family], mark, "\n".join(lines) or "every check passes")
    return verdicts


def register(app: typer.Typer) -> None:
    from feltcli.cli._help import FeltCommand

    app.command(name="inspect", cls=FeltCommand)(inspect)
