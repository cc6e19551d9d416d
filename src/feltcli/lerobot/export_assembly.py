"""The finishing of ``felt export lerobot``: the episodes' files in the work area joined into the
LeRobot v3.0 layout inside ``OUT.partial`` (episode videos remuxed into LeRobot's concatenated files,
parquet row groups copied into the data files, both rolled over at LeRobot's file sizes), then the
episodes table with each episode's statistics, the tasks, ``meta/stats.json`` and ``meta/info.json``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from feltcli.lerobot.arrow import data_schema
from feltcli.lerobot.export_episodes import WORK_DIR, episode_folder
from feltcli.lerobot.export_plan import ExportConfig, ExportPlan
from feltcli.lerobot.layout import (
    EPISODES_PATH,
    FELT_META_PATH,
    INFO_PATH,
    STATS_PATH,
    TASKS_PATH,
    new_info,
    next_chunk_file,
    write_json_atomically,
    write_tasks,
)
from feltcli.lerobot.parquet_files import ParquetFileWriter, write_parquet
from feltcli.lerobot.stats import aggregate_stats, feature_stats, from_json, to_json
from feltcli.lerobot.video_encoding import join_videos, video_info


def assemble(
    work: Path,
    plan: ExportPlan,
    fps: int,
    config: ExportConfig,
    n_episodes: int,
    tasks: list[str],
    felt_meta: dict[str, Any],
) -> dict[str, int]:
    """Join the episodes' files into LeRobot's layout inside ``work`` (``OUT.partial``)."""
    parts = work / WORK_DIR
    records = [json.loads((episode_folder(parts, i) / "episode.json").read_text()) for i in range(n_episodes)]
    task_list = list(dict.fromkeys(tasks))
    task_index = {t: i for i, t in enumerate(task_list)}
    features = {c.name: {k: v for k, v in c.feature.items() if k != "felt_action"} for c in plan.columns}
    info = new_info(fps, features, robot_type=config.robot_type)
    episodes_rows, data_files = _write_data_files(work, records, info, task_index, config)
    video_bytes, video_files = 0, 0
    for column in [c for c in plan.columns if c.kind == "video"]:
        size, files = _join_camera_videos(work, column.name, records, info, fps, config, episodes_rows)
        video_bytes, video_files = video_bytes + size, video_files + files
    index_at = sum(int(r["length"]) for r in records)
    _write_meta(work, records, episodes_rows, task_list)
    info |= {
        "total_episodes": n_episodes,
        "total_frames": index_at,
        "total_tasks": len(task_list),
        "splits": {"train": f"0:{n_episodes}"},
    }
    write_json_atomically(work / INFO_PATH, info)
    write_json_atomically(work / FELT_META_PATH, felt_meta | {"complete": True})
    shutil.rmtree(parts)
    return {
        "frames": index_at,
        "video_bytes": video_bytes,
        "data_files": data_files,
        "video_files": video_files,
    }


def _write_data_files(
    work: Path,
    records: list[dict[str, Any]],
    info: dict[str, Any],
    task_index: dict[str, int],
    config: ExportConfig,
) -> tuple[list[dict[str, Any]], int]:
    """The data files: episodes' row groups copied in order (their ``task_index`` set), a new file
    when the size limit is reached. Returns the episodes table's rows so far and the file count."""
    parts = work / WORK_DIR
    schema = data_schema(info["features"])
    limit_data = config.data_file_size_mb * (1 << 20)
    chunks_size = int(info["chunks_size"])
    episodes_rows: list[dict[str, Any]] = []
    data_at, data_bytes, writer, data_files = (0, 0), 0, None, 0
    index_at = 0
    try:
        for record in records:
            folder = episode_folder(parts, record["index"])
            size = (folder / "data.parquet").stat().st_size
            if writer is not None and data_bytes + size >= limit_data:
                writer.close()
                writer, data_bytes = None, 0
                data_at = next_chunk_file(*data_at, chunks_size)
            if writer is None:
                path = work / info["data_path"].format(chunk_index=data_at[0], file_index=data_at[1])
                writer = ParquetFileWriter(path, schema)
                data_files += 1
            source = pq.ParquetFile(folder / "data.parquet")
            for g in range(source.num_row_groups):
                table = source.read_row_group(g)
                column = table.schema.get_field_index("task_index")
                table = table.set_column(
                    column,
                    "task_index",
                    pa.array(np.full(table.num_rows, task_index[record["task"]], dtype=np.int64)),
                )
                writer.write(table)
            data_bytes += size
            length = int(record["length"])
            episodes_rows.append(
                {
                    "episode_index": int(record["index"]),
                    "tasks": [record["task"]],
                    "length": length,
                    "data/chunk_index": data_at[0],
                    "data/file_index": data_at[1],
                    "dataset_from_index": index_at,
                    "dataset_to_index": index_at + length,
                }
            )
            index_at += length
    finally:
        if writer is not None:
            writer.close()
    return episodes_rows, data_files


