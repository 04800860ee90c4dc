"""Raw logs, as files hold them, and their conversion into a Recording.

A reader returns a :class:`RawLog`: every numeric channel with its own time base and unit.
:func:`build_recording` then checks time (monotonic, duplicates, gaps), maps channels through a
:class:`~o2diag.io.channelmap.ChannelMap`, converts units and resamples everything onto one
raster, split into segments at the logging gaps (never interpolated across).
"""

from __future__ import annotations

import difflib
import logging
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.conventions import CANONICAL_CHANNELS, is_flag
from o2diag.exceptions import ChannelError, FileFormatError
from o2diag.io.channelmap import ChannelMap, ChannelSource
from o2diag.io.resample import resample_continuous, resample_hold
from o2diag.io.units import convert, gauge_unit, normalize_unit
from o2diag.recording import Recording, Segment

__all__ = ["ALLOW_TRUNCATED_ENV", "RawChannel", "RawLog", "TimeReport", "build_recording",
           "check_time", "drop_truncated_row", "header_parts", "match_channel"]

FloatArray = NDArray[np.float64]
_log = logging.getLogger(__name__)

#: A time step longer than this many median steps (and than 2 rasters) is a logging gap.
GAP_STEPS = 5.0
#: Time stamps that step back by at most this many median steps, on at most
#: :data:`LOCAL_REVERSAL_SHARE` of the samples, are rows written out of order (a logger's
#: buffer): they are put back in order, with a note. A longer step back (a logger restarting
#: its clock) refuses the file.
LOCAL_REVERSAL_STEPS = 10.0
#: ... on at most this share of the samples (and at least 5 samples) [-].
LOCAL_REVERSAL_SHARE = 0.01


@dataclass
class RawChannel:
    """One channel as stored.

    Attributes
    ----------
    name : the name in the file (the full header cell)
    time : its own time stamps [s]
    values : its samples
    unit : the unit the file gives (a unit row, the MDF metadata, or the header's last
        parentheses), empty when none
    aliases : other names a channel map may use for it: a header's label without the unit
        (``RPM`` for ``RPM (rpm)``), an ECU variable (``lamsoni_w``), a logger's alias row
    held : the logger refreshes it slower than its frame and leaves blank cells between: its
        value holds until the next refresh (resampled by holding, never zero-filled)
    """

    name: str
    time: FloatArray
    values: FloatArray
    unit: str = ""
    aliases: tuple[str, ...] = ()
    held: bool = False


