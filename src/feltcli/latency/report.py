"""What `felt latency` reports, its JSON form (the issue-25 schema), and reading it back for sync.

``LatencyReport.to_dict()`` is exactly::

    {"reference": "robot",
     "rgb_latency_s": {"estimate": x, "ci95": [lo, hi], "episodes_used": n},
     "tactile_latency_s": {...same...},
     "configured": {"rgb": .., "tactile": .., "robot": ..},
     "episodes": [{"name": .., "status": "ok"|"undetermined", "reason": .., "rgb_latency_s": x|null,
                   "tactile_latency_s": x|null, "confidence": ..}]}

plus ONE more key, ``"detail"`` (:meth:`LatencyReport.detail`, docs/latency.md) — and, for a
bimanual take only, ``"cameras"``: ``{"camera1": <that camera's report, this same form>, …}``
(the top level is camera0's). ``"detail"`` holds the suggested sync
flags, the RGB estimates pooled by clock family with the flag each asks for, each pad's latency
and whether the pads differ, and per episode its clock, shared streams and pad fits.
(``estimate`` and ``ci95`` are null for a stream no episode determined). The top-level RGB estimate
pools the episodes timed at reception only: it is what ``--rgb-latency`` sets. The file `--json`
writes adds felt's usual ``"felt"`` entry (command, version); :func:`read_latencies` accepts both.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from feltcli.base.errors import InputError
from feltcli.latency.estimate import (
    NO_CONTACT,
    PadDifference,
    Pooled,
    branch_disagreement,
    noise_pool,
    pad_difference,
    pads_differ,
    pool_latencies,
)
from feltcli.latency.search import LagFit

STREAMS = ("rgb", "tactile")
SYNC_FLAGS = {"rgb": "--rgb-latency", "tactile": "--tactile-latency"}
CLOCK_FAMILIES = ("receive", "timecode", "qr")
"""How RGB estimates are pooled: frames timed at reception (``timestamps``, ``meta``: the estimate is
sync's RGB latency) apart from each capture clock (``timecode``, ``qr``: sync subtracts no RGB
latency; the estimate is the residual offset of the video clock, corrected by that clock's own
setting). Estimates of different families are never averaged together: they measure different
things."""


@dataclass(frozen=True)
class ClockSetting:
    """The `felt sync` setting that corrects one clock family, by its two names."""

    flag: str  # the `felt sync` flag: --camera-clock-offset
    key: str  # the SyncSettings field and meta.json key: camera_clock_offset_s


CLOCK_SETTINGS = {
    "receive": ClockSetting(flag="--rgb-latency", key="rgb_latency_s"),
    "timecode": ClockSetting(flag="--camera-clock-offset", key="camera_clock_offset_s"),
    "qr": ClockSetting(flag="--qr-latency", key="qr_latency_s"),
}
"""The setting that corrects each family."""


def clock_family(clock: str) -> str:
    """``receive``, ``timecode`` or ``qr`` for a frame clock name ('' when none was read)."""
    if clock in ("timestamps", "meta"):
        return "receive"
    return clock if clock in ("timecode", "qr") else ""


@dataclass(frozen=True)
class RgbClock:
    """How `felt sync` times one episode's frames, and so what its RGB estimate L corrects.

    Sync's corrected frame time is ``clock time − applied_rgb_s``; the estimate L makes ``clock time
    − L`` agree with the robot log, so sync is off by ``L − applied_rgb_s``. For a receive clock the
    fix is ``--rgb-latency L``. A capture clock adds its setting to the frame times (timecode: the
    camera clock offset; QR: the QR latency), so the fix is that setting ``− (L − applied_rgb_s)``.
    """

    name: str  # timestamps | meta | timecode | qr
    applied_rgb_s: float  # the RGB latency sync subtracts (0 for a capture clock unless meta.json sets one)
    setting_s: float  # receive: the configured RGB latency; timecode: the offset; qr: the QR latency
    set_in_meta: bool  # the episode's meta.json sets the corrected value: a flag does not reach it

    @property
    def family(self) -> str:
        return clock_family(self.name)

    @property
    def flag(self) -> str:
        return CLOCK_SETTINGS[self.family].flag

    def corrected(self, latency_s: float) -> float:
        """The value of :attr:`flag` that makes sync agree with the robot log for this episode."""
        if self.family == "receive":
            return latency_s
        return self.setting_s - (latency_s - self.applied_rgb_s)


@dataclass(frozen=True)
class EpisodeLatency:
    """One episode's fits: RGB, tactile (what both pads feel) and each pad on its own. ``ok`` when
    RGB or tactile was determined; the reason then says why the other one was not."""

    name: str
    rgb: LagFit
    tactile: LagFit
    left: LagFit = LagFit.undetermined("not measured")
    right: LagFit = LagFit.undetermined("not measured")
    clock: RgbClock | None = None  # None when the episode could not be read
    shared_streams: tuple[str, ...] = ()  # "tactile" / "robot" cut from the session's streams
    tactile_applied_s: float | None = None  # the tactile latency sync applies (None: not read)
    tactile_set_in_meta: bool = False  # the episode's meta.json sets it: a flag does not reach it

    @property
    def status(self) -> str:
        return "ok" if "ok" in (self.rgb.status, self.tactile.status) else "undetermined"

    @property
    def reason(self) -> str:
        if self.rgb.reason == self.tactile.reason and self.rgb.reason:
            return self.rgb.reason  # e.g. the file could not be read, or nothing moved
        fits = (("rgb", self.rgb), ("tactile", self.tactile))
        return "; ".join(f"{name}: {fit.reason}" for name, fit in fits if fit.reason)

    @property
    def confidence(self) -> float:
        """The lower confidence of the determined streams (0 when none was determined)."""
        fits = [f.confidence for f in (self.rgb, self.tactile) if f.status == "ok"]
        return min(fits) if fits else 0.0

    @property
    def pads(self) -> PadDifference | None:
        return pad_difference(self.left, self.right)

    @property
    def dead_pad(self) -> str | None:
        """The pad that felt nothing while the other did (``"left"``/``"right"``), or None."""
        for pad, fit, other in (("left", self.left, self.right), ("right", self.right, self.left)):
            if fit.reason == NO_CONTACT and other.status == "ok":
                return pad
        return None

    @property
    def rgb_correction_s(self) -> float | None:
        """The value of the clock's flag that this episode's RGB estimate asks for."""
        if self.rgb.status != "ok" or self.clock is None or self.rgb.latency_s is None:
            return None
        return self.clock.corrected(self.rgb.latency_s)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "status": self.status,
            "reason": self.reason,
            "rgb_latency_s": self.rgb.latency_s if self.rgb.status == "ok" else None,
            "tactile_latency_s": self.tactile.latency_s if self.tactile.status == "ok" else None,
            "confidence": round(self.confidence, 4),
        }

    def detail(self) -> dict[str, Any]:
        """What the issue's schema has no key for (the report's ``"detail"``, docs/latency.md)."""
        pads = self.pads

        def fit(f: LagFit) -> dict[str, Any]:
            if f.status != "ok":
                return {"latency_s": None, "standard_error_s": None, "reason": f.reason}
            return {"latency_s": f.latency_s, "standard_error_s": f.standard_error_s, "reason": ""}

        clock = self.clock
        return {
            "name": self.name,
            "clock": None if clock is None else clock.name,
            "shared_streams": list(self.shared_streams),
            "rgb_applied_s": None if clock is None else clock.applied_rgb_s,
            "rgb_standard_error_s": self.rgb.standard_error_s if self.rgb.status == "ok" else None,
            "tactile_standard_error_s": self.tactile.standard_error_s
            if self.tactile.status == "ok"
            else None,
            # what the samples can resolve, already inside the standard errors (LagFit.resolved)
            "rgb_resolution_s": self.rgb.resolution_s if self.rgb.status == "ok" else None,
            "tactile_resolution_s": self.tactile.resolution_s if self.tactile.status == "ok" else None,
            "suggest": None
            if self.rgb_correction_s is None or clock is None
            else {"flag": clock.flag, "value": self.rgb_correction_s, "set_in_meta": clock.set_in_meta},
            "left_pad": fit(self.left),
            "right_pad": fit(self.right),
            "right_minus_left_s": None if pads is None else pads.difference_s,
            "right_minus_left_standard_error_s": None if pads is None else pads.standard_error_s,
            "pads_differ": None if pads is None else pads.differ,
            "dead_pad": self.dead_pad,
        }


@dataclass(frozen=True)
class AppliedLatency:
    """What `felt sync` applies, over the episodes one pooled estimate comes from: the estimate is
    compared with this, not with the command's setting, which meta.json overrides per episode."""

    mean_s: float  # the applied latencies' mean (each episode's, equal weights)
    distinct: int  # how many different values were applied
    set_in_meta: int  # episodes whose meta.json sets the latency
    episodes: int


