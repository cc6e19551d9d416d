"""What `felt latency` reports, its JSON form (the issue-25 schema), and reading it back for sync.

``LatencyReport.to_dict()`` is exactly::

    {"reference": "robot",
     "rgb_latency_s": {"estimate": x, "ci95": [lo, hi], "episodes_used": n},
     "tactile_latency_s": {...same...},
     "configured": {"rgb": .., "tactile": .., "robot": ..},
     "episodes": [{"name": .., "status": "ok"|"undetermined", "reason": .., "rgb_latency_s": x|null,
                   "tactile_latency_s": x|null, "confidence": ..}]}

(``estimate`` and ``ci95`` are null for a stream no episode determined). The file `--json` writes
adds felt's usual ``"felt"`` entry (command, version); :func:`read_latencies` accepts both.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from feltcli.base.errors import InputError
from feltcli.latency.estimate import Pooled
from feltcli.latency.search import LagFit

STREAMS = ("rgb", "tactile")
SYNC_FLAGS = {"rgb": "--rgb-latency", "tactile": "--tactile-latency"}


@dataclass(frozen=True)
class EpisodeLatency:
    """One episode's RGB and tactile fits. ``ok`` when at least one stream was determined; the
    reason then says why the other one was not."""

    name: str
    rgb: LagFit
    tactile: LagFit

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

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "status": self.status,
            "reason": self.reason,
            "rgb_latency_s": self.rgb.latency_s if self.rgb.status == "ok" else None,
            "tactile_latency_s": self.tactile.latency_s if self.tactile.status == "ok" else None,
            "confidence": round(self.confidence, 4),
        }


@dataclass(frozen=True)
class LatencyReport:
    configured: dict[str, float]  # rgb, tactile, robot: the command's latencies (meta.json aside)
    episodes: list[EpisodeLatency]
    pooled: dict[str, Pooled]  # rgb, tactile
    seconds: float = 0.0

    @property
    def exit_code(self) -> int:
        """1 when no episode determined any latency."""
        return 0 if any(p.episodes_used for p in self.pooled.values()) else 1

    def sync_flags(self) -> str:
        """The `felt sync` flags that use the pooled estimates (streams nobody determined are left out)."""
        return " ".join(
            f"{SYNC_FLAGS[s]} {self.pooled[s].estimate_s:.3f}"
            for s in STREAMS
            if self.pooled[s].episodes_used
        )

    def to_dict(self) -> dict[str, Any]:
        def pooled(p: Pooled) -> dict[str, Any]:
            return {
                "estimate": p.estimate_s,
                "ci95": None if p.ci95_s is None else list(p.ci95_s),
                "episodes_used": p.episodes_used,
            }

        return {
            "reference": "robot",
            "rgb_latency_s": pooled(self.pooled["rgb"]),
            "tactile_latency_s": pooled(self.pooled["tactile"]),
            "configured": dict(self.configured),
            "episodes": [e.to_dict() for e in self.episodes],
        }


def read_latencies(path: str | Path) -> dict[str, float]:
    """The pooled estimates of a `felt latency --json` file as SyncSettings fields
    (``{"rgb_latency_s": .., "tactile_latency_s": ..}``; a stream with no estimate is left out).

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
    if not found:
        raise InputError("the report determined no latency (every episode undetermined)", path=path)
    return found
