"""Measurement files: read and write a :class:`~o2diag.recording.Recording`.

The format follows the file extension: ``.mf4`` / ``.mdf`` / ``.dat`` (ASAM MDF 3 and 4,
asammdf), ``.csv``, ``.parquet``, and MegaLogViewer's ``.msl`` / ``.mlg``.

- :func:`write_recording` / :func:`read_recording`: o2diag's own layout, atomic writes, exact
  round trips (samples ``float64``, flags ``uint8``, units and metadata kept).
- :func:`load_measurement`: any measurement, through a channel map
  (:mod:`o2diag.io.channelmap`), with unit conversion (:mod:`o2diag.io.units`), time checks and
  resampling onto one raster (:mod:`o2diag.io.raw`, :mod:`o2diag.io.resample`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from o2diag.exceptions import ChannelError, FileFormatError, ParameterError
from o2diag.io.resample import resample_recording
from o2diag.recording import Recording

__all__ = ["FORMATS", "load_measurement", "load_measurements", "read_raw", "read_recording",
           "resample_recording", "write_recording"]

#: File extension → format name.
FORMATS = {".mf4": "mdf", ".mdf": "mdf", ".dat": "mdf", ".csv": "csv", ".parquet": "parquet",
           ".pq": "parquet", ".msl": "msl", ".mlg": "mlg"}
_WRITABLE = ("mdf", "csv", "parquet")


def format_of(path: str | os.PathLike[str]) -> str:
    """Format name of ``path`` from its extension; raises FileFormatError if unknown."""
    if Path(path).is_dir():
        raise FileFormatError(f"{path}: is a folder, expected a measurement file (give the "
                              f"files in it, e.g. {Path(path) / '*.mf4'})")
    suffix = Path(path).suffix.lower()
    try:
        return FORMATS[suffix]
    except KeyError:
        raise FileFormatError(f"{path}: unknown file type {suffix!r}; expected one of "
                              f"{', '.join(sorted(FORMATS))}") from None


def write_recording(recording: Recording, path: str | os.PathLike[str]) -> Path:
    """Write ``recording`` to ``path`` atomically; the format follows the extension.

    Parameters
    ----------
    recording : Recording
        What to write.
    path : path-like
        Target file (``.mf4``, ``.csv`` or ``.parquet``).

    Returns
    -------
    Path
        The written file.
    """
    fmt = format_of(path)
    if fmt not in _WRITABLE:
        raise FileFormatError(f"{path}: o2diag writes .mf4, .csv and .parquet, not {fmt}")
    writer: Callable[[Recording, str | os.PathLike[str]], Path]
    if fmt == "mdf":
        from o2diag.io.mdf import write_mdf as writer
    elif fmt == "csv":
        from o2diag.io.text import write_csv as writer
    else:
        from o2diag.io.columnar import write_parquet as writer
    return writer(recording, path)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording that o2diag (or a tool keeping its layout) wrote.

    Parameters
    ----------
    path : path-like
        An ``.mf4``, ``.csv`` or ``.parquet`` file.
    """
    fmt = format_of(path)
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: no such file")
    if fmt not in _WRITABLE:
        raise FileFormatError(f"{path}: a {fmt} log; read it with load_measurement")
    if fmt == "mdf":
        from o2diag.io.mdf import read_mdf as reader
    elif fmt == "csv":
        from o2diag.io.text import read_csv as reader
    else:
        from o2diag.io.columnar import read_parquet as reader
    try:
        return reader(path)
    except FileFormatError:
        raise
    except (ParameterError, ChannelError) as exc:  # the samples do not make a recording
        raise FileFormatError(f"{path}: {exc}") from None


def read_raw(path: str | os.PathLike[str], delimiter: str | None = None,
             decimal: str | None = None, time: str | None = None,
             time_unit: str | None = None) -> Any:
    """Every numeric channel of a file on its own time base (a :class:`~o2diag.io.raw.RawLog`).

    Parameters
    ----------
    path : path-like
        Any supported file.
    delimiter, decimal : str, optional
        CSV only: column separator and decimal mark (detected by default).
    time : str, optional
        CSV and Parquet: the time column.
    time_unit : str, optional
        CSV: the time column's unit where the file gives none (default s).
    """
    fmt = format_of(path)
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: no such file")
    if Path(path).stat().st_size == 0:
        raise FileFormatError(f"{path}: empty file")
    if fmt in ("csv", "msl"):
        _check_text(path)
    if fmt == "mdf":
        from o2diag.io.foreign import read_raw_mdf

        return read_raw_mdf(path)
    if fmt == "csv":
        from o2diag.io.foreign import read_raw_csv

        return read_raw_csv(path, delimiter=delimiter, decimal=decimal, time=time,
                            time_unit=time_unit)
    if fmt == "parquet":
        from o2diag.io.foreign import read_raw_parquet

        return read_raw_parquet(path, time=time)
    from o2diag.io.megalog import read_raw_mlg, read_raw_msl

    return read_raw_msl(path) if fmt == "msl" else read_raw_mlg(path)


