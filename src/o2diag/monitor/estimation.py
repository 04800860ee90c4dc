"""Fault parameters estimated through the healthy-sensor model (issue 16, item 1).

λ̂ from the model of the healthy sensor is what a healthy sensor would read for the gas the
engine made. Per direction, the extra dead time ΔT and the time-constant factor k are the
values that make the fault-transformed λ̂ (:func:`o2diag.faults.box.faulted_phi`: a delay
or an extra lag on φ = 1/λ, in that direction only) match the measured λ best, in least
squares over the informative samples: where λ̂ moves in that direction (cut-off edges,
tip-ins and tip-outs, set-point steps, the limit cycle) and the moments after.

Each direction fitted alone (:func:`estimate_fault_parameters`) detects: in closed loop a fault
in one direction shifts the other's fit too, but a healthy stretch reads the same either way.
Both directions fitted together (:func:`estimate_fault_parameters_jointly`) tell which
direction is late: the mismatch that one direction's fault leaves is explained by that
direction's parameter, not shared out; they name the pattern.

Pure functions of (λ, λ̂, mask): no model, no file, no threshold. Each estimate carries its
uncertainty (from the curvature of the loss profile, with the residual variance of the best
fit) and the stretches it came from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d

from o2diag.conventions import TAU_NOMINAL
from o2diag.faults.box import faulted_phi, faulted_phi_rows
from o2diag.monitor.config import DEFAULT, DELAY_GRID, FACTOR_GRID, MOVING_QUANTILE
from o2diag.monitor.reference import DIRECTIONS, ModelEstimate
from o2diag.monitor.residuals import ResidualTrace
from o2diag.recording import mask_runs

__all__ = ["DELAY_GRID", "FACTOR_GRID", "MOVING_QUANTILE", "estimate_fault_parameters",
           "estimate_fault_parameters_jointly", "explicable_samples", "fault_span",
           "informative_samples", "stretch_estimates"]

FloatArray = NDArray[np.float64]

#: Rounds of the coordinate search of :func:`estimate_fault_parameters_jointly`.
_JOINT_ROUNDS = 3


def informative_samples(predicted: FloatArray, raster: float, direction: str,
                        min_rate: float = 0.5, after: float = 1.0) -> NDArray[np.bool_]:
    """Where λ̂ moves in ``direction`` faster than ``min_rate`` [1/s], and ``after`` seconds
    beyond (the answer lags the gas).

    Parameters
    ----------
    predicted : array
        λ̂ on a uniform raster. [-]
    raster : float
        [s]
    direction : str
        ``"rich_to_lean"`` (λ rising) or ``"lean_to_rich"`` (λ falling).
    min_rate : float
        Smallest |dλ̂/dt| that counts as a move. [1/s]
    after : float
        Samples this long after a move count too. [s]
    """
    slope = np.gradient(np.nan_to_num(predicted, nan=1.0), raster)
    moving = slope > min_rate if direction == "rich_to_lean" else slope < -min_rate
    width = max(1, round(after / raster))
    out = moving.copy()
    for a, b in mask_runs(moving):
        out[a: min(out.size, b + width)] = True
    return out & np.isfinite(predicted)


def fault_span(tau_nominal: float) -> float:
    """The longest answer the grids can make: the largest extra dead time plus three time
    constants of the slowest extra lag, (max k − 1)·τ_nom. [s]

    Parameters
    ----------
    tau_nominal : float
        τ_nom, the scale of k. [s]
    """
    return float(DELAY_GRID[-1] + 3.0 * (FACTOR_GRID[-1] - 1.0) * tau_nominal)


def explicable_samples(measured: FloatArray, predicted: FloatArray, raster: float,
                       span: float, limit: float) -> NDArray[np.bool_]:
    """Where the reading could be λ̂ through a fault no longer than ``span``.

    A delayed copy of a signal, and a first-order lag of it, stay inside the range the signal
    took over the time before. A reading further than ``limit`` outside the range of λ̂ over
    the ``span`` before it is not λ̂ delayed or lagged. There the model is off (a free run
    that strays on an overrun it did not learn, a mixture the engine did not make), and so
    is the faulted λ̂ for ``span`` after it. Fitting a fault to those samples would read the
    model's error as the sensor's.

    Parameters
    ----------
    measured, predicted : array
        λ and λ̂ on a uniform raster. [-]
    raster : float
        [s]
    span : float
        The longest fault tried (:func:`fault_span`). [s]
    limit : float
        How far outside λ̂'s recent range a reading may lie (noise, the model's own error). [-]

    Returns
    -------
    bool array
        False where the reading is not explicable, and for ``span`` after.

    Examples
    --------
    >>> hat = np.r_[np.ones(20), np.full(20, 0.8), np.ones(40)]
    >>> ok = explicable_samples(np.ones(80), hat, 0.1, 1.0, 0.05)
    >>> int(np.flatnonzero(~ok)[0]), int(np.flatnonzero(~ok)[-1])
    (30, 49)
    """
    lam = np.asarray(measured, dtype=np.float64)
    hat = np.asarray(predicted, dtype=np.float64)
    n = max(1, round(span / raster))
    width = n + 1  # the sample itself and the span before it
    lo = minimum_filter1d(np.where(np.isfinite(hat), hat, np.inf), width,
                          origin=(width - 1) // 2, mode="nearest")
    hi = maximum_filter1d(np.where(np.isfinite(hat), hat, -np.inf), width,
                          origin=(width - 1) // 2, mode="nearest")
    with np.errstate(invalid="ignore"):
        outside = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(lam) & (
            (lam < lo - limit) | (lam > hi + limit))
    if outside.any():  # and the span after, where the faulted λ̂ still carries it
        outside = maximum_filter1d(outside.astype(np.uint8), width,
                                   origin=(width - 1) // 2, mode="constant").astype(bool)
    return ~outside


def _without_trend(diff: FloatArray, width: int) -> FloatArray:
    """``diff`` less its moving mean over ``width`` samples (NaN samples carry no weight): the
    model's slow mixture error, which no sensor dynamics explain."""
    if width < 3:
        return diff
    ok = np.isfinite(diff)
    num = uniform_filter1d(np.where(ok, diff, 0.0), width, mode="nearest")
    den = uniform_filter1d(ok.astype(np.float64), width, mode="nearest")
    return diff - num / np.maximum(den, 1e-12)


