"""What is in a store's tactile data: `felt inspect STORE --content`, `felt select --drop-flagged`.

Per episode and for the store: frames, contact fraction per pad (the paper's rule, supplement
"Frame Accuracy": a pad is in contact when at least 12 cells exceed 0.20), mean and peak pressure
per pad, and quality flags. Each flag's threshold is a field of :class:`ContentThresholds`
(changeable; the defaults are below). They are defined so that clean real data do not trip them:
cells at a pad's edge that are simply never touched are not dead; a 23 Hz tactile stream matched to
60 fps frames repeats each sample 2-3 times (≈ 50 ms, far under the frozen limit);
Touch-in-the-Wild's recorder scales every contact frame so that its peak cell is exactly 1.0
(only no-contact frames are used for the baseline, only repeats of the *whole* pad count as frozen).

- ``dead-cells`` (store level, listing pad/row/col): a cell below ``dead_below`` in every frame of
  the store while, in at least ``dead_min_frames`` frames, both of its neighbours on one axis of the
  same pad (left and right, or above and below) read above ``dead_neighbour_above``: a hole inside
  contact blobs, i.e. a broken taxel or wire. (A blob edge has a pressed neighbour on one side
  only; a pad's edge cell has no neighbour on one side: neither can be called dead.)
- ``hot-cells``: a cell above ``contact_tau`` in more than ``hot_fraction`` of the frames in which
  its pad is not in contact (at least ``hot_min_frames`` such frames): a shorted taxel. A hot patch
  of 12 cells or more reads as permanent contact and shows as a contact fraction near 1 instead.
- ``frozen-tactile``: one pad's frames bit-identical for more than ``frozen_s`` while it reads
  anything above ``frozen_active_above``: a stuck stream (a pad at rest reading exactly 0 is not).
- ``frozen-rgb``: RGB frames bit-identical for more than ``frozen_s`` (compared as their stored
  chunks where the store keeps one frame per chunk: equal frames have equal lossless chunks).
- ``drift``: the median cell value of a pad's no-contact frames moves by more than ``drift`` from
  the first ``drift_part`` of the episode to the last.
- ``one-sided``: one pad in contact in at least ``one_sided_fraction`` of the frames, the other never.
- ``no-contact``: no frame in contact on either pad.
- ``no-grasp``: the gripper width (when the store has it) never changes by more than
  ``grasp_change_m``.
- ``normalised-tactile``: every contact frame of a pad peaks at the same value (at least
  ``base.contact.NORMALISED_MIN_FRAMES`` of them, peaks within ``NORMALISED_PEAK_SPREAD``): each
  frame was scaled to its own peak, as Touch-in-the-Wild's driver writes it. Not a defect of the
  sensor, but absolute pressure is gone: the energy ratio, mean and peak pressure (and `felt
  latency`'s pressure fit) mean nothing on such data.

Reads only the tactile key, the gripper width, the frame times and (for ``frozen-rgb``) the RGB
chunks, episode by episode in blocks of ``block_rows`` rows: memory is bounded by a block and a
few arrays the size of a pad, whatever the store's size (plus, for ``drift``, one number per
no-contact frame in an episode's first and last fifth).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from feltcli.base.cameras import cameras_with, key_for_camera
from feltcli.base.contact import CONTACT_MIN_CELLS, CONTACT_TAU, pad_contact, pad_view, peak_normalised
from feltcli.base.defaults import (
    DEFAULT_RGB_KEY,
    DEFAULT_TACTILE_KEY,
    GRIPPER_KEY,
    PAD_SHAPE,
    TACTILE_SHAPE,
    TIMESTAMP_KEY,
)
from feltcli.base.errors import ConfigError
from feltcli.base.plurals import counted
from feltcli.base.settings import field_names, reject_unknown
from feltcli.lerobot.readers import Readable, open_readable
from feltcli.store.replay_buffer import ReplayBuffer

STORE_FLAGS = ("dead-cells",)
EPISODE_FLAGS = (
    "hot-cells",
    "frozen-tactile",
    "frozen-rgb",
    "drift",
    "one-sided",
    "no-contact",
    "no-grasp",
    "normalised-tactile",
)
FLAGS = STORE_FLAGS + EPISODE_FLAGS
PADS = 2


PAD_CELLS = PAD_SHAPE[0] * PAD_SHAPE[1]

_AT_LEAST_0 = ("≥ 0", lambda v: v >= 0)
_FRACTION = ("in [0, 1]", lambda v: 0 <= v <= 1)
_COUNT = ("≥ 1", lambda v: v >= 1)
_POSITIVE = ("> 0", lambda v: v > 0)
THRESHOLD_RANGES: dict[str, tuple[str, Callable[[float], bool]]] = {
    "contact_tau": _AT_LEAST_0,
    "contact_min_cells": (f"1..{PAD_CELLS} (a pad's cells)", lambda v: 1 <= v <= PAD_CELLS),
    "dead_below": _AT_LEAST_0,
    "dead_neighbour_above": _AT_LEAST_0,
    "dead_min_frames": _COUNT,
    "hot_fraction": _FRACTION,
    "hot_min_frames": _COUNT,
    "frozen_s": _POSITIVE,
    "frozen_active_above": _AT_LEAST_0,
    "drift": _AT_LEAST_0,
    "drift_part": ("in (0, 0.5]", lambda v: 0 < v <= 0.5),
    "one_sided_fraction": _FRACTION,
    "grasp_change_m": _AT_LEAST_0,
    "assumed_fps": _POSITIVE,
    "block_rows": _COUNT,
}
"""Each threshold's valid values (the text says which): a fraction of frames is at most 1, a
count at least 1, a tactile value or a change at least 0 (NaN is none of them)."""


@dataclass(frozen=True)
class ContentThresholds:
    """Every threshold of the content flags (see the module docstring for what each decides)."""

    contact_tau: float = CONTACT_TAU  # paper, supplement "Frame Accuracy"
    contact_min_cells: int = CONTACT_MIN_CELLS  # paper, supplement "Frame Accuracy"
    dead_below: float = 0.02
    dead_neighbour_above: float = 0.3
    dead_min_frames: int = 20
    hot_fraction: float = 0.5
    hot_min_frames: int = 30
    frozen_s: float = 0.5
    frozen_active_above: float = 0.02
    drift: float = 0.05
    drift_part: float = 0.2
    one_sided_fraction: float = 0.10
    grasp_change_m: float = 0.005
    assumed_fps: float = 60.0  # frame rate of a store without a timestamp key
    block_rows: int = 4096

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> ContentThresholds:
        """Defaults with ``values`` over them (``--threshold NAME=VALUE``); unknown names refused."""
        reject_unknown(values, field_names(cls), what="content thresholds")
        kinds = {f.name: f.type for f in dataclasses.fields(cls)}
        parsed = {}
        for name, value in values.items():
            try:
                parsed[name] = int(value) if kinds[name] == "int" else float(value)
            except (TypeError, ValueError):
                raise ConfigError(f"threshold {name} must be a number, got {value!r}") from None
        return cls(**parsed).validate()

    def validate(self) -> ContentThresholds:
        """Refuses, by name, every threshold outside its :data:`THRESHOLD_RANGES` range."""
        bad = [
            f"{name} must be {text}, got {getattr(self, name)}"
            for name, (text, holds) in THRESHOLD_RANGES.items()
            if not holds(getattr(self, name))
        ]
        if bad:
            raise ConfigError(f"threshold {'; '.join(bad)}", hint="see docs/view.md for what each decides")
        return self


def split_pads(tactile: np.ndarray) -> np.ndarray:
    """``(F, 12, 64)`` → ``(F, 2, 12, 32)``: pad 0 left, pad 1 right (base.contact's view, pad axis first)."""
    return pad_view(tactile).transpose(0, 2, 1, 3)


class RunLength:
    """The longest stretch of repeated frames that counts (``active``), followed across blocks."""

    def __init__(self) -> None:
        self.longest_s = 0.0
        self._start_t: float | None = None  # start of the run the last block ended in
        self._active = False

    def update(self, same: np.ndarray, active: np.ndarray, times: np.ndarray) -> None:
        """``same[f]``: frame f equals the one before it (frame 0: the last of the previous block);
        ``active[f]``: frame f's run counts; ``times``: the frames' times (s)."""
        if not len(same):
            return
        starts = np.flatnonzero(~same)
        start_t, counts = list(times[starts]), list(active[starts])
        ends = list(starts[1:] - 1) + ([len(same) - 1] if len(starts) else [])
        if same[0] and self._start_t is not None:  # the previous block's last run goes on
            start_t.insert(0, self._start_t)
            counts.insert(0, self._active)
            ends.insert(0, starts[0] - 1 if len(starts) else len(same) - 1)
        durations = times[np.asarray(ends, dtype=np.int64)] - np.asarray(start_t)
        counted = durations[np.asarray(counts, dtype=bool)]
        if counted.size:
            self.longest_s = max(self.longest_s, float(counted.max()))
        self._start_t, self._active = float(start_t[-1]), bool(counts[-1])


class DeadCellScan:
    """Store-wide: each cell's highest value and the frames in which it sits between pressed cells."""

    def __init__(self, t: ContentThresholds):
        self.t = t
        self.peak = np.full((PADS, *PAD_SHAPE), -np.inf, dtype=np.float32)
        self.surrounded = np.zeros((PADS, *PAD_SHAPE), dtype=np.int64)

    def update(self, pads: np.ndarray) -> None:
        if not len(pads):
            return
        self.peak = np.maximum(self.peak, pads.max(axis=0))
        pressed = pads > self.t.dead_neighbour_above
        between = np.zeros_like(pressed)
        between[..., 1:-1] |= pressed[..., :-2] & pressed[..., 2:]  # left and right, inside the pad
        between[..., 1:-1, :] |= pressed[..., :-2, :] & pressed[..., 2:, :]  # above and below
        self.surrounded += between.sum(axis=0)

    def cells(self) -> list[list[int]]:
        dead = (self.peak < self.t.dead_below) & (self.surrounded >= self.t.dead_min_frames)
        return [[int(p), int(r), int(c)] for p, r, c in np.argwhere(dead)]


@dataclass
class EpisodeContent:
    """The numbers and flags of one episode."""

    index: int
    name: str
    frames: int
    contact_fraction: list[float]  # left, right
    mean_pressure: list[float]
    peak_pressure: list[float]
    flags: list[str] = field(default_factory=list)
    notes: dict[str, str] = field(default_factory=dict)  # flag -> what tripped it

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class EpisodeScan:
    """One episode's running sums, fed block by block; :meth:`finish` gives its content and flags."""

    def __init__(self, index: int, name: str, n_frames: int, t: ContentThresholds):
        self.index, self.name, self.n, self.t = index, name, n_frames, t
        self.seen = 0
        self.contact = np.zeros(PADS, dtype=np.int64)
        self.total = np.zeros(PADS, dtype=np.float64)
        self.peak = np.zeros(PADS, dtype=np.float64)
        # the lowest and highest peak of a contact frame: left pad, right pad, the frame (both pads)
        self.contact_peak_low = np.full(PADS + 1, np.inf)
        self.contact_peak_high = np.full(PADS + 1, -np.inf)
        self.contact_frames = 0  # frames with either pad in contact
        self.quiet = np.zeros(PADS, dtype=np.int64)
        self.quiet_above = np.zeros((PADS, *PAD_SHAPE), dtype=np.int64)
        self.frozen = [RunLength() for _ in range(PADS)]
        self.frozen_rgb = RunLength()
        self.last: np.ndarray | None = None
        part = max(1, int(round(n_frames * t.drift_part)))
        self.first_rows, self.last_rows = part, n_frames - part
        self.baseline: dict[str, list[list[np.ndarray]]] = {"first": [[], []], "last": [[], []]}
        self.width_range: list[float] | None = None

    def tactile(self, rows: np.ndarray, times: np.ndarray) -> None:
        pads = split_pads(rows)
        n = len(pads)
        contact = pad_contact(rows, self.t.contact_tau, self.t.contact_min_cells)
        self.contact += contact.sum(axis=0)
        self.total += pads.sum(axis=(2, 3), dtype=np.float64).sum(axis=0)
        if n:
            self.peak = np.maximum(self.peak, pads.max(axis=(0, 2, 3)))
            peaks = pads.max(axis=(2, 3))  # (F, 2)
            touching = np.column_stack([contact, contact.any(axis=1)])  # (F, 3)
            peaks = np.column_stack([peaks, peaks.max(axis=1)])
            self.contact_peak_low = np.minimum(
                self.contact_peak_low, np.where(touching, peaks, np.inf).min(axis=0)
            )
            self.contact_peak_high = np.maximum(
                self.contact_peak_high, np.where(touching, peaks, -np.inf).max(axis=0)
            )
            self.contact_frames += int(touching[:, PADS].sum())
        quiet = ~contact
        self.quiet += quiet.sum(axis=0)
        above = pads > self.t.contact_tau
        self.quiet_above += np.einsum("fp,fprc->prc", quiet.astype(np.int64), above.astype(np.int64))
        previous = pads[:1] if self.last is None else self.last[None]
        same = np.all(pads == np.concatenate([previous, pads[:-1]]), axis=(2, 3))  # (F, 2)
        if self.last is None:
            same[0] = False
        active = pads.max(axis=(2, 3)) > self.t.frozen_active_above
        for p in range(PADS):
            self.frozen[p].update(same[:, p], active[:, p], times)
        self.last = pads[-1].copy() if n else self.last
        self._baseline(pads, quiet)
        self.seen += n

    def _baseline(self, pads: np.ndarray, quiet: np.ndarray) -> None:
        rows = np.arange(self.seen, self.seen + len(pads))
        medians = np.median(pads.reshape(len(pads), PADS, -1), axis=2)  # (F, 2)
        for part, where in (("first", rows < self.first_rows), ("last", rows >= self.last_rows)):
            for p in range(PADS):
                chosen = where & quiet[:, p]
                if chosen.any():
                    self.baseline[part][p].append(medians[chosen, p])

    def rgb(self, same: np.ndarray, times: np.ndarray) -> None:
        self.frozen_rgb.update(same, np.ones(len(same), dtype=bool), times)

    def gripper(self, widths: np.ndarray) -> None:
        if widths.size:
            lo, hi = float(np.nanmin(widths)), float(np.nanmax(widths))
            old = self.width_range or [lo, hi]
            self.width_range = [min(old[0], lo), max(old[1], hi)]

    def finish(self) -> EpisodeContent:
        n = max(self.n, 1)
        cells = PAD_SHAPE[0] * PAD_SHAPE[1]
        content = EpisodeContent(
            self.index,
            self.name,
            self.n,
            [round(float(c) / n, 6) for c in self.contact],
            [round(float(s) / (n * cells), 6) for s in self.total],
            [round(float(p), 6) for p in self.peak],
        )
        for flag, note in self._flags().items():
            content.flags.append(flag)
            content.notes[flag] = note
        return content

    def _flags(self) -> dict[str, str]:
        t, flags = self.t, {}
        judged = self.quiet >= t.hot_min_frames
        share = self.quiet_above / np.maximum(self.quiet, 1)[:, None, None]
        hot = np.argwhere((share > t.hot_fraction) & judged[:, None, None])
        if len(hot):
            # every one named: they are few (contact_min_cells hot at once put the pad in contact)
            cells = ", ".join(f"pad {p} row {r} col {c}" for p, r, c in hot)
            flags["hot-cells"] = f"{counted(len(hot), 'cell')}: {cells}"
        frozen = [f.longest_s for f in self.frozen]
        if max(frozen) > t.frozen_s:
            pad = int(np.argmax(frozen))
            flags["frozen-tactile"] = f"{('left', 'right')[pad]} pad unchanged for {frozen[pad]:.2f} s"
        if self.frozen_rgb.longest_s > t.frozen_s:
            flags["frozen-rgb"] = f"frames unchanged for {self.frozen_rgb.longest_s:.2f} s"
        moves = self._baseline_moves()
        if moves and max(abs(m) for m in moves) > t.drift:
            pad = int(np.argmax([abs(m) for m in moves]))
            flags["drift"] = f"{('left', 'right')[pad]} pad baseline moved {moves[pad]:+.3f}"
        fraction = self.contact / max(self.n, 1)
        for p in range(PADS):
            if fraction[p] >= t.one_sided_fraction and self.contact[1 - p] == 0:
                flags["one-sided"] = f"only the {('left', 'right')[p]} pad touches ({fraction[p]:.0%})"
        if not self.contact.any():
            flags["no-contact"] = "no frame in contact on either pad"
        normalised = self._normalised()
        if normalised:
            flags["normalised-tactile"] = (
                f"every contact frame {normalised}: scaled frame by frame (Touch-in-the-Wild's driver), "
                "so energy ratio and pressure figures mean nothing"
            )
        if self.width_range is not None and self.width_range[1] - self.width_range[0] <= t.grasp_change_m:
            change = (self.width_range[1] - self.width_range[0]) * 1000
            flags["no-grasp"] = f"gripper width changes by {change:.1f} mm"
        return flags

    def _normalised(self) -> str:
        """Which contact frames peak at one value ('' when none do): each pad's, or both pads' together."""
        low, high = self.contact_peak_low, self.contact_peak_high
        counts = [int(self.contact[0]), int(self.contact[1]), self.contact_frames]
        scaled = [i for i in range(PADS + 1) if peak_normalised(low[i], high[i], counts[i])]
        pads = [("left", "right")[i] for i in scaled if i < PADS]
        if pads:
            which = " and ".join(pads) + (" pads" if len(pads) > 1 else " pad")
            return f"of the {which} peaks at {float(high[scaled].max()):.3f}"
        return f"peaks at {float(high[PADS]):.3f} (both pads scaled together)" if scaled else ""

    def _baseline_moves(self) -> list[float]:
        moves = []
        for p in range(PADS):
            first, last = self.baseline["first"][p], self.baseline["last"][p]
            if first and last:
                moves.append(float(np.median(np.concatenate(last)) - np.median(np.concatenate(first))))
            else:
                moves.append(0.0)
        return moves


@dataclass
class ContentReport:
    """`felt inspect --content`: per episode, for the store, and the store-level flags."""

    path: str
    key: str
    thresholds: ContentThresholds
    episodes: list[EpisodeContent]
    dead_cells: list[list[int]]
    seconds: float = 0.0

    @property
    def store_flags(self) -> list[str]:
        return ["dead-cells"] if self.dead_cells else []

    @property
    def flagged(self) -> list[EpisodeContent]:
        return [e for e in self.episodes if e.flags]

    def store_summary(self) -> dict[str, Any]:
        frames = sum(e.frames for e in self.episodes)
        weights = np.array([e.frames for e in self.episodes], dtype=np.float64)

        def mean_of(name: str) -> list[float]:
            if not frames:
                return [0.0, 0.0]
            values = np.array([getattr(e, name) for e in self.episodes])
            return [round(float(v), 6) for v in weights @ values / frames]

        peaks = np.array([e.peak_pressure for e in self.episodes]) if self.episodes else np.zeros((1, 2))
        return {
            "frames": frames,
            "contact_fraction": mean_of("contact_fraction"),
            "mean_pressure": mean_of("mean_pressure"),
            "peak_pressure": [round(float(p), 6) for p in peaks.max(axis=0)],
        }

    def to_dict(self) -> dict[str, Any]:
        """The issue's ``"content"`` entry (pad 0 = left), with the thresholds and the store's numbers."""
        return {
            "key": self.key,
            "episodes": [e.to_dict() for e in self.episodes],
            "store": self.store_summary(),
            "store_flags": self.store_flags,
            "dead_cells": self.dead_cells,
            "thresholds": dataclasses.asdict(self.thresholds),
        }

    def exit_code(self, strict: bool) -> int:
        """1 with ``strict`` when any episode (or the store) is flagged, else 0."""
        return 1 if strict and (self.flagged or self.store_flags) else 0

    def episodes_with(self, flags: Sequence[str]) -> list[int]:
        """Indices of the episodes that carry any of ``flags``."""
        unknown = sorted(set(flags) - set(EPISODE_FLAGS))
        if unknown:
            store_level = [f for f in unknown if f in STORE_FLAGS]
            hint = f"episode flags: {', '.join(EPISODE_FLAGS)}"
            if store_level:
                hint = f"{', '.join(store_level)} is a store-level flag (no episode to drop); " + hint
            raise ConfigError(f"unknown episode flag {', '.join(unknown)}", hint=hint)
        return [e.index for e in self.episodes if set(e.flags) & set(flags)]


ContentProgress = Callable[[int, int], None]  # (episodes done, episodes)


class _RgbRepeats:
    """Which RGB frames equal the frame before them, read as cheaply as the store allows: stored
    one frame per chunk, equal frames have equal chunks (lossless codecs are deterministic), so only
    chunk files of equal size are read and compared; otherwise the frames are decoded."""

    def __init__(self, store: Readable, key: str):
        self.store, self.key = store, key
        self.encoded = isinstance(store, ReplayBuffer) and store.chunk_rows(key) == 1
        self._last: Any = None

    def reset(self) -> None:
        self._last = None

    def same(self, lo: int, hi: int) -> np.ndarray:
        if self.encoded:
            rows = self.store.read_encoded_rows(self.key, lo, hi)
            items = list(rows.files) if rows.files is not None else list(rows.chunks)
            previous = [self._last, *items[:-1]]
            same = np.array([self._equal_chunks(a, b) for a, b in zip(previous, items, strict=True)])
            self._last = items[-1] if items else self._last
            return same.astype(bool)
        frames = self.store.read(self.key, lo, hi)
        previous = frames[:1] if self._last is None else self._last[None]
        same = np.all(frames == np.concatenate([previous, frames[:-1]]), axis=tuple(range(1, frames.ndim)))
        if self._last is None:
            same[0] = False
        self._last = frames[-1].copy()
        return same

    @staticmethod
    def _equal_chunks(a: str | bytes | None, b: str | bytes) -> bool:
        if a is None:
            return False
        if isinstance(a, bytes):
            return a == b
        try:
            if os.path.getsize(a) != os.path.getsize(b):
                return False
            return Path(a).read_bytes() == Path(b).read_bytes()
        except FileNotFoundError:  # a chunk never written holds the fill value
            return not os.path.exists(a) and not os.path.exists(b)


def _scan_episode(
    store: Readable,
    index: int,
    t: ContentThresholds,
    key: str,
    rgb: _RgbRepeats | None,
    dead: DeadCellScan,
    gripper_key: str = GRIPPER_KEY,
) -> EpisodeContent:
    sl = store.episode_slice(index)
    scan = EpisodeScan(index, store.episode_names[index], sl.stop - sl.start, t)
    has_times, has_gripper = TIMESTAMP_KEY in store, gripper_key in store
    if rgb is not None:
        rgb.reset()
    for lo in range(sl.start, sl.stop, t.block_rows):
        hi = min(lo + t.block_rows, sl.stop)
        times = (
            store.read(TIMESTAMP_KEY, lo, hi).astype(np.float64).reshape(-1)
            if has_times
            else np.arange(lo - sl.start, hi - sl.start, dtype=np.float64) / t.assumed_fps
        )
        rows = store.read(key, lo, hi)
        scan.tactile(rows, times)
        dead.update(split_pads(rows))
        if has_gripper:
            scan.gripper(store.read(gripper_key, lo, hi).astype(np.float64).reshape(-1))
        if rgb is not None:
            scan.rgb(rgb.same(lo, hi), times)
    return scan.finish()


def content_report(
    path: str | os.PathLike[str] | Readable,
    thresholds: ContentThresholds = ContentThresholds(),
    *,
    key: str = DEFAULT_TACTILE_KEY,
    rgb_key: str | None = DEFAULT_RGB_KEY,
    gripper_key: str = GRIPPER_KEY,
    progress: ContentProgress | None = None,
) -> ContentReport:
    """The content of the store or LeRobot dataset at ``path`` (or an opened one; left open):
    numbers and flags per episode, and the store's dead cells. ``rgb_key=None`` skips ``frozen-rgb``;
    ``gripper_key`` is the width ``no-grasp`` reads (when the store has it)."""
    started = time.perf_counter()
    thresholds = thresholds.validate()
    store = open_readable(path) if isinstance(path, (str, os.PathLike)) else path
    try:
        if key not in store:
            raise ConfigError(
                f"has no tactile key {key!r}", path=store.path, hint=f"keys: {', '.join(store.keys())}"
            )
        if tuple(store.row_shape(key)) != TACTILE_SHAPE:
            raise ConfigError(
                f"{key} rows are {store.row_shape(key)}, not tactile frames {TACTILE_SHAPE}", path=store.path
            )
        rgb = _RgbRepeats(store, rgb_key) if rgb_key is not None and rgb_key in store else None
        dead = DeadCellScan(thresholds)
        episodes = []
        for index in range(store.n_episodes):
            episodes.append(_scan_episode(store, index, thresholds, key, rgb, dead, gripper_key))
            if progress:
                progress(index + 1, store.n_episodes)
        report = ContentReport(str(store.path), key, thresholds, episodes, dead.cells())
    finally:
        if isinstance(path, (str, os.PathLike)):
            store.close()
    report.seconds = time.perf_counter() - started
    return report


def camera_content_reports(
    path: str | os.PathLike[str] | Readable,
    thresholds: ContentThresholds = ContentThresholds(),
    *,
    progress: ContentProgress | None = None,
) -> list[ContentReport]:
    """The content of every wrist camera's tactile key (``camera{i}_tactile``, with its own
    ``camera{i}_rgb`` and gripper ``robot{i}_gripper_width``); a store with one camera (or none) is
    :func:`content_report`'s single report of ``camera0_tactile``."""
    store = open_readable(path) if isinstance(path, (str, os.PathLike)) else path
    try:
        cameras = cameras_with(store.keys(), "tactile")
        if len(cameras) <= 1:
            return [content_report(store, thresholds, progress=progress)]
        return [
            content_report(
                store,
                thresholds,
                key=key_for_camera(DEFAULT_TACTILE_KEY, c),
                rgb_key=key_for_camera(DEFAULT_RGB_KEY, c),
                gripper_key=key_for_camera(GRIPPER_KEY, c),
                progress=progress,
            )
            for c in cameras
        ]
    finally:
        if isinstance(path, (str, os.PathLike)):
            store.close()


def flag_filter(
    flags: Sequence[str], thresholds: ContentThresholds = ContentThresholds()
) -> Callable[[ReplayBuffer], dict[str, list[int]]]:
    """`felt select --drop-flagged`: for an opened store, the episodes each of ``flags`` marks, by its
    content report with ``thresholds`` (:func:`feltcli.store.select.select_episodes` calls it once);
    an unknown or store-level flag is refused then. With several cameras an episode a flag marks
    on any camera's tactile is marked."""

    def flagged(rb: ReplayBuffer) -> dict[str, list[int]]:
        reports = camera_content_reports(rb, thresholds)
        return {
            flag: sorted({e for report in reports for e in report.episodes_with([flag])}) for flag in flags
        }

    return flagged


__all__ = [
    "EPISODE_FLAGS",
    "FLAGS",
    "STORE_FLAGS",
    "ContentReport",
    "ContentThresholds",
    "EpisodeContent",
    "EpisodeScan",
    "camera_content_reports",
    "content_report",
    "flag_filter",
]
