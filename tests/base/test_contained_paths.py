"""Paths named by a dataset's metadata stay inside it: `..`, absolute paths and escaping symlinks."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.base.contained_paths import (
    check_no_escaping_links,
    check_writable,
    contained,
    escaping_links,
    leads_outside,
)
from feltcli.base.errors import InputError
from feltcli.lerobot.paths import DATA_PATH, dataset_file
from feltcli.model.checkpoint import latest_run


@pytest.mark.parametrize("name", ["data/x.parquet", "a/../b.parquet", "./c", "a/b/../../d"])
def test_a_name_that_stays_inside_is_joined_onto_the_root(tmp_path: Path, name: str) -> None:
    assert contained(tmp_path, name, what="x") == tmp_path / name


@pytest.mark.parametrize(
    "name", ["../outside.parquet", "..", "a/../../b", "data/../../../etc/passwd", "/etc/passwd"]
)
def test_dot_dot_steps_out_and_absolute_paths_are_refused_by_name(tmp_path: Path, name: str) -> None:
    with pytest.raises(InputError) as info:
        contained(tmp_path, name, what="meta/info.json data_path")
    assert info.value.problem == f"meta/info.json data_path leads outside the dataset: {name!r}"
    assert info.value.path == str(tmp_path)


@pytest.mark.parametrize("name", ["", 3, None, "a\0b"])
def test_what_is_not_a_file_name_is_refused(tmp_path: Path, name: object) -> None:
    with pytest.raises(InputError, match="x is not a file name"):
        contained(tmp_path, name, what="x")  # type: ignore[arg-type]


def test_a_template_is_filled_in_and_checked(tmp_path: Path) -> None:
    assert dataset_file(tmp_path, DATA_PATH, what="data_path", chunk_index=1, file_index=2) == (
        tmp_path / "data/chunk-001/file-002.parquet"
    )
    hostile = "../outside/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    with pytest.raises(InputError) as info:
        dataset_file(tmp_path, hostile, what="data_path", chunk_index=0, file_index=0)
    assert info.value.problem == (
        "meta/info.json data_path leads outside the dataset: '../outside/chunk-000/file-000.parquet'"
    )
    for template in ("{chunk}", "{chunk_index.real.x}", "{0}", 7):
        with pytest.raises(InputError, match="meta/info.json data_path is not a path template"):
            dataset_file(tmp_path, template, what="data_path", chunk_index=0, file_index=0)


def test_a_symlink_out_of_the_root_is_found_and_refused_for_writing(tmp_path: Path) -> None:
    root, outside = tmp_path / "ds", tmp_path / "outside"
    (root / "data").mkdir(parents=True)
    outside.mkdir()
    (outside / "f.parquet").write_bytes(b"theirs")
    (root / "data" / "own.parquet").write_bytes(b"ours")
    (root / "data" / "inner.parquet").symlink_to("own.parquet")  # a link inside: fine
    (root / "data" / "f.parquet").symlink_to(outside / "f.parquet")
    (root / "videos").symlink_to(outside, target_is_directory=True)
    assert leads_outside(root, root / "data" / "inner.parquet") is None
    assert leads_outside(root, root / "data" / "f.parquet") == (outside / "f.parquet").resolve()
    found = {(link.relative_to(root).as_posix(), target) for link, target in escaping_links(root)}
    assert found == {("data/f.parquet", (outside / "f.parquet").resolve()), ("videos", outside.resolve())}
    check_writable(root, root / "data" / "inner.parquet", what="data file")
    with pytest.raises(InputError) as info:
        check_writable(root, root / "videos" / "f.parquet", what="data file")  # through a linked folder
    assert info.value.problem.startswith(
        "data file videos/f.parquet is a symlink leading outside the dataset"
    )
    with pytest.raises(InputError, match="folder videos is a symlink leading outside the dataset"):
        check_no_escaping_links(root)
    (root / "videos").unlink()
    with pytest.raises(InputError, match="file data/f.parquet is a symlink leading outside the dataset"):
        check_no_escaping_links(root)
    (root / "data" / "f.parquet").unlink()
    check_no_escaping_links(root)


def test_a_latest_pointer_naming_a_folder_outside_the_runs_folder_is_refused(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    (runs / "r1").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    for pointer in ("../elsewhere", str(tmp_path / "elsewhere")):
        (runs / "latest").write_text(pointer + "\n")
        with pytest.raises(InputError, match=f"latest leads outside the runs folder: {pointer!r}"):
            latest_run(runs)
    (runs / "latest").write_text("r1\n")
    assert latest_run(runs) == (runs / "r1").resolve()
