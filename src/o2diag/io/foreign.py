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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ChannelError, FileFormatError
from o2diag.io.raw import (
    RawChannel,
    RawLog,
    drop_truncated_row,
    header_parts,
    match_channel,
)

__all__ = ["read_raw_csv", "read_raw_mdf", "read_raw_parquet"]

_TIME_NAMES = ("time", "t", "timestamp", "zeit", "time_s", "sec", "seconds")
_DELIMITERS = (",", ";", "\t", "|")
#: Metadata lines that loggers write before the header (DS1 / ScorpionEFI).
_PREAMBLES = ("DS1 ", "DS1,", "SCORPION")
#: A column with values in fewer rows than this share is a slow channel between blanks.
SPARSE_SHARE = 0.75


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


@dataclass
class _Layout:
    """Where a text log's rows are: its header, unit and alias rows, and its data."""

    header: int
    units: int | None = None
    aliases: int | None = None
    logger: str | None = None
    preamble: list[str] = field(default_factory=list)
    body: int | None = None  # first data line, where it does not follow the header's rows
    time: str | None = None  # the logger's time column, where it is not found by name


#: EvoScan (Mitsubishi MUT): its first columns, and the one that holds the time [s].
_EVOSCAN = ("logid", "logentrydate", "logentrytime", "logentryseconds")


def _cells(line: str, delimiter: str) -> list[str]:
    return next(csv.reader([line], delimiter=delimiter), [])


def _layout(lines: list[str], delimiter: str) -> _Layout:
    """Find the header among a log's first lines (logger formats detected by content).

    - ME7Logger (VAG ME7): info lines, then a ``TimeStamp`` row of ECU variables, a unit
      row and an alias row;
    - DS1 / ScorpionEFI (VAG MED17) and loggers alike: metadata lines before the header,
      told by their far smaller number of cells;
    - ``#`` and ``;`` comment lines before the header.
    """
    hpt = _hp_tuners(lines, delimiter)
    if hpt is not None:
        return hpt
    for i, ln in enumerate(lines[:200]):
        lead = _cells(ln, delimiter)[:1]
        if lead and lead[0].strip() == "TimeStamp":
            info = [c.strip(" ,;") for c in lines[:i]]
            info = [c for c in info if c.strip("#=- ")]
            me7 = next((c for c in info if "me7" in c.lower() and "logger" in c.lower()),
                       "ME7Logger")
            return _Layout(i, i + 1, i + 2, me7, info)
    content = [i for i, ln in enumerate(lines) if ln.strip()
               and not ln.lstrip().startswith(("#", ";"))]
    if not content:
        return _Layout(0)
    cells = [_cells(lines[i], delimiter) for i in content[:60]]
    widths = [len(c) for c in cells]
    common = max(set(widths[1:] or widths), key=(widths[1:] or widths).count)

    def names(row: list[str]) -> bool:  # a header: mostly text
        return sum(_number(c, ".") is None for c in row) > len(row) / 2
    first = next((k for k, (w, row) in enumerate(zip(widths, cells, strict=True))
                  if w >= 0.8 * common and names(row)
                  and not lines[content[k]].lstrip().upper().startswith(_PREAMBLES)), 0)
    header = content[first]
    preamble = [lines[i].strip() for i in range(header) if lines[i].strip()]
    logger = None
    if preamble and preamble[-1].upper().startswith(_PREAMBLES):
        logger = preamble[-1].split(",")[0].strip()
    columns = [c.strip().lower() for c in _cells(lines[header], delimiter)]
    if all(n in columns for n in _EVOSCAN):
        return _Layout(header, None, None, "EvoScan", preamble, time="LogEntrySeconds")
    return _Layout(header, None, None, logger, preamble)


def _hp_tuners(lines: list[str], delimiter: str) -> _Layout | None:
    """HP Tuners VCM Scanner's CSV export: a ``[Channel Information]`` section (a row of
    channel ids, a row of names, a row of units) and the samples under ``[Channel Data]``;
    the ``Offset`` column is the time [s]."""
    marks = {ln.strip().strip(delimiter).strip(): i for i, ln in enumerate(lines[:400])
             if ln.strip().startswith("[")}
    info, data = marks.get("[Channel Information]"), marks.get("[Channel Data]")
    if info is None or data is None or data < info:
        return None
    rows = [i for i in range(info + 1, data) if lines[i].strip(delimiter + " \t")]
    if not rows:
        return None
    named = [i for i in rows if sum(_number(c, ".") is None and bool(c.strip())
                                    for c in _cells(lines[i], delimiter)) > 1]
    if not named:
        return None
    header = named[0]
    units = next((i for i in rows if i > header), None)
    preamble = [lines[i].strip() for i in range(info) if lines[i].strip()]
    version = next((p.strip(delimiter) for p in preamble if "hp tuners" in p.lower()), None)
    return _Layout(header, units, None, version or "HP Tuners VCM Scanner", preamble,
                   body=data + 1, time="Offset")


