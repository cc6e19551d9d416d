"""pytest imports test modules by their base name (no __init__.py in tests/): two files of one name
in different folders stop the whole suite at collection, so every name must be unique."""

from __future__ import annotations

from collections import Counter
from pathlib import Path


def test_every_test_module_has_a_name_of_its_own() -> None:
    names = Counter(p.name for p in Path(__file__).parent.rglob("test_*.py"))
    assert sorted(name for name, n in names.items() if n > 1) == []
