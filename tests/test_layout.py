"""The code's layout: stage packages whose imports run one way, no circles, and docs/layout.md naming
every module (issue 23)."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "feltcli"

# Lowest first. A module may import its own package, `base`, and any package of a LOWER rank; two
# packages of one rank are independent of each other.
RANKS = {
    "base": 0,
    "frames": 1,
    "raw": 1,
    "store": 2,
    "lerobot": 3,
    "sync": 4,
    "model": 4,
    "eval": 5,
    "latency": 5,
    "view": 5,
    "train": 6,
    "augment": 7,
    "cli": 8,
}
TOP_LEVEL = {"feltcli", "feltcli.__main__"}  # the public API and `python -m feltcli` sit over all


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    """Every feltcli module ``path`` imports, at module level or inside a function."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # `from feltcli.base import errors` imports the module feltcli.base.errors
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        found |= {t for t in targets if t == "feltcli" or t.startswith("feltcli.")}
    found.discard(name)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, name, set(modules)) for name, path in modules.items()}


def _stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_every_module_lives_in_a_stage_package() -> None:
    loose = [m for m in _modules() if m not in TOP_LEVEL and _stage(m) not in RANKS]
    assert loose == []


def test_imports_run_down_the_stages() -> None:
    upward = []
    for module, deps in _graph().items():
        if module in TOP_LEVEL:
            continue
        stage = _stage(module)
        for dep in deps:
            target = _stage(dep)
            if dep == "feltcli":
                upward.append(f"{module} -> feltcli (the top-level API; use feltcli.base.version)")
            elif target != stage and target != "base" and not RANKS[target] < RANKS[stage]:
                upward.append(f"{module} -> {dep}")
    assert upward == []


def test_no_import_circles() -> None:
    graph = _graph()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph.get(node, ())):
            if dep not in graph:
                continue
            if state.get(dep) == 1:
                cycles.append([*trail[trail.index(dep) :], dep] if dep in trail else [node, dep])
            elif dep not in state:
                visit(dep, [*trail, dep])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == []


def _layout_doc() -> str:
    return (ROOT / "docs" / "layout.md").read_text()


def test_layout_doc_names_every_module_and_nothing_else() -> None:
    text = _layout_doc()
    named = {n for n in re.findall(r"`((?:[a-z_]+/)+[a-z_]+\.py)`", text) if n.split("/")[0] in RANKS}
    skipped = {"__init__.py", "__main__.py"}
    actual = {str(p.relative_to(SRC)) for p in SRC.rglob("*.py") if p.name not in skipped}
    assert sorted(actual - named) == [], "modules missing from docs/layout.md"
    assert sorted(named - actual) == [], "docs/layout.md names modules that do not exist"


def test_layout_doc_lists_exactly_what_each_module_imports() -> None:
    rows = re.findall(r"^\| `((?:[a-z_]+/)+[a-z_]+)\.py` \|.*\| ([^|]*) \|$", _layout_doc(), re.MULTILINE)
    graph = _graph()
    wrong = []
    for path, column in rows:
        documented = set(re.findall(r"`([a-z_.]+)`", column))
        actual = {d.removeprefix("feltcli.") for d in graph["feltcli." + path.replace("/", ".")]}
        if documented != actual:
            listed = ", ".join(f"`{d}`" for d in sorted(actual)) or "—"
            wrong.append(f"{path}.py: {listed}")
    assert wrong == [], "docs/layout.md's imports column is out of date"


OLD_PATHS = [
    ("feltcli.replay_buffer", "feltcli.store.replay_buffer", "ReplayBuffer"),
    ("feltcli.metrics", "feltcli.eval.metrics", "evaluate_stores"),
    ("feltcli.encoder", "feltcli.model.encoder", "DinoV2Encoder"),
    ("feltcli.lerobot_format", "feltcli.lerobot.format", "LeRobotDir"),
    ("feltcli.view.content", "feltcli.eval.content", "content_report"),
    ("feltcli.view.select", "feltcli.store.select", "select_episodes"),
    ("feltcli.view.outputs", "feltcli.view.writers", "Mp4Writer"),
]
OLD_PACKAGE_NAMES = [
    ("feltcli.sync", "sync_dataset", "feltcli.sync.dataset"),
    ("feltcli.train", "train", "feltcli.train.loop"),
    ("feltcli.augment", "augment_store", "feltcli.augment.run"),
]

