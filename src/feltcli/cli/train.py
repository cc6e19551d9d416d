"""`felt train`: parse the options, run the core (:mod:`feltcli.train.launch`), draw progress and tables."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.markup import escape
from rich.progress import TaskID, TextColumn
from rich.table import Table

from feltcli.base.defaults import ABLATIONS, TRAIN_PRECISIONS, TRAIN_PRESETS, preset_defaults_help
from feltcli.base.errors import USER_ERROR_EXIT_CODE, FeltError
from feltcli.cli import _output_target
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import felt_progress
from feltcli.cli._ranks import torchrun_ranks

if TYPE_CHECKING:
    from feltcli.base.stop_signals import Interrupted
    from feltcli.train.events import TrainEvent, TrainResult

console = Console(stderr=True, highlight=False)

VAL_COLUMNS = (
    ("epoch", "epoch", "{:.0f}"),
    ("step", "step", "{:.0f}"),
    ("loss", "total", "{:.4f}"),
    ("MAE", "mae", "{:.5f}"),
    ("frame acc", "frame_accuracy", "{:.3f}"),
    ("zeros MAE", "zeros_mae", "{:.5f}"),
    ("zeros acc", "zeros_frame_accuracy", "{:.3f}"),
)


class TrainDisplay:
    """A live view: one progress bar per epoch (loss terms, frames/s, ETA) above the validation table.

    The live region starts with the run's first event, so an error raised before training starts
    prints as one line and nothing else.
    """

    def __init__(self, *, quiet: bool = False) -> None:
        self.quiet = quiet
        terms = TextColumn("{task.fields[terms]}")  # the loss's parts: dropped first at 80 columns
        self.progress = felt_progress(
            console,
            TextColumn("{task.fields[losses]}"),
            terms,
            TextColumn("[cyan]{task.fields[fps]}"),
            elapsed=False,
            bar_width=24,
            transient=False,  # the epochs' bars stay above the validation table
            droppable=(terms,),
            quiet=quiet,
        )
        self.table = Table(title="validation (EMA model)", title_justify="left")
        for title, _, _ in VAL_COLUMNS:
            self.table.add_column(title, justify="right")
        self.table.add_column("best", justify="center")
        self.live: Live | None = None
        self.task: TaskID | None = None
        self.cache_task: TaskID | None = None

    def __rich__(self) -> Group:
        return Group(self.progress, self.table) if self.table.row_count else Group(self.progress)

    def __enter__(self) -> TrainDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.progress.stop()  # a log's plain-line ticker (no-op for the live bar's progress)
            self.live.stop()
            console.print()
        elif self.quiet and self.table.row_count:
            console.print(self.table)

    def __call__(self, event: TrainEvent) -> None:
        if self.live is None and not self.quiet:
            self.live = Live(self, console=console, refresh_per_second=4)
            self.live.start()
            if not console.is_terminal:
                self.progress.start()  # plain lines at a steady pace: the live view shows only at the end
        if event.kind == "start":
            console.print(f"training: {event.message}, {event.start_words()}")
        elif event.kind == "note":
            console.print(f"note: {event.message}", highlight=False)
        elif event.kind == "cache":
            if self.cache_task is None:
                description = f"cache: {event.message}" if event.message else "cache"
                self.cache_task = self.progress.add_task(
                    description, total=event.batches, losses="", terms="", fps=""
                )
            self.progress.update(self.cache_task, completed=event.batch, total=event.batches)
        elif event.kind == "epoch":
            if self.task is not None:
                self.progress.remove_task(self.task)
            description = f"epoch {event.epoch + 1}/{event.epochs}"
            self.task = self.progress.add_task(
                description, total=event.batches, completed=event.batch, losses="", terms="", fps=""
            )
        elif event.kind == "step" and self.task is not None:
            loss = event.losses
            terms = f"contact {loss['contact']:.3f} intensity {loss['intensity']:.4f}"
            fps = f"{event.frames_per_s:.0f} fr/s"
            self.progress.update(
                self.task, completed=event.batch, losses=f"loss {loss['total']:.3f}", terms=terms, fps=fps
            )
        elif event.kind == "validation":
            m = event.metrics
            cells = [fmt.format(m.get(key, float("nan"))) for _, key, fmt in VAL_COLUMNS]
            cells[0], cells[1] = str(event.epoch), str(event.step)
            self.table.add_row(*cells, "*" if m.get("improved") else "")


def _summary_table(result: TrainResult) -> Table:
    table = Table(title=f"felt train: {result.status}", title_justify="left", show_header=False)
    table.add_column("", style="bold")
    table.add_column("")
    table.add_row("run folder", str(result.run_dir))
    table.add_row("done", result.progress_words())
    if result.best_checkpoint:
        table.add_row("best checkpoint", str(result.best_checkpoint))
    table.add_row("last checkpoint", str(result.last_checkpoint))
    best = result.best_val
    if best:
        table.add_row(
            "best validation",
            f"MAE {best['mae']:.5f} (all zeros {best['zeros_mae']:.5f}), frame accuracy "
            f"{best['frame_accuracy']:.3f} (all zeros {best['zeros_frame_accuracy']:.3f}) "
            f"at step {best['step']:.0f}",
        )
    return table


def train(
    data: list[Path] = typer.Argument(
        ...,
        help="Paired replay buffers (.zarr / .zarr.zip) or LeRobot datasets to train on.",
        show_default=False,
    ),
    out: Path = typer.Option(..., "--out", "-o", help="Run folder, e.g. runs/NAME.", show_default=False),
    val: list[Path] = typer.Option(
        [],
        "--val",
        help="Validation store (repeatable); default: an 80/20 split by episode.",
        show_default=False,
    ),
    preset: str = typer.Option("tiny", "--preset", help=f"Settings preset: {' | '.join(TRAIN_PRESETS)}."),
    config_file: Path | None = typer.Option(
        None,
        "--config",
        help="TOML/JSON overrides: sections train, augment, encoder, generator, loss.",
        show_default=False,
    ),
    epochs: int | None = typer.Option(
        None, "--epochs", help=f"Training epochs. {preset_defaults_help('epochs')}", show_default=False
    ),
    batch_size: int | None = typer.Option(
        None,
        "--batch-size",
        help=f"Frames per step (all processes). {preset_defaults_help('batch_size')}",
        show_default=False,
    ),
    lr: float | None = typer.Option(
        None, "--lr", help=f"Peak learning rate. {preset_defaults_help('lr')}", show_default=False
    ),
    ablation: str | None = typer.Option(
        None, "--ablation", help=f"Architectural ablation: {' | '.join(ABLATIONS)}.", show_default=False
    ),
    seed: int | None = typer.Option(
        None, "--seed", help="Seed of the split, batches, augmentation and init.", show_default=False
    ),
    encoder_weights: Path | None = typer.Option(
        None,
        "--encoder-weights",
        help="DINOv2 weights: Meta's dinov2_vitb14_pretrain.pth or an HF dinov2-base folder.",
        show_default=False,
    ),
    cameras: str | None = typer.Option(
        None,
        "--cameras",
        help="Wrist cameras whose cameraN_rgb → cameraN_tactile pairs train the one generator, "
        "e.g. 0,1. \\[default: every camera with tactile]",
        show_default=False,
    ),
    cache_features: bool = typer.Option(
        False,
        "--cache-features",
        help="Encode every frame once (frozen encoder) and train from cached tokens.",
    ),
    no_augment: bool = typer.Option(False, "--no-augment", help="Turn image augmentation off."),
    num_workers: int | None = typer.Option(
        None, "--num-workers", help="Data-loading worker processes.", show_default=False
    ),
    device: str | None = typer.Option(
        None,
        "--device",
        help="auto (a GPU when torch sees one, else the CPU), cpu, cuda or cuda:N. \\[default: auto]",
        show_default=False,
    ),
    precision: str | None = typer.Option(
        None, "--precision", help=f"{' | '.join(TRAIN_PRECISIONS)} autocast.", show_default=False
    ),
    mask: Path | None = typer.Option(
        None,
        "--mask",
        help="Fisheye validity mask PNG (white = valid) at the stored frame size.",
        show_default=False,
    ),
    max_steps: int | None = typer.Option(
        None, "--max-steps", help="Stop (resumably) after this many steps in total.", show_default=False
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue the interrupted run in --out exactly."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing run folder."),
    json_path: Path | None = typer.Option(
        None, "--json", help="Write the result summary as JSON here (- for stdout).", show_default=False
    ),
    quiet: bool = typer.Option(
        False, "--quiet", "-q", help="No progress bars (the validation table and summary are printed)."
    ),
) -> None:
    """Train the FELT tactile generator on paired replay buffers.

    The paper's protocol: --preset paper --encoder-weights dinov2_vitb14_pretrain.pth (on a GPU).
    --resume continues an interrupted run exactly; torchrun -m feltcli train runs data-parallel.

    Ctrl-C, SIGTERM or SIGUSR1 finish the step, save last.pt and stop with exit code 130, 143 or
    138 (128 + the signal: the run is unfinished); 0 is done, 2 an error.

    [bold]Example:[/bold] felt train data.zarr --out runs/tiny
    """
    from feltcli.base import distributed
    from feltcli.base.outputs import check_json_report, json_report_lock, write_json_report
    from feltcli.base.stop_signals import Interrupted
    from feltcli.train.launch import TrainLaunch, TrainRequest

    ctx = distributed.context_from_env()
    camera_list = None if cameras is None else list(_parse_cameras(cameras))
    _output_target.record_resume_command(_resume_args(data, val, out))  # for a full disk's line
    train_flags = {
        "epochs": epochs, "batch_size": batch_size, "lr": lr, "seed": seed, "num_workers": num_workers,
        "device": device, "precision": precision, "max_steps": max_steps, "cameras": camera_list,
    }  # fmt: skip
    request = TrainRequest(
        data=data, out=out, val=val, preset=preset, config_file=config_file, encoder_weights=encoder_weights,
        overrides=_overrides(train_flags, mask=mask, ablation=ablation, no_augment=no_augment,
                             cache_features=cache_features),
        resume=resume, overwrite=overwrite,
    )  # fmt: skip
    try:
        launch = TrainLaunch.prepare(request)
        check_json_report(json_path, allowed=overwrite or resume, flag="--resume or --overwrite")
    except FeltError:
        if ctx.is_main:
            raise
        raise typer.Exit(USER_ERROR_EXIT_CODE) from None  # the same options fail on rank 0, which says so
    # one display: rank 0's, for all ranks
    display_of = TrainDisplay(quiet=quiet) if ctx.is_main else _NoDisplay()
    try:
        # one writer per --json file (rank 0 holds it), from before the run to its report
        with torchrun_ranks(launch.device) as ctx, json_report_lock(json_path, "felt train", ctx):
            with display_of as display:
                result = launch.run(ctx, on_event=display if ctx.is_main else None)
            if not ctx.is_main:
                return
            console.print(_summary_table(result))
            for warning in result.warnings():
                console.print(f"[bold yellow]warning:[/bold yellow] {warning}")
            if json_path is not None:
                write_json_report(json_path, result.to_dict(), command="train")
    except Interrupted as stopped:  # only rank 0 gets here: the other ranks leave with its exit code
        message = _stopped_message(stopped, data=data, val=val, out=out, torchrun=ctx.is_distributed)
        console.print(message, soft_wrap=True)  # the command on one line, to copy
        raise typer.Exit(stopped.exit_code) from None


def _stopped_message(
    stopped: Interrupted, *, data: list[Path], val: list[Path], out: Path, torchrun: bool
) -> str:
    """What a stopped run says: why, what is on disk, and the command that goes on."""
    how = f"[bold yellow]stopped[/bold yellow] by {stopped.signal_name}"
    under = " (under the same torchrun launch)" if torchrun else ""
    if not stopped.resumable:
        return (
            f"{how} before the first checkpoint: nothing to resume and nothing left in "
            f"{escape(str(out))}; start again with the same command{under}"
        )
    step = f" at step {stopped.step}" if stopped.step is not None else ""
    resume = shlex.join(["felt", *_resume_args(data, val, out)])
    return f"{how}{step}, last.pt saved; continue with{under}:\n  {escape(resume)}"


def _resume_args(data: list[Path], val: list[Path], out: Path) -> list[str]:
    """``train DATA… [--val V…] --out OUT --resume``: a resumed run takes its settings from its folder."""
    args = ["train", *map(str, data)]
    for store in val:
        args += ["--val", str(store)]
    return [*args, "--out", str(out), "--resume"]


def _parse_cameras(text: str) -> tuple[int, ...]:
    from feltcli.base.cameras import parse_cameras

    try:
        return parse_cameras(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--cameras") from None


class _NoDisplay:
    """What ranks other than 0 draw: nothing."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def _overrides(
    train_flags: dict[str, Any],
    *,
    mask: Path | None,
    ablation: str | None,
    no_augment: bool,
    cache_features: bool,
) -> dict[str, dict[str, Any]]:
    """The flags as ``{section: {setting: value}}`` overrides (flags not given are left out)."""
    train_overrides = {name: value for name, value in train_flags.items() if value is not None}
    if cache_features:
        train_overrides["cache_features"] = True
    if mask is not None:
        train_overrides["validity_mask"] = str(mask.resolve())
    overrides: dict[str, dict[str, Any]] = {"train": train_overrides}
    if ablation is not None:
        overrides["generator"] = {"ablation": ablation}
    if no_augment:
        overrides["augment"] = {"enabled": False}
    return overrides


def register(app: typer.Typer) -> None:
    app.command(name="train", cls=FeltCommand)(train)
