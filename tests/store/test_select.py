"""`felt select` (feltcli.store.select): chosen episodes into a new store, values and compressed
frames bit-identical, provenance recorded, STORE never changed, refusals before anything is written,
`--resume` after kill -9, and the new store opens in UMI / Diffusion Policy's loader."""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError, StoreError
from feltcli.cli import main
from feltcli.eval.content import flag_filter
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.store.select import SELECT_ATTR, parse_episode_list, select_episodes
from helpers import forked_felt
from helpers.content_stores import clean_episode, defect_store, write_episodes
from helpers.store_moments import kill_each, writes_counted

HELPERS = Path(__file__).parents[1] / "helpers"
ZARR2 = os.environ.get("FELT_ZARR2_PYTHON")


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("select")
    return write_episodes(root / "s.zarr", [(f"ep{k}", clean_episode(k, n=60 + 10 * k)) for k in range(6)])


@pytest.fixture(scope="module")
def defects(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[str]]]:
    """:func:`helpers.content_stores.defect_store`, written once for this module (read only)."""
    return defect_store(tmp_path_factory.mktemp("defects") / "defects.zarr")


def _digest(path: Path) -> dict[str, str]:
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in path.rglob("*")
        if p.is_file()
    }


def _chunk_bytes(rb: ReplayBuffer, key: str, index: int) -> list[bytes]:
    """The stored (compressed) frames of an episode, as files on disk."""
    sl = rb.episode_slice(index)
    return [Path(f).read_bytes() for f in rb.read_encoded_rows(key, sl.start, sl.stop).files]


def test_parse_episode_list() -> None:
    assert parse_episode_list("0-2,5, 4", 6) == [0, 1, 2, 4, 5]
    with pytest.raises(ConfigError, match="episode 6 is out of range"):
        parse_episode_list("0,6", 6)
    with pytest.raises(ConfigError, match="runs backwards"):
        parse_episode_list("3-1", 6)
    with pytest.raises(ConfigError, match="not an index"):
        parse_episode_list("a", 6)


def test_selected_episodes_are_bit_identical_in_order_with_provenance(store: Path, tmp_path: Path) -> None:
    before = _digest(store)
    out = tmp_path / "out.zarr"
    report = select_episodes(store, out, episodes="4,1-2")
    assert report.episodes == [1, 2, 4] and report.episodes_written == 3
    src, dst = ReplayBuffer.open(store), ReplayBuffer.open(out)
    assert dst.episode_names == ["ep1", "ep2", "ep4"]
    for k, index in enumerate([1, 2, 4]):
        for key in src.keys():
            np.testing.assert_array_equal(dst.get_episode(k, [key])[key], src.get_episode(index, [key])[key])
        assert _chunk_bytes(dst, "camera0_rgb", k) == _chunk_bytes(src, "camera0_rgb", index)
    assert dst.attrs[SELECT_ATTR] == {"store": str(store), "episodes": [1, 2, 4], "dropped": {}}
    assert dst.attrs["episode_sources"]["ep4"] == {"store": str(store), "episode": "ep4", "index": 4}
    assert _digest(store) == before  # STORE is only read


