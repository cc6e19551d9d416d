"""Rows ↔ the Arrow columns of LeRobot's parquet data files: scalars, fixed-size lists for vectors,
nested lists for 2-D to 5-D arrays (``datasets.Array2D`` … ``Array5D`` storage)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from feltcli.base.errors import InputError


def row_shape(feature: Mapping[str, Any]) -> tuple[int, ...]:
    """The numpy row shape of a feature: ``[1]`` is a scalar column."""
    shape = tuple(int(s) for s in feature["shape"])
    return () if shape == (1,) else shape


def to_arrow(values: np.ndarray, feature: Mapping[str, Any]) -> pa.Array:
    """A feature's rows as the Arrow column LeRobot writes: scalars, fixed-size lists for vectors,
    nested lists for 2-D to 5-D arrays (``datasets.Array2D`` … ``Array5D`` storage)."""
    shape = row_shape(feature)
    values = np.ascontiguousarray(values, dtype=np.dtype(feature["dtype"]))
    if values.shape[1:] != shape:
        raise InputError(f"rows of shape {values.shape[1:]} for a feature of shape {list(shape)}")
    flat = pa.array(values.reshape(-1))
    if not shape:
        return flat
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(flat, shape[0])
    array: pa.Array = flat
    for size in reversed(shape):
        n = len(array) // size
        array = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * size), array)
    return array


def arrow_type(feature: Mapping[str, Any]) -> pa.DataType:
    shape = row_shape(feature)
    value = pa.from_numpy_dtype(np.dtype(feature["dtype"]))
    if not shape:
        return value
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    for _ in shape:
        value = pa.list_(value)
    return value


def data_schema(features: Mapping[str, Mapping[str, Any]]) -> pa.Schema:
    """The data files' schema: one column per non-video feature, in the declared order."""
    return pa.schema(
        [pa.field(k, arrow_type(f)) for k, f in features.items() if f["dtype"] not in ("video", "image")]
    )


def from_arrow(column: pa.Array | pa.ChunkedArray, feature: Mapping[str, Any]) -> np.ndarray:
    """A data column back to ``(N, *shape)`` numpy rows of the feature's dtype."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    n = len(column)
    shape = row_shape(feature)
    array = column
    while (
        pa.types.is_list(array.type)
        or pa.types.is_fixed_size_list(array.type)
        or pa.types.is_large_list(array.type)
    ):
        array = array.flatten()
    flat = array.to_numpy(zero_copy_only=False)
    return np.asarray(flat, dtype=np.dtype(feature["dtype"])).reshape(n, *shape)


__all__ = ["arrow_type", "data_schema", "from_arrow", "row_shape", "to_arrow"]
