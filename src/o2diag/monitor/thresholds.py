"""Thresholds for a stated per-trip false-alarm probability (DESIGN.md §2.7): the calibrating
half of each rule (:mod:`o2diag.monitor.rules`); deciding lives in
:mod:`o2diag.monitor.decision`.

Directional rules (``transitions``, ``model``)
    Each answer gives the extra dead time e and the time-constant factor f against the
    healthy reference (:mod:`o2diag.monitor.reference`). A window fails when e ≥ J_delay or
    f ≥ J_factor. The thresholds sit above the *must-pass* sensor (aged within specification:
    ΔT_pass, k_pass) by z times the healthy spread (within each trip for the fuel cut-off
    answers, whose reference already follows engine speed; pooled over trips for the
    model-based estimates, whose bias varies from trip to trip), so the stated false-alarm
    probability holds for every sensor within specification, not only for new ones.
Residual rules (``thesis``, ``residual_events``)
    Eq. 5.4, J_μ ≤ |μ_r| and J_σ ≤ σ_r; J_μ and J_σ at equal marginal quantiles of the
    healthy windows (the tie-break of DESIGN.md §2.7).

Window quantiles are not trip rates: the per-window failure probability p (a normal tail
fitted robustly, or the empirical exceedance where that is larger) goes through the
maturation rule (``m`` of the last ``n``) and the number of windows of the longest healthy
trip (:func:`~o2diag.monitor.decision.trip_false_alarm`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

from o2diag.exceptions import ParameterError
from o2diag.faults.box import MUST_PASS
from o2diag.monitor.config import (
    DETECT_QUANTILE,
    MAD_TO_SD,
    PASS_QUANTILE,
    SHARE_GRID,
    TAIL_BISECTIONS,
    TAIL_SPAN,
    WINDOW_BISECTIONS,
    MonitorConfig,
)
from o2diag.monitor.decision import (
    SequentialTest,
    empirical_margins,
    look_share,
    mature,
    trip_false_alarm,
)
from o2diag.monitor.reference import DIRECTIONS, AnswerWindow, detect_factor

__all__ = ["MIN_SEQUENTIAL_TRIPS", "STATISTIC_SYMBOLS", "between_trip_variance",
           "directional_thresholds", "residual_thresholds", "sequential_thresholds",
           "window_failures"]

Values = dict[str, dict[str, float]]

#: Fewest healthy trips (with windows in each direction) a sequential test is set from: the
#: trip-to-trip spread σ_b needs a few trips to be seen at all.
MIN_SEQUENTIAL_TRIPS = 3


def window_failures(windows: Sequence[AnswerWindow], values: Values) -> list[bool]:
    """Whether each answer fails: e ≥ J_delay or f ≥ J_factor of its direction.

    Parameters
    ----------
    windows : sequence of AnswerWindow
        Answers of one direction (or both).
    values : dict
        Per direction ``{"extra_delay_s": J, "tau_factor": J}``.
    """
    return [w.extra_delay >= values[w.direction]["extra_delay_s"]
            or w.tau_factor >= values[w.direction]["tau_factor"] for w in windows]


class _Tail:
    """Exceedance probability of a statistic: a robust normal tail, or the empirical
    exceedance where that is larger (so heavy tails are not hidden)."""

    def __init__(self, deviations: NDArray[np.float64], floor: float) -> None:
        dev = np.asarray(deviations, dtype=np.float64)
        self.center = float(np.median(dev)) if dev.size else 0.0
        mad = float(np.median(np.abs(dev - self.center))) if dev.size else 0.0
        self.scale = max(MAD_TO_SD * mad, floor)
        self.sorted = np.sort(dev)

    def probability(self, threshold: float) -> float:
        z = (threshold - self.center) / self.scale
        emp = (float(self.sorted.size - np.searchsorted(self.sorted, threshold, "left"))
               / max(self.sorted.size, 1))
        return max(float(norm.sf(z)), emp)

    def threshold(self, p: float) -> float:
        """Smallest threshold with exceedance ≤ p (bisection)."""
        lo = self.center
        hi = max(self.center + TAIL_SPAN * self.scale,
                 float(self.sorted[-1]) + self.scale if self.sorted.size else lo + 1.0)
        for _ in range(TAIL_BISECTIONS):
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
    for _ in range(WINDOW_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if trip(mid) > alpha:
            hi = mid
        else:
            lo = mid
    return lo


def _within_trip(values: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Deviations of each trip's windows from that trip's median, pooled."""
    parts = [v - np.median(v) for v in values if v.size >= 2]
    return np.concatenate(parts) if parts else np.zeros(0)


