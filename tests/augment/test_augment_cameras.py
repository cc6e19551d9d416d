"""`felt augment` on several wrist cameras: a key per camera in one run (zarr and LeRobot targets),
the default cameras (every RGB camera that lacks the key), resumable per key, single camera unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from feltcli.augment.cameras import augment_cameras, camera_configs
from feltcli.augment.run import AUGMENT_ATTR, AugmentConfig
from feltcli.base.errors import ConfigError, StoreError
from feltcli.cli import main
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.model.encoder import preprocess_images
from feltcli.model.inference import TactileGenerator
from feltcli.store.replay_buffer import ReplayBuffer
from helpers.lerobot_like_loader import LeRobotLikeDataset
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, frames, make_checkpoint
from helpers.tactile_stores import synthetic_tactile, write_episodes

SIZE = MICRO_ENCODER.img_size
LENGTHS = (7, 5)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


def two_camera_store(path: Path, *, recorded_tactile: bool = False) -> Path:
    """camera0 and camera1 frames that differ; with ``recorded_tactile`` camera0 has synced tactile."""
    rng = np.random.default_rng(0)
    episodes = []
    for e, n in enumerate(LENGTHS):
        episode = {
            "camera0_rgb": frames(n, SIZE, seed=e),
            "camera1_rgb": frames(n, SIZE, seed=10 + e),
            "robot0_eef_pos": rng.random((n, 3), dtype=np.float32),
            "robot1_eef_pos": rng.random((n, 3), dtype=np.float32),
            "timestamp": np.arange(n) / 10.0,
        }
        if recorded_tactile:
            episode["camera0_tactile"] = synthetic_tactile(n, rng)
        episodes.append(episode)
    return write_episodes(path, episodes, [f"demo_{e}" for e in range(len(LENGTHS))])


def model_pressure(checkpoint: Path, rgb: np.ndarray, batch_size: int) -> np.ndarray:
    gen = TactileGenerator.from_checkpoint(checkpoint)
    with torch.inference_mode():
        parts = [
            gen.model(preprocess_images(rgb[lo : lo + batch_size], gen.input_size)).pressure.numpy()
            for lo in range(0, len(rgb), batch_size)
        ]
    return np.concatenate(parts)


def test_every_camera_gets_its_own_key_from_its_own_frames(tmp_path: Path, checkpoint: Path) -> None:
    store = two_camera_store(tmp_path / "two.zarr")
    result = augment_cameras(store, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    assert result.cameras == (0, 1) and [r.key for r in result.reports] == [
        "camera0_tactile",
        "camera1_tactile",
    ]
    with ReplayBuffer.open(store) as rb:
        for camera in (0, 1):
            got = rb.read(f"camera{camera}_tactile")
            np.testing.assert_array_equal(got, model_pressure(checkpoint, rb.read(f"camera{camera}_rgb"), 4))
            assert rb.key_attrs(f"camera{camera}_tactile")[AUGMENT_ATTR]["rgb_key"] == f"camera{camera}_rgb"
        assert not np.array_equal(rb.read("camera0_tactile"), rb.read("camera1_tactile"))


def test_the_default_skips_a_camera_with_recorded_tactile(tmp_path: Path, checkpoint: Path) -> None:
    store = two_camera_store(tmp_path / "half.zarr", recorded_tactile=True)
    with ReplayBuffer.open(store) as rb:
        recorded = rb.read("camera0_tactile")
    result = augment_cameras(store, AugmentConfig(batch_size=4, mode="latent"), checkpoint=checkpoint)
    assert result.cameras == (0, 1)  # latent keys: neither camera has one
    result = augment_cameras(store, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    assert result.cameras == (1,) and result.reports[0].key == "camera1_tactile"
    with ReplayBuffer.open(store) as rb:
        np.testing.assert_array_equal(rb.read("camera0_tactile"), recorded)
        assert {"camera0_tactile_latent", "camera1_tactile_latent", "camera1_tactile"} <= set(rb.keys())
    with pytest.raises(
        StoreError, match=r"every camera already has its key \(camera0_tactile, camera1_tactile\)"
    ):
        augment_cameras(store, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    with pytest.raises(StoreError, match="recorded data under 'camera0_tactile'"):
        augment_cameras(store, AugmentConfig(batch_size=4), cameras=[0], checkpoint=checkpoint)


def test_each_key_resumes_on_its_own(tmp_path: Path, checkpoint: Path) -> None:
    store = two_camera_store(tmp_path / "resume.zarr")
    augment_cameras(store, AugmentConfig(batch_size=4), cameras=[0], checkpoint=checkpoint)
    result = augment_cameras(store, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    assert result.cameras == (1,)  # camera 0 has its key
    resumed = augment_cameras(store, AugmentConfig(batch_size=4, resume=True), checkpoint=checkpoint)
    assert resumed.cameras == (0, 1) and all(r.already_complete for r in resumed.reports)


def test_a_single_camera_store_is_the_run_it_always_was(tmp_path: Path, checkpoint: Path) -> None:
    store = write_episodes(tmp_path / "one.zarr", [{"camera0_rgb": frames(6, SIZE, seed=0)}], ["demo_0"])
    assert camera_configs(store, AugmentConfig()) is None
    result = augment_cameras(store, AugmentConfig(batch_size=4), checkpoint=checkpoint)
    assert result.cameras is None and result.to_dict()["key"] == "camera0_tactile"
    two = two_camera_store(tmp_path / "named.zarr")
    assert camera_configs(two, AugmentConfig(key="camera0_tactile_gen")) is None  # a named key: one camera
    runs = camera_configs(two, AugmentConfig(key="camera0_tactile_gen"), cameras=[1])
    assert [(r.camera, r.config.rgb_key, r.config.key) for r in runs] == [
        (1, "camera1_rgb", "camera1_tactile_gen")
    ]
    with pytest.raises(ConfigError, match="names no camera"):
        camera_configs(two, AugmentConfig(key="generated"), cameras=[0, 1])


def test_output_copy_gets_every_cameras_key(tmp_path: Path, checkpoint: Path) -> None:
    store = two_camera_store(tmp_path / "in.zarr")
    out = tmp_path / "out.zarr"
    result = augment_cameras(store, AugmentConfig(batch_size=4, output=out), checkpoint=checkpoint)
    assert [r.output_store for r in result.reports] == [str(out), str(out)]
    with ReplayBuffer.open(out) as rb:
        assert {"camera0_tactile", "camera1_tactile"} <= set(rb.keys())
    with ReplayBuffer.open(store) as rb:
        assert "camera0_tactile" not in rb.keys() and "camera1_tactile" not in rb.keys()
    with pytest.raises(ConfigError, match=r"\.zarr\.zip --output"):
        camera_configs(store, AugmentConfig(output=tmp_path / "out.zarr.zip"))


def test_a_lerobot_dataset_gets_a_feature_per_camera(tmp_path: Path, checkpoint: Path) -> None:
    store = two_camera_store(tmp_path / "lr.zarr")
    export_lerobot(store, tmp_path / "lr", ExportConfig(vcodec="h264", crf=10))
    result = augment_cameras(tmp_path / "lr", AugmentConfig(batch_size=4), checkpoint=checkpoint)
    assert [r.key for r in result.reports] == ["observation.tactile.camera0", "observation.tactile.camera1"]
    columns = LeRobotLikeDataset(tmp_path / "lr").columns
    first, second = (np.asarray(columns[f"observation.tactile.camera{c}"]) for c in (0, 1))
    assert first.shape == second.shape == (sum(LENGTHS), 12, 64) and not np.array_equal(first, second)
    with pytest.raises(StoreError, match="every camera already has its key"):
        augment_cameras(tmp_path / "lr", AugmentConfig(batch_size=4), checkpoint=checkpoint)


def test_felt_augment_cameras_flag_and_json(tmp_path: Path, checkpoint: Path) -> None:
    store = two_camera_store(tmp_path / "cli.zarr")
    report = tmp_path / "report.json"
    with pytest.raises(SystemExit) as info:
        main(
            ["augment", str(store), "-c", str(checkpoint), "--cameras", "1", "-b", "4", "--json", str(report)]
        )
    assert info.value.code == 0
    written = json.loads(report.read_text())
    assert written["cameras"] == [1] and [k["key"] for k in written["keys"]] == ["camera1_tactile"]
    with pytest.raises(SystemExit) as info:
        main(["augment", str(store), "-c", str(checkpoint), "--cameras", "0,9"])
    assert info.value.code == 2
