"""`felt merge` and sharded `felt sync`: equal to one sync, frames byte for byte, refusals, resume."""

from __future__ import annotations

import json
import shlex
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError, StoreError
from feltcli.cli import main
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.store.merge import merge_stores
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.dataset import SyncSettings, sync_dataset
from feltcli.sync.sharding import assign_shards, parse_shard
from helpers import forked_felt
from helpers.store_moments import kill_each, writes_counted
from helpers.torchrun_launch import torchrun, worker_env

HELPERS = Path(__file__).parents[1] / "helpers"
RAW = DemoConfig(n_episodes=5, duration_s=1.0, width=160, height=120, dropout_episodes=(3,), seed=6)
SETTINGS = SyncSettings(size=32)
SYNC = ["--size", "32", "-w", "1", "-q"]


def store_files(path: Path) -> dict[str, bytes]:
    """Every data chunk and the episode ends, byte for byte (attributes hold run times: left out)."""
    out = {}
    for file in sorted(path.rglob("*")):
        rel = file.relative_to(path).as_posix()
        if (
            file.is_file()
            and (rel.startswith("data/") or rel.startswith("meta/"))
            and not rel.endswith(".zattrs")
        ):
            out[rel] = file.read_bytes()
    return out


def assert_same_store(a: Path, b: Path) -> None:
    got, want = store_files(a), store_files(b)
    assert sorted(got) == sorted(want)
    for name in want:
        assert got[name] == want[name], name
    ra, rb = ReplayBuffer.open(a), ReplayBuffer.open(b)
    assert ra.episode_names == rb.episode_names
    assert ra.attrs.get("sync_settings") == rb.attrs.get("sync_settings")


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        main(args)
    return int(info.value.code or 0), capsys.readouterr().err


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("raw") / "raw"
    generate_raw_dataset(out, RAW)
    return out


