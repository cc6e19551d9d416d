"""`felt augment`: values equal to the model on the same frames, resume after Ctrl-C and kill -9, refusals."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from feltcli.augment.pipeline import BlockReader
from feltcli.augment.run import (
    AUGMENT_ATTR,
    AugmentConfig,
    AugmentProgress,
    augment_store,
    output_chunk_rows,
    resolve_checkpoint,
)
from feltcli.base.errors import CheckpointError, ConfigError, FeltError, InputError, StoreError
from feltcli.cli import main
from feltcli.model.checkpoint import update_latest
from feltcli.model.encoder import EncoderConfig, preprocess_images
from feltcli.model.generator import GeneratorConfig
from feltcli.model.inference import TactileGenerator
from feltcli.store.replay_buffer import KEY_STATE_ATTR, ReplayBuffer, zip_folder_store
from feltcli.train.loop import preset_config, train
from helpers import forked_felt
from helpers.augment_checks import assert_key_equals_an_uninterrupted_run
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, frames, make_checkpoint, make_store

TINY_FRAME = 112  # the tiny preset's encoder input: stored frames go in without a resize


def model_outputs(
    checkpoint: Path, rgb: np.ndarray, batch_size: int, precision: str = "fp32"
) -> dict[str, np.ndarray]:
    """The model called directly on stored frames, in the same batches, without the augment pipeline."""
    gen = TactileGenerator.from_checkpoint(checkpoint)
    parts: dict[str, list[np.ndarray]] = {"pressure": [], "latent": []}
    with torch.inference_mode():
        for lo in range(0, len(rgb), batch_size):
            out = gen.model(preprocess_images(rgb[lo : lo + batch_size], gen.input_size))
            parts["pressure"].append(out.pressure.numpy())
            parts["latent"].append(out.latent.numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(
        tmp_path_factory.mktemp("ck") / "best.pt", EncoderConfig.tiny(), GeneratorConfig.tiny()
    )


@pytest.fixture(scope="module")
def micro_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


@pytest.fixture
def store(tmp_path: Path) -> Path:
    return make_store(tmp_path / "vision_only.zarr", [13, 11], TINY_FRAME)


@pytest.fixture
def micro_store(tmp_path: Path) -> Path:
    """Frames at the micro model's input size, for the tests about the pipeline rather than the preset."""
    return make_store(tmp_path / "micro.zarr", [13, 11], MICRO_ENCODER.img_size)


def test_tactile_mode_writes_the_models_pressure_for_every_frame(store: Path, tiny_checkpoint: Path) -> None:
    report = augment_store(store, AugmentConfig(mode="tactile", batch_size=8), checkpoint=tiny_checkpoint)
    rb = ReplayBuffer.open(store)
    assert "camera0_tactile" in rb.keys() and rb.key_state("camera0_tactile").complete
    got = rb.read("camera0_tactile")
    assert got.shape == (24, 12, 64) and got.dtype == np.float32
    expected = model_outputs(tiny_checkpoint, rb.read("camera0_rgb"), batch_size=8)["pressure"]
    np.testing.assert_array_equal(got, expected)
    assert (got >= 0).all() and got.std() > 1e-4  # a real image, not all zeros or a constant
    assert report.n_rows == 24 and report.rows_computed == 24 and report.row_shape == (12, 64)

    attrs = rb.key_attrs("camera0_tactile")[AUGMENT_ATTR]
    assert attrs["checkpoint"] == str(tiny_checkpoint.resolve())
    assert attrs["checkpoint_sha256"] == hashlib.sha256(tiny_checkpoint.read_bytes()).hexdigest()
    assert (attrs["mode"], attrs["precision"], attrs["rgb_key"], attrs["batch_size"]) == (
        "tactile",
        "fp32",
        "camera0_rgb",
        8,
    )
    assert (
        attrs["model"]["encoder"]["img_size"] == TINY_FRAME
        and attrs["model"]["generator"]["readout_channels"] == 32
    )
    assert attrs["feltcli_version"]
    # existing keys are untouched
    np.testing.assert_array_equal(rb.read("camera0_rgb")[:13], frames(13, TINY_FRAME, seed=0))


