"""ASAM MDF 4 files (``.mf4``) through asammdf.

Layout written by o2diag: one data group per segment (its comment ``segment i``), the canonical
channels with their units, and the recording's metadata as JSON in the header comment. The
header start time and the one file-history block carry a fixed time stamp, so the same recording
gives a byte-identical file.
"""

from __future__ import annotations

import gc
import logging
import os
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal
from xml.etree import ElementTree
from xml.sax.saxutils import escape

import numpy as np

from o2diag._files import atomic_path
from o2diag.exceptions import FileFormatError
from o2diag.io._common import decode_metadata, encode_metadata, storage_array
from o2diag.recording import Recording, Segment

__all__ = ["decode_isolated", "open_mdf", "read_mdf", "write_mdf"]

_EPOCH = datetime(2000, 1, 1, tzinfo=UTC)


def _comment_text(comment: str | None) -> str | None:
    """The <TX> text of an MDF 4 XML comment (None when absent or not XML)."""
    if not comment:
        return None
    try:
        node = ElementTree.fromstring(comment).find("TX")
    except ElementTree.ParseError:
        return None
    return node.text if node is not None else None


def _collect_quietly() -> None:
    """gc.collect(), ignoring the AttributeError a half-built asammdf object's __del__ raises."""
    previous = sys.unraisablehook

    def hook(info: Any) -> None:
        if not (isinstance(info.exc_value, AttributeError) and "MDF" in repr(info.object)):
            previous(info)

    sys.unraisablehook = hook
    try:
        gc.collect()
    finally:
        sys.unraisablehook = previous


def open_mdf(path: str | os.PathLike[str]) -> Any:
    """Open an MDF file with asammdf, or raise FileFormatError naming it.

    Parameters
    ----------
    path : path-like
        The file.
    """
    from asammdf import MDF

    message = None
    # objects older than this call are frozen out of the collector, so the collection below
    # only visits what asammdf built here (milliseconds, not a whole-heap collection)
    gc.freeze()
    log = logging.getLogger("asammdf")
    level = log.level
    log.setLevel(logging.CRITICAL)  # a damaged file is reported once, by the error below
    try:
        try:
            mdf = MDF(str(path))
        except Exception as exc:  # asammdf raises many types on a damaged file
            message = f"{path}: not a readable MDF file ({' '.join(str(exc).split())})"
        if message is not None:
            # finalize the half-built MDF object (held in a reference cycle) now: left to a
            # later garbage collection, its __del__ can run inside an unrelated compile()
            # and trip CPython 3.11.7's AST check ("AST constructor recursion depth
            # mismatch")
            _collect_quietly()
    finally:
        log.setLevel(level)
        gc.unfreeze()
    if message is not None:
        raise FileFormatError(message)
    try:
        _check_groups(mdf, Path(path))
    except FileFormatError:
        mdf.close()
        raise
    return mdf


def _check_groups(mdf: Any, path: Path) -> None:
    """Refuse data groups whose records cannot be what the file holds: a record size of 0
    with channels (asammdf would loop forever), or more record bytes than even a highly
    compressed file could carry."""
    limit = 1000 * path.stat().st_size + 1_000_000
    for gi, group in enumerate(mdf.groups):
        cg = group.channel_group
        size = int(getattr(cg, "samples_byte_nr", 0)) + int(getattr(cg,
                                                                   "invalidation_bytes_nr", 0))
        cycles = int(getattr(cg, "cycles_nr", 0))
        if len(group.channels) > 1 and int(getattr(cg, "samples_byte_nr", 0)) == 0:
            raise FileFormatError(f"{path}: data group {gi} has {len(group.channels)} channels "
                                  "in records of 0 bytes (damaged channel group)")
        if cycles * size > limit:
            raise FileFormatError(f"{path}: data group {gi} claims {cycles} records of {size} "
                                  f"bytes, more than the file's {path.stat().st_size} bytes "
                                  "could hold (damaged channel group)")


