"""A feed-forward network on tapped delay lines (thesis eq. 3.22–3.27): hidden layers with
tanh, sigmoid, ReLU or linear activations (eq. 3.23–3.26), a linear output, all weights in one
flat vector θ (the order MATLAB's getwb uses per layer: weights row by row, then biases).
Optionally each hidden layer ends in linear neurons (``n_linear``), which give the network a
linear term beside its nonlinear part (MATLAB idSigmoidNetwork's ``LinearFcn``).

The Jacobian of the outputs with respect to θ is analytic and vectorized over samples
(back-propagation of the output's sensitivity through each layer), as LM needs it.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from o2diag.exceptions import ParameterError

__all__ = ["ACTIVATIONS", "LayerState", "Network", "blas_threads", "nguyen_widrow"]

FloatArray = NDArray[np.float64]
ACTIVATIONS = ("tanh", "sigmoid", "relu", "linear")


def _act(name: str, z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Activation and its derivative with respect to z."""
    if name == "tanh":
        a = np.tanh(z)
        return a, 1.0 - a * a
    if name == "sigmoid":
        a = 1.0 / (1.0 + np.exp(-z))
        return a, a * (1.0 - a)
    if name == "relu":
        return np.maximum(z, 0.0), (z > 0).astype(np.float64)
    return z, np.ones_like(z)


@njit(cache=True, boundscheck=False, nogil=True)
def _outer_columns(jac, pos, inp, delta, r0, r1):  # type: ignore[no-untyped-def]
    """One layer's columns of the Jacobian on rows r0..r1−1, column by column (Fortran
    order): jac[:, pos + j·n_in + k] = delta[:, j] · inp[:, k] (weights), then
    jac[:, pos + n_out·n_in + j] = delta[:, j] (biases). Releases the GIL, so that row blocks
    fill in parallel threads."""
    n_in = inp.shape[1]
    n_out = delta.shape[1]
    for j in range(n_out):
        for k in range(n_in):
            c = pos + j * n_in + k
            for r in range(r0, r1):
                jac[r, c] = delta[r, j] * inp[r, k]
        c = pos + n_out * n_in + j
        for r in range(r0, r1):
            jac[r, c] = delta[r, j]


def blas_threads() -> int:
    """How many threads NumPy's BLAS uses now (1 inside a task pinned by
    :func:`o2diag._parallel.map_tasks`): the trainers fill the Jacobian with as many."""
    from threadpoolctl import threadpool_info

    counts = [int(lib["num_threads"]) for lib in threadpool_info()
              if lib.get("user_api") == "blas"]
    return max(1, min(counts)) if counts else 1


@dataclass(frozen=True)
class LayerState:
    """A forward pass kept for the Jacobian at the same weights: each layer's input in
    Fortran order (the last entry is the output layer's value) and the activations'
    derivatives."""

    theta: FloatArray
    layers: list[tuple[FloatArray, FloatArray]]
    acts: list[FloatArray]
    ders: list[FloatArray]

    @property
    def output(self) -> FloatArray:
        """The network's outputs, shape (n_samples,)."""
        out: FloatArray = self.acts[-1][:, 0]
        return out