def test_latent_mode_stores_float16_maps_and_the_pooled_vector(store: Path, tiny_checkpoint: Path) -> None:
    augment_store(store, AugmentConfig(mode="latent", batch_size=8), checkpoint=tiny_checkpoint)
    augment_store(
        store,
        AugmentConfig(mode="latent", latent_pool="mean", key="latent_mean", batch_size=8),
        checkpoint=tiny_checkpoint,
    )
    rb = ReplayBuffer.open(store)
    latent, pooled = rb.read("camera0_tactile_latent"), rb.read("latent_mean")
    assert latent.shape == (24, 2, 12, 32, 32) and latent.dtype == np.float16
    assert rb.chunk_rows("camera0_tactile_latent") == output_chunk_rows((2, 12, 32, 32), np.dtype(np.float16))
    expected = model_outputs(tiny_checkpoint, rb.read("camera0_rgb"), batch_size=8)["latent"]
    np.testing.assert_array_equal(latent, expected.astype(np.float16))
    assert pooled.shape == (24, 64) and pooled.dtype == np.float32
    left_right = np.concatenate([expected[:, 0].mean(axis=(1, 2)), expected[:, 1].mean(axis=(1, 2))], axis=1)
    np.testing.assert_allclose(pooled, left_right, rtol=1e-5, atol=1e-6)
    assert rb.key_attrs("latent_mean")[AUGMENT_ATTR]["latent_pool"] == "mean"


def test_bf16_autocast_stays_within_bf16_tolerance_of_fp32(store: Path, tiny_checkpoint: Path) -> None:
    augment_store(
        store,
        AugmentConfig(mode="latent", key="z16", precision="bf16", batch_size=8),
        checkpoint=tiny_checkpoint,
    )
    rb = ReplayBuffer.open(store)
    got = rb.read("z16").astype(np.float32)
    expected = model_outputs(tiny_checkpoint, rb.read("camera0_rgb"), batch_size=8)["latent"]
    scale = np.abs(expected).mean()
    assert np.abs(got - expected).mean() < 0.03 * scale  # bf16 keeps 8 mantissa bits
    assert not np.array_equal(got, expected.astype(np.float16))  # autocast really ran in bf16
    assert rb.key_attrs("z16")[AUGMENT_ATTR]["precision"] == "bf16"


def test_ctrl_c_keeps_whole_chunks_and_resume_equals_an_uninterrupted_run(
    micro_store: Path, micro_checkpoint: Path
) -> None:
    # batch 5 does not divide the 6-row chunks: the resumed run restarts inside a batch
    cfg = AugmentConfig(mode="tactile", key="tac", batch_size=5, chunk_rows=6)

    def interrupt(event: AugmentProgress) -> None:
        if event.phase == "infer" and event.done >= 12:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        augment_store(micro_store, cfg, checkpoint=micro_checkpoint, progress=interrupt)
    rb = ReplayBuffer.open(micro_store)
    state = rb.key_state("tac")
    # the interrupt came after the batch ending at row 15: everything finished was written, in whole chunks
    assert not state.complete and state.rows_done == 12 and "tac" not in rb.keys()
    with pytest.raises(StoreError, match="only partly written"):
        rb.read("tac")
    with pytest.raises(StoreError, match="--resume"):  # never restarted silently
        augment_store(micro_store, cfg, checkpoint=micro_checkpoint)

    resumed = augment_store(
        micro_store,
        AugmentConfig(mode="tactile", key="tac", resume=True, chunk_rows=6),
        checkpoint=micro_checkpoint,
    )
    assert resumed.resumed_from_row == state.rows_done and resumed.batch_size == 5  # the recorded batch size
    augment_store(
        micro_store,
        AugmentConfig(mode="tactile", key="ref", batch_size=5, chunk_rows=6),
        checkpoint=micro_checkpoint,
    )
    rb = ReplayBuffer.open(micro_store)
    np.testing.assert_array_equal(rb.read("tac"), rb.read("ref"))
    runs = rb.key_attrs("tac")[AUGMENT_ATTR]["runs"]
    assert [r["from_row"] for r in runs] == [0, state.rows_done]
    again = augment_store(
        micro_store, AugmentConfig(mode="tactile", key="tac", resume=True), checkpoint=micro_checkpoint
    )
    assert again.already_complete and again.rows_computed == 0


