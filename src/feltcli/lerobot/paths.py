"""Where things live in a LeRobot v3.0 dataset, as paths relative to its root.

Apart from :mod:`feltcli.lerobot.layout` (which reads and writes them, with pyarrow) so that what only
needs a name — recognising an input by its files (:mod:`feltcli.lerobot.input_kind`, imported by
every command that reads data) — does not import pyarrow (slow to import: `felt sync` starts without it).
"""

from __future__ import annotations

import os
from pathlib import Path

from feltcli.base.contained_paths import contained
from feltcli.base.errors import InputError

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
FELT_META_PATH = "meta/feltcli.json"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"


def dataset_file(root: str | os.PathLike[str], template: object, *, what: str, **fields: object) -> Path:
    """The file a ``meta/info.json`` path template (``what``, e.g. ``"data_path"``) names, filled in:
    refused by name when the template is not one, or the file it names leads outside the dataset
    (``..`` steps, an absolute path; the dataset is untrusted input)."""
    where = f"{INFO_PATH} {what}"
    if not isinstance(template, str):
        raise InputError(f"{where} is not a path template: {template!r}", path=root)
    try:
        name = template.format(**fields)
    except (KeyError, IndexError, ValueError, AttributeError, TypeError) as exc:
        raise InputError(
            f"{where} is not a path template LeRobot fills in: {template!r} ({exc})", path=root
        ) from None
    return contained(root, name, what=where)
