"""`felt merge A.zarr B.zarr … OUT.zarr`: episodes of several stores into one, frames never re-encoded.

The reduce step after a sharded `felt sync` (see :mod:`feltcli.sync.sharding`) and the way to combine
collection days into one training set. Each episode keeps its name and records its source store;
episodes come in the given order (``order="inputs"``: store after store) or sorted by name across
all inputs (``order="name"``: what one `felt sync` of all the raw folders writes, so merging the
parts of a sharded sync gives the store a single run would have, bit for bit).

- **Comparable inputs only**: image keys must have the same frame size, dtype and codec in every
  input (their chunks are copied byte for byte, one frame per chunk, through
  :meth:`~feltcli.store.replay_buffer.ReplayBuffer.read_encoded_rows`); low-dim keys the same row shape
  and dtype (they are re-chunked). A key missing from an input is refused unless ``keys`` leaves it
  out. Differing sync settings (latencies, gap limit, size, inpainting, …) are refused with the
  differences listed; ``allow_mixed_settings`` goes on and records each episode's settings.
- **Safe like every felt write**: the output follows the store rules (a new store appears with its
  first episodes, episodes are atomic, the store is valid at every moment, ``--overwrite`` replaces
  only a felt store and only once the new one is complete); ``resume`` continues an interrupted
  merge, whose episodes are always a prefix of the plan. Short episodes are committed a few at a
  time (:data:`COMMIT_FRAMES`), each still whole or absent.
- **A subset**: ``episodes`` names, per input, the episode indices to copy (`felt select` copies
  the chosen episodes of one store this way); the plan, the resume check and the provenance then
  hold those episodes only, and ``episode_sources`` also records each one's index in its store.
  ``attrs`` are further attributes written with the episodes (`felt select`'s ``feltcli_select``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from feltcli.base.disk_space import check_free_space
from feltcli.base.errors import ConfigError, StoreError
from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
from feltcli.base.stop_signals import StopRequest
from feltcli.base.write_lock import WriteLock
from feltcli.store.compressors import portable_config
from feltcli.store.container import refuse_a_plain_file
from feltcli.store.replay_buffer import (
    IMAGE_CODECS,
    EpisodeWriter,
    ReplayBuffer,
    is_image_array,
    make_compressor,
)

Order = Literal["inputs", "name"]
MERGE_ATTR = "feltcli_merge"
BLOCK_ROWS = 1024
"""Rows per block read and handed to the writer: one journal update per block (frames go over as file
names, low-dim rows are a few MB)."""
COMMIT_FRAMES = 8192
"""Episodes are committed together until they hold this many frames (≈ 2.3 min of 60 fps video):
each commit costs a few metadata writes and the rewrite of each low-dim key's last chunk (≈ 15-20
ms), which short episodes would otherwise pay one by one (bench, 7,000 frames of 580-frame
episodes: merge ÷ cp -r 0.44 with a commit every 2,048 frames, 0.53 with 8,192). Every episode is
still whole or absent in the output; a resumed merge redoes at most this many frames."""
SETTING_NAMES = {
    "rgb_latency_s": "RGB latency",
    "tactile_latency_s": "tactile latency",
    "robot_latency_s": "robot latency",
    "max_tactile_gap_s": "tactile gap limit",
    "size": "frame size (crop)",
}


@dataclass(frozen=True)
class PlannedEpisode:
    source: int  # index into the inputs
    index: int  # episode index in its source
    name: str  # the name it gets in the output


@dataclass
class MergeProgress:
    episodes_done: int
    episodes_total: int
    frames_done: int
    frames_total: int
    episode: str | None = None


@dataclass
class MergeReport:
    output: str
    inputs: list[str]
    keys: list[str]
    order: str
    episodes: int = 0  # in the output at the end
    episodes_written: int = 0  # by this run
    episodes_skipped: int = 0  # already there (resume)
    frames_written: int = 0
    bytes_copied: int = 0  # image chunks copied as they are
    seconds: float = 0.0
    mixed_settings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


ProgressCallback = Callable[[MergeProgress], None]


def _norm(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def _settings_differences(settings: list[dict[str, Any] | None], names: list[str]) -> list[str]:
    """What differs between the inputs' sync settings, one line per setting."""
    if all(_norm(s) == _norm(settings[0]) for s in settings):
        return []
    if any(s is None for s in settings):
        return [
            "sync settings: "
            + ", ".join(
                f"{n} {'none (not a felt sync store)' if s is None else 'recorded'}"
                for n, s in zip(names, settings, strict=True)
            )
        ]
    lines = []
    for key in sorted({k for s in settings if s for k in s}):
        values = [s.get(key) for s in settings if s is not None]
        if len({_norm(v) for v in values}) > 1:
            label = SETTING_NAMES.get(key, key)
            lines.append(f"{label}: " + ", ".join(f"{n} {v!r}" for n, v in zip(names, values, strict=True)))
    return lines


