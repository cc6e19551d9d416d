"""The installed feltcli version, for provenance records and ``felt --version``.

Read from the package metadata on first use (``importlib.metadata`` alone is slow to import, so
only the code that records or prints the version pays for it); ``0.0.0+source`` in a source tree
that was never installed.
"""

from __future__ import annotations

from typing import Any

__all__ = ["__version__"]  # noqa: F822  (made on first use by __getattr__)


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("feltcli")
    except PackageNotFoundError:  # running from a source tree without installation
        return "0.0.0+source"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        value = _installed_version()
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
