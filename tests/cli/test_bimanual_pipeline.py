"""A synced bimanual store through every command with both cameras (issue 39, "Done when"):
`felt train` pools both cameras' pairs → `felt select --drop-keys` makes the vision-only copy →
`felt augment` writes both cameras' tactile keys → `felt metrics` scores each camera and the pool →
`felt view` draws the cameras side by side → `felt export lerobot` has a video per camera and each
robot's state.

One slow test on purpose (tens of seconds on the shared 2-core machine: train's validation pass
over a whole take of both cameras, augment of 2 × 276 frames and export's two videos dominate):
each command reads what the one before wrote (the run's checkpoint, the augmented copy), so the
chain is the behaviour checked. The synced store is the session's (tests/conftest.py, built once
for tests/sync too); the model is the 56 px micro model trained for two steps.
"""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
import zarr

from feltcli.cli import main
from feltcli.lerobot.format import LeRobotDir
from feltcli.view.cameras import CamerasView
from feltcli.view.episode_video import ViewSettings
from feltcli.view.sources import open_source
from helpers.synthetic_tactile import micro_toml

TACTILE_KEYS = ("camera0_tactile", "camera1_tactile")


def _felt(*args: str) -> None:
    with pytest.raises(SystemExit) as done:
        main(list(args))
    assert done.value.code in (0, None), args


@pytest.mark.slow
def test_train_augment_metrics_view_export_run_on_a_synced_bimanual_store(
    bimanual_store: Path, tmp_path: Path
) -> None:
    recorded = zarr.open_group(str(bimanual_store), mode="r")
    rows = int(recorded["meta/episode_ends"][-1])
    ends = recorded["meta/episode_ends"][:].tolist()

    run = tmp_path / "run"
    toml = micro_toml(tmp_path / "micro.toml")
    _felt("train", str(bimanual_store), "--out", str(run), "--preset", "tiny", "--config", str(toml),
          "--epochs", "1", "--max-steps", "2", "--batch-size", "8", "--no-augment", "-q",
          "--json", str(tmp_path / "train.json"))  # fmt: skip
    config = json.loads((run / "config.json").read_text())
    assert config["data"]["cameras"] == [0, 1]  # both grippers' pairs pooled, none named
    assert config["data"]["train_frames"] + config["data"]["val_frames"] == 2 * rows

    vision = tmp_path / "vision.zarr"
    _felt("select", str(bimanual_store), str(vision), "--drop-keys", ",".join(TACTILE_KEYS), "-q")
    _felt("augment", str(vision), "-c", str(run / "last.pt"), "-b", "16", "-q",
          "--json", str(tmp_path / "augment.json"))  # fmt: skip
    augmented = zarr.open_group(str(vision), mode="r")
    assert augmented["meta/episode_ends"][:].tolist() == ends
    for key in TACTILE_KEYS:
        written_key = augmented[f"data/{key}"]
        assert written_key.shape == (rows, 12, 64) and written_key.dtype == np.float32
    assert not np.array_equal(augmented["data/camera0_tactile"][:], augmented["data/camera1_tactile"][:])
    written = json.loads((tmp_path / "augment.json").read_text())
    assert written["cameras"] == [0, 1] and [k["key"] for k in written["keys"]] == list(TACTILE_KEYS)

    metrics = tmp_path / "metrics.json"
    _felt("metrics", str(vision), str(bimanual_store), "--no-lpips", "--bootstrap", "20", "-q",
          "--json", str(metrics))  # fmt: skip
    scores = json.loads(metrics.read_text())
    assert scores["cameras"] == [0, 1] and set(scores["per_camera"]) == {"camera0", "camera1"}
    for camera in (0, 1):
        assert scores["per_camera"][f"camera{camera}"]["n_frames"] == rows
    assert scores["pooled"]["n_frames"] == 2 * rows
    mae = [scores["per_camera"][f"camera{c}"]["overall"]["mae"]["value"] for c in (0, 1)]
    pooled = scores["pooled"]["overall"]["mae"]["value"]
    assert min(mae) <= pooled <= max(mae) and pooled == pytest.approx(np.mean(mae), rel=1e-4)

    video = tmp_path / "view.mp4"
    _felt("view", str(vision), "--out", str(video), "-q")
    source = open_source(vision, 0)
    width = CamerasView(source, ViewSettings(), (0, 1)).width
    single = CamerasView(source, ViewSettings(), (0,)).width
    source.close()
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        assert (stream.width, stream.frames) == (width, ends[0])
    assert width > 2 * single - 1  # two cameras, side by side

    lerobot = tmp_path / "lerobot"
    _felt("export", "lerobot", str(vision), str(lerobot), "--vcodec", "h264", "-q")
    features = LeRobotDir.open(lerobot).features
    for camera in (0, 1):
        assert features[f"observation.images.camera{camera}"]["dtype"] == "video"
        assert features[f"observation.images.camera{camera}"]["shape"][:2] == [224, 224]
        assert features[f"observation.tactile.camera{camera}"]["shape"] == [12, 64]
    names = features["observation.state"]["names"]
    assert len(names) == 14
    assert names[0].startswith("robot0_eef_pos") and names[7].startswith("robot1_eef_pos")
