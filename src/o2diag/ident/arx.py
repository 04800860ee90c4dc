"""ARX models (thesis eq. 3.20–3.21): A(q) y(t) = Σ_i B_i(q) u_i(t − nk_i) + e(t).

MISO, with na, and nb and nk per input. Least squares by QR of the stacked regression of every
segment (no lag crosses a segment boundary), with parameter standard errors from
σ² (RᵀR)⁻¹. MATLAB's conventions: ``a_`` = [1, a1, …, a_na]; row i of ``b_`` holds input i's
coefficients with nk_i leading zeros.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import qr, solve_triangular

from o2diag.exceptions import ParameterError
from o2diag.ident._base import LinearModel
from o2diag.ident._data import FloatArray, as_segments, lagged_regressors, per_input

__all__ = ["ARX"]


class ARX(LinearModel):
    """ARX model estimated by least squares.

    Parameters
    ----------
    na : int
        Order of A (number of past outputs).
    nb : int or sequence of int
        Number of coefficients of each B_i (one int for all inputs, or one per input).
    nk : int or sequence of int
        Input delay of each input in samples (MATLAB's nk: ``nk = 1`` is one sample).

    Attributes
    ----------
    a_ : array, shape (na + 1,)
        [1, a1, …, a_na].
    b_ : array, shape (n_inputs, max(nk + nb))
        Input polynomials, nk_i leading zeros.
    theta_ : array
        Estimated parameters [a1 … a_na, b_1 …, b_2 …].
    theta_std_ : array
        Their standard errors.
    noise_variance_ : float
        Variance of the equation error. [output unit²]
    n_inputs_ : int

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> u = rng.standard_normal(2000)
    >>> y = np.zeros(2000)
    >>> for t in range(2, 2000):
    ...     y[t] = 0.7 * y[t - 1] + 0.5 * u[t - 2]
    >>> m = ARX(na=1, nb=1, nk=2).fit(u, y)
    >>> np.round(m.a_, 3), np.round(m.b_, 3)
    (array([ 1. , -0.7]), array([[0. , 0. , 0.5]]))
    """

    def __init__(self, na: int = 2, nb: int | Sequence[int] = 2, nk: int | Sequence[int] = 1):
        self.na = na
        self.nb = nb
        self.nk = nk

    def _orders(self, n_inputs: int) -> tuple[int, Any, Any]:
        if not isinstance(self.na, int | np.integer) or self.na < 0:
            raise ParameterError(f"na = {self.na!r} must be an int ≥ 0")
        return int(self.na), per_input(self.nb, n_inputs, "nb"), per_input(self.nk, n_inputs,
                                                                          "nk")

    def fit(self, u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike]
            ) -> ARX:
        """Estimate the model.

        Parameters
        ----------
        u : array (n_samples, n_inputs) or (n_samples,), or a list of them (segments)
            Inputs.
        y : array (n_samples,), or a list (segments)
            Output.
        """
        segs = as_segments(u, y)
        n_inputs = segs[0][0].shape[1]
        na, nb, nk = self._orders(n_inputs)
        parts = [lagged_regressors(ui, yi, na, nb, nk) for ui, yi in segs]
        phi = np.vstack([p for p, _ in parts])
        target = np.concatenate([t for _, t in parts])
        n_par = phi.shape[1]
        if phi.shape[0] <= n_par:
            raise ParameterError(f"ARX({na}, {nb.tolist()}, {nk.tolist()}): {phi.shape[0]} "
                                 f"usable samples for {n_par} parameters")
        q, r = qr(phi, mode="economic")
        diag = np.abs(np.diag(r))
        if diag.min() <= 1e-12 * max(diag.max(), 1e-300):
            raise ParameterError(f"ARX({na}, {nb.tolist()}, {nk.tolist()}): regression is "
                                 "rank deficient (an input may be constant)")
        theta = solve_triangular(r, q.T @ target)
        resid = target - phi @ theta
        dof = max(phi.shape[0] - n_par, 1)
        sigma2 = float(resid @ resid / dof)
        r_inv = solve_triangular(r, np.eye(n_par))
        self.theta_ = theta
        self.theta_std_ = np.sqrt(sigma2 * np.sum(r_inv ** 2, axis=1))
        self.noise_variance_ = sigma2
        self.n_inputs_ = n_inputs
        self.n_samples_ = int(phi.shape[0])
        self.a_ = np.r_[1.0, theta[:na]]
        width = int(np.max(nk + nb)) if n_inputs else 0
        b = np.zeros((n_inputs, width))
        pos = na
        for j in range(n_inputs):
            b[j, nk[j]: nk[j] + nb[j]] = theta[pos: pos + nb[j]]
            pos += nb[j]
        self.b_ = b
        return self

    @property
    def n_parameters_(self) -> int:
        """Number of estimated parameters."""
        self._check_fitted()
        return int(self.theta_.size)

    def _check_fitted(self) -> None:
        if not hasattr(self, "a_"):
            from o2diag.exceptions import NotFittedError

            raise NotFittedError("this ARX model is not fitted yet; call fit(u, y) first")

    def _polynomials(self) -> tuple[FloatArray, FloatArray]:
        self._check_fitted()
        return self.a_, self.b_
