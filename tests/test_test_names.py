"""pytest imports test modules by their base name (no __init__.py in tests/): two files of one name
in different folders stop the whole suite at collection, so every name must be unique."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path


def test_every_test_module_has_a_name_of_its_own() -> None:
    names = Counter(p.name for p in Path(__file__).parent.rglob("test_*.py"))
    assert sorted(name for name, n in names.items() if n > 1) == []


def test_no_test_module_imports_another_or_a_conftest() -> None:
    # Shared helpers live in tests/helpers/ (imported as ``helpers.…``); a test module importing a
    # test module or a conftest runs that module's tests' imports twice and hides what it needs.
    import_of_tests = re.compile(
        r"^\s*(from|import)\s+(tests\.|conftest\b|test_\w+\b|\S+\.(test_\w+|conftest)\b)", re.M
    )
    offenders = [
        str(p.relative_to(Path(__file__).parent))
        for p in Path(__file__).parent.rglob("*.py")
        if import_of_tests.search(p.read_text())
    ]
    assert offenders == []
