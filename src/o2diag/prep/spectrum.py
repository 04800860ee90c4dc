"""Amplitude spectra and narrow-band lines (thesis §4.2, Fig 4.7).

The thesis found narrow-band content at 2.4–2.5 Hz and filtered it. Plausibly that is the λ
controller's own limit cycle (period ≈ four loop delays), which is excitation, not noise: so
:func:`track_lines` reports whether a line's frequency moves with the operating point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter
from scipy.signal import find_peaks, get_window, welch

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording

__all__ = ["Line", "Spectrum", "amplitude_spectrum", "find_lines", "recording_spectrum",
           "track_lines"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Spectrum:
    """A single-sided amplitude spectrum.

    Attributes
    ----------
    frequency : [Hz]
    amplitude : peak amplitude of a sinusoid at that frequency, in the signal's unit
    method : ``"fft"`` or ``"welch"``
    """

    frequency: FloatArray
    amplitude: FloatArray
    method: str

    @property
    def resolution(self) -> float:
        """Frequency step. [Hz]"""
        return float(self.frequency[1] - self.frequency[0])


@dataclass(frozen=True)
class Line:
    """A narrow-band line standing out of the local noise floor.

    Attributes
    ----------
    frequency : [Hz]
    amplitude : peak amplitude, signal unit
    floor : local noise floor (running median), signal unit
    prominence_db : 20·log10(amplitude / floor) [dB]
    moves_with_operating_point : set by :func:`track_lines`, None when not tracked
    by_operating_point : bin label → frequency of the line there [Hz]
    """

    frequency: float
    amplitude: float
    floor: float
    prominence_db: float
    moves_with_operating_point: bool | None = None
    by_operating_point: dict[str, float] = field(default_factory=dict)


def amplitude_spectrum(x: FloatArray, raster: float, method: str = "welch",
                       nperseg: int | None = None) -> Spectrum:
    """Single-sided amplitude spectrum of one contiguous signal.

    Parameters
    ----------
    x : array, shape (n_samples,)
        The signal (NaN not allowed).
    raster : float
        Sample time T_s. [s]
    method : str
        ``"fft"`` (one Hann-windowed FFT) or ``"welch"`` (averaged, 50 % overlap).
    nperseg : int, optional
        Welch segment length; default the whole signal or 4096 samples, whichever is shorter.

    Notes
    -----
    Amplitudes are peak amplitudes: a sinusoid A·sin(2πft) shows as A at f (window gain
    corrected).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size < 8:
        raise ParameterError(f"spectrum needs a 1-D signal of ≥ 8 samples, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ParameterError("spectrum: the signal holds NaN or inf; split it into segments")
    fs = 1.0 / raster
    if method == "fft":
        w = get_window("hann", x.size)
        spec = np.fft.rfft((x - x.mean()) * w)
        amp = 2.0 * np.abs(spec) / w.sum()
        return Spectrum(np.asarray(np.fft.rfftfreq(x.size, raster), np.float64), amp, "fft")
    if method != "welch":
        raise ParameterError(f"spectrum method {method!r} must be 'fft' or 'welch'")
    n = min(x.size, nperseg or 4096)
    f, p = welch(x, fs=fs, window="hann", nperseg=n, scaling="spectrum", detrend="constant")
    return Spectrum(np.asarray(f, np.float64), np.sqrt(2.0 * p), "welch")


def recording_spectrum(recording: Recording, channel: str, nperseg: int | None = None,
                       ) -> Spectrum:
    """Welch amplitude spectrum of a channel over every segment long enough, power-averaged.

    Parameters
    ----------
    recording : Recording
        The recording.
    channel : str
        Channel name.
    nperseg : int, optional
        Welch segment length; default 40 s of samples, or the longest segment if shorter.
    """
    lengths = [s.n_samples for s in recording.segments]
    n = nperseg or min(max(lengths), round(40.0 / recording.raster))
    powers, weights = [], []
    for seg in recording.segments:
        x = seg.data[channel]
        finite = np.isfinite(x)
        if finite.sum() < n:
            continue
        x = np.interp(np.arange(x.size), np.flatnonzero(finite), x[finite])
        f, p = welch(x, fs=1.0 / recording.raster, window="hann", nperseg=n,
                     scaling="spectrum", detrend="constant")
        powers.append(p)
        weights.append(x.size)
    if not powers:
        raise ParameterError(f"{recording.origin or 'recording'}: no segment of {channel} "
                             f"with ≥ {n} finite samples for a spectrum")
    p = np.average(np.vstack(powers), axis=0, weights=weights)
    return Spectrum(f, np.sqrt(2.0 * p), "welch")


def find_lines(spectrum: Spectrum, min_prominence_db: float = 10.0,
               floor_width: float = 0.5, min_frequency: float | None = None) -> list[Line]:
    """Lines standing out of the local noise floor, strongest first.

    Parameters
    ----------
    spectrum : Spectrum
        From :func:`amplitude_spectrum` or :func:`recording_spectrum`.
    min_prominence_db : float
        Height above the floor that makes a line. [dB]
    floor_width : float
        Width of the running median that estimates the floor. [Hz]
    min_frequency : float, optional
        Ignore lines below this; default three frequency steps. [Hz]
    """
    f, a = spectrum.frequency, spectrum.amplitude
    df = spectrum.resolution
    width = max(5, round(floor_width / df) | 1)
    floor = median_filter(a, size=width, mode="nearest")
    floor = np.maximum(floor, np.finfo(float).tiny)
    db = 20.0 * np.log10(np.maximum(a, np.finfo(float).tiny) / floor)
    peaks, _ = find_peaks(db, height=min_prominence_db)
    fmin = 3 * df if min_frequency is None else min_frequency
    lines = []
    for i in peaks:
        if f[i] < fmin or i == 0 or i == f.size - 1:
            continue
        # parabolic interpolation of the log amplitude refines the frequency
        y0, y1, y2 = np.log(a[i - 1: i + 2] + 1e-300)
        denom = y0 - 2 * y1 + y2
        shift = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
        lines.append(Line(float(f[i] + np.clip(shift, -0.5, 0.5) * df), float(a[i]),
                          float(floor[i]), float(db[i])))
    return sorted(lines, key=lambda ln: -ln.prominence_db)


def track_lines(recording: Recording, channel: str = "lambda_sensor",
                by: str = "engine_speed", edges: tuple[float, ...] | None = None,
                min_prominence_db: float = 10.0, min_duration: float = 20.0) -> list[Line]:
    """Lines of a channel, each marked as moving with the operating point or not.

    The spectrum of the whole recording gives the lines; the recording split into ranges of
    ``by`` (:func:`o2diag.prep.segments.split_by_speed`) gives each range's lines; in each
    range the line nearest in frequency (within ±40 %) is the same line. It moves when its
    frequency across the ranges spreads by more than three frequency steps of the ranges'
    spectra (and 0.1 Hz).

    Parameters
    ----------
    recording : Recording
        The recording.
    channel : str
        Channel to analyse.
    by : str
        Operating-point channel (engine speed by default). [rpm]
    edges : tuple of float, optional
        Bin edges of ``by``; default the thesis's midpoints (1250, 1750, 2300, 2850 rpm).
    min_prominence_db : float
        See :func:`find_lines`. [dB]
    min_duration : float
        Shortest contiguous stretch in a range that takes part. [s]
    """
    from o2diag.prep.segments import SPEED_BIN_EDGES, split_by_speed

    lines = find_lines(recording_spectrum(recording, channel), min_prominence_db)
    if by not in recording.channels:
        return lines
    parts = split_by_speed(recording, edges or SPEED_BIN_EDGES, min_duration, channel=by)
    per_bin: dict[str, list[Line]] = {}
    resolution = 0.0
    for label, part in parts.items():
        if part is None:
            continue
        n = min(max(s.n_samples for s in part.segments), round(20.0 / part.raster))
        spec = recording_spectrum(part, channel, nperseg=n)
        resolution = max(resolution, spec.resolution)
        per_bin[label] = find_lines(spec, min_prominence_db - 3.0)
    tracked = []
    for line in lines:
        freqs = {}
        for label, found in per_bin.items():
            near = [c for c in found if abs(c.frequency - line.frequency) < 0.4 * line.frequency]
            if near:
                freqs[label] = min(near, key=lambda c: abs(c.frequency - line.frequency)
                                   ).frequency
        spread = max(freqs.values()) - min(freqs.values()) if len(freqs) >= 2 else 0.0
        moves = len(freqs) >= 2 and spread > max(3.0 * resolution, 0.1)
        tracked.append(Line(line.frequency, line.amplitude, line.floor, line.prominence_db,
                            moves if len(freqs) >= 2 else None, freqs))
    return tracked
