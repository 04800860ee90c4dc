"""The sensor's answer to fuel cut-off entries and exits: a dead time and a time constant per
event and direction.

Where the information is (DESIGN.md §2, "Where the information is"): a fuel cut-off entry
is a rich-to-lean step of the gas at the sensor (φ = 1/λ falls to 0, pure air) and its exit a
lean-to-rich step (φ rises back). The ECU's own fuel cut-off flag says when the step was made,
independently of the sensor; the sensor's reading says when and how fast it answered.

Per event, the reading is taken as a first-order lag with dead time on φ (thesis eq. 2.2):
from φ_start to φ_end, it crosses a level φ_x at

    t_x = T_d + τ · ln((φ_start − φ_end) / (φ_x − φ_end)),

so two crossings (at 20 % and 80 % of the way to the reading's clamp) give both T_d (the
apparent dead time after the flag: combustion, transport, mixing and the sensor's own delay)
and τ. A delay fault raises T_d of its direction; a slow fault raises τ. Transport depends on
the exhaust flow, so T_d and τ are compared with a healthy reference at the same engine speed
(:mod:`o2diag.monitor.reference`).

Answers timed as the logger saw them (:func:`fit_answer`): the two crossings start the fit;
T_d and τ then come from every sample of the answer by least squares, on a model of what the
logger recorded — the answer above, clamped at the reading's logged limit, each sample the
value of the frame that last refreshed it (a λ refreshed every ``m``-th frame is held
between). A recording on a raster finer than the log's own step is seen through the average
hold and the linear interpolation instead (:func:`logger_kernel`); the monitor times a coarse
log on its own samples (:mod:`o2diag.monitor.analysis`). The level before the answer is
fitted too, from samples up to ``pre`` before the edge (a flag the logger shows late), so
that a reading delayed by ΔT reads T_d + ΔT whatever the shape before the edge. Each answer
carries the standard errors of T_d and τ (the Jacobian's, with the residual's scatter floored
at the log's quantization, q²/12, and counted once per refresh).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from o2diag.monitor.config import (
    ANSWER_FIT_DIFF_STEP,
    ANSWER_FIT_EVALUATIONS,
    ANSWER_FIT_MIN_SAMPLES,
    ANSWER_FIT_SCALE,
    COARSE_LOG,
    DEFAULT,
    ENTRY_LEVEL_RANGE,
    EXIT_FIT_REACH,
    EXIT_LEAST_TAU,
    EXIT_LEVEL_RANGE,
    LEAN_NEAR,
    LEAST_TAU_BOUND,
    LEAST_TAU_SPAN,
    LEAST_TAU_START,
    REFRESH_LEAST_SHARE,
    REFRESH_MOVE,
    ROUNDING_VARIANCE_DIVISOR,
)
from o2diag.recording import Recording

FloatArray = NDArray[np.float64]

__all__ = ["LEAN_TO_RICH", "RICH_TO_LEAN", "Transition", "crossing", "find_transitions",
           "fit_answer", "fit_errors", "log_step", "logger_kernel", "segment_timing"]

#: λ rising (fuel cut-off entry): the direction a ``rich_to_lean_*`` fault acts on.
RICH_TO_LEAN = "rich_to_lean"
#: λ falling (fuel cut-off exit): the direction a ``lean_to_rich_*`` fault acts on.
LEAN_TO_RICH = "lean_to_rich"


@dataclass(frozen=True)
class Transition:
    """One fuel cut-off entry or exit and the sensor's answer to it.

    Attributes
    ----------
    direction : ``"rich_to_lean"`` (entry, λ rising) or ``"lean_to_rich"`` (exit, λ falling)
    time : the fuel cut-off flag's edge [s]
    engine_speed : at the edge [rpm]
    dead_time : apparent dead time T_d from the edge (NaN when not evaluable) [s]
    time_constant : apparent time constant τ (NaN when not evaluable) [s]
    lambda_start, lambda_end : reading before the step and the level it heads for (the clamp
        on entry) [-]
    reason : why the event is not evaluable; empty when it is
    dead_time_std, time_constant_std : standard errors of T_d and τ from the least-squares
        fit (NaN where not fitted) [s]
    """

    direction: str
    time: float
    engine_speed: float
    dead_time: float
    time_constant: float
    lambda_start: float
    lambda_end: float
    reason: str = ""
    dead_time_std: float = float("nan")
    time_constant_std: float = float("nan")

    @property
    def evaluable(self) -> bool:
        """Whether both crossings were found."""
        return not self.reason

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly form (NaN as None)."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in asdict(self).items()}


def crossing(t: NDArray[np.float64], x: NDArray[np.float64], level: float, rising: bool,
             persist: int = 1) -> float:
    """First time ``x`` crosses ``level`` and stays beyond it for ``persist`` samples
    (linear interpolation), NaN if it never does.

    Parameters
    ----------
    t, x : arrays
        Times [s] and values.
    level : float
        The level.
    rising : bool
        Crossing upwards (else downwards).
    persist : int
        Samples in a row beyond the level (2: a ripple that crosses once and returns does
        not count).
    """
    side = x >= level if rising else x <= level
    n = side.size - max(persist, 1) + 1
    beyond = np.ones(max(n, 0), dtype=bool)
    for k in range(max(persist, 1)):
        beyond &= side[k:k + n]
    idx = np.flatnonzero(beyond)
    if idx.size == 0:
        return float("nan")
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    x0, x1 = x[i - 1], x[i]
    frac = (level - x0) / (x1 - x0) if x1 != x0 else 0.0
    return float(t[i - 1] + np.clip(frac, 0.0, 1.0) * (t[i] - t[i - 1]))


def _fopdt(t_first: float, t_second: float, a_first: float, a_second: float
           ) -> tuple[float, float]:
    """(T_d, τ) from two crossing times and their log factors ln((φs − φe)/(φx − φe))."""
    tau = (t_second - t_first) / (a_second - a_first)
    return t_first - tau * a_first, tau


def logger_kernel(raster: float, step: float | None = None, refresh: int = 1
                  ) -> tuple[FloatArray, FloatArray]:
    """How the logger smears a reading onto the event raster: lags and weights of the mean
    a sample on ``raster`` takes of the continuous reading behind it.

    A logger samples the ECU's λ every ``step`` seconds, and the ECU refreshes that value
    every ``refresh``-th frame: a sample is the reading a uniform 0 … (refresh − 1)·step
    earlier (the hold). Onto a finer raster the samples are interpolated linearly: a
    triangle of half-width ``step`` around the sample (no lag on average).

    Parameters
    ----------
    raster : float
        The event raster the answer is timed on. [s]
    step : float, optional
        The λ channel's own logging step; default ``raster`` (no interpolation). [s]
    refresh : int
        Frames per refresh of the logged λ (2: every second frame). [-]

    Returns
    -------
    lags, weights : arrays
        The reading at ``t − lag`` enters the sample at ``t`` with ``weight`` (they sum
        to 1). [s], [-]

    Examples
    --------
    >>> lags, w = logger_kernel(0.02)
    >>> lags.tolist(), w.tolist()
    ([0.0], [1.0])
    >>> lags, w = logger_kernel(0.02, 0.08, refresh=2)
    >>> round(float(lags @ w), 4)  # the hold lags by half a frame on average
    0.04
    """
    step = raster if step is None or step < COARSE_LOG * raster else float(step)
    h = min(raster, step) / 4.0
    hold = max(int(refresh) - 1, 0) * step
    box = np.ones(max(1, round(hold / h) + 1)) if hold > 0 else np.ones(1)
    if step > raster:
        m = round(step / h)
        tri = 1.0 - np.abs(np.arange(-m, m + 1)) / m
        first = -m * h
    else:
        tri, first = np.ones(1), 0.0
    w = np.convolve(box, tri)
    w = w / w.sum()
    lags = first + h * np.arange(w.size)
    keep = w > 1e-9
    return lags[keep], w[keep]


def _answer_model(theta: FloatArray, t: FloatArray, entry: bool, phi_clamp: float,
                  lags: FloatArray, weights: FloatArray) -> FloatArray:
    """The logged φ of one answer: first order with dead time from a level, clamped at the
    reading's limit, through the logger's kernel. ``theta`` = (T_d, τ, level): on entry the
    level before the answer (φ heads for 0, air); on exit the level the answer heads for
    (from 0, air)."""
    td, tau, level = float(theta[0]), float(theta[1]), float(theta[2])
    u = t[:, None] - lags[None, :] - td
    decay = np.exp(-np.maximum(u, 0.0) / tau)
    phi = level * decay if entry else level * (1.0 - decay)
    phi = np.maximum(phi, phi_clamp) if np.isfinite(phi_clamp) else phi
    out: FloatArray = phi @ weights
    return out


def fit_answer(t: FloatArray, phi: FloatArray, entry: bool, start: tuple[float, float, float],
               phi_clamp: float, lags: FloatArray | None = None,
               weights: FloatArray | None = None, quantum: float = 0.0,
               samples_per_log: float = 1.0) -> tuple[float, float, float, float, float]:
    """T_d and τ of one answer by least squares on all its samples.

    Parameters
    ----------
    t : array
        Sample times from the edge (the fuel cut-off flag), before and after it. [s]
    phi : array
        The logged φ = 1/λ at ``t``. [-]
    entry : bool
        True: a cut-off entry (φ falls from a level towards 0, air); False: an exit (φ rises
        from 0 towards a level).
    start : (float, float, float)
        Starting T_d [s], τ [s] and level [-] (the two-crossing estimate; on exit, the level
        the reading settles at bounds the fitted one to 0.9–1.15 times it).
    phi_clamp : float
        The reading's logged lean limit in φ (NaN: none). [-]
    lags, weights : arrays, optional
        The logger's kernel (:func:`logger_kernel`); default none.
    quantum : float
        The log's quantization step in φ near the answer. [-]
    samples_per_log : float
        Samples of ``t`` per logged sample (interpolated samples are not independent). [-]

    Returns
    -------
    dead_time, time_constant, level, dead_time_std, time_constant_std : float
        NaN throughout where the fit fails or does not converge (the evaluations run out
        before a tolerance is met): such a fit is no answer.

    Examples
    --------
    >>> t = np.arange(-0.5, 3.0, 0.08) + 0.037
    >>> phi = np.where(t < 0.2, 1.0, np.exp(-(t - 0.2) / 0.1))
    >>> td, tau, *_ = fit_answer(t, np.maximum(phi, 0.1), True, (0.25, 0.05, 1.0), 0.1)
    >>> round(td, 3), round(tau, 3)
    (0.2, 0.1)
    """
    from scipy.optimize import least_squares

    nan = float("nan")
    if lags is None or weights is None:
        lags, weights = np.zeros(1), np.ones(1)
    good = np.isfinite(phi)
    t, phi = t[good], phi[good]
    if t.size < ANSWER_FIT_MIN_SAMPLES:
        return nan, nan, nan, nan, nan
    td0, tau0, level0 = start
    span = float(t[-1] - t[0])
    # the level the answer heads for (exit) within 10 % below and 15 % above where the
    # reading settles (the purge and the controller's first steps move it); the level
    # before an entry is free
    lo = [float(t[0]), LEAST_TAU_BOUND,
          ENTRY_LEVEL_RANGE[0] if entry else EXIT_LEVEL_RANGE[0] * level0]
    hi = [float(t[-1]), max(span, LEAST_TAU_SPAN),
          ENTRY_LEVEL_RANGE[1] if entry else EXIT_LEVEL_RANGE[1] * level0]
    x0 = np.clip([td0, tau0, level0], np.add(lo, 1e-6), np.subtract(hi, 1e-6))

    def resid(theta: FloatArray) -> FloatArray:
        out: FloatArray = _answer_model(theta, t, entry, phi_clamp, lags, weights) - phi
        return out

    try:
        res = least_squares(resid, x0, bounds=(lo, hi), x_scale=list(ANSWER_FIT_SCALE),
                            diff_step=ANSWER_FIT_DIFF_STEP, max_nfev=ANSWER_FIT_EVALUATIONS)
    except (ValueError, FloatingPointError):
        return nan, nan, nan, nan, nan
    if res.status <= 0:  # evaluations ran out before any tolerance was met: not an answer
        return nan, nan, nan, nan, nan
    td, tau, level = (float(v) for v in res.x)
    sd = fit_errors(res.fun, res.jac, quantum, samples_per_log)
    return td, tau, level, float(sd[0]), float(sd[1])


def fit_errors(residuals: FloatArray, jacobian: FloatArray, quantum: float,
               samples_per_log: float) -> FloatArray:
    """Standard errors of a least-squares answer fit's parameters: the Jacobian's, with the
    residual's scatter floored at the log's quantization (q²/12) and each logged sample
    counted once however many interpolated samples it gave.

    Parameters
    ----------
    residuals, jacobian : arrays
        At the solution (``least_squares``'s ``fun`` and ``jac``).
    quantum : float
        The log's quantization step in the fitted signal. [-]
    samples_per_log : float
        Fitted samples per logged sample. [-]

    Returns
    -------
    array
        One per parameter (NaN where the fit does not determine it).
    """
    n, k = jacobian.shape
    n_eff = max(n / max(samples_per_log, 1.0), k + 1.0)
    dof = max(n_eff - k, 1.0)
    s2 = max(float(np.sum(residuals ** 2)) / n * n_eff / dof,
             quantum ** 2 / ROUNDING_VARIANCE_DIVISOR, 1e-10)
    jtj = jacobian.T @ jacobian / max(samples_per_log, 1.0)
    try:
        cov = s2 * np.linalg.pinv(jtj)
    except np.linalg.LinAlgError:
        return np.full(k, np.nan)
    out: FloatArray = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return out


def _refresh_frames(lam: FloatArray, raster: float, step: float) -> int:
    """Frames per refresh of the logged λ, from how often the reading stands still while it
    clearly moves: a value refreshed every m-th frame is flat on (m − 1) of m steps."""
    p = max(1, round(step / raster))
    if lam.size < 4 * p + 2:
        return 1
    x = lam[::p] if p > 1 else lam
    moving = np.abs(x[2:] - x[:-2]) > REFRESH_MOVE
    if moving.sum() < 10:
        return 1
    flat = float(np.mean(np.diff(x)[1:][moving] == 0.0))
    return max(1, min(4, round(1.0 / max(1.0 - flat, REFRESH_LEAST_SHARE))))


def log_step(recording: Recording, channel: str = "lambda_sensor") -> float:
    """The λ channel's own logging step: the reader's time checks, else the raster the
    recording was resampled from, else its raster. [s]

    Parameters
    ----------
    recording : Recording
        As read or resampled.
    channel : str
        The λ channel.
    """
    checks = (recording.metadata.get("time_checks") or {}).get("channels") or {}
    step = (checks.get(channel) or {}).get("median_step") \
        or recording.metadata.get("source_raster") or recording.raster
    return float(step)


def find_transitions(recording: Recording, window: float = DEFAULT.event_window,
                     min_cut: float = DEFAULT.min_cut, settle: float = DEFAULT.settle,
                     levels: tuple[float, float] = DEFAULT.levels,
                     min_span: float = DEFAULT.min_span, lambda_channel: str = "lambda_sensor",
                     timing: str = DEFAULT.answer_timing,
                     pre: float = DEFAULT.answer_pre) -> list[Transition]:
    """Every fuel cut-off entry and exit of a recording, with the sensor's T_d and τ.

    Parameters
    ----------
    recording : Recording
        With ``fuel_cut`` (logged or the fallback of :mod:`o2diag.io.fallbacks`),
        ``engine_speed`` and the λ channel, on the event raster; the λ channel's own logging
        step is read from the reader's time checks (else the recording's raster).
    window : float
        Longest answer looked for after the edge (answers come up to ≈ 1.5 s late on
        production ECUs). [s]
    min_cut : float
        A cut-off shorter than this has no evaluable exit (the reading has not settled at
        its clamp), nor an entry. [s]
    settle : float
        Before an entry, this long without cut-off; the level after an exit is the reading's
        median between ``settle`` and ``settle + 1`` s after the edge. [s]
    levels : (float, float)
        Crossing levels as fractions of the way from the start reading to the end reading,
        in φ = 1/λ (the start of the fit, and the whole estimate with ``timing="crossings"``).
    min_span : float
        Smallest change of φ between start and end for an evaluable event. [-]
    lambda_channel : str
        The sensor's reading.
    timing : str
        ``"least_squares"`` (every sample, through the logger's kernel; :func:`fit_answer`)
        or ``"crossings"`` (the two crossings alone).
    pre : float
        Samples this long before the edge enter the fit (on exit, from where the reading last
        stood at its lean limit, if that is later). [s]
    """
    if timing not in ("least_squares", "crossings"):
        raise ValueError(f"timing {timing!r}: expected 'least_squares' or 'crossings'")
    step = log_step(recording, lambda_channel)
    raster = float(recording.raster)
    out: list[Transition] = []
    for seg in recording.segments:
        t = seg.time
        if "fuel_cut" not in seg.data or t.size < 4:
            continue
        lam = seg.data[lambda_channel]
        cut = seg.data["fuel_cut"] > 0.5
        speed = seg.data.get("engine_speed", np.full(t.size, np.nan))
        fit = segment_timing(t, lam, raster, step, pre) if timing == "least_squares" else None
        edges = np.diff(cut.astype(np.int8))
        starts = np.flatnonzero(edges == 1) + 1
        stops = np.flatnonzero(edges == -1) + 1
        early = pre if timing == "least_squares" else 0.0
        for a in starts.tolist():
            end = stops[stops > a]
            out.append(_entry(t, lam, cut, speed, a, int(end[0]) if end.size else t.size,
                              window, min_cut, settle, levels, min_span, fit, early))
        for b in stops.tolist():
            begin = starts[starts < b]
            out.append(_exit(t, lam, cut, speed, int(begin[-1]) if begin.size else 0, b,
                             window, min_cut, settle, levels, min_span, fit, early))
    out.sort(key=lambda e: e.time)
    edge = float(recording.metadata.get("fuel_cut_timing_std") or 0.0)
    if edge > 0:  # edges read from the throttle: their timing's spread enters T_d's error
        out = [replace(e, dead_time_std=float(np.hypot(e.dead_time_std, edge)))
               for e in out]
    return out


def segment_timing(t: FloatArray, lam: FloatArray, raster: float, step: float, pre: float
                   ) -> _Fit:
    """How one segment's answers are timed through the logger: its kernel, quantization and
    sample-and-hold.

    Parameters
    ----------
    t, lam : arrays
        The segment's time [s] and λ reading [-] on the recording's raster.
    raster : float
        The recording's raster. [s]
    step : float
        The λ channel's own logging step (:func:`log_step`). [s]
    pre : float
        Samples this long before an edge enter an answer's fit. [s]
    """
    from o2diag.faults.box import lambda_quantum, refresh_mask

    finite = lam[np.isfinite(lam) & (lam > 0)]
    quantum = lambda_quantum(finite)[0]
    if step > COARSE_LOG * raster:  # interpolated from a coarser log: its kernel, on average
        lags, weights = logger_kernel(raster, step, _refresh_frames(lam, raster, step))
        return _Fit(lags, weights, quantum, step / raster, pre, t)
    # the log's own samples: each holds the value of the frame that refreshed it
    held = refresh_mask(np.nan_to_num(lam))
    source = np.maximum.accumulate(np.where(held, np.arange(t.size), 0))
    return _Fit(np.zeros(1), np.ones(1), quantum,
                1.0 / max(float(held.mean()), REFRESH_LEAST_SHARE), pre, t[source])


@dataclass(frozen=True)
class _Fit:
    """What the least-squares timing of one segment's answers needs."""

    lags: FloatArray
    weights: FloatArray
    quantum: float
    samples_per_log: float
    pre: float
    #: per sample of the segment, when the value it shows was taken [s]
    taken: FloatArray

    def __call__(self, t: FloatArray, lam: FloatArray, t_edge: float, stop: float,
                 entry: bool, start: tuple[float, float, float], clamp: float,
                 first: float | None = None) -> tuple[float, float, float, float, float]:
        """Fit the answer at ``t_edge`` on the samples from ``first`` (default ``pre``
        before the edge) to ``stop``."""
        m = (t >= (t_edge - self.pre if first is None else first)) & (t <= stop)
        lam_m = lam[m]
        phi = 1.0 / lam_m
        # the quantum is logged in λ: near the answer's levels it is q·φ² in φ
        q_phi = self.quantum * float(np.median(phi)) ** 2 if self.quantum > 0 else 0.0
        return fit_answer(self.taken[m] - t_edge, phi, entry, start, 1.0 / clamp, self.lags,
                          self.weights, q_phi, self.samples_per_log)


#: Why a fitted answer is none.
_NO_FIT = ("the answer does not fit a first-order lag with dead time (or its fit did not "
           "converge)")


def _entry(t: NDArray[np.float64], lam: NDArray[np.float64], cut: NDArray[np.bool_],
           speed: NDArray[np.float64], i0: int, i1: int, window: float, min_cut: float,
           settle: float, levels: tuple[float, float], min_span: float,
           fit: _Fit | None = None, early: float = 0.0) -> Transition:
    t0 = float(t[i0])
    # the answer may begin up to ``early`` before a flag the logger shows late: the level
    # before it is read before that
    before = (t >= t0 - settle) & (t < t0 - early)
    stop = min(t0 + window, float(t[i1 - 1]) + 1e-9)
    during = (t >= t0 - early) & (t < stop)
    nan = float("nan")

    def fail(reason: str, start: float = nan, end: float = nan) -> Transition:
        return Transition(RICH_TO_LEAN, t0, float(speed[i0]), nan, nan, start, end, reason)

    if t0 - float(t[0]) < settle or np.any(cut[(t >= t0 - settle) & (t < t0)]) \
            or before.sum() < 3:
        return fail("no settled reading before the cut-off")
    if float(t[i1 - 1]) - t0 < min_cut:
        return fail(f"cut-off shorter than {min_cut:g} s")
    seg_lam = lam[during]
    if not np.all(np.isfinite(seg_lam)) or not np.all(np.isfinite(lam[before])):
        return fail("reading missing")
    lam0 = float(np.median(lam[before][-max(3, before.sum() // 4):]))
    clamp = float(np.max(seg_lam))
    phi_s, phi_c = 1.0 / lam0, 1.0 / clamp
    if phi_s - phi_c < min_span:
        return fail("the reading does not rise far enough", lam0, clamp)
    phis = [phi_s - f * (phi_s - phi_c) for f in levels]
    # φ heads for 0 (air): t_x = T_d + τ ln(φ_s / φ_x)
    tx = [crossing(t[during], 1.0 / seg_lam, p, rising=False) for p in phis]
    if not all(np.isfinite(tx)):
        return fail("no answer within the window", lam0, clamp)
    td, tau = _fopdt(tx[0] - t0, tx[1] - t0, *[float(np.log(phi_s / p)) for p in phis])
    if fit is None:
        return Transition(RICH_TO_LEAN, t0, float(speed[i0]), td, tau, lam0, clamp)
    td_f, tau_f, level, sd_td, sd_tau = fit(t, lam, t0, stop, True,
                                            (td, max(tau, LEAST_TAU_START), phi_s), clamp)
    if not (np.isfinite(td_f) and np.isfinite(tau_f)):
        return fail(_NO_FIT, lam0, clamp)
    return Transition(RICH_TO_LEAN, t0, float(speed[i0]), td_f, tau_f, 1.0 / level, clamp,
                      dead_time_std=sd_td, time_constant_std=sd_tau)


def _exit(t: NDArray[np.float64], lam: NDArray[np.float64], cut: NDArray[np.bool_],
          speed: NDArray[np.float64], i0: int, i1: int, window: float, min_cut: float,
          settle: float, levels: tuple[float, float], min_span: float,
          fit: _Fit | None = None, early: float = 0.0) -> Transition:
    t1 = float(t[i1])
    nan = float("nan")

    def fail(reason: str, start: float = nan, end: float = nan) -> Transition:
        return Transition(LEAN_TO_RICH, t1, float(speed[i1]), nan, nan, start, end, reason)

    if t1 - float(t[i0]) < min_cut:
        return fail(f"cut-off shorter than {min_cut:g} s")
    if float(t[-1]) - t1 < settle + 1.0:
        return fail("recording ends before the reading settles")
    inside = (t >= float(t[i0])) & (t < t1)
    plateau = inside & (t >= t1 - 0.5 - early)
    after = (t >= t1 + settle) & (t < t1 + settle + 1.0)
    # the answer may begin up to ``early`` before a flag the logger shows late
    during = (t >= max(float(t[i0]), t1 - early)) & (t < t1 + window)
    if np.any(cut[(t > t1) & (t < t1 + settle + 1.0)]):
        return fail("another cut-off follows within the settling time")
    seg_lam = lam[during]
    if not (np.all(np.isfinite(seg_lam)) and np.all(np.isfinite(lam[plateau]))
            and np.all(np.isfinite(lam[after]))):
        return fail("reading missing")
    # the reading's lean limit: where it stood before the answer (its leanest near the end)
    clamp = float(np.median(lam[plateau])) if early == 0.0 else float(np.max(lam[plateau]))
    lam_end = float(np.median(lam[after]))
    phi_c, phi_e = 1.0 / clamp, 1.0 / lam_end
    if phi_e - phi_c < min_span and phi_c > 1.0 - min_span:  # not lean against λ 1 either
        return fail("the reading was not lean at the exit", clamp, lam_end)
    late = settle
    while phi_e - phi_c < min_span:
        # still at its lean limit after ``settle``: a late or slow answer, looked for in
        # later seconds up to the window (where no cut-off follows)
        late += 0.5
        after = (t >= t1 + late) & (t < t1 + late + 1.0)
        if late + 1.0 > window or float(t[-1]) - t1 < late + 1.0 \
                or np.any(cut[(t > t1) & (t < t1 + late + 1.0)]):
            return fail("no answer within the window", clamp, lam_end)
        lam_end = float(np.median(lam[after]))
        phi_e = 1.0 / lam_end
    phis = [phi_c + f * (phi_e - phi_c) for f in levels]
    # φ heads for φ_e from 0 (air): t_x = T_d + τ ln(φ_e / (φ_e − φ_x))
    tx = [crossing(t[during], 1.0 / seg_lam, p, rising=True) for p in phis]
    if not all(np.isfinite(tx)):
        return fail("no answer within the window", clamp, lam_end)
    td, tau = _fopdt(tx[0] - t1, tx[1] - t1,
                     *[float(np.log(phi_e / (phi_e - p))) for p in phis])
    if fit is None:
        return Transition(LEAN_TO_RICH, t1, float(speed[i1]), td, tau, clamp, lam_end)
    # the answer up to where it has come most of the way (the purge and the controller
    # move the level afterwards)
    t90 = crossing(t[during], 1.0 / seg_lam, phi_c + EXIT_FIT_REACH * (phi_e - phi_c),
                   rising=True)
    stop = min(t1 + late, (t90 if np.isfinite(t90) else t1 + late) + 3.0 * max(tau, EXIT_LEAST_TAU))
    # the fit starts where the reading last stood at its lean limit (an ECU that ramps the
    # fuel back in over cylinders starts the answer before the flag), at most ``pre`` early
    lean = float(np.max(lam[inside]))
    near = np.flatnonzero(inside & (1.0 / lam <= 1.0 / lean
                                    + LEAN_NEAR * (phi_e - 1.0 / lean)))
    first = max(float(t[i0]), min(t1 - fit.pre, float(t[near[-1]]) if near.size else t1))
    td_f, tau_f, level, sd_td, sd_tau = fit(t, lam, t1, stop, False,
                                            (td, max(tau, LEAST_TAU_START), phi_e), lean, first)
    if not (np.isfinite(td_f) and np.isfinite(tau_f)):
        return fail(_NO_FIT, clamp, lam_end)
    return Transition(LEAN_TO_RICH, t1, float(speed[i1]), td_f, tau_f, clamp, 1.0 / level,
                      dead_time_std=sd_td, time_constant_std=sd_tau)
