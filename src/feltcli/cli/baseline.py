"""`felt baseline nn|zeros|mean-train-frame`:
call :mod:`feltcli.eval.baseline_cameras` (one camera's or each camera's), draw progress, print."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.table import Table

from feltcli.base.defaults import BASELINE_KEYS, DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY
from feltcli.cli._help import FeltCommand, FeltGroup
from feltcli.cli._progress import felt_progress

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from feltcli.eval.baseline_cameras import CameraKeys, CamerasBaselineResult
    from feltcli.eval.baselines import BaselineResult

console = Console(stderr=True, highlight=False)

baseline_app = typer.Typer(
    cls=FeltGroup,
    help=(
        "Baseline predictors written as prediction keys: nearest neighbour, zeros, mean training frame."
        "\n\n[bold]Example:[/bold] felt baseline zeros test.zarr"
    ),
    no_args_is_help=True,
)

STAGE_LABELS = {"train": "describing train frames", "target": "describing target frames", "write": "writing"}


class _StageBars:
    """The baselines' progress callback: one bar per stage, added when the stage first reports."""

    def __init__(self, bar: Progress):
        self.bar = bar
        self.tasks: dict[str, TaskID] = {}

        self.camera: int | None = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage not in self.tasks:
            label = STAGE_LABELS.get(stage, stage)
            if self.camera is not None:
                label = f"camera {self.camera}: {label}"
            self.tasks[stage] = self.bar.add_task(label, total=total)
        self.bar.update(self.tasks[stage], completed=done, total=total)

    def next_camera(self, run: CameraKeys) -> None:
        """A new camera's run: its stages get bars of their own."""
        self.camera = run.camera
        self.tasks = {}


@contextmanager
def _progress(quiet: bool = False) -> Iterator[_StageBars]:
    with felt_progress(console, quiet=quiet) as bar:
        yield _StageBars(bar)


def _summaries(result: CamerasBaselineResult, json_path: Path | None) -> None:
    """One table per camera's key (a single camera's as it always was), then the JSON report."""
    for camera, one in zip(result.cameras or (None,) * len(result.results), result.results, strict=True):
        _summary(one, camera)
    if json_path is not None:
        from feltcli.base.outputs import write_json_report

        name = result.results[0].attrs.get("baseline")
        write_json_report(json_path, result.to_dict(), command=f"baseline {name}")


def _summary(result: BaselineResult, camera: int | None) -> None:
    title = f"felt baseline {result.attrs.get('baseline')}"
    if camera is not None:
        title = f"{title}: camera {camera}"
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    table.add_row("store", result.target)
    table.add_row("key", f"data/{result.key}  ({result.n_rows:,} rows)")
    for name in ("train_store", "train_frames", "mean_cosine_similarity"):
        if name in result.attrs:
            table.add_row(name.replace("_", " "), str(result.attrs[name]))
    Console(highlight=False).print(table)


