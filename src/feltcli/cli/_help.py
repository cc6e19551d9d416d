"""Help that reads right: the command classes every `felt` command and group is built with.

Typer's help shows a type after every option, flags included (``--resume <bool>``, as if it took a
value), and puts required positionals in braces (``{raw}``). Here a flag shows no value, and a
positional is its upper-case name (``RAW``, ``DATA...``, optional ones in brackets), in the usage
line, the arguments panel and the error messages alike.
"""

from __future__ import annotations

from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup


class _ReadableParams:
    """What commands and groups share: flags without a value, positionals by upper-case name."""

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
            # (None) through its pydantic type coercion, importing pydantic (~0.1 s of start-up);
            # a bool value skips the coercion.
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