def between_trip_variance(medians: NDArray[np.float64], variances: NDArray[np.float64]
                          ) -> float:
    """What trips scatter beyond their own windows, σ_b², from each trip's median and that
    median's variance from its windows alone: the DerSimonian–Laird moment estimator of
    random-effects meta-analysis,

        σ_b² = max(0, (Q − (m − 1)) / (Σw − Σw²/Σw)),  Q = Σ w (x − x̄_w)²,  w = 1/v.

    Each trip is weighted by the precision of its median, so a trip of four answers, whose
    median scatters by the within-trip noise (heavy-tailed at that), does not pass its
    scatter off as a difference between trips the way an unweighted variance of the medians
    less their mean variance does.

    Parameters
    ----------
    medians : array
        x, each trip's median of the statistic.
    variances : array
        v, each median's variance from the within-trip spread (π/2 · σ_w² / n).

    Examples
    --------
    Medians that scatter as their own windows predict leave no spread between trips; a trip
    offset well beyond its precision does:

    >>> v = np.full(5, 0.01)
    >>> between_trip_variance(np.array([0.0, 0.1, -0.1, 0.05, -0.05]), v)
    0.0
    >>> round(between_trip_variance(np.array([0.0, 0.1, -0.1, 0.05, 1.0]), v), 2)
    0.19
    """
    x = np.asarray(medians, dtype=np.float64)
    w = 1.0 / np.maximum(np.asarray(variances, dtype=np.float64), 1e-300)
    if x.size < 2:
        return 0.0
    mean = float(np.sum(w * x) / np.sum(w))
    q = float(np.sum(w * (x - mean) ** 2))
    c = float(np.sum(w) - np.sum(w ** 2) / np.sum(w))
    return max(0.0, (q - (x.size - 1)) / c) if c > 0 else 0.0