# Each case runs in a child forked (helpers.forked_probes) from one interpreter that has imported the
# third-party libraries feltcli uses (torch, zarr, ...) and nothing of feltcli: every child imports
# feltcli afresh, so the first import of an old path (or the first use of an old name) is the one
# that must warn; the libraries' import is paid once, not once per case.
OLD_PATH_PROBE = """
import importlib, json, sys, warnings
sys.path.insert(0, sys.argv[1])
from helpers.forked_probes import fork_each
for library in ("numpy", "scipy", "torch", "zarr", "av", "cv2", "typer", "rich"):
    importlib.import_module(library)
assert not [m for m in sys.modules if m == "feltcli" or m.startswith("feltcli.")]

def probe(case):
    first, second, name = case
    warnings.simplefilter("always")
    with warnings.catch_warnings(record=True) as caught:
        value = getattr(importlib.import_module(first), name)  # an old module or an old package name
    same = value is getattr(importlib.import_module(second), name)
    return [same, [str(w.message) for w in caught if w.category is DeprecationWarning]]

print(json.dumps(fork_each(json.loads(sys.argv[2]), probe)))
"""


@pytest.fixture(scope="module")
def old_name_probes() -> dict[tuple[str, str], tuple[bool, list[str]]]:
    """``(old path or package, name)`` → whether the old spelling gives the new object, and the
    deprecation warnings its first use raised in a fresh feltcli import."""
    cases = [(old, new, name) for old, new, name in OLD_PATHS]
    cases += [(package, home, name) for package, name, home in OLD_PACKAGE_NAMES]
    run = subprocess.run(
        [sys.executable, "-c", OLD_PATH_PROBE, str(Path(__file__).parent), json.dumps(cases)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    results = json.loads(run.stdout.strip().splitlines()[-1])
    return {(first, name): tuple(r) for (first, _, name), r in zip(cases, results, strict=True)}


@pytest.mark.parametrize(("old", "new", "name"), OLD_PATHS)
def test_old_module_paths_still_import_with_a_deprecation_warning(
    old: str, new: str, name: str, old_name_probes: dict[tuple[str, str], tuple[bool, list[str]]]
) -> None:
    same, messages = old_name_probes[(old, name)]
    assert same
    assert any(f"{old} moved to {new}" in m for m in messages), messages


def test_modules_moved_in_0_3_resolve_to_their_new_module_and_name_the_release_that_drops_them() -> None:
    code = (
        "import importlib, json, warnings\n"
        "warnings.simplefilter('always')\n"
        "moved = {'feltcli.view.content': 'feltcli.eval.content',\n"
        "         'feltcli.view.select': 'feltcli.store.select',\n"
        "         'feltcli.view.outputs': 'feltcli.view.writers',\n"
        "         'feltcli.train.signals': 'feltcli.base.stop_signals'}\n"
        "out = {}\n"
        "for old, new in moved.items():\n"
        "    with warnings.catch_warnings(record=True) as caught:\n"
        "        module = importlib.import_module(old)\n"
        "    out[old] = [module is importlib.import_module(new),\n"
        "                [str(w.message) for w in caught if w.category is DeprecationWarning]]\n"
        "print(json.dumps(out))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    out = json.loads(run.stdout)
    assert out == {
        old: [True, [f"{old} moved to {new} in feltcli 0.3; the old path goes away in 0.4"]]
        for old, new in [
            ("feltcli.view.content", "feltcli.eval.content"),
            ("feltcli.view.select", "feltcli.store.select"),
            ("feltcli.view.outputs", "feltcli.view.writers"),
            ("feltcli.train.signals", "feltcli.base.stop_signals"),
        ]
    }


def test_every_moved_path_names_a_module_that_exists_and_a_row_of_the_layout_doc() -> None:
    from feltcli.base.moved_modules import MOVED

    missing = [new for new in MOVED.values() if not (SRC.parent / (new.replace(".", "/") + ".py")).is_file()]
    assert missing == []
    text = _layout_doc()
    undocumented = [old for old, new in MOVED.items() if f"| `{old}` | `{new}` |" not in text]
    assert undocumented == []


@pytest.mark.parametrize(("package", "name", "home"), OLD_PACKAGE_NAMES)
def test_packages_named_like_an_old_module_still_answer_its_names(
    package: str, name: str, home: str, old_name_probes: dict[tuple[str, str], tuple[bool, list[str]]]
) -> None:
    same, messages = old_name_probes[(package, name)]
    assert same
    assert any(f"{package}.{name} moved to {home}.{name}" in m for m in messages), messages
