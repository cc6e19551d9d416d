"""One writer per file: `felt view`'s video or sheet, `felt metrics --report`'s folder, every `--json` file.

A second run naming a file another felt process is writing is refused at once (exit code 2, one
line naming the holder) and writes nothing; a lock left by a killed process is taken over with a
note; reading a store another process is writing needs no lock.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from feltcli.base.outputs import json_report_lock
from feltcli.base.write_lock import lock_path
from helpers.cli import run_felt
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint
from helpers.tactile_stores import add_prediction_key, noisy_prediction, synthetic_tactile, write_store
from helpers.write_locks import held_by_another_process, start_holder

PRED_KEY = "camera0_tactile_pred"
METRICS = ["--pred-key", PRED_KEY, "--no-lpips", "--bootstrap", "0", "-q"]
AUGMENT = ["--mode", "latent", "--device", "cpu", "-q"]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("locks")
    rng = np.random.default_rng(0)
    tactile = [synthetic_tactile(n, rng) for n in (6, 5)]
    rgb = [rng.integers(0, 255, (len(t), 32, 32, 3), dtype=np.uint8) for t in tactile]
    stamps = [np.arange(len(t), dtype=np.float64) / 10 for t in tactile]
    store = write_store(root / "s.zarr", tactile, rgb_episodes=rgb, timestamps=stamps)
    add_prediction_key(store, PRED_KEY, noisy_prediction(np.concatenate(tactile), rng))
    checkpoint = make_checkpoint(root / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR)
    return SimpleNamespace(root=root, store=store, checkpoint=checkpoint)


def json_commands(d: SimpleNamespace, out: Path) -> dict[str, list[str]]:
    """Each command that writes a ``--json`` report, writing it to ``out`` (and the rest beside it)."""
    s, new = str(d.store), out.parent
    return {
        "metrics": ["metrics", s, s, *METRICS, "--json", str(out)],
        "inspect": ["inspect", s, "--json", str(out)],
        "latency": ["latency", str(new / "raw"), "-q", "--json", str(out)],
        "sync": ["sync", str(new / "raw"), str(new / "o.zarr"), "-q", "--json", str(out)],
        "select": ["select", s, str(new / "sel.zarr"), "--episodes", "0", "-q", "--json", str(out)],
        "merge": ["merge", s, s, str(new / "m.zarr"), "--prefix-names", "-q", "--json", str(out)],
        "baseline zeros": ["baseline", "zeros", s, "--key", "z", "-q", "--json", str(out)],
        "export lerobot": ["export", "lerobot", s, str(new / "lr"), "-q", "--json", str(out)],
        "augment": [
            "augment",
            s,
            "--output",
            str(new / "a.zarr"),
            "--checkpoint",
            str(d.checkpoint),
            *AUGMENT,
        ]
        + ["--json", str(out)],
        "train": ["train", s, "--out", str(new / "run"), "--preset", "tiny", "-q", "--json", str(out)],
    }


JSON_COMMANDS = list(json_commands(SimpleNamespace(store=Path(), checkpoint=Path()), Path("/j.json")))


@pytest.mark.parametrize("command", JSON_COMMANDS)
def test_a_json_report_another_felt_process_is_writing_is_refused_at_once(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    out = tmp_path / "report.json"
    with held_by_another_process(out, "felt metrics") as holder:
        code, stdout, err = run_felt(json_commands(data, out)[command], capsys)
        assert lock_path(out).exists()  # the holder's lock is left alone
    assert code == 2, err
    assert "Traceback" not in err and err.count("error:") == 1
    assert f"{out}: is being written by felt metrics (pid {holder.pid}, started " in err
    assert "wait for it or stop it" in err
    assert stdout == ""  # refused before any work: no table
    # nothing written (no store, no run folder): only the lock the killed holder left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json.lock"]


def test_metrics_json_left_locked_by_a_killed_run_is_taken_over_with_a_note(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.json"
    holder = start_holder(out, "felt metrics")
    os.kill(holder.pid, signal.SIGKILL)  # kill -9: its lock file stays
    holder.wait()
    args = ["metrics", str(data.store), str(data.store), *METRICS, "--json", str(out)]
    code, _, err = run_felt(args, capsys)
    assert code == 0, err
    assert f"note: {out}: taking over the write lock left by felt metrics (pid {holder.pid}, " in err
    assert out.is_file() and not lock_path(out).exists()


def view_and_report_commands(d: SimpleNamespace, tmp: Path) -> dict[str, tuple[list[str], Path]]:
    """``felt view`` (MP4, PNG, its default name) and ``felt metrics --report``, with the path each writes."""
    s = str(d.store)
    return {
        "view": (["view", s, "-o", str(tmp / "v.mp4"), "-q"], tmp / "v.mp4"),
        "view --png": (["view", s, "--png", str(tmp / "v.png"), "-q"], tmp / "v.png"),
        "view, default name": (["view", s, "-q"], Path("s_episode0.mp4")),
        "metrics --report": (["metrics", s, s, *METRICS, "--report", str(tmp / "rep")], tmp / "rep"),
    }


VIEW_AND_REPORT = list(view_and_report_commands(SimpleNamespace(store=Path()), Path()))


@pytest.mark.parametrize("command", VIEW_AND_REPORT)
def test_a_view_or_report_another_felt_process_is_writing_is_refused_then_written_once_it_is_gone(
    data: SimpleNamespace,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
) -> None:
    monkeypatch.chdir(tmp_path)  # the default name lands here
    args, shown = view_and_report_commands(data, tmp_path)[command]
    out = tmp_path / shown  # the default name is relative: the message names it so
    with held_by_another_process(out, "felt view") as holder:
        code, _, err = run_felt(args, capsys)
    assert code == 2, err
    assert err.startswith(f"error: {shown}: is being written by felt view (pid {holder.pid}, "), err
    assert not out.exists()
    code, _, err = run_felt(args, capsys)  # the writer gone: written, and no lock left
    assert code == 0, err
    assert out.exists() and not lock_path(out).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


def test_reading_a_store_another_felt_process_is_writing_needs_no_lock(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Readers are unaffected: metrics, inspect and view read a store whose write lock is held, as
    they do when nobody holds it."""
    s = str(data.store)
    commands = [
        ["metrics", s, s, *METRICS, "--json", str(tmp_path / "m.json"), "--overwrite"],
        ["inspect", s],
        ["view", s, "--png", str(tmp_path / "v.png"), "-q", "--overwrite"],
    ]
    alone = [run_felt(args, capsys) for args in commands]
    assert [code for code, _, _ in alone] == [0, 1, 0]  # inspect: this bare store fails a loader check
    with held_by_another_process(data.store, "felt augment"):
        held = [run_felt(args, capsys) for args in commands]
    assert [code for code, _, _ in held] == [0, 1, 0]
    assert held[1][1] == alone[1][1]  # inspect's whole report, the same
    assert not any("is being written" in err for _, _, err in held)
    assert (tmp_path / "m.json").is_file() and (tmp_path / "v.png").is_file()


