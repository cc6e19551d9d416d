"""What a store holds, where it came from, and whether each loader family's training code opens it.

``felt inspect`` reads a store's raw metadata (the ``.zarray`` / ``.zattrs`` JSON as written, not as
a codec class would re-describe it) so that a damaged or inconsistent store is described, not
refused. The verdicts follow the loaders' own code (see ``tests/umi_like_loader.py``, which runs it):

- **Diffusion Policy** (``diffusion_policy/common/replay_buffer.py``): zarr format 2 (they run
  zarr-python 2.x), ``data/`` and ``meta/episode_ends``, every ``data/`` array with exactly
  ``episode_ends[-1]`` rows, and every compressor constructible from its stored config by the
  codec classes they register (their JPEG-XL class takes only
  :data:`~feltcli.store.compressors.PORTABLE_JPEGXL_PARAMETERS`).
- **UMI** (``diffusion_policy/dataset/umi_dataset.py``): the same, opened only from a
  ``.zarr.zip`` (``zarr.ZipStore(dataset_path)``), plus the keys and shapes its ``shape_meta``
  and ``SequenceSampler`` read (``camera0_rgb`` (224, 224, 3) uint8, ``robot0_eef_pos`` (3,),
  ``robot0_eef_rot_axis_angle`` (3,), ``robot0_gripper_width`` (1,), the demo start/end poses).
- **Touch-in-the-Wild** (its ``umi_dataset.py`` and ``config/task/umi.yaml``): UMI's, plus
  ``camera0_tactile`` (12, 64) float32 (``type: tactile``).

A store with more wrist cameras (``camera1_rgb`` …: UMI's ``umi_bimanual`` task) needs the same keys
for each camera ``i`` (``camera{i}_rgb``, ``robot{i}_*``, ``camera{i}_tactile``).

:func:`fix_metadata` rewrites what is only metadata: the JPEG-XL compressor configs of stores
written by feltcli 0.1.0. It changes nothing else.
"""

from __future__ import annotations

import json
import os
import shlex
import zipfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from feltcli.base.cameras import cameras_with, key_for_camera
from feltcli.base.errors import StoreError
from feltcli.base.plurals import counted
from feltcli.base.write_lock import WriteLock
from feltcli.store.compressors import (
    JPEGXL_CODEC_ID,
    PORTABLE_JPEGXL_PARAMETERS,
    is_portable,
    portable_config,
)
from feltcli.store.container import is_unfinished_store, partial_folder, rewrite_array_metadata
from feltcli.store.key_staging import recorded_state
from feltcli.store.layout import EPISODE_ENDS, JOURNAL_FILE, STAGING_GROUP, STORE_FORMAT_ATTR

LoaderFamily = Literal["umi", "diffusion_policy", "touch_in_the_wild"]
LOADER_FAMILIES: tuple[str, ...] = ("umi", "diffusion_policy", "touch_in_the_wild")
FAMILY_NAMES = {
    "umi": "UMI",
    "diffusion_policy": "Diffusion Policy",
    "touch_in_the_wild": "Touch-in-the-Wild",
}
KNOWN_CODECS = {"blosc", "zstd", "lz4", "zlib", "gzip", "bz2", "lzma", JPEGXL_CODEC_ID}
"""Compressor ids the loaders construct without extra code: numcodecs' own, and their JPEG-XL class."""

UMI_KEYS: dict[str, tuple[tuple[int, ...], str]] = {
    "camera0_rgb": ((224, 224, 3), "uint8"),
    "robot0_eef_pos": ((3,), "float32"),
    "robot0_eef_rot_axis_angle": ((3,), "float32"),
    "robot0_gripper_width": ((1,), "float32"),
    "robot0_demo_start_pose": ((6,), "float32"),
    "robot0_demo_end_pose": ((6,), "float32"),
}
"""The keys UMI's task config (``shape_meta``) and ``SequenceSampler`` read, with their row shapes."""
TACTILE_KEY: dict[str, tuple[tuple[int, ...], str]] = {"camera0_tactile": ((12, 64), "float32")}


