"""Shared basics of the identification stage: input data as segments, the lagged-regressor
builder, and the one free-run recursion (one of each serves ARX, impulse response and, later,
NARX)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from o2diag.exceptions import ParameterError

FloatArray = NDArray[np.float64]
Segments = list[tuple[FloatArray, FloatArray]]


def as_segments(u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike] | None
                = None) -> Segments:
    """Normalise input data to a list of (u (n, n_inputs), y (n,)) segments.

    ``u`` may be one array (n,) or (n, n_inputs), or a list of such arrays (one per segment,
    as MATLAB's ``merge(iddata)``); ``y`` likewise, or None (zeros are used).
    """
    multi = isinstance(u, list | tuple)
    us: list[Any] = list(u) if multi else [u]  # type: ignore[arg-type]
    ys: list[Any]
    if y is None:
        ys = [None] * len(us)
    else:
        ys = list(y) if isinstance(y, list | tuple) else [y]
    if len(us) != len(ys):
        raise ParameterError(f"{len(us)} input segment(s) but {len(ys)} output segment(s)")
    out: Segments = []
    width = None
    for i, (ui, yi) in enumerate(zip(us, ys, strict=True)):
        ua = np.asarray(ui, dtype=np.float64)
        if ua.ndim == 1:
            ua = ua[:, None]
        if ua.ndim != 2:
            raise ParameterError(f"segment {i}: u must have shape (n_samples, n_inputs), got "
                                 f"{ua.shape}")
        ya = np.zeros(ua.shape[0]) if yi is None else np.asarray(yi, dtype=np.float64)
        if ya.ndim != 1 or ya.shape[0] != ua.shape[0]:
            raise ParameterError(f"segment {i}: y must have shape ({ua.shape[0]},), got "
                                 f"{ya.shape}")
        if width is None:
            width = ua.shape[1]
        elif ua.shape[1] != width:
            raise ParameterError(f"segment {i} has {ua.shape[1]} inputs, segment 0 {width}")
        if not (np.all(np.isfinite(ua)) and np.all(np.isfinite(ya))):
            raise ParameterError(f"segment {i} holds NaN or inf; split it into segments")
        out.append((ua, ya))
    return out


def per_input(value: int | Sequence[int], n_inputs: int, name: str) -> NDArray[np.int64]:
    """An int for every input, or one per input; validated ≥ 0."""
    arr = np.full(n_inputs, value, dtype=np.int64) if np.isscalar(value) else \
        np.asarray(value, dtype=np.int64)
    if arr.shape != (n_inputs,):
        raise ParameterError(f"{name} must be an int or {n_inputs} ints (one per input), got "
                             f"{value!r}")
    if np.any(arr < 0):
        raise ParameterError(f"{name} = {value!r} must be ≥ 0")
    return arr


def tapped_delays(u: FloatArray, y: FloatArray, output_lags: Sequence[int],
                  input_lags: Sequence[Sequence[int]]) -> tuple[FloatArray, FloatArray]:
    """The lagged-regressor builder shared by ARX, impulse response and NARX.

    Row t holds [y(t − l) for l in output_lags, then u_j(t − l) for l in input_lags[j] for
    each input j]; rows start where every lag lies inside the segment (no lag crosses its
    start).

    Returns
    -------
    phi : array, shape (n_rows, len(output_lags) + Σ len(input_lags[j]))
    target : array, shape (n_rows,)
        y at the rows' instants.
    """
    lags = list(output_lags) + [lag for lj in input_lags for lag in lj]
    start = max([*lags, 0])
    n = y.size
    rows = n - start
    width = len(lags)
    if rows <= 0:
        return np.empty((0, width)), np.empty(0)
    cols = [y[start - lag: n - lag] for lag in output_lags]
    for j, lj in enumerate(input_lags):
        cols += [u[start - lag: n - lag, j] for lag in lj]
    phi = np.column_stack(cols) if cols else np.empty((rows, 0))
    return phi, y[start:]


def lagged_regressors(u: FloatArray, y: FloatArray, na: int, nb: NDArray[np.int64],
                      nk: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
    """The ARX regression of one segment (thesis eq. 3.20–3.21): [−y(t−1) … −y(t−na),
    u_1(t−nk_1) … u_1(t−nk_1−nb_1+1), …], by :func:`tapped_delays`."""
    input_lags = [list(range(int(k), int(k) + int(b))) for k, b in zip(nk, nb, strict=True)]
    phi, target = tapped_delays(u, y, list(range(1, na + 1)), input_lags)
    phi[:, :na] *= -1.0
    return phi, target


def fit_percent(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Fit as MATLAB's ``compare``: 100 · (1 − ‖y − ŷ‖ / ‖y − mean(y)‖) [%] (DESIGN.md §2.4).

    Parameters
    ----------
    y : array
        Measured output.
    y_hat : array
        Simulated or predicted output, same shape.

    Examples
    --------
    >>> fit_percent([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    100.0
    >>> fit_percent([1.0, 2.0, 3.0], [2.0, 2.0, 2.0])
    0.0
    """
    a, b = _pair(y, y_hat, "fit_percent")
    denom = float(np.linalg.norm(a - a.mean()))
    if denom == 0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(a - b) / denom))


def rms_error(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Root-mean-square error, in the output's unit (as benchmark tables report).

    Parameters
    ----------
    y : array
        Measured output.
    y_hat : array
        Simulated or predicted output, same shape.
    """
    a, b = _pair(y, y_hat, "rms_error")
    return float(np.sqrt(np.mean((a - b) ** 2)))


def _pair(y: ArrayLike, y_hat: ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    a, b = np.asarray(y, dtype=np.float64).ravel(), np.asarray(y_hat, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ParameterError(f"{name}: y has {a.shape}, y_hat {b.shape}")
    return a, b