def _sse(measured: FloatArray, phi_f: FloatArray, mask: NDArray[np.bool_],
         trend_width: int) -> FloatArray:
    """Sums of squares of λ less the faulted λ̂ (its slow mismatch removed) on ``mask``, one
    per row of ``phi_f`` (one trial fault a row, all rows filtered in one pass)."""
    lam_f = np.where(phi_f > 0, 1.0 / np.where(phi_f > 0, phi_f, 1.0), np.nan)
    d = _without_trend(measured - lam_f, trend_width)[..., mask]
    # contiguous rows: each row summed in the order of one row alone
    sq = np.ascontiguousarray(d * d)
    return np.asarray(np.where(np.isnan(sq), 0.0, sq).sum(axis=-1), dtype=np.float64)


def _profile(measured: FloatArray, phi_hat: FloatArray, time: FloatArray, raster: float,
             pattern: str, grid: FloatArray, mask: NDArray[np.bool_],
             tau_nominal: float, trend_width: int = 0) -> FloatArray:
    return _sse(measured, faulted_phi_rows(phi_hat, time, raster, pattern, grid, tau_nominal),
                mask, trend_width)


def _coordinate_search(measured: FloatArray, phi_hat: FloatArray, time: FloatArray,
                       raster: float, form: str, grid: FloatArray, mask: NDArray[np.bool_],
                       tau_nominal: float, trend_width: int) -> list[FloatArray]:
    """Each direction's loss profile of ``form`` at the two directions' best joint values:
    from the best symmetric value, each direction's grid searched with the other's held, in
    turn, until neither moves (the minimum of each profile is that direction's value).

    The faulted λ̂ carries the rich-to-lean fault first, then the lean-to-rich one; each
    sweep of the grid is one batch of rows."""
    first, second = (f"{d}_{form}" for d in DIRECTIONS)
    # rich-to-lean at every grid value: the symmetric sweep's and each rich-to-lean sweep's
    # first stage
    firsts = faulted_phi_rows(phi_hat, time, raster, first, grid, tau_nominal)

    def then(rows: FloatArray, values: FloatArray) -> FloatArray:
        return _sse(measured, faulted_phi_rows(rows, time, raster, second, values,
                                               tau_nominal), mask, trend_width)

    symmetric = then(firsts, grid)
    x = [float(grid[int(np.argmin(symmetric))])] * 2
    profiles = [symmetric, symmetric]
    for _ in range(_JOINT_ROUNDS):
        before = list(x)
        for j in (1, 0):
            if j == 1:  # lean-to-rich swept behind the held rich-to-lean value
                held = faulted_phi(phi_hat, time, raster, first, x[0], tau_nominal)
                sse = _sse(measured, faulted_phi_rows(held, time, raster, second, grid,
                                                   tau_nominal), mask, trend_width)
            else:
                sse = then(firsts, np.full(grid.size, x[1]))
            x[j] = float(grid[int(np.argmin(sse))])
            profiles[j] = sse
        if x == before:
            break
    return profiles