@dataclass
class KeyInfo:
    name: str
    shape: list[int]
    dtype: str
    chunks: list[int]
    compressor: dict[str, Any] | None
    stored_bytes: int
    status: str  # "complete", "being added (rows_done/N)", "partly written (0.1.0)"
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def codec(self) -> str:
        return "none" if self.compressor is None else str(self.compressor.get("id"))


@dataclass
class Check:
    """One thing a loader family needs; ``fix`` says what to do when it fails.

    ``after``: set when one command fixes it without touching the data (zipping the folder,
    ``--fix``): the loader "opens after" that (a warning), rather than failing. A passing check
    carries no problem text (see :func:`_check`).
    """

    name: str
    ok: bool
    problem: str = ""
    fix: str = ""
    after: str = ""

    @property
    def fails(self) -> bool:
        return not self.ok and not self.after


def _check(name: str, ok: bool, problem: str, fix: str = "", after: str = "") -> Check:
    """A check; a passing one drops the problem and fix texts (they describe a failure)."""
    return Check(name, True) if ok else Check(name, False, problem, fix, after)


@dataclass
class Inspection:
    path: str
    container: str  # "folder" or "zip"
    zarr_format: int | None
    n_episodes: int
    n_steps: int
    episode_lengths: dict[str, float]  # min / median / max
    episode_ends_dtype: str | None
    keys: list[KeyInfo]
    staged_keys: list[KeyInfo]
    provenance: dict[str, Any]
    write_in_flight: dict[str, Any] | None
    verdicts: dict[str, list[Check]]
    episode_names: list[str] = field(default_factory=list)
    value_stats: dict[str, dict[str, float | int] | None] = field(default_factory=dict)
    """Per key: count / min / max / mean / std / nonfinite of its values (``None``: an image key)."""
    unfinished: str | None = None  # how an interrupted felt write left the store, and what continues it

    def passed(self, families: tuple[str, ...] = LOADER_FAMILIES) -> bool:
        """Whether every family opens the store, now or after its one-command fixes."""
        return not any(check.fails for family in families for check in self.verdicts[family])

    def verdict(self, family: str) -> str:
        """``opens``, ``opens after <fixes>`` or ``fails: <the first reason>``."""
        checks = self.verdicts[family]
        failing = [c for c in checks if c.fails]
        if failing:
            return f"fails: {failing[0].problem}"
        afters = list(dict.fromkeys(c.after for c in checks if not c.ok))
        return "opens after " + " and ".join(afters) if afters else "opens"

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["passed"] = {family: self.passed((family,)) for family in self.verdicts}
        out["verdict"] = {family: self.verdict(family) for family in self.verdicts}
        return out


class _Entries:
    """The files of a folder store or the entries of a zip store, by key (``data/x/.zarray``)."""

    def __init__(self, path: Path):
        self.path = path
        self.is_zip = path.is_file()
        self._zip: zipfile.ZipFile | None = None
        self._sizes: dict[str, int] = {}
        if self.is_zip:
            try:
                self._zip = zipfile.ZipFile(path)
            except zipfile.BadZipFile as exc:
                raise StoreError(f"not a zip file ({exc})", path=path) from exc
            self._sizes = {i.filename: i.file_size for i in self._zip.infolist() if not i.is_dir()}

    def exists(self, key: str) -> bool:
        if self._zip is not None:
            return key in self._sizes
        return (self.path / key).is_file()

    def read_json(self, key: str) -> Any:
        try:
            raw = self._zip.read(key) if self._zip is not None else (self.path / key).read_bytes()
            return json.loads(raw)
        except (KeyError, FileNotFoundError):
            return None
        except (OSError, ValueError) as exc:
            raise StoreError(f"unreadable {key} ({type(exc).__name__}: {exc})", path=self.path) from exc

    def children(self, prefix: str) -> list[str]:
        """Names directly under ``prefix`` (a group path) that are arrays (have a ``.zarray``)."""
        if self._zip is not None:
            names = {k[len(prefix) + 1 :].split("/")[0] for k in self._sizes if k.startswith(prefix + "/")}
        else:
            folder = self.path / prefix
            names = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
        return sorted(n for n in names if self.exists(f"{prefix}/{n}/.zarray"))

    def stored_bytes(self, prefix: str) -> int:
        if self._zip is not None:
            return sum(size for k, size in self._sizes.items() if k.startswith(prefix + "/"))
        folder = self.path / prefix
        return sum(f.stat().st_size for f in _files(folder))

    def close(self) -> None:
        if self._zip is not None:
            self._zip.close()


