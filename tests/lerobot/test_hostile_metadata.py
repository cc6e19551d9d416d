"""A LeRobot dataset is untrusted input: metadata that names files outside it is refused by every
command, by name, and no file outside the dataset changes; a symlink out of it is read through but
never written through."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from feltcli.augment.run import AugmentConfig, augment_store
from feltcli.base.errors import InputError
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.layout import LeRobotDir
from feltcli.lerobot.video_decoding import VideoFrameReader
from helpers.cli import run_felt
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint, make_store

CAMERA = "observation.images.camera0"
DATA = "data/chunk-000/file-000.parquet"
VIDEO = f"videos/{CAMERA}/chunk-000/file-000.mp4"
TACTILE = "observation.tactile.camera0"
LATENT = "observation.tactile.camera0_latent"
LENGTHS = [6, 5]


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small LeRobot dataset felt exported (frames the micro model takes, a tactile-shaped key)."""
    folder = tmp_path_factory.mktemp("exported")
    n = sum(LENGTHS)
    tactile = np.random.default_rng(0).random((n, 12, 64), dtype=np.float32)
    store = make_store(folder / "s.zarr", LENGTHS, MICRO_ENCODER.img_size, extra={"camera0_tactile": tactile})
    export_lerobot(store, folder / "lr", ExportConfig(vcodec="h264", crf=10))
    return folder / "lr"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


def sha256_of_tree(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def edit_info(dataset: Path, **changes: object) -> None:
    info = json.loads((dataset / "meta/info.json").read_text())
    (dataset / "meta/info.json").write_text(json.dumps(info | changes, indent=4))


def hostile(exported: Path, tmp_path: Path, kind: str) -> tuple[Path, str]:
    """A copy of ``exported`` whose metadata names a file in ``tmp_path/outside`` (a real copy of
    the dataset's own file, so a command that followed the name would read or rewrite it); returns
    the dataset and the refusal expected."""
    dataset, outside = tmp_path / "ds", tmp_path / "outside"
    shutil.copytree(exported, dataset)
    if kind == "data_path ..":
        template = "../outside/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        name, what = "../outside/chunk-000/file-000.parquet", "data_path"
    elif kind == "data_path absolute":
        template = str(outside) + "/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        name, what = str(outside / "chunk-000/file-000.parquet"), "data_path"
    else:
        template = "../outside/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        name, what = f"../outside/{CAMERA}/chunk-000/file-000.mp4", "video_path"
    own = DATA if what == "data_path" else VIDEO
    target = tmp_path / "ds" / name if not Path(name).is_absolute() else Path(name)
    target.resolve().parent.mkdir(parents=True, exist_ok=True)
    shutil.move(dataset / own, target.resolve())
    edit_info(dataset, **{what: template})
    return dataset, f"meta/info.json {what} leads outside the dataset: {name!r}"


def command(name: str, dataset: Path, tmp_path: Path, checkpoint: Path) -> list[str]:
    return {
        "augment": ["augment", str(dataset), "-c", str(checkpoint), "--camera", CAMERA, "--mode", "latent"],
        "train": ["train", str(dataset), "--out", str(tmp_path / "run"), "--preset", "tiny", "--epochs", "1"],
        "metrics": [
            "metrics",
            str(dataset),
            str(dataset),
            "--gt-key",
            "camera0_tactile",
            "--pred-key",
            "observation.tactile.camera0",
        ],  # fmt: skip
        "inspect": ["inspect", str(dataset)],
        "export": ["export", "lerobot", str(dataset), str(tmp_path / "again")],
    }[name]


@pytest.mark.parametrize("kind", ["data_path ..", "data_path absolute", "video_path .."])
@pytest.mark.parametrize("name", ["augment", "train", "metrics", "inspect", "export"])
def test_every_command_refuses_a_dataset_whose_templates_lead_outside_and_changes_nothing_there(
    exported: Path, tmp_path: Path, checkpoint: Path, capsys: pytest.CaptureFixture[str], kind: str, name: str
) -> None:
    dataset, refusal = hostile(exported, tmp_path, kind)
    before = sha256_of_tree(tmp_path / "outside")
    dataset_before = sha256_of_tree(dataset)
    code, _, err = run_felt(command(name, dataset, tmp_path, checkpoint), capsys)
    text = " ".join(err.split())
    assert code == 2, err
    if name == "export":  # export takes a replay buffer: refused before anything is read
        assert f"{dataset}: is a LeRobot dataset, not a replay buffer" in text
    else:
        assert f"{dataset}: {refusal}" in text
    assert "Traceback" not in err
    assert sha256_of_tree(tmp_path / "outside") == before
    assert sha256_of_tree(dataset) == dataset_before
    written = [
        p
        for p in tmp_path.rglob("*")
        if p.is_file() and p.parts[len(tmp_path.parts)] not in ("ds", "outside")
    ]
    assert written == []  # no output, no staging (train leaves its empty --out folder)


def test_a_camera_named_to_climb_out_is_refused_as_the_video_path_it_makes(exported: Path) -> None:
    ds = LeRobotDir.open(exported)
    span = ds.episodes[0].videos[CAMERA]
    assert ds.video_path(CAMERA, span) == exported / VIDEO
    refusal = "meta/info.json video_path leads outside the dataset: 'videos/../../x/chunk-000/file-000.mp4'"
    with pytest.raises(InputError, match=re.escape(refusal)):
        ds.video_path("../../x", span)


def symlinked(exported: Path, tmp_path: Path, own: str) -> tuple[Path, Path]:
    """A copy of ``exported`` whose file ``own`` is a symlink to a copy outside it (a user's link)."""
    dataset, outside = tmp_path / "ds", tmp_path / "outside" / Path(own).name
    shutil.copytree(exported, dataset)
    outside.parent.mkdir()
    shutil.move(dataset / own, outside)
    (dataset / own).symlink_to(outside)
    return dataset, outside


@pytest.mark.parametrize("own", [DATA, VIDEO])
def test_a_symlink_out_of_the_dataset_is_read_through(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], own: str
) -> None:
    dataset, _ = symlinked(exported, tmp_path, own)
    linked, plain = LeRobotDir.open(dataset), LeRobotDir.open(exported)
    np.testing.assert_array_equal(linked.read(TACTILE), plain.read(TACTILE))
    readers = [VideoFrameReader(ds, CAMERA) for ds in (linked, plain)]
    np.testing.assert_array_equal(readers[0].read(0, 4), readers[1].read(0, 4))
    for reader in readers:
        reader.close()
    code, out, _ = run_felt(["inspect", str(dataset)], capsys)
    assert code == 0 and "LeRobot v3.0" in out


