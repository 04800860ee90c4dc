"""Residual windows and their statistics: μ_r (eq. 5.2) and σ_r (the standard deviation,
the square root of eq. 5.3) over N samples of T_s.

- :func:`steady_windows`: the thesis's enable: back-to-back windows of steady closed-loop
  operation (closed loop active, no fuel cut-off, warm, sensor ready).
- :func:`event_windows`: a window after each λ event — a fuel cut-off edge, or a step of the
  model's λ̂ (tip-in, tip-out, set-point step) — with the event's direction.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from o2diag.monitor.config import DEFAULT, LAMBDA_STEP_GAP
from o2diag.monitor.residuals import ResidualTrace
from o2diag.monitor.transitions import LEAN_TO_RICH, RICH_TO_LEAN
from o2diag.recording import Recording, mask_runs

__all__ = ["ResidualWindow", "event_windows", "lambda_steps", "steady_windows"]


@dataclass(frozen=True)
class ResidualWindow:
    """One residual window.

    Attributes
    ----------
    start, stop : first and last time stamp [s]
    direction : ``"rich_to_lean"``, ``"lean_to_rich"`` or None (steady)
    n : residual samples in the window [-]
    mean : μ_r, eq. 5.2 [-]
    std : σ_r, the standard deviation (eq. 5.3 without the square) [-]
    """

    start: float
    stop: float
    direction: str | None
    n: int
    mean: float
    std: float

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly form."""
        return asdict(self)


def _window(trace: ResidualTrace, a: int, b: int, direction: str | None
            ) -> ResidualWindow | None:
    r = trace.residual[a:b]
    ok = np.isfinite(r)
    if ok.sum() < max(3, (b - a) // 2):
        return None
    v = r[ok]
    return ResidualWindow(float(trace.time[a]), float(trace.time[b - 1]), direction,
                          int(v.size), float(v.mean()), float(v.std()))


def _channel(recording: Recording, name: str) -> NDArray[np.float64] | None:
    return recording[name] if name in recording.channels else None


def steady_windows(trace: ResidualTrace, recording: Recording, window: int,
                   coolant_min: float) -> list[ResidualWindow]:
    """Back-to-back windows where the thesis's monitor is enabled.

    Parameters
    ----------
    trace : ResidualTrace
        From :func:`~o2diag.monitor.residuals.generate_residuals` on ``recording``.
    recording : Recording
        The trip on T_s.
    window : int
        N. [samples]
    coolant_min : float
        Warm threshold. [°C]
    """
    enable = trace.evaluable.copy()
    for name, test in (("closed_loop_active", lambda x: x > 0.5),
                       ("coolant_temperature", lambda x: x >= coolant_min)):
        x = _channel(recording, name)
        if x is not None:
            enable &= test(x)
    out = []
    for a, b in _runs(enable, trace.segment):
        for s in range(a, b - window + 1, window):
            w = _window(trace, s, s + window, None)
            if w is not None:
                out.append(w)
    return out


def _runs(mask: NDArray[np.bool_], segment: NDArray[np.int64]) -> list[tuple[int, int]]:
    """Contiguous runs of ``mask`` that stay inside one segment."""
    bounds = [0, *(np.flatnonzero(np.diff(segment) != 0) + 1).tolist(), int(segment.size)]
    out = []
    for a, b in itertools.pairwise(bounds):
        out += [(a + i, a + j) for i, j in mask_runs(mask[a:b])]
    return out


def lambda_steps(trace: ResidualTrace, raster: float,
                 threshold: float = DEFAULT.lambda_step,
                 horizon: float = DEFAULT.lambda_step_time) -> list[tuple[float, str]]:
    """Steps of the model's λ̂ by more than ``threshold`` within ``horizon`` seconds.

    Parameters
    ----------
    trace : ResidualTrace
        The residual trace.
    raster : float
        T_s. [s]
    threshold : float
        Smallest change of λ̂. [-]
    horizon : float
        Time over which it is measured. [s]
    """
    h = max(1, round(horizon / raster))
    out: list[tuple[float, str]] = []
    for s in np.unique(trace.segment):
        idx = np.flatnonzero(trace.segment == s)
        p = trace.predicted[idx]
        if p.size <= h:
            continue
        d = p[h:] - p[:-h]
        i = 0
        while i < d.size:
            if np.isfinite(d[i]) and abs(d[i]) > threshold:
                out.append((float(trace.time[idx[i]]),
                            RICH_TO_LEAN if d[i] > 0 else LEAN_TO_RICH))
                i += LAMBDA_STEP_GAP * h
            else:
                i += 1
    return out


def event_windows(trace: ResidualTrace, events: Sequence[tuple[float, str]], window: int
                  ) -> list[ResidualWindow]:
    """A window of N samples after each event (the first after its start time).

    Parameters
    ----------
    trace : ResidualTrace
        The residual trace.
    events : sequence of (time, direction)
        Event times [s] and directions.
    window : int
        N. [samples]
    """
    out = []
    last_stop = -np.inf
    for t0, direction in sorted(events):
        if t0 <= last_stop:
            continue
        i = int(np.searchsorted(trace.time, t0))
        if i >= trace.time.size:
            continue
        seg = trace.segment[i]
        b = i + window
        if b > trace.time.size or trace.segment[b - 1] != seg:
            continue
        w = _window(trace, i, b, direction)
        if w is not None:
            out.append(w)
            last_stop = w.stop
    return out
