"""A real full disk: sync, augment and merge into a small tmpfs, one line each, then --resume.

    sudo python bench/full_disk_check.py                 # mounts (and unmounts) its own tmpfs
    python bench/full_disk_check.py --mount /mnt/small   # a tmpfs you mounted (writable, >= 300 MiB)

For each command the output is put on a tmpfs with about half the room the run needs: the command
must exit 1 with exactly one ``error:`` line naming the output and the full disk, and no traceback
(besides it, the ``warning:`` line of felt's free-space check before the write is allowed and shown).
Then space is freed (the tmpfs remounted bigger when the script mounted it, else a ballast file it
wrote is deleted) and the command the line prints (``--resume``) is run; it must exit 0 and give
the same store as the same command on a normal disk: every ``data/`` and ``meta/`` array decoded
equal and every chunk file byte for byte (the stores' top-level attributes, which hold run timings,
are not compared, and a key's ``feltcli_augment.runs``, one entry per run that wrote rows, records
the resumed run too). Prints a table, the machine and the date; exits 1 if a check fails, 2 if it
cannot run (no tmpfs, not root). A tiny training run of two steps makes the checkpoint augment
uses.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

from compare import machine  # noqa: E402

FELT = [sys.executable, "-m", "feltcli"]
SYNC = ["--size", "128", "--workers", "1", "-q"]
AUGMENT = ["--mode", "latent", "--device", "cpu", "--batch-size", "16", "--chunk-rows", "16", "-q"]
AUGMENT_ATTR = "feltcli_augment"
ROOM = 300 * 2**20
"""What a run may use once space is freed (the stores here are a few MiB)."""


KEEP: Path | None = None
"""With --keep: the work folder, where each resumed output is copied off the tmpfs."""


@dataclass
class Result:
    command: str
    room: float
    exit_code: int
    line: str
    warned: bool
    resumed_equal: bool
    problem: str = ""


def felt(args: list[str]) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), *filter(None, [env.get("PYTHONPATH")])])
    return subprocess.run([*FELT, *args], capture_output=True, text=True, env=env, cwd=REPO)


def must(args: list[str]) -> None:
    done = felt(args)
    if done.returncode != 0:
        sys.exit(f"felt {shlex.join(args)} failed ({done.returncode}):\n{done.stderr}")


def tree_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def is_tmpfs(folder: Path) -> bool:
    target = str(folder.resolve())
    for line in Path("/proc/mounts").read_text().splitlines():
        fields = line.split()
        if len(fields) > 2 and fields[1] == target:
            return fields[2] == "tmpfs"
    return False


class Tmpfs:
    """The small disk: ``room(n)`` leaves about n bytes free on it, ``free()`` gives it ROOM."""

    def __init__(self, mount: Path | None, work: Path) -> None:
        self.own = mount is None
        self.path = mount if mount is not None else work / "tmpfs"
        self.ballast = self.path / ".full_disk_check.ballast"
        if self.own:
            self.path.mkdir()
            self._mount(["-t", "tmpfs", "-o", f"size={ROOM}", "tmpfs", str(self.path)])

    def _mount(self, args: list[str]) -> None:
        subprocess.run(["mount", *args], check=True, capture_output=True, text=True)

    def clear(self) -> None:
        self.free()
        for child in self.path.iterdir():
            shutil.rmtree(child) if child.is_dir() else child.unlink()

    def room(self, free_bytes: int) -> None:
        """About ``free_bytes`` free beside what is on the disk now."""
        self.free()
        used = shutil.disk_usage(self.path).used
        if self.own:
            size = -(-(used + free_bytes) // 4096) * 4096  # tmpfs counts whole pages
            self._mount(["-o", f"remount,size={size}", str(self.path)])
        else:
            ballast = shutil.disk_usage(self.path).free - free_bytes
            with self.ballast.open("wb") as f:
                for _ in range(ballast // 2**20):
                    f.write(b"\0" * 2**20)
                f.write(b"\0" * (ballast % 2**20))

    def free(self) -> None:
        self.ballast.unlink(missing_ok=True)
        if self.own:
            self._mount(["-o", f"remount,size={ROOM}", str(self.path)])

    def close(self) -> None:
        if self.own:
            subprocess.run(["umount", str(self.path)], check=False)
        else:
            self.clear()  # it was empty when given


def same_but_runs(reference: Path, resumed: Path, name: str) -> bool:
    """A key's attributes that differ only in ``feltcli_augment.runs``: one entry per run that wrote
    rows (docs/augment.md), so a resumed key records two where an undisturbed one records one."""
    if Path(name).name not in (".zattrs", "zarr.json") or not (reference / name).is_file():
        return False
    if not (resumed / name).is_file():
        return False
    ref, got = json.loads((reference / name).read_text()), json.loads((resumed / name).read_text())
    for attrs in (ref, got):
        attrs = attrs.get("attributes", attrs)  # zarr.json keeps them under "attributes"
        if isinstance(attrs.get(AUGMENT_ATTR), dict):
            attrs[AUGMENT_ATTR].pop("runs", None)
    return bool(ref == got)


def store_differences(reference: Path, resumed: Path) -> list[str]:
    """What differs between two stores: arrays decoded, then every file but the top attributes."""
    problems = []
    ref, got = zarr.open_group(str(reference), mode="r"), zarr.open_group(str(resumed), mode="r")
    for group in ("data", "meta"):
        ref_keys = sorted(ref[group].array_keys())
        got_keys = sorted(got[group].array_keys())
        if ref_keys != got_keys:
            problems.append(f"{group}/ keys {got_keys} != {ref_keys}")
        for key in set(ref_keys) & set(got_keys):
            if not np.array_equal(ref[group][key][:], got[group][key][:]):
                problems.append(f"{group}/{key} decodes differently")
    skip = {"zarr.json", ".zattrs"}  # the top-level attributes hold run timings and paths

    def files(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file() and str(p.relative_to(root)) not in skip
        }

    ref_files, got_files = files(reference), files(resumed)
    for name in sorted(set(ref_files) | set(got_files)):
        if ref_files.get(name) != got_files.get(name) and not same_but_runs(reference, resumed, name):
            problems.append(f"file {name} " + ("differs" if name in ref_files and name in got_files
                                              else "missing" if name in ref_files else "extra"))  # fmt: skip
    return problems


def fill_then_resume(
    name: str, disk: Tmpfs, args: list[str], output: Path, reference: Path, need: int, room: float
) -> Result:
    """Run ``args`` with ``room`` × ``need`` bytes free, check its line, free space, run what it says."""
    free_bytes = int(need * room)
    disk.room(free_bytes)
    done = felt(args)
    lines = [ln for ln in done.stderr.strip().splitlines() if ln.strip()]
    # Before the write felt may warn that its estimate exceeds the free space (docs/errors.md).
    warned = [ln for ln in lines if ln.startswith("warning: ")]
    errors = [ln for ln in lines if not ln.startswith("warning: ")]
    line = errors[0] if errors else ""
    problems = []
    if done.returncode != 1:
        problems.append(f"exit {done.returncode}, not 1")
    if "Traceback" in done.stderr or len(errors) != 1 or not line.startswith("error: "):
        problems.append(f"not one error line: {done.stderr.strip()[-600:]!r}")
    if str(output) not in line or "full" not in line or "free" not in line:
        problems.append("the line does not name the output, the full disk and the free space")
    disk.free()
    equal = False
    if "then run felt " in line:
        resume = shlex.split(line.split("then run ", 1)[1])[1:]
        if "--resume" not in resume:
            problems.append("the line's command has no --resume")
        again = felt(resume)
        left = sorted(c.name for c in disk.path.iterdir() if c != output and c != disk.ballast)
        if left:
            problems.append(f"left beside the output: {left}")  # spill folders, OUT.partial
        if again.returncode != 0:
            problems.append(f"resume exit {again.returncode}: {again.stderr.strip()[-600:]!r}")
        else:
            differences = store_differences(reference, output)
            problems += differences[:5]
            equal = not differences
            if KEEP is not None:
                shutil.copytree(output, KEEP / f"resumed-{output.name}")
    else:
        problems.append("the line names no command to run")
    return Result(name, free_bytes / need, done.returncode, line, bool(warned), equal, "; ".join(problems))


def check_sync(work: Path, disk: Tmpfs, raw: Path, reference: Path, room: float) -> Result:
    out = disk.path / "out.zarr"
    args = ["sync", str(raw), str(out), *SYNC]
    return fill_then_resume("felt sync", disk, args, out, reference, tree_bytes(reference), room)


def check_sync_spilling(work: Path, disk: Tmpfs, raw: Path, reference: Path, room: float) -> Result:
    """Two workers hand small blocks to the writer through spill files beside the output."""
    out = disk.path / "out.zarr"
    args = ["sync", str(raw), str(out), "--size", "128", "--workers", "2", "--block-frames", "8", "-q"]
    return fill_then_resume("felt sync -w 2", disk, args, out, reference, tree_bytes(reference), room)


def check_augment(work: Path, disk: Tmpfs, store: Path, checkpoint: Path, room: float) -> Result:
    reference = work / "augmented.zarr"  # made once, for every --room
    if not reference.exists():
        shutil.copytree(store, reference)
        must(["augment", str(reference), "--checkpoint", str(checkpoint), *AUGMENT])
    key_bytes = tree_bytes(reference) - tree_bytes(store)
    out = disk.path / "augment.zarr"
    shutil.copytree(store, out)
    args = ["augment", str(out), "--checkpoint", str(checkpoint), *AUGMENT]
    return fill_then_resume("felt augment", disk, args, out, reference, key_bytes, room)


def check_merge(work: Path, disk: Tmpfs, store: Path, room: float) -> Result:
    other = work / "other.zarr"
    inputs = [str(store), str(other)]
    reference = work / "merged.zarr"  # made once, for every --room
    if not reference.exists():
        shutil.copytree(store, other)
        must(["merge", *inputs, str(reference), "--prefix-names", "-q"])
    out = disk.path / "merged.zarr"
    args = ["merge", *inputs, str(out), "--prefix-names", "-q"]
    return fill_then_resume("felt merge", disk, args, out, reference, tree_bytes(reference), room)


def table(results: list[Result]) -> str:
    rows = [f"{'command':<14} {'room':>5} {'exit':>4}  {'warned':<6}  resumed equal   (error line below)"]
    for r in results:
        cells = f"{r.command:<14} {r.room:>5.0%} {r.exit_code:>4}  {'yes' if r.warned else 'no':<6}  "
        rows.append(cells + ("yes" if r.resumed_equal else "no"))
        rows.append(f"  {r.line}")
        if r.problem:
            rows.append(f"  FAILED: {r.problem}")
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--mount", type=Path, help="a writable tmpfs to fill (default: mount one; root only)")
    parser.add_argument("--episodes", type=int, default=2, help="episodes of the raw set")
    parser.add_argument("--duration", type=float, default=2.0, help="seconds per episode")
    parser.add_argument(
        "--room",
        type=lambda text: [float(x) for x in text.split(",")],
        default=[0.5],
        help="free space as fractions of what each run writes, e.g. 0.1,0.5,0.9 (default 0.5)",
    )
    parser.add_argument("--keep", action="store_true", help="keep the work folder (its path is printed)")
    args = parser.parse_args()
    if args.mount is None and os.geteuid() != 0:
        print(
            "error: mounting a tmpfs needs root: run as root, or mount one and pass --mount DIR",
            file=sys.stderr,
        )
        return 2
    if args.mount is not None and not (args.mount.is_dir() and is_tmpfs(args.mount)):
        print(f"error: {args.mount} is not a tmpfs mount point (mount -t tmpfs -o size=300m tmpfs DIR)",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.mount is not None and any(args.mount.iterdir()):
        print(f"error: {args.mount} is not empty; the check fills and clears it", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="felt-full-disk-"))
    global KEEP
    KEEP = work if args.keep else None
    disk = Tmpfs(args.mount, work)
    results: list[Result] = []
    try:
        raw = work / "raw"
        subprocess.run(
            [sys.executable, str(REPO / "examples" / "make_demo_raw.py"), str(raw), "--episodes",
             str(args.episodes), "--duration", str(args.duration), "--width", "160", "--height", "120"],
            check=True, capture_output=True, env={**os.environ, "PYTHONPATH": str(REPO / "src")},
        )  # fmt: skip
        store = work / "store.zarr"
        must(["sync", str(raw), str(store), *SYNC])
        run = work / "run"
        must(["train", str(store), "--out", str(run), "--preset", "tiny", "--max-steps", "2",
              "--device", "cpu", "-q"])  # fmt: skip
        checkpoint = run / "best.pt"
        checks: list[Callable[[float], Result]] = [
            lambda room: check_sync(work, disk, raw, store, room),
            lambda room: check_sync_spilling(work, disk, raw, store, room),
            lambda room: check_augment(work, disk, store, checkpoint, room),
            lambda room: check_merge(work, disk, store, room),
        ]
        for check in checks:
            for room in args.room:
                disk.clear()
                results.append(check(room))
    finally:
        disk.close()
        if args.mount is None and (work / "tmpfs").is_dir():
            (work / "tmpfs").rmdir()
        if args.keep:
            print(f"work folder: {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    print(table(results))
    print(f"machine: {machine()}")
    print(f"date: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    failed = [r for r in results if r.problem or not r.resumed_equal]
    print("all checks passed" if not failed else f"{len(failed)} check(s) failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
