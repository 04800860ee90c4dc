"""Forced fuel steps and their response: the reaction-time test of production monitors.

:func:`fuel_step_programme` holds the engine at one operating point on the dynamometer and,
after the closed loop has settled, forces open-loop fuel steps (rich and lean in turn).
:func:`step_responses` finds the steps in the logged fuel mass and fits each λ response with a
first-order lag plus dead time (thesis eq. 2.2, G(s) = e^(−T_d s)/(T_c s + 1)), so delay and time
constant are measured from the signals, per direction, never read from parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording
from o2diag.sim.cycles import DriveProgramme

__all__ = ["StepResponse", "fuel_step_programme", "step_responses"]


def fuel_step_programme(
    engine_speed: float = 1500.0,
    torque: float = 60.0,
    step: float = 0.06,
    period: float = 3.0,
    n_steps: int = 8,
    settle: float = 12.0,
    gear: int = 4,
) -> DriveProgramme:
    """Hold an operating point and force fuel steps of ±``step`` every ``period`` seconds.

    Parameters
    ----------
    engine_speed : float
        Held engine speed; below 900 rpm the car idles in neutral. [rpm]
    torque : float
        Held brake torque. [N·m]
    step : float
        Relative fuel step; the trim alternates between 1 + step and 1 − step. [-]
    period : float
        Time between steps. [s]
    n_steps : int
        Number of steps (rising and falling λ alternate).
    settle : float
        Closed-loop time before the first step. [s]
    gear : int
        Gear on the chassis dynamometer.
    """
    if not 0 < step < 0.25 or period < 1.0 or n_steps < 1:
        raise ParameterError("fuel steps need 0 < step < 0.25, period ≥ 1 s, n_steps ≥ 1")
    times = np.r_[0.0, settle + period * np.arange(n_steps + 1)]
    trims = np.r_[1.0, [1.0 + step if i % 2 == 0 else 1.0 - step for i in range(n_steps)], 1.0]
    # a lean start is unnecessary: the first step goes rich from the settled closed loop
    return DriveProgramme(
        "fuel_steps", times, engine_speed=np.full(times.size, engine_speed),
        torque=np.full(times.size, torque), gear=gear, fuel_trim=trims,
    )


@dataclass(frozen=True)
class StepResponse:
    """A fitted step of λ.

    Attributes
    ----------
    time : when the commanded fuel stepped [s]
    direction : ``"lean_to_rich"`` (λ falls) or ``"rich_to_lean"`` (λ rises)
    delay : dead time T_d from the fuel step to the start of the λ response [s]
    time_constant : first-order time constant T_c of the response [s]
    initial, final : λ before and after [-]
    rms_error : RMS misfit of the FOPDT model [-]
    """

    time: float
    direction: str
    delay: float
    time_constant: float
    initial: float
    final: float
    rms_error: float


def _fopdt(params: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    delay, tau, y0, dy = params
    s = np.clip(t - delay, 0.0, None)
    out: NDArray[np.float64] = y0 + dy * (1.0 - np.exp(-s / max(tau, 1e-4)))
    return out


def _find_steps(t: NDArray[np.float64], f: NDArray[np.float64], threshold: float,
                spacing: float) -> list[int]:
    """Indices where ``f`` jumps by more than ``threshold`` (relative) and stays there: the
    medians over 0.1 s before and after differ by that much; one index per ``spacing``."""
    raster = float(t[1] - t[0]) if t.size > 1 else 1.0
    half = max(round(0.1 / raster), 2)
    rel = np.abs(np.diff(f)) / np.maximum(np.abs(f[:-1]), 1e-9)
    found: list[int] = []
    for i in np.flatnonzero(rel > threshold / 2) + 1:
        if i < half or i + half > f.size or (found and t[i] - t[found[-1]] < spacing):
            continue
        before = np.median(f[i - half:i])
        after = np.median(f[i:i + half])
        if abs(after - before) > threshold * max(abs(before), 1e-9):
            found.append(int(i))
    return found


def step_responses(
    recording: Recording,
    output: str = "lambda_sensor",
    fuel: str = "fuel_mass",
    window: float = 2.0,
    min_relative_step: float = 0.03,
) -> list[StepResponse]:
    """Find the forced fuel steps in ``fuel`` and fit each response of ``output``.

    Parameters
    ----------
    recording : Recording
        A recording of :func:`fuel_step_programme` (or a measurement with such steps).
    output : str
        The λ channel to fit (``lambda_sensor``; ``lambda_at_sensor`` for the gas itself).
    fuel : str
        Channel in which the steps are found (commanded fuel mass).
    window : float
        Fitted span after each step. [s]
    min_relative_step : float
        A jump of ``fuel`` by more than this fraction between two samples is a step. [-]
    """
    out = []
    for seg in recording.segments:
        t = seg.time
        f = seg.data[fuel]
        y = seg.data[output]
        steps = _find_steps(t, f, min_relative_step, window)
        for i in steps:
            t_step = t[i] - 0.5 * (t[i] - t[i - 1])
            pre = (t >= t_step - 0.3) & (t < t_step)
            post = (t >= t_step) & (t <= t_step + window)
            if pre.sum() < 3 or post.sum() < 10:
                continue
            tt = t[post] - t_step
            yy = y[post]
            y0 = float(np.median(y[pre]))
            y1 = float(np.median(yy[-max(3, yy.size // 10):]))
            fit = least_squares(
                lambda p, tt=tt, yy=yy: _fopdt(p, tt) - yy,
                x0=[0.15, 0.1, y0, y1 - y0],
                bounds=([0.0, 0.005, -np.inf, -np.inf], [window / 2, window, np.inf, np.inf]),
            )
            delay, tau, a, b = fit.x
            out.append(StepResponse(
                time=float(t_step),
                direction="lean_to_rich" if b < 0 else "rich_to_lean",
                delay=float(delay), time_constant=float(tau), initial=float(a),
                final=float(a + b), rms_error=float(np.sqrt(np.mean(fit.fun ** 2))),
            ))
    return out
