"""The one check for settings nobody knows: a config file, a checkpoint's saved config, a meta.json.

A misspelt setting must stop the run with the name and the list of known ones, never be silently
ignored; every ``from_dict`` and settings reader calls :func:`reject_unknown`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping
from typing import Any

from feltcli.base.errors import ConfigError, FeltError


def field_names(cls: type) -> set[str]:
    """The field names of the dataclass ``cls``: the settings it knows."""
    return {f.name for f in dataclasses.fields(cls)}


def reject_unknown(
    values: Mapping[str, Any],
    known: Iterable[str],
    *,
    what: str,
    path: str | os.PathLike[str] | None = None,
    error: type[FeltError] = ConfigError,
) -> None:
    """Raise ``error`` naming every key of ``values`` not in ``known`` (e.g. ``what="loss settings"``)."""
    known = set(known)
    unknown = sorted(set(values) - known)
    if unknown:
        hint = f"known: {', '.join(sorted(known))}"
        raise error(f"unknown {what}: {', '.join(unknown)}", path=path, hint=hint)