def _join_camera_videos(
    work: Path,
    name: str,
    records: list[dict[str, Any]],
    info: dict[str, Any],
    fps: int,
    config: ExportConfig,
    episodes_rows: list[dict[str, Any]],
) -> tuple[int, int]:
    """One camera's episode videos joined into files rolled over at the size limit; each episode's
    row gets where its frames are, the feature its video ``info``. Returns (bytes, files) written."""
    parts = work / WORK_DIR
    limit_video = config.video_file_size_mb * (1 << 20)
    chunks_size = int(info["chunks_size"])
    groups: list[list[int]] = [[]]
    size = 0
    for record in records:
        part = episode_folder(parts, record["index"]) / f"{name}.mp4"
        part_size = part.stat().st_size
        if groups[-1] and size + part_size >= limit_video:
            groups.append([])
            size = 0
        groups[-1].append(int(record["index"]))
        size += part_size
    video_bytes, video_files = 0, 0
    at = (0, 0)
    for k, group in enumerate(groups):
        if k:
            at = next_chunk_file(*at, chunks_size)
        path = work / info["video_path"].format(video_key=name, chunk_index=at[0], file_index=at[1])
        spans = join_videos([episode_folder(parts, i) / f"{name}.mp4" for i in group], path, fps)
        video_bytes += path.stat().st_size
        video_files += 1
        for i, (t0, t1) in zip(group, spans, strict=True):
            episodes_rows[i] |= {
                f"videos/{name}/chunk_index": at[0],
                f"videos/{name}/file_index": at[1],
                f"videos/{name}/from_timestamp": t0,
                f"videos/{name}/to_timestamp": t1,
            }
    info["features"][name]["info"] = video_info(
        work / info["video_path"].format(video_key=name, chunk_index=0, file_index=0)
    )
    return video_bytes, video_files


def _write_meta(
    work: Path,
    records: list[dict[str, Any]],
    episodes_rows: list[dict[str, Any]],
    task_list: list[str],
) -> None:
    """The episodes table (with each episode's statistics), the tasks table and ``meta/stats.json``."""
    task_index = {t: i for i, t in enumerate(task_list)}
    episode_stats = [from_json(r["stats"]) for r in records]
    for record, stats in zip(records, episode_stats, strict=True):
        stats["task_index"] = feature_stats(
            np.full(int(record["length"]), task_index[record["task"]], np.int64)
        )
    for row, stats in zip(episodes_rows, episode_stats, strict=True):
        for feature, values in stats.items():
            for name, value in values.items():
                row[f"stats/{feature}/{name}"] = np.asarray(value).tolist()
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
    write_parquet(
        work / EPISODES_PATH.format(chunk_index=0, file_index=0), pa.Table.from_pylist(episodes_rows)
    )
    write_tasks(work / TASKS_PATH, task_list)
    write_json_atomically(work / STATS_PATH, to_json(aggregate_stats(episode_stats)))


__all__ = ["assemble"]