def _best(grid: FloatArray, sse: FloatArray, n: int) -> tuple[float, float]:
    """The minimum of a loss profile and its standard error (curvature × residual var)."""
    i = int(np.argmin(sse))
    value = float(grid[i])
    if n < 3 or not 0 < i < grid.size - 1:
        return value, float("nan")
    h1, h2 = grid[i] - grid[i - 1], grid[i + 1] - grid[i]
    curv = 2 * ((sse[i + 1] - sse[i]) / h2 - (sse[i] - sse[i - 1]) / h1) / (h1 + h2)
    s2 = sse[i] / max(n - 1, 1)
    return value, float(np.sqrt(2 * s2 / curv)) if curv > 0 else float("nan")


def estimate_fault_parameters(measured: FloatArray, predicted: FloatArray, raster: float,
                              mask: NDArray[np.bool_] | None = None,
                              tau_nominal: float = TAU_NOMINAL, min_rate: float | None = None,
                              detrend: float | None = None,
                              mismatch_limit: float | None = None
                              ) -> dict[str, dict[str, Any]]:
    """ΔT and k per direction that map λ̂ onto the measured λ.

    Parameters
    ----------
    measured : array
        The sensor's λ on a uniform raster (one stretch). [-]
    predicted : array
        The healthy-sensor model's λ̂ on the same samples. [-]
    raster : float
        [s]
    mask : bool array, optional
        Samples that may be used (valid, off the clamp, inside the training ranges); default
        every finite one. Each direction then keeps those of :func:`informative_samples`.
    tau_nominal : float
        τ_nom, the scale of k. [s]
    min_rate : float, optional
        Smallest |dλ̂/dt| that makes a move (:func:`informative_samples`); default from the
        data: the :data:`MOVING_QUANTILE` quantile of |dλ̂/dt| on the usable samples, so a
        car whose λ swings little (no fuel cut-off, a tight controller) still has moves. [1/s]
    detrend : float, optional
        Remove the moving mean of λ − λ̂ over this many seconds before the least squares:
        the model's slow mixture error, which no delay or lag explains. None: keep it. [s]
    mismatch_limit : float, optional
        Leave out the samples where the reading lies further than this outside the range λ̂
        took over the longest fault tried, and that span after them
        (:func:`explicable_samples`): the model is off there, and a fault fitted to them reads
        the model's error as the sensor's. None: use every sample. [-]

    Returns
    -------
    dict
        Per direction (``rich_to_lean``, ``lean_to_rich``): ``extra_delay_s`` and
        ``tau_factor`` with their ``…_uncertainty``, the mean squared error of the healthy
        reading (``loss_healthy``: ΔT = 0, k = 1) and of the best delay and slow forms
        (``loss_delay``, ``loss_slow``; the smaller names the form), the samples ``n`` and
        the ``stretches`` [(start, stop) in s from the first sample] they came from, the
        usable samples ``unexplained`` by any fault of λ̂ and left out (``mismatch_limit``);
        NaN where the direction has fewer than 3 informative samples.
    """
    prep = _Prepared.of(measured, predicted, raster, mask, min_rate, detrend, tau_nominal,
                        mismatch_limit)
    out: dict[str, dict[str, Any]] = {}
    for direction in DIRECTIONS:
        use = prep.use[direction]
        n = int(use.sum())
        if n < 3:
            out[direction] = prep.missing(direction)
            continue
        sse_delay = _profile(prep.lam, prep.phi_hat, prep.time, raster, f"{direction}_delay",
                             DELAY_GRID, use, tau_nominal, prep.width)
        sse_slow = _profile(prep.lam, prep.phi_hat, prep.time, raster, f"{direction}_slow",
                            FACTOR_GRID, use, tau_nominal, prep.width)
        out[direction] = prep.result(direction, sse_delay, sse_slow, n)
    return out


