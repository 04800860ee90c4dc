"""What every linear model offers: simulation (infinite horizon) with zero or estimated initial
conditions, k-step prediction, poles and stability, scikit-learn style parameters."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter

from o2diag._estimator import ParamsMixin
from o2diag.exceptions import ParameterError
from o2diag.ident._data import FloatArray, as_segments

__all__ = ["LinearModel", "check_initial"]


def check_initial(initial: str, y: object) -> None:
    """Validate ``simulate``'s ``initial`` argument against the data given.

    Parameters
    ----------
    initial : str
        ``"zero"`` or ``"estimate"``.
    y : object
        The measured output, or None.
    """
    if initial not in ("zero", "estimate"):
        raise ParameterError(f"initial {initial!r} must be 'zero' or 'estimate'")
    if initial == "estimate" and y is None:
        raise ParameterError("initial='estimate' needs the measured output y")


class LinearModel(ParamsMixin):
    """Base of the polynomial models (ARX, FIR): A(q) y = Σ B_i(q) u_i + e.

    Subclasses provide ``_polynomials()`` → (a, b) with ``a`` = [1, a1, …] and ``b`` of shape
    (n_inputs, n_b) including the leading zeros of the delays.
    """

    # --- model ------------------------------------------------------------------------------
    def _polynomials(self) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def poles_(self) -> NDArray[Any]:
        """Roots of A (the discrete-time poles), complex."""
        a, _ = self._polynomials()
        return np.roots(a) if a.size > 1 else np.empty(0, dtype=complex)

    @property
    def is_stable_(self) -> bool:
        """True when every pole lies strictly inside the unit circle."""
        return bool(np.all(np.abs(self.poles_) < 1.0))

    def _forced(self, u: FloatArray) -> FloatArray:
        a, b = self._polynomials()
        if u.shape[1] != b.shape[0]:
            raise ParameterError(f"u has {u.shape[1]} inputs, the model {b.shape[0]}")
        out = np.zeros(u.shape[0])
        for j in range(b.shape[0]):
            out += lfilter(b[j], a, u[:, j])
        return out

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
            ``"zero"`` (rest before the first sample) or ``"estimate"`` (initial conditions
            fitted by least squares to ``y``, as MATLAB's compare does by default).

        Returns
        -------
        array, or a list of arrays for a list of segments
        """
        check_initial(initial, y)
        segs = as_segments(u, y)
        _a, _ = self._polynomials()
        outs = []
        for ui, yi in segs:
            sim = self._forced(ui)
            if initial == "estimate":
                basis = self._free_responses(ui.shape[0])
                if basis.shape[1]:
                    coef, *_ = np.linalg.lstsq(basis, yi - sim, rcond=None)
                    sim = sim + basis @ coef
            outs.append(sim)
        return outs if isinstance(u, list | tuple) else outs[0]

    def _free_responses(self, n: int) -> FloatArray:
        """Every output the unknown past (outputs and inputs before the first sample) can
        cause: the na modes of 1/A, and 1/A's responses to impulses in the first samples
        that the input polynomials' memory reaches."""
        a, b = self._polynomials()
        na = a.size - 1
        extra = b.shape[1] - 1  # samples whose inputs reach before the start
        cols = [lfilter([1.0], a, np.zeros(n), zi=np.eye(na)[k])[0] for k in range(na)]
        for t in range(min(extra, n)):
            impulse = np.zeros(n)
            impulse[t] = 1.0
            cols.append(lfilter([1.0], a, impulse))
        return np.column_stack(cols) if cols else np.empty((n, 0))

    def predict(self, u: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike],
                horizon: int = 1) -> FloatArray | list[FloatArray]:
        """k-step-ahead prediction: ŷ(t | measured y up to t − k).

        Parameters
        ----------
        u : array (n_samples, n_inputs), or a list of them (segments)
            Inputs.
        y : array, or a list
            Measured output.
        horizon : int
            k ≥ 1; the first samples of each segment, without k past outputs, use what is
            there.

        Returns
        -------
        array, or a list of arrays for a list of segments
        """
        if not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ParameterError(f"horizon {horizon!r} must be an int ≥ 1")
        a, _ = self._polynomials()
        outs = []
        for ui, yi in as_segments(u, y):
            forced_b = self._input_part(ui)
            levels = [yi]  # levels[m](t): prediction of y(t) from measurements up to t − m
            for m in range(1, horizon + 1):
                pm = forced_b.copy()
                for i in range(1, a.size):
                    src = levels[max(m - i, 0)]
                    pm[i:] -= a[i] * src[:-i]
                levels.append(pm)
            outs.append(levels[horizon])
        return outs if isinstance(u, list | tuple) else outs[0]

    def _input_part(self, u: FloatArray) -> FloatArray:
        _, b = self._polynomials()
        out = np.zeros(u.shape[0])
        for j in range(b.shape[0]):
            out += lfilter(b[j], [1.0], u[:, j])
        return out