@pytest.fixture(scope="module")
def one_run(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("one") / "all.zarr"
    sync_dataset(raw, out, SETTINGS)
    return out


@pytest.fixture(scope="module")
def halves(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two collection "days": episodes 0, 2, 4 and 1, 3 (3 is rejected), each synced alone."""
    base = tmp_path_factory.mktemp("halves")
    stores = []
    for name, picks in (("day_a", (0, 2, 4)), ("day_b", (1, 3))):
        folder = base / f"raw_{name}"
        folder.mkdir()
        for i in picks:
            shutil.copytree(raw / f"episode_{i:03d}", folder / f"episode_{i:03d}")
        sync_dataset(folder, base / f"{name}.zarr", SETTINGS)
        stores.append(base / f"{name}.zarr")
    return stores[0], stores[1]


def test_merging_in_name_order_equals_one_sync_of_all_episodes(one_run: Path, halves, tmp_path: Path) -> None:
    out = tmp_path / "merged.zarr"
    report = merge_stores(list(halves), out, order="name")
    assert_same_store(out, one_run)
    assert report.episodes == 4 and report.bytes_copied > 0
    rb = ReplayBuffer.open(out)
    sources = rb.attrs["episode_sources"]
    assert sources["episode_001"] == {"store": str(halves[1]), "episode": "episode_001"}
    assert sorted(rb.attrs["sync_episodes"]) == rb.episode_names  # each episode's sync statistics


def test_merging_in_input_order_keeps_each_store_together_and_copies_frames_as_they_are(
    halves, tmp_path: Path
) -> None:
    out = tmp_path / "merged.zarr.zip"  # a zip output
    merge_stores(list(halves), out)
    rb, a, b = ReplayBuffer.open(out), ReplayBuffer.open(halves[0]), ReplayBuffer.open(halves[1])
    assert rb.episode_names == a.episode_names + b.episode_names
    for key in rb.keys():
        np.testing.assert_array_equal(rb.read(key), np.concatenate([a.read(key), b.read(key)]), err_msg=key)
    for i in range(a.n_steps):  # the compressed frames themselves
        assert (
            rb.read_encoded_rows("camera0_rgb", i, i + 1).chunk_bytes()
            == a.read_encoded_rows("camera0_rgb", i, i + 1).chunk_bytes()
        )


def test_incomparable_inputs_and_differing_settings_are_refused_with_the_reason(
    raw: Path, halves, tmp_path: Path
) -> None:
    day_a, day_b = halves
    one = tmp_path / "raw_one"
    shutil.copytree(raw / "episode_001", one / "episode_001")
    small = tmp_path / "small.zarr"
    sync_dataset(one, small, SyncSettings(size=16))
    with pytest.raises(
        StoreError, match=r"camera0_rgb: frames of .* are uint8 \(32, 32, 3\), .* \(16, 16, 3\)"
    ):
        merge_stores([day_a, small], tmp_path / "o.zarr")
    lossy = tmp_path / "lossy.zarr"
    sync_dataset(one, lossy, SyncSettings(size=32, image_codec="jpegxl-lossy"))
    with pytest.raises(StoreError, match="stored as jpegxl, .* as jpegxl-lossy"):
        merge_stores([day_a, lossy], tmp_path / "o.zarr")
    late = tmp_path / "late.zarr"
    sync_dataset(one, late, SyncSettings(size=32, rgb_latency_s=0.3))
    with pytest.raises(
        StoreError, match=r"different settings: RGB latency: .*day_a.zarr 0.315, .*late.zarr 0.3"
    ):
        merge_stores([day_a, late], tmp_path / "o.zarr")
    mixed = tmp_path / "mixed.zarr"
    report = merge_stores([day_a, late], mixed, allow_mixed_settings=True)
    rb = ReplayBuffer.open(mixed)
    assert report.mixed_settings and "sync_settings" not in rb.attrs
    assert rb.attrs["episode_sync_settings"]["episode_001"]["rgb_latency_s"] == 0.3
    assert rb.attrs["episode_sync_settings"]["episode_000"]["rgb_latency_s"] == 0.315
    vision = tmp_path / "vision.zarr"
    ReplayBuffer.open(day_b).copy_to(vision, keys=["camera0_rgb", "timestamp"]).close()
    with pytest.raises(StoreError, match=r"key 'camera0_tactile' is missing from .*vision.zarr"):
        merge_stores([day_a, vision], tmp_path / "o.zarr")
    merge_stores([day_a, vision], tmp_path / "two_keys.zarr", keys=["camera0_rgb", "timestamp"])
    assert ReplayBuffer.open(tmp_path / "two_keys.zarr").keys() == ["camera0_rgb", "timestamp"]
    assert not (tmp_path / "o.zarr").exists()  # nothing was written by a refusal


def test_repeated_episode_names_are_refused_unless_prefixed(halves, tmp_path: Path) -> None:
    copy = tmp_path / "day_a_again.zarr"
    shutil.copytree(halves[0], copy)
    with pytest.raises(
        StoreError, match="episode 'episode_000' is in .*day_a.zarr and in .*day_a_again.zarr"
    ):
        merge_stores([halves[0], copy], tmp_path / "o.zarr")
    merge_stores([halves[0], copy], tmp_path / "o.zarr", prefix_names=True)
    names = ReplayBuffer.open(tmp_path / "o.zarr").episode_names
    assert names[:2] == ["day_a/episode_000", "day_a/episode_002"] and names[3] == "day_a_again/episode_000"


def test_kill_9_during_a_merge_then_resume_equals_an_uninterrupted_merge(
    one_run: Path, halves, tmp_path: Path
) -> None:
    with writes_counted(tmp_path / "count.zarr") as count:
        merge_stores(list(halves), tmp_path / "count.zarr", order="name")
    writes = count[0]
    killed = [tmp_path / f"killed-{fraction}.zarr" for fraction in (0.3, 0.7)]
    merge = ["merge", str(halves[0]), str(halves[1])]
    runs = [(int(fraction * writes), out, [*merge, str(out), "--order", "name", "-q"])
            for fraction, out in zip((0.3, 0.7), killed, strict=True)]  # fmt: skip
    assert kill_each(runs) == [-9, -9]
    for out in killed:
        if out.exists():
            done = ReplayBuffer.open(out).episode_names  # only whole episodes, a prefix of the plan
            assert done == ReplayBuffer.open(one_run).episode_names[: len(done)]
        merge_stores(list(halves), out, order="name", resume=True)
        assert_same_store(out, one_run)


def test_resume_refuses_a_store_that_is_not_this_merge(halves, tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    merge_stores([halves[0]], out)
    with pytest.raises(StoreError, match="not written by a felt merge of these inputs"):
        merge_stores([halves[1], halves[0]], out, resume=True)
    with pytest.raises(StoreError, match="already exists") as refused:
        merge_stores([halves[0]], out)
    assert "--resume" in refused.value.hint  # issue 27, case 7: merge names its own --resume


def test_a_subset_of_episodes_is_copied_in_the_given_order_with_its_indices(halves, tmp_path: Path) -> None:
    out = tmp_path / "subset.zarr"
    report = merge_stores(list(halves), out, episodes=[[2, 0], [0]], attrs={"picked_by": "test"})
    assert report.episodes == 3 and report.episodes_written == 3
    rb, a, b = ReplayBuffer.open(out), ReplayBuffer.open(halves[0]), ReplayBuffer.open(halves[1])
    assert rb.episode_names == ["episode_004", "episode_000", "episode_001"]
    for k, (src, index) in enumerate([(a, 2), (a, 0), (b, 0)]):
        sl, dst = src.episode_slice(index), rb.episode_slice(k)
        for key in rb.keys():
            np.testing.assert_array_equal(rb.read(key, dst.start, dst.stop), src.read(key, sl.start, sl.stop))
        assert (
            rb.read_encoded_rows("camera0_rgb", dst.start, dst.stop).chunk_bytes()
            == src.read_encoded_rows("camera0_rgb", sl.start, sl.stop).chunk_bytes()
        )
    assert rb.attrs["episode_sources"]["episode_004"] == {
        "store": str(halves[0]),
        "episode": "episode_004",
        "index": 2,
    }
    assert rb.attrs["picked_by"] == "test"
    assert rb.attrs["feltcli_merge"]["episodes"] == [[2, 0], [0]]
    assert sorted(rb.attrs["sync_episodes"]) == sorted(rb.episode_names)
    rb.close()
    by_name = merge_stores(list(halves), tmp_path / "by_name.zarr", episodes=[[2, 0], [0]], order="name")
    assert by_name.episodes == 3
    assert ReplayBuffer.open(tmp_path / "by_name.zarr").episode_names == [
        "episode_000",
        "episode_001",
        "episode_004",
    ]
    with pytest.raises(StoreError, match="not written by a felt merge of these inputs"):
        merge_stores(list(halves), out, episodes=[[2], [0]], resume=True)  # another subset
    again = merge_stores(list(halves), out, episodes=[[2, 0], [0]], resume=True)
    assert again.episodes_skipped == 3 and again.episodes_written == 0
    with pytest.raises(ConfigError, match=r"episode 3 is out of range \(the store has 3\)"):
        merge_stores(list(halves), tmp_path / "o.zarr", episodes=[[3], []])
    with pytest.raises(ConfigError, match="1 episode lists for 2 input stores"):
        merge_stores(list(halves), tmp_path / "o.zarr", episodes=[[0]])
    assert not (tmp_path / "o.zarr").exists()


def test_felt_merge_cli_prints_a_summary_and_refuses_too_few_paths(halves, tmp_path: Path, capsys) -> None:
    out = tmp_path / "o.zarr"
    code, _ = run(["merge", str(halves[0]), str(halves[1]), str(out), "--order", "name", "-q",
                   "--json", str(tmp_path / "m.json")], capsys)  # fmt: skip
    assert code == 0
    report = json.loads((tmp_path / "m.json").read_text())
    assert report["felt"]["command"] == "merge" and report["episodes_written"] == 4
    code, err = run(["merge", str(out)], capsys)
    assert code == 2 and "at least two paths" in err


# ---------------------------------------------------------------------- sharding
def test_shards_are_balanced_by_frames_and_stable_when_episodes_are_added() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(100, 5000, 200).tolist()
    shards = assign_shards(frames, 4)
    load = np.bincount(shards, weights=frames, minlength=4)
    assert load.max() - load.mean() <= max(frames)  # greedy list scheduling's bound
    assert load.max() / load.mean() < 1.05
    more = assign_shards([*frames, *rng.integers(100, 5000, 50).tolist()], 4)
    assert more[: len(frames)] == shards  # episodes recorded later move no earlier one
    assert assign_shards([10, 10, 10], 5) == [0, 1, 2]
    assert parse_shard(" 3/8 ") == (3, 8)
    for bad in ("8/8", "-1/4", "1/0", "one/two"):
        with pytest.raises(ConfigError):
            parse_shard(bad)


def test_shards_then_merge_by_name_equal_one_sync(raw: Path, one_run: Path, tmp_path: Path, capsys) -> None:
    parts = []
    for i in range(3):
        part = tmp_path / f"part-{i}.zarr"
        code, _ = run(["sync", str(raw), str(part), *SYNC, "--shard", f"{i}/3"], capsys)
        assert code == 0
        parts.append(part)
    names = [ReplayBuffer.open(p).episode_names if p.exists() else [] for p in parts]
    assert sorted(n for share in names for n in share) == ReplayBuffer.open(one_run).episode_names
    assert all(share for share in names)  # 5 episodes of about equal length over 3 shares
    code, _ = run(["merge", *map(str, parts), str(tmp_path / "all.zarr"), "--order", "name", "-q"], capsys)
    assert code == 0
    assert_same_store(tmp_path / "all.zarr", one_run)
    code, _ = run(["sync", str(raw), str(tmp_path / "empty.zarr"), *SYNC, "--shard", "7/8"], capsys)
    assert code == 0 and not (tmp_path / "empty.zarr").exists()  # a share with no episode is no error


@pytest.mark.slow
def test_sync_under_torchrun_equals_one_process_and_a_failed_rank_resumes(
    raw: Path, one_run: Path, tmp_path: Path
) -> None:
    """Slow: three real torchrun launches (a fresh run, a failed rank, its resume), each a torchrun and
    two workers (forked, helpers/forked_felt, but for the failed rank's launch: new interpreters)."""
    out = tmp_path / "out.zarr"
    args = ["sync", str(raw), str(out), *SYNC]
    done = forked_felt.run(torchrun(*args), env=worker_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert_same_store(out, one_run)
    assert not (tmp_path / "out.zarr.parts").exists()

    # rank 1's part was synced with other settings: every rank stops, rank 0 says which share failed
    failed = tmp_path / "failed.zarr"
    bad_part = tmp_path / "failed.zarr.parts" / "part-00001-of-00002.zarr"
    sync_dataset(raw, bad_part, SyncSettings(size=16), shard=(1, 2))
    args = ["sync", str(raw), str(failed), *SYNC]
    done = subprocess.run(  # as a user's torchrun starts its workers: the tracebacks checked are theirs
        torchrun(*args, "--resume", forked=False),
        env=worker_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode != 0, done.stderr[-3000:]
    (line,) = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert "rank 1/2: " in line and "other settings (size: stored 16, now 32)" in line, line
    frames = [row for row in done.stderr.splitlines() if row.strip().startswith("File ")]
    assert not [row for row in frames if "feltcli/" in row]  # no traceback of ours (torchrun prints its own)
    kept = ReplayBuffer.open(tmp_path / "failed.zarr.parts" / "part-00000-of-00002.zarr").episode_names
    assert kept and not failed.exists()  # rank 0's part is intact; nothing merged
    shutil.rmtree(bad_part)
    done = forked_felt.run(
        torchrun(*args, "--resume"), env=worker_env(), capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert_same_store(failed, one_run)


def _merge_signalled(when: str, out: Path, halves: tuple[Path, Path]) -> subprocess.CompletedProcess[str]:
    """``felt merge`` in a process that sends itself the signals of ``when`` (store_moments.py's
    ``N:SIG…``) at its N-th write to ``out``."""
    cmd = [str(HELPERS / "store_moments.py"), when, str(out), "felt",
           "merge", str(halves[0]), str(halves[1]), str(out), "--order", "name", "-q"]  # fmt: skip
    return forked_felt.run(cmd, timeout=300)


def test_sigterm_during_a_merge_commits_the_episode_in_progress_and_its_resume_command_equals_one_run(
    one_run: Path, halves, tmp_path: Path
) -> None:
    """Slow (~3 s): a felt process that signals itself at its 3rd write, inside the first episode."""
    out = tmp_path / "stopped.zarr"
    run = _merge_signalled("3:SIGTERM", out, halves)
    assert run.returncode == 143, run.stderr
    assert "Traceback" not in run.stderr and "stopped by SIGTERM" in run.stderr
    done = ReplayBuffer.open(out).episode_names  # the episode in progress is finished, not dropped
    assert done == ReplayBuffer.open(one_run).episode_names[: len(done)] and 1 <= len(done) < 4
    assert f"the merged store holds {len(done)} episode" in run.stderr
    line = next(line for line in run.stderr.splitlines() if line.strip().startswith("felt merge"))
    command = shlex.split(line)
    assert command[-1] == "--resume" and command[1:5] == ["merge", str(halves[0]), str(halves[1]), str(out)]
    with pytest.raises(SystemExit) as info:
        main(command[1:])
    assert info.value.code == 0
    assert_same_store(out, one_run)


def test_a_second_sigterm_during_a_merge_stops_it_at_once_and_resume_still_equals_one_run(
    one_run: Path, halves, tmp_path: Path
) -> None:
    """Slow (~3 s): the second signal comes at the next write, before the episode is finished."""
    out = tmp_path / "killed.zarr"
    run = _merge_signalled("3:SIGTERM:SIGTERM", out, halves)
    assert run.returncode == -signal.SIGTERM and "Traceback" not in run.stderr, run.stderr
    if out.exists():
        done = ReplayBuffer.open(out).episode_names  # as after kill -9: whole episodes only
        assert done == ReplayBuffer.open(one_run).episode_names[: len(done)] and len(done) < 4
    merge_stores(list(halves), out, order="name", resume=True)
    assert_same_store(out, one_run)
