"""Replace a small file atomically: a reader sees the old content or the new, never half of it.

The temporary file sits beside the target (same file system, so the rename is atomic) and is named
with a leading dot and the process id, so two processes never write the same temporary and
:mod:`feltcli.store` / :mod:`feltcli.lerobot` readers skip it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def temporary_beside(path: Path) -> Path:
    """The temporary name :func:`write_text_atomically` writes ``path``'s new content to."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_text_atomically(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename; no temporary is left on error."""
    path = Path(path)
    tmp = temporary_beside(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:  # a failed write names no file: name it
            exc.filename = str(path)
        raise


def write_json_atomically(path: str | os.PathLike[str], value: Any, **dumps: Any) -> None:
    """:func:`write_text_atomically` of ``json.dumps(value, **dumps)``."""
    write_text_atomically(path, json.dumps(value, **dumps))