def _files(folder: Path) -> Iterator[Path]:
    for entry in os.scandir(folder):
        if entry.is_file(follow_symlinks=False):
            yield Path(entry.path)
        elif entry.is_dir(follow_symlinks=False):
            yield from _files(Path(entry.path))


def _read_episode_ends(path: Path) -> np.ndarray | None:
    import zarr

    try:
        store = (
            zarr.storage.ZipStore(path, mode="r")
            if path.is_file()
            else zarr.storage.LocalStore(path, read_only=True)
        )
        return np.asarray(zarr.open_array(store, path=EPISODE_ENDS, mode="r")[:])
    except Exception:  # inspected and reported as a missing / unreadable episode_ends
        return None


def _key_info(entries: _Entries, prefix: str, name: str) -> KeyInfo:
    meta = entries.read_json(f"{prefix}/{name}/.zarray") or {}
    attrs = entries.read_json(f"{prefix}/{name}/.zattrs") or {}
    state = recorded_state(attrs)  # None for a recorded key
    if prefix == STAGING_GROUP:
        status = (
            f"being added ({state.get('rows_done', 0) if state else 0:,}/{meta.get('shape', [0])[0]:,} rows)"
        )
    elif state is not None and not state.get("complete", True):
        status = f"partly written by feltcli 0.1.0 ({state.get('rows_done', 0):,} rows)"
    else:
        status = "complete"
    return KeyInfo(
        name=name,
        shape=list(meta.get("shape", [])),
        dtype=str(np.dtype(meta["dtype"])) if "dtype" in meta else "?",
        chunks=list(meta.get("chunks", [])),
        compressor=meta.get("compressor"),
        stored_bytes=entries.stored_bytes(f"{prefix}/{name}"),
        status=status,
        attrs=attrs,
    )


def inspect_store(path: str | os.PathLike[str], *, values: bool = False) -> Inspection:
    """Describe the store at ``path`` and judge it for each loader family (never writes).

    ``values``: also the episode names and every key's value statistics (reads the data, streamed).
    """
    path = Path(path)
    if not path.exists():
        partial = partial_folder(path)
        if is_unfinished_store(partial):
            raise StoreError(
                f"no such store, but {partial.name} beside it is one an interrupted felt write was building",
                path=path,
                hint=f"{_resume_words(partial, path)}; felt inspect {shlex.quote(str(partial))} shows it",
            )
        raise StoreError("no such store", path=path)
    entries = _Entries(path)
    try:
        root_meta = entries.read_json(".zgroup")
        zarr_format = None if root_meta is None else int(root_meta.get("zarr_format", 2))
        if root_meta is None and entries.read_json("zarr.json") is not None:
            zarr_format = 3
        if zarr_format is None:
            raise StoreError(
                "not a Zarr store (no .zgroup at its root)",
                path=path,
                hint="felt inspect reads replay buffers (felt sync / augment, UMI, Diffusion Policy)",
            )
        attrs = entries.read_json(".zattrs") or {}
        keys = [_key_info(entries, "data", k) for k in entries.children("data")] if zarr_format == 2 else []
        staged = [_key_info(entries, STAGING_GROUP, k) for k in entries.children(STAGING_GROUP)]
        ends_meta = entries.read_json(f"{EPISODE_ENDS}/.zarray")
        journal = entries.read_json(JOURNAL_FILE)
    finally:
        entries.close()
    ends = _read_episode_ends(path) if ends_meta is not None else None
    lengths = np.diff(ends, prepend=0) if ends is not None and len(ends) else np.zeros(0)
    inspection = Inspection(
        path=str(path),
        container="zip" if entries.is_zip else "folder",
        zarr_format=zarr_format,
        n_episodes=0 if ends is None else len(ends),
        n_steps=int(ends[-1]) if ends is not None and len(ends) else 0,
        episode_lengths={
            "min": float(lengths.min()) if len(lengths) else 0.0,
            "median": float(np.median(lengths)) if len(lengths) else 0.0,
            "max": float(lengths.max()) if len(lengths) else 0.0,
        },
        episode_ends_dtype=None if ends_meta is None else str(np.dtype(ends_meta["dtype"])),
        keys=keys,
        staged_keys=staged,
        provenance=_provenance(attrs, keys),
        write_in_flight=journal,
        verdicts={},
        unfinished=_unfinished(path, attrs, journal),
    )
    common = _common_checks(inspection, ends)
    cameras = cameras_with([k.name for k in inspection.keys], "rgb")
    umi_keys, tactile_keys = _for_cameras(UMI_KEYS, cameras), _for_cameras(TACTILE_KEY, cameras)
    umi = [*common, _zip_check(inspection), *_key_checks(inspection, umi_keys, "UMI keys")]
    inspection.verdicts = {
        "umi": umi,
        "diffusion_policy": common,
        "touch_in_the_wild": [*umi, *_key_checks(inspection, tactile_keys, "tactile key")],
    }
    if values and not inspection.write_in_flight and inspection.passed(("diffusion_policy",)):
        _add_values(inspection, path)
    return inspection