#: How binary formats begin, and the extension that reads each.
_SIGNATURES = ((b"MDF     ", "an MDF measurement", ".mf4"), (b"UnFinMF ", "an MDF measurement",
               ".mf4"), (b"MLVLG\0", "a MegaLogViewer binary log", ".mlg"),
               (b"PAR1", "a Parquet file", ".parquet"), (b"PK\x03\x04", "a zip archive", None))


def _check_text(path: str | os.PathLike[str]) -> None:
    """Refuse a binary file given as a text log, naming what it is where its first bytes
    say so."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    for magic, what, suffix in _SIGNATURES:
        if head.startswith(magic):
            hint = f": rename it to {Path(path).stem}{suffix}" if suffix else ""
            raise FileFormatError(f"{path}: {what}, not a text log{hint}")
    if head[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise FileFormatError(f"{path}: a UTF-16 text file; o2diag reads text logs in UTF-8 "
                              "or Latin-1 (save it as UTF-8)")
    if b"\0" in head:
        raise FileFormatError(f"{path}: a binary file (NUL bytes in its first "
                              f"{len(head)} bytes), not a text log")


def _is_own(path: str | os.PathLike[str], fmt: str) -> bool:
    """True for a file o2diag wrote (its metadata key is present)."""
    try:
        if fmt == "csv":
            with open(path, encoding="utf-8", errors="replace") as fh:
                return fh.readline().startswith("# o2diag ")
        if fmt == "parquet":
            import pyarrow.parquet as pq

            return b"o2diag" in (pq.read_schema(path).metadata or {})
        if fmt == "mdf":
            with open(path, "rb") as fh:
                head = fh.read(1 << 16)
            return b"o2diag_version" in head or b"o2diag" in head
    except Exception:
        return False
    return False


def load_measurement(
    path: str | os.PathLike[str],
    channel_map: Any = None,
    raster: float | None = None,
    delimiter: str | None = None,
    decimal: str | None = None,
) -> Recording:
    """Load any measurement as a Recording on one raster.

    Parameters
    ----------
    path : path-like
        ``.mf4`` / ``.mdf`` / ``.dat``, ``.csv``, ``.parquet``, ``.msl`` or ``.mlg``.
    channel_map : ChannelMap or path-like, optional
        Source channel and conventions per target channel (a TOML file or a parsed
        :class:`~o2diag.io.channelmap.ChannelMap`). Without one, channel names are kept. A
        file o2diag wrote holds canonical channels and is read without it.
    raster : float, optional
        Target raster T_s [s]; default the map's, else 0.1 s. A file o2diag wrote, loaded
        without a map, keeps its segments: it is read exactly at its own raster, or
        resampled segment by segment to ``raster``.
    delimiter, decimal : str, optional
        CSV only; detected by default.
    """
    return load_measurements(path, (raster,), channel_map, delimiter, decimal)[0]


def load_measurements(
    path: str | os.PathLike[str],
    rasters: tuple[float | None, ...],
    channel_map: Any = None,
    delimiter: str | None = None,
    decimal: str | None = None,
    native: str | None = None,
) -> list[Recording]:
    """Load one measurement onto several rasters, reading the file once.

    The monitor uses this: the model raster T_s for the residual, a finer one for the
    sensor's answer to fuel cut-off entries and exits, and the λ channel's own step to time
    those answers on the samples as logged.

    Parameters
    ----------
    path : path-like
        As :func:`load_measurement`.
    rasters : tuple of float or None
        Target rasters [s]; None as :func:`load_measurement`'s default.
    channel_map : ChannelMap or path-like, optional
        See :func:`load_measurement`.
    delimiter, decimal : str, optional
        CSV only; detected by default.
    native : str, optional
        A canonical channel: the recording on that channel's own logging step (its median,
        rounded to 1 ms; a file o2diag wrote on its raster) is appended to the list.
    """
    from o2diag.io.channelmap import ChannelMap, load_channel_map
    from o2diag.io.raw import build_recording

    fmt = format_of(path)
    if not Path(path).is_file():
        raise FileFormatError(f"{path}: no such file")
    cmap = channel_map
    if cmap is not None and not isinstance(cmap, ChannelMap):
        cmap = load_channel_map(cmap)
    if fmt in _WRITABLE and _is_own(path, fmt):
        # o2diag's own file holds canonical channels already: a channel map (one stored in a
        # model, say) has nothing to map in it
        own = read_recording(path)  # its segments and units as written
        return [own if r is None else resample_recording(own, r) for r in rasters] \
            + ([own] if native else [])
    raw = read_raw(path, delimiter=delimiter, decimal=decimal,
                   time=cmap.time if cmap is not None else None,
                   time_unit=cmap.time_unit if cmap is not None else None)
    recs = [build_recording(raw, cmap, r) for r in rasters]
    if native:
        probe = recs[0] if recs else build_recording(raw, cmap, None)
        checks = (probe.metadata.get("time_checks") or {}).get("channels") or {}
        step = (checks.get(native) or {}).get("median_step")
        recs.append(build_recording(raw, cmap, max(0.001, round(float(step), 3)) if step
                                    else probe.raster))
    return recs