def _is_unit_row(row: list[str], decimal: str) -> bool:
    """The row under the header holds units: most of its filled cells are text (cells left
    empty for dimensionless channels do not count)."""
    filled = [c for c in row if c.strip()]
    return bool(filled) and sum(_number(c, decimal) is None for c in filled) > len(filled) / 2


def _decode(raw_bytes: bytes) -> str:
    try:
        return raw_bytes.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw_bytes.decode("latin-1")


def read_raw_csv(path: str | os.PathLike[str], delimiter: str | None = None,
                 decimal: str | None = None, time: str | None = None,
                 time_unit: str | None = None, allow_truncated: bool | None = None) -> RawLog:
    """A CSV export: header row, optional unit row, delimiter and decimal mark detected.

    Logger layouts are recognised by their content: MHD (a byte-order mark, the logger's
    version in the last header cell), DS1 / ScorpionEFI (a metadata line before the header;
    slow channels with blank cells between their refreshes), ME7Logger (info lines, then
    ``TimeStamp`` variable, unit and alias rows, space-padded cells). A header that carries
    its unit (``MAF (g/s)``, ``Eng spd(nmot_w)(1/min)``) gives it where no unit row does, and
    the label and variable become aliases a channel map may use.

    Parameters
    ----------
    path : path-like
        The file (UTF-8, or Latin-1 as many tools write; a BOM is accepted).
    delimiter : str, optional
        Column separator; detected from the header row among , ; tab |.
    decimal : str, optional
        Decimal mark, ``"."`` or ``","``; detected from the data.
    time : str, optional
        Name of the time column [s] (a name, label or alias); default a column called time,
        t, timestamp, ... or the first one.
    time_unit : str, optional
        Unit of the time column where the file gives none (default s).
    allow_truncated : bool, optional
        A file cut off mid-row is read up to its last whole row (with a note) instead of
        refused; default as ``o2diag --allow-truncated`` set it
        (:func:`~o2diag.io.raw.drop_truncated_row`).
    """
    text = _decode(Path(path).read_bytes())
    lines = text.splitlines()
    if not any(ln.strip() for ln in lines):
        raise FileFormatError(f"{path}: empty file, expected a header row")
    probe = [ln for ln in lines[:200] if ln.strip() and not ln.lstrip().startswith(("#", ";"))]
    if not probe:
        raise FileFormatError(f"{path}: only comment lines (# or ;), expected a header row")
    first = next((ln for ln in probe if any(d in ln for d in _DELIMITERS)), probe[0])
    delimiter, decimal = _sniff(first, probe[1:50], delimiter, decimal)
    layout = _layout(lines, delimiter)
    extra = [i for i in (layout.units, layout.aliases) if i is not None]
    body = layout.body if layout.body is not None else layout.header + 1 + len(extra)
    body_lines = [ln for ln in lines[body:] if ln.strip() and not ln.lstrip().startswith("#")]
    body_text = "\n".join(body_lines)
    rows = list(csv.reader(io.StringIO(body_text), delimiter=delimiter))
    read_rows = len(rows)  # before a unit row or a cut-off last row is taken off
    header = [h.strip() for h in _cells(lines[layout.header], delimiter)]
    log = RawLog(str(path), "csv", logger=layout.logger, header=layout.preamble)
    if header and re.match(r"^MHD\b", header[-1]):  # MHD writes its version as a column
        log.logger = header[-1]
        header = header[:-1]
        rows = [r[:len(header)] for r in rows]
    elif header and header[-1].startswith("AP Info"):  # COBB Accessport: its version too
        log.logger = "COBB Accessport " + header[-1][len("AP Info"):].strip(" :")
        header = header[:-1]
        rows = [r[:len(header)] for r in rows]
    while header and not header[-1] and all(len(r) < len(header) or not r[len(header) - 1]
                                            .strip() for r in rows[:50]):
        header = header[:-1]  # trailing delimiter padding
    width = len(header)
    units = [""] * width
    aliases: list[tuple[str, ...]] = [()] * width
    if layout.units is not None:
        units = ([u.strip() for u in _cells(lines[layout.units], delimiter)]
                 + [""] * width)[:width]
    if layout.aliases is not None:
        names = ([a.strip() for a in _cells(lines[layout.aliases], delimiter)]
                 + [""] * width)[:width]
        aliases = [(a,) if a else () for a in names]
    elif rows and _is_unit_row(rows[0], decimal):
        units = [u.strip() for u in rows[0]] + [""] * (width - len(rows[0]))
        rows = rows[1:]
    first_row = read_rows - len(rows)
    if not rows:
        raise FileFormatError(f"{path}: no data rows")
    rows = drop_truncated_row(rows, width, text, str(path), allow_truncated, log.notes)
    if layout.logger:
        log.notes.append(f"logger: {log.logger}")
    for j, name in enumerate(header):
        parts, unit = header_parts(name)
        aliases[j] = aliases[j] + parts
        if not units[j] and unit:
            units[j] = unit
    short = sum(len(r) < width for r in rows)
    if short:
        log.notes.append(f"{short} row(s) with fewer than {width} cells (missing values)")
    matrix, text_cells = _numbers(rows, width, decimal, body_text, delimiter, read_rows,
                                  first_row)
    if time is None and layout.time is not None and layout.time in header:
        time = layout.time
    if time is not None:
        try:
            ti = header.index(match_channel(time, dict(zip(header, aliases, strict=True)),
                                            f"{path}: time"))
        except ChannelError:
            raise FileFormatError(f"{path}: no time column {time!r} (columns: "
                                  f"{header[:6]})") from None
    else:
        lower = [h.lower() for h in header]
        ti = next((lower.index(n) for n in _TIME_NAMES if n in lower),
                  next((j for j, a in enumerate(aliases)
                        if any(x.lower() in _TIME_NAMES for x in a)), 0))
    t = matrix[:, ti]
    good = np.isfinite(t)
    if not good.any():
        raise FileFormatError(f"{path}: time column {header[ti]!r} holds no numbers")
    if (~good).sum():
        log.notes.append(f"{int((~good).sum())} row(s) without a time stamp dropped")
    from o2diag.io.units import convert

    unit_t = units[ti] or time_unit or _milliseconds(t[good], log.notes, header[ti]) or "s"
    t = convert(t[good], unit_t, "s", where=f"{path}: {header[ti]}")
    for j, name in enumerate(header):
        if j == ti:
            continue
        values = matrix[good, j]
        if text_cells[j] > 0.5 * len(rows):
            log.notes.append(f"column {name!r} is not numeric; skipped")
            log.non_numeric.add(name)
            continue
        present = np.isfinite(values)
        key = _unique(name, log.channels, log.notes)
        if present.sum() >= 2 and present.mean() < SPARSE_SHARE:
            # refreshed slower than the frame, blank between refreshes: its own time base
            log.channels[key] = RawChannel(key, t[present], values[present], units[j],
                                           aliases[j], held=True)
        else:
            log.channels[key] = RawChannel(key, t, values, units[j], aliases[j])
    held = [c for c in log.channels.values() if c.held]
    if held:
        log.notes.append(f"{len(held)} channel(s) refreshed slower than the log's frame "
                         "(blank cells between): each on its own time base, held between "
                         "refreshes")
    return log


