"""CSV files: a header row of channel names, a unit row, then one row per sample.

o2diag writes a first comment line ``# o2diag {...}`` with the metadata as JSON, the ``time``
column first, and every value with the shortest representation that reads back to the same
``float64`` (round trip exact). Gaps in ``time`` separate the segments.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import pandas as pd

from o2diag._files import atomic_path
from o2diag.exceptions import FileFormatError
from o2diag.io._common import METADATA_KEY, decode_metadata, encode_metadata, storage_array
from o2diag.recording import Recording

__all__ = ["read_csv", "write_csv"]

#: pandas < 3 parses floats to the shortest round trip only when asked; 3.x does by default
ROUND_TRIP = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}


def write_csv(recording: Recording, path: str | os.PathLike[str]) -> Path:
    """Write ``recording`` as CSV (header row, unit row), atomically.

    Parameters
    ----------
    recording : Recording
        What to write.
    path : path-like
        Target ``.csv`` file.
    """
    columns = {"time": recording.time}
    columns.update({c: storage_array(c, recording[c]) for c in recording.channels})
    frame = pd.DataFrame(columns)
    target = Path(path)
    meta = encode_metadata(recording.metadata, recording.raster)
    try:
        with atomic_path(target) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(f"# {METADATA_KEY} {meta}\n")
            fh.write(",".join(frame.columns) + "\n")
            fh.write(",".join(["s"] + [recording.units[c] for c in recording.channels]) + "\n")
            frame.to_csv(fh, header=False, index=False, lineterminator="\n")
    except OSError as exc:
        raise FileFormatError(f"{target}: cannot write ({exc.strerror or exc})") from exc
    return target


def read_csv(path: str | os.PathLike[str]) -> Recording:
    """Read a CSV with a header row, an optional unit row and a ``time`` column [s].
    Parameters
    ----------
    path : path-like
        The file.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: cannot read as UTF-8 text ({exc})") from exc
    lines = text.splitlines()
    metadata: dict[str, object] = {}
    raster = None
    start = 0
    while start < len(lines) and lines[start].startswith("#"):
        body = lines[start][1:].strip()
        if body.startswith(METADATA_KEY + " "):
            metadata, raster = decode_metadata(body[len(METADATA_KEY) + 1:])
        start += 1
    if start >= len(lines) or not lines[start].strip():
        raise FileFormatError(f"{path}: empty file, expected a header row")
    header = [h.strip() for h in lines[start].split(",")]
    if "time" not in header:
        raise FileFormatError(f"{path}: no 'time' column in the header row {header[:5]}")
    body_start = start + 1
    units = dict.fromkeys(header, "-")
    if body_start < len(lines):
        cells = [c.strip() for c in lines[body_start].split(",")]
        if any(c and not _is_number(c) for c in cells):
            units = {h: (u or "-") for h, u in zip(header, cells, strict=False)}
            body_start += 1
    try:
        frame = pd.read_csv(io.StringIO("\n".join(lines[body_start:])), header=None,
                            names=header, dtype=np.float64,
                            **ROUND_TRIP)  # type: ignore[call-overload]
    except ValueError as exc:
        raise FileFormatError(f"{path}: non-numeric value in the data rows ({exc})") from exc
    if frame.empty:
        raise FileFormatError(f"{path}: no data rows")
    data = {c: frame[c].to_numpy(np.float64) for c in header if c != "time"}
    units.pop("time", None)
    return Recording.from_arrays(frame["time"].to_numpy(np.float64), data, units, metadata,
                                 raster, origin=str(path))


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return cell.lower() in {"nan", "inf", "-inf"}
    return True
