"""Thresholds calibrated from data for a stated per-trip false-alarm probability
(DESIGN.md §2.7).

Healthy trips alone suffice (the usual case); faulty trips, when given, break the tie between
the two statistics of a rule by the largest separation.

``transitions`` rule (default)
    A healthy reference of the answer to fuel cut-offs, per direction: dead time and time
    constant as straight lines in 1000 / engine speed (transport scales with the exhaust
    flow), fitted on the healthy events. Each event gives the extra dead time
    e = T_d − T_ref(n) and the time-constant factor f = (τ − τ_ref(n) + τ_nom) / τ_nom
    against the nominal sensor. A window (one event) fails when e ≥ J_delay or f ≥ J_factor.
    The thresholds sit above the *must-pass* sensor (aged within specification: ΔT_pass,
    k_pass) by z times the healthy within-trip spread, so the stated false-alarm
    probability holds for every sensor within specification, not only for new ones.
``thesis`` and ``residual_events`` rules
    Eq. 5.4, J_μ ≤ |μ_r| and J_σ ≤ σ_r, on steady or event windows; J_μ and J_σ at equal
    marginal quantiles of the healthy windows (the tie-break of DESIGN.md §2.7).

Window quantiles are not trip rates: the per-window failure probability p (a normal tail
fitted robustly, or the empirical exceedance where that is larger) goes through the
maturation rule (``m`` of the last ``n``) and the number of windows of the longest healthy
trip (:func:`~o2diag.monitor.decision.trip_false_alarm`), and the whole decision is then
simulated on held-out healthy trips (k-fold by trip), whose false alarms are reported with
their Clopper–Pearson interval.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

from o2diag.exceptions import ParameterError
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.config import MonitorConfig
from o2diag.monitor.decision import Maturity, mature, trip_false_alarm
from o2diag.monitor.stats import rate
from o2diag.monitor.transitions import LEAN_TO_RICH, RICH_TO_LEAN, Transition

__all__ = ["DIRECTIONS", "Calibration", "TransitionReference", "TransitionWindow",
           "calibrate"]

DIRECTIONS = (RICH_TO_LEAN, LEAN_TO_RICH)
_MIN_EVENTS = 5


@dataclass(frozen=True)
class TransitionWindow:
    """One evaluated fuel cut-off answer against the healthy reference.

    Attributes
    ----------
    index : position among the trip's transitions
    direction : ``"rich_to_lean"`` or ``"lean_to_rich"``
    time : the fuel cut-off edge [s]
    extra_delay : e = T_d − T_ref(n) [s]
    tau_factor : f = (τ − τ_ref(n) + τ_nom) / τ_nom [-]
    """

    index: int
    direction: str
    time: float
    extra_delay: float
    tau_factor: float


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
    def fit(cls, transitions: Sequence[Transition]) -> TransitionReference:
        """Fit on healthy, evaluable answers.

        Parameters
        ----------
        transitions : sequence of Transition
            From healthy trips.
        """
        dead: dict[str, list[float]] = {}
        tau: dict[str, list[float]] = {}
        speeds: dict[str, list[float]] = {}
        counts: dict[str, int] = {}
        for d in DIRECTIONS:
            ev = [t for t in transitions if t.direction == d and t.evaluable
                  and t.engine_speed > 0]
            if len(ev) < _MIN_EVENTS:
                raise ParameterError(f"only {len(ev)} evaluable {d.replace('_', '-')} answers "
                                     f"to fuel cut-offs in the healthy trips; calibration "
                                     f"needs at least {_MIN_EVENTS}")
            x = np.array([1000.0 / t.engine_speed for t in ev])
            dead[d] = _robust_line(x, np.array([t.dead_time for t in ev]))
            tau[d] = _robust_line(x, np.array([t.time_constant for t in ev]))
            n = np.array([t.engine_speed for t in ev])
            speeds[d] = [float(n.min()), float(n.max())]
            counts[d] = len(ev)
        return cls(dead, tau, speeds, counts)

    def windows(self, transitions: Sequence[Transition], tau_nominal: float,
                speed_margin: float = 0.1) -> list[TransitionWindow]:
        """The evaluable answers inside the reference's speed range, as statistics.

        Parameters
        ----------
        transitions : sequence of Transition
            One trip's answers.
        tau_nominal : float
            τ_nom. [s]
        speed_margin : float
            Relative widening of the speed range. [-]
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
            out.append(TransitionWindow(i, t.direction, t.time, t.dead_time - (a + b * x),
                                        (t.time_constant - (c + d * x) + tau_nominal)
                                        / tau_nominal))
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
    if x.size < 8 or np.ptp(x) < 0.05 * max(float(np.mean(x)), 1e-9):
        return [float(np.median(y)), 0.0]
    keep = np.ones(x.size, dtype=bool)
    coef = np.zeros(2)
    for _ in range(2):
        coef = np.polyfit(x[keep], y[keep], 1)
        res = y - np.polyval(coef, x)
        scale = 1.4826 * np.median(np.abs(res - np.median(res))) + 1e-12
        keep = np.abs(res) <= 4 * scale
    return [float(coef[1]), float(coef[0])]