def _unfinished(path: Path, attrs: dict[str, Any], journal: Any) -> str | None:
    """What an interrupted felt write left: the store it was building (``OUT.partial``), one beside
    this store, or an episode in flight (the write journal); None for a store no write left."""
    if path.name.endswith(".partial") and is_unfinished_store(path):
        target = path.with_name(path.name.removesuffix(".partial"))
        return (
            f"incomplete: the store an interrupted felt write was building for {target.name} "
            f"(it moves there when the write completes); {_resume_words(path, target, attrs)}"
        )
    partial = partial_folder(path)
    if path.is_dir() and is_unfinished_store(partial):
        return (
            f"incomplete: {partial.name} beside it holds the store an interrupted felt write was "
            f"building to replace or extend it; {_resume_words(partial, path)}"
        )
    if journal:
        resume = _resume_words(path, path, attrs)
        return f"incomplete: a felt write stopped in the middle of an episode; {resume}"
    return None


def _resume_words(folder: Path, target: Path, attrs: dict[str, Any] | None = None) -> str:
    """The command that continues the interrupted write into ``target`` (``folder``: what it wrote)."""
    if attrs is None:
        try:
            attrs = json.loads((folder / ".zattrs").read_text())
        except (OSError, ValueError):
            attrs = {}
    if isinstance(attrs, dict) and "sync_settings" in attrs:
        return f"felt sync RAW {shlex.quote(str(target))} --resume continues it"
    return "the interrupted command run again with --resume continues it"


def _add_values(inspection: Inspection, path: Path) -> None:
    """Episode names and value statistics, read through the replay buffer (a readable store only)."""
    from feltcli.store.key_stats import key_statistics
    from feltcli.store.replay_buffer import ReplayBuffer

    with ReplayBuffer.open(path) as rb:
        inspection.episode_names = rb.episode_names
        stats = key_statistics(rb)
    inspection.value_stats = {k: None if v is None else v.to_dict() for k, v in stats.items()}


def _applied_rgb_latency(episodes: Any) -> dict[str, dict[str, Any]]:
    """The RGB latency each synced episode had subtracted, grouped: ``{"0.315": {"episodes": 4,
    "clocks": ["timestamps"]}, "0": {...}}``. The run's ``rgb_latency_s`` setting is not what every
    episode got: a capture clock (MP4 timecode, QR) gives capture times, from which none is
    subtracted, and meta.json may set an episode's own."""
    groups: dict[str, dict[str, Any]] = {}
    for entry in episodes.values() if isinstance(episodes, dict) else []:
        applied = (entry.get("latencies_s") or {}).get("rgb") if isinstance(entry, dict) else None
        if applied is None:
            continue
        group = groups.setdefault(f"{float(applied):g}", {"episodes": 0, "clocks": []})
        group["episodes"] += 1
        clock = entry.get("clock") or "unknown"
        if clock not in group["clocks"]:
            group["clocks"].append(clock)
    return groups