def write_mdf(recording: Recording, path: str | os.PathLike[str],
              compression: Literal[0, 1, 2] = 2) -> Path:
    """Write ``recording`` as MDF 4.10, atomically.

    Parameters
    ----------
    recording : Recording
        What to write.
    path : path-like
        Target ``.mf4`` file.
    compression : int
        asammdf's compression: 0 none, 1 deflate, 2 transposed deflate (default; standard MDF
        4.1 DZ blocks that every MDF 4.1 reader opens).
    """
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import FileHistory

    mdf = MDF(version="4.10")
    mdf.header.start_time = _EPOCH
    meta = encode_metadata(recording.metadata, recording.raster)
    mdf.header.comment = f"<HDcomment><TX>{escape(meta)}</TX></HDcomment>"
    for i, seg in enumerate(recording.segments):
        signals = [
            Signal(storage_array(name, seg.data[name]), seg.time, name=name,
                   unit=recording.units[name])
            for name in recording.channels
        ]
        mdf.append(signals, comment=f"segment {i}")
    fh = FileHistory()
    fh.time_stamp = _EPOCH  # the constructor stamps "now"; a fixed stamp keeps files identical
    fh.comment = ("<FHcomment><TX>created</TX><tool_id>o2diag</tool_id>"
                  "<tool_vendor>o2diag</tool_vendor><tool_version>1</tool_version></FHcomment>")
    mdf.file_history = [fh]
    target = Path(path)
    try:
        with atomic_path(target) as tmp:
            mdf.save(tmp, overwrite=True, compression=compression, add_history_block=False)
    except OSError as exc:
        raise FileFormatError(f"{target}: cannot write ({exc.strerror or exc})") from exc
    finally:
        mdf.close()
    return target


#: Longest an MDF file may take to decode. [s]
DECODE_TIMEOUT = 600.0


def _decode_child(func: Any, path: str, conn: Any) -> None:
    import faulthandler

    from o2diag.exceptions import O2DiagError

    faulthandler.disable()  # a crash here is the parent's typed error, not a dump on stderr
    try:
        try:
            result: tuple[str, Any] = ("ok", func(path))
        except O2DiagError as exc:
            result = ("error", exc)
        except BaseException as exc:  # everything becomes a typed error
            result = ("error", FileFormatError(f"{path}: cannot read MDF content "
                                               f"({type(exc).__name__}: {exc})"))
        conn.send(result)
        conn.close()
    finally:
        os._exit(0)  # no interpreter shutdown: a damaged file's objects are never finalized


def decode_isolated(func: Any, path: str | os.PathLike[str]) -> Any:
    """``func(path)`` in a forked child process, so that a damaged MDF file that makes the
    decoder (asammdf and its C extension) corrupt memory, crash or hang costs a typed error,
    never the calling process. Runs in-process where fork is unavailable or the caller is a
    daemonic process (a dask worker).

    Parameters
    ----------
    func : callable
        A module-level function of the path.
    path : path-like
        The file.
    """
    import multiprocessing as mp

    if ("fork" not in mp.get_all_start_methods() or mp.current_process().daemon
            or os.environ.get("O2DIAG_MDF_IN_PROCESS")):
        return func(str(path))
    ctx = mp.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_decode_child, args=(func, str(path), send))
    proc.start()
    send.close()
    try:
        if not receive.poll(DECODE_TIMEOUT):
            raise FileFormatError(f"{path}: decoding took longer than {DECODE_TIMEOUT:g} s "
                                  "(a damaged MDF file?)")
        status, payload = receive.recv()
    except EOFError:
        proc.join(10)
        raise FileFormatError(f"{path}: the MDF decoder crashed on this file (exit code "
                              f"{proc.exitcode}): the file is damaged") from None
    finally:
        receive.close()
        proc.join(10)
        if proc.is_alive():
            proc.kill()
            proc.join()
    if status == "ok":
        return payload
    raise payload


def read_mdf(path: str | os.PathLike[str]) -> Recording:
    """Read an MDF 4 file with o2diag's layout (one data group per segment).

    Every data group with a master time channel becomes a segment, in time order; the
    channels must be the same in every group. Decoded in a child process
    (:func:`decode_isolated`).

    Parameters
    ----------
    path : path-like
        The ``.mf4`` file.
    """
    result: Recording = decode_isolated(_read_mdf_here, path)
    return result


def _read_mdf_here(path: str) -> Recording:
    mdf = open_mdf(path)
    try:
        metadata, raster = decode_metadata(_comment_text(mdf.header.comment))
        segments: list[Segment] = []
        units: dict[str, str] = {}
        groups: list[Any] = list(mdf.groups)
        for gi, group in enumerate(groups):
            master = mdf.masters_db.get(gi)
            wanted = [(ch.name, gi, ci) for ci, ch in enumerate(group.channels) if ci != master]
            data: dict[str, Any] = {}
            time = None
            for sig in mdf.select(wanted) if wanted else []:
                data[sig.name] = np.asarray(sig.samples, dtype=np.float64)
                units[sig.name] = sig.unit or "-"
                time = np.asarray(sig.timestamps, dtype=np.float64)
            if time is None or time.size == 0:
                continue
            segments.append(Segment(time, data))
    except FileFormatError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: cannot read MDF content ({exc})") from exc
    finally:
        mdf.close()
    if not segments:
        raise FileFormatError(f"{path}: no data group with samples")
    segments.sort(key=lambda s: s.start)
    return Recording(segments, units, metadata, raster, origin=str(path))
