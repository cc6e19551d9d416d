"""Which path the running command writes, read from its parsed options, for the line a failure prints.

:class:`~feltcli.cli._help.FeltCommand` records it as the command starts; :func:`feltcli.cli.main`
names it when the disk fills or the output cannot be written (:mod:`feltcli.base.output_errors`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

OUTPUT_OPTIONS = (
    "out", "out_dir", "output", "png", "target", "report_dir", "json_path", "json_report", "store", "stores"
)  # fmt: skip
"""The options that name a command's output, the main output first: the first one given is named
(``felt augment STORE`` writes into STORE unless ``--output``; ``felt baseline`` into ``--target``;
``felt merge STORES… OUT``: the last of its paths)."""

_recorded: dict[str, Any] = {}


def record(params: dict[str, Any]) -> None:
    """Remember the running command's output (the first :data:`OUTPUT_OPTIONS` given) and whether
    it takes ``--resume``."""
    _recorded.clear()
    given = [params[name] for name in OUTPUT_OPTIONS if params.get(name) not in (None, "-", [], ())]
    output = given[0][-1] if given and isinstance(given[0], (list, tuple)) else (given[0] if given else None)
    _recorded.update(output=None if output is None else Path(output), resumable="resume" in params)


def record_resume_command(args: Sequence[str]) -> None:
    """The arguments that resume the running command, where they are not its own with ``--resume``
    added (``felt train --resume`` takes the run's settings from its folder, not the flags)."""
    _recorded["resume_args"] = tuple(args)


def resume_command() -> tuple[str, ...] | None:
    """The arguments :func:`record_resume_command` remembered, or None."""
    return _recorded.get("resume_args")


def recorded() -> tuple[Path | None, bool]:
    """The output and ``--resume``-ability :func:`record` remembered (None, False before a command runs)."""
    return _recorded.get("output"), bool(_recorded.get("resumable", False))


def forget() -> None:
    _recorded.clear()
