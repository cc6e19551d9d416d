"""Inputs recognised by kind before any work, and refused with what they are and the command that
takes them; no library's exception text as the reason (issue 27, case 3)."""

from __future__ import annotations

import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import InputError
from feltcli.cli import main
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.input_kind import input_kind, require_kind
from feltcli.store.replay_buffer import ReplayBuffer, zip_folder_store


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(args)
    out, err = capsys.readouterr()
    return int(info.value.code or 0), out, " ".join(err.split())


@pytest.fixture
def places(tmp_path: Path) -> dict[str, Path]:
    """One of each kind: a store (folder and zip), a raw folder, a run folder, a runs folder, files."""
    store = tmp_path / "out.zarr"
    rng = np.random.default_rng(0)
    with ReplayBuffer.create(store) as rb:
        for e in range(2):
            rb.add_episode(
                {
                    "camera0_rgb": rng.integers(0, 255, (6, 16, 16, 3), dtype=np.uint8),
                    "camera0_tactile": rng.random((6, 12, 64), dtype=np.float32),
                    "timestamp": 100.0 * e + np.arange(6) / 15,
                },
                name=f"demo_{e}",
            )
    zipped = zip_folder_store(store, tmp_path / "out.zarr.zip") or tmp_path / "out.zarr.zip"
    raw = tmp_path / "raw"
    for name in ("episode_000", "episode_001"):
        (raw / name).mkdir(parents=True)
        (raw / name / "rgb.mp4").write_bytes(b"")
    run_dir = tmp_path / "exp" / "run1"
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text("{}")
    (run_dir / "best.pt").write_bytes(b"")
    (tmp_path / "exp" / "latest").symlink_to("run1")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(bytes(range(256)) * 8)
    return {"store": store, "zip": Path(zipped), "raw": raw, "run": run_dir, "runs": tmp_path / "exp",
            "corrupt": corrupt, "nothing": tmp_path / "nothing"}  # fmt: skip


def test_each_kind_is_recognised_from_its_file_names(places: dict[str, Path]) -> None:
    kinds = {name: input_kind(path) for name, path in places.items()}
    assert kinds == {"store": "replay_buffer", "zip": "replay_buffer", "raw": "raw", "run": "run",
                     "runs": "runs", "corrupt": "checkpoint", "nothing": "missing"}  # fmt: skip
    (places["raw"] / "episode_000" / "rgb.mp4").unlink()  # one episode with a video is enough
    assert input_kind(places["raw"]) == "raw"


def test_sync_of_a_replay_buffer_says_what_it_is_before_taking_data_and_meta_as_episodes(
    places: dict[str, Path], tmp_path: Path, capsys
) -> None:
    # was: `data │ rejected │ … missing tactile.json`
    code, out, err = run(["sync", str(places["store"]), str(tmp_path / "x.zarr")], capsys)
    assert code == 2 and "is a replay buffer, not a raw-data folder" in err
    assert "data" not in out and not (tmp_path / "x.zarr").exists()


