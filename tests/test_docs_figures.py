"""Every figure in README.md and docs/ stands beside the committed command that prints it.

A measured figure is quoted under a ``Measured:`` paragraph (a line that starts with ``Measured:``,
up to the next blank line) naming, in backticks, the command that prints it, the machine (``N-core
... (lscpu "MODEL")``) and the date (``YYYY-MM-DD``). These tests read the pages as text and
check that:

- every quoted command exists, beside a figure or anywhere a page shows one (code blocks, inline
  code): a ``bench/`` or ``examples/`` script whose argparse options include every ``--option``
  quoted (read from the script's source, nothing imported or run), a ``felt`` command and its
  options (from the Typer app, which imports no torch), a Makefile target;
- every section that carries a rate (``fps``, ``frames/s``, ``images/s``, ``MiB/s`` …) or whose
  heading says it is measured (speed, throughput, accuracy, measured) has a ``Measured:``
  paragraph;
- every link with an anchor (into ``bench/RESULTS.md`` or any page) finds its heading, and
  RESULTS.md's dated entries run newest first.

No figure is rerun: that is the benches' job (bench/RESULTS.md keeps their history).
"""

from __future__ import annotations

import ast
import re
import shlex
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import pytest
import typer

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "RESULTS.md"
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

MEASURED = re.compile(r"^[*_]*Measured:")
MACHINE = re.compile(r'\b\d+-core\b[^()]*\(`?lscpu`?:? "[^"]+"')
DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b")
CODE = re.compile(r"`([^`]+)`")
# A rate a run measured; "60 fps" is a video's frame rate, a measured fps has three digits or more.
RATE = re.compile(
    r"(?:\d[\d,.]*\s*(?:frames/s|images/s|MiB/s|GFLOP/s|steps/s)|\d[\d,]{2,}(?:\.\d+)?\s*fps)\b"
)
MEASURED_HEADING = re.compile(r"speed|throughput|accuracy|measured", re.IGNORECASE)
HEADING = re.compile(r"^(#{1,6}) (.*)$")
COMMAND_START = ("python ", "python3 ", "nice ", "felt ", "make ", "timeout ")


@dataclass
class Section:
    page: Path
    line: int  # 1-based line of the heading (0: the page's top, before any heading)
    heading: str
    lines: list[str]

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line} ({self.heading or 'top'})"


def sections(page: Path) -> list[Section]:
    """The page cut at every heading; fenced code blocks are not headings."""
    out = [Section(page, 0, "", [])]
    fenced = False
    for number, line in enumerate(page.read_text().splitlines(), start=1):
        if line.startswith("```"):
            fenced = not fenced
        match = None if fenced else HEADING.match(line)
        if match:
            out.append(Section(page, number, match.group(2), []))
        else:
            out[-1].lines.append(line)
    return out


def paragraphs(lines: list[str]) -> list[str]:
    text, current = [], []
    for line in [*lines, ""]:
        if line.strip():
            current.append(line.strip())
        elif current:
            text.append(" ".join(current))
            current = []
    return text


def measured_paragraphs(section: Section) -> list[str]:
    return [p for p in paragraphs(section.lines) if MEASURED.match(p)]


def quoted_commands(paragraph: str) -> list[str]:
    return [span for span in CODE.findall(paragraph) if span.startswith(COMMAND_START)]


# -- what a command accepts ------------------------------------------------------------------------


