"""`torchrun -m feltcli augment` on 2 CPU processes (gloo): one writer per chunk, markers, exact results.

The 2-process runs are real torchrun launches in a subprocess; the reference is a single-process
run in this process, one torch thread on both sides (torchrun gives each worker one thread).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from feltcli.augment.run import AUGMENT_ATTR, AugmentConfig, AugmentProgress, augment_store
from feltcli.base.distributed import DistContext, ReportedByRankZero
from feltcli.base.errors import ConfigError, StoreError
from feltcli.store.key_ranges import (
    RangeMarker,
    RangeWriter,
    RowRange,
    done_intervals,
    missing_intervals,
    open_key_array,
    plan_shares,
    ranges_folder,
    read_markers,
    share_step,
)
from feltcli.store.replay_buffer import KEY_STATE_ATTR, ReplayBuffer, staged_key_folder
from helpers import forked_felt
from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint, make_store
from helpers.torchrun_launch import torchrun, worker_env, worker_pid

FRAME = MICRO_ENCODER.img_size
# the kill -9 test's store: rank 1 is killed once it has written 16 of its 120 rows, so 104 rows
# (52 batches of 2) are left to kill it in; more rows only cost the resumes and the reference time
KILL_LENGTHS = [120, 120]


@pytest.fixture(scope="module")
def micro_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ck") / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR, seed=1)


def reference(store: Path, checkpoint: Path, key: str, batch_size: int, chunk_rows: int) -> np.ndarray:
    augment_store(
        store, AugmentConfig(key=key, batch_size=batch_size, chunk_rows=chunk_rows), checkpoint=checkpoint
    )
    return ReplayBuffer.open(store).read(key)


# ---------------------------------------------------------------------- planning (pure)
def test_shares_are_balanced_chunk_aligned_and_cover_the_missing_rows_once() -> None:
    missing = [RowRange(0, 96), RowRange(160, 992), RowRange(1200, 1203)]  # 1203: the key's last row
    shares = plan_shares(missing, world_size=3, step=16)
    rows = [sum(len(r) for r in share) for share in shares]
    assert sum(rows) == 96 + 832 + 3 and max(rows) - min(rows) <= 16
    covered = sorted((r.lo, r.hi) for share in shares for r in share)
    merged = done_intervals([RangeMarker(lo, hi, hi) for lo, hi in covered])
    assert merged == missing  # every missing row exactly once, nothing else
    for share in shares:
        for r in share:
            assert r.lo % 16 == 0 and (r.hi % 16 == 0 or r.hi == 1203)
    tiny = plan_shares([RowRange(0, 8)], world_size=4, step=8)  # fewer chunks than ranks
    assert sorted(tiny, key=len) == [[], [], [], [RowRange(0, 8)]]


def test_share_boundaries_are_whole_batches_when_that_is_affordable() -> None:
    assert share_step(chunk_rows=512, batch_size=32, n_rows=100_000, world_size=8) == 512
    assert share_step(chunk_rows=4, batch_size=32, n_rows=100_000, world_size=8) == 32
    assert share_step(chunk_rows=6, batch_size=5, n_rows=100, world_size=2) == 6  # lcm 30: too coarse


def test_written_rows_are_the_prefix_plus_each_markers_part() -> None:
    markers = [RangeMarker(64, 128, 96), RangeMarker(128, 200, 128), RangeMarker(200, 300, 300)]
    done = done_intervals(markers, prefix_rows=32)
    assert done == [RowRange(0, 32), RowRange(64, 96), RowRange(200, 300)]
    assert missing_intervals(done, 310) == [RowRange(32, 64), RowRange(96, 200), RowRange(300, 310)]


def test_range_writer_writes_only_its_own_chunks(tmp_path: Path) -> None:
    path = make_store(tmp_path / "s.zarr", [20], FRAME)
    with ReplayBuffer.open(path, "a") as rb:
        rb.add_key("k", row_shape=(3,), dtype=np.float32, chunk_rows=4)
    array, folder = open_key_array(path, "k"), ranges_folder(path, "k")
    folder.mkdir()
    with pytest.raises(StoreError, match="chunk boundaries"):
        RangeWriter(array, folder, RowRange(2, 8))
    writer = RangeWriter(array, folder, RowRange(8, 20), rank=1)
    with pytest.raises(StoreError, match="whole number of 4-row chunks"):
        writer.append(np.ones((3, 3), np.float32))
    writer.append(np.full((8, 3), 2.0, np.float32))
    (marker,) = read_markers(folder)
    assert (marker.lo, marker.hi, marker.done_to, marker.rank, marker.rows_written) == (8, 20, 16, 1, 8)
    writer.append(np.full((4, 3), 3.0, np.float32))  # the key's last (here whole) chunk
    assert not (path / "data" / "k").exists()  # built outside data/ until it is complete
    chunk_files = sorted(p.name for p in staged_key_folder(path, "k").iterdir() if p.name[0].isdigit())
    assert chunk_files == ["2.0", "3.0", "4.0"]  # chunks 0 and 1 belong to another writer: untouched
    with pytest.raises(StoreError, match="past the end"):
        writer.append(np.ones((4, 3), np.float32))
    assert ReplayBuffer.open(path).key_state("k").rows_done == 0  # the key's own counter is not touched


def test_zip_output_is_refused_for_a_multi_process_run_on_every_rank(
    tmp_path: Path, micro_checkpoint: Path
) -> None:
    store = make_store(tmp_path / "s.zarr", [5], FRAME)
    config = AugmentConfig(output=tmp_path / "out.zarr.zip")
    # refused before any collective, so no process group is needed to see it
    with pytest.raises(
        ConfigError, match=r"\.zarr\.zip output cannot be written by 2 processes.*--output NEW\.zarr"
    ):
        augment_store(store, config, checkpoint=micro_checkpoint, dist=DistContext(0, 2, 0, 2))
    with pytest.raises(ReportedByRankZero):
        augment_store(store, config, checkpoint=micro_checkpoint, dist=DistContext(1, 2, 1, 2))
    assert not (tmp_path / "out.zarr.zip").exists()


# ---------------------------------------------------------------------- torchrun, 2 processes
@pytest.mark.slow
def test_two_processes_write_the_same_key_as_one_bit_for_bit(tmp_path: Path, micro_checkpoint: Path) -> None:
    """Slow by nature: a real torchrun launch (forked, its two workers forked from it)."""
    # 52 rows: chunks span episodes, the ranks' cut (row 24) falls inside episode 1 and the last
    # chunk is a partial one (rank 1's)
    store = make_store(tmp_path / "s.zarr", [17, 13, 22], FRAME)
    report_path = tmp_path / "report.json"
    out = tmp_path / "out.zarr"
    run = forked_felt.run(
        torchrun("augment", str(store), "-c", str(micro_checkpoint), "--output", str(out),
                 "--batch-size", "4", "--chunk-rows", "8", "--json", str(report_path)),  # fmt: skip
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.count("felt augment") == 1  # one summary: rank 0's
    expected = reference(store, micro_checkpoint, "ref", batch_size=4, chunk_rows=8)
    rb = ReplayBuffer.open(out)
    np.testing.assert_array_equal(rb.read("camera0_tactile"), expected)
    assert rb.key_attrs("camera0_tactile")[KEY_STATE_ATTR] == {"complete": True, "rows_done": 52}
    assert not ranges_folder(out, "camera0_tactile").exists()  # markers go once the key is complete
    report = json.loads(report_path.read_text())
    assert report["world_size"] == 2 and report["rows_written"] == 52
    assert [r["rank"] for r in report["ranks"]] == [0, 1]
    assert [r["rows_written"] for r in report["ranks"]] == [24, 28]  # balanced, cut at a chunk boundary
    assert rb.key_attrs("camera0_tactile")[AUGMENT_ATTR]["runs"] == [
        {"from_row": 0, "batch_size": 4, "device": "cpu", "world_size": 2}
    ]


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the worker processes through /proc")
def test_kill_9_one_rank_fails_the_run_clearly_and_resume_equals_one_process(
    tmp_path: Path, micro_checkpoint: Path
) -> None:
    """Slow by nature: two real torchrun launches, the killed one and the resume (forked, each with
    two workers forked from it)."""
    store = make_store(tmp_path / "big.zarr", KILL_LENGTHS, FRAME)
    args = ["augment", str(store), "-c", str(micro_checkpoint), "--batch-size", "2", "--chunk-rows", "8"]
    launcher = forked_felt.start(
        torchrun(*args), env=worker_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    folder = ranges_folder(store, "camera0_tactile")
    killed = None
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline and launcher.poll() is None and killed is None:
            markers = [m for m in read_markers(folder) if m.rank == 1] if folder.is_dir() else []
            if markers and markers[0].done_to - markers[0].lo >= 16:
                pid = worker_pid(launcher.pid, rank=1)
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                    killed = markers[0]
            time.sleep(0.02)
        _, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert killed is not None, f"the run ended before rank 1 could be killed: {stderr[-3000:]}"
    assert launcher.returncode != 0
    assert "rank      : 1" in stderr and "SIGKILL" in stderr  # torchrun names the dead rank and the signal
    rb = ReplayBuffer.open(store)
    assert "camera0_tactile" not in rb.keys() and not rb.key_state("camera0_tactile").complete
    left = read_markers(folder)
    written = sum(m.done_to - m.lo for m in left)
    assert 16 <= written < sum(KILL_LENGTHS) and all(m.done_to % 8 == 0 for m in left)

    # one process continues the multi-process key from its markers (stopped again by Ctrl-C) ...
    def interrupt(event: AugmentProgress) -> None:
        if event.phase == "infer" and event.done >= written + 40:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        augment_store(store, AugmentConfig(resume=True), checkpoint=micro_checkpoint, progress=interrupt)
    after_single = sum(m.done_to - m.lo for m in read_markers(folder))
    assert after_single >= written + 32

    # ... and 2 processes finish it, computing only the rows still missing
    report_path = tmp_path / "resume.json"
    run = forked_felt.run(
        torchrun(*args[:4], "--resume", "--json", str(report_path)),
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(report_path.read_text())
    assert report["resumed_from_row"] == after_single
    assert report["rows_written"] == sum(KILL_LENGTHS) - after_single
    expected = reference(store, micro_checkpoint, "ref", batch_size=2, chunk_rows=8)
    rb = ReplayBuffer.open(store)
    np.testing.assert_array_equal(rb.read("camera0_tactile"), expected)
    runs = rb.key_attrs("camera0_tactile")[AUGMENT_ATTR]["runs"]
    assert [r.get("world_size") for r in runs] == [2, 1, 2] and not folder.exists()


@pytest.mark.slow
def test_two_processes_resume_a_key_a_single_process_started(tmp_path: Path, micro_checkpoint: Path) -> None:
    """Slow by nature: a real torchrun launch (forked, its two workers forked from it)."""
    store = make_store(tmp_path / "s.zarr", [30, 34], FRAME)
    config = AugmentConfig(mode="latent", latent_pool="mean", key="z", batch_size=4, chunk_rows=8)

    def interrupt(event: AugmentProgress) -> None:
        if event.phase == "infer" and event.done >= 20:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        augment_store(store, config, checkpoint=micro_checkpoint, progress=interrupt)
    assert ReplayBuffer.open(store).key_state("z").rows_done == 16
    run = forked_felt.run(
        torchrun("augment", str(store), "-c", str(micro_checkpoint), "--mode", "latent",
                 "--latent-pool", "mean", "--key", "z", "--resume"),  # fmt: skip
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    augment_store(store, replace(config, key="ref"), checkpoint=micro_checkpoint)
    rb = ReplayBuffer.open(store)
    np.testing.assert_array_equal(rb.read("z"), rb.read("ref"))
    assert [r["from_row"] for r in rb.key_attrs("z")[AUGMENT_ATTR]["runs"]] == [0, 16]
