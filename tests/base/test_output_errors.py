"""The one line of a full disk or an unwritable output, and the free-space check before a large write."""

from __future__ import annotations

import errno
import os
import shutil
import warnings
from pathlib import Path

import pytest

from feltcli.base import disk_space
from feltcli.base.disk_space import DiskSpaceWarning, check_free_space, format_bytes, free_bytes, still_needed
from feltcli.base.output_errors import (
    DISK_FULL_EXIT_CODE,
    OutputTarget,
    describe_os_error,
    os_error_in,
    shown_path,
)


@pytest.fixture(autouse=True)
def _no_estimates() -> None:
    disk_space.forget_estimates()


def test_format_bytes_uses_powers_of_1000() -> None:
    assert [format_bytes(n) for n in (0, 999, 1000, 1_234_567, 5e9, 7e15)] == [
        "0 B", "999 B", "1.0 kB", "1.2 MB", "5.0 GB", "7000.0 TB"
    ]  # fmt: skip


def test_free_bytes_of_a_path_not_yet_created_is_its_existing_folders(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # asked of the folder that exists (comparing two readings of the disk races the other xdist
    # worker's writes: 68,461,162,496 against 68,461,113,344 bytes in one CI run)
    asked: list[str] = []
    real = shutil.disk_usage

    def disk_usage(path: str | os.PathLike[str]) -> object:
        asked.append(str(path))
        return real(path)

    monkeypatch.setattr(shutil, "disk_usage", disk_usage)
    assert free_bytes(tmp_path / "a" / "b.zarr") is not None
    assert [Path(p) for p in asked] == [tmp_path]


def test_check_free_space_warns_only_when_the_estimate_exceeds_the_free_space(tmp_path: Path) -> None:
    free = free_bytes(tmp_path)
    assert free is not None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_free_space(tmp_path / "out.zarr", free // 2, what="syncing 10 frames")  # no warning
    with pytest.warns(DiskSpaceWarning, match=r"out\.zarr: syncing 10 frames needs about .* but only"):
        check_free_space(tmp_path / "out.zarr", free * 2, what="syncing 10 frames")


def test_still_needed_is_the_estimate_less_what_the_disk_lost_since(tmp_path: Path, monkeypatch) -> None:
    frees = iter([10_000, 4_000])
    monkeypatch.setattr(disk_space, "free_bytes", lambda path: next(frees))
    with pytest.warns(DiskSpaceWarning):
        check_free_space(tmp_path / "out.zarr", 15_000, what="x")  # 10 000 free then
    assert still_needed(tmp_path / "out.zarr") == 15_000 - (10_000 - 4_000)
    assert still_needed(tmp_path / "other.zarr") is None


def test_a_full_disk_names_the_output_the_free_space_what_is_left_and_the_resume_command(
    tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "out.zarr"
    frees = iter([50_000_000, 2_000_000, 2_000_000])
    monkeypatch.setattr(disk_space, "free_bytes", lambda path: next(frees))
    monkeypatch.setattr("feltcli.base.output_errors.free_bytes", lambda path: 2_000_000)
    with pytest.warns(DiskSpaceWarning):
        check_free_space(out, 60_000_000, what="x")
    target = OutputTarget(out, ("sync", "raw", str(out), "--overwrite", "-q"), resumable=True)
    line, code = describe_os_error(OSError(errno.ENOSPC, "No space left on device"), target)
    assert code == DISK_FULL_EXIT_CODE == 1
    assert line == (
        f"{out}: the disk is full (2.0 MB free; the run needs about 12.0 MB more); nothing already "
        f"written is lost: free some space, then run felt sync raw {out} -q --resume"
    )


def test_a_quota_is_said_to_be_used_up_and_a_command_without_resume_is_run_again(tmp_path: Path) -> None:
    target = OutputTarget(tmp_path / "v.mp4", ("view", "s.zarr", "-o", str(tmp_path / "v.mp4")))
    line, code = describe_os_error(OSError(errno.EDQUOT, "Disk quota exceeded"), target)
    assert code == 1
    assert line.startswith(f"{tmp_path / 'v.mp4'}: a disk quota is used up (")
    assert line.endswith(f"then run felt view s.zarr -o {tmp_path / 'v.mp4'}")


def test_an_error_naming_a_temporary_names_its_target(tmp_path: Path) -> None:
    assert shown_path(tmp_path / ".m.json.29381.tmp") == str(tmp_path / "m.json")
    assert shown_path(tmp_path / ".v.123.partial.mp4") == str(tmp_path / "v.mp4")
    assert shown_path(tmp_path / "out.zarr.partial") == str(tmp_path / "out.zarr.partial")
    exc = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / ".m.json.29381.tmp"))
    line, _ = describe_os_error(exc, OutputTarget(tmp_path / "report", ("metrics",)))
    assert line.startswith(f"{tmp_path / 'm.json'}: the disk is full")


def test_a_full_disk_met_on_a_file_inside_the_output_names_the_output(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    chunk = OSError(errno.ENOSPC, "No space left on device", str(out) + ".partial/data/camera0_rgb/0.0.0.0")
    line, _ = describe_os_error(chunk, OutputTarget(out, ("sync", "raw", str(out)), resumable=True))
    assert line.startswith(f"{out}: the disk is full (")


@pytest.mark.parametrize(
    ("code", "says"),
    [
        (errno.EROFS, "the file system is read-only"),
        (errno.EACCES, "permission denied"),
        (errno.EPERM, "permission denied"),
        (errno.EISDIR, "is a folder where a file is needed"),
    ],
)
def test_an_unwritable_output_is_its_path_and_the_cause_with_exit_code_2(
    tmp_path: Path, code: int, says: str
) -> None:
    exc = OSError(code, "whatever the system says", str(tmp_path / "out.zarr.partial"))
    assert describe_os_error(exc, OutputTarget(tmp_path / "out.zarr")) == (
        f"{tmp_path / 'out.zarr.partial'}: {says}",
        2,
    )


def test_a_path_component_that_is_a_file_is_named(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    exc = NotADirectoryError(errno.ENOTDIR, "Not a directory", str(tmp_path / "afile" / "out.zarr"))
    blocker = tmp_path / "afile"
    assert describe_os_error(exc, None) == (f"{blocker / 'out.zarr'}: {blocker} is a file, not a folder", 2)
    exc = FileExistsError(errno.EEXIST, "File exists", str(tmp_path / "afile"))
    assert describe_os_error(exc, None) == (f"{tmp_path / 'afile'}: is a file where a folder is needed", 2)


def test_other_os_errors_are_not_described() -> None:
    assert describe_os_error(OSError(errno.EIO, "Input/output error"), None) is None
    assert describe_os_error(OSError("no errno"), None) is None


def test_the_os_error_behind_a_pools_error_is_found() -> None:
    try:
        try:
            raise PermissionError(errno.EACCES, "Permission denied", "/data/x")
        except OSError:
            raise RuntimeError("cannot schedule new futures after shutdown")  # noqa: B904
    except RuntimeError as exc:
        found = os_error_in(exc)
    assert isinstance(found, PermissionError) and found.filename == "/data/x"
    assert os_error_in(RuntimeError("a bug")) is None
