"""Times as recorders write them: epoch seconds, or ISO-8601 UTC text — read into epoch seconds.

Touch-in-the-Wild's tactile recorder writes its ``times`` as ISO strings
(``2025-03-01T12:00:00.123456Z``) as often as epoch numbers, and its QR clock shows either; UMI's
timecode-offset QR shows ``#YYMMDDhhmmss.ffffff``. Epoch seconds (float64) are felt's one internal
form. A list mixes the two at its peril, so mixing them is an error, and so is an ISO time with no
time zone: nothing says which zone it was, and a silent guess would shift every sample by hours.
"""

from __future__ import annotations

import datetime
import math
import os
import re
from collections.abc import Sequence

import numpy as np

from feltcli.base.errors import InputError

_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
_UMI_QR = re.compile(r"^#(\d{12}(\.\d+)?)$")  # UMI's calibrate_timecode_offset QR: #%y%m%d%H%M%S.%f


class TimeTextError(ValueError):
    """A text that is not a time felt reads (the message says what was expected)."""


def parse_time_text(text: str) -> float:
    """Epoch seconds of ``text``: a number, ISO-8601 with ``Z`` or an offset, or UMI's ``#yymmdd…``.

    Raises :class:`TimeTextError` for anything else (an ISO time without a zone included).
    """
    text = text.strip()
    if _NUMBER.match(text):
        value = float(text)
        if not math.isfinite(value):
            raise TimeTextError(f"{text!r} is not a finite time")
        return value
    umi = _UMI_QR.match(text)
    if umi:
        layout = "%y%m%d%H%M%S.%f" if umi.group(2) else "%y%m%d%H%M%S"
        stamp = datetime.datetime.strptime(umi.group(1), layout)
        return stamp.replace(tzinfo=datetime.UTC).timestamp()
    try:
        stamp = datetime.datetime.fromisoformat(text)
    except ValueError:
        raise TimeTextError(
            f"{text!r} is not a time (epoch seconds, or ISO-8601 UTC such as 2025-03-01T12:00:00.5Z)"
        ) from None
    if stamp.tzinfo is None:
        raise TimeTextError(f"{text!r} is an ISO time without a time zone (write it with Z for UTC)")
    return stamp.timestamp()


def read_time(value: object, *, what: str, path: str | os.PathLike[str] | None = None) -> float:
    """One time from JSON: a number, or a text :func:`parse_time_text` reads; else an InputError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise InputError(f"{what} must be a number or an ISO-8601 time, not {value!r}", path=path)
    if isinstance(value, str):
        try:
            return parse_time_text(value)
        except TimeTextError as exc:
            raise InputError(f"{what}: {exc}", path=path) from None
    return float(value)


def read_times(
    values: Sequence[object], *, what: str, path: str | os.PathLike[str] | None = None
) -> np.ndarray:
    """float64 epoch seconds of a JSON list of times: all numbers, or all ISO texts, never a mix."""
    if not len(values) or not isinstance(values[0], str):
        texts = [i for i, v in enumerate(values) if isinstance(v, str)]
        if texts:
            raise InputError(
                f"{what} mix numbers and texts (item {texts[0]} is {values[texts[0]]!r}): write one form",
                path=path,
            )
        try:
            return np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{what} are not all numbers ({exc})", path=path) from None
    out = np.empty(len(values), dtype=np.float64)
    for i, value in enumerate(values):
        if not isinstance(value, str):
            raise InputError(
                f"{what} mix ISO texts and numbers (item {i} is {value!r}): write one form", path=path
            )
        try:
            out[i] = parse_time_text(value)
        except TimeTextError as exc:
            raise InputError(f"{what} item {i}: {exc}", path=path) from None
    return out


def utc_text(epoch_s: float) -> str:
    """``epoch_s`` as ISO-8601 UTC text with microseconds (``2025-03-01T12:00:00.500000Z``), the form
    Touch-in-the-Wild's recorder writes; :func:`parse_time_text` reads it back."""
    return datetime.datetime.fromtimestamp(epoch_s, tz=datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
