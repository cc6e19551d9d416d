"""The one way felt writes a parquet file of the LeRobot layout (data files, an episode's rows, the
episodes table): snappy as LeRobot's ``datasets`` writes them, one row group per table written, the
schema's own metadata left out (the layout's files carry none; ``meta/tasks.parquet``, which carries
pandas' index metadata, is :func:`feltcli.lerobot.layout.write_tasks`)."""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType

import pyarrow as pa
import pyarrow.parquet as pq

from feltcli.base.atomic_file import temporary_beside

PARQUET_COMPRESSION = "snappy"


class ParquetFileWriter:
    """Writes ``path`` table by table. ``atomic``: the file is written beside ``path`` and renamed into
    place at :meth:`close`, so a reader never sees it half written; :meth:`abort` (or leaving a
    ``with`` block by an error) removes that temporary."""

    def __init__(self, path: Path, schema: pa.Schema, *, atomic: bool = False):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.schema = schema.remove_metadata()
        self._file = temporary_beside(path) if atomic else path
        self._writer = pq.ParquetWriter(self._file, self.schema, compression=PARQUET_COMPRESSION)

    def write(self, table: pa.Table) -> None:
        self._writer.write_table(table)

    def close(self) -> None:
        self._writer.close()
        if self._file != self.path:
            os.replace(self._file, self.path)

    def abort(self) -> None:
        self._writer.close()
        if self._file != self.path:
            self._file.unlink(missing_ok=True)

    def __enter__(self) -> ParquetFileWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_parquet(path: Path, table: pa.Table) -> None:
    """``table`` as the parquet file ``path`` (one row group), through :class:`ParquetFileWriter`."""
    with ParquetFileWriter(path, table.schema) as writer:
        writer.write(table)


__all__ = ["PARQUET_COMPRESSION", "ParquetFileWriter", "write_parquet"]
