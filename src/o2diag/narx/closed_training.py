"""Closed-loop (parallel) training: Levenberg–Marquardt on the simulation error, with the
dynamic derivatives of the simulated output through the recursion (real-time recurrent
learning), as MATLAB users retrain a network after ``closeloop``.

Training cannot blow up:

- **truncated horizons** (multiple shooting): the training segments are cut into windows of
  ``horizon`` steps, each simulated from the *measured* samples before it, so an unstable
  trial cannot run away for a whole segment and the recurrent derivatives stay bounded; the
  horizon doubles every ``grow_every`` epochs until it spans the segments;
- **guards**: a trial whose simulation overflows or is NaN is a failed step (μ rises,
  :func:`~o2diag.narx.trainers.lm_step`); a Jacobian that is not finite halves the horizon;
- the **validation blocks** are always simulated freely over their whole length: their error
  picks the weights kept (``max_fail`` rising epochs stop training).

:func:`closed_loop_stability` then reports the local feedback gain along the simulated
trajectory: the spectral radius of the linearized recursion (the companion matrix of
d f / d ŷ(t − l)) at every step of the training data.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from o2diag.ident._data import tapped_delays
from o2diag.narx.trainers import TrainingHistory, gram, lm_step

__all__ = ["LOCALLY_UNSTABLE_SHARE", "closed_loop_stability", "locally_unstable",
           "shooting_windows", "squared_error", "train_closed_loop"]

FloatArray = NDArray[np.float64]

#: A closed loop whose linearized recursion has a spectral radius above 1 on more than this
#: share of its simulated training steps is locally unstable: its free run can run away
#: where the trips go (``train`` warns; a restart so marked is kept only where all are) [-]
LOCALLY_UNSTABLE_SHARE = 0.01


def locally_unstable(stability: dict[str, float]) -> bool:
    """Whether a :func:`closed_loop_stability` report marks the closed loop locally unstable:
    a spectral radius above 1 on more than :data:`LOCALLY_UNSTABLE_SHARE` of the steps (or no
    finite share at all).

    Parameters
    ----------
    stability : dict
        A report with ``share_above_1`` (share of steps with ρ > 1) [-].

    Examples
    --------
    >>> locally_unstable({"share_above_1": 0.005}), locally_unstable({"share_above_1": 0.03})
    (False, True)
    """
    return not stability["share_above_1"] <= LOCALLY_UNSTABLE_SHARE


def _simulate_all(model: object, theta: FloatArray, segs: list[tuple[FloatArray, FloatArray]],
                  k: int) -> list[FloatArray]:
    old = model.theta_  # type: ignore[attr-defined]
    model.theta_ = theta  # type: ignore[attr-defined]
    try:
        return [model._simulate_scaled(u, y[:k]) for u, y in segs]  # type: ignore[attr-defined]
    finally:
        model.theta_ = old  # type: ignore[attr-defined]


def squared_error(simulated: FloatArray, target: FloatArray) -> float:
    """Σ (simulated − target)², ``inf`` (and no overflow warning) where a simulation ran away
    to values whose squares overflow or to NaN.

    Parameters
    ----------
    simulated, target : arrays
        A free-run simulation and what it simulates.

    Examples
    --------
    >>> squared_error(np.array([1.0, 2.0]), np.array([1.0, 0.0]))
    4.0
    >>> squared_error(np.array([1e200, 0.0]), np.zeros(2))
    inf
    """
    d = simulated - target
    if not np.all(np.isfinite(d)):
        return float("inf")
    with np.errstate(over="ignore"):
        value = float(np.sum(d ** 2))
    return value if np.isfinite(value) else float("inf")


def _error(sims: list[FloatArray], segs: list[tuple[FloatArray, FloatArray]], k: int) -> float:
    num = sum(squared_error(s[k:], y[k:]) for s, (_, y) in zip(sims, segs, strict=True))
    den = sum(y.size - k for _, y in segs)
    value = num / max(den, 1)
    return value if np.isfinite(value) else float("inf")


def shooting_windows(segs: list[tuple[FloatArray, FloatArray]], k: int, horizon: int
                     ) -> list[tuple[FloatArray, FloatArray]]:
    """Cut segments into windows of ``horizon`` simulated steps, each with the ``k`` measured
    samples before it as its initial window (the last window takes what is left).

    Parameters
    ----------
    segs : list of (u, y)
        Segments (inputs (n, m), output (n,)).
    k : int
        Largest lag (initial window). [samples]
    horizon : int
        Steps simulated per window. [samples]
    """
    out = []
    for u, y in segs:
        n = y.size
        if horizon <= 0 or n - k <= horizon:
            out.append((u, y))
            continue
        for start in range(k, n - k // 2, horizon):
            stop = min(n, start + horizon)
            if stop - start >= 2:
                out.append((u[start - k: stop], y[start - k: stop]))
    return out


def _feedback(model: object, phi: FloatArray, dx: FloatArray, n_lags: int) -> FloatArray:
    """d f / d ŷ(t − l) at each step: zero where the fed-back tap was beyond the network's
    bounds (``NARX.regressor_bounds``), where the network does not see it move."""
    lo, hi = model.regressor_bounds()  # type: ignore[attr-defined]
    taps = phi[:, :n_lags]
    return np.asarray(dx[:, :n_lags] * ((taps >= lo) & (taps <= hi)), dtype=np.float64)


def _companion_radius(gains: FloatArray, lags: NDArray[np.int64]) -> FloatArray:
    """Spectral radius, per row, of the companion matrix whose first row holds the feedback
    gains at ``lags`` (1-based); 0 without feedback (a nonlinear FIR cannot run away)."""
    if lags.size == 0:
        return np.zeros(gains.shape[0])
    n, m = gains.shape[0], int(lags.max())
    comp = np.zeros((n, m, m))
    comp[:, 0, lags - 1] = gains
    if m > 1:
        comp[:, np.arange(1, m), np.arange(m - 1)] = 1.0
    with np.errstate(over="ignore", invalid="ignore"):
        eig = np.linalg.eigvals(comp)
    return np.asarray(np.abs(eig).max(axis=1), dtype=np.float64)


def closed_loop_stability(model: object, segs: list[tuple[FloatArray, FloatArray]]
                          ) -> dict[str, float]:
    """How close the closed loop runs to instability along its own simulated trajectory.

    At each simulated step, the linearized recursion ŷ(t) ≈ Σ_l g_l(t) ŷ(t − l) has the
    companion matrix of the feedback gains g_l = d f / d ŷ(t − l); its spectral radius ρ(t)
    above 1 means disturbances grow there. Reported over every step of the segments.

    Parameters
    ----------
    model : NARX
        A fitted model.
    segs : list of (u, y) scaled segments
        Where to simulate (the training data).

    Returns
    -------
    dict
        ``median``, ``p99`` and ``max`` of ρ, and ``share_above_1`` (share of steps with
        ρ > 1); NaN where nothing could be simulated.
    """
    net = model.network_  # type: ignore[attr-defined]
    theta = model.theta_  # type: ignore[attr-defined]
    out_lags = np.asarray(model.output_lags_, dtype=np.int64)  # type: ignore[attr-defined]
    in_lags = model.input_lags_  # type: ignore[attr-defined]
    k = model.max_lag_  # type: ignore[attr-defined]
    radii = []
    with np.errstate(over="ignore", invalid="ignore"):
        for s, (u, _) in zip(_simulate_all(model, theta, segs, k), segs, strict=True):
            if not np.all(np.isfinite(s)):
                radii.append(np.array([np.inf]))
                continue
            phi, _ = tapped_delays(u, s, list(out_lags), in_lags)
            if phi.shape[0] == 0:
                continue
            _, _, dx = net.jacobians(theta, model._bounded(phi))  # type: ignore[attr-defined]
            radii.append(_companion_radius(_feedback(model, phi, dx, out_lags.size),
                                           out_lags))
    if not radii:
        nan = float("nan")
        return {"median": nan, "p99": nan, "max": nan, "share_above_1": nan}
    rho = np.concatenate(radii)
    finite = rho[np.isfinite(rho)]
    return {"median": float(np.median(finite)) if finite.size else float("inf"),
            "p99": float(np.percentile(finite, 99)) if finite.size else float("inf"),
            "max": float(rho.max()), "share_above_1": float(np.mean(rho > 1.0))}


def train_closed_loop(model: object, train: list[tuple[FloatArray, FloatArray]],
                      validation: list[tuple[FloatArray, FloatArray]], epochs: int = 50,
                      max_fail: int = 6, horizon: int | None = None, grow_every: int = 5
                      ) -> tuple[FloatArray, TrainingHistory]:
    """Fine-tune a fitted NARX on its closed-loop simulation error (scaled data).

    Parameters
    ----------
    model : NARX
        Fitted open loop (its weights are the start).
    train, validation : lists of (u, y) scaled segments
        Training and validation blocks.
    epochs : int
        Largest number of closed-loop epochs.
    max_fail : int
        Validation failures before stopping (0: none).
    horizon : int, optional
        First simulation horizon of the training windows [samples]; default 10 × the
        largest lag (at least 20).
    grow_every : int
        Epochs between doublings of the horizon.
    """
    from o2diag.narx.closed_loop import recurrent_jacobian

    net = model.network_  # type: ignore[attr-defined]
    out_lags = np.asarray(model.output_lags_, dtype=np.int64)  # type: ignore[attr-defined]
    in_lags = model.input_lags_  # type: ignore[attr-defined]
    k = model.max_lag_  # type: ignore[attr-defined]
    theta = model.theta_.copy()  # type: ignore[attr-defined]
    hist = TrainingHistory()
    start = time.perf_counter()
    mu, mu_max = 1e-3, 1e10
    longest = max((y.size - k for _, y in train), default=0)
    h = max(20, 10 * k) if horizon is None else max(2, int(horizon))
    windows = shooting_windows(train, k, h)
    with np.errstate(over="ignore", invalid="ignore"):
        sims = _simulate_all(model, theta, windows, k)
        perf = _error(sims, windows, k)
        best_val = _error(_simulate_all(model, theta, validation, k), validation, k)
    best, fails = theta.copy(), 0
    for epoch in range(1, epochs + 1):
        if epoch > 1 and (epoch - 1) % grow_every == 0 and h < longest:
            h = min(2 * h, longest)  # the horizon grows towards the whole segments
            windows = shooting_windows(train, k, h)
            with np.errstate(over="ignore", invalid="ignore"):
                sims = _simulate_all(model, theta, windows, k)
                perf = _error(sims, windows, k)
        blocks, errors = [], []
        with np.errstate(over="ignore", invalid="ignore"):
            for (u, y), s in zip(windows, sims, strict=True):
                phi, _ = tapped_delays(u, s, list(out_lags), in_lags)
                if phi.shape[0] == 0:
                    continue
                _, direct, dx = net.jacobians(theta, model._bounded(phi))  # type: ignore[attr-defined]
                feedback = np.ascontiguousarray(_feedback(model, phi, dx, out_lags.size))
                blocks.append(recurrent_jacobian(np.ascontiguousarray(direct), feedback,
                                                 out_lags, k))
                errors.append(y[k:] - s[k:])
            jac, e = np.vstack(blocks), np.concatenate(errors)
            jj, je = gram(np.asfortranarray(jac)), jac.T @ e
        if not (np.all(np.isfinite(jj)) and np.all(np.isfinite(je))):
            if h <= max(2, k):
                hist.stop = "the closed loop diverges even over the shortest horizon"
                break
            h = max(2, h // 2)  # derivatives grew without bound: a shorter horizon
            windows = shooting_windows(train, k, h)
            with np.errstate(over="ignore", invalid="ignore"):
                sims = _simulate_all(model, theta, windows, k)
                perf = _error(sims, windows, k)
            continue
        hist.gradient.append(float(np.linalg.norm(2 * je / e.size)))

        def evaluate(trial: FloatArray, windows: list[tuple[FloatArray, FloatArray]] = windows
                     ) -> tuple[float, list[FloatArray]]:
            trial_sims = _simulate_all(model, trial, windows, k)
            return _error(trial_sims, windows, k), trial_sims

        theta, perf, mu, accepted = lm_step(jj, je, theta, perf, mu, evaluate)
        if accepted is not None:
            sims = accepted
        hist.train.append(perf)
        hist.time.append(time.perf_counter() - start)
        hist.mu_or_lr.append(mu)
        if mu > mu_max:
            hist.stop = "μ reached its maximum"
            break
        with np.errstate(over="ignore", invalid="ignore"):
            val = (_error(_simulate_all(model, theta, validation, k), validation, k)
                   if validation else float("nan"))
        hist.validation.append(val)
        if not validation or max_fail <= 0:
            best, hist.best_epoch = theta.copy(), epoch
        elif val < best_val:
            best, best_val, fails, hist.best_epoch = theta.copy(), val, 0, epoch
        else:
            fails += 1
            if fails >= max_fail:
                hist.stop = f"validation stop ({max_fail} failures)"
                break
    else:
        hist.stop = "epoch limit"
    return best, hist
