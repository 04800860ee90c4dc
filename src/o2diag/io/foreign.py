"""Raw readers for files o2diag did not write: MDF 3/4 with several rasters, CSV, Parquet.

Each returns a :class:`~o2diag.io.raw.RawLog` (every numeric channel on its own time base);
:func:`~o2diag.io.raw.build_recording` maps and resamples it.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from o2diag.exceptions import FileFormatError
from o2diag.io.raw import RawChannel, RawLog

__all__ = ["read_raw_csv", "read_raw_mdf", "read_raw_parquet"]

_TIME_NAMES = ("time", "t", "timestamp", "zeit", "time_s", "sec", "seconds")
_DELIMITERS = (",", ";", "\t", "|")


def _unique(name: str, taken: Mapping[str, object], notes: list[str]) -> str:
    base = name.strip() or "unnamed"
    new, i = base, 2
    while new in taken:
        new, i = f"{base} ({i})", i + 1
    if new != name:
        notes.append(f"channel {name!r} renamed {new!r} (empty or repeated name)")
    return new


def read_raw_mdf(path: str | os.PathLike[str]) -> RawLog:
    """Every channel of an MDF 3 or 4 file, each on its group's time base; decoded in a
    child process (:func:`o2diag.io.mdf.decode_isolated`).

    Parameters
    ----------
    path : path-like
        ``.mf4`` or ``.mdf`` / ``.dat`` file.
    """
    from o2diag.io.mdf import decode_isolated

    result: RawLog = decode_isolated(_read_raw_mdf_here, path)
    return result


def _read_raw_mdf_here(path: str) -> RawLog:
    from o2diag.io.mdf import open_mdf

    mdf = open_mdf(path)
    log = RawLog(str(path), "mdf")
    try:
        for gi, group in enumerate(list(mdf.groups)):
            master = mdf.masters_db.get(gi)
            wanted = [(ch.name, gi, ci) for ci, ch in enumerate(group.channels)
                      if ci != master]
            for sig in mdf.select(wanted) if wanted else []:
                samples = np.asarray(sig.samples)
                if samples.dtype.kind not in "biuf" or samples.ndim != 1:
                    log.notes.append(f"channel {sig.name!r} in group {gi} is not numeric; "
                                     "skipped")
                    log.non_numeric.add(sig.name)
                    continue
                name = _unique(sig.name, log.channels, log.notes)
                log.channels[name] = RawChannel(name, np.asarray(sig.timestamps, np.float64),
                                                samples.astype(np.float64), sig.unit or "")
    except FileFormatError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: cannot read MDF content ({exc})") from exc
    finally:
        mdf.close()
    if not log.channels:
        raise FileFormatError(f"{path}: no numeric channel with samples")
    return log


def _sniff(header: str, sample: list[str], delimiter: str | None,
           decimal: str | None) -> tuple[str, str]:
    if delimiter is None:
        counts = {d: header.count(d) for d in _DELIMITERS}
        delimiter = max(counts, key=lambda d: counts[d])
        if counts[delimiter] == 0:
            delimiter = ","
    if decimal is None:
        decimal = "."
        if delimiter != ",":
            body = "\n".join(sample)
            if re.search(r"\d,\d", body) and not re.search(r"\d\.\d", body):
                decimal = ","
    return delimiter, decimal


def _number(cell: str, decimal: str) -> float | None:
    text = cell.strip().strip('"')
    if decimal == ",":
        text = text.replace(",", ".")
    try:
        return float(text)
    except ValueError:
        return None


def read_raw_csv(path: str | os.PathLike[str], delimiter: str | None = None,
                 decimal: str | None = None, time: str | None = None) -> RawLog:
    """A CSV export: header row, optional unit row, delimiter and decimal mark detected.

    Parameters
    ----------
    path : path-like
        The file (UTF-8, or Latin-1 as many tools write; a BOM is accepted).
    delimiter : str, optional
        Column separator; detected from the header row among , ; tab |.
    decimal : str, optional
        Decimal mark, ``"."`` or ``","``; detected from the data.
    time : str, optional
        Name of the time column [s]; default a column called time, t, timestamp, ... or the
        first one.
    """
    raw_bytes = Path(path).read_bytes()
    try:
        text = raw_bytes.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw_bytes.decode("latin-1")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise FileFormatError(f"{path}: empty file, expected a header row")
    delimiter, decimal = _sniff(lines[0], lines[1:50], delimiter, decimal)
    rows = list(csv.reader(io.StringIO("\n".join(lines)), delimiter=delimiter))
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    units = [""] * len(header)
    if body and sum(_number(c, decimal) is None and c.strip() != "" for c in body[0]) \
            > len(header) / 2:
        units = [u.strip() for u in body[0]] + [""] * (len(header) - len(body[0]))
        body = body[1:]
    if not body:
        raise FileFormatError(f"{path}: no data rows")
    log = RawLog(str(path), "csv")
    width = len(header)
    short = sum(len(r) < width for r in body)
    if short:
        log.notes.append(f"{short} row(s) with fewer than {width} cells (missing values)")
    matrix = np.full((len(body), width), np.nan)
    text_cells = np.zeros(width, int)
    for i, row in enumerate(body):
        for j, cell in enumerate(row[:width]):
            value = _number(cell, decimal)
            if value is None:
                if cell.strip():
                    text_cells[j] += 1
            else:
                matrix[i, j] = value
    lower = [h.lower() for h in header]
    if time is not None:
        if time not in header:
            raise FileFormatError(f"{path}: no time column {time!r} (columns: {header[:6]})")
        ti = header.index(time)
    else:
        ti = next((lower.index(n) for n in _TIME_NAMES if n in lower), 0)
    t = matrix[:, ti]
    good = np.isfinite(t)
    if not good.any():
        raise FileFormatError(f"{path}: time column {header[ti]!r} holds no numbers")
    if (~good).sum():
        log.notes.append(f"{int((~good).sum())} row(s) without a time stamp dropped")
    time_unit = units[ti] or "s"
    from o2diag.io.units import convert

    t = convert(t[good], time_unit, "s", where=f"{path}: {header[ti]}")
    for j, name in enumerate(header):
        if j == ti:
            continue
        values = matrix[good, j]
        if text_cells[j] > 0.5 * len(body):
            log.notes.append(f"column {name!r} is not numeric; skipped")
            log.non_numeric.add(name)
            continue
        key = _unique(name, log.channels, log.notes)
        log.channels[key] = RawChannel(key, t, values, units[j])
    return log


def read_raw_parquet(path: str | os.PathLike[str], time: str | None = None) -> RawLog:
    """A Parquet table: a time column [s] and numeric columns (unit in field metadata).

    Parameters
    ----------
    path : path-like
        The file.
    time : str, optional
        Name of the time column; default as for CSV.
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:
        raise FileFormatError(f"{path}: not a readable Parquet file ({exc})") from exc
    names = table.column_names
    lower = [n.lower() for n in names]
    if time is None:
        tname = next((names[lower.index(n)] for n in _TIME_NAMES if n in lower), names[0])
    elif time in names:
        tname = time
    else:
        raise FileFormatError(f"{path}: no time column {time!r} (columns: {names[:6]})")
    try:
        t = table.column(tname).to_numpy().astype(np.float64)
    except Exception as exc:
        raise FileFormatError(f"{path}: time column {tname!r} is not numeric") from exc
    log = RawLog(str(path), "parquet")
    for fld in table.schema:
        if fld.name in (tname, "segment"):
            continue
        try:
            values = table.column(fld.name).to_numpy().astype(np.float64)
        except Exception:
            log.notes.append(f"column {fld.name!r} is not numeric; skipped")
            log.non_numeric.add(fld.name)
            continue
        unit = (fld.metadata or {}).get(b"unit", b"").decode()
        log.channels[fld.name] = RawChannel(fld.name, t, values, unit)
    return log
