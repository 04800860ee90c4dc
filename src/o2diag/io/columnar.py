"""Parquet files through pyarrow.

One table: ``time`` [s], then the channels (``float64``, flags ``uint8``), a ``segment`` column
(``int32``) holding each sample's segment index. Each field's unit is in its field metadata
(``unit``); the recording's metadata is JSON in the schema metadata under ``o2diag``.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np

from o2diag._files import atomic_path
from o2diag.exceptions import FileFormatError
from o2diag.io._common import METADATA_KEY, decode_metadata, encode_metadata, storage_array
from o2diag.recording import Recording, Segment

__all__ = ["read_parquet", "write_parquet"]


def write_parquet(recording: Recording, path: str | os.PathLike[str]) -> Path:
    """Write ``recording`` as Parquet, atomically.

    Parameters
    ----------
    recording : Recording
        What to write.
    path : path-like
        Target ``.parquet`` file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    seg_index = np.concatenate([np.full(s.n_samples, i, np.int32)
                                for i, s in enumerate(recording.segments)])
    fields = [pa.field("time", pa.float64(), metadata={"unit": "s"}),
              pa.field("segment", pa.int32(), metadata={"unit": "-"})]
    arrays = [pa.array(recording.time), pa.array(seg_index)]
    for name in recording.channels:
        values = storage_array(name, recording[name])
        arr = pa.array(values)
        fields.append(pa.field(name, arr.type, metadata={"unit": recording.units[name]}))
        arrays.append(arr)
    meta = encode_metadata(recording.metadata, recording.raster)
    schema = pa.schema(fields, metadata={METADATA_KEY: meta})
    table = pa.Table.from_arrays(arrays, schema=schema)
    target = Path(path)
    try:
        with atomic_path(target) as tmp:
            pq.write_table(table, tmp, compression="zstd")
    except OSError as exc:
        raise FileFormatError(f"{target}: cannot write ({exc})") from exc
    return target


def read_parquet(path: str | os.PathLike[str]) -> Recording:
    """Read a Parquet file with a ``time`` column [s] (and optionally ``segment``).
    Parameters
    ----------
    path : path-like
        The file.
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ...
        raise FileFormatError(f"{path}: not a readable Parquet file ({exc})") from exc
    schema_meta = table.schema.metadata or {}
    raw = schema_meta.get(METADATA_KEY.encode())
    metadata, raster = decode_metadata(raw.decode() if raw else None)
    names = table.column_names
    if "time" not in names:
        raise FileFormatError(f"{path}: no 'time' column (columns: {names[:5]})")
    units = {}
    data = {}
    for field in table.schema:
        if field.name in ("time", "segment"):
            continue
        fmeta = field.metadata or {}
        units[field.name] = fmeta.get(b"unit", b"-").decode()
        try:
            data[field.name] = table.column(field.name).to_numpy().astype(np.float64)
        except Exception as exc:
            raise FileFormatError(f"{path}: column {field.name!r} is not numeric") from exc
    time = table.column("time").to_numpy().astype(np.float64)
    if "segment" in names:
        seg = table.column("segment").to_numpy()
        cuts = np.flatnonzero(np.diff(seg)) + 1
        bounds = np.r_[0, cuts, time.size]
        segments = [Segment(time[a:b], {k: v[a:b] for k, v in data.items()})
                    for a, b in itertools.pairwise(bounds)]
        return Recording(segments, units, metadata, raster, origin=str(path))
    return Recording.from_arrays(time, data, units, metadata, raster, origin=str(path))
