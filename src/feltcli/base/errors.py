"""The one error hierarchy of feltcli.

A :class:`FeltError` is a *user* error: bad input, a refused operation, a missing file. It carries
the offending path, the problem and an optional hint; the CLI prints it as one red line and exits
with code 2. Anything else that escapes is a bug and shows a traceback.
"""

from __future__ import annotations

from os import PathLike

USER_ERROR_EXIT_CODE = 2


class FeltError(Exception):
    """A problem the user can fix: names the file, the problem and (optionally) what to do."""

    def __init__(self, problem: str, *, path: str | PathLike[str] | None = None, hint: str | None = None):
        self.problem = problem
        self.path = None if path is None else str(path)
        self.hint = hint
        super().__init__(self.one_line())

    def one_line(self) -> str:
        text = f"{self.path}: {self.problem}" if self.path else self.problem
        if self.hint:
            text += f" ({self.hint})"
        return text


class InputError(FeltError):
    """An input file or folder is missing, malformed or inconsistent."""


class StoreError(FeltError):
    """A replay-buffer store is missing, malformed, or the requested change to it is refused."""


class ConfigError(FeltError):
    """An option, preset or configuration file is invalid."""


class CheckpointError(FeltError):
    """A model checkpoint or weights file is missing, of the wrong kind, or does not match."""


class NotImplementedYetError(FeltError):
    """A command that exists in the CLI but whose pipeline is not built yet."""


class OutputInUse(FeltError):
    """Another felt process is writing the output (it holds the output's write lock)."""
