"""A full disk and an output that cannot be written, in every command that writes: one line, no traceback.

A full disk (writes monkeypatched to raise ENOSPC at a chosen point) is one line naming the output,
the space free and the command that continues, exit code 1; after the patch is gone, the printed
command finishes the run to the same bytes as an undisturbed run. A read-only output folder (the
writes under it monkeypatched to raise EROFS: the tests run as root, where a chmod stops nothing) is
one line naming the path and the cause, exit code 2. A failure in a worker thread is told by its cause.
"""

from __future__ import annotations

import builtins
import dataclasses
import errno
import hashlib
import io
import json
import os
import shlex
import shutil
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from feltcli.base import disk_space
from feltcli.cli import main
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.store import chunk_writer
from feltcli.store.key_staging import KeyWriter
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint
from helpers.synthetic_tactile import micro_config

RAW = DemoConfig(n_episodes=2, duration_s=1.0, width=160, height=120, seed=4)
SYNC = ["--size", "32", "--workers", "1", "-q"]
AUGMENT = ["--mode", "latent", "--device", "cpu", "--batch-size", "16", "--chunk-rows", "16", "-q"]


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(args)
    captured = capsys.readouterr()
    return int(info.value.code or 0), captured.out, captured.err


def one_line(err: str) -> str:
    """The only line of ``err``: an "error:" line, and no traceback."""
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert "Traceback" not in err and len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0][len("error: ") :]


def digest(folder: Path, *, skip: tuple[str, ...] = (".zattrs",)) -> dict[str, str]:
    """sha256 of every file under ``folder`` but those named ``skip`` at its top (run timings)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and str(p.relative_to(folder)) not in skip
    }


def continue_args(line: str) -> list[str]:
    """The arguments of the command a disk-full line says to run."""
    command = line.split("then run ", 1)[1]
    args = shlex.split(command)
    assert args[0] == "felt"
    return args[1:]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("outputs")
    raw = root / "raw"
    generate_raw_dataset(raw, RAW)
    store = root / "store.zarr"
    with pytest.raises(SystemExit) as info:
        main(["sync", str(raw), str(store), *SYNC])
    assert info.value.code in (0, None)
    other = root / "other.zarr"
    shutil.copytree(store, other)
    pred = root / "pred.zarr"
    shutil.copytree(store, pred)
    with pytest.raises(SystemExit):
        main(["baseline", "zeros", str(pred), "-q"])
    checkpoint = make_checkpoint(root / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR)
    config = micro_config()
    toml = root / "micro.toml"
    lines = []
    for section in ("encoder", "generator"):
        lines.append(f"[{section}]")
        for key, value in getattr(config, section).to_dict().items():
            lines.append(f"{key} = {json.dumps(list(value) if isinstance(value, tuple) else value)}")
    toml.write_text("\n".join([*lines, "[train]", "num_workers = 0"]) + "\n")
    return SimpleNamespace(
        root=root, raw=raw, store=store, other=other, pred=pred, checkpoint=checkpoint, toml=toml
    )


def fail_on_call(monkeypatch: pytest.MonkeyPatch, owner: Any, name: str, call: int, code: int) -> None:
    """``owner.name`` raises ``OSError(code)`` on its ``call``-th call (the earlier ones write)."""
    original = getattr(owner, name)
    calls = [0]

    def failing(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] >= call:
            raise OSError(code, os.strerror(code))
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, failing)


# ---------------------------------------------------------------------------------- a full disk
def test_sync_into_a_full_disk_says_so_in_one_line_and_resume_gives_the_undisturbed_bytes(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.zarr"
    with pytest.MonkeyPatch.context() as mp:
        fail_on_call(mp, chunk_writer, "_write_file", 12, errno.ENOSPC)
        code, _, err = run(["sync", str(data.raw), str(out), *SYNC], capsys)
    line = one_line(err)
    assert code == 1
    assert line.startswith(f"{out}: the disk is full (") and " free" in line
    assert "nothing already written is lost" in line
    args = continue_args(line)
    assert args == ["sync", str(data.raw), str(out), *SYNC, "--resume"]
    assert not list(tmp_path.glob(".out.zarr.sync-spill-*"))  # no spill or session folder left
    code, _, err = run(args, capsys)
    assert code == 0, err
    assert digest(out) == digest(data.store)


def test_a_warning_before_a_sync_larger_than_the_free_space(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(disk_space, "free_bytes", lambda path: 10_000)
    code, _, err = run(["sync", str(data.raw), str(tmp_path / "out.zarr"), *SYNC], capsys)
    assert code == 0
    warning = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "needs about" in warning[0] and "but only 10.0 kB is free" in warning[0], err


@pytest.mark.parametrize("command", ["merge", "select", "augment"])
def test_a_warning_before_a_merge_select_or_augment_larger_than_the_free_space(
    data: SimpleNamespace,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
) -> None:
    store = tmp_path / "s.zarr"
    shutil.copytree(data.store, store)
    args = {
        "merge": [
            "merge",
            str(data.store),
            str(data.other),
            str(tmp_path / "m.zarr"),
            "--prefix-names",
            "-q",
        ],
        "select": ["select", str(data.store), str(tmp_path / "s2.zarr"), "--episodes", "0", "-q"],
        "augment": ["augment", str(store), "--checkpoint", str(data.checkpoint), *AUGMENT],
    }[command]
    monkeypatch.setattr(disk_space, "free_bytes", lambda path: 1_000)
    code, _, err = run(args, capsys)
    assert code == 0, err
    warning = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "needs about" in warning[0] and "but only 1.0 kB is free" in warning[0], err


@pytest.mark.parametrize("command", ["export", "train"])
def test_a_warning_before_an_export_or_a_training_run_larger_than_the_free_space(
    data: SimpleNamespace,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
) -> None:
    args = {
        "export": ["export", "lerobot", str(data.store), str(tmp_path / "lr"), "-q"],
        "train": ["train", str(data.store), "--out", str(tmp_path / "run"), "--config", str(data.toml)]
        + ["--max-steps", "1", "-q"],
    }[command]
    monkeypatch.setattr(disk_space, "free_bytes", lambda path: 1_000)
    code, _, err = run(args, capsys)
    assert code == 0, err
    warning = [line for line in err.splitlines() if line.startswith("warning:")]
    what = "exporting 2 episodes (" if command == "export" else "training (3 checkpoints) needs about"
    assert len(warning) == 1 and what in warning[0] and "but only 1.0 kB is free" in warning[0], err


def test_the_free_space_estimates_of_export_and_train_bound_what_they_write(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Export's estimate is at least the dataset it writes; train's is three checkpoints, each
    within 15% of the ``last.pt`` it writes (the estimate counts tensor bytes; torch's file adds a
    record per tensor, 9% of this micro model's checkpoint, nothing for a real one; AdamW's moments
    left out would be 50% off)."""
    from feltcli.lerobot import export
    from feltcli.train import loop

    estimates: dict[str, int] = {}
    for module in (export, loop):
        original = module.check_free_space

        def recording(path: Any, needed: int, *, what: str, _original: Any = original) -> Any:
            estimates[what.split()[0]] = needed
            return _original(path, needed, what=what)

        monkeypatch.setattr(module, "check_free_space", recording)
    out, run_dir = tmp_path / "lr", tmp_path / "run"
    assert run(["export", "lerobot", str(data.store), str(out), "-q"], capsys)[0] == 0
    args = ["train", str(data.store), "--out", str(run_dir), "--config", str(data.toml), "--max-steps", "1"]
    assert run([*args, "-q"], capsys)[0] == 0
    written = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    assert written <= estimates["exporting"]
    checkpoint = (run_dir / "last.pt").stat().st_size
    assert abs(estimates["training"] / 3 - checkpoint) <= 0.15 * checkpoint, (estimates, checkpoint)


