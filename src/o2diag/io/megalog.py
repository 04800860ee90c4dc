"""MegaLogViewer logs (Speeduino, MegaSquirt): text ``.msl`` and binary ``.mlg``.

Layouts as documented in ``../shared/data/logs/SOURCES.md`` (from the public format and its
open-source readers). MLG: big-endian header, one descriptor per field, then data blocks (type 0,
with a checksum: sum of the field bytes mod 256) and marker blocks (type 1); physical value =
(raw + transform) × scale; the ``Time`` field is the time base.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from o2diag.exceptions import FileFormatError
from o2diag.io.raw import RawChannel, RawLog, drop_truncated_row

__all__ = ["read_raw_mlg", "read_raw_msl"]

_MLG_TYPES = {0: "u1", 1: "i1", 2: ">u2", 3: ">i2", 4: ">u4", 5: ">i4", 6: ">i8", 7: ">f4",
              10: "u1", 11: ">u2", 12: ">u4"}
#: Field types the published format (scalars 0–7, bit fields 10–12) does not list, read by
#: the bit fields' pattern (every third code 1, 2 and 4 bytes: 13/16 → 1, 14/17 → 2,
#: 15/18 → 4 bytes, unsigned) where their sizes then add up to the header's record length;
#: the reader says so in a note. Current TunerStudio / Speeduino firmware writes 16–18.
_MLG_INFERRED = {13: "u1", 14: ">u2", 15: ">u4", 16: "u1", 17: ">u2", 18: ">u4"}


def read_raw_msl(path: str | os.PathLike[str], allow_truncated: bool | None = None) -> RawLog:
    """A MegaLogViewer text log: info lines, a ``Time`` header, optional units, rows.

    Parameters
    ----------
    path : path-like
        The ``.msl`` file. ``MARK`` lines become markers; words in bit-field columns are
        missing values.
    allow_truncated : bool, optional
        Read a file cut off mid-row up to its last whole row instead of refusing it
        (:func:`~o2diag.io.raw.drop_truncated_row`).
    """
    raw = Path(path).read_bytes()
    text = raw.decode("utf-8", errors="replace")
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.split("\t", 1)[0].strip() == "Time"),
                 None)
    if start is None:
        raise FileFormatError(f"{path}: no header line starting with 'Time' (not an MSL log)")
    header = [h.strip() for h in lines[start].split("\t")]
    width = len(header)
    rows: list[list[str]] = []
    marks: list[tuple[int, str]] = []
    units = [""] * width
    for ln in lines[start + 1:]:
        if not ln.strip():
            continue
        if ln.startswith("MARK"):
            marks.append((len(rows), ln.strip()))
            continue
        rows.append(ln.split("\t"))
    if rows:
        first = rows[0]
        numeric = sum(_is_float(c) for c in first)
        if numeric < width / 2:
            units = [c.strip() for c in first] + [""] * (width - len(first))
            rows = rows[1:]
            marks = [(max(i - 1, 0), m) for i, m in marks]
    if not rows:
        raise FileFormatError(f"{path}: no data rows after the header")
    notes: list[str] = []
    rows = drop_truncated_row(rows, width, text, str(path), allow_truncated, notes)
    matrix = np.full((len(rows), width), np.nan)
    for i, row in enumerate(rows):
        for j, cell in enumerate(row[:width]):
            try:
                matrix[i, j] = float(cell)
            except ValueError:
                pass
    log = RawLog(str(path), "msl", notes=notes)
    t = matrix[:, 0]
    good = np.isfinite(t)
    if not good.any():
        raise FileFormatError(f"{path}: the Time column holds no numbers")
    if (~good).sum():
        log.notes.append(f"{int((~good).sum())} row(s) without a time stamp dropped")
    for j, name in enumerate(header[1:], start=1):
        col = matrix[good, j]
        if np.all(np.isnan(col)):
            log.notes.append(f"column {name!r} holds no numbers; skipped")
            log.non_numeric.add(name)
            continue
        key = name or f"field_{j}"
        if key in log.channels:
            key = f"{key} ({j})"
        log.channels[key] = RawChannel(key, t[good], col, units[j])
    times = t[good]
    log.markers = [(float(times[min(i, times.size - 1)]), m) for i, m in marks]
    return log


def _is_float(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _field_types(path: str | os.PathLike[str], data: bytes, offset: int, desc_size: int,
                 n_fields: int, record_length: int) -> dict[int, str]:
    """The dtype of every field type the descriptors use: the published ones, and the
    unlisted ones by :data:`_MLG_INFERRED` where the sizes then add up to the record length;
    else FileFormatError naming the type and the field."""
    kinds = [data[offset + i * desc_size] for i in range(n_fields)]
    types = {k: _MLG_TYPES[k] for k in set(kinds) if k in _MLG_TYPES}
    unknown = sorted(set(kinds) - set(types))
    if not unknown:
        return types
    first = kinds.index(unknown[0])
    guess = {k: _MLG_INFERRED[k] for k in unknown if k in _MLG_INFERRED}
    size = sum(np.dtype({**types, **guess}.get(k, "u1")).itemsize for k in kinds)
    if len(guess) == len(unknown) and size == record_length:
        return {**types, **guess}
    raise FileFormatError(f"{path}: field {first} has unknown type {unknown[0]} (byte "
                          f"{offset + first * desc_size}); the types this reader knows "
                          f"({sorted(_MLG_TYPES)}, and {sorted(_MLG_INFERRED)} by size) do not "
                          f"add up to the record length of {record_length} bytes")


def read_raw_mlg(path: str | os.PathLike[str]) -> RawLog:
    """A MegaLogViewer binary log (MLVLG, format version 1 or 2).

    Parameters
    ----------
    path : path-like
        The ``.mlg`` file. A truncated or damaged file raises FileFormatError naming the byte
        offset.
    """
    data = Path(path).read_bytes()
    size = len(data)

    def need(offset: int, length: int, what: str) -> None:
        if offset + length > size:
            raise FileFormatError(f"{path}: truncated at byte {size} (reading {what} at byte "
                                  f"{offset})")

    need(0, 8, "header")
    if data[:6] != b"MLVLG\0":
        raise FileFormatError(f"{path}: not an MLG file (no MLVLG signature)")
    (version,) = struct.unpack(">H", data[6:8])
    if version not in (1, 2):
        raise FileFormatError(f"{path}: unknown MLG format version {version}")
    if version == 1:
        need(8, 14, "header")
        _, _, begin, record_length, n_fields = struct.unpack(">IHIHH", data[8:22])
        offset, desc_size = 22, 55
    else:
        need(8, 16, "header")
        _, _, begin, record_length, n_fields = struct.unpack(">IIIHH", data[8:24])
        offset, desc_size = 24, 89
    need(offset, n_fields * desc_size, "field descriptors")
    dtype_fields = []
    scales = []
    names: list[str] = []
    units = []
    types = _field_types(path, data, offset, desc_size, n_fields, record_length)
    inferred: dict[int, int] = {}
    for i in range(n_fields):
        d = data[offset + i * desc_size: offset + (i + 1) * desc_size]
        kind = d[0]
        if kind not in _MLG_TYPES:
            inferred[kind] = inferred.get(kind, 0) + 1
        name = d[1:35].split(b"\0", 1)[0].decode("latin-1").strip() or f"field_{i}"
        while name in names:
            name = f"{name} ({i})"
        names.append(name)
        units.append(d[35:45].split(b"\0", 1)[0].decode("latin-1").strip())
        if kind < 8:
            scale, transform = struct.unpack(">ff", d[46:54])
        else:
            scale, transform = 1.0, 0.0
        scales.append((scale, transform))
        dtype_fields.append((f"f{i}", types[kind]))
    dtype = np.dtype(dtype_fields)
    if dtype.itemsize != record_length:
        raise FileFormatError(f"{path}: field sizes add up to {dtype.itemsize} bytes, the "
                              f"header says records of {record_length}")
    if not offset + n_fields * desc_size <= begin <= size:
        raise FileFormatError(f"{path}: data start {begin} outside the file ({size} bytes)")
    records: list[bytes] = []
    marks = []
    p = begin
    block = 4 + record_length + 1
    while p < size:
        kind = data[p]
        if kind == 0:
            need(p, block, f"record {len(records)}")
            body = data[p + 4: p + 4 + record_length]
            if sum(body) % 256 != data[p + 4 + record_length]:
                raise FileFormatError(f"{path}: checksum error in record {len(records)} at "
                                      f"byte {p}")
            records.append(body)
            p += block
        elif kind == 1:
            need(p, 54, "marker")
            marks.append((len(records), data[p + 4:p + 54].split(b"\0", 1)[0]
                          .decode("latin-1").strip()))
            p += 54
        else:
            raise FileFormatError(f"{path}: unknown block type {kind} at byte {p}")
    if not records:
        raise FileFormatError(f"{path}: no data records")
    table = np.frombuffer(b"".join(records), dtype=dtype)
    log = RawLog(str(path), "mlg")
    for kind, count in sorted(inferred.items()):
        log.notes.append(f"field type {kind} ({count} field(s)) is not in the published "
                         f"format: read as {np.dtype(types[kind]).itemsize}-byte unsigned bit "
                         "fields, the size that makes the records add up")
    values = {}
    for i, name in enumerate(names):
        scale, transform = scales[i]
        values[name] = (table[f"f{i}"].astype(np.float64) + transform) * scale
    if "Time" not in values:
        raise FileFormatError(f"{path}: no 'Time' field")
    t = values.pop("Time")
    for i, name in enumerate(names):
        if name != "Time":
            log.channels[name] = RawChannel(name, t, values[name], units[i])
    log.markers = [(float(t[min(i, t.size - 1)]), m) for i, m in marks]
    return log
