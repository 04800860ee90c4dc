"""Filters: band-stop for narrow-band noise, Hampel outlier removal (thesis §4.2).

Zero-phase filtering (forward and backward) is offline only; a monitor to be ported to an ECU
needs the causal variant (``zero_phase=False``), which delays the band's neighbourhood.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, sosfilt, sosfiltfilt

from o2diag.exceptions import ParameterError

__all__ = ["bandstop", "hampel"]

FloatArray = NDArray[np.float64]


def bandstop(x: FloatArray, raster: float, low: float, high: float, order: int = 4,
             zero_phase: bool = True) -> FloatArray:
    """Butterworth band-stop filter, second-order sections.

    Parameters
    ----------
    x : array, shape (n_samples,)
        One contiguous signal.
    raster : float
        Sample time T_s. [s]
    low, high : float
        Edges of the stop band. [Hz]
    order : int
        Butterworth order (doubled in effect when ``zero_phase``).
    zero_phase : bool
        Filter forward and backward (no delay, offline only); else causal.
    """
    nyquist = 0.5 / raster
    if not 0 < low < high < nyquist:
        raise ParameterError(f"band-stop edges {low}–{high} Hz must satisfy 0 < low < high < "
                             f"{nyquist:g} Hz (Nyquist)")
    sos = butter(order, [low / nyquist, high / nyquist], btype="bandstop", output="sos")
    x = np.asarray(x, dtype=np.float64)
    out = sosfiltfilt(sos, x) if zero_phase else sosfilt(sos, x)
    return np.asarray(out, dtype=np.float64)


def hampel(x: FloatArray, window: int = 7, n_sigmas: float = 3.0
           ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Hampel filter: replace samples far from their running median by that median.

    Parameters
    ----------
    x : array, shape (n_samples,)
        One contiguous signal.
    window : int
        Half-width of the window: 2·window + 1 samples.
    n_sigmas : float
        Threshold in robust standard deviations (1.4826 · MAD).

    Returns
    -------
    cleaned : array
        The signal with outliers replaced.
    outliers : bool array
        Where samples were replaced.
    """
    if window < 1:
        raise ParameterError(f"Hampel window {window} must be ≥ 1")
    x = np.asarray(x, dtype=np.float64)
    padded = np.pad(x, window, mode="edge")
    views = np.lib.stride_tricks.sliding_window_view(padded, 2 * window + 1)
    med = np.nanmedian(views, axis=1)
    mad = 1.4826 * np.nanmedian(np.abs(views - med[:, None]), axis=1)
    outliers = np.abs(x - med) > n_sigmas * np.maximum(mad, 1e-12)
    outliers &= np.isfinite(x)
    cleaned = np.where(outliers, med, x)
    return cleaned, outliers