def test_augment_into_a_full_disk_leaves_the_old_keys_and_resume_gives_the_undisturbed_key(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    disturbed, undisturbed = tmp_path / "a.zarr", tmp_path / "b.zarr"
    shutil.copytree(data.store, disturbed)
    shutil.copytree(data.store, undisturbed)
    before = digest(disturbed / "data")
    args = ["augment", str(disturbed), "--checkpoint", str(data.checkpoint), *AUGMENT]
    with pytest.MonkeyPatch.context() as mp:
        fail_on_call(mp, KeyWriter, "append", 3, errno.ENOSPC)  # in augment's writer thread
        code, _, err = run(args, capsys)
    line = one_line(err)
    assert code == 1 and line.startswith(f"{disturbed}: the disk is full (")
    assert digest(disturbed / "data") == before  # the new key is staged, the old ones untouched
    assert continue_args(line) == [*args, "--resume"]
    assert run(continue_args(line), capsys)[0] == 0
    assert run(["augment", str(undisturbed), "--checkpoint", str(data.checkpoint), *AUGMENT], capsys)[0] == 0
    key = "data/camera0_tactile_latent"
    assert digest(disturbed / key) == digest(undisturbed / key)


@pytest.mark.parametrize("command", ["merge", "select"])
def test_merge_and_select_into_a_full_disk_resume_to_the_undisturbed_bytes(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    def args(out: Path) -> list[str]:
        if command == "merge":
            return ["merge", str(data.store), str(data.other), str(out), "--prefix-names", "-q"]
        return ["select", str(data.store), str(out), "--episodes", "1", "-q"]

    out, reference = tmp_path / "out.zarr", tmp_path / "ref.zarr"
    with pytest.MonkeyPatch.context() as mp:
        fail_on_call(mp, chunk_writer, "_copy_file", 3, errno.ENOSPC)
        fail_on_call(mp, chunk_writer, "_write_file", 3, errno.ENOSPC)
        code, _, err = run(args(out), capsys)
    line = one_line(err)
    assert code == 1 and line.startswith(f"{out}: the disk is full (")
    assert continue_args(line) == [*args(out), "--resume"]
    assert run(continue_args(line), capsys)[0] == 0
    assert run(args(reference), capsys)[0] == 0
    assert digest(out) == digest(reference)


def test_baseline_on_a_full_disk_leaves_no_partial_key_so_the_printed_command_runs(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "s.zarr"
    shutil.copytree(data.store, store)
    with pytest.MonkeyPatch.context() as mp:
        fail_on_call(mp, KeyWriter, "append", 1, errno.ENOSPC)
        code, _, err = run(["baseline", "zeros", str(store), "-q"], capsys)
    line = one_line(err)
    assert code == 1 and line.startswith(f"{store}: the disk is full (")
    assert continue_args(line) == ["baseline", "zeros", str(store), "-q"]  # it has no --resume
    assert not (store / "feltcli_staging" / "camera0_tactile_pred_zeros").exists()
    assert run(continue_args(line), capsys)[0] == 0


def test_metrics_json_on_a_full_disk_names_the_report(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    original = Path.write_text

    def write_text(self: Path, *args: Any, **kwargs: Any) -> int:
        if self.name.endswith(".tmp"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", write_text)
    report = tmp_path / "m.json"
    args = ["metrics", str(data.pred), str(data.pred), "--pred-key", "camera0_tactile_pred_zeros"]
    code, _, err = run([*args, "--no-lpips", "-q", "--json", str(report)], capsys)
    line = one_line(err)
    assert code == 1 and line.startswith(f"{report}: the disk is full (")
    assert not report.exists() and not list(tmp_path.glob(".m.json.*"))


# ---------------------------------------------------------------------------- a read-only folder
def read_only(monkeypatch: pytest.MonkeyPatch, folder: Path) -> None:
    """Every write under ``folder`` raises EROFS, as on a file system mounted read-only."""
    inside = str(folder.resolve()) + os.sep

    def under(path: Any) -> bool:
        return isinstance(path, (str, os.PathLike)) and os.path.abspath(os.fspath(path)).startswith(inside)

    def refuse(path: Any) -> None:
        raise OSError(errno.EROFS, "Read-only file system", os.fspath(path))

    def guard(original: Callable[..., Any], writes: Callable[..., bool]) -> Callable[..., Any]:
        def guarded(path: Any, *args: Any, **kwargs: Any) -> Any:
            if under(path) and writes(*args, **kwargs):
                refuse(path)
            return original(path, *args, **kwargs)

        return guarded

    def write_mode(mode: str = "r", *args: Any, **kwargs: Any) -> bool:
        return any(c in mode for c in "wax+")

    def write_flags(flags: int, *args: Any, **kwargs: Any) -> bool:
        return bool(flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT))

    monkeypatch.setattr(builtins, "open", guard(builtins.open, write_mode))
    monkeypatch.setattr(io, "open", guard(io.open, write_mode))
    monkeypatch.setattr(os, "open", guard(os.open, write_flags))
    monkeypatch.setattr(os, "mkdir", guard(os.mkdir, lambda *a, **k: True))
    for name in ("replace", "rename"):
        original = getattr(os, name)
        monkeypatch.setattr(
            os,
            name,
            lambda src, dst, *a, _o=original, **k: refuse(dst) if under(dst) else _o(src, dst, *a, **k),
        )


def writing_commands(d: SimpleNamespace, ro: Path) -> dict[str, list[str]]:
    """Each writing command with its output in the read-only folder ``ro`` (a new folder there)."""
    new = ro / "new"
    return {
        "sync": ["sync", str(d.raw), str(new / "o.zarr"), *SYNC],
        "select": ["select", str(d.store), str(new / "s.zarr"), "--episodes", "0", "-q"],
        "merge": ["merge", str(d.store), str(d.other), str(new / "m.zarr"), "--prefix-names", "-q"],
        "export": ["export", "lerobot", str(d.store), str(new / "lr"), "-q"],
        "baseline": ["baseline", "zeros", str(ro / "s.zarr"), "-q"],
        "augment": ["augment", str(ro / "s.zarr"), "--checkpoint", str(d.checkpoint), *AUGMENT],
        "train": ["train", str(d.store), "--out", str(new / "run"), "--config", str(d.toml), "-q"],
        "metrics --json": [
            "metrics",
            str(d.pred),
            str(d.pred),
            "--pred-key",
            "camera0_tactile_pred_zeros",
            "--no-lpips",
            "-q",
            "--json",
            str(new / "m.json"),
        ],  # fmt: skip
        "metrics --report": [
            "metrics",
            str(d.pred),
            str(d.pred),
            "--pred-key",
            "camera0_tactile_pred_zeros",
            "--no-lpips",
            "-q",
            "--report",
            str(new / "rep"),
        ],  # fmt: skip
        "view": ["view", str(d.store), "-o", str(new / "v.mp4"), "-q"],
        "view --png": ["view", str(d.store), "--png", str(new / "v.png"), "-q"],
        "latency --json": ["latency", str(d.raw), "--json", str(new / "l.json"), "-q"],
        "inspect --json": ["inspect", str(d.store), "--json", str(new / "i.json")],
    }


COMMANDS = list(writing_commands(SimpleNamespace(**dict.fromkeys(
    ("raw", "store", "other", "pred", "checkpoint", "toml"), Path())), Path("/ro")))  # fmt: skip


@pytest.mark.parametrize("command", COMMANDS)
def test_a_read_only_output_folder_is_one_line_naming_the_path(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    shutil.copytree(data.store, ro / "s.zarr")  # a store on the read-only disk, for the keys added to it
    before = digest(ro)
    with pytest.MonkeyPatch.context() as mp:
        read_only(mp, ro)
        code, _, err = run(writing_commands(data, ro)[command], capsys)
    line = one_line(err)
    assert code == 2
    assert line.startswith(str(ro)) and line.endswith(": the file system is read-only"), line
    assert digest(ro) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="as root a chmod 0o555 folder is still writable")
def test_a_folder_without_write_permission_is_one_line(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        code, _, err = run(["sync", str(data.raw), str(folder / "o.zarr"), *SYNC], capsys)
    finally:
        folder.chmod(0o755)
    assert code == 2 and one_line(err).endswith("permission denied")


def test_an_output_below_a_file_names_the_file(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "afile").write_text("x")
    code, _, err = run(
        ["select", str(data.store), str(tmp_path / "afile" / "s.zarr"), "--episodes", "0"], capsys
    )
    # one line naming the file in the way (the write lock, taken first, meets it before the store)
    line = one_line(err)
    assert code == 2 and line.startswith(f"{tmp_path / 'afile'}") and "is a file" in line
    assert "Traceback" not in err


# --------------------------------------------------------------------------- a worker's failure
def test_a_failure_in_views_read_ahead_thread_is_told_by_its_cause(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import threading

    from feltcli.view import sources

    chunk = str(data.store / "data" / "camera0_rgb" / "0.0.0.0")
    threads: list[str] = []

    def unreadable(self: Any, rows: tuple[int, int]) -> Any:
        threads.append(threading.current_thread().name)
        raise PermissionError(errno.EACCES, "Permission denied", chunk)

    monkeypatch.setattr(sources._BlockRead, "__call__", unreadable)
    code, _, err = run(["view", str(data.store), "-o", str(tmp_path / "v.mp4"), "-q"], capsys)
    assert threads and threads[0].startswith("felt-view-read")  # it did fail in the worker thread
    assert code == 2 and one_line(err) == f"{chunk}: permission denied"
    assert "cannot schedule" not in err and not (tmp_path / "v.mp4").exists()


def test_a_full_disk_while_spilling_a_workers_block_leaves_no_spill_folder_and_resume_finishes(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from feltcli.sync import spill

    def full(*args: Any, **kwargs: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    # a long first episode and a short second one: the second worker gets ahead, its blocks spill
    raw = tmp_path / "raw"
    raw.mkdir()
    for name, duration_s in (("episode_000", 4.0), ("episode_001", 1.0)):
        generate_raw_dataset(tmp_path / name, dataclasses.replace(RAW, n_episodes=1, duration_s=duration_s))
        (tmp_path / name / "episode_000").rename(raw / name)
    monkeypatch.setattr(spill.pickle, "dump", full)  # the blocks of an episode ahead of the writer
    out = tmp_path / "out.zarr"
    args = ["sync", str(raw), str(out), "--size", "32", "--workers", "2", "--block-frames", "8", "-q"]
    code, _, err = run(args, capsys)
    monkeypatch.undo()
    if code == 0:  # the second worker never got ahead of the first: nothing was spilled
        pytest.skip("no block was spilled in this run")
    line = one_line(err)
    assert code == 1 and line.startswith(f"{out}: the disk is full (")
    assert not list(tmp_path.glob(".out.zarr.sync-spill-*"))
    assert run(continue_args(line), capsys)[0] == 0
    reference = tmp_path / "ref.zarr"
    assert run(["sync", str(raw), str(reference), *args[3:-1], "-q"], capsys)[0] == 0
    assert digest(out) == digest(reference)