@dataclass(frozen=True)
class ClockPool:
    """The RGB estimates of one clock family, pooled: L itself and the flag value it asks for."""

    family: str
    clocks: tuple[str, ...]  # the frame clocks of its episodes
    latency: Pooled  # L (for a capture clock: the residual offset of the video clock)
    value: Pooled  # the value of :attr:`setting` that makes sync agree with the robot log
    set_in_meta: int  # episodes whose meta.json sets that value (the flag does not reach them)

    @property
    def setting(self) -> ClockSetting:
        """The setting :attr:`value` is for: its `felt sync` flag and its meta.json key."""
        return CLOCK_SETTINGS[self.family]

    @property
    def flag(self) -> str:
        return self.setting.flag

    def to_dict(self) -> dict[str, Any]:
        return {
            "clocks": list(self.clocks),
            "latency_s": _pooled_dict(self.latency),
            "flag": self.flag,
            "value": _pooled_dict(self.value),
            "set_in_meta": self.set_in_meta,
        }


def _pooled_dict(p: Pooled) -> dict[str, Any]:
    return {
        "estimate": p.estimate_s,
        "ci95": None if p.ci95_s is None else list(p.ci95_s),
        "episodes_used": p.episodes_used,
    }


def _pool_fits(fits: list[LagFit]) -> Pooled:
    ok = [f for f in fits if f.status == "ok" and f.latency_s is not None]
    return pool_latencies([f.latency_s or 0.0 for f in ok], [f.standard_error_s or 0.0 for f in ok])


