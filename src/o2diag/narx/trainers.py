"""Training algorithms with MATLAB's semantics and defaults (DESIGN.md §2.5).

- ``lm`` (trainlm): Levenberg–Marquardt on the exact Jacobian, μ = 0.001, μ_dec = 0.1,
  μ_inc = 10, μ_max = 1e10, validation stop after ``max_fail`` = 6 rising epochs (the best
  validation weights are kept), min_grad = 1e-7.
- ``br`` (trainbr): LM on F = β·E_D + α·E_W with MacKay's evidence updates of α, β and the
  effective number of parameters γ each epoch; μ = 0.005; no validation stop (max_fail = 0).
- ``scg`` (trainscg): Møller's scaled conjugate gradient, σ = 5e-5, λ = 5e-7, min_grad = 1e-6.
- ``gdx`` (traingdx): gradient descent with momentum 0.9 and an adaptive learning rate
  (lr 0.01, ×1.05 on success, ×0.7 and the step undone when the error grows by more than
  4 %), min_grad = 1e-5.

Performance is the mean squared error on the scaled output (MATLAB's ``mse``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ParameterError
from o2diag.narx.network import LayerState, Network, blas_threads

__all__ = ["TRAINERS", "TrainingHistory", "train"]

FloatArray = NDArray[np.float64]
TRAINERS = ("lm", "br", "scg", "gdx")
Model = Callable[[FloatArray, FloatArray], FloatArray]


@dataclass
class TrainingHistory:
    """Per-epoch record of a training run.

    Attributes
    ----------
    train, validation : performance (MSE, scaled) per epoch
    mu_or_lr : μ (lm, br), λ (scg) or the learning rate (gdx) per epoch
    gradient : gradient norm per epoch
    time : seconds from the start of training to the end of each epoch (MATLAB's tr.time)
    stop : why training stopped
    best_epoch : the epoch whose weights were kept
    gamma : effective number of parameters (br)
    """

    train: list[float] = field(default_factory=list)
    validation: list[float] = field(default_factory=list)
    mu_or_lr: list[float] = field(default_factory=list)
    gradient: list[float] = field(default_factory=list)
    time: list[float] = field(default_factory=list)
    stop: str = ""
    best_epoch: int = 0
    gamma: float = float("nan")


def gram(jac: FloatArray) -> FloatArray:
    """JᵀJ (NumPy's threaded BLAS product; measured faster here than SciPy's syrk)."""
    out: FloatArray = jac.T @ jac
    return out


def lm_step(jj: FloatArray, je: FloatArray, theta: FloatArray, perf: float, mu: float,
            evaluate: Callable[[FloatArray], tuple[float, Any]], mu_dec: float = 0.1,
            mu_inc: float = 10.0, mu_max: float = 1e10
            ) -> tuple[FloatArray, float, float, Any]:
    """One Levenberg–Marquardt step with MATLAB's μ schedule: solve (JᵀJ + μI)Δ = Jᵀe, accept
    θ + Δ and lower μ if ``evaluate`` reports a smaller performance, else raise μ and retry.

    Returns (θ, performance, μ, what ``evaluate`` returned for the accepted θ, or None); μ
    above ``mu_max`` means no step was found. A trial whose performance overflows or is NaN
    is rejected like a worse one (μ rises); no warning reaches the user.
    """
    eye = np.eye(theta.size)
    while mu <= mu_max:
        damped = jj + mu * eye
        try:
            # JᵀJ + μI is symmetric positive definite: Cholesky tells, then the solve. NumPy's
            # LAPACK on purpose: SciPy's OpenBLAS is a second thread pool, which competes for
            # the cores with NumPy's, still spinning after JᵀJ (10 × slower solves, measured).
            np.linalg.cholesky(damped)
            trial = theta + np.linalg.solve(damped, je)
        except np.linalg.LinAlgError:
            mu *= mu_inc
            continue
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            trial_perf, extra = evaluate(trial)  # a step that overflows is a failed step
        if np.isfinite(trial_perf) and trial_perf < perf:
            return trial, trial_perf, mu * mu_dec, extra
        mu *= mu_inc
    return theta, perf, mu, None


def _mse(e: FloatArray) -> float:
    return float(e @ e / max(e.size, 1))


def train(trainer: str, theta: FloatArray, model: Network, x: FloatArray,
          t: FloatArray, xv: FloatArray | None, tv: FloatArray | None, epochs: int = 1000,
          max_fail: int = 6, learning_rate: float = 0.01) -> tuple[FloatArray,
                                                                    TrainingHistory]:
    """Train θ of a model y = f(θ, x) on targets ``t``.

    Parameters
    ----------
    trainer : str
        One of :data:`TRAINERS`.
    theta : array
        Initial weights.
    model : Network
        Its outputs (``forward``), Jacobian (``jacobian``, into a buffer kept for the whole
        run) and back-propagated gradient (``gradient``, for ``scg`` and ``gdx``).
    x, t : arrays
        Training regressors and targets.
    xv, tv : arrays or None
        Validation data for early stopping (ignored by ``br``).
    epochs : int
        Largest number of epochs.
    max_fail : int
        Validation failures before stopping (0: no validation stop).
    learning_rate : float
        ``gdx`` only: the initial learning rate.
    """
    if trainer not in TRAINERS:
        raise ParameterError(f"trainer {trainer!r} must be one of {', '.join(TRAINERS)}")
    # column-major once: every epoch's Jacobian reads the regressors column by column
    x = np.asfortranarray(x)
    if trainer == "br":
        return _br(theta, model, x, t, epochs)
    runner = {"lm": _lm, "scg": _scg, "gdx": _gdx}[trainer]
    return runner(theta, model, x, t, xv, tv, epochs, max_fail, learning_rate)


class _Validation:
    """Tracks validation performance: keeps the best weights, counts failures."""

    def __init__(self, f: Model, xv: FloatArray | None, tv: FloatArray | None,
                 max_fail: int, theta: FloatArray, hist: TrainingHistory):
        self.f, self.xv, self.tv, self.max_fail, self.hist = f, xv, tv, max_fail, hist
        self.active = xv is not None and tv is not None and tv.size > 0 and max_fail > 0
        self.best = theta.copy()
        self.best_perf = self.perf(theta)
        self.fails = 0

    def perf(self, theta: FloatArray) -> float:
        if self.xv is None or self.tv is None or self.tv.size == 0:
            return float("nan")
        return _mse(self.tv - self.f(theta, self.xv))

    def step(self, theta: FloatArray, epoch: int) -> bool:
        """Record an epoch; True when training must stop."""
        pv = self.perf(theta)
        self.hist.validation.append(pv)
        if not self.active:
            self.best = theta.copy()
            self.hist.best_epoch = epoch
            return False
        if pv < self.best_perf:
            self.best_perf, self.best, self.fails = pv, theta.copy(), 0
            self.hist.best_epoch = epoch
            return False
        self.fails += 1
        if self.fails >= self.max_fail:
            self.hist.stop = f"validation stop ({self.max_fail} failures)"
            return True
        return False


def _jacobian_buffer(model: Network, x: FloatArray) -> FloatArray:
    return np.empty((x.shape[0], model.n_parameters), order="F")


def _lm(theta: FloatArray, model: Network, x: FloatArray, t: FloatArray,
        xv: FloatArray | None, tv: FloatArray | None, epochs: int, max_fail: int,
        _lr: float) -> tuple[FloatArray, TrainingHistory]:
    mu, mu_max, min_grad = 1e-3, 1e10, 1e-7
    f = model.forward
    hist = TrainingHistory()
    start = time.perf_counter()
    val = _Validation(f, xv, tv, max_fail, theta, hist)
    perf = _mse(t - f(theta, x))
    buffer = _jacobian_buffer(model, x)
    threads = blas_threads()
    state: LayerState | None = None  # the accepted trial's forward pass

    def evaluate(trial: FloatArray) -> tuple[float, LayerState]:
        trial_state = model.layer_state(trial, x)
        return _mse(t - trial_state.output), trial_state

    for epoch in range(1, epochs + 1):
        # once per epoch, for the weights the epoch starts from
        y, jac = model.jacobian(theta, x, buffer, state, threads)
        e = t - y
        jj, je = gram(jac), jac.T @ e
        grad = float(np.linalg.norm(2 * je / t.size))
        hist.gradient.append(grad)
        if grad < min_grad:
            hist.stop = "minimum gradient reached"
            break
        theta, perf, mu, accepted = lm_step(jj, je, theta, perf, mu, evaluate)
        state = accepted if accepted is not None else state
        hist.train.append(perf)
        hist.time.append(time.perf_counter() - start)
        hist.mu_or_lr.append(mu)
        if mu > mu_max:
            hist.stop = "μ reached its maximum"
            break
        if val.step(theta, epoch):
            break
    else:
        hist.stop = "epoch limit"
    return val.best, hist


def _br(theta: FloatArray, model: Network, x: FloatArray, t: FloatArray,
        epochs: int) -> tuple[FloatArray, TrainingHistory]:
    mu, mu_dec, mu_inc, mu_max, min_grad = 5e-3, 0.1, 10.0, 1e10, 1e-7
    hist = TrainingHistory()
    start = time.perf_counter()
    n, p = t.size, theta.size
    eye = np.eye(p)
    buffer = _jacobian_buffer(model, x)
    threads = blas_threads()

    def linearize(th: FloatArray, state: LayerState | None = None
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
        y, jac = model.jacobian(th, x, buffer, state, threads)
        e = t - y
        return e, gram(jac), jac.T @ e

    e, jj, je = linearize(theta)
    ed, ew = float(e @ e), float(theta @ theta)
    gamma = float(p)
    beta = 1.0
    alpha = 0.0
    for _epoch in range(1, epochs + 1):
        grad = float(np.linalg.norm(2 * (beta * je - alpha * theta)))
        hist.gradient.append(grad)
        if grad < min_grad:
            hist.stop = "minimum gradient reached"
            break
        objective = beta * ed + alpha * ew
        while mu <= mu_max:
            try:
                step = np.linalg.solve(beta * jj + (alpha + mu) * eye, beta * je - alpha * theta)
            except np.linalg.LinAlgError:
                mu *= mu_inc
                continue
            trial = theta + step
            trial_state = model.layer_state(trial, x)
            e_trial = t - trial_state.output
            ed_t, ew_t = float(e_trial @ e_trial), float(trial @ trial)
            if beta * ed_t + alpha * ew_t < objective:
                theta = trial
                mu *= mu_dec
                break
            mu *= mu_inc
        if mu > mu_max:
            hist.stop = "μ reached its maximum"
            break
        # the accepted weights' Jacobian serves the evidence update and the next epoch's step
        e, jj, je = linearize(theta, trial_state)
        ed, ew = float(e @ e), float(theta @ theta)
        # MacKay's evidence update (Foresee and Hagan, 1997)
        hessian = 2 * beta * jj + 2 * alpha * eye
        try:
            trace = float(np.trace(np.linalg.inv(hessian)))
        except np.linalg.LinAlgError:
            trace = 0.0
        gamma = float(np.clip(p - 2 * alpha * trace, 1e-3, p))
        alpha = gamma / (2 * max(ew, 1e-12))
        beta = (n - gamma) / (2 * max(ed, 1e-12))
        hist.train.append(ed / n)
        hist.time.append(time.perf_counter() - start)
        hist.validation.append(float("nan"))
        hist.mu_or_lr.append(mu)
        hist.best_epoch = _epoch
    else:
        hist.stop = "epoch limit"
    hist.gamma = gamma
    return theta, hist


def _gradient(model: Network, theta: FloatArray, x: FloatArray, t: FloatArray
              ) -> tuple[float, FloatArray]:
    """MSE and its gradient −2 Jᵀe / N, back-propagated."""
    y, je = model.gradient(theta, x, t)
    return _mse(t - y), -2.0 * je / t.size


def _scg(theta: FloatArray, model: Network, x: FloatArray, t: FloatArray,
         xv: FloatArray | None, tv: FloatArray | None, epochs: int, max_fail: int,
         _lr: float) -> tuple[FloatArray, TrainingHistory]:
    sigma0, lam, lam_bar, min_grad = 5e-5, 5e-7, 0.0, 1e-6
    hist = TrainingHistory()
    start = time.perf_counter()
    val = _Validation(model.forward, xv, tv, max_fail, theta, hist)
    perf, g = _gradient(model, theta, x, t)
    r = -g
    p = r.copy()
    success = True
    n_par = theta.size
    delta = 0.0
    for epoch in range(1, epochs + 1):
        if float(np.linalg.norm(g)) < min_grad:
            hist.stop = "minimum gradient reached"
            break
        p2 = float(p @ p)
        if success:
            sigma = sigma0 / np.sqrt(p2)
            _, g_s = _gradient(model, theta + sigma * p, x, t)
            s = (g_s - g) / sigma
            delta = float(p @ s)
        delta += (lam - lam_bar) * p2
        if delta <= 0:
            lam_bar = 2 * (lam - delta / p2)
            delta = -delta + lam * p2
            lam = lam_bar
        mu = float(p @ r)
        alpha = mu / delta
        trial = theta + alpha * p
        p_trial, g_trial = _gradient(model, trial, x, t)
        big_delta = 2 * delta * (perf - p_trial) / (mu * mu)
        if big_delta >= 0:
            theta, perf = trial, p_trial
            r_new = -g_trial
            lam_bar = 0.0
            success = True
            if epoch % n_par == 0:
                p = r_new.copy()
            else:
                beta = (float(r_new @ r_new) - float(r_new @ r)) / mu
                p = r_new + beta * p
            g, r = g_trial, r_new
            if big_delta >= 0.75:
                lam *= 0.25
        else:
            lam_bar = lam
            success = False
        if big_delta < 0.25:
            lam += delta * (1 - big_delta) / p2
        lam = float(np.clip(lam, 1e-15, 1e100))
        hist.train.append(perf)
        hist.time.append(time.perf_counter() - start)
        hist.gradient.append(float(np.linalg.norm(g)))
        hist.mu_or_lr.append(lam)
        if val.step(theta, epoch):
            break
    else:
        hist.stop = "epoch limit"
    return val.best, hist


def _gdx(theta: FloatArray, model: Network, x: FloatArray, t: FloatArray,
         xv: FloatArray | None, tv: FloatArray | None, epochs: int, max_fail: int,
         lr: float) -> tuple[FloatArray, TrainingHistory]:
    momentum, lr_inc, lr_dec, max_perf_inc, min_grad = 0.9, 1.05, 0.7, 1.04, 1e-5
    hist = TrainingHistory()
    start = time.perf_counter()
    val = _Validation(model.forward, xv, tv, max_fail, theta, hist)
    perf, g = _gradient(model, theta, x, t)
    dx = -lr * g
    for epoch in range(1, epochs + 1):
        if float(np.linalg.norm(g)) < min_grad:
            hist.stop = "minimum gradient reached"
            break
        dx = momentum * dx - lr * (1 - momentum) * g
        trial = theta + dx
        p_trial, g_trial = _gradient(model, trial, x, t)
        if p_trial > perf * max_perf_inc:
            lr *= lr_dec
            dx = np.zeros_like(dx)
        else:
            if p_trial < perf:
                lr *= lr_inc
            theta, perf, g = trial, p_trial, g_trial
        hist.train.append(perf)
        hist.time.append(time.perf_counter() - start)
        hist.gradient.append(float(np.linalg.norm(g)))
        hist.mu_or_lr.append(lr)
        if val.step(theta, epoch):
            break
    else:
        hist.stop = "epoch limit"
    return val.best, hist
