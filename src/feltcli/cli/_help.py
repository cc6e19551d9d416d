"""Help that reads right: the command classes every `felt` command and group is built with.

Typer's help shows a type after every option, flags included (``--resume <bool>``, as if it took a
value), and puts required positionals in braces (``{raw}``). Here a flag shows no value, and a
positional is its upper-case name (``RAW``, ``DATA...``, optional ones in brackets), in the usage
line, the arguments panel and the error messages alike. And rich keeps a docstring's line breaks,
so a paragraph wrapped at 100 columns in the source reads ragged in an 80-column terminal: the
lines of a paragraph are joined (:func:`reflow`), and the terminal wraps them.
"""

from __future__ import annotations

import re
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

_OWN_LINE = re.compile(r"^\s*([-•*]\s|\d+\.\s|\[bold\]Example)")
"""Lines that stay on their own: list items and the example line."""


def reflow(text: str | None) -> str | None:
    """Join the lines of each paragraph (paragraphs are separated by blank lines)."""
    if not text:
        return text
    paragraphs = []
    for paragraph in re.split(r"\n\s*\n", text.strip()):
        lines: list[str] = []
        for line in paragraph.splitlines():
            if lines and not _OWN_LINE.match(line):
                lines[-1] = f"{lines[-1].rstrip()} {line.strip()}"
            else:
                lines.append(line.strip())
        paragraphs.append("\n".join(lines))
    return "\n\n".join(paragraphs)


class _ReadableParams:
    """What commands and groups share: flags without a value, positionals by upper-case name."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.help = reflow(self.help)  # type: ignore[has-type]

    def get_params(self, ctx: typer.Context) -> list[Any]:
        params = super().get_params(ctx)  # type: ignore[misc]
        for param in params:
            if param.metavar is not None:
                continue  # chosen by the command itself
            if param.param_type_name == "argument":
                param.metavar = param.name.upper()
            elif getattr(param, "is_flag", False):
                param.metavar = ""  # a flag takes no value: nothing to show after it
        return params

    def get_help_option(self, ctx: typer.Context) -> Any:
        option = super().get_help_option(ctx)  # type: ignore[misc]
        if option is not None and option.default is None:
            # Typer gives --help no default, so `felt sync --help` runs the parent's unset --help
            # (None) through its pydantic type coercion, importing pydantic (slow to import: start-up
            # would pay for it); a bool value skips the coercion.
            option.default = False
        return option


class FeltCommand(_ReadableParams, TyperCommand):
    """A command whose help shows flags without a value and positionals as ``RAW``, ``OUT``."""

    def collect_usage_pieces(self, ctx: typer.Context) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":
                pieces.extend(param.get_usage_pieces(ctx))
                continue
            name = param.metavar + ("..." if param.nargs != 1 else "")
            pieces.append(name if param.required else f"[{name}]")
        return pieces


class FeltGroup(_ReadableParams, TyperGroup):
    """A group (``felt``, ``felt baseline``) whose flags (``--version``, ``--help``) show no value."""
