"""`felt inspect`: what a store holds, its provenance, each loader family's verdict, and --fix."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.base.errors import StoreError
from feltcli.cli import main
from feltcli.store.inspection import fix_metadata, inspect_store
from feltcli.store.replay_buffer import JOURNAL_FILE, ReplayBuffer, zip_folder_store

ZARR2 = os.environ.get("FELT_ZARR2_PYTHON")
LOADER = Path(__file__).parents[1] / "helpers" / "umi_like_loader.py"


def umi_episode(n: int, seed: int, size: int = 224) -> dict[str, np.ndarray]:
    """An episode with every key UMI / Touch-in-the-Wild read, at their shapes."""
    rng = np.random.default_rng(seed)
    pose = rng.random((n, 6), dtype=np.float32)
    return {
        "camera0_rgb": np.repeat(rng.integers(0, 255, (n, 1, size, 3), dtype=np.uint8), size, axis=1),
        "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
        "robot0_eef_pos": pose[:, :3].copy(),
        "robot0_eef_rot_axis_angle": pose[:, 3:].copy(),
        "robot0_gripper_width": rng.random((n, 1), dtype=np.float32),
        "robot0_demo_start_pose": np.repeat(pose[:1], n, axis=0),
        "robot0_demo_end_pose": np.repeat(pose[-1:], n, axis=0),
        "timestamp": np.arange(n, dtype=np.float64),
    }


@pytest.fixture
def good(tmp_path: Path) -> Path:
    path = tmp_path / "good.zarr.zip"
    with ReplayBuffer.create(path, attrs={"sync_settings": {"size": 224}}) as rb:
        rb.add_episode(umi_episode(5, 0), name="a")
        rb.add_episode(umi_episode(4, 1), name="b")
    return path


def unzip(path: Path, folder: Path) -> Path:
    with zipfile.ZipFile(path) as zf:
        zf.extractall(folder)
    return folder


def as_0_1_0(folder: Path) -> Path:
    """The image key's compressor config as feltcli 0.1.0 wrote it (imagecodecs' own get_config)."""
    file = folder / "data" / "camera0_rgb" / ".zarray"
    meta = json.loads(file.read_text())
    meta["compressor"].update(bitspersample=None, squeeze=None)
    file.write_text(json.dumps(meta))
    return folder


def verdicts(path: Path) -> dict[str, list[str]]:
    ins = inspect_store(path)
    return {family: [c.name for c in checks if not c.ok] for family, checks in ins.verdicts.items()}


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        main(args)
    return int(info.value.code or 0), capsys.readouterr().out


def test_a_zipped_store_with_every_key_passes_for_every_loader(good: Path, capsys) -> None:
    ins = inspect_store(good)
    assert ins.passed() and ins.container == "zip" and ins.zarr_format == 2
    assert (ins.n_episodes, ins.n_steps, ins.episode_ends_dtype) == (2, 9, "int64")
    assert ins.episode_lengths == {"min": 4.0, "median": 4.5, "max": 5.0}
    rgb = next(k for k in ins.keys if k.name == "camera0_rgb")
    assert (rgb.shape, rgb.dtype, rgb.chunks[0], rgb.codec) == (
        [9, 224, 224, 3],
        "uint8",
        1,
        "imagecodecs_jpegxl",
    )
    with zipfile.ZipFile(good) as zf:  # stored bytes: what the key's entries take in the zip
        assert rgb.stored_bytes == sum(
            i.file_size for i in zf.infolist() if i.filename.startswith("data/camera0_rgb/")
        )
    assert ins.provenance["sync_settings"] == {"size": 224} and ins.provenance["store_format"] == 2
    code, out = run(["inspect", str(good), "--json", "-"], capsys)
    assert code == 0
    report = json.loads(out)  # nothing but JSON on stdout
    assert report["passed"] == {"umi": True, "diffusion_policy": True, "touch_in_the_wild": True}


def test_a_fresh_folder_store_opens_after_zipping_with_the_one_command_fix_and_exit_0(
    good: Path, tmp_path: Path, capsys
) -> None:
    # issue 27, case 2: `felt inspect out.zarr` right after `felt sync` printed "UMI │ fails", exit 1
    folder = unzip(good, tmp_path / "good.zarr")
    assert verdicts(folder) == {
        "umi": [".zarr.zip"],
        "diffusion_policy": [],
        "touch_in_the_wild": [".zarr.zip"],
    }
    ins = inspect_store(folder)
    assert ins.passed() and [ins.verdict(f) for f in ins.verdicts] == [
        "opens after zipping",
        "opens",
        "opens after zipping",
    ]
    code, out = run(["inspect", str(folder)], capsys)
    text = " ".join(out.split())
    assert code == 0 and "fails" not in out and "the problems listed above" not in out
    # the command, wherever the terminal's width broke its long paths
    assert "".join(f"felt select {folder} {tmp_path / 'good.zarr.zip'}".split()) in "".join(out.split())
    assert "felt sync RAW/ good.zarr.zip" in text and "zip -r" not in text
    assert text.count("UmiDataset opens only a .zarr.zip") == 1  # once, naming both loaders
    assert "UMI, Touch-in-the-Wild: not zipped" in text


def test_verdicts_are_opens_opens_after_or_fails_with_the_reason(tmp_path: Path, capsys) -> None:
    path = tmp_path / "small.zarr"
    with ReplayBuffer.create(path) as rb:
        episode = umi_episode(3, 0)
        del episode["camera0_tactile"]
        rb.add_episode(episode)
    ins = inspect_store(path)
    assert ins.verdict("umi") == "opens after zipping"
    assert ins.verdict("touch_in_the_wild") == "fails: no data/camera0_tactile"
    code, out = run(["inspect", str(path)], capsys)
    assert code == 1 and "fails: no data/camera0_tactile" in out
    assert run(["inspect", str(path), "--loader", "umi"], capsys)[0] == 0


def test_passing_checks_carry_no_problem_text_and_names_are_unique(good: Path, capsys) -> None:
    # issue 27, case 4: "ok": true checks carried ": JPEG-XL config with , which their JpegXl ..."
    ins = inspect_store(good)
    for family, checks in ins.verdicts.items():
        assert all(c.problem == "" and c.fix == "" for c in checks if c.ok), family
        names = [c.name for c in checks]
        assert len(names) == len(set(names)), (family, names)
    code, out = run(["inspect", str(good), "--json", "-"], capsys)
    report = json.loads(out)
    checks = [c for family in report["verdicts"].values() for c in family]
    assert code == 0 and all(c["problem"] == "" for c in checks if c["ok"])
    assert report["verdict"] == {"umi": "opens", "diffusion_policy": "opens", "touch_in_the_wild": "opens"}


def test_inspect_json_takes_a_path_like_every_command_and_dash_is_stdout(
    good: Path, tmp_path: Path, capsys
) -> None:
    target = tmp_path / "inspect.json"
    code, out = run(["inspect", str(good), "--json", str(target)], capsys)
    assert code == 0 and "loaders" in out  # the tables, and the file
    assert json.loads(target.read_text())["felt"]["command"] == "inspect"
    assert run(["inspect", str(good), "--json", str(target)], capsys)[0] == 2  # not replaced unasked
    assert run(["inspect", str(good), "--json", str(target), "--overwrite"], capsys)[0] == 0
    code, out = run(["inspect", str(good), "--json", "-"], capsys)
    assert json.loads(out)["n_episodes"] == 2 and not (Path.cwd() / "-").exists()


def test_missing_keys_and_wrong_shapes_are_named_per_family(tmp_path: Path) -> None:
    path = tmp_path / "small.zarr.zip"
    with ReplayBuffer.create(path) as rb:
        episode = umi_episode(3, 0, size=64)
        episode["camera0_tactile"] = np.zeros((3, 12, 32), np.float32)
        del episode["robot0_gripper_width"]
        rb.add_episode(episode)
    ins = inspect_store(path)
    failed = {f: {c.name: c.problem for c in checks if not c.ok} for f, checks in ins.verdicts.items()}
    assert failed["diffusion_policy"] == {}
    assert set(failed["umi"]) == {"UMI keys", "camera0_rgb"}
    assert "data/robot0_gripper_width" in failed["umi"]["UMI keys"]
    assert "[224, 224, 3]" in failed["umi"]["camera0_rgb"]
    assert failed["touch_in_the_wild"]["camera0_tactile"].endswith("expects float32 [12, 64]")


def test_fix_rewrites_the_codec_configs_of_a_0_1_0_store_and_nothing_else(good: Path, tmp_path: Path) -> None:
    folder = as_0_1_0(unzip(good, tmp_path / "old.zarr"))
    before = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    check = next(c for c in inspect_store(folder).verdicts["diffusion_policy"] if not c.ok)
    assert (
        check.name == "codec configs" and "bitspersample, squeeze" in check.problem and "--fix" in check.fix
    )
    assert fix_metadata(folder) == ["camera0_rgb"]
    after = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    changed = {k for k in before if before[k] != after[k]}
    assert changed == {Path("data/camera0_rgb/.zarray")} and set(after) == set(before)
    assert verdicts(folder)["diffusion_policy"] == []
    assert fix_metadata(folder) == []  # nothing left to fix
    np.testing.assert_array_equal(
        ReplayBuffer.open(folder).read("camera0_rgb"), ReplayBuffer.open(good).read("camera0_rgb")
    )


def test_fix_writes_a_zip_anew_beside_it_and_their_loader_opens_it(
    good: Path, tmp_path: Path, capsys
) -> None:
    folder = as_0_1_0(unzip(good, tmp_path / "old.zarr"))
    old_zip = tmp_path / "old.zarr.zip"
    zip_folder_store(folder, old_zip)
    code, out = run(["inspect", str(old_zip), "--fix"], capsys)
    assert code == 0 and "fixed" in out
    assert not list(tmp_path.glob("*.fixing"))
    if ZARR2:
        out_json = tmp_path / "loaded.json"
        subprocess.run([ZARR2, str(LOADER), str(out_json), str(old_zip)], check=True, timeout=300)
        (result,) = json.loads(out_json.read_text())
        assert result["ok"], result.get("error")


def test_fix_refuses_to_repair_anything_but_metadata(good: Path, tmp_path: Path, capsys) -> None:
    folder = unzip(good, tmp_path / "bad.zarr")
    zarr.open_group(folder, mode="r+")["data/timestamp"].resize((7,))  # rows lost: not metadata
    code, out = run(["inspect", str(folder), "--fix", "--loader", "diffusion_policy", "--json", "-"], capsys)
    assert code == 1
    report = json.loads(out)
    (failed,) = [c for c in report["verdicts"]["diffusion_policy"] if not c["ok"]]
    assert failed["problem"] == "data/timestamp has 7 rows, episode_ends[-1] is 9"
    assert "sync it again" in failed["fix"] and report["fixed"] == []
    assert zarr.open_group(folder, mode="r")["data/timestamp"].shape == (7,)  # left as it was


def test_an_interrupted_commit_is_described_and_resume_is_the_fix(good: Path, tmp_path: Path) -> None:
    folder = unzip(good, tmp_path / "torn.zarr")
    group = zarr.open_group(folder, mode="r+")
    for key in ("camera0_rgb", "timestamp"):  # a commit killed after growing two shapes
        group[f"data/{key}"].resize((12, *group[f"data/{key}"].shape[1:]))
    journal = {"op": "commit", "rows_from": 9, "rows_high_water": 12, "rows_to": 12, "episode": "c"}
    (folder / JOURNAL_FILE).write_text(json.dumps(journal))
    ins = inspect_store(folder)
    check = next(c for c in ins.verdicts["diffusion_policy"] if not c.ok)
    assert "data/camera0_rgb has 12 rows" in check.problem and "--resume" in check.fix
    assert ins.write_in_flight == journal
    ReplayBuffer.open(folder, "a").close()  # what --resume does first: the commit is undone
    assert verdicts(folder)["diffusion_policy"] == []


def test_an_interrupted_syncs_store_is_called_incomplete_with_the_resume_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # issue 38: felt inspect on an interrupted sync's store gave no hint that it is incomplete
    monkeypatch.setenv("COLUMNS", "200")
    out = tmp_path / "my out.zarr"
    ReplayBuffer.create(out, attrs={"sync_settings": {"size": 224}})  # killed before its first episode
    partial = tmp_path / "my out.zarr.partial"
    assert partial.is_dir() and not out.exists()
    with pytest.raises(StoreError) as refused:
        inspect_store(out)
    problem = refused.value.problem
    assert "my out.zarr.partial beside it is one an interrupted felt write was building" in problem
    assert f"felt sync RAW '{out}' --resume continues it" in refused.value.hint
    ins = inspect_store(partial)
    assert ins.unfinished is not None and ins.unfinished.startswith(
        "incomplete: the store an interrupted felt write was building for my out.zarr"
    )
    assert ins.unfinished.endswith(f"felt sync RAW '{out}' --resume continues it")
    with pytest.raises(SystemExit):
        main(["inspect", str(partial)])
    printed = " ".join(capsys.readouterr().out.split())
    assert "note: incomplete: the store an interrupted felt write" in printed and "--resume" in printed
    assert not out.exists()


def test_a_store_with_an_episode_in_flight_or_a_partial_beside_it_is_incomplete(
    good: Path, tmp_path: Path
) -> None:
    folder = unzip(good, tmp_path / "torn.zarr")
    assert inspect_store(folder).unfinished is None
    (folder / JOURNAL_FILE).write_text(json.dumps({"op": "commit", "rows_from": 9, "rows_to": 12}))
    said = inspect_store(folder).unfinished
    assert said == (
        "incomplete: a felt write stopped in the middle of an episode; "
        f"felt sync RAW {shlex.quote(str(folder))} --resume continues it"
    )
    (folder / JOURNAL_FILE).unlink()
    ReplayBuffer.create(folder, overwrite=True, attrs={"sync_settings": {"size": 112}})  # killed
    said = inspect_store(folder).unfinished
    assert said is not None and said.startswith("incomplete: torn.zarr.partial beside it holds the store")


def test_stores_that_are_no_replay_buffer_get_a_clear_verdict(tmp_path: Path, capsys) -> None:
    v3 = tmp_path / "v3.zarr"
    zarr.open_group(v3, mode="w", zarr_format=3).create_array("data/x", shape=(3,), dtype="f4")
    assert "zarr format 2" in verdicts(v3)["diffusion_policy"]
    plain = tmp_path / "plain.zarr"
    zarr.open_group(plain, mode="w", zarr_format=2).create_array("data/x", shape=(3,), dtype="f4")
    assert verdicts(plain)["diffusion_policy"] == ["meta/episode_ends"]
    code, out = run(["inspect", str(tmp_path / "missing.zarr")], capsys)
    assert code == 2
    (tmp_path / "notes.txt").write_text("hello")
    code, _ = run(["inspect", str(tmp_path / "notes.txt")], capsys)
    assert code == 2


def test_a_non_increasing_episode_ends_fails_and_is_not_repaired(good: Path, tmp_path: Path) -> None:
    folder = unzip(good, tmp_path / "ends.zarr")
    ends = zarr.open_group(folder, mode="r+")["meta/episode_ends"]
    ends.resize((3,))
    ends[2] = 7  # [5, 9, 7]
    assert "episodes" in verdicts(folder)["diffusion_policy"]
    shutil.copytree(folder, tmp_path / "copy.zarr")
    assert fix_metadata(folder) == []
    assert zarr.open_group(folder, mode="r")["meta/episode_ends"][:].tolist() == [5, 9, 7]


def test_inspect_shows_the_episode_names_and_streamed_value_statistics(good: Path, capsys) -> None:
    ins = inspect_store(good, values=True)
    assert ins.episode_names == ["a", "b"]
    with ReplayBuffer.open(good) as rb:
        tactile = rb.read("camera0_tactile").astype(np.float64)
    stats = ins.value_stats["camera0_tactile"]
    assert stats is not None and stats["count"] == tactile.size
    assert stats["min"] == pytest.approx(tactile.min()) and stats["max"] == pytest.approx(tactile.max())
    assert stats["mean"] == pytest.approx(tactile.mean()) and stats["std"] == pytest.approx(tactile.std())
    assert ins.value_stats["camera0_rgb"] is None  # image keys are not decoded
    code, out = run(["inspect", str(good)], capsys)
    assert code == 0 and "episode names" in out and "a, b" in out and f"{tactile.mean():.4g}" in out


def test_value_statistics_merge_blocks_exactly_and_count_nonfinite_values() -> None:
    from feltcli.store.key_stats import KeyStats

    values = np.random.default_rng(3).normal(5.0, 2.0, 1000)
    values[[7, 400]] = [np.nan, np.inf]
    stats = KeyStats()
    for block in np.array_split(values, 7):
        stats.add(block)
    finite = values[np.isfinite(values)]
    assert (stats.count, stats.nonfinite) == (998, 2)
    assert stats.mean == pytest.approx(finite.mean(), rel=1e-12)
    assert stats.std == pytest.approx(finite.std(), rel=1e-12)


def test_suggested_commands_are_shell_quoted_so_a_path_with_spaces_pastes(good: Path, tmp_path: Path) -> None:
    # issue 38: `felt select /tmp/nu/my data/out store.zarr …` failed when pasted
    folder = unzip(good, tmp_path / "my data" / "out.zarr")
    zipped = folder.with_name("out.zarr.zip")
    check = next(c for c in inspect_store(folder).verdicts["umi"] if c.name == ".zarr.zip")
    select, _, rest = check.fix.partition(" (a copy")
    assert shlex.split(select) == ["felt", "select", str(folder), str(zipped)]
    assert shlex.split(rest.rpartition(": ")[2]) == ["felt", "sync", "RAW/", "out.zarr.zip"]
    old = as_0_1_0(unzip(good, tmp_path / "my data" / "old.zarr"))
    fix = next(c for c in inspect_store(old).verdicts["diffusion_policy"] if c.name == "codec configs").fix
    assert shlex.split(fix.partition(" (rewrites")[0]) == ["felt", "inspect", str(old), "--fix"]