def _pooled(values: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Every trip's windows, pooled (their centre is the reference's)."""
    parts = [v for v in values if v.size]
    return np.concatenate(parts) if parts else np.zeros(0)


def directional_thresholds(rule: str, per_trip: Sequence[Sequence[AnswerWindow]],
                           config: MonitorConfig,
                           faulty: Sequence[Sequence[AnswerWindow]] = (),
                           within_trip: bool = True,
                           faulty_patterns: Sequence[str | None] | None = None,
                           alpha: float | None = None) -> dict[str, Any]:
    """Per-direction thresholds on e and f from healthy trips' answers.

    Parameters
    ----------
    rule : str
        The rule's name, recorded.
    per_trip : sequence of sequences of AnswerWindow
        Each healthy trip's answers.
    config : MonitorConfig
        Specification, maturation, false-alarm target.
    faulty : sequence of sequences of AnswerWindow, optional
        Faulty (or injected must-detect) trips' answers: they choose how the false-alarm
        budget is split between e and f.
    within_trip : bool
        The spread within each trip (True) or pooled over trips (False).
    faulty_patterns : sequence of str or None, optional
        Per faulty trip, the pattern injected into a copy of a healthy trip (None for a trip
        logged with a faulty sensor). With injected must-detect copies the thresholds sit
        midway between the healthy bound and what the copies show (their lower quartile of
        trip medians, per direction and statistic) instead of at the grey zone's middle.
    alpha : float, optional
        The rule's per-trip false-alarm probability, its share of the budget; default the
        whole directional budget (:attr:`~o2diag.monitor.config.MonitorConfig.
        directional_false_alarm`).

    Returns
    -------
    dict
        ``values`` (per direction ``extra_delay_s`` and ``tau_factor``), what bound them, the
        figures behind them and notes.
    """
    faulty, faulty_patterns = _must_detect(faulty, faulty_patterns)
    m, n = config.maturation_failing, config.maturation_last
    spread_of = _within_trip if within_trip else _pooled
    tails: dict[str, tuple[_Tail, _Tail]] = {}
    counts: dict[str, int] = {}
    spread: dict[str, dict[str, list[float]]] = {}
    for d in DIRECTIONS:
        e = [np.array([w.extra_delay for w in ws if w.direction == d]) for ws in per_trip]
        f = [np.array([w.tau_factor for w in ws if w.direction == d]) for ws in per_trip]
        tails[d] = (_Tail(spread_of(e), config.tail_floor_delay),
                    _Tail(spread_of(f), config.tail_floor_factor))
        counts[d] = max(max((v.size for v in e), default=0), 2 * n)
        meds_e = [float(np.median(v)) for v in e if v.size]
        meds_f = [float(np.median(v)) for v in f if v.size]
        spread[d] = {"extra_delay_s_trip_medians": [min(meds_e, default=0.0),
                                                    max(meds_e, default=0.0)],
                     "tau_factor_trip_medians": [min(meds_f, default=1.0),
                                                 max(meds_f, default=1.0)]}
    alpha = config.directional_false_alarm if alpha is None else alpha
    p_total = _solve_window_probability(alpha, counts, m, n)

    floor_delay = 0.5 * (config.must_pass_delay + config.must_detect_delay)
    # the grey zone's middle in f, where a must-detect sensor reads (k − 1)·τ_nom/τ_ref
    every = [w for ws in per_trip for w in ws]
    detect_f = {d: detect_factor(every, d, config.must_detect_factor) for d in DIRECTIONS}
    floor_factors = {d: float(np.sqrt(config.must_pass_factor
                                      * max(config.must_pass_factor, detect_f[d])))
                     for d in DIRECTIONS}
    floor_factor = max(floor_factors.values())
    parts = _injected_levels(faulty, faulty_patterns)

    def data_values(share: float) -> dict[str, dict[str, float]]:
        out = {}
        for d, (te, tf) in tails.items():
            je = te.threshold(share * p_total) - te.center
            jf = (tf.threshold((1 - share) * p_total) - tf.center) * config.must_pass_factor
            out[d] = {"extra_delay_s": config.must_pass_delay + je,
                      "tau_factor": config.must_pass_factor + jf}
        return out

    def placed(d: str, key: str, value: float) -> tuple[float, str]:
        level = parts.get(d, {}).get(key)
        if level is not None:
            # never above what the specification's must-detect sensor reads (see
            # sequential_thresholds)
            level = min(level, config.must_detect_delay if key == "extra_delay_s"
                        else detect_f[d])
            if level > value:
                return 0.5 * (value + level), "between healthy and injected"
            return value, "data (injected parts do not separate)"
        floor = floor_delay if key == "extra_delay_s" else floor_factors[d]
        return (value, "data") if value >= floor else (floor, "grey-zone middle")

    def values(share: float) -> dict[str, dict[str, float]]:
        return {d: {k: placed(d, k, x)[0] for k, x in v.items()}
                for d, v in data_values(share).items()}

    share, notes = 0.5, ["equal marginal quantiles of the two statistics (no faulty trips)"]
    if faulty:
        share, note = _best_share(faulty, config, values)
        notes = [note]
    vals, from_data = values(share), data_values(share)
    bound = {d: {k: placed(d, k, x)[1] for k, x in v.items()} for d, v in from_data.items()}
    # what the final thresholds give for a sensor at the must-pass limit
    p_final = {d: min(1.0, te.probability(te.center + vals[d]["extra_delay_s"]
                                          - config.must_pass_delay)
                      + tf.probability(tf.center + (vals[d]["tau_factor"]
                                                    - config.must_pass_factor)
                                       / config.must_pass_factor))
               for d, (te, tf) in tails.items()}
    trip_final = 1.0 - float(np.prod([1.0 - trip_false_alarm(p_final[d], counts[d], m, n)
                                      for d in DIRECTIONS]))
    spread_name = "within-trip" if within_trip else "trip-to-trip"
    if parts:
        notes.append(f"thresholds above the must-pass sensor (ΔT {config.must_pass_delay:g} "
                     f"s, k {config.must_pass_factor:g}) by the healthy {spread_name} "
                     "spread, then midway to what the injected must-detect copies of the "
                     "same trips show (their lower quartile of trip medians)")
    else:
        notes.append(f"thresholds above the must-pass sensor (ΔT {config.must_pass_delay:g} "
                     f"s, k {config.must_pass_factor:g}) by the healthy {spread_name} "
                     f"spread, and at least the middle of the grey zone (ΔT "
                     f"{floor_delay:.3g} s, k {floor_factor:.3g}): without injected parts "
                     "the apparent k and ΔT of an answer are not known to be the sensor's, so "
                     "a part in specification keeps a margin")
    return {"rule": rule, "values": vals, "bound_by": bound,
            "isolation_values": from_data,
            "trip_false_alarm_must_pass": trip_final,
            "window_failure_probability": p_total,
            "share_extra_delay": share, "windows_per_trip": counts,
            "maturation": [m, n], "false_alarm_target": alpha,
            "noise_scale": {d: {"extra_delay_s": te.scale, "tau_factor": tf.scale}
                            for d, (te, tf) in tails.items()},
            "healthy_trips": spread, "injected_levels": parts,
            "must_detect_tau_factor": detect_f, "notes": notes}


def _copy_levels(faulty: Sequence[Sequence[AnswerWindow]],
                 patterns: Sequence[str | None] | None,
                 acts: Callable[[str | None, str, str], bool], quantile: float
                 ) -> dict[str, dict[str, float]]:
    """Per direction and statistic, a quantile of the trip medians of the injected copies
    for which ``acts(pattern, direction, kind)`` holds (kind ``delay`` for e, ``slow`` for
    f), where at least two copies give one."""
    if not patterns:
        return {}
    out: dict[str, dict[str, float]] = {}
    for d in DIRECTIONS:
        for key, kind in (("extra_delay_s", "delay"), ("tau_factor", "slow")):
            meds = [float(np.median(v)) for ws, p in zip(faulty, patterns, strict=True)
                    if acts(p, d, kind)
                    and (v := [w.extra_delay if key == "extra_delay_s" else w.tau_factor
                               for w in ws if w.direction == d])]
            if len(meds) >= 2:
                out.setdefault(d, {})[key] = float(np.quantile(meds, quantile))
    return out


def _injected_levels(faulty: Sequence[Sequence[AnswerWindow]],
                     patterns: Sequence[str | None] | None) -> dict[str, dict[str, float]]:
    """Per direction and statistic, the lower quartile of the trip medians of the injected
    copies whose pattern acts there (delay patterns on e, slow ones on f)."""
    def acts(p: str | None, d: str, kind: str) -> bool:
        return p is not None and p.endswith(kind) and (p.startswith("symmetric")
                                                       or p.startswith(d))

    return _copy_levels(faulty, patterns, acts, DETECT_QUANTILE)


def _passing_levels(faulty: Sequence[Sequence[AnswerWindow]],
                    patterns: Sequence[str | None] | None) -> dict[str, dict[str, float]]:
    """Per direction and statistic, the upper quartile of the trip medians of the
    worst-acceptable copies (:data:`~o2diag.faults.box.MUST_PASS`): what a part the
    monitor must pass reads on these trips."""
    return _copy_levels(faulty, patterns, lambda p, d, kind: p == MUST_PASS, PASS_QUANTILE)


def _must_detect(faulty: Sequence[Sequence[AnswerWindow]],
                 patterns: Sequence[str | None] | None
                 ) -> tuple[list[Sequence[AnswerWindow]], list[str | None] | None]:
    """The faulty trips without the worst-acceptable copies (which must pass)."""
    if not patterns:
        return list(faulty), None if patterns is None else list(patterns)
    keep = [i for i, p in enumerate(patterns) if p != MUST_PASS]
    return [faulty[i] for i in keep], [patterns[i] for i in keep]


def _best_share(per_trip: Sequence[Sequence[AnswerWindow]], config: MonitorConfig,
                values: Callable[[float], Values]) -> tuple[float, str]:
    """The split of the false-alarm budget between the statistics that detects the most
    faulty trips, then separates them most (the smallest failing share is largest)."""
    m, n = config.maturation_failing, config.maturation_last
    best: tuple[tuple[int, float], float] | None = None
    for share in np.linspace(*SHARE_GRID):
        th = values(float(share))
        detected, margin = 0, np.inf
        for ws in per_trip:
            hit = False
            score = 0.0
            for d in DIRECTIONS:
                mine = [w for w in ws if w.direction == d]
                fails = window_failures(mine, th)
                hit |= mature(fails, m, n).state == "fault"
                score = max(score, float(np.mean(fails)) if fails else 0.0)
            detected += hit
            margin = min(margin, score)
        key = (detected, margin)
        if best is None or key > best[0]:
            best = (key, float(share))
    assert best is not None
    return best[1], (f"budget split {best[1]:.2f} / {1 - best[1]:.2f} (extra delay / "
                     f"time-constant factor) detects {best[0][0]} of {len(per_trip)} faulty "
                     "trips with the largest separation")


def residual_thresholds(rule: str, wins: Sequence[Sequence[Any]], config: MonitorConfig
                        ) -> dict[str, Any]:
    """J_μ and J_σ of eq. 5.4 from healthy trips' residual windows.

    Parameters
    ----------
    rule : str
        The rule's name, recorded.
    wins : sequence of sequences of ResidualWindow
        Each healthy trip's windows.
    config : MonitorConfig
        Maturation and false-alarm target.
    """
    m, n = config.maturation_failing, config.maturation_last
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
    j_mu = _Tail(signed, config.residual_floor_mean).threshold(p / 2)
    log_sd = np.log(np.maximum(sd, 1e-9))
    j_sigma = float(np.exp(_Tail(log_sd, config.residual_floor_log_std).threshold(p)))
    return {"rule": rule, "values": {"J_mu": float(j_mu), "J_sigma": j_sigma},
            "window_failure_probability": p, "windows_per_trip": {"all": count},
            "maturation": [m, n], "false_alarm_target": config.false_alarm,
            "healthy_windows": int(mu.size),
            "notes": ["equal marginal quantiles of |μ_r| and σ_r on the healthy windows; the "
                      "AND of eq. 5.4 fails a window with at most the marginal probability"]}


#: How notes and reasons name the statistics of a direction's windows.
STATISTIC_SYMBOLS = {"extra_delay_s": "ΔT", "tau_factor": "k"}


def _windows_note(needed: Mapping[str, Mapping[str, tuple[int | None, int | None]]],
                  power: float) -> str:
    """The calibration note on how many answers a trip needs before a must-detect part fails
    (:meth:`~o2diag.monitor.decision.SequentialTest.windows_to_fail`), per direction and
    statistic: found half the time / with probability ``power``."""
    def count(n: int | None) -> str:
        return "never" if n is None else str(n)

    parts = [f"{d.replace('_', '-')} " + ", ".join(
        f"{STATISTIC_SYMBOLS.get(key, key)} {count(half)} / {count(sure)}" for key, (half, sure)
        in per.items()) for d, per in needed.items()]
    return (f"answers a trip needs before a part at the must-detect level fails (found half "
            f"the time / with probability {power:.2g}): " + "; ".join(parts)
            + " (a trip with fewer answers stays undecided on that statistic)")


def sequential_thresholds(rule: str, per_trip: Sequence[Sequence[AnswerWindow]],
                          config: MonitorConfig,
                          faulty: Sequence[Sequence[AnswerWindow]] = (),
                          faulty_patterns: Sequence[str | None] | None = None,
                          alpha: float | None = None) -> dict[str, Any]:
    """Per direction and statistic, the sequential test of a trip's running median
    (:class:`~o2diag.monitor.decision.SequentialTest`) from healthy trips' windows.

    μ0 is the must-pass sensor (the healthy centre plus ΔT_pass; for f, (k_pass − 1)·s); μ1 the
    centre plus what the specification's must-detect sensor reads (ΔT_detect; for f,
    (k_detect − 1)·s), or what the injected must-detect copies show (their lower quartile of
    trip medians) where they are given, lie above μ0 and read less. s is the answers' median
    ``tau_scale`` (τ_nom / max(τ_ref, τ_nom): what one unit of k − 1 adds to f where the
    exhaust's own lag is part of the answer; 1 for the model's k̂), the same for both levels,
    so an aged sensor in specification reads at most μ0 whatever the sensor's nominal τ and the
    exhaust's mixing lag. Where worst-acceptable copies (:data:`~o2diag.faults.box.MUST_PASS`)
    read more (the upper quartile of their trip medians), μ0 is theirs; they are no faults to
    detect. σ_w is the healthy spread within a trip (a standard deviation, floored at half the
    estimator's grid step), σ_b what the trip medians scatter beyond it (also a standard
    deviation; each median weighted by its precision, :func:`between_trip_variance`). The
    false-alarm probability is shared over the two directions and the two statistics and
    spent over every look: equal shares of nine tenths over the looks of the longest healthy
    trip (from ``sequential_min_windows``), and the last tenth falling as 6/(π² j²) over the
    looks beyond (:func:`~o2diag.monitor.decision.look_share`), so that it holds however
    many windows a trip holds; the miss probability gives z_pass; per look,
    the boundary is also at least the margin the healthy windows' own distribution gives at
    that look's share
    (:func:`~o2diag.monitor.decision.empirical_margins`).

    Parameters
    ----------
    rule : str
        The rule's name, recorded.
    per_trip : sequence of sequences of AnswerWindow
        Each healthy trip's windows.
    config : MonitorConfig
        Specification, false-alarm and miss probabilities.
    faulty : sequence of sequences of AnswerWindow, optional
        Faulty or injected trips' windows.
    faulty_patterns : sequence of str or None, optional
        Per faulty trip, the injected pattern (None for a logged fault).
    alpha : float, optional
        The rule's per-trip false-alarm probability, its share of the budget; default the
        whole directional budget.
    """
    for d in DIRECTIONS:
        trips_with = sum(any(w.direction == d for w in ws) for ws in per_trip)
        if trips_with < MIN_SEQUENTIAL_TRIPS:
            raise ParameterError(
                f"{trips_with} healthy trips with {d.replace('_', '-')} windows: a sequential "
                f"test needs at least {MIN_SEQUENTIAL_TRIPS} to learn how much trips scatter "
                "beyond their own windows")
    looks = max(config.maturation_last,
                max((sum(w.direction == d for w in ws) for ws in per_trip
                     for d in DIRECTIONS), default=0))
    alpha = config.directional_false_alarm if alpha is None else alpha
    # each of the 2 directions × 2 statistics spends its quarter over every look, however
    # many a trip holds (equal shares over the calibration trips' looks, a tenth beyond them);
    # z_fail is the boundary's z within the calibration trips' looks
    spent = alpha / 4
    first = config.sequential_min_windows  # the spending starts at the first deciding look
    z_fail = float(norm.isf(look_share(spent, looks, looks, first)))
    z_pass = float(norm.isf(config.miss_probability))
    passing_levels = _passing_levels(faulty, faulty_patterns)
    levels = _injected_levels(faulty, faulty_patterns)  # never the worst-acceptable copies
    tests: dict[str, dict[str, dict[str, float]]] = {}
    values: dict[str, dict[str, float]] = {}
    # per direction and statistic, the answers a trip at μ1 needs to fail: half the time,
    # and with probability 1 − miss (None: never)
    needed: dict[str, dict[str, tuple[int | None, int | None]]] = {}
    iso: dict[str, dict[str, float]] = {}
    notes = []
    # floors: half the estimator's grid step
    every = [w for ws in per_trip for w in ws]
    detect_f = {d: detect_factor(every, d, config.must_detect_factor) for d in DIRECTIONS}
    pass_f = {d: detect_factor(every, d, config.must_pass_factor) for d in DIRECTIONS}
    for d in DIRECTIONS:
        tests[d], values[d], iso[d], needed[d] = {}, {}, {}, {}
        # f of a must-pass and a must-detect sensor: (k − 1)·τ_nom / τ_ref above the healthy
        # answer's (one scale for both: the exhaust dilutes an aged sensor's lag as much as a
        # slow one's)
        specs = {"extra_delay_s": (config.must_pass_delay, config.must_detect_delay,
                                   config.spread_floor_delay),
                 "tau_factor": (pass_f[d] - 1.0, detect_f[d] - 1.0, config.spread_floor_factor)}
        for key, (passing, detect, floor) in specs.items():
            if detect <= config.detect_margin * passing:
                notes.append(f"{d.replace('_', '-')} {key}: a must-detect sensor reads "
                             f"{detect:+.3g} above the healthy answer, hardly more than the "
                             f"must-pass {passing:+.3g} (the exhaust's own lag dwarfs the "
                             f"sensor's); the test assumes {config.detect_margin:g} × the "
                             "must-pass level")
                detect = config.detect_margin * passing
            trips = [np.array([w.extra_delay if key == "extra_delay_s" else w.tau_factor
                               for w in ws if w.direction == d]) for ws in per_trip]
            trips = [v for v in trips if v.size]
            within = _within_trip(trips)
            # a standard deviation, not a MAD: the occasional wild answer is what a test
            # that may decide on two windows must allow for
            sigma_w = max(float(np.std(within, ddof=1)) if within.size > 2 else 0.0, floor)
            medians = np.array([float(np.median(v)) for v in trips if v.size >= 2])
            center = float(np.median(medians)) if medians.size else 0.0
            sigma_b = 0.0
            if medians.size >= 3:
                sizes = np.array([v.size for v in trips if v.size >= 2], dtype=float)
                sigma_b = float(np.sqrt(between_trip_variance(
                    medians, 0.5 * np.pi * sigma_w ** 2 / sizes)))
            # f is centred at 1 by its reference, e at 0: the centre carries that offset
            mu0 = center + passing
            mu1 = center + detect
            worst = passing_levels.get(d, {}).get(key)
            if worst is not None and worst > mu0:
                # the worst-acceptable copies read more than the specification's must-pass
                # part on these answers (a delay leaks into f where the answer is clamped
                # early or the cut-off ramps): a part the monitor must pass sets μ0
                notes.append(f"{d.replace('_', '-')} {key}: the worst-acceptable copies read "
                             f"{worst:.3g}, above the must-pass level {mu0:.3g}; μ0 is theirs")
                mu0 = worst
            level = levels.get(d, {}).get(key)
            if mu1 <= mu0:  # the specification's fault reads no more than the part that passes
                mu1 = mu0 + (detect - passing)
            if level is not None:
                if level > mu0:
                    # the copies set μ1 where they read less than the specification's fault
                    # (the exhaust masks the sensor); never above it: a copy can over-read a
                    # real slow sensor (a first-order lag added to a higher-order answer)
                    mu1 = min(level, mu1)
                else:
                    notes.append(f"{d.replace('_', '-')} {key}: the injected copies read "
                                 f"{level:.3g}, within the must-pass level: this statistic "
                                 "does not see the fault there; the specification's "
                                 "must-detect level is used")
            tail = empirical_margins(within, spent, looks, spend=True, first_look=first)
            test = SequentialTest(mu0, mu1, sigma_w, sigma_b, z_fail, z_pass, tail, spent,
                                  first, looks)
            if not test.closes:
                notes.append(f"{d.replace('_', '-')} {key}: a must-detect part reads "
                             f"{mu1 - mu0:.3g} above a worst-acceptable one, less than "
                             f"z_pass·σ_b = {z_pass * sigma_b:.3g} (the scatter between "
                             "trips): no number of answers passes a part in specification "
                             "here, so this statistic fails what crosses its boundary and "
                             "leaves the direction undecided otherwise")
            tests[d][key] = test.to_dict()
            values[d][key] = test.boundary(looks)
            iso[d][key] = test.middle
            half = test.windows_to_fail(test.mu1)
            sure = test.windows_to_fail(test.mu1, z_pass)
            least = config.sequential_min_windows  # the decision's own floor
            needed[d][key] = (None if half is None else max(half, least),
                              None if sure is None else max(sure, least))
    notes.append(f"sequential test of each trip's running median per direction and statistic: "
                 f"fault when it exceeds the must-pass level by z = {z_fail:.2f} standard "
                 f"deviations at look {looks} (false alarm {alpha:g} per trip, this rule's "
                 "share of the target, shared over 2 directions and 2 statistics and spent "
                 f"over every look: equally over the {looks} looks of the longest calibration "
                 "trip, a tenth kept for the looks beyond, so that it holds however many "
                 f"windows a trip holds), pass when it lies z = "
                 f"{z_pass:.2f} below the must-detect level (miss "
                 f"{config.miss_probability:g}) and below the middle of the two levels; the "
                 f"values shown are the boundary after "
                 f"{looks} windows")
    notes.append(_windows_note(needed, 1.0 - config.miss_probability))
    if levels:
        notes.append("must-detect levels from the injected copies of the healthy trips")
    return {"rule": rule, "values": values, "isolation_values": iso, "sequential": tests,
            "windows_to_detect": {d: {k: list(v) for k, v in per.items()}
                                  for d, per in needed.items()},
            "looks": looks, "false_alarm_target": alpha,
            "miss_probability": config.miss_probability, "injected_levels": levels,
            "passing_levels": passing_levels,
            "must_detect_tau_factor": detect_f, "notes": notes}