def test_select_writes_a_zip_store(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.zarr.zip"
    select_episodes(store, out, episodes="0,5")
    with ReplayBuffer.open(out) as rb:
        assert rb.episode_names == ["ep0", "ep5"]
        np.testing.assert_array_equal(
            rb.read("camera0_tactile", 0, 60), ReplayBuffer.open(store).read("camera0_tactile", 0, 60)
        )


def test_drop_flagged_removes_exactly_the_flagged_episodes(defects, tmp_path: Path) -> None:
    path, expected = defects
    report = select_episodes(path, tmp_path / "out.zarr", drop=flag_filter(["no-contact", "frozen-rgb"]))
    names = list(expected)
    assert report.dropped == {
        "no-contact": [names.index("no-contact")],
        "frozen-rgb": [names.index("frozen-rgb")],
    }
    kept = ReplayBuffer.open(tmp_path / "out.zarr").episode_names
    assert kept == [n for n in names if n not in ("no-contact", "frozen-rgb")]


def test_empty_selections_and_bad_indices_are_refused_and_nothing_is_written(
    store: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out.zarr"
    with pytest.raises(ConfigError, match="out of range"):
        select_episodes(store, out, episodes="0-9")
    with pytest.raises(ConfigError, match="the selection is empty"):
        select_episodes(store, out, episodes="")
    assert list(tmp_path.iterdir()) == []


def test_a_selection_emptied_by_its_flags_is_refused(defects, tmp_path: Path) -> None:
    path, _ = defects
    with pytest.raises(
        ConfigError, match="the selection is empty after dropping the episodes flagged no-grasp"
    ):
        select_episodes(path, tmp_path / "out.zarr", episodes="8", drop=flag_filter(["no-grasp"]))
    assert not (tmp_path / "out.zarr").exists()


def test_the_input_store_cannot_be_the_output(store: Path) -> None:
    with pytest.raises(ConfigError):
        select_episodes(store, store / "inner.zarr", episodes="0")
    with pytest.raises(ConfigError, match="is the input"):
        select_episodes(store, store, episodes="0")


def test_kill_9_then_resume_equals_an_uninterrupted_select(store: Path, tmp_path: Path) -> None:
    whole = tmp_path / "whole.zarr"
    select_episodes(store, whole, episodes="1-5")
    with writes_counted(tmp_path / "count.zarr") as count:
        select_episodes(store, tmp_path / "count.zarr", episodes="1-5")
    writes = count[0]
    killed = [tmp_path / f"killed-{fraction}.zarr" for fraction in (0.3, 0.7)]
    runs = [(int(fraction * writes), out, ["select", str(store), str(out), "--episodes", "1-5", "-q"])
            for fraction, out in zip((0.3, 0.7), killed, strict=True)]  # fmt: skip
    assert kill_each(runs) == [-9, -9]
    for out in killed:
        if out.exists():
            done = ReplayBuffer.open(out).episode_names  # only whole episodes, a prefix of the selection
            assert done == ["ep1", "ep2", "ep3", "ep4", "ep5"][: len(done)]
        select_episodes(store, out, episodes="1-5", resume=True)
        a, b = ReplayBuffer.open(whole), ReplayBuffer.open(out)
        assert a.episode_names == b.episode_names
        for key in a.keys():
            np.testing.assert_array_equal(a.read(key), b.read(key))
    with pytest.raises(StoreError, match="not written by a felt merge of these inputs"):
        select_episodes(store, whole, episodes="1-4", resume=True)


def test_cli_select_prints_and_writes_json(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, report = tmp_path / "cli.zarr", tmp_path / "r.json"
    with pytest.raises(SystemExit) as done:
        main(["select", str(store), str(out), "--episodes", "0-1", "--json", str(report), "-q"])
    assert done.value.code == 0
    assert "2 kept: 0, 1" in capsys.readouterr().out
    assert json.loads(report.read_text())["episodes"] == [0, 1]
    with pytest.raises(SystemExit) as done:
        main(["select", str(store), str(tmp_path / "x.zarr"), "--drop-flagged", "dead-cells", "-q"])
    assert done.value.code == 2 and "store-level flag" in capsys.readouterr().err


def test_drop_keys_makes_the_vision_only_copy_felt_augment_is_for(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # issue 27, case 7: no way to make a vision-only copy from the CLI
    out = tmp_path / "vision_only.zarr"
    with pytest.raises(SystemExit) as done:
        main(["select", str(store), str(out), "--drop-keys", "camera0_tactile", "-q"])
    assert done.value.code == 0
    with ReplayBuffer.open(store) as src, ReplayBuffer.open(out) as vo:
        assert vo.keys() == [k for k in src.keys() if k != "camera0_tactile"]
        assert vo.n_episodes == src.n_episodes
        np.testing.assert_array_equal(vo.read("camera0_rgb"), src.read("camera0_rgb"))
    with pytest.raises(ConfigError, match="--drop-keys nope: not among the keys"):
        select_episodes(store, tmp_path / "x.zarr", drop_keys=["nope"])
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.skipif(not ZARR2, reason="FELT_ZARR2_PYTHON is not set (make test sets it)")
def test_the_real_loaders_open_a_selected_store(store: Path, tmp_path: Path) -> None:
    outs = [tmp_path / "out.zarr", tmp_path / "out.zarr.zip"]
    for out in outs:
        select_episodes(store, out, episodes="1,3,5")
    result = tmp_path / "loader.json"
    subprocess.run(
        [ZARR2, str(HELPERS / "umi_like_loader.py"), str(result), *map(str, outs)], check=True, timeout=600
    )
    for opened in json.loads(result.read_text()):
        assert opened["ok"], opened.get("error")
        assert not opened["sampler_problems"]
        assert opened["episode_ends"] == [70, 70 + 90, 70 + 90 + 110]


def test_an_existing_output_is_refused_in_selects_words_before_the_content_check(
    store: Path, tmp_path: Path
) -> None:
    out = tmp_path / "there.zarr"
    select_episodes(store, out, episodes="0")
    checked: list[int] = []

    def drop(rb: ReplayBuffer) -> dict[str, list[int]]:
        checked.append(rb.n_episodes)
        return {}

    with pytest.raises(StoreError, match="store already exists") as refused:
        select_episodes(store, out, episodes="1", drop=drop)
    assert "continue an interrupted select" in refused.value.hint and "merge" not in str(refused.value)
    assert checked == []  # refused before the (slow) content check


def test_a_plain_file_as_the_output_is_named_a_file_not_a_store(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "there.zarr"
    out.write_text("mine")
    with pytest.raises(StoreError, match="is a file, not a store felt wrote: neither --resume nor"):
        select_episodes(store, out, episodes="0")
    assert out.read_text() == "mine"


def test_cli_select_counts_one_episode_in_the_singular(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        main(["select", str(store), str(tmp_path / "one.zarr"), "--episodes", "0", "-q"])
    assert done.value.code == 0
    printed = capsys.readouterr().out
    assert "1 episode, 60 frames" in printed and "1 episodes" not in printed


def _data_files(path: Path) -> dict[str, str]:
    """Every chunk of data/ and meta/ by its digest (the attributes hold run times: left out)."""
    return {
        name: digest
        for name, digest in _digest(path).items()
        if name.startswith(("data/", "meta/")) and not name.endswith(".zattrs")
    }


@pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="SIGUSR1 is a POSIX signal")
def test_sigusr1_during_a_select_exits_138_after_the_episode_and_its_resume_command_equals_a_whole_run(
    store: Path, tmp_path: Path
) -> None:
    """Slow (~2 s): a felt process that sends itself SIGUSR1 (what `sbatch --signal=USR1@120`
    sends) at its 3rd write, inside the first episode."""
    whole = tmp_path / "whole.zarr"
    select_episodes(store, whole, episodes="1-5")
    out = tmp_path / "stopped.zarr"
    cmd = [str(HELPERS / "store_moments.py"), "3:SIGUSR1", str(out), "felt", "select",
           str(store), str(out), "--episodes", "1-5", "-q"]  # fmt: skip
    run = forked_felt.run(cmd, timeout=300)
    assert run.returncode == 128 + signal.SIGUSR1, run.stderr
    assert "Traceback" not in run.stderr and "stopped by SIGUSR1" in run.stderr
    done = ReplayBuffer.open(out).episode_names  # the episode in progress is finished
    assert done == ["ep1", "ep2", "ep3", "ep4", "ep5"][: len(done)] and 1 <= len(done) < 5
    command = shlex.split(next(ln for ln in run.stderr.splitlines() if ln.strip().startswith("felt select")))
    assert command[1:] == ["select", str(store), str(out), "--episodes", "1-5", "-q", "--resume"]
    with pytest.raises(SystemExit) as info:
        main(command[1:])
    assert info.value.code == 0
    assert _data_files(out) == _data_files(whole)
    assert ReplayBuffer.open(out).attrs[SELECT_ATTR] == ReplayBuffer.open(whole).attrs[SELECT_ATTR]
