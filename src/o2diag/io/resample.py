"""Resampling onto one raster without shifting any channel against another (DESIGN.md §2.1).

Continuous channels: when the source is faster than the target, a zero-phase low-pass
(Butterworth, second-order sections, forward and backward) at 0.8 × the target's Nyquist
frequency removes what would alias, then linear interpolation samples the target instants;
slower sources are interpolated linearly. Neither adds delay (a zero-order hold would add
half a sample). Flags and steps are held: the last source value at or before each instant.
Irregular sources (logger jitter) are first put on their own median raster by linear
interpolation. The filtered signal is bounded by the source's own range within one target
raster around each instant, so steps do not ring past what was measured: a sensor reading at
its clamp stays exactly at the clamp, a ramp stays a ramp.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter1d, minimum_filter1d
from scipy.signal import butter, sosfiltfilt

from o2diag.recording import Recording

__all__ = ["resample_continuous", "resample_hold", "resample_recording"]

FloatArray = NDArray[np.float64]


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
    if time.size < 2:
        return np.full(grid.shape, x[0] if x.size else np.nan)
    step = float(np.median(np.diff(time)))
    finite = np.isfinite(x)
    if not finite.any():
        return np.full(grid.shape, np.nan)
    if step < 0.5 * raster and time.size > 15:
        regular = np.arange(time[0], time[-1] + 0.5 * step, step)
        filled = np.interp(regular, time[finite], x[finite])
        sos = butter(4, 0.8 * step / raster, output="sos")  # 0.8 × target Nyquist
        # filter the residual of a straight line and add the line back: exact for ramps,
        # and the filter's edge transients stay small
        line = np.polyval(np.polyfit(regular - regular[0], filled, 1), regular - regular[0])
        pad = min(filled.size - 1, 3 * int(np.ceil(raster / step)) * 10)
        smooth = sosfiltfilt(sos, filled - line, padlen=pad) + line
        width = 2 * int(np.ceil(raster / step)) + 1
        lo = minimum_filter1d(filled, width, mode="nearest")
        hi = maximum_filter1d(filled, width, mode="nearest")
        out = np.interp(grid, regular, np.clip(smooth, lo, hi))
        lost = np.interp(grid, time, (~finite).astype(np.float64)) > 0
    else:
        out = np.interp(grid, time[finite], x[finite])
        lost = np.interp(grid, time, (~finite).astype(np.float64)) > 0
    out[lost] = np.nan
    return np.asarray(out, dtype=np.float64)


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
        data = {}
        for name, values in seg.data.items():
            if is_flag(name) or name == "gear":
                data[name] = resample_hold(seg.time, values, grid)
            else:
                data[name] = resample_continuous(seg.time, values, grid, raster)
        segments.append(Segment(grid, data))
    if not segments:
        raise ParameterError(f"{recording.origin or 'recording'}: no segment spans three "
                             f"rasters of {raster} s")
    metadata = dict(recording.metadata)
    metadata.setdefault("source_raster", recording.raster)  # the log's own step
    metadata["raster"] = raster
    return Recording(segments, recording.units, metadata, raster, recording.origin)
