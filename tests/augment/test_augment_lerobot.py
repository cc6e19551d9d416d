"""`felt augment` on a LeRobot v3.0 dataset: round trip against Zarr, LeRobot's rules, resume, refusals."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from feltcli.augment.lerobot_target import LeRobotFrames
from feltcli.augment.run import AUGMENT_ATTR, AugmentConfig, augment_store
from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.cli import main
from feltcli.frames.video import FrameReader, probe_video
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.format import LeRobotDir
from feltcli.lerobot.stats import aggregate_stats, feature_stats
from feltcli.store.replay_buffer import ReplayBuffer
from helpers import forked_felt
from helpers.lerobot_like_loader import LeRobotLikeDataset, decode_frames
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, frames, make_checkpoint

SIZE = MICRO_ENCODER.img_size  # square frames the micro model takes as they are
FPS = 10
H264 = ExportConfig(vcodec="h264", crf=10)
CAMERA = "observation.images.camera0"
VIDEO = f"videos/{CAMERA}/chunk-000/file-000.mp4"
# the kill -9 test's dataset: the process is killed once 16 of its 120 rows are committed, so 104
# rows (52 batches of 2) are left to kill it in, as in tests/augment/test_distributed_augment.py;
# more rows only cost the reference, the killed run and the resume
KILL_LENGTHS = [60, 60]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


def vision_store(path: Path, lengths: list[int], size: int = SIZE, width: int | None = None) -> Path:
    """A vision-only synced store: frames, robot state and times (what felt export then writes)."""
    rng = np.random.default_rng(3)
    with ReplayBuffer.create(path) as rb:
        for e, n in enumerate(lengths):
            rgb = frames(n, max(size, width or size), seed=e)[:, :size, : width or size]
            rb.add_episode(
                {
                    "camera0_rgb": np.ascontiguousarray(rgb),
                    "robot0_eef_pos": rng.random((n, 3), dtype=np.float32),
                    "timestamp": np.arange(n) / FPS,
                },
                name=f"demo_{e}",
            )
    return path


def lerobot_dataset(tmp_path: Path, lengths: list[int], name: str = "lr", **kwargs: int) -> Path:
    store = vision_store(tmp_path / f"{name}.zarr", lengths, **kwargs)
    export_lerobot(store, tmp_path / name, H264)
    return tmp_path / name


def decoded_store(dataset: Path, path: Path) -> Path:
    """The dataset's video frames, decoded by LeRobot's rule, in a Zarr store of the same episodes."""
    ds = LeRobotLikeDataset(dataset)
    with ReplayBuffer.create(path) as rb:
        for ep in ds.episodes:
            lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
            times = [ep[f"videos/{CAMERA}/from_timestamp"] + float(t) for t in ds.columns["timestamp"][lo:hi]]
            rb.add_episode(
                {"camera0_rgb": decode_frames(dataset / VIDEO, times)}, name=f"e{ep['episode_index']}"
            )
    return path


def test_round_trip_gives_the_tactile_images_of_zarr_augment_on_the_same_decoded_frames(
    tmp_path: Path, checkpoint: Path
) -> None:
    dataset = lerobot_dataset(tmp_path, [13, 11])
    zarr_copy = decoded_store(dataset, tmp_path / "decoded.zarr")
    config = AugmentConfig(mode="tactile", batch_size=4)
    report = augment_store(dataset, config, checkpoint=checkpoint)
    augment_store(zarr_copy, config, checkpoint=checkpoint)
    assert report.key == "observation.tactile.camera0" and report.n_rows == 24
    ds = LeRobotLikeDataset(dataset)
    with ReplayBuffer.open(zarr_copy) as rb:
        expected = rb.read("camera0_tactile")
    np.testing.assert_array_equal(ds.columns["observation.tactile.camera0"], expected)  # bit for bit
    feature = ds.info["features"]["observation.tactile.camera0"]
    assert (feature["dtype"], feature["shape"], feature["names"]) == (
        "float32",
        [12, 64],
        ["rows", "columns"],
    )
    assert feature[AUGMENT_ATTR]["rgb_key"] == CAMERA and feature[AUGMENT_ATTR]["crop"] == "center"
    # LeRobot's statistics of the new feature, per episode and aggregated
    per_episode = [feature_stats(expected[:13]), feature_stats(expected[13:])]
    total = aggregate_stats([{"x": s} for s in per_episode])["x"]
    for name in ("mean", "std", "min", "max", "q50", "count"):
        np.testing.assert_allclose(
            np.asarray(ds.stats["observation.tactile.camera0"][name]), total[name], rtol=1e-6
        )
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    np.testing.assert_allclose(
        episodes[1]["stats/observation.tactile.camera0/mean"], per_episode[1]["mean"], rtol=1e-6
    )
    assert "observation.images.camera0" in ds.stats and "observation.state" in ds.stats  # kept


def test_augmenting_leaves_every_other_column_and_the_videos_as_they_were(
    tmp_path: Path, checkpoint: Path
) -> None:
    dataset = lerobot_dataset(tmp_path, [9, 7])
    before = LeRobotLikeDataset(dataset)
    video = (dataset / VIDEO).read_bytes()
    inode = (dataset / VIDEO).stat().st_ino
    augment_store(dataset, AugmentConfig(mode="latent", batch_size=4), checkpoint=checkpoint)
    after = LeRobotLikeDataset(dataset)
    for name, values in before.columns.items():
        np.testing.assert_array_equal(after.columns[name], values)
    latent = after.columns["observation.tactile.camera0_latent"]
    assert latent.shape == (16, 2, 12, 32, MICRO_GENERATOR.readout_channels) and latent.dtype == np.float16
    assert (dataset / VIDEO).read_bytes() == video and (dataset / VIDEO).stat().st_ino == inode  # linked
    assert not (tmp_path / "lr.partial").exists() and not (tmp_path / "lr.replaced").exists()
    assert after[3]["observation.images.camera0"].shape == (SIZE, SIZE, 3)


def test_output_writes_a_new_dataset_and_leaves_the_source_untouched(
    tmp_path: Path, checkpoint: Path
) -> None:
    dataset = lerobot_dataset(tmp_path, [9, 7])
    files = {p: p.read_bytes() for p in dataset.rglob("*") if p.is_file()}
    out = tmp_path / "augmented"
    report = augment_store(dataset, AugmentConfig(batch_size=4, output=out), checkpoint=checkpoint)
    assert report.output_store == str(out)
    assert {p: p.read_bytes() for p in dataset.rglob("*") if p.is_file()} == files
    assert "observation.tactile.camera0" in LeRobotLikeDataset(out).columns
    assert (out / VIDEO).stat().st_ino == (dataset / VIDEO).stat().st_ino
    with pytest.raises(ConfigError, match="lies inside the input"):
        augment_store(dataset, AugmentConfig(output=dataset / "inside"), checkpoint=checkpoint)


@pytest.mark.slow
def test_kill_9_then_resume_equals_an_uninterrupted_run(tmp_path: Path, checkpoint: Path) -> None:
    """Slow by nature: kill -9 needs a `felt augment` process of its own (forked, helpers/forked_felt)."""
    dataset = lerobot_dataset(tmp_path, KILL_LENGTHS)
    reference = tmp_path / "reference"
    torch.set_num_threads(1)
    augment_store(dataset, AugmentConfig(batch_size=2, chunk_rows=8, output=reference), checkpoint=checkpoint)
    args = [
        "augment",
        str(dataset),
        "--checkpoint",
        str(checkpoint),
        "--batch-size",
        "2",
        "--chunk-rows",
        "8",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = forked_felt.start(["felt", *args], env=env, stdout=subprocess.DEVNULL)
    rows = tmp_path / "lr.partial" / "feltcli_rows.zarr"
    killed_at = None
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with ReplayBuffer.open(rows) as rb:
                key = "observation.tactile.camera0"
                if key in rb and rb.key_state(key).rows_done >= 16:
                    proc.send_signal(signal.SIGKILL)
                    killed_at = rb.key_state(key).rows_done
                    break
        except StoreError:
            pass  # not created yet
        time.sleep(0.02)
    proc.wait()
    assert killed_at is not None, f"augment ended before it could be killed: {proc.stderr.read()!r}"
    assert "observation.tactile.camera0" not in LeRobotDir.open(dataset).features  # not published
    LeRobotLikeDataset(dataset)  # and the dataset still loads as it was
    with pytest.raises(StoreError, match="partly written"):
        augment_store(dataset, AugmentConfig(batch_size=2, chunk_rows=8), checkpoint=checkpoint)
    with pytest.raises(SystemExit) as exit_info:
        main([*args[:-4], "--resume"])
    assert exit_info.value.code == 0
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet"):
        assert pq.read_table(dataset / rel).equals(pq.read_table(reference / rel)), rel
    assert (dataset / "meta/stats.json").read_text() == (reference / "meta/stats.json").read_text()
    runs = LeRobotDir.open(dataset).features["observation.tactile.camera0"][AUGMENT_ATTR]["runs"]
    assert [r["from_row"] for r in runs][0] == 0 and runs[-1]["from_row"] >= killed_at - 8


def test_refusals_and_the_way_out(tmp_path: Path, checkpoint: Path) -> None:
    dataset = lerobot_dataset(tmp_path, [6])
    with pytest.raises(StoreError, match="recorded data under 'observation.state'"):
        augment_store(dataset, AugmentConfig(key="observation.state"), checkpoint=checkpoint)
    with pytest.raises(InputError, match="has no camera 'observation.images.wrist'"):
        augment_store(dataset, AugmentConfig(rgb_key="observation.images.wrist"), checkpoint=checkpoint)
    augment_store(dataset, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    with pytest.raises(StoreError, match="already exists"):
        augment_store(dataset, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    again = augment_store(dataset, AugmentConfig(batch_size=4, resume=True), checkpoint=checkpoint)
    assert again.already_complete
    first = LeRobotLikeDataset(dataset).columns["observation.tactile.camera0"]
    other = make_checkpoint(tmp_path / "other.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=7)
    with pytest.raises(StoreError, match="checkpoint_sha256"):
        augment_store(dataset, AugmentConfig(batch_size=4, resume=True), checkpoint=other)
    augment_store(dataset, AugmentConfig(batch_size=4, overwrite=True), checkpoint=other)
    replaced = LeRobotLikeDataset(dataset).columns["observation.tactile.camera0"]
    assert replaced.shape == first.shape and not np.array_equal(replaced, first)
    assert list(LeRobotDir.open(dataset).features).count("observation.tactile.camera0") == 1


def test_camera_frames_are_cropped_and_resized_exactly_as_felt_sync_does_it(tmp_path: Path) -> None:
    dataset = lerobot_dataset(tmp_path, [5, 4], size=48, width=80)  # 80×48 camera frames
    source = LeRobotFrames(LeRobotDir.open(dataset), CAMERA, "center")
    source.set_frame_size(32)
    assert source.frame_hw == (32, 32)
    ours = source.read(0, 9)
    with FrameReader(probe_video(dataset / VIDEO), size=32) as sync_reader:  # felt sync's own decoder
        theirs = np.stack([f.image for f in sync_reader.frames(0, 9)])
    np.testing.assert_array_equal(ours, theirs)
    explicit = LeRobotFrames(LeRobotDir.open(dataset), CAMERA, "16,0,48")
    explicit.set_frame_size(32)
    np.testing.assert_array_equal(explicit.read(0, 9), ours)  # the centred box, given by hand
    whole = LeRobotFrames(LeRobotDir.open(dataset), CAMERA, "none")
    assert whole.read(0, 2).shape == (2, 48, 80, 3)
    with pytest.raises(ConfigError, match="X0,Y0,SIDE"):
        AugmentConfig(crop="middle").validate()


def test_cli_augments_a_lerobot_dataset_by_camera(tmp_path: Path, checkpoint: Path) -> None:
    dataset = lerobot_dataset(tmp_path, [6])
    with pytest.raises(SystemExit) as exit_info:
        main(["augment", str(dataset), "-c", str(checkpoint), "--camera", CAMERA, "--mode", "latent",
              "--latent-pool", "mean", "--key", "observation.tactile.camera0_z"])  # fmt: skip
    assert exit_info.value.code == 0
    feature = LeRobotDir.open(dataset).features["observation.tactile.camera0_z"]
    assert feature["shape"] == [2 * MICRO_GENERATOR.readout_channels] and feature["dtype"] == "float32"
    assert feature["names"][0] == "left_0" and feature["names"][-1].startswith("right_")


@pytest.mark.slow
def test_torchrun_two_processes_equal_one(tmp_path: Path, checkpoint: Path) -> None:
    """Slow by nature: a real torchrun launch (forked, its two workers forked from it)."""
    from helpers.torchrun_launch import torchrun, worker_env

    dataset = lerobot_dataset(tmp_path, [20, 20])
    one = tmp_path / "one"
    augment_store(dataset, AugmentConfig(batch_size=4, chunk_rows=8, output=one), checkpoint=checkpoint)
    run = forked_felt.run(
        torchrun("augment", str(dataset), "-c", str(checkpoint), "-b", "4", "--chunk-rows", "8"),
        env=worker_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    rel = "data/chunk-000/file-000.parquet"
    assert pq.read_table(dataset / rel).equals(pq.read_table(one / rel))
    runs = LeRobotDir.open(dataset).features["observation.tactile.camera0"][AUGMENT_ATTR]["runs"]
    assert runs[-1]["world_size"] == 2


def test_resume_with_other_settings_is_refused(tmp_path: Path, checkpoint: Path) -> None:
    dataset = lerobot_dataset(tmp_path, [6])
    augment_store(dataset, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    with pytest.raises(StoreError, match="crop"):
        augment_store(
            dataset, replace(AugmentConfig(batch_size=4, resume=True), crop="none"), checkpoint=checkpoint
        )
