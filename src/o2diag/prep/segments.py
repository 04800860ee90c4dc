"""Detrending, the contiguous block split, and segmentation by operating point or mask.

Every function keeps the segment structure: no lag, filter or window crosses a boundary
(DESIGN.md §2.1).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray
from scipy.signal import detrend as _detrend

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording, Segment, mask_runs

__all__ = ["SPEED_BIN_EDGES", "block_split", "block_split_indices", "detrend", "select_runs",
           "split_by_speed", "valid_output_stretches"]

#: Midpoints between the thesis's operating points 1000 / 1500 / 2000 / 2600 / 3100 rpm.
SPEED_BIN_EDGES = (1250.0, 1750.0, 2300.0, 2850.0)


def detrend(recording: Recording, channels: Iterable[str] | None = None,
            kind: str = "constant") -> Recording:
    """Remove the mean (``"constant"``) or a straight line (``"linear"``) per segment.

    Parameters
    ----------
    recording : Recording
        The recording.
    channels : iterable of str, optional
        Channels to detrend; default all continuous channels.
    kind : str
        ``"constant"`` or ``"linear"``.
    """
    if kind not in ("constant", "linear"):
        raise ParameterError(f"detrend kind {kind!r} must be 'constant' or 'linear'")
    from o2diag.conventions import is_flag

    names = list(channels) if channels is not None else [c for c in recording.channels
                                                         if not is_flag(c)]
    segments = []
    for seg in recording.segments:
        data = dict(seg.data)
        for c in names:
            x = data[c]
            if seg.n_samples > 1 and np.all(np.isfinite(x)):
                data[c] = _detrend(x, type=kind)
        segments.append(Segment(seg.time, data))
    return Recording(segments, recording.units, recording.metadata, recording.raster,
                     recording.origin)


def block_split_indices(n: int, fractions: tuple[float, float, float] = (0.7, 0.15, 0.15)
                        ) -> tuple[slice, slice, slice]:
    """Contiguous blocks of ``n`` samples: first 70 %, next 15 %, last 15 % (``divideblock``).

    Parameters
    ----------
    n : int
        Number of samples.
    fractions : tuple of three floats
        Train, validation and test shares, summing to 1.
    """
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1) > 1e-9:
        raise ParameterError(f"fractions {fractions} must be three shares ≥ 0 summing to 1")
    a = round(n * fractions[0])
    b = a + round(n * fractions[1])
    return slice(0, a), slice(a, b), slice(b, n)


def block_split(recording: Recording, fractions: tuple[float, float, float] = (0.7, 0.15, 0.15),
                ) -> tuple[Recording | None, Recording | None, Recording | None]:
    """Split every segment into contiguous train / validation / test blocks (per segment, so
    that every operating point appears in training), as MATLAB's ``divideblock``.

    Parameters
    ----------
    recording : Recording
        The recording.
    fractions : tuple of three floats
        Train, validation and test shares.

    Returns
    -------
    train, validation, test : Recording or None
        None where a share received no block of at least two samples.
    """
    parts: list[list[Segment]] = [[], [], []]
    for seg in recording.segments:
        for i, sl in enumerate(block_split_indices(seg.n_samples, fractions)):
            if sl.stop - sl.start >= 2:
                parts[i].append(Segment(seg.time[sl], {k: v[sl] for k, v in seg.data.items()}))
    out = tuple(Recording(p, recording.units, recording.metadata, recording.raster,
                          recording.origin) if p else None for p in parts)
    return out[0], out[1], out[2]


def select_runs(recording: Recording, mask: NDArray[np.bool_] | list[NDArray[np.bool_]],
                min_duration: float = 0.0) -> Recording | None:
    """The contiguous runs where ``mask`` holds, as the segments of a new recording.

    Parameters
    ----------
    recording : Recording
        The recording.
    mask : bool array over all samples, or one per segment
        Which samples to keep (an enable mask, an operating-point range).
    min_duration : float
        Shorter runs are dropped. [s]
    """
    if isinstance(mask, np.ndarray):
        bounds = np.cumsum([0] + [s.n_samples for s in recording.segments])
        if mask.shape != (bounds[-1],):
            raise ParameterError(f"mask has {mask.shape} values, the recording "
                                 f"{bounds[-1]} samples")
        masks = [mask[a:b] for a, b in itertools.pairwise(bounds)]
    else:
        masks = list(mask)
    min_samples = max(2, int(np.ceil(min_duration / recording.raster - 1e-9)) + 1)
    out = []
    for seg, m in zip(recording.segments, masks, strict=True):
        for a, b in mask_runs(m):
            if b - a >= min_samples:
                out.append(Segment(seg.time[a:b], {k: v[a:b] for k, v in seg.data.items()}))
    if not out:
        return None
    return Recording(out, recording.units, recording.metadata, recording.raster,
                     recording.origin)


def split_by_speed(recording: Recording, edges: tuple[float, ...] = SPEED_BIN_EDGES,
                   min_duration: float = 2.0, channel: str = "engine_speed",
                   ) -> dict[str, Recording | None]:
    """Split into engine-speed ranges (the thesis's per-speed tables 4.2–4.7).

    Parameters
    ----------
    recording : Recording
        The recording.
    edges : tuple of float
        Increasing bin edges; default the midpoints of the thesis's operating points. [rpm]
    min_duration : float
        Shortest stretch kept in a range. [s]
    channel : str
        The operating-point channel. [rpm]

    Returns
    -------
    dict
        Range label (``"<1250"``, ``"1250-1750"``, …, ``">=2850"``) → its stretches, or None.
    """
    if list(edges) != sorted(edges) or not edges:
        raise ParameterError(f"bin edges {edges} must be increasing")
    speed = recording[channel]
    bounds = [-np.inf, *edges, np.inf]
    out: dict[str, Recording | None] = {}
    for lo, hi in itertools.pairwise(bounds):
        label = (f"<{lo if np.isfinite(lo) else hi:g}" if not np.isfinite(lo)
                 else f">={lo:g}" if not np.isfinite(hi) else f"{lo:g}-{hi:g}")
        out[label] = select_runs(recording, (speed >= lo) & (speed < hi), min_duration)
    return out


def valid_output_stretches(recording: Recording, output: str, min_duration: float
                           ) -> Recording | None:
    """Stretches where ``output`` is a sensor response a model can follow: finite, outside
    fuel cut-off and with the sensor ready (where those flags are logged).

    Parameters
    ----------
    recording : Recording
        The recording.
    output : str
        The modelled channel.
    min_duration : float
        Shortest stretch kept. [s]
    """
    mask = np.isfinite(recording[output])
    if "fuel_cut" in recording.channels:
        mask &= recording["fuel_cut"] < 0.5
    if "sensor_ready" in recording.channels:
        mask &= recording["sensor_ready"] > 0.5
    return select_runs(recording, mask, min_duration)
