"""Where things live in a LeRobot v3.0 dataset, as paths relative to its root.

Apart from :mod:`feltcli.lerobot.layout` (which reads and writes them, with pyarrow) so that what only
needs a name — recognising an input by its files (:mod:`feltcli.lerobot.input_kind`, imported by
every command that reads data) — does not import pyarrow (slow to import: `felt sync` starts without it).
"""

from __future__ import annotations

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
