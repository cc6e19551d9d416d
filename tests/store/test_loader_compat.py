"""Stores open in UMI / Diffusion Policy / Touch-in-the-Wild training code, at every moment.

The loader is ``umi_like_loader.py``, run with zarr-python 2.x (``FELT_ZARR2_PYTHON``, set by
``make test``): their codec class, their copy into a ``MemoryStore``, their shape assertion, their
samplers. It imports nothing of feltcli, so what it accepts is what those loaders accept.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from feltcli import ReplayBuffer
from feltcli.augment.run import AugmentConfig, augment_store
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.store.replay_buffer import JOURNAL_FILE
from feltcli.sync.dataset import SyncSettings, sync_dataset
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint
from helpers.store_moments import kill_each, snapshots_of, writes_counted

ZARR2 = os.environ.get("FELT_ZARR2_PYTHON")
pytestmark = pytest.mark.skipif(
    not ZARR2, reason="FELT_ZARR2_PYTHON is not set (make test sets it to a zarr-python 2.x environment)"
)
HELPERS = Path(__file__).parents[1] / "helpers"
LOADER = HELPERS / "umi_like_loader.py"
SIZE = 64
RAW = DemoConfig(n_episodes=3, duration_s=1.2, width=160, height=120, dropout_episodes=(1,), seed=5)
# every-moment augment test: 133 rows in 32-row chunks are five chunk commits per tactile key, enough
# moments between them; each write is a snapshot copied and opened in their loaders, so 8-row chunks
# only cost time. (The kill -9 test keeps 8-row chunks: its kill points are fractions of the writes.)
AUGMENT_CHUNK_ROWS = 32
VISION_KEYS = [
    "camera0_rgb",
    "robot0_eef_pos",
    "robot0_eef_rot_axis_angle",
    "robot0_gripper_width",
    "timestamp",
]


def their_loaders(
    stores: list[Path], tmp: Path, *, samplers: bool = True, dump: Path | None = None
) -> list[dict]:
    out = tmp / f"loader-{len(list(tmp.glob('loader-*.json')))}.json"
    args = [ZARR2, str(LOADER), *(["--no-samplers"] if not samplers else [])]
    args += [*(["--dump", str(dump)] if dump else []), str(out), *map(str, stores)]
    subprocess.run(args, check=True, timeout=600)
    return json.loads(out.read_text())


def assert_opens(result: dict) -> None:
    assert result["ok"], f"{result['path']}: {result.get('error')}\n{result.get('traceback')}"
    assert not result["sampler_problems"], result["sampler_problems"]


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("raw") / "raw"
    generate_raw_dataset(out, RAW)
    return out


@pytest.fixture(scope="module")
def synced(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synced") / "synced.zarr"
    sync_dataset(raw, out, SyncSettings(size=SIZE))
    return out


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


def vision_only(synced: Path, path: Path) -> Path:
    ReplayBuffer.open(synced).copy_to(path, keys=VISION_KEYS).close()
    return path


def test_synced_folder_zip_and_lossy_stores_open_in_their_loaders(
    raw: Path, synced: Path, tmp_path: Path
) -> None:
    zipped = tmp_path / "synced.zarr.zip"
    lossy = tmp_path / "lossy.zarr"
    sync_dataset(raw, zipped, SyncSettings(size=SIZE))
    sync_dataset(raw, lossy, SyncSettings(size=SIZE, image_codec="jpegxl-lossy"))
    results = their_loaders([synced, zipped, lossy], tmp_path, dump=tmp_path / "dump")
    for result in results:
        assert_opens(result)
    folder = results[0]
    assert folder["keys"]["camera0_rgb"]["shape"][1:] == [SIZE, SIZE, 3]
    assert folder["keys"]["camera0_rgb"]["dtype"] == "uint8"
    assert folder["keys"]["camera0_tactile"]["shape"][1:] == [12, 64]
    assert folder["keys"]["camera0_tactile"]["dtype"] == "float32"
    assert folder["episode_ends_dtype"] == "int64"
    assert folder["episode_ends"] == ReplayBuffer.open(synced).episode_ends.tolist()  # 2 kept, 1 rejected
    assert len(folder["episode_ends"]) == 2 and folder["sequences"] > 0
    assert results[1]["keys"] == folder["keys"]  # the zip holds the same rows, bit for bit
    dumped = np.load(tmp_path / "dump" / "0.npz")
    rb = ReplayBuffer.open(synced)
    for key in rb.keys():  # their codec class decodes exactly the stored frames
        np.testing.assert_array_equal(dumped[f"data/{key}"], rb.read(key), err_msg=key)
    lossy_rgb = np.load(tmp_path / "dump" / "2.npz")["data/camera0_rgb"].astype(int)
    assert np.abs(lossy_rgb - rb.read("camera0_rgb").astype(int)).mean() < 4


@pytest.mark.slow
def test_augmented_stores_of_both_modes_open_in_their_loaders(
    synced: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """Slow: three augment runs, and both samplers over every sequence of two stores."""
    store = vision_only(synced, tmp_path / "vision_only.zarr")
    augment_store(store, AugmentConfig(mode="tactile", batch_size=8), checkpoint=checkpoint)
    augment_store(store, AugmentConfig(mode="latent", batch_size=8), checkpoint=checkpoint)
    zipped = tmp_path / "augmented.zarr.zip"
    augment_store(
        vision_only(synced, tmp_path / "v2.zarr"),
        AugmentConfig(mode="tactile", output=zipped),
        checkpoint=checkpoint,
    )
    results = their_loaders([store, zipped], tmp_path, dump=tmp_path / "dump")
    for result in results:
        assert_opens(result)
    keys = results[0]["keys"]
    assert keys["camera0_tactile"]["shape"][1:] == [12, 64] and keys["camera0_tactile"]["dtype"] == "float32"
    assert keys["camera0_tactile_latent"]["dtype"] == "float16"
    rb = ReplayBuffer.open(store)
    dumped = np.load(tmp_path / "dump" / "0.npz")
    for key in ("camera0_tactile", "camera0_tactile_latent"):
        np.testing.assert_array_equal(dumped[f"data/{key}"], rb.read(key), err_msg=key)
    assert results[1]["keys"]["camera0_tactile"] == keys["camera0_tactile"]


def in_commit(store: Path) -> bool:
    """Whether the journal says an episode's commit was under way (shapes grown, episode_ends not yet)."""
    journal = store / JOURNAL_FILE
    return journal.is_file() and json.loads(journal.read_text())["op"] == "commit"