def _image_codec_name(rb: ReplayBuffer, key: str) -> str:
    """The felt codec name whose compressor config equals ``key``'s (configs of 0.1.0 included)."""
    stored = portable_config(rb.compressor_config(key) or {})
    for name in IMAGE_CODECS:
        if _norm(portable_config(make_compressor(name).get_config())) == _norm(stored):
            return name
    raise StoreError(
        f"data/{key} is compressed with {stored.get('id')} {stored}, not one of felt's image codecs",
        path=rb.path,
        hint="merge copies frames byte for byte into a felt store; copy this store with felt first",
    )


def _choose_keys(sources: list[ReplayBuffer], keys: Sequence[str] | None) -> list[str]:
    present = [set(rb.keys()) for rb in sources]
    wanted = sorted(set.union(*present)) if keys is None else list(keys)
    for key in wanted:
        missing = [str(rb.path) for rb, have in zip(sources, present, strict=True) if key not in have]
        if missing:
            raise StoreError(
                f"key {key!r} is missing from {', '.join(missing)}",
                path=sources[0].path,
                hint="merge only the keys every input has: --keys " + ",".join(k for k in wanted if k != key),
            )
    return wanted


def _check_comparable(sources: list[ReplayBuffer], keys: list[str]) -> dict[str, str]:
    """Every key alike in every input (shape, dtype; images also codec); the image codec per key."""
    first = sources[0]
    codecs: dict[str, str] = {}
    for key in keys:
        shape, dtype = first.row_shape(key), first.dtype(key)
        image = is_image_array(shape, dtype) and first.chunk_rows(key) == 1
        if image:
            codecs[key] = _image_codec_name(first, key)
        for rb in sources[1:]:
            if rb.row_shape(key) != shape or rb.dtype(key) != dtype:
                what = "frames" if image else "rows"
                raise StoreError(
                    f"{key}: {what} of {first.path} are {dtype} {shape}, of {rb.path} {rb.dtype(key)} "
                    f"{rb.row_shape(key)}; stored frames must be comparable to be merged",
                    path=rb.path,
                    hint="sync both with the same --size" if image else "merge stores of the same kind",
                )
            if image and (rb.chunk_rows(key) != 1 or _image_codec_name(rb, key) != codecs[key]):
                raise StoreError(
                    f"{key}: {first.path} is stored as {codecs[key]}, {rb.path} as "
                    f"{_image_codec_name(rb, key)}; frames are copied as they are, so the codecs must match",
                    path=rb.path,
                    hint="sync both with the same --image-codec",
                )
    return codecs


class _ChunkReader:
    """Rows of one low-dim key of a source, read a whole chunk at a time and the last chunk kept.

    A low-dim chunk (~1 MiB) usually holds many short episodes; reading each episode's rows through
    zarr would decompress the chunk once per episode (and per block).
    """

    def __init__(self, rb: ReplayBuffer, key: str):
        self._rb, self._key = rb, key
        self._chunk_rows = rb.chunk_rows(key)
        self._cached: tuple[int, np.ndarray] | None = None

    def read(self, lo: int, hi: int) -> np.ndarray:
        parts = []
        while lo < hi:
            c = lo // self._chunk_rows
            if self._cached is None or self._cached[0] != c:
                self._cached = (c, self._rb.read_chunk(self._key, c))
            first = c * self._chunk_rows
            stop = min(hi, first + self._chunk_rows)
            parts.append(self._cached[1][lo - first : stop - first])
            lo = stop
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _check_subset(sources: list[ReplayBuffer], episodes: Sequence[Sequence[int]]) -> None:
    if len(episodes) != len(sources):
        raise ConfigError(
            f"{len(episodes)} episode lists for {len(sources)} input stores", hint="give one list per input"
        )
    for rb, indices in zip(sources, episodes, strict=True):
        bad = [i for i in indices if not 0 <= i < rb.n_episodes]
        if bad:
            raise ConfigError(
                f"episode {bad[0]} is out of range (the store has {rb.n_episodes})", path=rb.path
            )
        if len(set(indices)) != len(indices):
            raise ConfigError("an episode is listed twice", path=rb.path)