@dataclass
class RawLog:
    """Everything numeric a file holds.

    Attributes
    ----------
    path : the file, for messages
    format : ``"mdf"``, ``"csv"``, ``"parquet"``, ``"msl"`` or ``"mlg"``
    channels : name → :class:`RawChannel`
    markers : (time [s], text) of logger marks
    notes : what the reader noticed (renamed duplicates, non-numeric columns, ...)
    non_numeric : names of columns the reader skipped because they hold text
    logger : the logger and its version, where the file says (``"MHD 1.7 …"``)
    header : the file's own preamble lines (ECU, software, logger settings)
    """

    path: str
    format: str
    channels: dict[str, RawChannel] = field(default_factory=dict)
    markers: list[tuple[float, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    non_numeric: set[str] = field(default_factory=set)
    logger: str | None = None
    header: list[str] = field(default_factory=list)

    def find(self, name: str, what: str = "") -> str:
        """The key of the channel a map calls ``name`` (see :func:`match_channel`).

        Parameters
        ----------
        name : str
            As the channel map writes it.
        what : str
            The target, for messages.
        """
        return match_channel(name, {k: c.aliases for k, c in self.channels.items()},
                             f"{self.path}: {what or name}")


_DS1 = re.compile(r"^(?P<label>.*?)\((?P<alias>[^()]*)\)\s*\((?P<unit>[^()]*)\)\s*$")
_UNIT = re.compile(r"^(?P<label>.*?)\s*\((?P<unit>[^()]*)\)\s*$")


#: Set (to 1) by ``o2diag --allow-truncated``: text logs cut off mid-row are read up to the
#: last whole row instead of refused. The readers' ``allow_truncated`` argument overrides it.
ALLOW_TRUNCATED_ENV = "O2DIAG_ALLOW_TRUNCATED"


def drop_truncated_row(rows: list[list[str]], width: int, text: str, path: str,
                       allow: bool | None, notes: list[str]) -> list[list[str]]:
    """Refuse, or drop with a note, a text log's last row when the file was cut off in it
    (fewer cells than the header and no line end: a logger killed mid-write).

    Parameters
    ----------
    rows : list of list of str
        The data rows.
    width : int
        Cells of the header.
    text : str
        The whole file (to see whether it ends with a line end).
    path : str
        The file, for messages.
    allow : bool or None
        Keep the whole rows before it; None: as :data:`ALLOW_TRUNCATED_ENV` says.
    notes : list of str
        Where the note goes when the row is dropped.
    """
    import os

    if not rows or len(rows[-1]) >= width or text.endswith(("\n", "\r")):
        return rows
    if allow is None:
        allow = os.environ.get(ALLOW_TRUNCATED_ENV, "") not in ("", "0")
    line = len(text.splitlines())  # the cut row is the file's last line
    if not allow:
        raise FileFormatError(f"{path}: cut off in the middle of line {line} ({len(rows[-1])} "
                              f"of {width} cells, no line end); {len(rows) - 1} whole rows "
                              "before it; give --allow-truncated to use them")
    notes.append(f"cut off in the middle of line {line}: that row is left out, the "
                 f"{len(rows) - 1} whole rows before it are kept")
    return rows[:-1]


def header_parts(name: str) -> tuple[tuple[str, ...], str | None]:
    """The other names and the unit a header cell carries.

    ``Eng spd(nmot_w)(1/min)`` (DS1): label ``Eng spd``, ECU variable ``nmot_w``, unit
    ``1/min``; ``MAF (g/s)`` (MHD and most loggers): label ``MAF``, unit ``g/s``. Text in
    parentheses that is not a unit (``Lambda (bank 2)``) is part of the name.

    Parameters
    ----------
    name : str
        The header cell.

    Returns
    -------
    aliases : tuple of str
        Label (and variable), without the unit.
    unit : str or None
        The unit, None where the header gives none.
    """
    from o2diag.io.units import is_unit

    text = name.strip()
    m = _DS1.match(text)
    if m and (is_unit(m["unit"]) or not m["unit"].strip()):
        aliases = tuple(a for a in (m["label"].strip(), m["alias"].strip()) if a)
        return aliases, m["unit"].strip()
    m = _UNIT.match(text)
    if m and m["label"].strip() and is_unit(m["unit"]):
        return (m["label"].strip(),), m["unit"].strip()
    return (), None


def match_channel(name: str, channels: dict[str, tuple[str, ...]], where: str) -> str:
    """Which channel a map's source name means: the exact name, else the one channel whose
    alias is ``name``, else the same ignoring case.

    Parameters
    ----------
    name : str
        As the channel map writes it.
    channels : dict
        Channel name → its aliases.
    where : str
        ``"file: target"`` for messages.
    """
    if name in channels:
        return name
    for fold in (False, True):
        want = name.casefold() if fold else name
        hits = [k for k, aliases in channels.items()
                if any((a.casefold() if fold else a) == want for a in aliases)
                or (fold and k.casefold() == want)]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise ChannelError(f"{where}: {name!r} matches {len(hits)} channels "
                               f"({', '.join(repr(h) for h in hits[:5])}); name one of them "
                               "in full")
    names = list(channels) + [a for aliases in channels.values() for a in aliases]
    raise ChannelError(f"{where}: no channel {name!r}; closest: {_closest(name, names)}")


@dataclass(frozen=True)
class TimeReport:
    """What the time checks of one time base found.

    Attributes
    ----------
    median_step : median sample time of the source [s]
    duplicates : samples dropped for a repeated time stamp [-]
    gaps : (start, end) of each logging gap [s]
    reordered : samples that were out of time order and put back (a local reversal) [-]
    largest_step_back : the largest step back in time among them [s]
    """

    median_step: float
    duplicates: int
    gaps: tuple[tuple[float, float], ...]
    reordered: int = 0
    largest_step_back: float = 0.0


def check_time(time: FloatArray, where: str, raster: float) -> tuple[NDArray[np.intp],
                                                                     TimeReport]:
    """Check one time base: finite, monotonic; find duplicates and gaps.

    Parameters
    ----------
    time : array
        Time stamps. [s]
    where : str
        ``"file: channel"`` for messages.
    raster : float
        Target raster; a gap is longer than both 2 rasters and 5 median steps. [s]

    Returns
    -------
    keep : int array
        The samples to keep, in time order (duplicates dropped, the first of each kept; rows
        out of order by a local reversal put back in order).
    report : TimeReport
    """
    if time.size == 0:
        raise FileFormatError(f"{where}: no samples")
    if not np.all(np.isfinite(time)):
        bad = int(np.flatnonzero(~np.isfinite(time))[0])
        raise FileFormatError(f"{where}: time stamp {bad} is not a number")
    step = np.diff(time)
    positive = step[step > 0]
    median = float(np.median(positive)) if positive.size else raster
    back = np.flatnonzero(step < 0)
    order = np.arange(time.size)
    largest = 0.0
    if back.size:
        largest = float(-step[back].min())
        i = int(back[np.argmin(step[back])])
        if largest > LOCAL_REVERSAL_STEPS * median or \
                back.size > max(5, LOCAL_REVERSAL_SHARE * time.size):
            raise FileFormatError(
                f"{where}: time goes backwards at sample {i + 1} ({time[i]:.6g} s → "
                f"{time[i + 1]:.6g} s; {back.size} step(s) back in all): more than rows "
                "written out of order (a logger that restarted its clock?); split the log "
                "where its time restarts")
        order = np.argsort(time, kind="stable")
    ordered = time[order]
    keep = np.r_[True, np.diff(ordered) > 0]
    kept = ordered[keep]
    limit = max(GAP_STEPS * median, 2.0 * raster)
    jumps = np.flatnonzero(np.diff(kept) > limit)
    gaps = tuple((float(kept[j]), float(kept[j + 1])) for j in jumps)
    kept_order: NDArray[np.intp] = order[keep]
    return kept_order, TimeReport(median, int((~keep).sum()), gaps,
                                   int((order != np.arange(time.size)).sum()), largest)


def _covered(time: FloatArray, gaps: tuple[tuple[float, float], ...]) -> list[tuple[float,
                                                                                     float]]:
    spans, start = [], float(time[0])
    for a, b in gaps:
        spans.append((start, a))
        start = b
    spans.append((start, float(time[-1])))
    return spans


def _intersect(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float,
                                                                                       float]]:
    out = []
    for s1, e1 in a:
        for s2, e2 in b:
            lo, hi = max(s1, s2), min(e1, e2)
            if hi > lo:
                out.append((lo, hi))
    return out


def _closest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=3, cutoff=0.0)
    return ", ".join(repr(c) for c in close) if close else "none"


