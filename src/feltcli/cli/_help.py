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


def _readable(params: list[Any]) -> list[Any]:
    for param in params:
        if param.metavar is not None:
            continue  # chosen by the command itself
        if param.param_type_name == "argument":
            param.metavar = param.name.upper()
        elif getattr(param, "is_flag", False):
            param.metavar = ""  # a flag takes no value: nothing to show after it
    return params


class FeltCommand(TyperCommand):
    """A command whose help shows flags without a value and positionals as ``RAW``, ``OUT``."""

    def get_params(self, ctx: typer.Context) -> list[Any]:
        return _readable(super().get_params(ctx))

    def collect_usage_pieces(self, ctx: typer.Context) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":
                pieces.extend(param.get_usage_pieces(ctx))
                continue
            name = param.metavar + ("..." if param.nargs != 1 else "")
            pieces.append(name if param.required else f"[{name}]")
        return pieces


class FeltGroup(TyperGroup):
    """A group (``felt``, ``felt baseline``) whose flags (``--version``, ``--help``) show no value."""

    def get_params(self, ctx: typer.Context) -> list[Any]:
        return _readable(super().get_params(ctx))
