"""Resampling onto one raster without shifting any channel against another (DESIGN.md §2.1).

Continuous channels: when the source is faster than the target, a zero-phase low-pass
(Butterworth, second-order sections, forward and backward) at 0.8 × the target's Nyquist
frequency removes what would alias, then linear interpolation samples the target instants;
slower sources are interpolated linearly. Neither adds delay (a zero-order hold would add half a
sample). Flags and steps are held: the last source value at or before each instant. Irregular
sources (logger jitter) are first put on their own median raster by linear interpolation. The
channels of one segment share their instants and are filtered together. The filtered signal is
bounded by the source's own range within one target raster around each instant, so steps do not
ring past what was measured: a sensor reading at its clamp stays exactly at the clamp, a ramp
stays a ramp.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter1d, minimum_filter1d
from scipy.signal import butter, sosfiltfilt

from o2diag.recording import Recording

__all__ = ["resample_continuous", "resample_hold", "resample_recording"]

FloatArray = NDArray[np.float64]

#: Source samples filtered in one block (channels × samples): the memory of a block's
#: intermediate arrays stays near 8 bytes × this × a few.
_BLOCK_SAMPLES = 1_000_000


def resample_hold(time: FloatArray, values: FloatArray, grid: FloatArray) -> FloatArray:
    """Last value at or before each instant of ``grid`` (NaN before the first sample).

    Parameters
    ----------
    time : array
        Source time stamps, non-decreasing. [s]
    values : array
        Source values.
    grid : array
        Target instants. [s]
    """
    idx = np.searchsorted(time, grid + 1e-9 * max(1.0, float(np.abs(grid).max(initial=1.0))),
                          side="right") - 1
    out = np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan)
    return np.asarray(out, dtype=np.float64)


def resample_continuous(time: FloatArray, values: FloatArray, grid: FloatArray,
                        raster: float) -> FloatArray:
    """Anti-aliased, delay-free resampling of one contiguous stretch onto ``grid``.

    Parameters
    ----------
    time : array
        Source time stamps, strictly increasing, without gaps. [s]
    values : array
        Source values (NaN allowed; they are bridged for the filter and restored after).
    grid : array
        Target instants inside the source's span. [s]
    raster : float
        Target raster T_s. [s]
    """
    x = np.asarray(values, dtype=np.float64)
    return _resample_channels(time, x[None, :], grid, raster)[0]


def _resample_channels(time: FloatArray, values: FloatArray, grid: FloatArray,
                       raster: float) -> FloatArray:
    """:func:`resample_continuous` of channels sampled at the same instants, a row each,
    filtered together (one filter design, one pass over every row)."""
    x = np.asarray(values, dtype=np.float64)
    out = np.full((x.shape[0], grid.size), np.nan)
    if time.size < 2:
        out[:] = x[:, :1] if x.shape[1] else np.nan
        return out
    finite = np.isfinite(x)
    rows = np.flatnonzero(finite.any(axis=1))
    if not rows.size:
        return out
    step = float(np.median(np.diff(time)))
    if step < 0.5 * raster and time.size > 15:
        regular = np.arange(time[0], time[-1] + 0.5 * step, step)
        filled = np.stack([np.interp(regular, time[finite[r]], x[r, finite[r]]) for r in rows])
        sos = butter(4, 0.8 * step / raster, output="sos")  # 0.8 × target Nyquist
        # filter the residual of a straight line and add the line back: exact for ramps,
        # and the filter's edge transients stay small
        line = _straight_lines(regular - regular[0], filled)
        pad = min(filled.shape[1] - 1, 3 * int(np.ceil(raster / step)) * 10)
        smooth = sosfiltfilt(sos, filled - line, padlen=pad, axis=-1) + line
        width = 2 * int(np.ceil(raster / step)) + 1
        lo = minimum_filter1d(filled, width, axis=-1, mode="nearest")
        hi = maximum_filter1d(filled, width, axis=-1, mode="nearest")
        bounded = np.clip(smooth, lo, hi)
        for i, r in enumerate(rows):
            out[r] = np.interp(grid, regular, bounded[i])
    else:
        for r in rows:
            out[r] = np.interp(grid, time[finite[r]], x[r, finite[r]])
    for r in rows:
        if not finite[r].all():
            out[r, np.interp(grid, time, (~finite[r]).astype(np.float64)) > 0] = np.nan
    return out


def _straight_lines(x: FloatArray, y: FloatArray) -> FloatArray:
    """The least-squares straight line through each row of ``y`` over ``x``, on ``x``."""
    dx = x - x.mean()
    ym = y.mean(axis=-1, keepdims=True)
    # row by row: a row's line does not depend on the rows filtered beside it
    slope = (np.array([[np.dot(r, dx)] for r in y - ym]) / np.dot(dx, dx) if dx.any()
             else np.zeros_like(ym))
    return np.asarray(ym + slope * dx, dtype=np.float64)


def resample_recording(recording: Recording, raster: float) -> Recording:
    """A recording on another raster, segment by segment, with the same rules as the
    readers: flags and integer steps held, continuous channels anti-aliased and interpolated.

    Parameters
    ----------
    recording : Recording
        The source, returned as it is when it is on ``raster`` already; otherwise segments
        shorter than three target rasters are dropped.
    raster : float
        Target raster T_s. [s]

    Examples
    --------
    >>> import numpy as np
    >>> from o2diag.recording import Recording
    >>> t = np.arange(0, 10, 0.01)
    >>> rec = Recording.from_arrays(t, {"lambda_sensor": 1 + 0.01 * t}, {"lambda_sensor": "-"})
    >>> out = resample_recording(rec, 0.1)
    >>> out.raster, out.n_samples, round(float(out["lambda_sensor"][50]), 6)
    (0.1, 100, 1.05)
    """
    from o2diag.conventions import is_flag
    from o2diag.exceptions import ParameterError
    from o2diag.recording import Segment

    if not raster > 0:
        raise ParameterError(f"raster {raster} s must be positive")
    if abs(recording.raster - raster) < 1e-12:
        return recording  # already there (recordings are not changed in place)
    segments = []
    for seg in recording.segments:
        first = np.ceil(seg.start / raster - 1e-9)
        last = np.floor(seg.stop / raster + 1e-9)
        if last - first < 2:
            continue
        grid = np.arange(first, last + 1) * raster + 0.0
        held = [n for n in seg.data if is_flag(n) or n == "gear"]
        continuous = [n for n in seg.data if n not in held]
        data = {n: resample_hold(seg.time, seg.data[n], grid) for n in held}
        rows = max(1, _BLOCK_SAMPLES // max(seg.time.size, 1))  # bounded memory
        for i in range(0, len(continuous), rows):
            names = continuous[i:i + rows]
            block = _resample_channels(seg.time, np.stack([seg.data[n] for n in names]),
                                       grid, raster)
            data.update(zip(names, block, strict=True))
        segments.append(Segment(grid, {n: data[n] for n in seg.data}))
    if not segments:
        raise ParameterError(f"{recording.origin or 'recording'}: no segment spans three "
                             f"rasters of {raster} s")
    metadata = dict(recording.metadata)
    metadata.setdefault("source_raster", recording.raster)  # the log's own step
    metadata["raster"] = raster
    return Recording(segments, recording.units, metadata, raster, recording.origin)