def plan_episodes(
    sources: list[ReplayBuffer],
    order: Order,
    *,
    prefix_names: bool,
    episodes: Sequence[Sequence[int]] | None = None,
) -> list[PlannedEpisode]:
    """The output's episodes, in order; refuses two episodes of the same name.

    ``episodes``: per input, the indices of its episodes to plan, in that order (default: all).
    """
    if episodes is not None:
        _check_subset(sources, episodes)
    planned = []
    for s, rb in enumerate(sources):
        stem = rb.path.name.removesuffix(".zip").removesuffix(".zarr")
        names = rb.episode_names
        for i in range(rb.n_episodes) if episodes is None else episodes[s]:
            planned.append(PlannedEpisode(s, i, f"{stem}/{names[i]}" if prefix_names else names[i]))
    if order == "name":
        planned.sort(key=lambda e: (e.name, e.source, e.index))
    elif order != "inputs":
        raise ConfigError(f"unknown episode order {order!r}", hint="use inputs or name")
    seen: dict[str, PlannedEpisode] = {}
    for episode in planned:
        other = seen.setdefault(episode.name, episode)
        if other is not episode:
            raise StoreError(
                f"episode {episode.name!r} is in {sources[other.source].path} and in "
                f"{sources[episode.source].path}",
                path=sources[episode.source].path,
                hint="pass --prefix-names to name each episode after its store (STORE/EPISODE)",
            )
    return planned


def merge_stores(
    inputs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    *,
    keys: Sequence[str] | None = None,
    order: Order = "inputs",
    allow_mixed_settings: bool = False,
    prefix_names: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    append: bool = False,
    record_sources: bool = True,
    episodes: Sequence[Sequence[int]] | None = None,
    attrs: Mapping[str, Any] | None = None,
    progress: ProgressCallback | None = None,
    json_path: str | os.PathLike[str] | None = None,
    stop: StopRequest | None = None,
) -> MergeReport:
    """Write the episodes of ``inputs`` into ``output`` (see the module docstring); returns the report.

    ``append`` adds the episodes to an existing ``output`` that does not hold them yet (how a
    resumed sharded sync adds the episodes synced since), skipping those whose names it holds.
    ``record_sources=False`` leaves out the provenance of the inputs (the part stores of a sharded
    sync are deleted afterwards: the output is then what one `felt sync` writes).
    ``episodes``: per input, the indices of the episodes to copy, in that order (default: all of
    them); a resume must give the same lists. ``attrs``: more attributes of the output, written
    with the episodes.
    ``json_path``: the report is written there as JSON (``felt merge --json``); a path among the
    stores, or one that exists and is not a felt report (unless resuming or overwriting), is
    refused before any work.
    ``stop``: once a stop is asked for (a signal), the episode being copied is finished and
    committed with those before it, then :class:`~feltcli.base.stop_signals.Interrupted` is raised:
    ``resume`` continues the output.
    """
    if json_path is not None:
        check_no_overlap(json_path, [*inputs, output], what="--json path")
    subset = _Subset(episodes, dict(attrs or {}))
    # one writer per output (select, sharded sync: held already) and per --json file
    with WriteLock(output, "felt merge"), json_report_lock(json_path, "felt merge"):
        check_json_report(json_path, allowed=resume or overwrite, flag="--resume or --overwrite")
        report = _merge(
            inputs, Path(output), keys, order, allow_mixed_settings, prefix_names, resume, overwrite, append,
            record_sources, subset, progress, stop,
        )  # fmt: skip
        if json_path is not None:
            write_json_report(json_path, report.to_dict(), command="merge")
    return report


def refuse_existing_output(output: Path, *, command: str) -> None:
    """An existing ``output`` is continued (``--resume``) or replaced (``--overwrite``), never
    written over unasked; the hint names the ``command`` that was interrupted (merge, select)."""
    if output.exists() or output.is_symlink():
        refuse_a_plain_file(output)
        raise StoreError(
            "store already exists",
            path=output,
            hint=f"pass --resume to continue an interrupted {command} into it, or --overwrite to replace it",
        )


@dataclass(frozen=True)
class _Subset:
    """What a subset copy adds to a merge: the episodes per input (None: all) and more attributes."""

    episodes: Sequence[Sequence[int]] | None
    attrs: dict[str, Any]