def _tactile_undetermined(episode: EpisodeLatency, reason: str) -> EpisodeLatency:
    fit = episode.tactile
    if fit.status != "ok":
        return episode
    undetermined = LagFit.undetermined(reason, confidence=fit.confidence, explained=fit.explained)
    return replace(episode, tactile=undetermined)


def _clock_pool(family: str, episodes: list[EpisodeLatency]) -> ClockPool:
    mine = [
        (e, e.clock, e.rgb_correction_s)
        for e in episodes
        if e.clock is not None and e.clock.family == family and e.rgb_correction_s is not None
    ]
    se = [e.rgb.standard_error_s or 0.0 for e, _, _ in mine]
    latencies = [e.rgb.latency_s or 0.0 for e, _, _ in mine]
    # an RGB latency is at least 0; a capture clock's residual offset, and a camera clock offset,
    # have either sign; a QR latency is at least 0 again
    latency = pool_latencies(latencies, se, floor_s=0.0 if family == "receive" else None)
    value = pool_latencies([v or 0.0 for _, _, v in mine], se, floor_s=None if family == "timecode" else 0.0)
    clocks = tuple(sorted({c.name for _, c, _ in mine if c is not None}))
    in_meta = sum(1 for _, c, _ in mine if c is not None and c.set_in_meta)
    return ClockPool(family, clocks, latency, value, in_meta)