@pytest.mark.parametrize("output", [False, True])
@pytest.mark.parametrize("own", [DATA, VIDEO])
def test_augment_refuses_to_rewrite_a_dataset_through_a_symlink_that_leads_outside(
    exported: Path, tmp_path: Path, checkpoint: Path, own: str, output: bool
) -> None:
    dataset, outside = symlinked(exported, tmp_path, own)
    before = hashlib.sha256(outside.read_bytes()).hexdigest()
    config = AugmentConfig(
        rgb_key=CAMERA, mode="latent", batch_size=4, output=tmp_path / "out" if output else None
    )
    kind = "data file" if own == DATA else "file"
    with pytest.raises(InputError, match=f"{kind} {own} is a symlink leading outside the dataset") as info:
        augment_store(dataset, config, checkpoint=checkpoint)
    assert info.value.path == str(dataset) and "felt does not write through it" in info.value.problem
    assert hashlib.sha256(outside.read_bytes()).hexdigest() == before
    assert (dataset / own).is_symlink() and (dataset / own).resolve() == outside.resolve()
    assert not (tmp_path / "out").exists()
    assert LATENT not in LeRobotDir.open(dataset).features
    # the way out the refusal names: a copy in place of the link, then --resume finishes the run
    (dataset / own).unlink()
    shutil.copy2(outside, dataset / own)
    augment_store(dataset, replace(config, resume=True), checkpoint=checkpoint)
    published = LeRobotDir.open(tmp_path / "out" if output else dataset)
    assert published.features[LATENT]["shape"] == [2, 12, 32, MICRO_GENERATOR.readout_channels]
    assert hashlib.sha256(outside.read_bytes()).hexdigest() == before
