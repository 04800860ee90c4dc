"""Discrete state space by subspace identification (thesis eq. 3.17–3.18), as MATLAB's n4sid.

x(t+1) = A x(t) + B u(t) + K e(t),  y(t) = C x(t) + D u(t) + e(t).

PO-MOESP: an LQ decomposition of the block Hankel matrices [U_f; U_p; Y_p; Y_f] (stacked over
segments; no block crosses a segment boundary) projects the future outputs on the past with the
future inputs removed; its singular values give the order (``"auto"``: the largest gap), the
left singular vectors the extended observability matrix, hence A (shift invariance) and C.
B, D (D = 0 by default, as MATLAB) and each segment's initial state follow by linear least
squares on the output equation; K from the same regression with the innovations of a
high-order ARX as extra inputs. Note: with data taken in closed loop (the λ controller feeds
the measured λ back), plain PO-MOESP is biased (DESIGN.md §2.4); a closed-loop-consistent
weighting (SSARX) is not implemented yet.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import qr
from scipy.signal import lfilter, ss2tf

from o2diag.exceptions import NotFittedError, ParameterError
from o2diag.ident._base import LinearModel
from o2diag.ident._data import FloatArray, as_segments

__all__ = ["N4SID"]


def _hankel(x: FloatArray, start: int, rows: int, cols: int) -> FloatArray:
    """Block Hankel of x (n, d): block row r holds x(start + r + j), j = 0 … cols − 1."""
    d = x.shape[1]
    out = np.empty((rows * d, cols))
    for r in range(rows):
        out[r * d:(r + 1) * d] = x[start + r: start + r + cols].T
    return out


class N4SID(LinearModel):
    """Subspace state-space model.

    Parameters
    ----------
    order : int or "auto"
        State dimension; ``"auto"`` picks it from the largest gap of the singular values
        (up to ``max_order``).
    horizon : int, optional
        Past and future block rows; default max(2·order, 10) (2·max_order for "auto").
    feedthrough : bool
        Estimate D (default False: D = 0, as MATLAB).
    max_order : int
        Largest order considered by ``"auto"``.

    Attributes
    ----------
    A_, B_, C_, D_, K_ : arrays
        The innovation-form state-space matrices.
    singular_values_ : array
        Of the projected Hankel matrix (the order's evidence).
    order_ : int
    """

    def __init__(self, order: int | str = "auto", horizon: int | None = None,
                 feedthrough: bool = False, max_order: int = 10):
        self.order = order
        self.horizon = horizon
        self.feedthrough = feedthrough
        self.max_order = max_order

    def fit(self, u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike]
            ) -> N4SID:
        """Estimate A, B, C, D, K.

        Parameters
        ----------
        u : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y : array (n_samples,) or a list of segments
            Output.
        """
        segs = as_segments(u, y)
        m = segs[0][0].shape[1]
        auto = self.order == "auto"
        if not auto and (not isinstance(self.order, int | np.integer) or self.order < 1):
            raise ParameterError(f"order {self.order!r} must be an int ≥ 1 or 'auto'")
        i = int(self.horizon or max(2 * (self.max_order if auto else int(self.order)), 10))
        blocks = []
        for ui, yi in segs:
            cols = yi.size - 2 * i + 1
            if cols < 1:
                continue
            yy = yi[:, None]
            blocks.append(np.vstack([_hankel(ui, i, i, cols), _hankel(ui, 0, i, cols),
                                     _hankel(yy, 0, i, cols), _hankel(yy, i, i, cols)]))
        if not blocks:
            raise ParameterError(f"every segment is shorter than 2 × horizon = {2 * i}")
        h = np.hstack(blocks) / np.sqrt(sum(b.shape[1] for b in blocks))
        if h.shape[1] < h.shape[0]:
            raise ParameterError(f"{h.shape[1]} Hankel columns for {h.shape[0]} rows: more "
                                 "data or a shorter horizon is needed")
        r = qr(h.T, mode="r")[0][: h.shape[0]].T  # L of the LQ decomposition
        mu, mp = m * i, 2 * m * i + i  # rows of U_f, and of U_f + W_p
        l32 = r[mp:, mu:mp]
        uu, s, _ = np.linalg.svd(l32, full_matrices=False)
        self.singular_values_ = s
        if auto:
            top = min(self.max_order, s.size - 1)
            logs = np.log(np.maximum(s[: top + 1], 1e-300))
            n = int(np.argmax(logs[:-1] - logs[1:]) + 1)
        else:
            n = int(self.order)
        if n >= i:
            raise ParameterError(f"order {n} needs a horizon above it (horizon {i})")
        gamma = uu[:, :n] * np.sqrt(s[:n])
        c = gamma[:1]
        a = np.linalg.lstsq(gamma[:-1], gamma[1:], rcond=None)[0]
        self.A_, self.C_ = a, c
        self.order_ = n
        self.n_inputs_ = m
        self._estimate_bdk(segs)
        return self

    def _responses(self, x: FloatArray) -> list[FloatArray]:
        """Output responses C (zI − A)^{-1} e_k to one input signal x, k = 1 … n."""
        out = []
        for k in range(self.order_):
            e = np.zeros((self.order_, 1))
            e[k] = 1.0
            num, den = ss2tf(self.A_, e, self.C_, np.zeros((1, 1)))
            out.append(lfilter(num[0], den, x))
        return out

    def _estimate_bdk(self, segs: list[tuple[FloatArray, FloatArray]]) -> None:
        from o2diag.ident.arx import ARX

        n, m = self.order_, self.n_inputs_
        arx = ARX(na=min(3 * n, 30), nb=min(3 * n, 30), nk=0 if self.feedthrough else 1)
        arx.fit([u for u, _ in segs], [y for _, y in segs])
        innov = [yi - p for (ui, yi), p in
                 zip(segs, arx.predict([u for u, _ in segs], [y for _, y in segs]),
                     strict=True)]
        rows, targets = [], []
        n_seg = len(segs)
        for s_idx, ((ui, yi), ei) in enumerate(zip(segs, innov, strict=True)):
            cols = []
            for j in range(m):
                cols += self._responses(ui[:, j])
            if self.feedthrough:
                cols += [ui[:, j] for j in range(m)]
            cols += self._responses(ei)
            free = np.zeros((yi.size, n))
            state = np.eye(n)
            for t in range(min(yi.size, 2000)):
                free[t] = (self.C_ @ state)[0]
                state = self.A_ @ state
            x0_cols = np.zeros((yi.size, n * n_seg))
            x0_cols[:, s_idx * n:(s_idx + 1) * n] = free
            rows.append(np.column_stack([*cols, x0_cols]))
            targets.append(yi - ei)
        phi = np.vstack(rows)
        theta = np.linalg.lstsq(phi, np.concatenate(targets), rcond=None)[0]
        pos = n * m
        self.B_ = theta[:pos].reshape(m, n).T
        if self.feedthrough:
            self.D_ = theta[pos: pos + m][None, :]
            pos += m
        else:
            self.D_ = np.zeros((1, m))
        self.K_ = theta[pos: pos + n][:, None]
        self.x0_ = theta[pos + n:].reshape(n_seg, n)

    # --- simulation and prediction in state space --------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "A_"):
            raise NotFittedError("this N4SID model is not fitted yet; call fit(u, y) first")

    @property
    def poles_(self) -> NDArray[Any]:
        """Eigenvalues of A, complex."""
        self._check_fitted()
        return np.linalg.eigvals(self.A_)

    def _polynomials(self) -> tuple[FloatArray, FloatArray]:
        self._check_fitted()
        b_rows = []
        den = None
        for j in range(self.n_inputs_):
            num, den = ss2tf(self.A_, self.B_[:, j:j + 1], self.C_, self.D_[:, j:j + 1])
            b_rows.append(num[0])
        assert den is not None
        return np.asarray(den, dtype=np.float64), np.vstack(b_rows)

    def simulate(self, u: ArrayLike | Sequence[ArrayLike],
                 y: ArrayLike | Sequence[ArrayLike] | None = None,
                 initial: str = "zero") -> FloatArray | list[FloatArray]:
        """Simulate the output from the inputs alone (infinite horizon).

        Parameters
        ----------
        u : array (n_samples, n_inputs), or a list of them (segments)
            Inputs.
        y : array, or a list, optional
            Measured output, needed for ``initial="estimate"``.
        initial : str
            ``"zero"`` or ``"estimate"`` (initial state by least squares on ``y``).
        """
        if initial not in ("zero", "estimate"):
            raise ParameterError(f"initial {initial!r} must be 'zero' or 'estimate'")
        if initial == "estimate" and y is None:
            raise ParameterError("initial='estimate' needs the measured output y")
        self._check_fitted()
        outs = []
        for ui, yi in as_segments(u, y):
            sim = self._forced(ui)
            if initial == "estimate":
                free = np.zeros((yi.size, self.order_))
                state = np.eye(self.order_)
                for t in range(yi.size):
                    free[t] = (self.C_ @ state)[0]
                    state = self.A_ @ state
                x0, *_ = np.linalg.lstsq(free, yi - sim, rcond=None)
                sim = sim + free @ x0
            outs.append(sim)
        return outs if isinstance(u, list | tuple) else outs[0]

    def predict(self, u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike],
                horizon: int = 1) -> FloatArray | list[FloatArray]:
        """k-step-ahead prediction with the Kalman predictor, zero initial state.

        Parameters
        ----------
        u : array (n_samples, n_inputs), or a list of them (segments)
            Inputs.
        y : array, or a list
            Measured output.
        horizon : int
            k ≥ 1.
        """
        if not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ParameterError(f"horizon {horizon!r} must be an int ≥ 1")
        self._check_fitted()
        a_bar = self.A_ - self.K_ @ self.C_
        outs = []
        for ui, yi in as_segments(u, y):
            n_t = yi.size
            x = np.zeros((n_t + 1, self.order_))
            drive = ui @ (self.B_ - self.K_ @ self.D_).T + yi[:, None] @ self.K_.T
            for t in range(n_t):  # one-step predictor states x̂(t+1 | t)
                x[t + 1] = a_bar @ x[t] + drive[t]
            # propagate k − 1 steps without measurements
            xs = x[:n_t].copy()  # x̂(t | t − 1)
            for step in range(1, horizon):
                shifted = np.zeros_like(xs)
                shifted[step:] = xs[:-step] @ self.A_.T + ui[step - 1: n_t - 1] @ self.B_.T
                shifted[:step] = xs[:step]
                xs = shifted
            outs.append(xs @ self.C_[0] + ui @ self.D_[0])
        return outs if isinstance(u, list | tuple) else outs[0]
