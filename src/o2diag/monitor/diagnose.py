"""A verdict per trip (DESIGN.md §4): ``ok``, ``fault``, ``implausible`` or ``not_evaluated``,
with the pattern, the reason, the windows that decided and the per-direction estimates."""

from __future__ import annotations

from typing import Any

import numpy as np

from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.calibration import DIRECTIONS, Calibration
from o2diag.monitor.isolation import estimates, isolate

__all__ = ["VERDICTS", "diagnose"]

#: The verdicts of DESIGN.md §4.
VERDICTS = ("ok", "fault", "implausible", "not_evaluated")


def _label(direction: str) -> str:
    return direction.replace("_", "-")


def diagnose(analysis: TripAnalysis, calibration: Calibration, rule: str | None = None
             ) -> dict[str, Any]:
    """The diagnosis object of one trip.

    Parameters
    ----------
    analysis : TripAnalysis
        The trip, analysed with the calibration's configuration.
    calibration : Calibration
        Reference and thresholds.
    rule : str, optional
        Decision rule; default the configuration's (``transitions``).
    """
    config = calibration.config
    rule = rule or config.rule
    decided = calibration.decide(analysis, rule)
    windows = calibration.transition_windows(analysis)
    est = estimates(windows)
    th = calibration.thresholds[rule]
    evaluated = sum(len(w) for w, _, _ in decided.values())
    failed = sum(sum(f) for _, f, _ in decided.values())
    faults = {d: mat for d, (_, _, mat) in decided.items() if mat.state == "fault"}
    passes = {d: mat for d, (_, _, mat) in decided.items() if mat.state == "pass"}
    deciding: list[dict[str, Any]] = []
    pattern: str | None = None
    confidence: float | None = None
    detected_at: float | None = None
    if analysis.implausible:
        verdict, reason = "implausible", analysis.implausible
    elif faults:
        verdict = "fault"
        trans = calibration.thresholds["transitions"]
        iso = trans.get("isolation_values") or trans["values"]
        if iso is not None:
            pattern, confidence = isolate(windows, iso, config)
        m, n = config.maturation_failing, config.maturation_last
        parts = []
        for d, mat in faults.items():
            wins, fails, _ = decided[d]
            at = int(mat.decided_at)  # type: ignore[arg-type]
            span = range(max(0, at - n + 1), at + 1)
            deciding += [{"direction": d, "window": i, "time": float(wins[i].start if
                                                                    rule != "transitions"
                                                                    else wins[i].time),
                          "failed": bool(fails[i])} for i in span]
            t = deciding[-1]["time"]
            detected_at = t if detected_at is None else min(detected_at, t)
            parts.append(f"{m} of the last {n} {'' if d == 'all' else _label(d) + ' '}"
                         f"windows failed (window {at}, t = {t:.1f} s)")
        reason = "; ".join(parts)
        if pattern is None:
            reason += "; the fuel cut-off answers do not name a pattern"
    elif len(passes) == len(decided) and decided:
        verdict = "ok"
        reason = ", ".join(f"{mat.evaluated} {'' if d == 'all' else _label(d) + ' '}windows "
                           f"evaluated, {mat.failed} failed" for d, mat in passes.items())
    else:
        verdict = "not_evaluated"
        need = config.maturation_last
        if rule == "transitions" and calibration.reference is None:
            reason = ("the calibration trips had no evaluable fuel cut-off answers, so the "
                      "transitions rule cannot decide; diagnose with --rule thesis or "
                      "residual_events")
        elif rule == "transitions" and analysis.fuel_cut_source is None:
            reason = ("the log shows no fuel cut-off (no cut-off flag, injection time, fuel "
                      "mass or flow, or λ target is mapped): the sensor's answer cannot be "
                      "timed")
        elif rule == "transitions" and not analysis.transitions:
            reason = "no fuel cut-off in the trip: the sensor's answer cannot be timed"
        elif rule == "transitions" and not any(np.isfinite(t.engine_speed)
                                               and t.engine_speed > 0
                                               for t in analysis.transitions):
            reason = (f"{len(analysis.transitions)} fuel cut-off edges, but no engine_speed "
                      "in the log: the answers cannot be compared with the healthy reference, "
                      "which depends on engine speed")
        else:
            reason = ("too few windows to mature: " + ", ".join(
                f"{w[2].evaluated} {'' if d == 'all' else _label(d) + ' '}of {need}"
                for d, w in decided.items()))
    directions = {d: {**est[d], "state": decided[d][2].state if d in decided else None}
                  for d in DIRECTIONS}
    notes = []
    if analysis.mixture_bias is not None and abs(analysis.mixture_bias) > \
            config.mixture_bias_limit:
        notes.append(f"median residual {analysis.mixture_bias:+.3f} in steady closed loop: "
                     "the model and the engine disagree on the mixture (an injector, the "
                     "air-mass meter, an exhaust leak, or operation the training data did not "
                     "cover); not the sensor's response")
    ran = np.isfinite(analysis.trace.predicted)
    outside = float(1.0 - analysis.trace.in_range[ran].mean()) if ran.any() else 0.0
    if outside > 0.1:
        notes.append(f"{100 * outside:.0f} % of the modelled samples lie outside the training "
                     "data's ranges (inputs, λ or |dλ/dt|): no residual there")
    numerator = verdict in ("ok", "fault")
    return {
        "kind": "diagnosis", "version": 1,
        "file": analysis.file or analysis.name, "trip": analysis.trip, "name": analysis.name,
        "trip_start_s": analysis.trip_start, "trip_end_s": analysis.trip_stop,
        "verdict": verdict, "pattern": pattern,
        "confidence": confidence, "reason": reason, "rule": rule,
        "windows_evaluated": int(evaluated), "windows_failed": int(failed),
        "directions": directions,
        "thresholds": th["values"], "detected_at_s": detected_at,
        "deciding_windows": deciding,
        "mixture_bias": analysis.mixture_bias, "notes": notes,
        "outside_training_range": outside,
        "iumpr": {"numerator": bool(numerator), "denominator": analysis.iumpr["denominator"],
                  "conditions": analysis.iumpr},
        "transitions": {"found": len(analysis.transitions), "evaluated": len(windows),
                        "fuel_cut_source": analysis.fuel_cut_source},
    }