def _merge(
    inputs: Sequence[str | os.PathLike[str]],
    output: Path,
    keys: Sequence[str] | None,
    order: Order,
    allow_mixed_settings: bool,
    prefix_names: bool,
    resume: bool,
    overwrite: bool,
    append: bool,
    record_sources: bool,
    subset: _Subset,
    progress: ProgressCallback | None,
    stop: StopRequest | None = None,
) -> MergeReport:
    started = time.perf_counter()
    if not inputs:
        raise ConfigError("give at least one store to merge")
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other", hint="pick one")
    for path in inputs:
        check_no_overlap(output, [path], what="output store")
    if not (resume or overwrite or append):
        refuse_existing_output(output, command="merge")
    sources = [ReplayBuffer.open(p, "r") for p in inputs]
    names = [str(rb.path) for rb in sources]
    chosen = _choose_keys(sources, keys)
    codecs = _check_comparable(sources, chosen)
    settings = [rb.attrs.get("sync_settings") for rb in sources]
    differences = _settings_differences(settings, names)
    if differences and not allow_mixed_settings:
        raise StoreError(
            "the inputs were synced with different settings: " + "; ".join(differences),
            path=sources[-1].path,
            hint="pass --allow-mixed-settings to merge them anyway (each episode keeps its own)",
        )
    plan = plan_episodes(sources, order, prefix_names=prefix_names, episodes=subset.episodes)
    identity: dict[str, Any] = {"inputs": names, "keys": chosen, "order": order, "prefix_names": prefix_names}
    if subset.episodes is not None:  # a resume must copy the same episodes
        identity["episodes"] = [[int(i) for i in indices] for indices in subset.episodes]
    out = _open_output(
        output,
        sources,
        codecs,
        settings,
        differences,
        identity if record_sources else None,
        resume,
        overwrite,
        append,
    )
    report = MergeReport(str(output), names, chosen, order, mixed_settings=differences)
    try:
        done = set(out.episode_names)
        if resume and not append:
            prefix = [e.name for e in plan[: out.n_episodes]]
            if out.episode_names != prefix:
                raise StoreError(
                    "holds episodes that are not the start of this merge's plan",
                    path=output,
                    hint="resume with the same inputs, order and --keys, or pass --overwrite",
                )
        todo = [e for e in plan if e.name not in done]
        report.episodes_skipped = len(plan) - len(todo)
        total_frames = sum(int(sources[e.source].episode_lengths[e.index]) for e in todo)
        per_frame = _stored_bytes_per_frame(sources, chosen)
        check_free_space(output, int(total_frames * per_frame), what=f"copying {total_frames} frames")
        copier = _EpisodeCopier(
            out, sources, chosen, codecs, settings, differences, record_sources, subset, report
        )
        copier.copy(todo, total_frames, progress, stop)
        report.episodes = out.n_episodes
        if out.n_episodes == 0 and not out.published:
            out.discard()  # nothing to merge: no empty store left behind
        else:
            out.close()
    finally:
        for rb in sources:
            rb.close()
    report.seconds = time.perf_counter() - started
    return report


def _stored_bytes_per_frame(sources: Sequence[ReplayBuffer], keys: Sequence[str]) -> float:
    """The inputs' stored bytes of ``keys`` per frame (a zipped store: its whole file), for the
    free-space check: the chunks are copied as they are."""
    stored = sum(rb.stored_bytes(keys) for rb in sources)
    return stored / max(sum(rb.n_steps for rb in sources), 1)