def _provenance(attrs: dict[str, Any], keys: list[KeyInfo]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "feltcli_version": attrs.get("feltcli_version"),
        "store_format": attrs.get(STORE_FORMAT_ATTR, 1 if "feltcli_version" in attrs else None),
        "image_codec": attrs.get("feltcli_image_codec"),
    }
    if isinstance(attrs.get("sync_settings"), dict):
        out["sync_settings"] = attrs["sync_settings"]
        out["synced_episodes"] = len(attrs.get("sync_episodes", {}))
        applied = _applied_rgb_latency(attrs.get("sync_episodes", {}))
        out["applied_rgb_latency"] = applied
        setting = attrs["sync_settings"].get("rgb_latency_s")
        if len(applied) > 1 or (setting is not None and set(applied) - {f"{float(setting):g}"}):
            out["rgb_latency_note"] = "; ".join(
                f"{value} s to {counted(g['episodes'], 'episode')} ({', '.join(g['clocks'])} clock)"
                for value, g in applied.items()
            )
        out["rejected_episodes"] = attrs.get("sync_rejected", {})
    if isinstance(attrs.get("feltcli_augment_copy"), dict):
        out["copied_from"] = attrs["feltcli_augment_copy"].get("source")
    augmented = {}
    for key in keys:
        made = key.attrs.get("feltcli_augment")
        if isinstance(made, dict):
            augmented[key.name] = {
                name: made.get(name)
                for name in ("checkpoint", "checkpoint_sha256", "mode", "latent_pool", "precision", "rgb_key")
            } | {"feltcli_version": made.get("feltcli_version"), "runs": len(made.get("runs", []))}
    if augmented:
        out["augmented_keys"] = augmented
    baselines = {
        k.name: k.attrs["feltcli_baseline"] for k in keys if isinstance(k.attrs.get("feltcli_baseline"), dict)
    }
    if baselines:
        out["baseline_keys"] = baselines
    return out


def _common_checks(ins: Inspection, ends: np.ndarray | None) -> list[Check]:
    checks = [
        _check(
            "zarr format 2",
            ins.zarr_format == 2,
            f"zarr format {ins.zarr_format}: zarr-python 2.x cannot read it",
            "write it again as format 2 (felt writes format 2; copy it with felt augment --output)",
        )
    ]
    has_layout = ins.episode_ends_dtype is not None and ends is not None
    checks.append(
        _check(
            "meta/episode_ends",
            has_layout,
            "no readable meta/episode_ends: not a replay buffer",
            "sync the raw data again with felt sync",
        )
    )
    if not has_layout:
        return checks
    checks.append(
        _check(
            "episode_ends int64",
            ins.episode_ends_dtype == "int64",
            f"meta/episode_ends is {ins.episode_ends_dtype}",
            "write the store again with felt",
        )
    )
    increasing = bool(len(ends)) and ends[0] > 0 and bool(np.all(np.diff(ends) > 0))
    checks.append(
        _check(
            "episodes",
            increasing,
            "no episode" if not len(ends) else "meta/episode_ends is not strictly increasing",
            "sync episodes into it" if not len(ends) else "the store is damaged; sync it again",
        )
    )
    n = ins.n_steps
    bad_rows = [k for k in ins.keys if k.shape and k.shape[0] != n]
    if ins.write_in_flight:
        fix = "a felt write was interrupted here: re-run it with --resume (it finishes or undoes it)"
    else:
        fix = "the store is inconsistent; sync it again (felt never cuts rows it did not write)"
    checks.append(
        _check(
            "rows = episode_ends[-1]",
            not bad_rows,
            "; ".join(
                f"data/{k.name} has {k.shape[0]:,} rows, episode_ends[-1] is {n:,}" for k in bad_rows[:4]
            ),
            fix,
        )
    )
    return checks + _key_codec_checks(ins)