@dataclass(frozen=True)
class LatencyReport:
    configured: dict[str, float]  # rgb, tactile, robot: the command's latencies (meta.json aside)
    episodes: list[EpisodeLatency]
    pooled: dict[str, Pooled]  # rgb (receive clocks only, what --rgb-latency sets), tactile
    seconds: float = 0.0
    pads: dict[str, Pooled] = field(default_factory=dict)  # left, right, right_minus_left
    rgb_clocks: dict[str, ClockPool] = field(default_factory=dict)  # by clock family, those with episodes
    cameras: dict[str, LatencyReport] = field(default_factory=dict)  # camera1..: each its own report

    @classmethod
    def pool(
        cls, configured: dict[str, float], episodes: list[EpisodeLatency], seconds: float = 0.0
    ) -> LatencyReport:
        """Pool the ``ok`` fits: RGB per clock family (the top-level RGB estimate is the receive
        clocks'), tactile over every episode, each pad, and right − left over the episodes where
        both pads were determined (paired, signed)."""
        rgb_clocks = {
            family: _clock_pool(family, episodes)
            for family in CLOCK_FAMILIES
            if any(e.clock is not None and e.clock.family == family for e in episodes)
        }
        receive = rgb_clocks.get("receive")
        tactile = _pool_fits([e.tactile for e in episodes])
        fits = [e.tactile for e in episodes]
        disagreement = branch_disagreement(fits, noise_pool(fits))
        if disagreement:  # every episode's tactile fit is then no measurement: each says why
            episodes = [_tactile_undetermined(e, disagreement) for e in episodes]
            tactile = Pooled(None, None, 0)
        differences = [d for d in (e.pads for e in episodes) if d is not None]
        return cls(
            configured=configured,
            episodes=episodes,
            pooled={
                "rgb": receive.latency if receive is not None else Pooled(None, None, 0),
                "tactile": tactile,
            },
            seconds=seconds,
            pads={
                "left": _pool_fits([e.left for e in episodes]),
                "right": _pool_fits([e.right for e in episodes]),
                "right_minus_left": pool_latencies(
                    [d.difference_s for d in differences],
                    [d.standard_error_s for d in differences],
                    floor_s=None,
                ),
            },
            rgb_clocks=rgb_clocks,
        )

    def applied(self, stream: str) -> AppliedLatency | None:
        """What sync applies (``rgb``, ``tactile``) over the episodes whose estimate is pooled for
        ``stream`` (``rgb``: those timed at reception); None when there are none."""
        values: list[tuple[float, bool]] = []
        for e in self.episodes:
            if stream == "rgb":
                clock = e.clock
                if e.rgb.status == "ok" and clock is not None and clock.family == "receive":
                    values.append((clock.applied_rgb_s, clock.set_in_meta))
            elif e.tactile.status == "ok":
                applied = self.configured[stream] if e.tactile_applied_s is None else e.tactile_applied_s
                values.append((applied, e.tactile_set_in_meta))
        if not values:
            return None
        mean = math.fsum(v for v, _ in values) / len(values)
        distinct = len({v for v, _ in values})
        return AppliedLatency(mean, distinct, sum(1 for _, m in values if m), len(values))

    @property
    def exit_code(self) -> int:
        """1 when no episode determined any latency."""
        determined = [p.episodes_used for p in self.pooled.values()]
        determined += [c.latency.episodes_used for c in self.rgb_clocks.values()]
        determined += [not report.exit_code for report in self.cameras.values()]
        return 0 if any(determined) else 1

    @property
    def pads_differ(self) -> bool:
        difference = self.pads.get("right_minus_left")
        return difference is not None and pads_differ(difference)

    def flag_values(self) -> dict[str, float]:
        """The `felt sync` flags the pooled estimates ask for, in the order they are printed."""
        flags: dict[str, float] = {}
        for stream in STREAMS:
            estimate = self.pooled[stream].estimate_s
            if self.pooled[stream].episodes_used and estimate is not None:
                flags[SYNC_FLAGS[stream]] = estimate
        for family in ("timecode", "qr"):
            pool = self.rgb_clocks.get(family)
            if pool is not None and pool.value.episodes_used and pool.value.estimate_s is not None:
                flags[pool.flag] = pool.value.estimate_s
        return flags

    def setting_values(self) -> dict[str, float]:
        """:meth:`flag_values` by their SyncSettings names (``rgb_latency_s`` …): what a further
        camera's ``cameras.camera{i}`` entry of ``felt sync --config`` sets."""
        names = {SYNC_FLAGS[stream]: f"{stream}_latency_s" for stream in STREAMS}
        names.update({setting.flag: setting.key for setting in CLOCK_SETTINGS.values()})
        return {names[flag]: value for flag, value in self.flag_values().items()}

    def sync_flags(self) -> str:
        """The `felt sync` flags that use the pooled estimates (streams nobody determined are left out)."""
        return " ".join(f"{flag} {value:.3f}" for flag, value in self.flag_values().items())

    def to_dict(self) -> dict[str, Any]:
        return {
            "reference": "robot",
            "rgb_latency_s": _pooled_dict(self.pooled["rgb"]),
            "tactile_latency_s": _pooled_dict(self.pooled["tactile"]),
            "configured": dict(self.configured),
            "episodes": [e.to_dict() for e in self.episodes],
            "detail": self.detail(),
            **({"cameras": {name: r.to_dict() for name, r in self.cameras.items()}} if self.cameras else {}),
        }

    def detail(self) -> dict[str, Any]:
        """Everything the issue's schema has no key for, under one key (docs/latency.md)."""
        return {
            "sync_flags": self.sync_flags(),
            "rgb_by_clock": {family: pool.to_dict() for family, pool in self.rgb_clocks.items()},
            "pads": {
                "left_latency_s": _pooled_dict(self.pads.get("left", Pooled(None, None, 0))),
                "right_latency_s": _pooled_dict(self.pads.get("right", Pooled(None, None, 0))),
                "right_minus_left_s": _pooled_dict(self.pads.get("right_minus_left", Pooled(None, None, 0))),
                "differ": self.pads_differ,
            },
            "episodes": [e.detail() for e in self.episodes],
        }


