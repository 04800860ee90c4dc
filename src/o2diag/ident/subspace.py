"""Discrete state space by subspace identification (thesis eq. 3.17–3.18), as MATLAB's n4sid.

x(t+1) = A x(t) + B u(t) + K e(t),  y(t) = C x(t) + D u(t) + e(t).

PO-MOESP: an LQ decomposition of the block Hankel matrices [U_f; U_p; Y_p; Y_f] (stacked over
segments; no block crosses a segment boundary) projects the future outputs on the past with the
future inputs removed; its singular values give the order (``"auto"``: the largest gap), the
left singular vectors the extended observability matrix, hence A (shift invariance) and C.
B, D (D = 0 by default, as MATLAB) and each segment's initial state follow by linear least
squares on the output equation; K from the same regression with the innovations of a
high-order ARX as extra inputs.

With data taken in closed loop (the λ controller feeds the measured λ back) PO-MOESP is biased,
because the future inputs correlate with the future noise (DESIGN.md §2.4). ``method="ssarx"``
is consistent there (Jansson, 2003; MATLAB's ``N4Weight = 'SSARX'``): a high-order ARX, which
stays consistent in closed loop, gives the predictor's Markov parameters; their effect is
removed from the future outputs, which leaves the state times an observability matrix plus
innovations; a regression on the past data and a canonical-correlation SVD give the state
sequence, and A, B, C, D, K follow by least squares on the innovation form.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import qr
from scipy.signal import lfilter, ss2tf

from o2diag.exceptions import NotFittedError, ParameterError
from o2diag.ident._base import LinearModel, check_initial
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
    method : str
        ``"moesp"`` (PO-MOESP, open-loop data) or ``"ssarx"`` (consistent in closed loop).

    Attributes
    ----------
    A_, B_, C_, D_, K_ : arrays
        The innovation-form state-space matrices.
    singular_values_ : array
        Of the projected Hankel matrix (the order's evidence).
    order_ : int
    """

    def __init__(self, order: int | str = "auto", horizon: int | None = None,
                 feedthrough: bool = False, max_order: int = 10, method: str = "moesp"):
        self.order = order
        self.horizon = horizon
        self.feedthrough = feedthrough
        self.max_order = max_order
        self.method = method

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
        if self.method == "ssarx":
            return self._fit_ssarx(segs, i, auto)
        if self.method != "moesp":
            raise ParameterError(f"method {self.method!r} must be 'moesp' or 'ssarx'")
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
        n = self._pick_order(s, auto, i)
        gamma = uu[:, :n] * np.sqrt(s[:n])
        c = gamma[:1]
        a = np.linalg.lstsq(gamma[:-1], gamma[1:], rcond=None)[0]
        self.A_, self.C_ = a, c
        self.order_ = n
        self.n_inputs_ = m
        self._estimate_bdk(segs)
        return self

    def _pick_order(self, s: FloatArray, auto: bool, horizon: int) -> int:
        if auto:
            top = min(self.max_order, s.size - 1)
            logs = np.log(np.maximum(s[: top + 1], 1e-300))
            n = int(np.argmax(logs[:-1] - logs[1:]) + 1)
        else:
            n = int(self.order)
        if n >= horizon:
            raise ParameterError(f"order {n} needs a horizon above it (horizon {horizon})")
        return n

    def _fit_ssarx(self, segs: list[tuple[FloatArray, FloatArray]], p: int,
                   auto: bool) -> N4SID:
        from o2diag.ident.arx import ARX

        m = segs[0][0].shape[1]
        f = p
        d0 = 0 if self.feedthrough else 1
        arx = ARX(na=p, nb=p + (1 - d0), nk=d0).fit([u for u, _ in segs], [y for _, y in segs])
        alpha = -arx.a_[1:]  # y(t) = Σ α_k y(t−k) + Σ β_k u(t−k) + e
        beta = arx.b_  # (m, nk + nb): column k is lag k
        past, future, pairs = [], [], []
        for ui, yi in segs:
            n_t = yi.size
            cols = n_t - p - f + 1
            if cols < 1:
                continue
            z = np.column_stack([ui, yi])
            zp = np.vstack([z[p - k: p - k + cols].T for k in range(1, p + 1)])
            yf = np.empty((f, cols))
            for k in range(f):
                t = np.arange(p, p + cols) + k
                corr = yi[t].copy()
                for j in range(1, k + 1):  # remove the predictor's response to future data
                    corr -= alpha[j - 1] * yi[t - j]
                    corr -= ui[t - j] @ beta[:, j]
                if self.feedthrough:  # the direct term D u(t + k), from the ARX's lag 0
                    corr -= ui[t] @ beta[:, 0]
                yf[k] = corr
            past.append(zp)
            future.append(yf)
            pairs.append((ui[p: p + cols], yi[p: p + cols], cols))
        if not past:
            raise ParameterError(f"every segment is shorter than past + future = {p + f}")
        zp_all, yf_all = np.hstack(past), np.hstack(future)
        coef = np.linalg.lstsq(zp_all.T, yf_all.T, rcond=None)[0].T  # Ỹ_f ≈ coef · Z_p
        proj = coef @ zp_all
        # canonical-correlation weighting of the future side
        w = np.linalg.cholesky(yf_all @ yf_all.T / yf_all.shape[1] + 1e-12 * np.eye(f))
        _, s, vt = np.linalg.svd(np.linalg.solve(w, proj), full_matrices=False)
        self.singular_values_ = s
        n = self._pick_order(s, auto, p)
        states = np.diag(np.sqrt(s[:n])) @ vt[:n] * np.sqrt(yf_all.shape[1])
        # innovation form by least squares, per segment so no step crosses a boundary
        xs, xn, us, ys = [], [], [], []
        pos = 0
        for ui, yi, cols in pairs:
            x = states[:, pos: pos + cols]
            xs.append(x[:, :-1])
            xn.append(x[:, 1:])
            us.append(ui[:-1].T)
            ys.append(yi[:-1])
            pos += cols
        x0, x1 = np.hstack(xs), np.hstack(xn)
        u0, y0 = np.hstack(us), np.concatenate(ys)
        reg = np.vstack([x0, u0]) if self.feedthrough else x0
        cd = np.linalg.lstsq(reg.T, y0, rcond=None)[0]
        c = cd[:n][None, :]
        d = cd[n:][None, :] if self.feedthrough else np.zeros((1, m))
        e = y0 - c[0] @ x0 - d[0] @ u0
        abk = np.linalg.lstsq(np.vstack([x0, u0, e[None, :]]).T, x1.T, rcond=None)[0].T
        self.A_, self.B_, self.K_ = abk[:, :n], abk[:, n: n + m], abk[:, n + m:]
        self.C_, self.D_ = c, d
        self.order_ = n
        self.n_inputs_ = m
        self.x0_ = np.zeros((len(pairs), n))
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
        check_initial(initial, y)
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
