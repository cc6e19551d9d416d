"""Names renamed in feltcli 0.3, kept importable for one release (deprecated).

0.3 calls one 12 × 32 half of a tactile image a *pad* everywhere (docs/layout.md, "One word per
thing"); 0.2 said *panel* in some names (``panel_contact``, ``PANEL_COLS``). A module that renamed a
public name gives itself ``__getattr__ = renamed_getattr(__name__, {"old": "new"})``: the old name
answers with the new object itself and warns once with a :class:`DeprecationWarning` naming the new
one.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable, Mapping
from typing import Any


def renamed_getattr(module: str, renamed: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that resolves each old name of ``renamed`` to its new name's object."""

    def __getattr__(name: str) -> Any:
        new = renamed.get(name)
        if new is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(
            f"{module}.{name} is {module}.{new} since feltcli 0.3; the old name goes away in 0.4",
            DeprecationWarning,
            stacklevel=2,
        )
        value = getattr(sys.modules[module], new)
        setattr(sys.modules[module], name, value)  # warn once: `from M import N` looks N up twice
        return value

    return __getattr__