def loads_or_is_in_the_commit_window(store: Path, result: dict, n_keys: int, window: list[int]) -> bool:
    """A store opens in their loaders; the only exception is the documented commit window: the K
    keys' shapes already grown and episode_ends about to grow. zarr writes an array's .zarray and
    .zattrs together in either order, so the window is at most 2 files per key, episode_ends' new
    chunk, and episode_ends' .zattrs if it lands before its .zarray."""
    if result["ok"]:
        window.clear()
        return True
    window.append(1)
    return (
        in_commit(store) and "rows, episode_ends[-1] is" in result["error"] and len(window) <= 2 * n_keys + 2
    )


def check_every_moment(snapshots: list[Path], final: dict, tmp_path: Path) -> None:
    """Each snapshot opens in their loaders and shows only whole episodes / whole keys of the final store."""
    assert len(snapshots) > 10
    results = their_loaders(snapshots, tmp_path, samplers=False)
    ends = final["episode_ends"]
    window: list[int] = []
    in_window = 0
    for snapshot, result in zip(snapshots, results, strict=True):
        moment = snapshot.parent.name
        assert loads_or_is_in_the_commit_window(snapshot, result, len(final["versions"]), window), (
            f"moment {moment}: {result.get('error')}"
        )
        if not result["ok"]:
            in_window += 1
            continue
        seen = result["episode_ends"]
        assert seen == ends[: len(seen)], f"moment {moment}: episode_ends {seen}"
        for key, value in result["keys"].items():
            versions = final["versions"][key]
            assert any(value["episode_sha256"] == v[: len(seen)] for v in versions), (
                f"moment {moment}: data/{key} holds rows no complete write produced"
            )
    assert in_window < len(snapshots)  # the window is a few writes per commit (bounded above), not the run


def final_state(stores: list[Path], tmp_path: Path) -> dict:
    """episode_ends and per-key episode digests of the finished store(s): the allowed versions."""
    results = their_loaders(stores, tmp_path, samplers=False)
    versions: dict[str, list[list[str]]] = {}
    for result in results:
        assert_opens(result)
        for key, value in result["keys"].items():
            versions.setdefault(key, []).append(value["episode_sha256"])
    return {"episode_ends": results[-1]["episode_ends"], "versions": versions}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_store_opens_in_their_loaders_at_every_moment_of_a_sync(
    raw: Path, tmp_path: Path, workers: int
) -> None:
    out = tmp_path / "out.zarr"
    with snapshots_of(out, tmp_path / "moments") as snapshots:
        sync_dataset(raw, out, SyncSettings(size=SIZE), workers=workers, block_frames=8)
    check_every_moment(snapshots, final_state([out], tmp_path), tmp_path)