class Network:
    """Layer sizes and activations; the weights live outside, in a flat θ.

    Parameters
    ----------
    n_inputs : int
        Length of the regressor (all tapped delays).
    hidden : tuple of int
        Neurons per hidden layer.
    activation : str
        One of :data:`ACTIVATIONS` for every hidden layer.
    n_linear : int
        Linear neurons added to each hidden layer (after the ``hidden`` ones): with one, the
        network holds a linear function of its regressors beside the nonlinear part, as
        MATLAB's ``idSigmoidNetwork`` does with its linear term (``LinearFcn``); a layer's
        linear neuron passes the previous one's on. 0: a plain network.
    """

    def __init__(self, n_inputs: int, hidden: tuple[int, ...], activation: str = "tanh",
                 n_linear: int = 0):
        if activation not in ACTIVATIONS:
            raise ParameterError(f"activation {activation!r} must be one of "
                                 f"{', '.join(ACTIVATIONS)}")
        if n_inputs < 1 or any(h < 1 for h in hidden):
            raise ParameterError(f"layer sizes must be ≥ 1, got {n_inputs} inputs, hidden "
                                 f"{hidden}")
        if n_linear < 0:
            raise ParameterError(f"n_linear must be ≥ 0, got {n_linear}")
        self.sizes = (n_inputs, *(h + n_linear for h in hidden), 1)
        self.activation = activation
        self.n_linear = int(n_linear)

    def _activate(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """A hidden layer's activations and derivatives (its last ``n_linear`` columns
        linear)."""
        a, d = _act(self.activation, z)
        if self.n_linear and self.activation != "linear":
            a[:, -self.n_linear:] = z[:, -self.n_linear:]
            d[:, -self.n_linear:] = 1.0
        return a, d

    @property
    def n_parameters(self) -> int:
        """Length of θ."""
        return sum((a + 1) * b for a, b in zip(self.sizes[:-1], self.sizes[1:], strict=True))

    def unpack(self, theta: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
        """(W, b) per layer from θ; W has shape (outputs, inputs).

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        """
        if theta.shape != (self.n_parameters,):
            raise ParameterError(f"θ has shape {theta.shape}, the network "
                                 f"({self.n_parameters},)")
        layers, pos = [], 0
        for a, b in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            w = theta[pos: pos + a * b].reshape(b, a)
            pos += a * b
            layers.append((w, theta[pos: pos + b]))
            pos += b
        return layers

    def forward(self, theta: FloatArray, x: FloatArray) -> FloatArray:
        """Outputs of the network.

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors.
        """
        a = x
        layers = self.unpack(theta)
        for i, (w, b) in enumerate(layers):
            z = a @ w.T + b
            a = z if i == len(layers) - 1 else self._activate(z)[0]
        return a[:, 0]

    def jacobian(self, theta: FloatArray, x: FloatArray, out: FloatArray | None = None,
                 state: LayerState | None = None, threads: int = 1
                 ) -> tuple[FloatArray, FloatArray]:
        """Outputs and their Jacobian d output / d θ, shape (n_samples, n_parameters).

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors.
        out : array, shape (n_samples, n_parameters), Fortran order, optional
            Where to write the Jacobian. A trainer passes the same buffer every epoch: a
            fresh 50,000 × 329 array costs more in first-touch page faults than filling it.
        state : LayerState, optional
            The forward pass at these weights, if one was made already (LM evaluates every
            trial step; the accepted one's pass serves the next epoch's Jacobian).
        threads : int
            Threads filling the Jacobian, row blocks each (see :func:`blas_threads`).
        """
        y, jac, _ = self._jacobians(theta, x, out, state, threads, with_inputs=False)
        return y, jac

    def layer_state(self, theta: FloatArray, x: FloatArray) -> LayerState:
        """The forward pass with what the Jacobian needs of it.

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors (Fortran order saves a copy).
        """
        layers = self.unpack(theta)
        a = np.asfortranarray(x)
        acts, ders = [a], []
        for i, (w, b) in enumerate(layers):
            z = a @ w.T + b
            if i == len(layers) - 1:
                a = z
            else:
                a, d = self._activate(z)
                ders.append(d)
            acts.append(np.asfortranarray(a))
        return LayerState(theta, layers, acts, ders)

    def jacobians(self, theta: FloatArray, x: FloatArray, out: FloatArray | None = None
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Outputs, d output / d θ and d output / d x (the regressors), the latter for the
        dynamic derivatives of closed-loop training.

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors.
        out : array, shape (n_samples, n_parameters), Fortran order, optional
            Where to write d output / d θ (see :meth:`jacobian`).
        """
        y, jac, dx = self._jacobians(theta, x, out, None, 1, with_inputs=True)
        assert dx is not None
        return y, jac, dx

    def _jacobians(self, theta: FloatArray, x: FloatArray, out: FloatArray | None,
                   state: LayerState | None, threads: int, with_inputs: bool
                   ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        if state is None or state.theta is not theta or state.acts[0].shape != x.shape:
            state = self.layer_state(theta, x)
        layers, acts, ders = state.layers, state.acts, state.ders
        n = x.shape[0]
        # column-major: each parameter's column is contiguous, written in place from the
        # column-major layer inputs, and BLAS forms JᵀJ from it without a copy
        shape = (n, self.n_parameters)
        if out is None:
            jac = np.empty(shape, order="F")
        elif out.shape != shape or not out.flags.f_contiguous:
            raise ParameterError(f"Jacobian buffer has shape {out.shape}, expected {shape} "
                                 "in Fortran order")
        else:
            jac = out
        ends = np.cumsum([(a + 1) * b for a, b in zip(self.sizes[:-1], self.sizes[1:],
                                                      strict=True)])
        deltas = [np.ones((n, 1), order="F")]  # d output / d z, from the output layer down
        for i in range(len(layers) - 1, 0, -1):
            deltas.append(np.asfortranarray((deltas[-1] @ layers[i][0]) * ders[i - 1]))
        deltas.reverse()
        starts = [int(ends[i]) - (w.shape[1] + 1) * w.shape[0]
                  for i, (w, _) in enumerate(layers)]

        def fill(r0: int, r1: int) -> None:
            # d output / d W[j, k] = delta_j · inp_k ; d output / d b_j = delta_j
            for i in range(len(layers)):
                _outer_columns(jac, starts[i], acts[i], deltas[i], r0, r1)

        bounds = np.linspace(0, n, max(1, min(threads, n // 1000 + 1)) + 1).astype(int)
        workers = [threading.Thread(target=fill, args=(int(a), int(b)))
                   for a, b in itertools.pairwise(bounds[1:])]
        for w in workers:
            w.start()
        fill(int(bounds[0]), int(bounds[1]))
        for w in workers:
            w.join()
        dx = deltas[0] @ layers[0][0] if with_inputs else None
        return state.output, jac, dx

    def gradient(self, theta: FloatArray, x: FloatArray, t: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
        """Outputs and Jᵀe with e = t − output, by back-propagation of e (no Jacobian is
        formed: what gradient trainers need, at the cost of a few matrix products).

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors.
        t : array, shape (n_samples,)
            Targets.
        """
        state = self.layer_state(theta, x)
        layers, acts, ders = state.layers, state.acts, state.ders
        y = state.output
        delta = (t - y)[:, None]  # e · d output / d z, per layer
        parts: list[FloatArray] = []
        for i in range(len(layers) - 1, -1, -1):
            w, _ = layers[i]
            parts[:0] = [(delta.T @ acts[i]).ravel(), delta.sum(axis=0)]
            if i > 0:
                delta = (delta @ w) * ders[i - 1]
        return y, np.concatenate(parts)


def nguyen_widrow(network: Network, rng: np.random.Generator) -> FloatArray:
    """Initial θ by Nguyen and Widrow (1990), as MATLAB's initnw: each hidden layer's weight
    rows scaled to magnitude 0.7 · S^(1/R) and biases spread over the active region (inputs
    assumed in [−1, 1]); the output layer small and random.

    Parameters
    ----------
    network : Network
        Layer sizes.
    rng : numpy Generator
        Source of randomness (the estimator's random_state).
    """
    parts = []
    sizes = network.sizes
    for i, (r, s) in enumerate(itertools.pairwise(sizes)):
        if i == len(sizes) - 2:
            parts += [rng.uniform(-0.5, 0.5, s * r), rng.uniform(-0.5, 0.5, s)]
            continue
        m = network.n_linear
        s -= m  # the nonlinear neurons; linear ones start small and unbiased
        beta = 0.7 * s ** (1.0 / r)
        w = rng.uniform(-1.0, 1.0, (s, r))
        w = beta * w / np.linalg.norm(w, axis=1, keepdims=True)
        b = beta * np.linspace(-1.0, 1.0, s) * np.sign(w[:, 0]) if s > 1 else \
            rng.uniform(-beta, beta, 1)
        if m:
            w = np.vstack([w, rng.uniform(-0.5, 0.5, (m, r)) / np.sqrt(r)])
            b = np.concatenate([b, np.zeros(m)])
        parts += [w.ravel(), b]
    return np.concatenate(parts)