@cache
def script_options(script: Path) -> frozenset[str]:
    """The option strings of every ``add_argument`` call in a script's source."""
    options = set()
    for node in ast.walk(ast.parse(script.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
            for arg in node.args:
                if isinstance(arg, ast.Constant) and str(arg.value).startswith("-"):
                    options.add(str(arg.value))
    return frozenset(options | {"-h", "--help"})


@cache
def felt_group() -> Any:
    """The ``felt`` click group (typer's own click: duck-typed, nothing imported from click)."""
    from feltcli.cli import app

    command = typer.main.get_command(app)
    assert hasattr(command, "commands")
    return command


@cache
def make_targets() -> frozenset[str]:
    text = (ROOT / "Makefile").read_text()
    return frozenset(re.findall(r"^([A-Za-z][\w-]*):", text, flags=re.MULTILINE))


def strip_prefix(words: list[str]) -> list[str]:
    """Drop ``nice -n N``, ``timeout N`` and ``NAME=value`` in front of the command."""
    while words:
        if words[0] == "nice":
            words = words[3:] if len(words) > 2 and words[1] == "-n" else words[1:]
        elif words[0] == "timeout":
            words = words[2:]
        elif re.match(r"^[A-Z_][A-Z0-9_]*=", words[0]):
            words = words[1:]
        else:
            return words
    return words


def given_options(words: list[str]) -> list[str]:
    return [w.split("=", 1)[0] for w in words if w.startswith("--") and len(w) > 2]


SEPARATORS = {"&&", "||", ";", "|"}


def command_parts(command: str) -> list[list[str]]:
    """The words of each command of a line (split at ``&&``, ``||``, ``;`` and pipes)."""
    words = shlex.split(command.replace("\\|", "|"), comments=True)
    parts: list[list[str]] = [[]]
    for word in words:
        if word in SEPARATORS:
            parts.append([])
        else:
            parts[-1].append(word)
    return [strip_prefix(part) for part in parts if part]


def is_placeholder(word: str) -> bool:
    """``COMMAND``, ``RAW_DIR``: a word the reader replaces."""
    return word.isupper() and word.replace("_", "").isalpha()


def command_problems(command: str) -> list[str]:
    """Why a quoted command would not run as quoted (empty: it would parse)."""
    try:
        parts = command_parts(command)
    except ValueError as error:
        return [f"{command!r}: {error}"]
    problems = []
    for words in parts:
        if not words:
            continue
        head = words[0]
        if head in ("python", "python3"):
            if len(words) < 2 or words[1] in ("-c", "-m"):
                continue
            script = ROOT / words[1]
            if not script.is_file():
                problems.append(f"{command!r}: no file {words[1]}")
                continue
            unknown = sorted(set(given_options(words[2:])) - script_options(script))
            if unknown:
                problems.append(f"{command!r}: {words[1]} has no option {', '.join(unknown)}")
        elif head == "felt":
            group = felt_group()
            rest = words[1:]
            if not rest or rest[0] in ("--help", "--version") or is_placeholder(rest[0]):
                continue
            while hasattr(group, "commands") and rest and rest[0] in group.commands:
                group, rest = group.commands[rest[0]], rest[1:]
            if group is felt_group():
                problems.append(f"{command!r}: no felt command {rest[:1]}")
                continue
            accepted = {opt for param in group.params for opt in [*param.opts, *param.secondary_opts]}
            unknown = sorted(set(given_options(rest)) - accepted - {"--help"})
            if unknown:
                problems.append(f"{command!r}: felt {group.name} has no option {', '.join(unknown)}")
        elif head == "make":
            missing = [t for t in words[1:] if "=" not in t and t not in make_targets()]
            if missing:
                problems.append(f"{command!r}: no Makefile target {', '.join(missing)}")
    return problems


def page_commands(page: Path) -> list[tuple[int, str]]:
    """Every command a page shows: lines of its code blocks (a ``$ `` prompt dropped, ``\\``
    continuations joined) and inline code spans that start like a command."""
    found, fenced, carried = [], False, ""
    for number, line in enumerate(page.read_text().splitlines(), start=1):
        if line.startswith("```"):
            fenced, carried = not fenced, ""
            continue
        if fenced:
            text = line.strip().removeprefix("$ ")
            text, carried = (carried + " " + text).strip(), ""
            if text.endswith("\\"):
                carried = text[:-1]
                continue
            if text.startswith(COMMAND_START):
                found.append((number, text))
        else:
            found += [(number, span) for span in CODE.findall(line) if span.startswith(COMMAND_START)]
    return found


# -- the checks ------------------------------------------------------------------------------------


def all_sections() -> list[Section]:
    return [s for page in PAGES for s in sections(page)]


def test_every_measured_paragraph_names_a_command_a_machine_and_a_date() -> None:
    bad = []
    for section in all_sections():
        for paragraph in measured_paragraphs(section):
            lacks = [
                what
                for what, ok in (
                    ("a command in backticks", quoted_commands(paragraph)),
                    ('the machine (N-core ... (lscpu "MODEL"))', MACHINE.search(paragraph)),
                    ("a date YYYY-MM-DD", DATE.search(paragraph)),
                )
                if not ok
            ]
            if lacks:
                bad.append(f"{section.where}: {paragraph[:70]!r} lacks {', '.join(lacks)}")
    assert bad == []


def test_every_command_quoted_beside_a_figure_exists_with_the_options_quoted() -> None:
    bad = []
    for section in all_sections():
        for paragraph in measured_paragraphs(section):
            for command in quoted_commands(paragraph):
                bad += [f"{section.where}: {problem}" for problem in command_problems(command)]
    assert bad == []


def test_every_command_the_docs_show_exists_with_the_options_shown() -> None:
    bad = []
    for page in PAGES:
        for number, command in page_commands(page):
            bad += [f"{page.relative_to(ROOT)}:{number}: {problem}" for problem in command_problems(command)]
    assert bad == []


def test_every_section_with_a_figure_says_how_it_was_measured() -> None:
    bare = []
    for section in all_sections():
        rates = [line.strip()[:60] for line in section.lines if RATE.search(line)]
        # A heading with nothing under it but its subsections leaves the check to them.
        named = MEASURED_HEADING.search(section.heading) and any(line.strip() for line in section.lines)
        if (rates or named) and not measured_paragraphs(section):
            bare.append(f"{section.where}: {rates[0] if rates else 'heading'}")
    assert bare == []


def github_anchor(heading: str) -> str:
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def test_every_anchor_a_page_links_to_is_a_heading_of_its_target() -> None:
    """``bench/RESULTS.md#2026-12-21--...`` and ``train.md#speed`` lead to a heading, not the top."""
    broken = []
    for page in [*PAGES, RESULTS]:
        for target, anchor in re.findall(r"\]\(([^)#\s]*\.md|)#([^)\s]+)\)", page.read_text()):
            linked = (page.parent / target).resolve() if target else page
            if "://" in target or not linked.is_file():
                continue  # other links are test_readme's
            anchors = {github_anchor(s.heading) for s in sections(linked) if s.heading}
            if anchor not in anchors:
                broken.append(f"{page.relative_to(ROOT)} -> {target}#{anchor}")
    assert broken == []


def test_bench_results_entries_are_dated_newest_first() -> None:
    entries = [s.heading for s in sections(RESULTS) if s.heading and s.line and s.heading[:1].isdigit()]
    dates = [DATE.match(h).group(0) if DATE.match(h) else h for h in entries]
    assert all(DATE.fullmatch(d) for d in dates), dates
    assert dates == sorted(dates, reverse=True)


# -- the checker itself can fail -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("command", "problem"),
    [
        ("python bench/view_bench.py --rounds 5 --no-such-flag", "no option --no-such-flag"),
        ("python bench/no_such_bench.py", "no file bench/no_such_bench.py"),
        ("felt sync raw/ out.zarr --no-such-flag", "has no option --no-such-flag"),
        ("felt no-such-command x", "no felt command"),
        ("make no-such-target", "no Makefile target no-such-target"),
    ],
)
def test_a_command_that_would_not_run_is_caught(command: str, problem: str) -> None:
    problems = command_problems(command)
    assert len(problems) == 1 and problem in problems[0]


def test_a_command_that_runs_passes() -> None:
    assert command_problems("nice -n 15 python bench/view_bench.py --store s.zarr --rounds=5") == []
    assert command_problems("felt export lerobot s.zarr out/ --vcodec h264 && make demo") == []


def test_a_bare_figure_is_caught(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("# p\n\n## Speed\n\nIt runs at 300 fps.\n\n## Use\n\n```\n# not a heading\n```\n")
    found = sections(page)
    assert [s.heading for s in found] == ["", "p", "Speed", "Use"]
    assert RATE.search(" ".join(found[2].lines)) and measured_paragraphs(found[2]) == []
    good = (
        'Measured: `python bench/view_bench.py --rounds 5`, 2-core AMD EPYC VM (`lscpu` "AMD EPYC"), '
        "2026-12-21."
    )
    assert MACHINE.search(good) and DATE.search(good) and quoted_commands(good)