def test_json_report_lock_takes_none_for_stdout_or_no_report(tmp_path: Path) -> None:
    with json_report_lock(None, "felt metrics"), json_report_lock("-", "felt metrics"):
        assert not Path("-.lock").exists() and not lock_path("-").exists()
    with json_report_lock(tmp_path / "r.json", "felt metrics"):
        assert lock_path(tmp_path / "r.json") == tmp_path / "r.json.lock"
        assert (tmp_path / "r.json.lock").is_file()
    assert sorted(tmp_path.iterdir()) == []


def test_inspect_fix_of_a_store_another_felt_process_is_writing_is_refused_and_plain_inspect_is_not(
    data: SimpleNamespace, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--fix` rewrites the store's metadata: a writer, refused while another holds the store."""
    s = str(data.store)
    with held_by_another_process(data.store, "felt sync") as holder:
        code, stdout, err = run_felt(["inspect", s, "--fix"], capsys)
        assert code == 2 and stdout == ""
        assert f"{data.store}: is being written by felt sync (pid {holder.pid}, " in err
        code, _, err = run_felt(["inspect", s], capsys)
        assert code == 1 and "is being written" not in err  # the reader: as without the lock
    code, _, err = run_felt(["inspect", s, "--fix"], capsys)
    assert code == 1 and "is being written" not in err and not lock_path(data.store).exists()
