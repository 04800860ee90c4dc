"""The closed-loop (parallel) recursion of a NARX network, compiled: each step feeds the
network its own past outputs (DESIGN.md §2.5, thesis Figs 5.2–5.3)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ACTIVATION_CODES = {"tanh": 0, "sigmoid": 1, "relu": 2, "linear": 3}


@njit(cache=True, fastmath=True)
def _tanh(z: float) -> float:
    """tanh through one exp: about twice as fast as libm's tanh, exact to rounding."""
    if z > 19.0:
        return 1.0
    if z < -19.0:
        return -1.0
    e = math.exp(2.0 * z)
    return (e - 1.0) / (e + 1.0)


@njit(cache=True)
def _activate(z: float, code: int) -> float:
    if code == 0:
        return math.tanh(z)
    if code == 1:
        return 1.0 / (1.0 + math.exp(-z))
    if code == 2:
        return z if z > 0.0 else 0.0
    return z


@njit(cache=True, fastmath=True, boundscheck=False)
def simulate_closed(theta, sizes, code, u, y_init, output_lags, input_lags,  # type: ignore[no-untyped-def]
                    input_offsets, lo, hi, n_linear=0):
    """Simulate one segment on the scaled scale.

    ``u`` (n, n_inputs) scaled inputs; ``y_init`` the first ``max_lag`` scaled outputs;
    ``input_lags`` all inputs' lags concatenated, input j's at
    ``input_offsets[j]:input_offsets[j + 1]``; the network sees the fed-back output taps
    bounded to [``lo``, ``hi``] (``NARX.regressor_bounds``); each hidden layer's last
    ``n_linear`` neurons are linear (:class:`o2diag.narx.network.Network`).
    """
    n = u.shape[0]
    n_layers = sizes.size - 1
    max_width = 0
    for i in range(sizes.size):
        max_width = max(max_width, sizes[i])
    y = np.empty(n)
    start = y_init.size
    for t in range(min(start, n)):
        y[t] = y_init[t]
    a = np.empty(max_width)
    b = np.empty(max_width)
    for t in range(start, n):
        k = 0
        for lag in output_lags:
            a[k] = min(max(y[t - lag], lo), hi)
            k += 1
        for j in range(input_offsets.size - 1):
            for q in range(input_offsets[j], input_offsets[j + 1]):
                a[k] = u[t - input_lags[q], j]
                k += 1
        pos = 0
        for layer in range(n_layers):
            n_in = sizes[layer]
            n_out = sizes[layer + 1]
            bias = pos + n_in * n_out
            last = layer == n_layers - 1
            for o in range(n_out):
                z = theta[bias + o]
                row = pos + o * n_in
                for i in range(n_in):
                    z += theta[row + i] * a[i]
                b[o] = z
            if not last:
                if code == 0:
                    for o in range(n_out - n_linear):
                        b[o] = math.tanh(b[o])
                else:
                    for o in range(n_out - n_linear):
                        b[o] = _activate(b[o], code)
            pos = bias + n_out
            for o in range(n_out):
                a[o] = b[o]
        y[t] = a[0]
    return y


@njit(cache=True)
def recurrent_jacobian(direct, feedback, output_lags, offset):  # type: ignore[no-untyped-def]
    """Dynamic derivatives through the recursion (real-time recurrent learning).

    ``direct`` (n_rows, n_par): d f / d θ at each simulated step; ``feedback`` (n_rows,
    n_output_lags): d f / d ŷ(t − l); row r is step ``offset + r`` of the segment, earlier
    steps are the measured initial window (zero sensitivity). Returns d ŷ / d θ per row.
    """
    n_rows, n_par = direct.shape
    total = direct.copy()
    for r in range(n_rows):
        for q in range(output_lags.size):
            back = r - output_lags[q]
            if back >= 0:
                g = feedback[r, q]
                for p in range(n_par):
                    total[r, p] += g * total[back, p]
    return total


@njit(cache=True, fastmath=True, boundscheck=False)
def simulate_closed_pre(theta, sizes, code, pre, y_init, output_lags, lo, hi,  # type: ignore[no-untyped-def]
                        n_linear=0):
    """As :func:`simulate_closed`, with the first layer's input part precomputed.

    ``pre`` (n − max_lag, h1): W1[:, inputs] · u-taps + b1 for every simulated step (it does
    not depend on the feedback, so BLAS computes it for all steps at once); the loop adds
    only the feedback taps, bounded to [``lo``, ``hi``], then runs the remaining layers.
    Returns the whole output.
    """
    n_lag = output_lags.size
    start = y_init.size
    n = start + pre.shape[0]
    n_layers = sizes.size - 1
    n_in0 = sizes[0]
    h1 = sizes[1]
    max_width = 0
    for i in range(sizes.size):
        max_width = max(max_width, sizes[i])
    y = np.empty(n)
    for t in range(start):
        y[t] = y_init[t]
    a = np.empty(max_width)
    b = np.empty(max_width)
    pos1 = n_in0 * h1 + h1  # end of layer 1 in θ
    for r in range(pre.shape[0]):
        t = start + r
        for o in range(h1):
            z = pre[r, o]
            row = o * n_in0
            for q in range(n_lag):
                z += theta[row + q] * min(max(y[t - output_lags[q]], lo), hi)
            if o >= h1 - n_linear:
                a[o] = z
            else:
                a[o] = _tanh(z) if code == 0 else _activate(z, code)
        if n_layers == 1:
            y[t] = pre[r, 0]  # no hidden layer is not a configuration o2diag builds
            continue
        pos = pos1
        for layer in range(1, n_layers):
            n_in = sizes[layer]
            n_out = sizes[layer + 1]
            bias = pos + n_in * n_out
            for o in range(n_out):
                z = theta[bias + o]
                row = pos + o * n_in
                for i in range(n_in):
                    z += theta[row + i] * a[i]
                b[o] = z
            if layer < n_layers - 1:
                for o in range(n_out - n_linear):
                    b[o] = _tanh(b[o]) if code == 0 else _activate(b[o], code)
            for o in range(n_out):
                a[o] = b[o]
            pos = bias + n_out
        y[t] = a[0]
    return y
