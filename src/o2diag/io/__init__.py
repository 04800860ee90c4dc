"""Measurement files: read and write a :class:`~o2diag.recording.Recording`.

The format follows the file extension: ``.mf4`` / ``.mdf`` (ASAM MDF 4, asammdf), ``.csv``
(header row + unit row), ``.parquet``. Writes are atomic (a temporary beside the target, then a
rename). Round trips are exact: samples are stored as ``float64`` (flags as ``uint8``), time as
``float64``, and units and metadata are kept.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from o2diag.exceptions import FileFormatError
from o2diag.recording import Recording

__all__ = ["FORMATS", "read_recording", "write_recording"]

#: File extension → format name.
FORMATS = {".mf4": "mdf", ".mdf": "mdf", ".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}


def format_of(path: str | os.PathLike[str]) -> str:
    """Format name of ``path`` from its extension; raises FileFormatError if unknown."""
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
    if fmt == "mdf":
        from o2diag.io.mdf import read_mdf as reader
    elif fmt == "csv":
        from o2diag.io.text import read_csv as reader
    else:
        from o2diag.io.columnar import read_parquet as reader
    return reader(path)