class _Tail:
    """Exceedance probability of a statistic: a robust normal tail, or the empirical
    exceedance where that is larger (so heavy tails are not hidden)."""

    def __init__(self, deviations: NDArray[np.float64], floor: float) -> None:
        dev = np.asarray(deviations, dtype=np.float64)
        self.center = float(np.median(dev)) if dev.size else 0.0
        mad = float(np.median(np.abs(dev - self.center))) if dev.size else 0.0
        self.scale = max(1.4826 * mad, floor)
        self.sorted = np.sort(dev)

    def probability(self, threshold: float) -> float:
        z = (threshold - self.center) / self.scale
        emp = (float(self.sorted.size - np.searchsorted(self.sorted, threshold, "left"))
               / max(self.sorted.size, 1))
        return max(float(norm.sf(z)), emp)

    def threshold(self, p: float) -> float:
        """Smallest threshold with exceedance ≤ p (bisection)."""
        lo = self.center
        hi = max(self.center + 12 * self.scale,
                 float(self.sorted[-1]) + self.scale if self.sorted.size else lo + 1.0)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self.probability(mid) > p:
                lo = mid
            else:
                hi = mid
        return hi


def _solve_window_probability(alpha: float, windows: dict[str, int], m: int, n: int) -> float:
    """Per-window failure probability that makes the per-trip false alarm ``alpha``."""
    def trip(p: float) -> float:
        keep = 1.0
        for w in windows.values():
            keep *= 1.0 - trip_false_alarm(p, w, m, n)
        return 1.0 - keep

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if trip(mid) > alpha:
            hi = mid
        else:
            lo = mid
    return lo