@dataclass(frozen=True)
class _Prepared:
    """One stretch ready for the least squares: λ, φ̂, the samples per direction."""

    lam: FloatArray
    phi_hat: FloatArray
    time: FloatArray
    use: dict[str, NDArray[np.bool_]]
    width: int
    unexplained: int  # usable samples left out: no fault of λ̂ explains them

    @classmethod
    def of(cls, measured: FloatArray, predicted: FloatArray, raster: float,
           mask: NDArray[np.bool_] | None, min_rate: float | None,
           detrend: float | None, tau_nominal: float,
           mismatch_limit: float | None) -> _Prepared:
        lam = np.asarray(measured, dtype=np.float64)
        hat = np.asarray(predicted, dtype=np.float64)
        usable = np.isfinite(hat) & (hat > 0)
        if mask is not None:
            usable &= np.asarray(mask, dtype=bool)
        unexplained = 0
        if mismatch_limit is not None and np.isfinite(mismatch_limit):
            # NaN: out of the fit, and out of the slow mismatch that the fit removes
            fits = explicable_samples(lam, hat, raster, fault_span(tau_nominal),
                                      mismatch_limit)
            unexplained = int((usable & np.isfinite(lam) & ~fits).sum())
            lam = np.where(fits, lam, np.nan)
        time: FloatArray = raster * np.arange(lam.size, dtype=np.float64)
        valid = usable & np.isfinite(lam)
        phi_hat = np.where(hat > 0, 1.0 / np.where(hat > 0, hat, 1.0), np.nan)
        if min_rate is None:
            slope = np.abs(np.gradient(np.nan_to_num(hat, nan=1.0), raster))[valid]
            min_rate = float(np.quantile(slope, MOVING_QUANTILE)) if slope.size else 0.5
        use = {d: valid & informative_samples(hat, raster, d, min_rate) for d in DIRECTIONS}
        width = 0 if detrend is None else round(detrend / raster)
        return cls(lam, phi_hat, time, use, width, unexplained)

    def stretches(self, direction: str) -> list[tuple[float, float]]:
        return [(float(self.time[a]), float(self.time[b - 1]))
                for a, b in mask_runs(self.use[direction])]

    def missing(self, direction: str) -> dict[str, Any]:
        nan = float("nan")
        return {"extra_delay_s": nan, "extra_delay_s_uncertainty": nan, "tau_factor": nan,
                "tau_factor_uncertainty": nan, "n": int(self.use[direction].sum()),
                "loss_healthy": nan, "loss_delay": nan, "loss_slow": nan,
                "stretches": self.stretches(direction), "unexplained": self.unexplained}

    def result(self, direction: str, sse_delay: FloatArray, sse_slow: FloatArray, n: int
               ) -> dict[str, Any]:
        """The estimates of one direction from its loss profiles over ``n`` samples."""
        delay, delay_sd = _best(DELAY_GRID, sse_delay, n)
        k, k_sd = _best(FACTOR_GRID, sse_slow, n)
        return {"extra_delay_s": delay, "extra_delay_s_uncertainty": delay_sd,
                "tau_factor": k, "tau_factor_uncertainty": k_sd,
                "n": int(self.use[direction].sum()),
                "loss_healthy": float(sse_delay[0]) / n, "loss_delay": float(sse_delay.min()) / n,
                "loss_slow": float(sse_slow.min()) / n, "stretches": self.stretches(direction),
                "unexplained": self.unexplained}


def estimate_fault_parameters_jointly(measured: FloatArray, predicted: FloatArray,
                                      raster: float, mask: NDArray[np.bool_] | None = None,
                                      tau_nominal: float = TAU_NOMINAL,
                                      min_rate: float | None = None,
                                      detrend: float | None = None,
                                      mismatch_limit: float | None = None
                                      ) -> dict[str, dict[str, Any]]:
    """ΔT and k of both directions fitted together: which direction is late or slow.

    Fitted alone, each direction's ΔT̂ also takes up what a fault in the other direction
    leaves on the samples after its moves (in closed loop a one-direction delay raises both
    directions' :func:`estimate_fault_parameters`). Here the faulted λ̂ carries a fault of
    each direction at once (one form at a time: delays, or lags), on the informative samples
    of both; from the best symmetric value, each direction's value is searched on its grid
    with the other's held, in turn, until neither moves (at most three rounds).

    Parameters
    ----------
    measured : array
        The sensor's λ on a uniform raster (one stretch). [-]
    predicted : array
        The healthy-sensor model's λ̂ on the same samples. [-]
    raster : float
        [s]
    mask : bool array, optional
        Samples that may be used (:func:`estimate_fault_parameters`).
    tau_nominal : float
        τ_nom, the scale of k. [s]
    min_rate : float, optional
        Smallest |dλ̂/dt| that makes a move (:func:`estimate_fault_parameters`). [1/s]
    detrend : float, optional
        The moving mean of λ − λ̂ removed (:func:`estimate_fault_parameters`). [s]
    mismatch_limit : float, optional
        Samples the model cannot explain left out (:func:`estimate_fault_parameters`). [-]

    Returns
    -------
    dict
        As :func:`estimate_fault_parameters`; each direction's uncertainty is from its own
        loss profile with the other direction held at its estimate, its ``loss_healthy``
        that of its healthy value with the other at its estimate, ``loss_delay`` and
        ``loss_slow`` the joint fit's (the same for both directions), each per sample of
        both directions. NaN for both where a direction has fewer than 3 informative samples.
    """
    prep = _Prepared.of(measured, predicted, raster, mask, min_rate, detrend, tau_nominal,
                        mismatch_limit)
    if min(int(u.sum()) for u in prep.use.values()) < 3:
        return {d: prep.missing(d) for d in DIRECTIONS}
    both = prep.use[DIRECTIONS[0]] | prep.use[DIRECTIONS[1]]
    n = int(both.sum())
    delays = _coordinate_search(prep.lam, prep.phi_hat, prep.time, raster, "delay",
                                DELAY_GRID, both, tau_nominal, prep.width)
    lags = _coordinate_search(prep.lam, prep.phi_hat, prep.time, raster, "slow",
                              FACTOR_GRID, both, tau_nominal, prep.width)
    return {d: prep.result(d, delays[j], lags[j], n) for j, d in enumerate(DIRECTIONS)}