def _key_codec_checks(ins: Inspection) -> list[Check]:
    """The keys' compressors (constructible by the loaders' classes, registered) and completeness."""
    checks = []
    old = [k for k in ins.keys if k.codec == JPEGXL_CODEC_ID and not is_portable(k.compressor)]
    extra = sorted({p for k in old for p in k.compressor or {}} - {"id", *PORTABLE_JPEGXL_PARAMETERS})
    checks.append(
        _check(
            "codec configs",
            not old,
            f"{', '.join(k.name for k in old)}: JPEG-XL config with {', '.join(extra)}, which their "
            "JpegXl class does not "
            "accept (TypeError on load)",
            f"{shlex.join(['felt', 'inspect', ins.path, '--fix'])} (rewrites the configs only; the pixels "
            "stay as they are)",
            after="felt inspect --fix",
        )
    )
    unknown = sorted({k.codec for k in ins.keys if k.compressor is not None and k.codec not in KNOWN_CODECS})
    checks.append(
        _check(
            "codecs registered",
            not unknown,
            f"compressor(s) {', '.join(unknown)} need their numcodecs classes registered",
            "register them before loading, or write the keys with blosc / JPEG-XL",
        )
    )
    partial = [k.name for k in ins.keys if k.status.startswith("partly")]
    checks.append(
        _check(
            "no partly written key",
            not partial,
            f"{', '.join(partial)} partly written: their loaders read fill values for the missing rows",
            "finish it with felt augment --resume (or baseline --overwrite)",
        )
    )
    return checks


def _zip_check(ins: Inspection) -> Check:
    folder = Path(ins.path)
    zipped = folder.with_name(folder.name.removesuffix(".zarr") + ".zarr.zip")
    return _check(
        ".zarr.zip",
        ins.container == "zip",
        "not zipped: UmiDataset opens only a .zarr.zip (zarr.ZipStore(dataset_path))",
        f"{shlex.join(['felt', 'select', str(folder), str(zipped)])} (a copy, frames as they are), or "
        f"sync straight into one: {shlex.join(['felt', 'sync', 'RAW/', zipped.name])}",
        after="zipping",
    )


def _for_cameras(
    wanted: dict[str, tuple[tuple[int, ...], str]], cameras: tuple[int, ...]
) -> dict[str, tuple[tuple[int, ...], str]]:
    """The camera-0 keys ``wanted``, and the same keys of every other camera (and its gripper)."""
    out = dict(wanted)
    for camera in cameras:
        out.update({key_for_camera(name, camera): spec for name, spec in wanted.items()})
    return out


def _key_checks(
    ins: Inspection, wanted: dict[str, tuple[tuple[int, ...], str]], what: str
) -> list[Check]:
    """``what`` names the presence check ("UMI keys", "tactile key"): names are unique per family."""
    keys = {k.name: k for k in ins.keys}
    missing = [name for name in wanted if name not in keys]
    checks = [
        _check(
            what,
            not missing,
            f"no {', '.join(f'data/{n}' for n in missing)}",
            "their shape_meta and sampler read these keys (felt sync writes them)",
        )
    ]
    for name, (row_shape, dtype) in wanted.items():
        if name not in keys:
            continue
        got = (tuple(keys[name].shape[1:]), keys[name].dtype)
        checks.append(
            _check(
                name,
                got == (row_shape, dtype),
                f"data/{name} is {got[1]} rows of {list(got[0])}, "
                f"their shape_meta expects {dtype} {list(row_shape)}",
                "sync with --size 224 (the policy's image size)" if name.endswith("_rgb") else "",
            )
        )
    return checks


def inspect_and_fix(path: str | os.PathLike[str], *, fix: bool = False) -> tuple[Inspection, list[str]]:
    """``felt inspect``: with ``fix``, first rewrite what is only metadata (:func:`fix_metadata`);
    then the inspection (with episode names and value statistics), and the keys fixed. The fix
    rewrites the store's metadata: it holds the store's write lock, as every writer does."""
    fixed: list[str] = []
    if fix:
        with WriteLock(path, "felt inspect --fix"):
            fixed = fix_metadata(path)
    return inspect_store(path, values=True), fixed


def fix_metadata(path: str | os.PathLike[str]) -> list[str]:
    """Rewrite the compressor configs no loader's JPEG-XL class can construct; returns the keys changed.

    Only their ``.zarray`` files change, through
    :func:`~feltcli.store.container.rewrite_array_metadata` (the chunks are the same bytes).
    """
    path = Path(path)
    ins = inspect_store(path)
    targets = [k.name for k in ins.keys if k.codec == JPEGXL_CODEC_ID and not is_portable(k.compressor)]
    if targets:
        rewrite_array_metadata(path, targets, _with_portable_compressor)
    return targets


def _with_portable_compressor(meta: dict[str, Any]) -> dict[str, Any]:
    meta["compressor"] = portable_config(meta["compressor"])
    return meta