@pytest.mark.slow
def test_kill_9_during_augment_then_resume_equals_an_uninterrupted_run(
    tmp_path: Path, micro_checkpoint: Path
) -> None:
    """Slow: a `felt augment` process (forked, helpers/forked_felt), killed from outside once it has written
    16 of 128 rows (112 left to kill it in; the resume and the uninterrupted reference write them
    again, so more rows only cost time)."""
    lengths = [64, 64]
    store = make_store(tmp_path / "big.zarr", lengths, 56)
    args = [
        "augment",
        str(store),
        "--checkpoint",
        str(micro_checkpoint),
        "--batch-size",
        "2",
        "--chunk-rows",
        "8",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = forked_felt.start(["felt", *args], env=env, stdout=subprocess.DEVNULL)
    killed_at = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        with ReplayBuffer.open(store) as rb:
            if "camera0_tactile" in rb and rb.key_state("camera0_tactile").rows_done >= 16:
                proc.send_signal(signal.SIGKILL)
                killed_at = rb.key_state("camera0_tactile").rows_done
                break
        time.sleep(0.02)
    proc.wait()
    assert killed_at is not None, (
        f"augment finished or failed before it could be killed: {proc.stderr.read()!r}"
    )
    state = ReplayBuffer.open(store).key_state("camera0_tactile")
    assert proc.returncode == -signal.SIGKILL and not state.complete and state.rows_done < sum(lengths)
    assert state.rows_done % 8 == 0

    with pytest.raises(SystemExit) as exit_info:
        main([*args[:-4], "--resume"])
    assert exit_info.value.code == 0
    assert_key_equals_an_uninterrupted_run(store, micro_checkpoint)
    rb = ReplayBuffer.open(store)
    assert rb.key_attrs("camera0_tactile")[AUGMENT_ATTR]["runs"][-1]["from_row"] >= state.rows_done


def test_documented_usage_after_felt_train_uses_the_latest_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`felt train …` then `felt augment vision_only.zarr --mode latent`, with no checkpoint named."""
    rng = np.random.default_rng(5)
    paired = make_store(
        tmp_path / "paired.zarr",
        [8, 8],
        TINY_FRAME,
        extra={"camera0_tactile": rng.random((16, 12, 64), dtype=np.float32)},
    )
    vision_only = make_store(tmp_path / "vision_only.zarr", [6], TINY_FRAME)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FELT_CHECKPOINT", raising=False)
    config = preset_config("tiny")
    config = replace(
        config, train=replace(config.train, epochs=1, batch_size=8, num_workers=0, val_fraction=0.5)
    )
    train(config, [paired], tmp_path / "runs" / "tiny")
    with pytest.raises(SystemExit) as exit_info:
        main(["augment", "vision_only.zarr", "--mode", "latent"])
    assert exit_info.value.code == 0, capsys.readouterr().err
    rb = ReplayBuffer.open(vision_only)
    attrs = rb.key_attrs("camera0_tactile_latent")[AUGMENT_ATTR]
    assert Path(attrs["checkpoint"]) == (tmp_path / "runs" / "tiny" / "best.pt").resolve()
    assert rb.read("camera0_tactile_latent").shape == (6, 2, 12, 32, GeneratorConfig.tiny().readout_channels)
    assert attrs["model"]["frame_size"] == TINY_FRAME  # from the training data's config


def test_refuses_a_missing_rgb_key(micro_store: Path, micro_checkpoint: Path) -> None:
    with pytest.raises(InputError, match="has no RGB key 'camera1_rgb'.*camera0_rgb"):
        augment_store(micro_store, AugmentConfig(rgb_key="camera1_rgb"), checkpoint=micro_checkpoint)


def test_refuses_rows_that_are_not_rgb_images(tmp_path: Path, tiny_checkpoint: Path) -> None:
    path = tmp_path / "gray.zarr"
    with ReplayBuffer.create(path) as rb:
        rb.add_episode({"camera0_rgb": np.zeros((4, 32, 32), np.uint8)})
    with pytest.raises(InputError, match=r"not uint8 RGB images"):
        augment_store(path, AugmentConfig(), checkpoint=tiny_checkpoint)


def test_refuses_a_checkpoint_of_the_wrong_kind_before_writing(store: Path, tmp_path: Path) -> None:
    wrong = tmp_path / "classifier.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, wrong)
    with pytest.raises(CheckpointError, match="not a feltcli generator checkpoint"):
        augment_store(store, AugmentConfig(), checkpoint=wrong)
    garbage = tmp_path / "notes.pt"
    garbage.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        augment_store(store, AugmentConfig(), checkpoint=garbage)
    assert ReplayBuffer.open(store).keys() == ["camera0_rgb", "timestamp"]


def test_refuses_to_replace_recorded_tactile_but_writes_next_to_it(
    tmp_path: Path, tiny_checkpoint: Path
) -> None:
    real = np.random.default_rng(3).random((10, 12, 64), dtype=np.float32)
    path = make_store(tmp_path / "paired.zarr", [10], TINY_FRAME, extra={"camera0_tactile": real})
    for overwrite in (False, True):
        with pytest.raises(
            StoreError, match="recorded data under 'camera0_tactile'.*--key camera0_tactile_generated"
        ):
            augment_store(path, AugmentConfig(overwrite=overwrite), checkpoint=tiny_checkpoint)
    augment_store(
        path, AugmentConfig(key="camera0_tactile_generated", batch_size=4), checkpoint=tiny_checkpoint
    )
    rb = ReplayBuffer.open(path)
    np.testing.assert_array_equal(rb.read("camera0_tactile"), real)
    assert rb.read("camera0_tactile_generated").shape == (10, 12, 64)


def test_refuses_an_existing_generated_key_unless_overwrite(
    micro_store: Path, micro_checkpoint: Path, tmp_path: Path
) -> None:
    augment_store(micro_store, AugmentConfig(batch_size=8), checkpoint=micro_checkpoint)
    with pytest.raises(StoreError, match="already exists.*--overwrite"):
        augment_store(micro_store, AugmentConfig(batch_size=8), checkpoint=micro_checkpoint)
    other = make_checkpoint(tmp_path / "other.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=7)
    with pytest.raises(StoreError, match="checkpoint_sha256"):  # a resumed key keeps its checkpoint
        augment_store(micro_store, AugmentConfig(resume=True), checkpoint=other)
    before = ReplayBuffer.open(micro_store).read("camera0_tactile")
    augment_store(micro_store, AugmentConfig(overwrite=True, batch_size=8), checkpoint=other)
    rb = ReplayBuffer.open(micro_store)
    assert not np.array_equal(rb.read("camera0_tactile"), before)
    assert rb.key_attrs("camera0_tactile")[AUGMENT_ATTR]["checkpoint"] == str(other.resolve())


def test_default_checkpoint_is_the_latest_train_run_then_env(tmp_path: Path, tiny_checkpoint: Path) -> None:
    runs = tmp_path / "runs"
    with pytest.raises(CheckpointError, match="no checkpoint given.*felt train"):
        resolve_checkpoint(None, runs_dir=runs, environ={})
    run = runs / "tiny-2"
    run.mkdir(parents=True)
    (run / "best.pt").write_bytes(tiny_checkpoint.read_bytes())
    update_latest(run)
    assert resolve_checkpoint(None, runs_dir=runs, environ={}).resolve() == (run / "best.pt").resolve()
    assert (
        resolve_checkpoint(None, runs_dir=runs, environ={"FELT_CHECKPOINT": str(tiny_checkpoint)})
        == tiny_checkpoint
    )
    with pytest.raises(CheckpointError, match="FELT_CHECKPOINT"):
        resolve_checkpoint(None, runs_dir=runs, environ={"FELT_CHECKPOINT": str(tmp_path / "gone.pt")})
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        resolve_checkpoint(tmp_path / "gone.pt", environ={})


def test_the_latest_link_of_train_out_parent_is_found_and_messages_name_runs_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # issue 27, case 5: `felt train data.zarr --out exp/run` made exp/latest, augment looked in runs/
    monkeypatch.chdir(tmp_path)
    with pytest.raises(CheckpointError, match="--runs-dir"):
        resolve_checkpoint(None, runs_dir=Path("runs"), environ={})
    run = tmp_path / "exp" / "run"
    run.mkdir(parents=True)
    (run / "best.pt").write_bytes(b"weights")
    update_latest(run)
    found = resolve_checkpoint(None, runs_dir=Path("runs"), environ={})
    assert found.resolve() == (run / "best.pt").resolve()
    (tmp_path / "exp2" / "run").mkdir(parents=True)
    update_latest(tmp_path / "exp2" / "run")
    with pytest.raises(CheckpointError, match="--runs-dir exp, --runs-dir exp2"):
        resolve_checkpoint(None, runs_dir=Path("runs"), environ={})
    (tmp_path / "my exp" / "run").mkdir(parents=True)  # issue 38: suggested shell-quoted
    update_latest(tmp_path / "my exp" / "run")
    with pytest.raises(CheckpointError, match="--runs-dir exp, --runs-dir exp2, --runs-dir 'my exp'"):
        resolve_checkpoint(None, runs_dir=Path("runs"), environ={})


ZEROS_WARNING = (
    "the model is no better than predicting all zeros: validation MAE 0.07137, "
    "all-zeros MAE 0.07130 (train longer, or check the data's pairing)"
)


def _run_with_summary(runs: Path, checkpoint: Path, summary: dict[str, object]) -> Path:
    run = runs / "short"
    run.mkdir(parents=True)
    (run / "best.pt").write_bytes(checkpoint.read_bytes())
    (run / "summary.json").write_text(json.dumps(summary))
    update_latest(run)
    return run


def test_a_run_no_better_than_zeros_is_refused_unless_force(
    micro_store: Path,
    micro_checkpoint: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    # issue 38: a 120-step run warned "no better than predicting all zeros", became runs/latest,
    # and felt augment used it without a word
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FELT_CHECKPOINT", raising=False)
    monkeypatch.setenv("COLUMNS", "200")
    best = {"mae": 0.07137, "zeros_mae": 0.0713}
    summary = {"best_val": best, "warnings": [ZEROS_WARNING]}
    run = _run_with_summary(tmp_path / "runs", micro_checkpoint, summary)
    with pytest.raises(SystemExit) as exit_info:
        main(["augment", str(micro_store)])
    _, err = capsys.readouterr()
    assert exit_info.value.code != 0 and "Traceback" not in err
    flat = " ".join(err.split())
    said = f"{run}/best.pt: its felt train run recorded: the model is no better than predicting all zeros"
    assert said in flat
    assert "validation MAE 0.07137, all-zeros MAE 0.07130" in flat and "--force" in flat
    assert "camera0_tactile" not in ReplayBuffer.open(micro_store).keys()  # nothing written
    with pytest.raises(SystemExit) as exit_info:
        main(["augment", str(micro_store), "--force", "--json", str(tmp_path / "r.json")])
    out, err = capsys.readouterr()
    assert exit_info.value.code == 0, err
    assert f"warning: {run}: {ZEROS_WARNING}" in " ".join(out.split())
    assert json.loads((tmp_path / "r.json").read_text())["warnings"] == [f"{run}: {ZEROS_WARNING}"]


def test_a_summary_of_0_2_is_judged_by_its_best_validation_and_other_warnings_pass_on(
    micro_store: Path, micro_checkpoint: Path, tmp_path: Path
) -> None:
    # a run of 0.2 wrote no warnings list: its best validation says the same
    run = _run_with_summary(tmp_path / "old", micro_checkpoint, {"best_val": {"mae": 0.2, "zeros_mae": 0.1}})
    with pytest.raises(CheckpointError, match="no better than predicting all zeros: validation MAE 0.20000"):
        augment_store(micro_store, AugmentConfig(), checkpoint=run / "best.pt")
    report = augment_store(micro_store, AugmentConfig(force=True), checkpoint=run / "best.pt")
    assert report.n_rows == 24 and len(report.warnings) == 1 and "MAE 0.20000" in report.warnings[0]
    nearest = {"best_val": {}, "warnings": ["no better than nearest neighbour"]}
    other = _run_with_summary(tmp_path / "other", micro_checkpoint, nearest)
    report = augment_store(
        micro_store, AugmentConfig(overwrite=True), checkpoint=other / "best.pt"
    )  # a warning only
    assert report.warnings == [f"{other}: no better than nearest neighbour"]
    good = _run_with_summary(
        tmp_path / "good", micro_checkpoint, {"best_val": {"mae": 0.05, "zeros_mae": 0.1}}
    )
    report = augment_store(micro_store, AugmentConfig(overwrite=True), checkpoint=good / "best.pt")
    assert report.warnings == []


def test_zip_store_needs_output_and_gets_a_full_copy_with_the_new_key(
    tmp_path: Path, micro_checkpoint: Path
) -> None:
    folder = make_store(tmp_path / "src.zarr", [7, 6], MICRO_ENCODER.img_size)
    augment_store(
        folder, AugmentConfig(batch_size=8), checkpoint=micro_checkpoint
    )  # an added key to carry over
    zipped = tmp_path / "src.zarr.zip"
    zip_folder_store(folder, zipped)
    with pytest.raises(StoreError, match=r"cannot be changed in place.*--output"):
        augment_store(zipped, AugmentConfig(mode="latent"), checkpoint=micro_checkpoint)

    for out in (tmp_path / "out.zarr", tmp_path / "out.zarr.zip"):
        report = augment_store(
            zipped, AugmentConfig(mode="latent", output=out, batch_size=8), checkpoint=micro_checkpoint
        )
        assert report.output_store == str(out) and report.copied_episodes == 2
        src, rb = ReplayBuffer.open(zipped), ReplayBuffer.open(out)
        assert rb.keys() == ["camera0_rgb", "camera0_tactile", "camera0_tactile_latent", "timestamp"]
        assert rb.episode_names == src.episode_names and list(rb.episode_ends) == [7, 13]
        for key in src.keys():
            np.testing.assert_array_equal(rb.read(key), src.read(key))
        carried = rb.key_attrs("camera0_tactile")
        assert carried[KEY_STATE_ATTR]["complete"] and carried[AUGMENT_ATTR]["mode"] == "tactile"
        expected = model_outputs(micro_checkpoint, src.read("camera0_rgb"), batch_size=8)["latent"]
        np.testing.assert_array_equal(rb.read("camera0_tactile_latent"), expected.astype(np.float16))
    assert not (tmp_path / "out.zarr.partial").exists()
    with pytest.raises(StoreError, match="output store already exists"):
        augment_store(
            zipped, AugmentConfig(mode="latent", output=tmp_path / "out.zarr"), checkpoint=micro_checkpoint
        )
    with pytest.raises(ConfigError, match="cannot be resumed"):
        augment_store(
            zipped, AugmentConfig(output=tmp_path / "o2.zarr.zip", resume=True), checkpoint=micro_checkpoint
        )


def test_reader_keeps_at_most_depth_batches_ahead_of_the_model() -> None:
    class CountingStore:
        def __init__(self) -> None:
            self.started = 0
            self.lock = threading.Lock()

        def read(self, lo: int, hi: int) -> np.ndarray:
            with self.lock:
                self.started += 1
            return np.full((hi - lo, 2, 2, 3), lo, np.uint8)

    rb = CountingStore()
    ranges = [(lo, lo + 4) for lo in range(0, 80, 4)]
    reader = BlockReader(rb, ranges, workers=2, depth=3)  # type: ignore[arg-type]
    ahead, firsts = [], []
    for consumed, (lo, block) in enumerate(reader, start=1):
        time.sleep(0.01)  # the "model": reads would race ahead if nothing bounded them
        ahead.append(rb.started - consumed)
        firsts.append(int(block[0, 0, 0, 0]) if lo == int(block[0, 0, 0, 0]) else -1)
    assert firsts == [lo for lo, _ in ranges]  # in order
    assert max(ahead) <= 3 and max(ahead) >= 2  # bounded, and really reading ahead


def test_cli_writes_the_key_prints_a_summary_and_a_json_report(
    micro_store: Path, micro_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report_path = tmp_path / "report.json"
    argv = [
        "augment",
        str(micro_store),
        "-c",
        str(micro_checkpoint),
        "--mode",
        "latent",
        "--latent-pool",
        "mean",
    ]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--batch-size", "8", "--json", str(report_path)])
    out, _ = capsys.readouterr()
    assert exit_info.value.code == 0 and "camera0_tactile_latent" in out and "frames/s" in out
    report = json.loads(report_path.read_text())
    assert (
        report["key"] == "camera0_tactile_latent"
        and report["row_shape"] == [2 * MICRO_GENERATOR.readout_channels]
        and report["n_rows"] == 24
    )
    assert report["checkpoint_sha256"] == hashlib.sha256(micro_checkpoint.read_bytes()).hexdigest()
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    _, err = capsys.readouterr()
    assert exit_info.value.code == 2 and "already exists" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_info:
        main(["augment", str(micro_store), "-c", str(micro_checkpoint), "--mode", "pressure"])
    assert exit_info.value.code == 2


def test_the_core_writes_the_json_report_and_refuses_bad_threads_or_report_paths_before_any_work(
    micro_store: Path, micro_checkpoint: Path, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match="--threads must be at least 1"):
        augment_store(micro_store, AugmentConfig(threads=0), checkpoint=micro_checkpoint)
    with pytest.raises(ConfigError, match="--json path is the input"):
        augment_store(micro_store, AugmentConfig(), checkpoint=micro_checkpoint, json_report=micro_store)
    not_ours = tmp_path / "notes.json"
    not_ours.write_text("{}")
    with pytest.raises(FeltError):
        augment_store(micro_store, AugmentConfig(), checkpoint=micro_checkpoint, json_report=not_ours)
    assert "camera0_tactile" not in ReplayBuffer.open(micro_store)  # nothing was written
    report_path = tmp_path / "report.json"
    config = AugmentConfig(batch_size=8, threads=1)
    report = augment_store(micro_store, config, checkpoint=micro_checkpoint, json_report=report_path)
    written = json.loads(report_path.read_text())
    assert written["felt"]["command"] == "augment" and written["n_rows"] == report.n_rows == 24


def test_augmented_store_opens_with_zarr_python_2(micro_store: Path, micro_checkpoint: Path) -> None:
    python = os.environ.get("FELT_ZARR2_PYTHON")
    if not python:
        pytest.skip("FELT_ZARR2_PYTHON is not set (make test sets it to a zarr-python 2.x environment)")
    augment_store(micro_store, AugmentConfig(batch_size=8), checkpoint=micro_checkpoint)
    augment_store(micro_store, AugmentConfig(mode="latent", batch_size=8), checkpoint=micro_checkpoint)
    code = (
        "import sys, json, zarr; assert zarr.__version__.startswith('2.'), zarr.__version__;"
        "g = zarr.open_group(sys.argv[1], mode='r');"
        "t = g['data/camera0_tactile']; z = g['data/camera0_tactile_latent'];"
        "print(json.dumps({'t': float(t[:].astype('float64').sum()),"
        " 'z': float(z[:].astype('float64').sum()),"
        " 'zshape': list(z.shape), 'zdtype': str(z.dtype), 'complete': t.attrs['feltcli_key']['complete'],"
        " 'mode': z.attrs['feltcli_augment']['mode']}))"
    )
    out = subprocess.run([python, "-c", code, str(micro_store)], capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    rb = ReplayBuffer.open(micro_store)
    assert got["t"] == pytest.approx(float(rb.read("camera0_tactile").astype(np.float64).sum()))
    assert got["z"] == pytest.approx(float(rb.read("camera0_tactile_latent").astype(np.float64).sum()))
    assert got["zshape"] == [24, 2, 12, 32, MICRO_GENERATOR.readout_channels] and got["zdtype"] == "float16"
    assert got["complete"] is True and got["mode"] == "latent"