def test_train_on_a_raw_folder_names_felt_sync_not_a_zarr_exception(
    places: dict[str, Path], tmp_path: Path, capsys
) -> None:
    # was: `not a readable Zarr store (GroupNotFoundError: No group found in store LocalStore(...))`
    code, _, err = run(["train", str(places["raw"]), "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and "is a raw-data folder, not a replay buffer or a LeRobot dataset" in err
    assert f"felt sync {places['raw']} OUT.zarr" in err and "GroupNotFoundError" not in err


def test_a_folder_that_is_no_store_is_refused_without_zarrs_words(tmp_path: Path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    code, _, err = run(["train", str(tmp_path / "empty"), "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and "not a readable Zarr store" in err
    assert "Error:" not in err and "LocalStore" not in err


def test_a_run_folder_as_checkpoint_says_pass_its_best_pt(places: dict[str, Path], capsys) -> None:
    # was: `--checkpoint run` → `no such checkpoint file`
    code, _, err = run(
        ["augment", str(places["store"]), "--key", "x", "--checkpoint", str(places["run"])], capsys
    )
    assert code == 2 and f"is a run folder: pass {places['run']}/best.pt" in err
    code, _, err = run(
        ["augment", str(places["store"]), "--key", "x", "--checkpoint", str(places["runs"])], capsys
    )
    assert code == 2 and f"pass {places['runs']}/latest/best.pt (or --runs-dir {places['runs']})" in err


def test_a_corrupt_checkpoint_is_refused_without_torchs_exception_text(
    places: dict[str, Path], capsys
) -> None:
    # was: `not a readable torch checkpoint (KeyError: 174812789)`
    code, _, err = run(
        ["augment", str(places["store"]), "--key", "x", "--checkpoint", str(places["corrupt"])], capsys
    )
    assert code == 2 and "not a readable torch checkpoint: truncated, damaged or not a torch file" in err
    assert "Error" not in err.replace("error:", "")


def test_a_run_folder_given_as_training_data_says_what_it_is(
    places: dict[str, Path], tmp_path: Path, capsys
) -> None:
    code, _, err = run(["train", str(places["run"]), "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and "is a felt train run folder" in err and "best.pt" in err


def test_inspect_describes_a_lerobot_dataset_felt_exported(
    places: dict[str, Path], tmp_path: Path, capsys
) -> None:
    # was: `felt inspect lr_out` → `not a Zarr store`
    store = tmp_path / "timed.zarr"
    shutil.copytree(places["store"], store)
    lerobot = tmp_path / "lr_out"
    export_lerobot(store, lerobot, ExportConfig(vcodec="h264", crf=4, block_rows=5, state_keys=()))
    code, out, _ = run(["inspect", str(lerobot)], capsys)
    text = " ".join(out.split())
    assert code == 0 and "LeRobot v3.0" in text and "2 (12 frames;" in text
    assert "observation.tactile.camera0" in out and "12×64" in out
    code, out, _ = run(["inspect", str(places["raw"])], capsys)
    assert code == 2


def test_the_advice_quotes_paths_with_spaces_for_the_shell(tmp_path: Path) -> None:
    raw = tmp_path / "my raw"
    (raw / "ep 0").mkdir(parents=True)
    (raw / "ep 0" / "rgb.mp4").write_bytes(b"")
    with pytest.raises(InputError) as refused:
        require_kind(raw, ("replay_buffer",), "a replay buffer")
    command = refused.value.problem.rpartition(": ")[2]
    assert shlex.split(command) == ["felt", "sync", str(raw), "OUT.zarr"]
    run = tmp_path / "my run"
    run.mkdir()
    (run / "best.pt").write_bytes(b"")
    (run / "config.json").write_text("{}")
    assert input_kind(run) == "run"
    with pytest.raises(InputError) as refused:
        require_kind(run, ("checkpoint",), "a checkpoint file")
    assert refused.value.problem.endswith(f"pass its checkpoint, {shlex.quote(f'{run}/best.pt')}")


NOT_RAW = "is a replay buffer, not a raw-data folder"
NOT_STORE = "is a raw-data folder, not a replay buffer"


@pytest.mark.parametrize(
    ("command", "expected"),
    [
        (lambda p, t: ["latency", str(p["store"])], NOT_RAW),
        (lambda p, t: ["select", str(p["raw"]), str(t / "x.zarr")], NOT_STORE),
        (lambda p, t: ["export", "lerobot", str(p["raw"]), str(t / "y")], NOT_STORE),
        (lambda p, t: ["merge", str(p["store"]), str(p["raw"]), str(t / "m.zarr")], NOT_STORE),
    ],
    ids=["latency-store", "select-raw", "export-raw", "merge-raw"],
)
def test_every_command_names_the_kind_it_was_given(
    places: dict[str, Path], tmp_path: Path, capsys, command, expected: str
) -> None:
    # issue 38: latency took a store's data/ and meta/ for episodes; select / export / merge said
    # "not a readable Zarr store" of a raw folder
    code, _, err = run(command(places, tmp_path), capsys)
    assert code == 2
    assert expected in err and ": felt " in err  # and the command that takes it
    assert "Zarr" not in err and "missing tactile" not in err
    assert not (tmp_path / "x.zarr").exists() and not (tmp_path / "y").exists()