@dataclass
class Calibration:
    """Reference, thresholds and where they came from; stored in the model file.

    Attributes
    ----------
    config : MonitorConfig
    reference : the healthy answer to fuel cut-offs (None when the healthy trips had too few)
    thresholds : per rule, the thresholds and the figures behind them
    data : the trips and window counts the calibration used
    held_out : per rule, false alarms of the whole decision on held-out healthy trips
    """

    config: MonitorConfig
    reference: TransitionReference | None
    thresholds: dict[str, dict[str, Any]]
    data: dict[str, Any] = field(default_factory=dict)
    held_out: dict[str, Any] = field(default_factory=dict)

    # -- decisions -----------------------------------------------------------------------
    def transition_windows(self, analysis: TripAnalysis) -> list[TransitionWindow]:
        """The trip's evaluated answers to fuel cut-offs.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        if self.reference is None:
            return []
        return self.reference.windows(analysis.transitions, self.config.tau_nominal)

    def decide(self, analysis: TripAnalysis, rule: str | None = None
               ) -> dict[str, tuple[list[Any], list[bool], Maturity]]:
        """Windows, their failures and the maturation, per direction (``"all"`` for the
        residual rules, which are not directional).

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        rule : str, optional
            Default the configuration's.
        """
        rule = rule or self.config.rule
        th = self.thresholds[rule]["values"]
        m, n = self.config.maturation_failing, self.config.maturation_last
        out: dict[str, tuple[list[Any], list[bool], Maturity]] = {}
        if rule == "transitions":
            wins = self.transition_windows(analysis) if th is not None else []
            for d in DIRECTIONS:
                mine = [w for w in wins if w.direction == d]
                fails = [w.extra_delay >= th[d]["extra_delay_s"]
                         or w.tau_factor >= th[d]["tau_factor"] for w in mine]
                out[d] = (mine, fails, mature(fails, m, n))
        else:
            rwins = analysis.steady if rule == "thesis" else analysis.events
            calibrated = th["J_mu"] is not None and th["J_sigma"] is not None
            fails = [calibrated and abs(w.mean) >= th["J_mu"] and w.std >= th["J_sigma"]
                     for w in rwins]
            out["all"] = (list(rwins), fails, mature(fails, m, n))
        return out

    # -- files ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (the model file's ``monitor`` entry)."""
        return {"config": self.config.to_dict(),
                "reference": None if self.reference is None else self.reference.to_dict(),
                "thresholds": self.thresholds, "data": self.data, "held_out": self.held_out}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Calibration:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`.
        """
        try:
            ref = data["reference"]
            return cls(MonitorConfig.from_dict(dict(data["config"])),
                       None if ref is None else TransitionReference.from_dict(dict(ref)),
                       dict(data["thresholds"]), dict(data.get("data", {})),
                       dict(data.get("held_out", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"the model file's monitor calibration is malformed "
                                 f"({type(exc).__name__}: {exc})") from None


def _within_trip(values: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Deviations of each trip's windows from that trip's median, pooled."""
    parts = [v - np.median(v) for v in values if v.size >= 2]
    return np.concatenate(parts) if parts else np.zeros(0)


def _transition_thresholds(reference: TransitionReference, healthy: Sequence[TripAnalysis],
                           config: MonitorConfig, faulty: Sequence[TripAnalysis]
                           ) -> dict[str, Any]:
    m, n = config.maturation_failing, config.maturation_last
    per_trip = [reference.windows(a.transitions, config.tau_nominal) for a in healthy]
    tails: dict[str, tuple[_Tail, _Tail]] = {}
    counts: dict[str, int] = {}
    spread: dict[str, dict[str, list[float]]] = {}
    for d in DIRECTIONS:
        e = [np.array([w.extra_delay for w in ws if w.direction == d]) for ws in per_trip]
        f = [np.array([w.tau_factor for w in ws if w.direction == d]) for ws in per_trip]
        tails[d] = (_Tail(_within_trip(e), 0.005), _Tail(_within_trip(f), 0.02))
        counts[d] = max(max((v.size for v in e), default=0), 2 * n)
        meds_e = [float(np.median(v)) for v in e if v.size]
        meds_f = [float(np.median(v)) for v in f if v.size]
        spread[d] = {"extra_delay_s_trip_medians": [min(meds_e, default=0.0),
                                                    max(meds_e, default=0.0)],
                     "tau_factor_trip_medians": [min(meds_f, default=1.0),
                                                 max(meds_f, default=1.0)]}
    p_total = _solve_window_probability(config.false_alarm, counts, m, n)

    floor_delay = 0.5 * (config.must_pass_delay + config.must_detect_delay)
    floor_factor = float(np.sqrt(config.must_pass_factor * config.must_detect_factor))

    def data_values(share: float) -> dict[str, dict[str, float]]:
        out = {}
        for d, (te, tf) in tails.items():
            je = te.threshold(share * p_total) - te.center
            jf = (tf.threshold((1 - share) * p_total) - tf.center) * config.must_pass_factor
            out[d] = {"extra_delay_s": config.must_pass_delay + je,
                      "tau_factor": config.must_pass_factor + jf}
        return out

    def values(share: float) -> dict[str, dict[str, float]]:
        return {d: {"extra_delay_s": max(v["extra_delay_s"], floor_delay),
                    "tau_factor": max(v["tau_factor"], floor_factor)}
                for d, v in data_values(share).items()}

    share, notes = 0.5, ["equal marginal quantiles of the two statistics (no faulty trips)"]
    if faulty:
        share, note = _best_share(reference, faulty, config, values)
        notes = [note]
    vals, from_data = values(share), data_values(share)
    bound = {d: {k: ("data" if from_data[d][k] >= vals[d][k] else "grey-zone middle")
                 for k in vals[d]} for d in vals}
    # what the final thresholds give for a sensor at the must-pass limit
    p_final = {d: min(1.0, te.probability(te.center + vals[d]["extra_delay_s"]
                                          - config.must_pass_delay)
                      + tf.probability(tf.center + (vals[d]["tau_factor"]
                                                    - config.must_pass_factor)
                                       / config.must_pass_factor))
               for d, (te, tf) in tails.items()}
    trip_final = 1.0 - float(np.prod([1.0 - trip_false_alarm(p_final[d], counts[d], m, n)
                                      for d in DIRECTIONS]))
    notes.append(f"thresholds above the must-pass sensor (ΔT {config.must_pass_delay:g} s, "
                 f"k {config.must_pass_factor:g}) by the healthy within-trip spread, and at "
                 f"least the middle of the grey zone (ΔT {floor_delay:.3g} s, k "
                 f"{floor_factor:.3g}): the apparent k and ΔT of a fuel cut-off answer are "
                 "not exactly the sensor's, so a part in specification keeps a margin")
    return {"rule": "transitions", "values": vals, "bound_by": bound,
            "isolation_values": from_data,
            "trip_false_alarm_must_pass": trip_final,
            "window_failure_probability": p_total,
            "share_extra_delay": share, "windows_per_trip": counts,
            "maturation": [m, n], "false_alarm_target": config.false_alarm,
            "noise_scale": {d: {"extra_delay_s": te.scale, "tau_factor": tf.scale}
                            for d, (te, tf) in tails.items()},
            "healthy_trips": spread, "notes": notes}


def _best_share(reference: TransitionReference, faulty: Sequence[TripAnalysis],
                config: MonitorConfig, values: Any) -> tuple[float, str]:
    """The split of the false-alarm budget between the statistics that detects the most
    faulty trips, then separates them most (the smallest failing share is largest)."""
    m, n = config.maturation_failing, config.maturation_last
    per_trip = [reference.windows(a.transitions, config.tau_nominal) for a in faulty]
    best: tuple[tuple[int, float], float] | None = None
    for share in np.linspace(0.1, 0.9, 17):
        th = values(float(share))
        detected, margin = 0, np.inf
        for ws in per_trip:
            hit = False
            score = 0.0
            for d in DIRECTIONS:
                mine = [w for w in ws if w.direction == d]
                fails = [w.extra_delay >= th[d]["extra_delay_s"]
                         or w.tau_factor >= th[d]["tau_factor"] for w in mine]
                hit |= mature(fails, m, n).state == "fault"
                score = max(score, float(np.mean(fails)) if fails else 0.0)
            detected += hit
            margin = min(margin, score)
        key = (detected, margin)
        if best is None or key > best[0]:
            best = (key, float(share))
    assert best is not None
    return best[1], (f"budget split {best[1]:.2f} / {1 - best[1]:.2f} (extra delay / "
                     f"time-constant factor) detects {best[0][0]} of {len(faulty)} faulty "
                     "trips with the largest separation")


def _residual_thresholds(healthy: Sequence[TripAnalysis], config: MonitorConfig, rule: str
                         ) -> dict[str, Any]:
    m, n = config.maturation_failing, config.maturation_last
    wins = [a.steady if rule == "thesis" else a.events for a in healthy]
    mu = np.array([abs(w.mean) for ws in wins for w in ws])
    sd = np.array([w.std for ws in wins for w in ws])
    if mu.size < 2 * n:
        return {"rule": rule, "values": {"J_mu": None, "J_sigma": None},
                "notes": [f"only {mu.size} healthy windows: the rule cannot be calibrated"]}
    count = max(max(len(ws) for ws in wins), 2 * n)
    p = _solve_window_probability(config.false_alarm, {"all": count}, m, n)
    # equal marginal quantiles: each statistic alone exceeds its threshold with p, so
    # the AND (eq. 5.4) fails a window with at most p
    signed = np.r_[mu, -mu]  # |μ| as a symmetric tail around 0
    j_mu = _Tail(signed, 1e-4).threshold(p / 2)
    log_sd = np.log(np.maximum(sd, 1e-9))
    j_sigma = float(np.exp(_Tail(log_sd, 0.02).threshold(p)))
    return {"rule": rule, "values": {"J_mu": float(j_mu), "J_sigma": j_sigma},
            "window_failure_probability": p, "windows_per_trip": {"all": count},
            "maturation": [m, n], "false_alarm_target": config.false_alarm,
            "healthy_windows": int(mu.size),
            "notes": ["equal marginal quantiles of |μ_r| and σ_r on the healthy windows; the "
                      "AND of eq. 5.4 fails a window with at most the marginal probability"]}


def _thresholds(healthy: Sequence[TripAnalysis], config: MonitorConfig,
                faulty: Sequence[TripAnalysis]) -> tuple[TransitionReference | None,
                                                          dict[str, dict[str, Any]]]:
    reference: TransitionReference | None
    try:
        reference = TransitionReference.fit([t for a in healthy for t in a.transitions])
    except ParameterError as exc:
        reference = None
        out = {"transitions": {"rule": "transitions", "values": None,
                               "notes": [f"{exc}: the rule cannot decide; the residual rules "
                                         "(thesis, residual_events) still can"]}}
    else:
        out = {"transitions": _transition_thresholds(reference, healthy, config, faulty)}
    for rule in ("thesis", "residual_events"):
        out[rule] = _residual_thresholds(healthy, config, rule)
    return reference, out


def calibrate(healthy: Sequence[TripAnalysis], config: MonitorConfig | None = None,
              faulty: Sequence[TripAnalysis] = (), folds: int = 5) -> Calibration:
    """Calibrate the reference and every rule's thresholds.

    Parameters
    ----------
    healthy : sequence of TripAnalysis
        Trips with a sensor known to be within specification.
    config : MonitorConfig, optional
        Enable conditions, maturation, specification and the false-alarm target.
    faulty : sequence of TripAnalysis, optional
        Trips with a known sensor fault: they choose how the false-alarm budget is split
        between the statistics of the ``transitions`` rule.
    folds : int
        Held-out check: the healthy trips are split into this many folds by trip; each fold
        is judged with thresholds calibrated on the others.
    """
    config = config or MonitorConfig()
    if len(healthy) < 2:
        raise ParameterError(f"calibration needs at least 2 healthy trips, got {len(healthy)}")
    reference, thresholds = _thresholds(healthy, config, faulty)
    cal = Calibration(config, reference, thresholds,
                      data={"healthy": [a.name for a in healthy],
                            "faulty": [a.name for a in faulty],
                            "transitions": None if reference is None else reference.n_events})
    k = min(folds, len(healthy))
    if k >= 2:
        alarms = {rule: 0 for rule in thresholds}
        for fold in range(k):
            train = [a for i, a in enumerate(healthy) if i % k != fold]
            test = [a for i, a in enumerate(healthy) if i % k == fold]
            ref_f, th_f = _thresholds(train, config, faulty)
            part = Calibration(config, ref_f, th_f)
            for rule in thresholds:
                for a in test:
                    alarms[rule] += any(mat.state == "fault"
                                        for _, _, mat in part.decide(a, rule).values())
        cal.held_out = {rule: {"folds": k, "false_alarm_trips": rate(alarms[rule],
                                                                     len(healthy))}
                        for rule in thresholds}
    return cal