def _sources(raw: RawLog, channel_map: ChannelMap | None) -> list[tuple[ChannelSource, str]]:
    """Each source with the key of its channel in ``raw``."""
    if channel_map is not None:
        out = []
        for src in channel_map.sources:
            if src.name in raw.non_numeric:
                raise ChannelError(f"{raw.path}: channel {src.name!r} for {src.target} is "
                                   "not numeric (text in its values)")
            try:
                key = raw.find(src.name, src.target)
            except ChannelError as exc:
                raise ChannelError(f"{exc} (for {src.target}, from {channel_map.origin})"
                                   ) from None
            out.append((src, key))
        return out
    canonical = {c.name: c.unit for c in CANONICAL_CHANNELS}
    return [(ChannelSource(name, name, None, canonical.get(name),
                           kind="flag" if is_flag(name) or _is_step(ch.values)
                           else "continuous"), name)
            for name, ch in raw.channels.items()]


def _is_step(values: FloatArray) -> bool:
    """Integer values with few levels (gear, mode and bit-field channels): hold, not filter."""
    x = values[np.isfinite(values)]
    return bool(x.size) and bool(np.all(x == np.round(x))) and np.unique(x).size <= 16


def _ambient(raw: RawLog, channel_map: ChannelMap | None, unit: str, key: str) -> float:
    """The ambient pressure in ``unit`` that makes the gauge pressure ``key`` absolute: the
    median of the mapped ``ambient_pressure``, else the standard atmosphere (with a note)."""
    from o2diag.io.units import STANDARD_ATMOSPHERE

    src = next((s for s in (channel_map.sources if channel_map else ())
                if s.target == "ambient_pressure"), None)
    if src is not None and not src.gauge:
        ch = raw.channels[raw.find(src.name, src.target)]
        x = ch.values[np.isfinite(ch.values)] * src.scale + src.offset
        if x.size:
            level = float(convert(np.array([np.median(x)]), ch.unit or src.unit or "hPa",
                                  unit)[0])
            raw.notes.append(f"{key}: gauge pressure made absolute with the logged ambient "
                             f"pressure ({level:.4g} {unit})")
            return level
    level = float(convert(np.array([STANDARD_ATMOSPHERE]), "hPa", unit)[0])
    raw.notes.append(f"{key}: gauge pressure made absolute with the standard atmosphere "
                     f"({STANDARD_ATMOSPHERE:g} hPa; no ambient_pressure mapped)")
    return level


