"""ARX structure selection (MATLAB's arxstruc / selstruc) and delay estimation (delayest).

One regression matrix holds every lag the grid needs; each candidate's least squares is a
column subset of its Gram matrix (ΦᵀΦ, Φᵀy), so the search never rebuilds the regression.
The loss is the one-step prediction error on validation data, as arxstruc; the picks are the
best validation fit, Akaike's AIC and Rissanen's MDL (thesis Fig 4.14).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve

from o2diag.exceptions import ParameterError
from o2diag.ident._data import FloatArray, Segments, as_segments

__all__ = ["StructureSearch", "arx_structure_search", "estimate_delay"]


def _lag_matrix(segs: Segments, max_na: int, max_lag: int) -> tuple[FloatArray, FloatArray]:
    """Rows where every lag up to the grid's largest fits inside each segment: columns
    [−y(t−1..max_na), u_1(t−0..max_lag), u_2(t−0..max_lag), …]."""
    blocks, targets = [], []
    for u, y in segs:
        start = max(max_na, max_lag)
        n = y.size
        if n - start <= 0:
            continue
        cols = [-y[start - i: n - i] for i in range(1, max_na + 1)]
        for j in range(u.shape[1]):
            cols += [u[start - lag: n - lag, j] for lag in range(max_lag + 1)]
        blocks.append(np.column_stack(cols))
        targets.append(y[start:])
    if not blocks:
        raise ParameterError("no segment is longer than the largest lag of the grid")
    return np.vstack(blocks), np.concatenate(targets)


def _columns(na: int, nb: int, nk: Sequence[int], max_na: int, max_lag: int) -> list[int]:
    cols = list(range(na))
    for j, k in enumerate(nk):
        base = max_na + j * (max_lag + 1)
        cols += [base + k + i for i in range(nb)]
    return cols


@dataclass(frozen=True)
class StructureSearch:
    """Result of :func:`arx_structure_search`.

    Attributes
    ----------
    structures : (na, nb, nk) per candidate; nk is a tuple with one delay per input
    n_parameters : per candidate
    loss : one-step prediction error variance on the validation data [output unit²]
    unexplained : loss / variance of the validation output [-] (thesis Fig 4.14)
    fit : one-step-prediction fit % on the validation data
    aic, mdl : Akaike and Rissanen criteria on the estimation data
    best_fit, best_aic, best_mdl : the three picks (na, nb, nk)
    """

    structures: list[tuple[int, int, tuple[int, ...]]]
    n_parameters: NDArray[np.int64]
    loss: FloatArray
    unexplained: FloatArray
    fit: FloatArray
    aic: FloatArray
    mdl: FloatArray
    best_fit: tuple[int, int, tuple[int, ...]] = field(default=(0, 0, ()))
    best_aic: tuple[int, int, tuple[int, ...]] = field(default=(0, 0, ()))
    best_mdl: tuple[int, int, tuple[int, ...]] = field(default=(0, 0, ()))


def arx_structure_search(
    u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike],
    u_val: ArrayLike | Sequence[ArrayLike] | None = None,
    y_val: ArrayLike | Sequence[ArrayLike] | None = None,
    na: Sequence[int] = range(1, 11), nb: Sequence[int] = range(1, 11),
    nk: Sequence[int] | Sequence[Sequence[int]] = range(0, 11),
) -> StructureSearch:
    """Search ARX structures like arxstruc / selstruc.

    Parameters
    ----------
    u, y : arrays or lists of segments
        Estimation data (inputs (n_samples, n_inputs), output (n_samples,)).
    u_val, y_val : arrays or lists of segments, optional
        Validation data; default the estimation data.
    na, nb : sequences of int
        Orders to try; nb is common to all inputs.
    nk : sequence of int, or a sequence of per-input delay tuples
        Delays to try: a common nk for all inputs, or fixed per-input tuples (e.g. from
        :func:`estimate_delay`).
    """
    est = as_segments(u, y)
    val = as_segments(u_val, y_val) if u_val is not None else est
    n_inputs = est[0][0].shape[1]
    delays = [tuple(int(v) for v in k) if not isinstance(k, int | np.integer)
              else (int(k),) * n_inputs for k in nk]
    if any(len(d) != n_inputs for d in delays):
        raise ParameterError(f"each per-input nk needs {n_inputs} delays")
    nas, nbs = [int(v) for v in na], [int(v) for v in nb]
    if min(nas) < 0 or min(nbs) < 1 or min(min(d) for d in delays) < 0:
        raise ParameterError("na ≥ 0, nb ≥ 1 and nk ≥ 0 are needed")
    max_na, max_lag = max(nas), max(max(d) for d in delays) + max(nbs) - 1
    phi, target = _lag_matrix(est, max_na, max_lag)
    phi_v, target_v = _lag_matrix(val, max_na, max_lag)
    gram, rhs = phi.T @ phi, phi.T @ target
    yy = float(target @ target)
    n = target.size
    # validation loss from the validation Gram: ‖y_v − Φ_v θ‖² = y_vᵀy_v − 2θᵀΦ_vᵀy_v + θᵀΦ_vᵀΦ_v θ
    if val is est:
        gram_v, rhs_v, yy_v = gram, rhs, yy
    else:
        gram_v, rhs_v, yy_v = phi_v.T @ phi_v, phi_v.T @ target_v, float(target_v @ target_v)
    n_v = target_v.size
    var_v = float(np.var(target_v))
    structures, npar, loss, aic, mdl = [], [], [], [], []
    for a, b, d in itertools.product(nas, nbs, delays):
        cols = _columns(a, b, d, max_na, max_lag)
        g = gram[np.ix_(cols, cols)]
        try:
            theta = cho_solve(cho_factor(g), rhs[cols])
        except np.linalg.LinAlgError:
            continue
        v_est = max((yy - rhs[cols] @ theta) / n, 1e-300)
        sse_v = yy_v - 2.0 * theta @ rhs_v[cols] + theta @ gram_v[np.ix_(cols, cols)] @ theta
        k = len(cols)
        structures.append((a, b, d))
        npar.append(k)
        loss.append(max(float(sse_v) / n_v, 0.0))
        aic.append(n * np.log(v_est) + 2 * k)
        mdl.append(n * np.log(v_est) + k * np.log(n))
    if not structures:
        raise ParameterError("no structure of the grid could be estimated")
    loss_a = np.asarray(loss)
    fit = 100.0 * (1.0 - np.sqrt(loss_a / var_v)) if var_v > 0 else np.full(loss_a.size, np.nan)
    aic_a, mdl_a = np.asarray(aic), np.asarray(mdl)
    return StructureSearch(structures, np.asarray(npar), loss_a, loss_a / var_v, fit, aic_a,
                           mdl_a, structures[int(np.argmin(loss_a))],
                           structures[int(np.argmin(aic_a))], structures[int(np.argmin(mdl_a))])


def _prewhiten(x: FloatArray, order: int = 10) -> FloatArray:
    """Residual of an AR(order) fit of ``x`` (least squares)."""
    n = x.size
    if n <= 2 * order:
        return x - x.mean()
    xc = x - x.mean()
    phi = np.column_stack([xc[order - i: n - i] for i in range(1, order + 1)])
    coef, *_ = np.linalg.lstsq(phi, xc[order:], rcond=None)
    return np.r_[np.zeros(order), xc[order:] - phi @ coef]


def estimate_delay(u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike],
                   na: int = 2, nb: int = 2, max_delay: int = 10) -> tuple[NDArray[np.int64],
                                                                          NDArray[np.int64]]:
    """One delay per input, as MATLAB's delayest.

    For each input, the delay nk whose ARX(na, nb, nk) (the other inputs at their own best
    delays, found in turn) has the least loss — of delays whose loss is within 5/N of the
    least (an earlier window that only adds a lag with no effect), the largest; cross-checked
    by the peak of the cross-correlation of prewhitened input and output.

    Parameters
    ----------
    u, y : arrays or lists of segments
        Inputs (n_samples, n_inputs) and output.
    na, nb : int
        Orders of the ARX used to compare delays.
    max_delay : int
        Largest delay tried. [samples]

    Returns
    -------
    nk : int array, one per input
        The ARX-loss delays.
    nk_correlation : int array, one per input
        The cross-correlation delays (for the cross-check).
    """
    segs = as_segments(u, y)
    n_inputs = segs[0][0].shape[1]
    nk = np.ones(n_inputs, dtype=np.int64)
    for _ in range(2):  # two passes: each input's delay given the others'
        for j in range(n_inputs):
            grid = []
            for k in range(max_delay + 1):
                trial = nk.copy()
                trial[j] = k
                grid.append(tuple(int(v) for v in trial))
            search = arx_structure_search(segs_u(segs), segs_y(segs), na=[na], nb=[nb],
                                          nk=grid)
            rows = sum(max(y.size - max_delay - nb, 0) for _, y in segs)
            close = search.loss <= search.loss.min() * (1.0 + 5.0 / max(rows, 1))
            nk[j] = max(search.structures[i][2][j] for i in np.flatnonzero(close))
    corr_nk = np.zeros(n_inputs, dtype=np.int64)
    for j in range(n_inputs):
        score = np.zeros(max_delay + 1)
        for ui, yi in segs:
            a, b = _prewhiten(ui[:, j]), _prewhiten(yi)
            for k in range(max_delay + 1):
                if yi.size > k + 10:
                    score[k] += abs(float(a[: a.size - k] @ b[k:]))
        corr_nk[j] = int(np.argmax(score))
    return nk, corr_nk


def segs_u(segs: Segments) -> list[FloatArray]:
    """The inputs of a list of segments."""
    return [u for u, _ in segs]


def segs_y(segs: Segments) -> list[FloatArray]:
    """The outputs of a list of segments."""
    return [y for _, y in segs]