def _parse_cameras(text: str | None) -> tuple[int, ...] | None:
    from feltcli.base.cameras import parse_cameras

    if text is None:
        return None
    try:
        return parse_cameras(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--cameras") from None


@contextmanager
def _json_output(json_path: Path | None, overwrite: bool, stores: list[Path], command: str) -> Iterator[None]:
    """The ``--json`` path checked, and its write lock held for the run (one writer per file)."""
    from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock

    if json_path is not None:
        check_no_overlap(json_path, stores, what="--json path")
    with json_report_lock(json_path, command):
        check_json_report(json_path, allowed=overwrite)
        yield


KEY_HELP = "Prediction key to write in TARGET (default: {}). Refused if it exists, unless --overwrite."
TACTILE_HELP = "Tactile key of the training store (and shape reference)."
JSON_HELP = "Write what was done as JSON here."
CAMERAS_HELP = (
    "Wrist cameras to predict for, e.g. 0,1: cameraN_rgb → cameraN_tactile_pred_* "
    "(keys named camera0_* are renamed per camera). \\[default: every camera with tactile{}]"
)


def _cameras_option(where: str) -> typer.models.OptionInfo:
    return typer.Option(None, "--cameras", help=CAMERAS_HELP.format(where), show_default=False)


@baseline_app.command("nn", cls=FeltCommand)
def nn(
    train: Path = typer.Argument(
        ..., help="Training store: camera0_rgb frames and their tactile images.", show_default=False
    ),
    target: Path = typer.Argument(
        ..., help="Store to predict for (its camera0_rgb); gets the new key.", show_default=False
    ),
    encoder_weights: Path | None = typer.Option(
        None,
        "--encoder-weights",
        help="DINOv2 weights: Meta dinov2_vitb14_pretrain.pth or a facebook/dinov2-base folder.",
        show_default=False,
    ),
    checkpoint: Path | None = typer.Option(
        None,
        "--checkpoint",
        help="Use the encoder inside a felt train checkpoint instead.",
        show_default=False,
    ),
    encoder_size: str = typer.Option(
        "vitb14", "--encoder-size", help="Preset of --encoder-weights: vitb14 or tiny."
    ),
    key: str | None = typer.Option(
        None, "--key", help=KEY_HELP.format(BASELINE_KEYS["nn"]), show_default=False
    ),
    cameras: str | None = _cameras_option(" in TRAIN"),
    rgb_key: str = typer.Option(DEFAULT_RGB_KEY, "--rgb-key", help="RGB key in both stores."),
    tactile_key: str = typer.Option(DEFAULT_TACTILE_KEY, "--tactile-key", help=TACTILE_HELP),
    batch_size: int = typer.Option(64, "--batch-size", "-b", help="Frames per encoder call."),
    device: str = typer.Option(
        "auto", "--device", help="auto (a GPU when there is one), cpu, cuda or cuda:N."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing prediction key / JSON file."
    ),
    json_path: Path | None = typer.Option(None, "--json", help=JSON_HELP, show_default=False),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Nearest-neighbour retrieval: each TARGET frame gets the tactile image of the most similar TRAIN frame.

    Similarity: cosine of mean-pooled, L2-normalised tokens of a frozen encoder,
    DINOv2 (--encoder-weights dinov2_vitb14_pretrain.pth) or a felt train checkpoint's (--checkpoint).

    [bold]Example:[/bold] felt baseline nn train.zarr test.zarr --checkpoint runs/tiny/best.pt
    """
    from feltcli.eval.baseline_cameras import nearest_neighbour_cameras_from_encoder

    camera_list = _parse_cameras(cameras)
    with _json_output(json_path, overwrite, [train, target], "felt baseline nn"):
        with _progress(quiet) as progress:
            result = nearest_neighbour_cameras_from_encoder(
                train,
                target,
                cameras=camera_list,
                encoder_weights=encoder_weights,
                checkpoint=checkpoint,
                encoder_size=encoder_size,
                device=device,
                key=key,
                rgb_key=rgb_key,
                tactile_key=tactile_key,
                batch_rows=batch_size,
                overwrite=overwrite,
                progress=progress,
                on_camera=progress.next_camera,
            )
        _summaries(result, json_path)


@baseline_app.command("zeros", cls=FeltCommand)
def zeros(
    target: Path = typer.Argument(..., help="Store to predict for; gets the new key.", show_default=False),
    key: str | None = typer.Option(
        None, "--key", help=KEY_HELP.format(BASELINE_KEYS["zeros"]), show_default=False
    ),
    cameras: str | None = _cameras_option(" in TARGET"),
    tactile_key: str = typer.Option(
        DEFAULT_TACTILE_KEY, "--tactile-key", help="Row-shape reference (else 12x64)."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing prediction key / JSON file."
    ),
    json_path: Path | None = typer.Option(None, "--json", help=JSON_HELP, show_default=False),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """All-zero tactile prediction for every frame (the paper's "Zero Tactile").

    [bold]Example:[/bold] felt baseline zeros test.zarr
    """
    from feltcli.eval.baseline_cameras import zeros_cameras

    camera_list = _parse_cameras(cameras)
    with _json_output(json_path, overwrite, [target], "felt baseline zeros"):
        with _progress(quiet) as progress:
            result = zeros_cameras(
                target,
                cameras=camera_list,
                key=key,
                tactile_key=tactile_key,
                overwrite=overwrite,
                progress=progress,
                on_camera=progress.next_camera,
            )
        _summaries(result, json_path)


@baseline_app.command("mean-train-frame", cls=FeltCommand)
def mean_train_frame(
    train: Path = typer.Argument(
        ..., help="Training store whose tactile frames are averaged.", show_default=False
    ),
    target: Path = typer.Argument(..., help="Store to predict for; gets the new key.", show_default=False),
    key: str | None = typer.Option(
        None, "--key", help=KEY_HELP.format(BASELINE_KEYS["mean-train-frame"]), show_default=False
    ),
    cameras: str | None = _cameras_option(" in TRAIN"),
    tactile_key: str = typer.Option(DEFAULT_TACTILE_KEY, "--tactile-key", help=TACTILE_HELP),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing prediction key / JSON file."
    ),
    json_path: Path | None = typer.Option(None, "--json", help=JSON_HELP, show_default=False),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """The per-cell mean of all training tactile frames, predicted for every frame.

    [bold]Example:[/bold] felt baseline mean-train-frame train.zarr test.zarr
    """
    from feltcli.eval.baseline_cameras import mean_train_frame_cameras

    camera_list = _parse_cameras(cameras)
    with _json_output(json_path, overwrite, [train, target], "felt baseline mean-train-frame"):
        with _progress(quiet) as progress:
            result = mean_train_frame_cameras(
                train,
                target,
                cameras=camera_list,
                key=key,
                tactile_key=tactile_key,
                overwrite=overwrite,
                progress=progress,
                on_camera=progress.next_camera,
            )
        _summaries(result, json_path)


def register(app: typer.Typer) -> None:
    app.add_typer(baseline_app, name="baseline")