def _numbers(rows: list[list[str]], width: int, decimal: str, body_text: str, delimiter: str,
             read_rows: int, first_row: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The data rows as numbers (NaN where a cell is empty or text) and, per column, how many
    cells hold text.

    The C parser of pandas reads the body once; a column it reads as numbers is taken as it
    is (the same floats as Python's ``float``: round-trip parsing), every other column, and
    the whole body where the parser disagrees with the rows (a quoted line end, a row wider
    than the first), is read cell by cell (:func:`_number`)."""
    import pandas as pd

    from o2diag.io.text import ROUND_TRIP

    matrix = np.full((len(rows), width), np.nan)
    text_cells = np.zeros(width, np.int64)
    frame = None
    try:
        frame = pd.read_csv(io.StringIO(body_text), sep=delimiter, header=None,
                            skiprows=first_row, keep_default_na=False, na_values=[""],
                            decimal=decimal, engine="c", quotechar='"',
                            **ROUND_TRIP)  # type: ignore[call-overload]
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        frame = None
    if frame is not None and len(frame) != read_rows - first_row:
        frame = None
    slow = list(range(width))
    if frame is not None:
        part = frame.iloc[:len(rows)]
        slow = []
        for j in range(width):
            column = part[j] if j < part.shape[1] else None
            if column is not None and column.dtype.kind in "fiu":
                matrix[:, j] = column.to_numpy(np.float64)
            elif column is None:
                continue  # no row reaches this column: missing throughout
            else:
                slow.append(j)
    for j in slow:
        for i, row in enumerate(rows):
            if j < len(row):
                cell = row[j]
                value = _number(cell, decimal)
                if value is None:
                    if cell.strip():
                        text_cells[j] += 1
                else:
                    matrix[i, j] = value
    return matrix, text_cells


#: A time column without a unit whose stamps are whole numbers stepping by at least this
#: much is in milliseconds (RomRaider, Tactrix and many loggers count ms): no logger samples
#: a drive every 5 s or slower [-].
MS_TIME_STEP = 5.0


def _milliseconds(t: NDArray[np.float64], notes: list[str], name: str) -> str | None:
    """``"ms"`` where a unitless time column counts milliseconds (whole numbers, a median
    step of :data:`MS_TIME_STEP` or more), with a note; else None."""
    if t.size < 3 or not np.all(t == np.round(t)):
        return None
    step = float(np.median(np.diff(t)))
    if step < MS_TIME_STEP:
        return None
    notes.append(f"time column {name!r} has no unit and counts whole steps of {step:g}: read "
                 "as milliseconds (give the unit in the map, time = { name, unit }, if not)")
    return "ms"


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
