"""`felt augment`: parse, call :func:`feltcli.augment.cameras.augment_cameras`, draw progress, summarise."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import TaskID, TextColumn
from rich.table import Table

from feltcli.base.defaults import AUGMENT_BATCH_SIZE, AUGMENT_MODES, DEFAULT_RGB_KEY, LATENT_POOLS
from feltcli.base.errors import ConfigError
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import FramesPerSecondColumn, felt_progress
from feltcli.cli._ranks import torchrun_ranks

if TYPE_CHECKING:
    from feltcli.augment.cameras import CameraRun
    from feltcli.augment.run import AugmentProgress, AugmentReport
    from feltcli.base.stop_signals import Interrupted, StopRequest

console = Console(stderr=True, highlight=False)


def _choice(value: str, choices: tuple[str, ...], option: str) -> str:
    if value not in choices:
        raise ConfigError(f"{option} {value!r} is not one of {', '.join(choices)}")
    return value


def augment(
    context: typer.Context,
    store: Path = typer.Argument(
        ...,
        help="Replay buffer (.zarr folder or .zarr.zip) or LeRobot v3.0 dataset folder to augment.",
        show_default=False,
    ),
    checkpoint: Path | None = typer.Option(
        None,
        "--checkpoint",
        "-c",
        help=(
            "Generator checkpoint (a felt train best.pt). "
            "Default: $FELT_CHECKPOINT, else RUNS-DIR/latest/best.pt."
        ),
        show_default=False,
    ),
    runs_dir: Path = typer.Option(
        Path("runs"), "--runs-dir", help="Where felt train keeps its runs (for the default)."
    ),
    mode: str = typer.Option(
        "tactile", "--mode", "-m", help="tactile: 12×64 float32 images; latent: per-pad features."
    ),
    key: str | None = typer.Option(
        None,
        "--key",
        "-k",
        help="Key to write. Default: camera0_tactile (tactile), camera0_tactile_latent (latent); "
        "observation.tactile.camera0[_latent] in a LeRobot dataset.",
        show_default=False,
    ),
    rgb_key: str = typer.Option(DEFAULT_RGB_KEY, "--rgb-key", help="RGB key to read."),
    camera: str | None = typer.Option(
        None,
        "--camera",
        help="LeRobot dataset: the camera feature to read (default observation.images.camera0).",
        show_default=False,
    ),
    cameras: str | None = typer.Option(
        None,
        "--cameras",
        help="Wrist cameras to write a key for, e.g. 0,1: cameraN_rgb → cameraN_tactile "
        "(observation.images.cameraN → observation.tactile.cameraN). "
        "\\[default: every RGB camera that lacks the key]",
        show_default=False,
    ),
    crop: str = typer.Option(
        "center",
        "--crop",
        help="LeRobot camera frames that are not square: center (felt sync's crop), X0,Y0,SIDE, or none.",
    ),
    latent_pool: str = typer.Option(
        "none",
        "--latent-pool",
        help="latent mode: none = (N,2,12,32,C) float16 maps; mean = (N,2C) pooled vector.",
    ),
    batch_size: int | None = typer.Option(
        None,
        "--batch-size",
        "-b",
        help=f"Frames per model call (default {AUGMENT_BATCH_SIZE}; --resume: as started).",
        show_default=False,
    ),
    device: str = typer.Option(
        "auto", "--device", help="auto (a GPU when torch sees one, else the CPU), cpu, cuda or cuda:N."
    ),
    precision: str = typer.Option(
        "fp32", "--precision", help="fp32, bf16 or fp16 (autocast; fp16 on GPU only)."
    ),
    compile_model: bool = typer.Option(
        False, "--compile", help="torch.compile the model (first batches are slow)."
    ),
    cuda_graphs: bool = typer.Option(
        False, "--cuda-graphs", help="Replay the forward as a CUDA graph (GPU only)."
    ),
    output: Path | None = typer.Option(
        None,
        "--output",
        "-o",
        help="Write a copy of the store plus the new key here (required for .zarr.zip).",
        show_default=False,
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Continue a partly written key (after Ctrl-C or a crash)."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing key written by felt augment."
    ),
    chunk_rows: int | None = typer.Option(
        None,
        "--chunk-rows",
        help="Rows per chunk of the new key (default: ~2 MiB chunks).",
        show_default=False,
    ),
    read_workers: int = typer.Option(2, "--read-workers", help="Threads decoding RGB ahead of the model."),
    threads: int | None = typer.Option(
        None, "--threads", help="torch CPU threads (default: torch's choice).", show_default=False
    ),
    json_report: Path | None = typer.Option(
        None, "--json", help="Write the run report as JSON here (- for stdout).", show_default=False
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars (the summary is printed)."),
    force: bool = typer.Option(
        False, "--force", help="Use a checkpoint whose run found it no better than predicting all zeros."
    ),
) -> None:
    """Write generated tactile images or latent features into a replay buffer.

    A .zarr.zip store needs --output (a copy of the store gets the new key).
    --resume continues after Ctrl-C or a crash; under torchrun each process writes its own rows.

    Ctrl-C, SIGTERM or SIGUSR1 stop after the batch in progress with exit code 130, 143 or 138
    (128 + the signal) and print the command that resumes the key.

    [bold]Example:[/bold] felt augment vision_only.zarr --mode latent
    """
    from feltcli.augment.cameras import augment_cameras
    from feltcli.augment.run import AugmentConfig
    from feltcli.base import distributed
    from feltcli.base.stop_signals import Interrupted, StopRequest
    from feltcli.model.inference import PRECISIONS, resolve_device

    camera_list = None if cameras is None else _parse_cameras(cameras)
    device = str(resolve_device(device))  # before the ranks join: torchrun needs the device
    config = AugmentConfig(
        mode=_choice(mode, AUGMENT_MODES, "--mode"),  # type: ignore[arg-type]
        key=key,
        rgb_key=camera or rgb_key,
        latent_pool=_choice(latent_pool, LATENT_POOLS, "--latent-pool"),  # type: ignore[arg-type]
        batch_size=batch_size,
        device=device,
        precision=_choice(precision, PRECISIONS, "--precision"),
        compile=compile_model,
        cuda_graphs=cuda_graphs,
        resume=resume,
        overwrite=overwrite,
        output=output,
        chunk_rows=chunk_rows,
        read_workers=read_workers,
        crop=crop,
        threads=threads,
        force=force,
    )
    bars = _ProgressBars(f"{config.mode} → {config.output_key}", quiet=quiet)
    # one process: SIGTERM, SIGUSR1 and Ctrl-C end the run after the batch in progress (under
    # torchrun a signal stops every rank at once, as Ctrl-C does, resumable as after a crash)
    one_process = not distributed.context_from_env().is_distributed
    stopped: Interrupted | None = None
    try:
        with StopRequest() if one_process else nullcontext() as stop, torchrun_ranks(device) as ctx:
            progress = _StopAfterBatch(bars, stop) if stop is not None else bars
            result = augment_cameras(
                store,
                config,
                cameras=camera_list,
                checkpoint=checkpoint,
                runs_dir=runs_dir,
                progress=progress if ctx.is_main else None,  # one progress bar: rank 0's, for all ranks
                on_camera=bars.next_key,
                dist=ctx,
                json_report=json_report,
            )
    except Interrupted as exc:
        stopped = exc
    finally:
        bars.stop()
    if stopped is not None:
        console.print(_stopped_message(stopped, context.obj), soft_wrap=True)
        raise typer.Exit(stopped.exit_code)
    if ctx.is_main:
        for camera, report in zip(
            result.cameras or (None,) * len(result.reports), result.reports, strict=True
        ):
            title = "felt augment" if camera is None else f"felt augment: camera {camera}"
            _print_summary(report, json_report, title=title)


def _parse_cameras(text: str) -> tuple[int, ...]:
    from feltcli.base.cameras import parse_cameras

    try:
        return parse_cameras(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--cameras") from None


class _StopAfterBatch:
    """The progress callback that ends the run after the batch in progress once a stop signal came:
    the pipeline then writes the finished rows (whole chunks) and the key stays resumable."""

    def __init__(self, draw: Callable[[AugmentProgress], None], stop: StopRequest):
        self._draw, self._stop = draw, stop

    def __call__(self, event: AugmentProgress) -> None:
        self._draw(event)
        if event.phase == "infer" and event.done < event.total:
            self._stop.check(resumable=True)


def _stopped_message(stopped: Interrupted, obj: Any) -> str:
    """Why the run stopped, what it kept, and the command that goes on (``--resume`` in place of
    ``--overwrite``: the two exclude each other, and a stopped replacement resumes as staged)."""
    from feltcli.cli._stopping import resume_command

    command = escape(resume_command(obj, "augment"))
    how = f"[bold yellow]stopped[/bold yellow] by {stopped.signal_name}"
    return f"{how} after a batch, its rows written (the key is resumable); continue with:\n  {command}"


class _ProgressBars:
    """One bar per phase (copying the store, then inference), started with the first event, so a
    refusal before any work prints as one line."""

    def __init__(self, infer_label: str, *, quiet: bool = False):
        self._infer_label, self._mode = infer_label, infer_label.split(" ")[0]
        committed = TextColumn("committed {task.fields[committed]:,}")
        self._bar = felt_progress(
            console, FramesPerSecondColumn(), committed, droppable=(committed,), quiet=quiet
        )
        self._tasks: dict[str, TaskID] = {}

    def __call__(self, event: AugmentProgress) -> None:
        if not self._tasks:
            self._bar.start()
        if event.phase not in self._tasks:
            label = "copying store" if event.phase == "copy" else self._infer_label
            self._tasks[event.phase] = self._bar.add_task(
                label, total=event.total, completed=event.done, committed=0
            )
        self._bar.update(self._tasks[event.phase], completed=event.done, committed=event.committed)

    def next_key(self, run: CameraRun) -> None:
        """A new inference bar for the next camera's key (the finished ones stay)."""
        self._infer_label = f"{self._mode} → {run.config.output_key}"
        if "infer" in self._tasks:
            self._tasks[f"infer {len(self._tasks)}"] = self._tasks.pop("infer")

    def stop(self) -> None:
        if self._tasks:
            self._bar.stop()


