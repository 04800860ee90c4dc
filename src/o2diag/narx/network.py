"""A feed-forward network on tapped delay lines (thesis eq. 3.22–3.27): hidden layers with
tanh, sigmoid, ReLU or linear activations (eq. 3.23–3.26), a linear output, all weights in one
flat vector θ (the order MATLAB's getwb uses per layer: weights row by row, then biases).

The Jacobian of the outputs with respect to θ is analytic and vectorized over samples
(back-propagation of the output's sensitivity through each layer), as LM needs it.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ParameterError

__all__ = ["ACTIVATIONS", "Network", "nguyen_widrow"]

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
    """

    def __init__(self, n_inputs: int, hidden: tuple[int, ...], activation: str = "tanh"):
        if activation not in ACTIVATIONS:
            raise ParameterError(f"activation {activation!r} must be one of "
                                 f"{', '.join(ACTIVATIONS)}")
        if n_inputs < 1 or any(h < 1 for h in hidden):
            raise ParameterError(f"layer sizes must be ≥ 1, got {n_inputs} inputs, hidden "
                                 f"{hidden}")
        self.sizes = (n_inputs, *hidden, 1)
        self.activation = activation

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
            a = z if i == len(layers) - 1 else _act(self.activation, z)[0]
        return a[:, 0]

    def jacobian(self, theta: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Outputs and their Jacobian d output / d θ, shape (n_samples, n_parameters).

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors.
        """
        y, jac, _ = self.jacobians(theta, x)
        return y, jac

    def jacobians(self, theta: FloatArray, x: FloatArray
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Outputs, d output / d θ and d output / d x (the regressors), the latter for the
        dynamic derivatives of closed-loop training.

        Parameters
        ----------
        theta : array, shape (n_parameters,)
            The flat weights.
        x : array, shape (n_samples, n_inputs)
            Regressors.
        """
        layers = self.unpack(theta)
        acts, ders = [x], []
        a = x
        for i, (w, b) in enumerate(layers):
            z = a @ w.T + b
            if i == len(layers) - 1:
                a = z
            else:
                a, d = _act(self.activation, z)
                ders.append(d)
            acts.append(a)
        n = x.shape[0]
        # column-major: each parameter's column is contiguous, written in place, and
        # BLAS forms JᵀJ from it without a copy
        jac = np.empty((n, self.n_parameters), order="F")
        ends = np.cumsum([(a + 1) * b for a, b in zip(self.sizes[:-1], self.sizes[1:],
                                                      strict=True)])
        delta = np.ones((n, 1))  # d output / d z of the output layer
        for i in range(len(layers) - 1, -1, -1):
            w, _ = layers[i]
            inp = acts[i]
            n_out, n_in = w.shape
            pos = int(ends[i]) - (n_in + 1) * n_out
            # d output / d W[j, k] = delta_j · inp_k ; d output / d b_j = delta_j
            for j in range(n_out):
                np.multiply(inp, delta[:, j:j + 1], out=jac[:, pos + j * n_in: pos + (j + 1)
                                                            * n_in])
            jac[:, pos + n_out * n_in: pos + n_out * (n_in + 1)] = delta
            if i > 0:
                delta = (delta @ w) * ders[i - 1]
        return acts[-1][:, 0], jac, delta @ layers[0][0]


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
        beta = 0.7 * s ** (1.0 / r)
        w = rng.uniform(-1.0, 1.0, (s, r))
        w = beta * w / np.linalg.norm(w, axis=1, keepdims=True)
        b = beta * np.linspace(-1.0, 1.0, s) * np.sign(w[:, 0]) if s > 1 else \
            rng.uniform(-beta, beta, 1)
        parts += [w.ravel(), b]
    return np.concatenate(parts)
