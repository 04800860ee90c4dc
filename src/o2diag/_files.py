"""Atomic file writes: write beside the target, then rename.

A failure (exception, SIGTERM, SIGKILL) never leaves a half-written file at the target path and
never destroys what was there before. Temporaries carry the recognisable marker
``.o2diag-tmp-`` in their name; :func:`clean_stale_temporaries` removes those left by killed runs.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["TMP_MARKER", "atomic_path", "clean_stale_temporaries", "write_json", "write_text"]

TMP_MARKER = ".o2diag-tmp-"


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it onto ``target``.

    The temporary keeps the target's suffix (some writers choose the format from it). On any
    exception the temporary is removed and ``target`` is left as it was.

    Parameters
    ----------
    target : path-like
        The file to write.
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        from o2diag.exceptions import FileFormatError

        raise FileFormatError(f"{target}: cannot write, folder {parent} does not exist")
    clean_stale_temporaries(parent)
    tmp = parent / f".{target.stem}{TMP_MARKER}{os.getpid()}-{time.monotonic_ns()}{target.suffix}"
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def clean_stale_temporaries(folder: str | os.PathLike[str], min_age_s: float = 60.0) -> list[Path]:
    """Remove o2diag temporaries in ``folder`` whose writing process is gone.

    A temporary is stale when the process id in its name no longer runs, or when it is older
    than ``min_age_s`` seconds and its process is not this one. Returns the removed paths.

    Parameters
    ----------
    folder : path-like
        Where to look.
    min_age_s : float
        Age above which a temporary of a running process counts as stale too. [s]
    """
    removed = []
    for path in Path(folder).glob(f".*{TMP_MARKER}*"):
        try:
            pid = int(path.name.split(TMP_MARKER, 1)[1].split("-", 1)[0])
        except (IndexError, ValueError):
            continue
        if pid == os.getpid():
            continue
        alive = True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            alive = False
        except PermissionError:
            alive = True
        try:
            old = time.time() - path.stat().st_mtime > min_age_s
        except FileNotFoundError:
            continue
        if not alive or old:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
                removed.append(path)
    return removed


def write_text(target: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 text atomically.

    Parameters
    ----------
    target : path-like
        The file.
    text : str
        Its content.
    """
    path = Path(target)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def write_json(target: str | os.PathLike[str], payload: Any, allow_nan: bool = True) -> Path:
    """Write ``payload`` as indented JSON with sorted keys, atomically.

    Parameters
    ----------
    target : path-like
        The file.
    payload : JSON-serialisable object
        What to write.
    allow_nan : bool
        Accept NaN and infinities (written as JavaScript literals).
    """
    return write_text(target, json.dumps(payload, indent=2, sort_keys=True, allow_nan=allow_nan)
                      + "\n")