def stretch_estimates(trace: ResidualTrace, raster: float,
                      stretch: float = DEFAULT.model_stretch,
                      min_samples: int = DEFAULT.model_min_samples,
                      tau_nominal: float = DEFAULT.tau_nominal,
                      detrend: float | None = DEFAULT.model_detrend,
                      engine_speed: FloatArray | None = None,
                      enabled: NDArray[np.bool_] | None = None,
                      mismatch_limit: float | None = None,
                      jointly: bool = False) -> list[ModelEstimate]:
    """Fault-parameter estimates of a trip, stretch by stretch: each segment of the residual
    trace is cut into stretches of ``stretch`` seconds (a last one shorter than half that
    joins the one before), and each stretch gives one estimate per direction from its samples
    with a residual (off the clamp, inside the training ranges).

    Parameters
    ----------
    trace : ResidualTrace
        λ and λ̂ of the trip on the model raster.
    raster : float
        The model raster T_s. [s]
    stretch : float
        Length of a stretch. [s]
    min_samples : int
        Fewest informative samples for an estimate in a direction. [-]
    tau_nominal : float
        τ_nom, the scale of k. [s]
    detrend : float, optional
        As :func:`estimate_fault_parameters`. [s]
    engine_speed : array, optional
        Engine speed on the trace's samples: each stretch records its median (the healthy
        reference follows it). [rpm]
    enabled : bool array, optional
        The enable conditions on the trace's samples (warm engine, sensor ready): other
        samples take no part.
    mismatch_limit : float, optional
        Samples the model cannot explain left out (:func:`estimate_fault_parameters`). [-]
    jointly : bool
        Fit both directions together (:func:`estimate_fault_parameters_jointly`) instead of
        each alone.
    """
    estimate = estimate_fault_parameters_jointly if jointly else estimate_fault_parameters
    out: list[ModelEstimate] = []
    size = max(10, round(stretch / raster))
    index = 0
    for seg in np.unique(trace.segment):
        where = np.flatnonzero(trace.segment == seg)
        if where.size < size // 2:
            continue
        cuts = list(range(0, where.size, size))
        if len(cuts) > 1 and where.size - cuts[-1] < size // 2:
            cuts.pop()
        for j, a in enumerate(cuts):
            b = cuts[j + 1] if j + 1 < len(cuts) else where.size
            part = where[a:b]
            mask = np.isfinite(trace.residual[part])
            if enabled is not None:
                mask &= enabled[part]
            if mask.sum() < min_samples:
                continue
            est = estimate(trace.measured[part], trace.predicted[part], raster, mask,
                           tau_nominal, detrend=detrend, mismatch_limit=mismatch_limit)
            start, stop = float(trace.time[part[0]]), float(trace.time[part[-1]])
            speed = float("nan")
            if engine_speed is not None and np.isfinite(engine_speed[part]).any():
                speed = float(np.nanmedian(engine_speed[part]))
            for direction, e in est.items():
                if e["n"] < min_samples or not np.isfinite(e["extra_delay_s"]):
                    continue
                out.append(ModelEstimate(index, direction, start, stop, e["extra_delay_s"],
                                         e["tau_factor"], e["extra_delay_s_uncertainty"],
                                         e["tau_factor_uncertainty"], int(e["n"]),
                                         e["loss_healthy"], e["loss_delay"], e["loss_slow"],
                                         speed, int(e["unexplained"])))
            index += 1
    return out