class _EpisodeCopier:
    """Copies planned episodes into the output, several short ones per commit (:data:`COMMIT_FRAMES`),
    with their sync statistics, provenance and (mixed) settings written by the commit that adds them."""

    def __init__(
        self,
        out: ReplayBuffer,
        sources: list[ReplayBuffer],
        chosen: list[str],
        codecs: dict[str, str],
        settings: list[dict[str, Any] | None],
        differences: list[str],
        record_sources: bool,
        subset: _Subset,
        report: MergeReport,
    ):
        self._out, self._sources, self._chosen, self._codecs = out, sources, chosen, codecs
        self._settings, self._differences, self._record_sources = settings, differences, record_sources
        self._subset, self._report = subset, report
        self._stats: dict[str, Any] = dict(out.attrs.get("sync_episodes", {}))
        self._origin: dict[str, Any] = dict(out.attrs.get("episode_sources", {}))
        self._own_settings: dict[str, Any] = dict(out.attrs.get("episode_sync_settings", {}))
        self._source_stats = [rb.attrs.get("sync_episodes", {}) for rb in sources]
        low_dim = [key for key in chosen if key not in codecs]
        self._readers = [{key: _ChunkReader(rb, key) for key in low_dim} for rb in sources]
        self._writer: EpisodeWriter | None = None
        self._in_writer = 0  # episodes ended in the writer, committed together

    def copy(
        self,
        todo: list[PlannedEpisode],
        total_frames: int,
        progress: ProgressCallback | None,
        stop: StopRequest | None = None,
    ) -> None:
        """Copy ``todo``; a ``stop`` asked for commits the episodes copied so far and raises
        :class:`~feltcli.base.stop_signals.Interrupted` (unless the last one was just copied)."""
        report = self._report
        for n, episode in enumerate(todo):
            if progress:
                progress(MergeProgress(n, len(todo), report.frames_written, total_frames, episode.name))
            if self._writer is None:
                self._writer = self._out.episode_writer(write_in_caller=True)
            writer = self._writer
            last = n == len(todo) - 1
            stopping = False
            try:
                self._append(episode, writer)
                stopping = stop is not None and stop.requested and not last
                if writer.rows_written >= COMMIT_FRAMES or last or stopping:
                    self._commit(writer)
            except BaseException:
                writer.abort()  # the episodes of this commit are dropped whole; the earlier ones stay
                raise
            if stopping and stop is not None:
                stop.check(resumable=True, step=self._out.n_episodes)
        if progress:
            progress(MergeProgress(len(todo), len(todo), report.frames_written, total_frames))

    def _append(self, episode: PlannedEpisode, writer: EpisodeWriter) -> None:
        """The episode's rows (image chunks as they are stored), its end, and what is recorded of it."""
        rb = self._sources[episode.source]
        source_name = rb.episode_names[episode.index]
        sl = rb.episode_slice(episode.index)
        for lo in range(sl.start, sl.stop, BLOCK_ROWS):
            hi = min(lo + BLOCK_ROWS, sl.stop)
            block: dict[str, Any] = {}
            for key in self._chosen:
                if key in self._codecs:
                    block[key] = rb.read_encoded_rows(key, lo, hi)
                else:
                    block[key] = self._readers[episode.source][key].read(lo, hi)
            writer.append(block)
        writer.end_episode(episode.name)
        self._in_writer += 1
        entry = self._source_stats[episode.source].get(source_name)
        if entry is not None:
            self._stats[episode.name] = {**entry, "name": episode.name}
        if self._record_sources:
            self._origin[episode.name] = {"store": str(rb.path), "episode": source_name}
            if self._subset.episodes is not None:  # which of the store's episodes, by number too
                self._origin[episode.name]["index"] = episode.index
        if self._differences:
            self._own_settings[episode.name] = self._settings[episode.source]

    def _commit(self, writer: EpisodeWriter) -> None:
        attrs: dict[str, Any] = {"sync_episodes": self._stats}
        if self._record_sources:
            attrs["episode_sources"] = self._origin
        if self._differences:
            attrs["episode_sync_settings"] = self._own_settings
        writer.commit(attrs={**self._subset.attrs, **attrs})  # merge's own attributes win
        self._report.bytes_copied += writer.bytes_stored
        self._report.episodes_written += self._in_writer
        self._report.frames_written += writer.rows_written
        self._writer, self._in_writer = None, 0


def _open_output(
    output: Path,
    sources: list[ReplayBuffer],
    codecs: dict[str, str],
    settings: list[dict[str, Any] | None],
    differences: list[str],
    identity: dict[str, Any] | None,
    resume: bool,
    overwrite: bool,
    append: bool,
) -> ReplayBuffer:
    """The output store: created, resumed (an interrupted merge, a zip being built) or appended to."""
    image_codec = next(iter(codecs.values()), "jpegxl")
    if resume or append:
        rb = ReplayBuffer.open_unfinished(output)
        if rb is None and output.exists():
            rb = ReplayBuffer.open(output, "a")
        if rb is not None:
            stored = rb.attrs.get(MERGE_ATTR)
            if not append and _norm(stored) != _norm(identity):
                raise StoreError(
                    "was not written by a felt merge of these inputs (order, keys)",
                    path=output,
                    hint="resume with the same command line, or pass --overwrite",
                )
            for key, name in codecs.items():
                if key in rb and _image_codec_name(rb, key) != name:
                    raise StoreError(
                        f"{key} is stored as {_image_codec_name(rb, key)}, the inputs as {name}", path=output
                    )
            return rb
    attrs: dict[str, Any] = {"sync_episodes": {}}
    if identity is not None:
        attrs.update({MERGE_ATTR: identity, "episode_sources": {}})
    if not differences and settings[0] is not None:
        attrs["sync_settings"] = settings[0]
    first = sources[0].attrs
    for name in ("feltcli_image_codec",):
        if name in first:
            attrs[name] = first[name]
    return ReplayBuffer.create(output, overwrite=overwrite, attrs=attrs, image_codec=image_codec)


__all__ = [
    "MergeProgress",
    "MergeReport",
    "PlannedEpisode",
    "merge_stores",
    "plan_episodes",
    "refuse_existing_output",
]
