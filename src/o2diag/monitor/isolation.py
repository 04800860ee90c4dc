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
two medians, each relative to its must-detect severity.

The confidence is the share of bootstrap resamples of the trip's answers (per direction,
with replacement) that give the same pattern: it says how firmly this trip's data support
the pattern; ``o2diag evaluate`` checks it against the accuracy it achieves (reliability).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

import numpy as np

from o2diag.monitor.config import MonitorConfig
from o2diag.monitor.reference import DIRECTIONS, TransitionWindow, detect_factor

__all__ = ["estimates", "isolate", "model_form", "pattern_of_directions",
           "strongest_pattern"]


def _scores(med: Mapping[str, tuple[float, float]], config: MonitorConfig,
            detect: Mapping[str, float]) -> tuple[dict[str, float], dict[str, float]]:
    """Severity scores per direction, 1 at the must-detect severity: of the delay, and of the
    slowness, where a must-detect sensor reads ``detect[d]`` in f (1 + (k − 1)·τ_nom/τ_ref)."""
    delay_score = {d: e / config.must_detect_delay for d, (e, _) in med.items()
                   if np.isfinite(e)}
    slow_score = {d: (f - 1.0) / (detect.get(d, config.must_detect_factor) - 1.0)
                  for d, (_, f) in med.items() if np.isfinite(f)}
    return delay_score, slow_score


def _named(affected: Sequence[str], delay_score: Mapping[str, float],
           slow_score: Mapping[str, float]) -> str:
    """The pattern of the affected directions, delay or slow by the larger score."""
    delay = max(delay_score[d] for d in affected)
    slow = max(slow_score[d] for d in affected)
    where = "symmetric" if len(affected) == 2 else affected[0]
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
                   config.must_pass_factor + 0.1) for d in DIRECTIONS}


def _pattern(med: Mapping[str, tuple[float, float]], thresholds: Mapping[str, Any] | None,
             config: MonitorConfig, detect: Mapping[str, float] | None = None,
             in_specification: Collection[str] = ()) -> str | None:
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
                  slow_score)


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
        se = 1.2533 / np.sqrt(e.size)
        out[d] = {"extra_delay_s": float(np.median(e)), "tau_factor": float(np.median(f)),
                  "n": int(e.size),
                  "extra_delay_s_uncertainty": float(se * np.std(e)) if e.size > 1 else None,
                  "tau_factor_uncertainty": float(se * np.std(f)) if e.size > 1 else None}
    return out


def isolate(windows: Sequence[TransitionWindow], thresholds: Mapping[str, Any],
            config: MonitorConfig, in_specification: Collection[str] = ()
            ) -> tuple[str | None, float | None]:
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
    """
    by_dir = {d: np.array([[w.extra_delay, w.tau_factor] for w in windows
                           if w.direction == d]).reshape(-1, 2) for d in DIRECTIONS}
    nan2 = (float("nan"), float("nan"))
    med = _medians(windows)
    detect = _detect_levels(windows, config)
    pattern = _pattern(med, thresholds, config, detect, in_specification)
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
        same += _pattern(draw, thresholds, config, detect, in_specification) == pattern
    return pattern, same / config.bootstrap


def pattern_of_directions(windows: Sequence[TransitionWindow], directions: Sequence[str],
                          config: MonitorConfig,
                          in_specification: Collection[str] | None = None) -> str | None:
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
    """
    med = _medians(windows)
    mine = [d for d in DIRECTIONS if d in directions and np.isfinite(med[d][0])]
    if not mine:
        return None
    delay_score, slow_score = _scores(med, config, _detect_levels(windows, config))
    if in_specification is not None:
        score = {d: max(delay_score[d], slow_score[d]) for d in delay_score}
        mine = _affected(mine, score, config, in_specification)
    return _named(mine, delay_score, slow_score)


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
