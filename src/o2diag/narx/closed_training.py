"""Closed-loop (parallel) training: Levenberg–Marquardt on the simulation error, with the
dynamic derivatives of the simulated output through the recursion (real-time recurrent
learning), as MATLAB users retrain a network after ``closeloop``. Segments are simulated from
their measured initial windows; the validation blocks' simulation error stops training after
``max_fail`` rising epochs (the best weights are kept)."""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from o2diag.ident._data import tapped_delays
from o2diag.narx.trainers import TrainingHistory, gram, lm_step

__all__ = ["train_closed_loop"]

FloatArray = NDArray[np.float64]


def _simulate_all(model: object, theta: FloatArray, segs: list[tuple[FloatArray, FloatArray]],
                  k: int) -> list[FloatArray]:
    old = model.theta_  # type: ignore[attr-defined]
    model.theta_ = theta  # type: ignore[attr-defined]
    try:
        return [model._simulate_scaled(u, y[:k]) for u, y in segs]  # type: ignore[attr-defined]
    finally:
        model.theta_ = old  # type: ignore[attr-defined]


def _error(sims: list[FloatArray], segs: list[tuple[FloatArray, FloatArray]], k: int) -> float:
    num = sum(float(np.sum((s[k:] - y[k:]) ** 2)) for s, (_, y) in zip(sims, segs, strict=True))
    den = sum(y.size - k for _, y in segs)
    value = num / max(den, 1)
    return value if np.isfinite(value) else float("inf")


def train_closed_loop(model: object, train: list[tuple[FloatArray, FloatArray]],
                      validation: list[tuple[FloatArray, FloatArray]], epochs: int = 50,
                      max_fail: int = 6) -> tuple[FloatArray, TrainingHistory]:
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
    sims = _simulate_all(model, theta, train, k)
    perf = _error(sims, train, k)
    best, best_val, fails = theta.copy(), _error(_simulate_all(model, theta, validation, k),
                                                 validation, k), 0
    for epoch in range(1, epochs + 1):
        blocks, errors = [], []
        for (u, y), s in zip(train, sims, strict=True):
            phi, _ = tapped_delays(u, s, list(out_lags), in_lags)
            if phi.shape[0] == 0:
                continue
            _, direct, dx = net.jacobians(theta, phi)
            feedback = np.ascontiguousarray(dx[:, : out_lags.size])
            blocks.append(recurrent_jacobian(np.ascontiguousarray(direct), feedback, out_lags,
                                             k))
            errors.append(y[k:] - s[k:])
        jac, e = np.vstack(blocks), np.concatenate(errors)
        jj, je = gram(np.asfortranarray(jac)), jac.T @ e
        hist.gradient.append(float(np.linalg.norm(2 * je / e.size)))
        def evaluate(trial: FloatArray) -> tuple[float, list[FloatArray]]:
            trial_sims = _simulate_all(model, trial, train, k)
            return _error(trial_sims, train, k), trial_sims

        theta, perf, mu, accepted = lm_step(jj, je, theta, perf, mu, evaluate)
        if accepted is not None:
            sims = accepted
        hist.train.append(perf)
        hist.time.append(time.perf_counter() - start)
        hist.mu_or_lr.append(mu)
        if mu > mu_max:
            hist.stop = "μ reached its maximum"
            break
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
