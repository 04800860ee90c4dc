"""Which of the six patterns (DESIGN.md §1), with a confidence and per-direction estimates.

Per direction, the trip's median extra dead time and time-constant factor of its fuel
cut-off answers (:class:`~o2diag.monitor.reference.AnswerWindow`) estimate the sensor's
ΔT and k in that direction. Once a trip is detected, a direction is affected when its median
crosses the data-calibrated limit above the must-pass sensor (the detection thresholds may sit
higher, at the middle of the grey zone), or when it carries at least half the severity of the
strongest direction and more than a sensor within specification could (the apparent k of the
two directions are not equally sensitive, so a symmetric fault near the limit can cross in one
direction only);
both directions make a symmetric pattern, one an asymmetric one (rich-to-lean = λ rising,
the entry into a cut-off; lean-to-rich = λ falling, its exit). Delay against slow compares the
two medians, each relative to its must-detect severity; where the calibration injected
threshold parts, by the form whose signature on this car's answers explains the trip's
medians (:func:`form_signatures`): on a logger that samples an answer a few times, a lag
reads mostly as dead time, and only the copies show how much.

The confidence is the share of bootstrap resamples of the trip's answers (per direction,
with replacement) that give the same pattern: it says how firmly this trip's data support
the pattern; ``o2diag evaluate`` checks it against the accuracy it achieves (reliability).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.monitor.config import DEFAULT, DETECT_ABOVE_PASS, MEDIAN_SE, MonitorConfig
from o2diag.monitor.reference import DIRECTIONS, TransitionWindow, detect_factor

__all__ = ["dead_time_first", "estimates", "form_signatures", "isolate", "model_form",
           "pattern_of_directions", "strongest_pattern"]

FloatArray = NDArray[np.float64]

#: Fewest injected copies per form and direction for a signature [-].
_MIN_COPIES = 2


def _scores(med: Mapping[str, tuple[float, float]], config: MonitorConfig,
            detect: Mapping[str, float]) -> tuple[dict[str, float], dict[str, float]]:
    """Severity scores per direction, 1 at the must-detect severity: of the delay, and of the
    slowness, where a must-detect sensor reads ``detect[d]`` in f (1 + (k − 1)·τ_nom/τ_ref)."""
    delay_score = {d: e / config.must_detect_delay for d, (e, _) in med.items()
                   if np.isfinite(e)}
    slow_score = {d: (f - 1.0) / (detect.get(d, config.must_detect_factor) - 1.0)
                  for d, (_, f) in med.items() if np.isfinite(f)}
    return delay_score, slow_score


def form_signatures(healthy: Sequence[Sequence[TransitionWindow]],
                    faulty: Sequence[Sequence[TransitionWindow]],
                    patterns: Sequence[str | None],
                    floors: tuple[float, float] = (DEFAULT.spread_floor_delay,
                                                   DEFAULT.spread_floor_factor)
                    ) -> dict[str, dict[str, list[float]]] | None:
    """What each fault form does to a direction's medians on this car's answers, from the
    injected must-detect copies of the healthy trips: per direction, the healthy trips'
    centre and spread of (e, f), and the copies' median (e, f) of the delay patterns and of
    the slow patterns acting there, less the centre, in units of that spread. A direction has
    signatures only where two copies of each form exist and a trip of two answers could tell
    the forms apart (each signature 2 standard errors of such a trip's median away from the
    healthy centre and from the other's line); None where no direction has them.

    Parameters
    ----------
    healthy : sequence of sequences of TransitionWindow
        Per healthy trip, its answers.
    faulty : sequence of sequences of TransitionWindow
        Per injected copy, its answers.
    patterns : sequence of str or None
        Each copy's injected pattern.
    floors : (float, float)
        Smallest spread of e [s] and f [-] (``spread_floor_delay``, ``spread_floor_factor``).

    Examples
    --------
    >>> from o2diag.monitor.reference import AnswerWindow
    >>> def trip(d, e, f):
    ...     return [AnswerWindow(i, d, float(i), e + 0.01 * (i % 3), f + 0.05 * (i % 2))
    ...             for i in range(6)]
    >>> healthy = [trip("rich_to_lean", 0.0, 1.0), trip("rich_to_lean", 0.01, 1.05)]
    >>> copies = [trip("rich_to_lean", 0.3, 1.0), trip("rich_to_lean", 0.31, 1.0),
    ...           trip("rich_to_lean", 0.08, 1.2), trip("rich_to_lean", 0.09, 1.25)]
    >>> sig = form_signatures(healthy, copies, ["rich_to_lean_delay", "symmetric_delay",
    ...                                         "rich_to_lean_slow", "symmetric_slow"])
    >>> sorted(sig), [round(v, 1) for v in sig["rich_to_lean"]["slow"]]
    (['rich_to_lean'], [8.0, 4.0])
    """
    def answers(trips: Sequence[Sequence[TransitionWindow]], d: str) -> list[FloatArray]:
        """Per trip with answers in ``d``, their (e, f)."""
        rows = (np.array([[w.extra_delay, w.tau_factor] for w in ws if w.direction == d])
                for ws in trips)
        return [v for v in rows if v.size]

    out: dict[str, dict[str, list[float]]] = {}
    for d in DIRECTIONS:
        healthy_d = answers(healthy, d)
        if len(healthy_d) < 2:
            continue
        h = [np.median(v, axis=0) for v in healthy_d]
        centre = np.median(np.array(h), axis=0)
        # the answers' spread within a trip sets the units, above the floors
        dev = np.concatenate([v - m for v, m in zip(healthy_d, h, strict=True)])
        scale = np.maximum(np.std(dev, axis=0), list(floors))
        sig: dict[str, list[float]] = {"centre": centre.tolist(), "scale": scale.tolist()}
        for form in ("delay", "slow"):
            mine = [ws for ws, p in zip(faulty, patterns, strict=True)
                    if p in (f"{d}_{form}", f"symmetric_{form}")]
            rows = [np.median(v, axis=0) for v in answers(mine, d)]
            if len(rows) < _MIN_COPIES:
                break
            sig[form] = ((np.median(np.array(rows), axis=0) - centre) / scale).tolist()
        else:
            a, b = np.array(sig["delay"]), np.array(sig["slow"])
            # two forms a trip of two answers can tell apart at 2 standard errors of its
            # median (1.2533/√2 answers' spreads): the delay beyond the healthy answers, and
            # the slow part off the delay's line
            apart = 2.0 * MEDIAN_SE / np.sqrt(2.0)
            if np.linalg.norm(a) >= apart:
                u = a / np.linalg.norm(a)
                if np.linalg.norm(b - (b @ u) * u) >= apart:
                    out[d] = sig
    return out or None


def _form_misfit(med: Mapping[str, tuple[float, float]], directions: Sequence[str],
                 signatures: Mapping[str, Mapping[str, Sequence[float]]]
                 ) -> tuple[float, float] | None:
    """How badly the delay form and the slow form explain the directions' medians: the
    squared distance, in the answers' spreads, from each form's signature scaled to fit
    (never below zero), summed over the directions; None where a direction has none."""
    misfit = np.zeros(2)
    for d in directions:
        sig = signatures.get(d)
        e, f = med[d]
        if sig is None or not (np.isfinite(e) and np.isfinite(f)):
            return None
        r = (np.array([e, f]) - np.asarray(sig["centre"])) / np.asarray(sig["scale"])
        for i, form in enumerate(("delay", "slow")):
            v = np.asarray(sig[form], dtype=np.float64)
            size = max(float(r @ v) / float(v @ v), 0.0)
            misfit[i] += float(np.sum((r - size * v) ** 2))
    return float(misfit[0]), float(misfit[1])


def _named(affected: Sequence[str], delay_score: Mapping[str, float],
           slow_score: Mapping[str, float],
           med: Mapping[str, tuple[float, float]] | None = None,
           signatures: Mapping[str, Mapping[str, Sequence[float]]] | None = None) -> str:
    """The pattern of the affected directions, delay or slow by the larger score; where
    ``signatures`` covers every affected direction, by the form whose copies' signature
    explains the medians better."""
    misfit = (_form_misfit(med, affected, signatures)
              if signatures is not None and med is not None else None)
    where = "symmetric" if len(affected) == 2 else affected[0]
    if misfit is not None:
        return f"{where}_{'delay' if misfit[0] <= misfit[1] else 'slow'}"
    delay = max(delay_score[d] for d in affected)
    slow = max(slow_score[d] for d in affected)
    return f"{where}_{'delay' if delay >= slow else 'slow'}"


def _medians(windows: Sequence[TransitionWindow]) -> dict[str, tuple[float, float]]:
    """Per direction, the median (e, f) of the answers (NaN where there are none)."""
    out = {}
    for d in DIRECTIONS:
        v = np.array([[w.extra_delay, w.tau_factor] for w in windows
                      if w.direction == d]).reshape(-1, 2)
        out[d] = (tuple(np.median(v, axis=0)) if v.size else (float("nan"), float("nan")))
    return out


def _detect_levels(windows: Sequence[TransitionWindow], config: MonitorConfig
                   ) -> dict[str, float]:
    """Per direction, f of a must-detect sensor on these answers (above the must-pass)."""
    return {d: max(detect_factor(windows, d, config.must_detect_factor),
                   config.must_pass_factor + DETECT_ABOVE_PASS) for d in DIRECTIONS}


def _pattern(med: Mapping[str, tuple[float, float]], thresholds: Mapping[str, Any] | None,
             config: MonitorConfig, detect: Mapping[str, float] | None = None,
             in_specification: Collection[str] = (),
             signatures: Mapping[str, Any] | None = None) -> str | None:
    """The pattern of the directions whose medians cross ``thresholds`` (None: of the
    strongest direction), with any other carrying at least half its severity unless its own
    test reads it within specification (``in_specification``)."""
    delay_score, slow_score = _scores(med, config, detect or {})
    score = {d: max(delay_score[d], slow_score[d]) for d in delay_score}
    if thresholds is None:
        crossed = [max(score, key=score.__getitem__)] if score else []
    else:
        crossed = [d for d, (e, f) in med.items()
                   if np.isfinite(e) and (e >= thresholds[d]["extra_delay_s"]
                                          or f >= thresholds[d]["tau_factor"])]
    if not crossed:
        return None
    return _named(_affected(crossed, score, config, in_specification), delay_score,
                  slow_score, med, signatures)


def _affected(crossed: Sequence[str], score: Mapping[str, float], config: MonitorConfig,
              in_specification: Collection[str]) -> list[str]:
    """The directions of a pattern: those that crossed, and any other that carries at least
    half the strongest one's severity and more than a sensor in specification could, unless
    its own test reads it within specification (a direction is not part of the pattern
    because another direction's severity makes its noisier statistic look large: a healthy
    direction whose f reads high on a log whose trips scatter)."""
    floor = max(config.must_pass_delay / config.must_detect_delay,
                (config.must_pass_factor - 1.0) / (config.must_detect_factor - 1.0))
    strongest = max(score[d] for d in crossed)
    return [d for d in score if d in crossed
            or (d not in in_specification and score[d] >= 0.5 * strongest
                and score[d] > floor)]


def estimates(windows: Sequence[TransitionWindow]) -> dict[str, dict[str, Any]]:
    """Per direction: median extra delay and time-constant factor, with their uncertainty
    (1.2533 σ / √n, the standard error of a median) and the number of answers.

    Parameters
    ----------
    windows : sequence of TransitionWindow
        One trip's evaluated answers.
    """
    out: dict[str, dict[str, Any]] = {}
    for d in DIRECTIONS:
        e = np.array([w.extra_delay for w in windows if w.direction == d])
        f = np.array([w.tau_factor for w in windows if w.direction == d])
        if e.size == 0:
            out[d] = {"extra_delay_s": None, "tau_factor": None, "n": 0,
                      "extra_delay_s_uncertainty": None, "tau_factor_uncertainty": None}
            continue
        se = MEDIAN_SE / np.sqrt(e.size)
        out[d] = {"extra_delay_s": float(np.median(e)), "tau_factor": float(np.median(f)),
                  "n": int(e.size),
                  "extra_delay_s_uncertainty": float(se * np.std(e)) if e.size > 1 else None,
                  "tau_factor_uncertainty": float(se * np.std(f)) if e.size > 1 else None}
    return out


def isolate(windows: Sequence[TransitionWindow], thresholds: Mapping[str, Any],
            config: MonitorConfig, in_specification: Collection[str] = (),
            signatures: Mapping[str, Any] | None = None) -> tuple[str | None, float | None]:
    """The pattern of a trip's answers and the bootstrap confidence in it.

    Parameters
    ----------
    windows : sequence of TransitionWindow
        One trip's evaluated answers.
    thresholds : mapping
        Per direction ``{"extra_delay_s": J, "tau_factor": J}``.
    config : MonitorConfig
        Must-detect severities, bootstrap size and seed.
    in_specification : collection of str, optional
        Directions whose own test reads them within specification (their medians no more
        than z_pass standard deviations above the must-pass level): part of the pattern only
        where their medians cross ``thresholds``, not for carrying half another direction's
        severity.
    signatures : mapping, optional
        :func:`form_signatures` of the calibration: delay or slow by them.
    """
    by_dir = {d: np.array([[w.extra_delay, w.tau_factor] for w in windows
                           if w.direction == d]).reshape(-1, 2) for d in DIRECTIONS}
    nan2 = (float("nan"), float("nan"))
    med = _medians(windows)
    detect = _detect_levels(windows, config)
    pattern = _pattern(med, thresholds, config, detect, in_specification, signatures)
    if pattern is None:
        return None, None
    rng = np.random.default_rng(config.random_state)
    same = 0
    for _ in range(config.bootstrap):
        draw = {}
        for d, v in by_dir.items():
            if v.size:
                pick = v[rng.integers(0, v.shape[0], v.shape[0])]
                draw[d] = tuple(np.median(pick, axis=0))
            else:
                draw[d] = nan2
        same += _pattern(draw, thresholds, config, detect, in_specification,
                         signatures) == pattern
    return pattern, same / config.bootstrap


def pattern_of_directions(windows: Sequence[TransitionWindow], directions: Sequence[str],
                          config: MonitorConfig,
                          in_specification: Collection[str] | None = None,
                          signatures: Mapping[str, Any] | None = None) -> str | None:
    """The pattern of directions a decision faulted, where the trip's final medians no longer
    cross a threshold (the sequential test decided on an earlier look): symmetric when both
    faulted, else that direction; delay or slow by which statistic lies further towards its
    must-detect level. With ``in_specification`` given, the other direction joins as in
    :func:`isolate` (half the severity, more than a part in specification could, and not read
    within specification by its own test): a symmetric fault whose second direction reads
    beyond the must-pass part but did not fault is symmetric.

    Parameters
    ----------
    windows : sequence of TransitionWindow
        The trip's evaluated answers.
    directions : sequence of str
        The directions that faulted.
    config : MonitorConfig
        Must-detect severities.
    in_specification : collection of str, optional
        Directions whose own test reads them within specification; None: the faulted
        directions alone.
    signatures : mapping, optional
        :func:`form_signatures` of the calibration: delay or slow by them.
    """
    med = _medians(windows)
    mine = [d for d in DIRECTIONS if d in directions and np.isfinite(med[d][0])]
    if not mine:
        return None
    delay_score, slow_score = _scores(med, config, _detect_levels(windows, config))
    if in_specification is not None:
        score = {d: max(delay_score[d], slow_score[d]) for d in delay_score}
        mine = _affected(mine, score, config, in_specification)
    return _named(mine, delay_score, slow_score, med, signatures)


def dead_time_first(windows: Sequence[TransitionWindow], thresholds: Mapping[str, Any]
                    ) -> str | None:
    """The pattern of answers to commanded steps near λ 1 (an active test), named by the dead
    time first: where a direction's median e crosses its limit, a delay there (both: a
    symmetric delay); else where f crosses, a lag there; None where neither does. A direction
    that crosses with less than half the excess of the strongest one (over e 0, f 1) is left
    out: in closed loop the controller's answer to one slow direction slows the other's too.

    With no clamp to cut the answer short, a first-order fit with dead time separates the
    two forms: a lag does not move T_d. A delay does move the apparent τ, of both
    directions, in closed loop: the controller, still tracking, answers the late reading,
    so f cannot tell the forms apart there, and e decides.

    Parameters
    ----------
    windows : sequence of TransitionWindow
        One trip's evaluated answers.
    thresholds : mapping
        Per direction ``{"extra_delay_s": J, "tau_factor": J}`` (the isolation limits).

    Examples
    --------
    >>> from o2diag.monitor.reference import AnswerWindow
    >>> late = [AnswerWindow(i, d, float(i), e, f) for i, (d, e, f) in enumerate(
    ...     [("lean_to_rich", 0.27, 2.7), ("rich_to_lean", 0.0, 2.3)] * 3)]
    >>> limits = {d: {"extra_delay_s": 0.17, "tau_factor": 2.2}
    ...           for d in ("rich_to_lean", "lean_to_rich")}
    >>> dead_time_first(late, limits)
    'lean_to_rich_delay'
    """
    med = _medians(windows)

    def beyond(index: int, key: str) -> list[str]:
        crossed = [d for d in DIRECTIONS if d in thresholds and np.isfinite(med[d][index])
                   and med[d][index] >= thresholds[d][key]]
        # excess over a healthy answer (e 0, f 1): a direction carrying less than half the
        # strongest one's is the loop's reaction to it, not part of the pattern
        excess = {d: med[d][index] - float(index) for d in crossed}
        return [d for d in crossed if excess[d] >= 0.5 * max(excess.values())]

    for form, found in (("delay", beyond(0, "extra_delay_s")), ("slow", beyond(1, "tau_factor"))):
        if found:
            return f"{'symmetric' if len(found) == 2 else found[0]}_{form}"
    return None


def strongest_pattern(windows: Sequence[TransitionWindow], config: MonitorConfig
                      ) -> str | None:
    """The pattern of the direction whose medians lie furthest towards their must-detect
    levels, with the other direction where it carries at least half that severity and more
    than a sensor in specification could: a fault decided on an earlier look, named without
    limits.

    Parameters
    ----------
    windows : sequence of TransitionWindow
        The trip's evaluated answers.
    config : MonitorConfig
        Must-detect severities.
    """
    med = {d: v for d, v in _medians(windows).items() if np.isfinite(v[0])}
    return _pattern(med, None, config, _detect_levels(windows, config)) if med else None


def model_form(estimates: Sequence[Any], directions: Sequence[str]) -> str | None:
    """Delay or slow, from the model-based estimates' own fits: the form whose best fit left
    the smaller error, summed over the trip's stretches in ``directions``. A delay and a lag
    both raise ΔT̂ and k̂ when each is fitted alone, so their sizes cannot tell them apart;
    which one explains the reading better can.

    Parameters
    ----------
    estimates : sequence of ModelEstimate
        The trip's stretches (:attr:`TripAnalysis.model_estimates`).
    directions : sequence of str
        The directions that decided the fault.
    """
    mine = [e for e in estimates if e.direction in directions
            and np.isfinite(e.loss_delay) and np.isfinite(e.loss_slow)]
    if not mine:
        return None
    delay = sum(e.loss_delay * e.samples for e in mine)
    slow = sum(e.loss_slow * e.samples for e in mine)
    return "delay" if delay <= slow else "slow"