@pytest.mark.slow
def test_a_store_opens_in_their_loaders_at_every_moment_of_augment(
    synced: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """Slow: three augment runs, the store copied and opened in their loaders at each of their
    ~100 writes."""
    store = vision_only(synced, tmp_path / "vision_only.zarr")
    before = shutil.copytree(store, tmp_path / "before.zarr")
    with snapshots_of(store, tmp_path / "moments") as snapshots:
        augment_store(
            store,
            AugmentConfig(mode="tactile", batch_size=8, chunk_rows=AUGMENT_CHUNK_ROWS),
            checkpoint=checkpoint,
        )
        augment_store(store, AugmentConfig(mode="latent", batch_size=8), checkpoint=checkpoint)
        first = shutil.copytree(store, tmp_path / "first.zarr", ignore=shutil.ignore_patterns("*.partial"))
        other = make_checkpoint(tmp_path / "other.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=2)
        augment_store(
            store,
            AugmentConfig(mode="tactile", overwrite=True, chunk_rows=AUGMENT_CHUNK_ROWS),
            checkpoint=other,
        )
    # every moment shows the store before, the first tactile key, or the replacement: never a mix
    check_every_moment(snapshots, final_state([before, first, store], tmp_path), tmp_path)


def moments_count(snapshots_dir: Path) -> int:
    return len(list(snapshots_dir.iterdir()))


def test_kill_9_at_several_points_of_a_sync_leaves_a_loadable_store_and_resume_is_identical(
    raw: Path, synced: Path, tmp_path: Path
) -> None:
    with writes_counted(tmp_path / "count.zarr") as count:
        sync_dataset(raw, tmp_path / "count.zarr", SyncSettings(size=SIZE), block_frames=8)
    writes = count[0]
    reference = final_state([synced], tmp_path)
    killed = [tmp_path / f"killed-{fraction}.zarr" for fraction in (0.05, 0.3, 0.55, 0.8, 0.95)]
    runs = [
        (max(1, int(fraction * writes)), out, ["sync", str(raw), str(out), "--size", str(SIZE), "-w", "1"]
         + ["--block-frames", "8", "-q"])
        for fraction, out in zip((0.05, 0.3, 0.55, 0.8, 0.95), killed, strict=True)
    ]  # fmt: skip
    assert kill_each(runs) == [-9] * len(runs)
    results = their_loaders(killed, tmp_path, samplers=False)
    for out, result in zip(killed, results, strict=True):
        if out.exists():  # else killed before the first episode's commit: no store appeared yet
            n_keys = len(reference["versions"])
            assert loads_or_is_in_the_commit_window(out, result, n_keys, []), (
                f"{out.name}: {result.get('error')}"
            )
            if result["ok"]:
                seen = result["episode_ends"]
                assert seen == reference["episode_ends"][: len(seen)]
        sync_dataset(raw, out, SyncSettings(size=SIZE), resume=True)
    for result in their_loaders(killed, tmp_path, samplers=False):
        assert result["episode_ends"] == reference["episode_ends"]
        assert {k: [v["episode_sha256"]] for k, v in result["keys"].items()} == reference["versions"]


@pytest.mark.slow
def test_kill_9_at_several_points_of_augment_leaves_a_loadable_store_and_resume_is_identical(
    synced: Path, checkpoint: Path, tmp_path: Path
) -> None:
    """Slow: four augment processes killed (forked, helpers/forked_felt), four resumes and a
    reference run."""
    config = AugmentConfig(mode="tactile", batch_size=8, chunk_rows=8)
    reference = vision_only(synced, tmp_path / "reference.zarr")
    with writes_counted(reference) as count:
        augment_store(reference, config, checkpoint=checkpoint)
    writes = count[0]
    expected = final_state([reference], tmp_path)
    runs = []
    for fraction in (0.2, 0.5, 0.8, 0.97):
        store = vision_only(synced, tmp_path / f"killed-{fraction}.zarr")
        args = ["augment", str(store), "--checkpoint", str(checkpoint), "--mode", "tactile"]
        args += ["--batch-size", "8", "--chunk-rows", "8"]
        runs.append((max(1, int(fraction * writes)), store, args))
    assert kill_each(runs) == [-9] * len(runs)
    killed = [store for _, store, _ in runs]
    for store, result in zip(killed, their_loaders(killed, tmp_path, samplers=False), strict=True):
        assert result["ok"], f"{store.name}: {result.get('error')}"
        if "camera0_tactile" in result["keys"]:  # visible only once complete
            assert [result["keys"]["camera0_tactile"]["episode_sha256"]] == expected["versions"][
                "camera0_tactile"
            ]
        augment_store(store, AugmentConfig(mode="tactile", batch_size=8, resume=True), checkpoint=checkpoint)
    for result in their_loaders(killed, tmp_path, samplers=False):
        assert {k: [v["episode_sha256"]] for k, v in result["keys"].items()} == expected["versions"]


def test_a_store_opens_in_their_loaders_at_every_moment_of_a_merge(
    raw: Path, synced: Path, tmp_path: Path, monkeypatch
) -> None:
    from feltcli.store.merge import merge_stores

    monkeypatch.setattr("feltcli.store.merge.COMMIT_FRAMES", 1)  # a commit per episode: moments to look at

    second = tmp_path / "second.zarr"
    ReplayBuffer.open(synced).copy_to(second).close()
    out = tmp_path / "merged.zarr"
    with snapshots_of(out, tmp_path / "moments") as snapshots:
        merge_stores([synced, second], out, prefix_names=True)
    check_every_moment(snapshots, final_state([out], tmp_path), tmp_path)
