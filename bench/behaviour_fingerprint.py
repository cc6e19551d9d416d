"""Fingerprint what the pipeline writes, to prove a refactor changed no behaviour.

    python bench/behaviour_fingerprint.py WORK_DIR OUT.json          # run everything, write hashes
    python bench/behaviour_fingerprint.py --compare BEFORE.json AFTER.json

Runs a fixed set of commands through the `felt` CLI (so it does not depend on module paths) on a
small generated dataset: sync with 1 and 2 workers and into a .zarr.zip, merge, a fixed-seed tiny
training run, augment (tactile and latent), the baselines, metrics (JSON), export to LeRobot and
inspect. Every output file is hashed; JSON files (and zarr attributes) are hashed after dropping
values that legitimately change from run to run (timings, dates, host names); checkpoints are
hashed tensor by tensor; metrics.csv without its timing columns. Run it before and after a change
in the SAME WORK_DIR (absolute paths are part of some outputs) and compare. A change that adds
report fields on purpose is compared with ``--ignore-keys 'clock|clock_detail|shared_streams'`` on
both runs (the script drives the ``felt`` of the interpreter that runs it, so run it with the old
tree's environment for "before").
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

# Keys whose values are timings or about the machine, not about the data.
VOLATILE = re.compile(
    r"(time|seconds|elapsed|_s$|fps|per_s|date|created|host|pid|wall|rate|started|finished|"
    r"duration|frames_per|throughput|cores|threads|python|platform|version)",
    re.IGNORECASE,
)


def _felt(*args: str) -> None:
    felt = Path(sys.executable).with_name("felt")
    subprocess.run([str(felt), *args], check=True, stdout=subprocess.DEVNULL)


def _py(*args: str) -> None:
    subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL)


IGNORED: re.Pattern[str] | None = None
"""``--ignore-keys``: JSON keys a change adds on purpose (e.g. a new report field), dropped on both sides."""


def _dropped(key: str) -> bool:
    return bool(VOLATILE.search(key)) or (IGNORED is not None and bool(IGNORED.fullmatch(key)))


def _scrub(value: object) -> object:
    if isinstance(value, dict):
        return {k: _scrub(v) for k, v in sorted(value.items()) if not _dropped(k)}
    if isinstance(value, list):
        return [_scrub(v) for v in value]
    return value


def _hash_file(path: Path) -> str:
    name = path.name
    if name.endswith((".json", ".zattrs")) or name in {".zattrs", ".zarray", ".zgroup"}:
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError):
            return hashlib.sha256(path.read_bytes()).hexdigest()
        return hashlib.sha256(json.dumps(_scrub(data), sort_keys=True).encode()).hexdigest()
    if name.endswith(".zip"):  # members hashed like files: the zip's own entry dates are not data
        import tempfile
        import zipfile

        digest = hashlib.sha256()
        with zipfile.ZipFile(path) as archive, tempfile.TemporaryDirectory() as tmp:
            for member in sorted(archive.namelist()):
                digest.update(member.encode() + _hash_file(Path(archive.extract(member, tmp))).encode())
        return digest.hexdigest()
    if name.endswith(".pt"):
        import torch

        state = torch.load(path, map_location="cpu", weights_only=False)
        digest = hashlib.sha256()
        for key in ("model", "decoder", "ema", "optimizer", "readout", "best_val", "step"):
            if isinstance(state, dict) and key in state:
                digest.update(_tensor_bytes(state[key]))
        return digest.hexdigest()
    if name == "metrics.csv":
        rows = list(csv.DictReader(io.StringIO(path.read_text())))
        kept = [{k: v for k, v in row.items() if not VOLATILE.search(k)} for row in rows]
        return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()
    if name.endswith((".log", ".html", ".png", ".txt")):
        return "skipped"
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tensor_bytes(obj: object) -> bytes:
    import torch

    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().contiguous().numpy().tobytes()
    if isinstance(obj, dict):
        items = sorted(obj.items(), key=lambda kv: str(kv[0]))
        return b"".join(str(k).encode() + _tensor_bytes(v) for k, v in items)
    if isinstance(obj, list | tuple):
        return b"".join(_tensor_bytes(v) for v in obj)
    return repr(obj).encode()


def run(work: Path) -> dict[str, str]:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    repo = Path(__file__).resolve().parents[1]
    w = str(work)
    _py(str(repo / "examples" / "make_demo_raw.py"), f"{w}/raw", "--episodes", "6", "--duration", "2",
        "--fps", "10", "--dropout", "2")
    _py(str(repo / "examples" / "make_demo_raw.py"), f"{w}/raw2", "--episodes", "3", "--duration", "2",
        "--fps", "10", "--seed", "1", "--no-timestamps", "--tactile-format", "npz", "--robot-format", "npz")
    _felt("sync", f"{w}/raw", f"{w}/w1.zarr", "--workers", "1", "--json", f"{w}/sync_w1.json")
    _felt("sync", f"{w}/raw", f"{w}/w2.zarr", "--workers", "2")
    _felt("sync", f"{w}/raw2", f"{w}/other.zarr.zip")
    _felt("merge", f"{w}/w1.zarr", f"{w}/other.zarr.zip", f"{w}/merged.zarr", "--prefix-names")
    _felt("train", f"{w}/w1.zarr", "--out", f"{w}/runs/tiny", "--preset", "tiny", "--epochs", "1",
          "--batch-size", "8", "--seed", "0", "--num-workers", "0")
    _py(str(repo / "examples" / "vision_only_copy.py"), f"{w}/other.zarr.zip", f"{w}/vo.zarr")
    _felt("augment", f"{w}/vo.zarr", "--checkpoint", f"{w}/runs/tiny/best.pt", "--mode", "tactile")
    _felt("augment", f"{w}/vo.zarr", "--checkpoint", f"{w}/runs/tiny/best.pt", "--mode", "latent")
    _felt("baseline", "zeros", f"{w}/merged.zarr")
    _felt("baseline", "nn", f"{w}/w1.zarr", f"{w}/merged.zarr", "--checkpoint", f"{w}/runs/tiny/best.pt")
    _felt("metrics", f"{w}/vo.zarr", f"{w}/other.zarr.zip", "--json", f"{w}/metrics.json")
    _felt("metrics", f"{w}/merged.zarr", f"{w}/merged.zarr", "--pred-key", "camera0_tactile_pred_nn",
          "--json", f"{w}/metrics_nn.json", "--per-episode")
    _felt("export", "lerobot", f"{w}/w1.zarr", f"{w}/lr", "--vcodec", "h264", "--json", f"{w}/export.json")
    _felt("augment", f"{w}/lr", "--checkpoint", f"{w}/runs/tiny/best.pt", "--mode", "tactile",
          "--key", "observation.tactile.camera0_generated", "--output", f"{w}/lr_aug")
    _felt("metrics", f"{w}/lr_aug", f"{w}/lr", "--pred-key", "observation.tactile.camera0_generated",
          "--json", f"{w}/metrics_lr.json")
    subprocess.run([str(Path(sys.executable).with_name("felt")), "inspect", f"{w}/w1.zarr", "--json", "-"],
                   check=False, stdout=(work / "inspect.json").open("w"))
    hashes: dict[str, str] = {}
    for path in sorted(work.rglob("*")):
        rel = str(path.relative_to(work))
        if path.is_file() and not rel.startswith(("raw", "raw2")) and "/.felt" not in rel:
            hashes[rel] = _hash_file(path)
    return hashes


def compare(before: dict[str, str], after: dict[str, str]) -> int:
    differ = sorted(k for k in before.keys() & after.keys() if before[k] != after[k])
    only_before = sorted(before.keys() - after.keys())
    only_after = sorted(after.keys() - before.keys())
    for name, items in (("differ", differ), ("only before", only_before), ("only after", only_after)):
        for item in items:
            print(f"{name}: {item}")
    same = len(before.keys() & after.keys()) - len(differ)
    print(f"{same} files identical, {len(differ)} differ, {len(only_before)} only before, "
          f"{len(only_after)} only after")
    return 0 if not (differ or only_before or only_after) else 1


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("paths", nargs=2, type=Path)
    parser.add_argument("--compare", action="store_true")
    parser.add_argument(
        "--ignore-keys",
        metavar="REGEX",
        help="also drop JSON keys matching REGEX (fields a change adds on purpose); run both sides with it",
    )
    args = parser.parse_args()
    global IGNORED
    IGNORED = re.compile(args.ignore_keys) if args.ignore_keys else None
    if args.compare:
        before, after = (json.loads(p.read_text()) for p in args.paths)
        sys.exit(compare(before, after))
    hashes = run(args.paths[0].resolve())
    args.paths[1].write_text(json.dumps(hashes, indent=1, sort_keys=True))
    print(f"{len(hashes)} files fingerprinted -> {args.paths[1]}")


if __name__ == "__main__":
    main()
