"""Healthy references of the monitor's directional statistics: what a healthy sensor's answer
looks like, so that each answer becomes an extra dead time e and a time-constant factor f.

- :class:`TransitionReference`: the answer to fuel cut-offs, or to an active test's set-point
  steps (dead time and time constant as straight lines in 1000 / engine speed).
- :class:`ModelReference`: the healthy trips' fault-parameter estimates through the
  healthy-sensor model (:mod:`o2diag.monitor.estimation`), whose centre is the model's own
  bias.

Both give :class:`AnswerWindow` objects: one evaluated answer (a cut-off edge, or a stretch of
a trip seen through the model) per direction, judged by the same thresholds machinery.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ParameterError
from o2diag.monitor.config import (
    LINE_MIN_EVENTS,
    LINE_MIN_SPREAD,
    MAD_TO_SD,
    REFERENCE_MIN_EVENTS,
    SPEED_MARGIN,
)
from o2diag.monitor.transitions import LEAN_TO_RICH, RICH_TO_LEAN, Transition

__all__ = ["DIRECTIONS", "AnswerWindow", "ModelEstimate", "ModelReference",
           "TransitionReference", "TransitionWindow", "detect_factor", "tau_factor"]

DIRECTIONS = (RICH_TO_LEAN, LEAN_TO_RICH)


@dataclass(frozen=True)
class AnswerWindow:
    """One evaluated answer against the healthy reference.

    Attributes
    ----------
    index : position among the trip's transitions (or model stretches)
    direction : ``"rich_to_lean"`` or ``"lean_to_rich"``
    time : the fuel cut-off edge, or the end of the stretch seen through the model [s]
    extra_delay : e, the extra dead time against the healthy reference [s]
    tau_factor : f, the time-constant factor against the healthy reference [-]
    source : ``"transitions"`` (a fuel cut-off answer), ``"active"`` (an answer to an active
        test's set-point step) or ``"model"``
    tau_scale : what one unit of k − 1 against the nominal sensor adds to f here,
        τ_nom / max(τ_ref, τ_nom) (:func:`tau_factor`); 1 for the model's k̂ [-]
    """

    index: int
    direction: str
    time: float
    extra_delay: float
    tau_factor: float
    source: str = "transitions"
    tau_scale: float = 1.0


def tau_factor(time_constant: float, reference: float, tau_nominal: float) -> float:
    """The time-constant factor of one answer against the healthy reference at its speed,

        f = 1 + (τ − τ_ref) / max(τ_ref, τ_nom).

    Where the healthy answer's τ_ref is at least the nominal sensor's, f is the ratio
    τ / τ_ref: an aged sensor whose own time constant is k ≤ 1.5 times a healthy one's reads
    f ≤ k, whatever the sensor's nominal τ, the exhaust's own mixing lag in τ_ref
    (τ = M + k·τ_s against τ_ref = M + τ_s) and the sensor's slowing at the low exhaust flow
    of an overrun. Where the log cannot resolve τ_ref (a coarse raster, a reading clamped
    close to λ 1), the extra lag is counted in units of τ_nom. A fault of k against the
    nominal sensor then reads 1 + (k − 1)·τ_nom / max(τ_ref, τ_nom): the must-detect level
    the thresholds are placed against (:attr:`AnswerWindow.tau_scale`).

    Parameters
    ----------
    time_constant : float
        The answer's τ. [s]
    reference : float
        τ_ref(n), the healthy reference at the answer's engine speed. [s]
    tau_nominal : float
        τ_nom of the profile. [s]

    Examples
    --------
    >>> round(tau_factor(0.3, 0.2, 0.08), 3), round(tau_factor(0.1, 0.05, 0.08), 3)
    (1.5, 1.625)
    """
    return 1.0 + (time_constant - reference) / max(reference, tau_nominal)


def detect_factor(windows: Sequence[AnswerWindow], direction: str, factor: float) -> float:
    """What a sensor ``factor`` times as slow as the nominal one reads in f, on the typical
    answer of ``direction`` among ``windows``: 1 + (k − 1) · median τ_scale.

    Parameters
    ----------
    windows : sequence of AnswerWindow
        Answers (healthy trips', or one trip's).
    direction : str
        ``"rich_to_lean"`` or ``"lean_to_rich"``.
    factor : float
        k against the nominal sensor. [-]
    """
    scale = [w.tau_scale for w in windows if w.direction == direction]
    return 1.0 + (factor - 1.0) * (float(np.median(scale)) if scale else 1.0)


#: The name of a fuel cut-off answer's window (kept for readers of earlier releases).
TransitionWindow = AnswerWindow


@dataclass
class TransitionReference:
    """The healthy answer per direction: T_d and τ as a + b · (1000 / n).

    Attributes
    ----------
    dead_time, time_constant : per direction, [a, b] [s], [s·rpm/1000]
    speed_range : per direction, the engine speeds of the reference events [rpm]
    n_events : per direction
    """

    dead_time: dict[str, list[float]]
    time_constant: dict[str, list[float]]
    speed_range: dict[str, list[float]]
    n_events: dict[str, int]

    @classmethod
    def fit(cls, transitions: Sequence[Transition], what: str = "fuel cut-offs"
            ) -> TransitionReference:
        """Fit on healthy, evaluable answers.

        Parameters
        ----------
        transitions : sequence of Transition
            From healthy trips.
        what : str
            What they answer, for the error (``"fuel cut-offs"``, ``"set-point steps"``).
        """
        dead: dict[str, list[float]] = {}
        tau: dict[str, list[float]] = {}
        speeds: dict[str, list[float]] = {}
        counts: dict[str, int] = {}
        for d in DIRECTIONS:
            ev = [t for t in transitions if t.direction == d and t.evaluable
                  and t.engine_speed > 0]
            if len(ev) < REFERENCE_MIN_EVENTS:
                raise ParameterError(f"only {len(ev)} evaluable {d.replace('_', '-')} answers "
                                     f"to {what} in the healthy trips; calibration "
                                     f"needs at least {REFERENCE_MIN_EVENTS}")
            x = np.array([1000.0 / t.engine_speed for t in ev])
            dead[d] = _robust_line(x, np.array([t.dead_time for t in ev]))
            tau[d] = _robust_line(x, np.array([t.time_constant for t in ev]))
            n = np.array([t.engine_speed for t in ev])
            speeds[d] = [float(n.min()), float(n.max())]
            counts[d] = len(ev)
        return cls(dead, tau, speeds, counts)

    def windows(self, transitions: Sequence[Transition], tau_nominal: float,
                speed_margin: float = SPEED_MARGIN, source: str = "transitions"
                ) -> list[AnswerWindow]:
        """The evaluable answers inside the reference's speed range, as statistics.

        Parameters
        ----------
        transitions : sequence of Transition
            One trip's answers.
        tau_nominal : float
            τ_nom. [s]
        speed_margin : float
            Relative widening of the speed range. [-]
        source : str
            The rule the windows are for, recorded in each.
        """
        out = []
        for i, t in enumerate(transitions):
            if not t.evaluable:
                continue
            lo, hi = self.speed_range[t.direction]
            if not lo * (1 - speed_margin) <= t.engine_speed <= hi * (1 + speed_margin):
                continue
            x = 1000.0 / t.engine_speed
            a, b = self.dead_time[t.direction]
            c, d = self.time_constant[t.direction]
            tau_ref = c + d * x
            out.append(AnswerWindow(i, t.direction, t.time, t.dead_time - (a + b * x),
                                    tau_factor(t.time_constant, tau_ref, tau_nominal), source,
                                    tau_nominal / max(tau_ref, tau_nominal)))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"dead_time": self.dead_time, "time_constant": self.time_constant,
                "speed_range": self.speed_range, "n_events": self.n_events,
                "model": "a + b * (1000 / engine_speed)"}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TransitionReference:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`.
        """
        return cls({k: [float(v) for v in c] for k, c in data["dead_time"].items()},
                   {k: [float(v) for v in c] for k, c in data["time_constant"].items()},
                   {k: [float(v) for v in c] for k, c in data["speed_range"].items()},
                   {k: int(v) for k, v in data["n_events"].items()})


def _robust_line(x: NDArray[np.float64], y: NDArray[np.float64]) -> list[float]:
    """a + b·x by least squares with one trimming pass; a constant for a narrow x range."""
    if x.size < LINE_MIN_EVENTS or \
            np.ptp(x) < LINE_MIN_SPREAD * max(float(np.mean(x)), 1e-9):
        return [float(np.median(y)), 0.0]
    keep = np.ones(x.size, dtype=bool)
    coef = np.zeros(2)
    for _ in range(2):
        coef = np.polyfit(x[keep], y[keep], 1)
        res = y - np.polyval(coef, x)
        scale = MAD_TO_SD * np.median(np.abs(res - np.median(res))) + 1e-12
        trimmed = np.abs(res) <= 4 * scale
        if trimmed.sum() < max(3, x.size // 2):  # values on a grid: nothing to trim
            break
        keep = trimmed
    return [float(coef[1]), float(coef[0])]


@dataclass(frozen=True)
class ModelEstimate:
    """The fault parameters of one stretch of a trip in one direction, estimated through the
    healthy-sensor model (:func:`~o2diag.monitor.estimation.estimate_fault_parameters`).

    Attributes
    ----------
    index : the stretch's position in the trip
    direction : ``"rich_to_lean"`` or ``"lean_to_rich"``
    start, stop : the stretch [s]
    extra_delay, tau_factor : ΔT̂ [s] and k̂ [-] against the model's λ̂
    extra_delay_uncertainty, tau_factor_uncertainty : their standard errors (NaN at a grid
        edge) [s], [-]
    samples : informative samples behind the estimate
    loss_healthy, loss_delay, loss_slow : mean squared error of the healthy reading and of
        the best delay and slow forms [-]
    engine_speed : median engine speed of the stretch, NaN where not logged [rpm]
    unexplained : the stretch's usable samples that no fault of λ̂ explains, left out
        (:func:`~o2diag.monitor.estimation.explicable_samples`) [-]
    """

    index: int
    direction: str
    start: float
    stop: float
    extra_delay: float
    tau_factor: float
    extra_delay_uncertainty: float
    tau_factor_uncertainty: float
    samples: int
    loss_healthy: float
    loss_delay: float
    loss_slow: float
    engine_speed: float = float("nan")
    unexplained: int = 0


@dataclass
class ModelReference:
    """The healthy trips' model-based estimates per direction, as straight lines in
    1000 / engine speed (a constant where speed is not logged): the model's own bias, which
    follows the exhaust flow as the transport delay does, removed before thresholds apply.

    Attributes
    ----------
    extra_delay : per direction, [a, b] of ΔT̂_ref = a + b · 1000 / n [s], [s·rpm/1000]
    tau_factor : per direction, [a, b] of k̂_ref [-], [rpm/1000]
    n_estimates : per direction, the healthy stretches
    typical_speed_axis : per direction, the median 1000 / n of the healthy stretches: the
        reference for a stretch whose engine speed is not logged [rpm⁻¹·1000]
    """

    extra_delay: dict[str, list[float]]
    tau_factor: dict[str, list[float]]
    n_estimates: dict[str, int]
    typical_speed_axis: dict[str, float] = field(default_factory=dict)

    @classmethod
    def fit(cls, estimates: Sequence[ModelEstimate]) -> ModelReference:
        """Fit on the healthy trips' stretches.

        Parameters
        ----------
        estimates : sequence of ModelEstimate
            From healthy trips.
        """
        delay: dict[str, list[float]] = {}
        factor: dict[str, list[float]] = {}
        counts: dict[str, int] = {}
        typical: dict[str, float] = {}
        for d in DIRECTIONS:
            mine = [e for e in estimates if e.direction == d and np.isfinite(e.extra_delay)]
            if len(mine) < REFERENCE_MIN_EVENTS:
                raise ParameterError(f"only {len(mine)} {d.replace('_', '-')} stretches with "
                                     "model-based estimates in the healthy trips; the model "
                                     f"rule needs at least {REFERENCE_MIN_EVENTS}")
            x = _speed_axis(mine, 0.0)
            delay[d] = _robust_line(x, np.array([e.extra_delay for e in mine]))
            factor[d] = _robust_line(x, np.array([e.tau_factor for e in mine]))
            counts[d] = len(mine)
            typical[d] = float(np.median(x))
        return cls(delay, factor, counts, typical)

    def windows(self, estimates: Sequence[ModelEstimate]) -> list[AnswerWindow]:
        """A trip's stretches as statistics: e = ΔT̂ − ΔT̂_ref(n), f = k̂ − k̂_ref(n) + 1.

        Parameters
        ----------
        estimates : sequence of ModelEstimate
            One trip's stretches.
        """
        mine = [e for e in estimates if np.isfinite(e.extra_delay)
                and e.direction in self.extra_delay]
        x = _speed_axis(mine, np.array([self.typical_speed_axis.get(e.direction, 0.0)
                                        for e in mine]))
        out = []
        for e, xi in zip(mine, x, strict=True):
            a, b = self.extra_delay[e.direction]
            c, d = self.tau_factor[e.direction]
            out.append(AnswerWindow(e.index, e.direction, e.stop,
                                    e.extra_delay - (a + b * xi),
                                    e.tau_factor - (c + d * xi) + 1.0, "model"))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"extra_delay_s": self.extra_delay, "tau_factor": self.tau_factor,
                "n_estimates": self.n_estimates, "typical_speed_axis": self.typical_speed_axis,
                "model": "a + b * (1000 / engine_speed)"}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelReference:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`.
        """
        return cls({k: [float(x) for x in v] for k, v in data["extra_delay_s"].items()},
                   {k: [float(x) for x in v] for k, v in data["tau_factor"].items()},
                   {k: int(v) for k, v in data["n_estimates"].items()},
                   {k: float(v) for k, v in data.get("typical_speed_axis", {}).items()})


def _speed_axis(estimates: Sequence[ModelEstimate], missing: float | NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """1000 / engine speed of each stretch; ``missing`` (per stretch or for all) where speed
    is not logged."""
    n = np.array([e.engine_speed for e in estimates], dtype=np.float64)
    ok = np.isfinite(n) & (n > 0)
    return np.where(ok, 1000.0 / np.where(ok, n, 1.0), missing)