def _print_summary(
    report: AugmentReport, json_path: Path | None = None, *, title: str = "felt augment"
) -> None:
    from feltcli.cli._tables import report_console

    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    shape = "(N, " + ", ".join(str(s) for s in report.row_shape) + ")"
    table.add_row(
        "store",
        report.output_store + ("" if report.output_store == report.store else f"  (from {report.store})"),
    )
    if report.format == "lerobot":
        table.add_row(
            "feature", f"{report.key}  {shape} {report.dtype} (data parquet files, info.json, stats.json)"
        )
    else:
        table.add_row("key", f"data/{report.key}  {shape} {report.dtype}, {report.chunk_rows} rows/chunk")
    if report.already_complete:
        table.add_row("rows", f"{report.n_rows:,} (already complete, nothing to do)")
    elif report.world_size > 1:
        done = f", {report.resumed_from_row:,} already written" if report.resumed_from_row else ""
        table.add_row("rows", f"{report.n_rows:,}{done}; {report.rows_written:,} written by this run")
        per_rank = ", ".join(f"rank {r['rank']} {r['frames_per_s']:,.1f}" for r in report.ranks)
        table.add_row(
            "speed",
            f"{report.frames_per_s:,.1f} frames/s end to end over {report.world_size} processes "
            f"({per_rank or 'no rows left'} frames/s)",
        )
    else:
        resumed = f", resumed at row {report.resumed_from_row:,}" if report.resumed_from_row else ""
        table.add_row("rows", f"{report.n_rows:,}{resumed}")
        model_fps = report.rows_computed / report.model_seconds if report.model_seconds > 0 else 0.0
        table.add_row(
            "speed",
            f"{report.frames_per_s:,.1f} frames/s end to end; model alone {model_fps:,.1f} frames/s; "
            f"waited {report.read_wait_seconds:.2f} s for frames, "
            f"{report.write_wait_seconds:.2f} s for the writer",
        )
    sha = (report.checkpoint_sha256 or "")[:12]
    table.add_row(
        "checkpoint", f"{report.checkpoint}  sha256 {sha}" if report.checkpoint else "in-memory model"
    )
    table.add_row(
        "settings",
        f"mode {report.mode}, pool {report.latent_pool}, {report.device} {report.precision}, "
        f"batch {report.batch_size}",
    )
    table.add_row("time", f"{report.seconds:.1f} s (copy {report.copy_seconds:.1f} s)")
    out = report_console(json_path)
    out.print(table)
    for warning in report.warnings:
        out.print(f"[bold yellow]warning:[/bold yellow] {warning}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command(name="augment", cls=FeltCommand)(augment)
