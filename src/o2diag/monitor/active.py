"""The sensor's answer to an active A/F test: every step of the logged λ set point, timed from
the set point's own edge.

Where passive trips carry too little (DESIGN.md §2, "Where passive logs carry too little"),
production monitors make the evidence: the ECU steps the λ set point (or the fuel trim)
around stoichiometry under enable conditions, and judges the sensor's answer to each
commanded edge, per direction (Toyota's active A/F control, Kia/Hyundai's six-pattern test,
Subaru's trim steps). A step of the set point changes the injected fuel at once; the gas at
the sensor follows after combustion and transport, and the reading after the sensor's own
delay and lag. Near λ 1 no clamp cuts the answer short, so the time constant resolves in both
directions (a fuel cut-off entry's answer runs into the lean clamp within its first per cent).

The test is found in the log, not read from any simulator: a set-point step is a change of at
least ``min_step`` within ``ramp`` seconds between two levels that each hold for ``min_hold``
seconds, in closed loop and away from fuel cut-offs. Each step is an answer in its direction
(the set point rising: λ rises, ``rich_to_lean``), fitted on all its samples as a first-order
lag with dead time from the level before to the level after (thesis eq. 2.2, both levels
free, in φ = 1/λ), through the logger's kernel and sample-and-hold as the fuel cut-off
answers are (:func:`~o2diag.monitor.transitions.segment_timing`):

    φ(t) = φ_after + (φ_before − φ_after) · exp(−max(t − T_d, 0) / τ).

The answers are :class:`~o2diag.monitor.transitions.Transition` objects, timed from the
edge, with the standard errors of T_d and τ; the ``active`` rule judges them against a healthy
reference in engine speed, as the ``transitions`` rule judges the cut-off answers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.monitor.config import (
    ACTIVE_CLOSED_BEFORE,
    ACTIVE_CLOSED_SHARE,
    ACTIVE_MIN_SAMPLES,
    ACTIVE_PRE,
    DEFAULT,
    LEAST_HOLD,
    LEAST_TAU,
    LEAST_TAU_BOUND,
    LEAST_TAU_SPAN,
    LEAST_TAU_START,
    STEP_FIT_SCALE,
    STEP_FIT_SCALE_LEVEL,
    STEP_SIZE_RANGE,
    STEP_START,
    STEP_TOLERANCE,
)
from o2diag.monitor.transitions import (
    LEAN_TO_RICH,
    RICH_TO_LEAN,
    Transition,
    crossing,
    fit_errors,
    log_step,
    segment_timing,
)
from o2diag.recording import Recording

FloatArray = NDArray[np.float64]

__all__ = ["SetPointStep", "find_active_answers", "fit_step_answer", "fit_step_answers",
           "set_point_steps"]


@dataclass(frozen=True)
class SetPointStep:
    """One step of the logged λ set point between two held levels.

    Attributes
    ----------
    time : where the set point crosses the middle of its two levels [s]
    before, after : the levels [-]
    since : when the level before began to hold [s]
    until : when the level after stops holding (the next move, or the segment's end) [s]
    """

    time: float
    before: float
    after: float
    since: float
    until: float

    @property
    def direction(self) -> str:
        """``rich_to_lean`` where the set point rises (λ rises), else ``lean_to_rich``."""
        return RICH_TO_LEAN if self.after > self.before else LEAN_TO_RICH


def set_point_steps(t: FloatArray, setpoint: FloatArray,
                    min_step: float = DEFAULT.active_min_step,
                    min_hold: float = DEFAULT.active_min_hold,
                    ramp: float = DEFAULT.active_ramp) -> list[SetPointStep]:
    """The steps of a set-point trace: two levels, each held for ``min_hold``, at least
    ``min_step`` apart, joined within ``ramp``.

    A level holds where consecutive samples, and samples half a ``ramp`` apart, differ by at
    most a quarter of ``min_step``, and the held samples next to the step span at most half
    of it (a slow drift, such as a cold start's enrichment fading, is no step).

    Parameters
    ----------
    t : array
        Sample times. [s]
    setpoint : array
        The logged λ set point (NaN where a cell is blank). [-]
    min_step : float
        Smallest step. [-]
    min_hold : float
        Each level holds at least this long. [s]
    ramp : float
        Longest the logged set point takes from one level to the other (a logger's
        interpolation or refresh). [s]

    Examples
    --------
    >>> t = np.arange(0.0, 4.0, 0.1)
    >>> sp = np.where(t < 2.0, 1.0, 1.03)
    >>> [(round(s.time, 2), s.direction) for s in set_point_steps(t, sp)]
    [(1.95, 'rich_to_lean')]
    """
    ok = np.isfinite(setpoint)
    t, sp = t[ok], setpoint[ok]
    if t.size < 3:
        return []
    tol = STEP_TOLERANCE * min_step
    # still: no move beyond tol from one sample to the next, nor over half a ramp (a step
    # interpolated onto a fine raster moves little per sample)
    lag = max(1, round(0.5 * ramp / max(float(np.median(np.diff(t))), 1e-9)))
    moved = np.zeros(sp.size, dtype=bool)
    if sp.size > lag:
        moved[lag:] = np.abs(sp[lag:] - sp[:-lag]) > tol
    still = (np.abs(np.diff(sp)) <= tol) & ~moved[1:]
    reach = ramp + lag * float(np.median(np.diff(t)))
    # held runs: maximal runs of still pairs, as sample ranges [first, last]
    edges = np.diff(np.r_[0, still.astype(np.int8), 0])
    firsts = np.flatnonzero(edges == 1)
    lasts = np.flatnonzero(edges == -1)  # the pair index after the run: its last sample
    runs = [(int(a), int(b)) for a, b in zip(firsts, lasts, strict=True)
            if t[b] - t[a] >= min_hold]
    out = []
    for (a1, b1), (a2, b2) in pairwise(runs):
        if t[a2] - t[b1] > reach + 1e-9:
            continue
        # the levels next to the edge: the last and first ``min_hold`` of each run
        near1 = sp[a1:b1 + 1][t[a1:b1 + 1] >= t[b1] - min_hold]
        near2 = sp[a2:b2 + 1][t[a2:b2 + 1] <= t[a2] + min_hold]
        if np.ptp(near1) > 2 * tol or np.ptp(near2) > 2 * tol:
            continue
        before, after = float(np.median(near1)), float(np.median(near2))
        if abs(after - before) < min_step:
            continue
        mid = 0.5 * (before + after)
        seg_t, seg_sp = t[b1:a2 + 1], sp[b1:a2 + 1]
        rising = after > before
        cross = np.flatnonzero(seg_sp >= mid if rising else seg_sp <= mid)
        i = int(cross[0]) if cross.size else seg_t.size - 1
        i = max(i, 1)
        x0, x1 = seg_sp[i - 1], seg_sp[i]
        frac = (mid - x0) / (x1 - x0) if x1 != x0 else 0.5
        time = float(seg_t[i - 1] + np.clip(frac, 0.0, 1.0) * (seg_t[i] - seg_t[i - 1]))
        out.append(SetPointStep(time, before, after, float(t[a1]), float(t[b2])))
    return out


def _steps_model(theta: FloatArray, t: FloatArray, edges: FloatArray, lags: FloatArray,
                 weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The logged φ of a run of answers and its Jacobian: from the level ``theta[0]``, each
    edge i adds Δ_i·(1 − exp(−max(t − t_i − T_d,i, 0)/τ_i)) (``theta[1 + 3i : 4 + 3i]`` =
    T_d,i, τ_i, Δ_i), through the logger's kernel (answers that overlap add up)."""
    m = edges.size
    value = np.full(t.size, float(theta[0]))
    jac = np.zeros((t.size, 1 + 3 * m))
    jac[:, 0] = 1.0
    tl = t[:, None] - lags[None, :]
    for i in range(m):
        td, tau, delta = (float(v) for v in theta[1 + 3 * i:4 + 3 * i])
        u = tl - edges[i] - td
        on = u > 0
        decay = np.where(on, np.exp(-np.where(on, u, 0.0) / tau), 1.0)
        value += delta * ((1.0 - decay) @ weights)
        jac[:, 1 + 3 * i] = (-delta / tau * np.where(on, decay, 0.0)) @ weights
        jac[:, 2 + 3 * i] = (-delta / tau ** 2 * np.where(on, u * decay, 0.0)) @ weights
        jac[:, 3 + 3 * i] = (1.0 - decay) @ weights
    return value, jac


def fit_step_answers(t: FloatArray, phi: FloatArray, edges: FloatArray,
                     start: Sequence[tuple[float, float, float]], level: float,
                     lags: FloatArray | None = None, weights: FloatArray | None = None,
                     quantum: float = 0.0, samples_per_log: float = 1.0,
                     earliest: float = 0.0) -> tuple[FloatArray, float] | None:
    """T_d, τ and the step Δ of each answer in a run of set-point steps, fitted together by
    least squares on all the run's samples: an answer still under way at the next edge adds
    to the next one's instead of being taken for its start.

    Parameters
    ----------
    t : array
        Sample times. [s]
    phi : array
        The logged φ = 1/λ at ``t``. [-]
    edges : array
        The set point's edges, in ``t``'s time. [s]
    start : sequence of (float, float, float)
        Per edge, the starting T_d [s], τ [s] and Δ [-]; each Δ is fitted within 0.25 … 2
        times its start, the same sign.
    level : float
        The starting level before the first edge. [-]
    lags, weights : arrays, optional
        The logger's kernel (:func:`~o2diag.monitor.transitions.logger_kernel`).
    quantum : float
        The log's quantization step in φ. [-]
    samples_per_log : float
        Samples of ``t`` per logged sample. [-]
    earliest : float
        The set point's own logging step: an edge is known to within half of it, so each
        T_d is at least −``earliest``/2. [s]

    Returns
    -------
    (array, float) or None
        Per edge a row (T_d, τ, Δ, sd(T_d), sd(τ)), and the fitted level before the first
        edge; None where the fit fails or does not converge.
    """
    from scipy.optimize import least_squares

    if lags is None or weights is None:
        lags, weights = np.zeros(1), np.ones(1)
    good = np.isfinite(phi)
    t, phi = t[good], phi[good]
    m = edges.size
    if m == 0 or t.size < 4 * m + 4:
        return None
    span = float(t[-1] - t[0])
    lo, hi, x0 = [level - 0.5], [level + 0.5], [level]
    for (td0, tau0, delta0) in start:
        a, b = sorted((STEP_SIZE_RANGE[0] * delta0, STEP_SIZE_RANGE[1] * delta0))
        lo += [-0.5 * earliest, LEAST_TAU_BOUND, a]
        hi += [span, max(span, LEAST_TAU_SPAN), b]
        x0 += [td0, tau0, delta0]
    x = np.clip(x0, np.add(lo, 1e-9), np.subtract(hi, 1e-9))

    def resid(theta: FloatArray) -> FloatArray:
        out: FloatArray = _steps_model(theta, t, edges, lags, weights)[0] - phi
        return out

    def jac(theta: FloatArray) -> FloatArray:
        return _steps_model(theta, t, edges, lags, weights)[1]

    try:
        res = least_squares(resid, x, jac=jac, bounds=(lo, hi),
                            x_scale=[STEP_FIT_SCALE_LEVEL] + list(STEP_FIT_SCALE) * m,
                            max_nfev=100 * m)
    except (ValueError, FloatingPointError):
        return None
    if res.status <= 0:
        return None
    sd = fit_errors(res.fun, res.jac, quantum, samples_per_log)
    rows = np.column_stack([res.x[1::3], res.x[2::3], res.x[3::3], sd[1::3], sd[2::3]])
    return rows, float(res.x[0])


def fit_step_answer(t: FloatArray, phi: FloatArray, start: tuple[float, float, float, float],
                    lags: FloatArray | None = None, weights: FloatArray | None = None,
                    quantum: float = 0.0, samples_per_log: float = 1.0, earliest: float = 0.0
                    ) -> tuple[float, float, float, float, float, float]:
    """T_d and τ of one answer to a set-point step at t = 0 (:func:`fit_step_answers` with
    one edge).

    Parameters
    ----------
    t : array
        Sample times from the edge, before and after it. [s]
    phi : array
        The logged φ = 1/λ at ``t``. [-]
    start : (float, float, float, float)
        Starting T_d [s], τ [s], level before and level after [-].
    lags, weights : arrays, optional
        The logger's kernel.
    quantum, samples_per_log, earliest : float
        As :func:`fit_step_answers`.

    Returns
    -------
    dead_time, time_constant, before, after, dead_time_std, time_constant_std : float
        NaN throughout where the fit fails or does not converge.

    Examples
    --------
    >>> t = np.arange(-0.3, 0.8, 0.01)
    >>> phi = 1.03 - 0.06 * (1 - np.exp(-np.maximum(t - 0.2, 0) / 0.08))
    >>> td, tau, *_ = fit_step_answer(t, phi, (0.15, 0.05, 1.03, 0.97))
    >>> round(td, 3), round(tau, 3)
    (0.2, 0.08)
    """
    td0, tau0, before0, after0 = start
    out = fit_step_answers(t, phi, np.zeros(1), [(td0, tau0, after0 - before0)], before0,
                           lags, weights, quantum, samples_per_log, earliest)
    if out is None:
        nan = float("nan")
        return nan, nan, nan, nan, nan, nan
    rows, before = out
    td, tau, delta, sd_td, sd_tau = (float(v) for v in rows[0])
    return td, tau, before, before + delta, sd_td, sd_tau


#: Why a set-point step near a fuel cut-off is no answer (the purge's steps).
_NEAR_CUT = "a fuel cut-off lies within the answer or the settling time before it"


def _closed_loop(seg_data: dict[str, FloatArray], t: FloatArray, logged: bool,
                 since: float, edge: float, until: float, settle: float, pre: float,
                 steady: float) -> str:
    """Why the samples around an edge are not closed-loop control at a held operating point,
    away from cut-offs (empty: they are)."""
    if "fuel_cut" in seg_data:
        near = (t >= edge - settle) & (t <= until)
        if np.any(seg_data["fuel_cut"][near] > 0.5):
            return _NEAR_CUT
    near = (t >= edge - pre) & (t <= until)
    for name, what in (("air_mass", "air charge"), ("engine_speed", "engine speed")):
        if name in seg_data:
            x = seg_data[name][near]
            x = x[np.isfinite(x)]
            if x.size and np.ptp(x) > steady * max(float(np.mean(np.abs(x))), 1e-9):
                return (f"the {what} moves by more than {100 * steady:g} % during the answer: "
                        "the step's answer is not the set point's alone")
    if logged:
        closed = seg_data["closed_loop_active"]
        before = (t >= max(since, edge - ACTIVE_CLOSED_BEFORE)) & (t < edge)
        after = (t >= edge) & (t <= until)
        if not (np.all(closed[before] > 0.5) and np.mean(closed[after] > 0.5)
                                                  >= ACTIVE_CLOSED_SHARE):
            return "the λ controller is not in closed loop at the step"
    return ""


def find_active_answers(recording: Recording, min_step: float = DEFAULT.active_min_step,
                        min_hold: float = DEFAULT.active_min_hold,
                        ramp: float = DEFAULT.active_ramp, window: float = DEFAULT.event_window,
                        pre: float = ACTIVE_PRE, levels: tuple[float, float] = DEFAULT.levels,
                        settle: float = DEFAULT.settle, steady: float = DEFAULT.active_steady,
                        lambda_channel: str = "lambda_sensor") -> list[Transition]:
    """Every step of the logged λ set point and the sensor's answer to it.

    Parameters
    ----------
    recording : Recording
        With a logged ``lambda_setpoint`` (a fallback of 1 holds no step), ``engine_speed``
        and the λ channel; ``closed_loop_active`` and ``fuel_cut`` where logged.
    min_step, min_hold, ramp : float
        What a set-point step is (:func:`set_point_steps`). [-], [s], [s]
    window : float
        Longest answer fitted after an edge. [s]
    pre : float
        Samples this long before the edge enter the fit. [s]
    levels : (float, float)
        The crossings, as fractions of the way, that start the fit. [-]
    settle : float
        No fuel cut-off this long before the edge. [s]
    steady : float
        The air charge and the engine speed (where logged) span at most this share of their
        mean over the answer: a step at a held operating point. [-]
    lambda_channel : str
        The sensor's reading.

    Returns
    -------
    list of Transition
        In time order; ``time`` is the set point's edge, ``lambda_start`` and ``lambda_end``
        the reading's fitted levels, ``reason`` why a step is not evaluable. Steps with a fuel
        cut-off within ``settle`` before them or in their answer (the ECU's purge after a
        cut-off) are left out.
    """
    if "lambda_setpoint" not in recording.channels \
            or "lambda_setpoint" in (recording.metadata.get("fallbacks") or {}):
        return []
    closed_logged = ("closed_loop_active" in recording.channels
                     and "closed_loop_active" not in (recording.metadata.get("fallbacks")
                                                      or {}))
    step = log_step(recording, lambda_channel)
    sp_step = log_step(recording, "lambda_setpoint")
    raster = float(recording.raster)
    out: list[Transition] = []
    nan = float("nan")
    for seg in recording.segments:
        t = seg.time
        if t.size < ACTIVE_MIN_SAMPLES or lambda_channel not in seg.data:
            continue
        steps = set_point_steps(t, seg.data["lambda_setpoint"], min_step, min_hold, ramp)
        if not steps:
            continue
        lam = seg.data[lambda_channel]
        speed = seg.data.get("engine_speed", np.full(t.size, nan))
        timing = segment_timing(t, lam, raster, step, pre)
        run: list[SetPointStep] = []
        for s in steps:
            stop = min(s.until, s.time + window)
            why = _closed_loop(seg.data, t, closed_logged, s.since, s.time, stop, settle,
                               pre, steady)
            if why == _NEAR_CUT:  # the ECU's purge after a cut-off, not a test: left out
                out += _answers(run, t, lam, speed, timing, pre, window, levels, sp_step)
                run = []
                continue
            if why:
                out += _answers(run, t, lam, speed, timing, pre, window, levels, sp_step)
                run = []
                out.append(_failed(s, float(np.interp(s.time, t, speed)), why))
                continue
            if run and not (s.time - run[-1].until <= 2 * ramp
                            and abs(run[-1].after - s.before) < 0.5 * min_step):
                out += _answers(run, t, lam, speed, timing, pre, window, levels, sp_step)
                run = []
            run.append(s)
        out += _answers(run, t, lam, speed, timing, pre, window, levels, sp_step)
    out.sort(key=lambda e: e.time)
    return out


def _failed(s: SetPointStep, engine_speed: float, reason: str) -> Transition:
    nan = float("nan")
    return Transition(s.direction, s.time, engine_speed, nan, nan, s.before, s.after, reason)


def _answers(run: list[SetPointStep], t: FloatArray, lam: FloatArray, speed: FloatArray,
             timing: Any, pre: float, window: float, levels: tuple[float, float],
             sp_step: float) -> list[Transition]:
    """The answers to a run of consecutive set-point steps (each step's level after is the
    next one's before), fitted together (:func:`fit_step_answers`); the first step is an
    answer only where the reading had settled before it, and stays in the fit either way."""
    out: list[Transition] = []
    if not run:
        return out
    first, last = run[0], run[-1]
    begin = max(first.since, first.time - pre)
    m = (t >= begin) & (t <= min(last.until, last.time + window))
    lam_m = lam[m]
    if m.sum() < ACTIVE_MIN_SAMPLES or not np.all(np.isfinite(lam_m)) or np.any(lam_m <= 0):
        return out + [_failed(s, float(np.interp(s.time, t, speed)), "reading missing")
                      for s in run]
    tm, phi = timing.taken[m], 1.0 / lam_m
    expected = [1.0 / s.after - 1.0 / s.before for s in run]
    before = tm < first.time
    # a first step whose reading had not settled is no answer, but stays in the fit: its
    # answer's tail is part of the next ones' samples
    unsettled = bool(before.any() and np.ptp(phi[before]) > 0.5 * abs(expected[0]))
    level = float(np.median(phi[before])) if before.any() else float(phi[0])
    edges = np.array([s.time for s in run])
    start = []
    at = level
    for k, s in enumerate(run):
        nxt = float(edges[k + 1]) if k + 1 < len(run) else float(tm[-1])
        gap = max(nxt - s.time, LEAST_HOLD)
        inside = (tm >= s.time) & (tm <= nxt)
        rising = expected[k] > 0
        # two samples beyond each level: the limit cycle's ripple crosses once and returns
        tx = [crossing(tm[inside] - s.time, phi[inside], at + f * expected[k], rising, 2)
              for f in levels]
        a = [float(np.log(1.0 / (1.0 - f))) for f in levels]
        if all(np.isfinite(tx)) and tx[1] > tx[0]:
            tau0 = (tx[1] - tx[0]) / (a[1] - a[0])
            td0 = tx[0] - tau0 * a[0]
        else:  # no crossing yet (a late or slow answer): start within the hold
            td0, tau0 = STEP_START[0] * gap, STEP_START[1] * gap
        start.append((float(np.clip(td0, 0.0, gap)), float(np.clip(tau0, LEAST_TAU_START, gap)),
                      expected[k]))
        at += expected[k]
    q_phi = timing.quantum * float(np.median(phi)) ** 2 if timing.quantum > 0 else 0.0
    fitted = fit_step_answers(tm, phi, edges, start, level, timing.lags, timing.weights,
                              q_phi, timing.samples_per_log, sp_step)
    if fitted is None:
        return out + [_failed(s, float(np.interp(s.time, t, speed)),
                              "the answers do not fit first-order lags with dead time (or "
                              "their fit did not converge)") for s in run]
    rows, at = fitted
    for k, (s, (td, tau, delta, sd_td, sd_tau), want) in enumerate(
            zip(run, rows, expected, strict=True)):
        n = float(np.interp(s.time, t, speed))
        if k == 0 and unsettled:
            out.append(_failed(s, n, "the reading had not settled before the step"))
        elif abs(delta) < 0.5 * abs(want):
            out.append(_failed(s, n, "the reading does not follow the set point's step"))
        elif not (tau > LEAST_TAU and sd_td > 0 and sd_tau > 0
                  and np.isfinite(sd_td) and np.isfinite(sd_tau)):
            # a lag at its bound, with no spread: the samples do not resolve this answer
            out.append(_failed(s, n, "the answer's lag is not resolved (its fit stopped at a "
                                     "bound)"))
        else:
            out.append(Transition(s.direction, s.time, n, float(td), float(tau),
                                  float(1.0 / at), float(1.0 / (at + delta)),
                                  dead_time_std=float(sd_td), time_constant_std=float(sd_tau)))
        at += delta
    return out