def build_recording(raw: RawLog, channel_map: ChannelMap | None = None,
                    raster: float | None = None) -> Recording:
    """Map, convert and resample a raw log into a Recording.

    Parameters
    ----------
    raw : RawLog
        What a reader returned.
    channel_map : ChannelMap, optional
        Source channel per target channel; without one, every channel keeps its name and
        canonical names are converted to their canonical units.
    raster : float, optional
        Target raster T_s [s]; default the map's, else 0.1 s (DESIGN.md §2.1).
    """
    raster = float(raster or (channel_map.raster if channel_map else None) or 0.1)
    sources = _sources(raw, channel_map)
    if not sources:
        raise FileFormatError(f"{raw.path}: no numeric channel")
    stoich = channel_map.stoichiometric_afr if channel_map else 14.7
    prepared: dict[str, tuple[FloatArray, FloatArray, ChannelSource, bool]] = {}
    units: dict[str, str] = {}
    reports: dict[str, Any] = {}
    coverage: list[tuple[float, float]] | None = None
    for src, key in sources:
        ch = raw.channels[key]
        where = f"{raw.path}: {key}"
        keep, report = check_time(ch.time, where, raster)
        if report.reordered:
            note = (f"{report.reordered} samples out of time order (at most "
                    f"{report.largest_step_back:.3g} s back) put back in order")
            if not any(n.endswith(note) for n in raw.notes):
                raw.notes.append(f"{key}: {note}")
                _log.warning("%s: %s: %s", raw.path, key, note)
        file_unit = ch.unit.strip()
        if src.override_unit and src.unit and file_unit != src.unit:
            raw.notes.append(f"{key}: unit {src.unit!r} from the channel map instead of the "
                             f"file's {file_unit or 'none'!r}")
            file_unit = src.unit
        if src.unit and file_unit and normalize_unit(src.unit) != normalize_unit(file_unit) \
                and gauge_unit(src.unit) != normalize_unit(file_unit):
            raise ChannelError(f"{where}: the file gives unit {file_unit!r}, the channel map "
                               f"{src.unit!r} (override_unit = true replaces the file's)")
        unit = file_unit or (src.unit or "")
        gauge = src.gauge or gauge_unit(unit) is not None or gauge_unit(src.unit) is not None
        unit = gauge_unit(unit) or unit
        target_unit = src.target_unit or unit or "-"
        if not unit and normalize_unit(target_unit):
            unit = target_unit  # neither file nor map says: the target unit is assumed
            raw.notes.append(f"{src.name}: no unit in the file or the map; "
                             f"{target_unit!r} assumed for {src.target}")
        values = ch.values[keep]
        if src.scale != 1.0 or src.offset != 0.0:
            values = values * src.scale + src.offset
        if src.on is not None:
            values = np.where(np.isfinite(values), np.isin(values, src.on), np.nan)
        elif src.bit is not None:
            ok = np.isfinite(values)
            word = np.where(ok, values, 0).astype(np.int64)
            values = np.where(ok, (word >> src.bit) & 1, np.nan).astype(np.float64)
        if src.on is not None or src.bit is not None:
            unit, target_unit = "", "-"
        else:
            values = convert(values, unit, target_unit, where=where,
                             stoichiometric_afr=stoich, convention=src.convention)
            if gauge:
                values = values + _ambient(raw, channel_map, target_unit, key)
        prepared[src.target] = (ch.time[keep], values, src, ch.held)
        units[src.target] = target_unit if normalize_unit(target_unit) else "-"
        reports[src.target] = {"source": key, "median_step": report.median_step,
                               "duplicates": report.duplicates,
                               "gaps": [list(g) for g in report.gaps]}
        spans = _covered(ch.time[keep], report.gaps)
        coverage = spans if coverage is None else _intersect(coverage, spans)
    segments = []
    n_source = max(v[0].size for v in prepared.values())
    for start, end in coverage or []:
        first = np.ceil(start / raster - 1e-9)
        last = np.floor(end / raster + 1e-9)
        if last - first < 2:
            continue
        # never allocate far beyond what the file holds: a damaged time channel can claim
        # a span of years for a handful of samples
        if not np.isfinite(last - first) or last - first > max(1000 * n_source, 1_000_000):
            raise FileFormatError(f"{raw.path}: the time stamps span {end - start:.6g} s for "
                                  f"{n_source} samples; at a raster of {raster} s that is "
                                  f"{last - first:.3g} samples (the time channel looks "
                                  "damaged)")
        grid = np.arange(first, last + 1) * raster + 0.0  # no -0.0
        data = {}
        for target, (t, v, src, held) in prepared.items():
            inside = (t >= start - 2 * raster) & (t <= end + 2 * raster)
            if src.kind == "flag" or (held and raster < reports[target]["median_step"]):
                data[target] = resample_hold(t[inside], v[inside], grid)
            else:
                data[target] = resample_continuous(t[inside], v[inside], grid, raster)
        segments.append(Segment(grid, data))
    if not segments:
        raise FileFormatError(f"{raw.path}: no stretch of at least 3 rasters ({raster} s) in "
                              "which every mapped channel has samples")
    all_gaps = sorted({tuple(g) for r in reports.values() for g in r["gaps"]})
    metadata = {
        "source": raw.path, "format": raw.format, "raster": raster,
        "channel_map": channel_map.name if channel_map else None,
        "logger": raw.logger, "header": list(raw.header),
        "time_checks": {"gaps": [list(g) for g in all_gaps], "channels": reports},
        "markers": [[t, m] for t, m in raw.markers], "notes": list(raw.notes),
    }
    from o2diag.io.fallbacks import add_fallbacks

    return add_fallbacks(Recording(segments, units, metadata, raster, origin=raw.path),
                         channel_map.cut_off_lambda_target if channel_map else 1.5)