def read_latencies(path: str | Path) -> dict[str, float]:
    """The pooled estimates of a `felt latency --json` file as SyncSettings fields
    (``{"rgb_latency_s": .., "tactile_latency_s": ..}``; a stream with no estimate is left out), and
    the capture clocks' corrections from its ``"detail"`` where the report has them
    (``camera_clock_offset_s`` for timecode episodes, ``qr_latency_s`` for QR ones): each is what
    the matching `felt sync` flag would be set to.

    Raises :class:`InputError` naming the file when it is not such a report.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the latency report ({exc})", path=path) from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"bad JSON: {exc.msg} at line {exc.lineno}", path=path) from exc
    hint = "expected the --json output of felt latency"
    if not isinstance(data, dict) or data.get("reference") != "robot":
        raise InputError('not a latency report (no "reference": "robot")', path=path, hint=hint)
    found: dict[str, float] = {}
    for stream in STREAMS:
        key = f"{stream}_latency_s"
        entry = data.get(key)
        if not isinstance(entry, dict) or "estimate" not in entry:
            raise InputError(f'missing "{key}" with an "estimate"', path=path, hint=hint)
        value = entry["estimate"]
        if value is None:
            continue
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
            or value < 0
        ):
            raise InputError(
                f"{key} estimate must be a finite number of seconds >= 0, got {value!r}", path=path
            )
        found[key] = float(value)
    found.update(_clock_corrections(data.get("detail"), path))
    if not found:
        raise InputError("the report determined no latency (every episode undetermined)", path=path)
    return found


def _clock_corrections(detail: object, path: Path) -> dict[str, float]:
    """``camera_clock_offset_s`` / ``qr_latency_s`` from a report's ``detail.rgb_by_clock``."""
    if not isinstance(detail, dict) or not isinstance(detail.get("rgb_by_clock"), dict):
        return {}
    found: dict[str, float] = {}
    for family in ("timecode", "qr"):
        entry = detail["rgb_by_clock"].get(family)
        pooled = entry.get("value") if isinstance(entry, dict) else None
        value = pooled.get("estimate") if isinstance(pooled, dict) else None
        if value is None:
            continue
        name = CLOCK_SETTINGS[family].key
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise InputError(f"detail {family} {name} must be a finite number, got {value!r}", path=path)
        if family == "qr" and value < 0:
            raise InputError(f"detail qr {name} must be >= 0, got {value!r}", path=path)
        found[name] = float(value)
    return found
