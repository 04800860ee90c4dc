"""Non-parametric impulse response (thesis eq. 3.16) by regularized least squares, as MATLAB's
impulseest: an FIR model whose coefficients have a tuned/correlated (TC) prior,
P_ij = c · λ^max(i, j), with c and λ per input maximizing the marginal likelihood of the data
(Chen, Ohlsson and Ljung, Automatica 48, 2012). The noise variance comes from the plain
least-squares FIR fit. The length follows the settling time of a preliminary ARX(2, 2) model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import lu_factor, lu_solve
from scipy.optimize import minimize

from o2diag.exceptions import ParameterError
from o2diag.ident._base import LinearModel
from o2diag.ident._data import FloatArray, as_segments, lagged_regressors, per_input

__all__ = ["ImpulseResponse"]


class ImpulseResponse(LinearModel):
    """FIR impulse response with TC regularization.

    Parameters
    ----------
    length : int or "auto"
        Number of coefficients per input; ``"auto"``: 1.5 × the settling time (to 1 % of the
        peak) of a preliminary ARX(2, 2) model, 10 … 200 samples.
    nk : int or sequence of int
        Delay of each input before its first coefficient. [samples]
    regularization : str
        ``"tc"`` (default) or ``"none"`` (plain least squares).

    Attributes
    ----------
    impulse_ : array, shape (n_inputs, length)
        The coefficients g_k of each input (after its delay).
    b_ : array
        Input polynomials with the leading zeros of the delays; ``a_`` = [1].
    hyperparameters_ : list of (c, λ) per input
    noise_variance_ : float
    """

    def __init__(self, length: int | str = "auto", nk: int | Sequence[int] = 0,
                 regularization: str = "tc"):
        self.length = length
        self.nk = nk
        self.regularization = regularization

    def _auto_length(self, segs: list[tuple[FloatArray, FloatArray]]) -> int:
        from o2diag.ident.arx import ARX

        m = ARX(2, 2, self.nk).fit([u for u, _ in segs], [y for _, y in segs])
        if not m.is_stable_:
            return 50
        impulse = m.simulate(np.r_[1.0, np.zeros(399)][:, None]
                             * np.ones((1, segs[0][0].shape[1])))
        peak = np.max(np.abs(impulse))
        above = np.flatnonzero(np.abs(impulse) > 0.01 * peak) if peak > 0 else [0]
        return int(np.clip(np.ceil(1.5 * (above[-1] + 1)), 10, 200))

    def fit(self, u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike]
            ) -> ImpulseResponse:
        """Estimate the impulse response.

        Parameters
        ----------
        u : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y : array (n_samples,) or a list of segments
            Output.
        """
        if self.regularization not in ("tc", "none"):
            raise ParameterError(f"regularization {self.regularization!r} must be 'tc' or "
                                 "'none'")
        segs = as_segments(u, y)
        m = segs[0][0].shape[1]
        nk = per_input(self.nk, m, "nk")
        n = self._auto_length(segs) if self.length == "auto" else int(self.length)
        if n < 1:
            raise ParameterError(f"length {self.length!r} must be ≥ 1 or 'auto'")
        nb = np.full(m, n, dtype=np.int64)
        parts = [lagged_regressors(ui, yi, 0, nb, nk) for ui, yi in segs]
        phi = np.vstack([p for p, _ in parts])
        target = np.concatenate([t for _, t in parts])
        if phi.shape[0] <= phi.shape[1]:
            raise ParameterError(f"{phi.shape[0]} usable samples for {phi.shape[1]} "
                                 "coefficients: shorten the impulse response")
        gram, rhs, yy = phi.T @ phi, phi.T @ target, float(target @ target)
        g_ls, *_ = np.linalg.lstsq(phi, target, rcond=None)
        resid = target - phi @ g_ls
        sigma2 = float(resid @ resid / max(target.size - phi.shape[1], 1))
        big_n = target.size
        if self.regularization == "none":
            g = g_ls
            hyper: list[tuple[float, float]] = []
        else:
            scale = float(np.max(np.abs(g_ls))) ** 2 + 1e-12

            power = np.maximum.outer(np.arange(1, n + 1), np.arange(1, n + 1)
                                     ).astype(np.float64)  # TC: P_ij = c·λ^max(i,j)

            def kernel(x: FloatArray) -> FloatArray:
                out = np.zeros((n * m, n * m))
                for j in range(m):
                    c, lam = np.exp(x[2 * j]), 1 / (1 + np.exp(-x[2 * j + 1]))
                    out[j * n:(j + 1) * n, j * n:(j + 1) * n] = c * lam ** power
                return out

            eye = np.eye(n * m)
            log_sigma2 = np.log(sigma2)

            def neg_log_likelihood(x: FloatArray) -> float:
                # one LU of M = σ²I + G P gives both terms: det(I + P G/σ²) = det(M)/σ^(2nm)
                # (Sylvester's identity) and the quadratic form's solve
                p = kernel(x)
                lu, piv = lu_factor(sigma2 * eye + gram @ p, check_finite=False)
                diag = np.diag(lu)
                if np.any(diag == 0) or (np.sum(diag < 0) + np.sum(piv != np.arange(piv.size))
                                         ) % 2:
                    return 1e30  # det(M) ≤ 0: outside the kernel's admissible set
                logdet = float(np.sum(np.log(np.abs(diag)))) - n * m * log_sigma2
                quad = (yy - rhs @ (p @ lu_solve((lu, piv), rhs, check_finite=False))) / sigma2
                return float(big_n * log_sigma2 + logdet + quad)

            x0 = np.ravel([[np.log(scale), 2.0] for _ in range(m)])
            best = minimize(neg_log_likelihood, x0, method="Nelder-Mead",
                            options={"maxiter": 400 * m, "xatol": 1e-4, "fatol": 1e-6})
            p = kernel(best.x)
            g = p @ np.linalg.solve(sigma2 * np.eye(n * m) + gram @ p, rhs)
            hyper = [(float(np.exp(best.x[2 * j])), float(1 / (1 + np.exp(-best.x[2 * j + 1]))))
                     for j in range(m)]
        self.impulse_ = g.reshape(m, n)
        width = int(np.max(nk)) + n
        b = np.zeros((m, width))
        for j in range(m):
            b[j, nk[j]: nk[j] + n] = self.impulse_[j]
        self.b_ = b
        self.a_ = np.array([1.0])
        self.hyperparameters_ = hyper
        self.noise_variance_ = sigma2
        self.n_inputs_ = m
        return self

    def _polynomials(self) -> tuple[FloatArray, FloatArray]:
        if not hasattr(self, "b_"):
            from o2diag.exceptions import NotFittedError

            raise NotFittedError("this ImpulseResponse is not fitted yet; call fit(u, y)")
        return self.a_, self.b_
