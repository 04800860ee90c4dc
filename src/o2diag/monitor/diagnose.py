"""A verdict per trip (DESIGN.md §4): ``ok``, ``fault``, ``implausible`` or ``not_evaluated``,
with the pattern, the reason, the windows that decided and the per-direction estimates."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.asymmetry import RiseShareTest
from o2diag.monitor.calibration import DIRECTIONS, Calibration, not_capable
from o2diag.monitor.decision import SequentialTest
from o2diag.monitor.isolation import (
    dead_time_first,
    estimates,
    isolate,
    model_form,
    pattern_of_directions,
    strongest_pattern,
)
from o2diag.monitor.reference import AnswerWindow
from o2diag.monitor.rules import CombinedRule, Decision, ModelRule, TransitionsRule
from o2diag.monitor.thresholds import STATISTIC_SYMBOLS

__all__ = ["VERDICTS", "decided_windows", "diagnose", "diagnose_trips"]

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
        Decision rule; default the configuration's (``combined``).
    """
    rule = rule or calibration.config.rule
    return _diagnosis(analysis, calibration, rule, calibration.decide(analysis, rule))


def _diagnosis(analysis: TripAnalysis, calibration: Calibration, rule: str,
               decision: Decision) -> dict[str, Any]:
    """:func:`diagnose` with the rule's decision on the trip already made."""
    config = calibration.config
    start = float(analysis.trip_start or 0.0)  # times are the trip's, from its start
    decided = decision.directions
    cut_answers = calibration.answers(analysis, "transitions")
    model_answers = calibration.answers(analysis, "model")
    active_answers = calibration.answers(analysis, "active")
    joint_answers = _joint_answers(calibration, analysis)
    windows, iso = _isolation_inputs(calibration, decision, cut_answers)
    est = estimates(windows)
    th = calibration.thresholds[rule]
    evaluated = sum(len(v.windows) for v in decided.values())
    failed = sum(sum(v.failed) for v in decided.values())
    faults = decision.faults
    passes = {d: v.maturity for d, v in decided.items() if v.maturity.state == "pass"}
    incapable = not_capable(calibration, rule)
    deciding: list[dict[str, Any]] = []
    pattern: str | None = None
    confidence: float | None = None
    detected_at: float | None = None
    if analysis.implausible:
        verdict, reason = "implausible", analysis.implausible
    elif faults:
        verdict = "fault"
        model_only = all(dd.source == "model" for dd in faults.values())
        within = _within_specification(calibration, decision)
        joint = (_joint_isolation(calibration, analysis, joint_answers, list(faults), within)
                 if model_only else None)
        # where the active test found the fault, its answers in both directions name it
        active_limits = (calibration.isolation_values("active")
                         if any(dd.source == "active" for dd in faults.values()) else None)
        if joint is not None:
            pattern, confidence = joint
        elif active_limits is not None and (named := dead_time_first(active_answers,
                                                                     active_limits)):
            pattern, confidence = named, None
        elif iso is not None:
            signatures = _signatures(calibration, decision)
            pattern, confidence = isolate(windows, iso, config, in_specification=within,
                                          signatures=signatures)
            if pattern is None:  # decided on an earlier look: name it by what faulted
                pattern = pattern_of_directions(windows, list(faults), config, within,
                                                signatures)
        if pattern is not None and model_only:
            # the model-based estimates name the form by which of the two fits explains the
            # reading better, not by the sizes of ΔT̂ and k̂
            where = pattern.rsplit("_", 1)[0]
            form = model_form(analysis.model_estimates,
                              list(DIRECTIONS) if where == "symmetric" else [where])
            if form is not None:
                pattern = f"{where}_{form}"
        by_share = _share_pattern(calibration, rule, analysis, faults, pattern)
        if by_share is not None:
            pattern, confidence = by_share, None
        m, n = config.maturation_failing, config.maturation_last
        parts = []
        for d, dd in faults.items():
            if dd.source == "asymmetry":
                t = float(analysis.trace.time[-1]) if analysis.trace.time.size else 0.0
                deciding.append({"direction": d, "window": None, "source": "asymmetry",
                                 "time": t, "failed": True})
                detected_at = t if detected_at is None else min(detected_at, t)
                words = _share_words(calibration, rule, analysis, d)
                parts.append(f"the {_label(d)} rise share in closed loop lies beyond the "
                             f"rise-share test's boundary ({words})")
                continue
            at = int(dd.maturity.decided_at)  # type: ignore[arg-type]
            span = range(0 if dd.method == "sequential" else max(0, at - n + 1), at + 1)
            deciding += [{"direction": d, "window": i, "source": dd.source,
                          "time": float(dd.windows[i].time if hasattr(dd.windows[i], "time")
                                        else dd.windows[i].start),
                          "failed": bool(dd.failed[i])} for i in span]
            t = deciding[-1]["time"]
            detected_at = t if detected_at is None else min(detected_at, t)
            what = "" if d == "all" else _label(d) + " "
            via = "" if dd.source == rule else f" ({_SOURCE[dd.source]})"
            into = t - start  # a piece of a long log starts late in it
            if dd.method == "sequential":
                unit = "stretches" if dd.source == "model" else "answers"
                parts.append(f"the running median of {at + 1} {what}{unit}{via} crossed the "
                             f"sequential test's boundary ({into:.1f} s into the trip)")
            else:
                parts.append(f"{m} of the last {n} {what}windows{via} failed (window {at}, "
                             f"{into:.1f} s into the trip)")
        reason = "; ".join(parts)
        if pattern is None:
            reason += "; the answers do not name a pattern"
        elif by_share is not None:
            where = pattern.rsplit("_", 1)[0]
            reason += (f"; named slow {_label(where)} by the rise share in closed loop "
                       f"({_share_words(calibration, rule, analysis, where)})")
        elif joint is not None:
            reason += ("; the pattern's directions from the stretches with both directions "
                       "fitted together")
    elif len(passes) == len(decided) and decided and not set(passes) & set(incapable):
        verdict = "ok"
        reason = _passed(passes, decided, rule)
    elif len(passes) == len(decided) and decided:
        # every direction passed, but where the calibration cannot find its must-detect
        # copies a pass is no evidence: not evaluated there (never ok without evidence)
        verdict = "not_evaluated"
        reason = "; ".join([incapable[d] for d in passes if d in incapable]
                           + [f"passed: {_passed({d: m}, decided, rule)}"
                              for d, m in passes.items() if d not in incapable])
    else:
        verdict = "not_evaluated"
        need = config.maturation_last
        # the combined rule fell back on the cut-off answers alone: say why they did not decide
        cut_off = rule == "transitions" or (rule == "combined" and not model_answers)
        if not np.isfinite(analysis.trace.measured).any():
            reason = ("the λ reading holds no number in this trip (every sample of the "
                      "model's output channel is missing): there is nothing to judge")
        elif rule in ("model", "combined") and not calibration.rule(rule).calibrated:
            reason = ("the calibration trips gave too few model-based estimates, so the "
                      f"{rule} rule cannot decide; " + "; ".join(th.get("notes", [])))
        elif rule == "active" and not calibration.rule(rule).calibrated:
            reason = ("the calibration trips held too few answers to an active test's "
                      "set-point steps, so the active rule cannot decide; "
                      + "; ".join(th.get("notes", [])))
        elif rule == "active" and not analysis.active:
            reason = ("no step of a logged λ set point in the trip (no active test ran, or "
                      "lambda_setpoint is not mapped): the sensor's answer cannot be timed")
        elif rule in ("thesis", "residual_events") and not calibration.rule(rule).calibrated:
            reason = (f"the {rule} rule is not calibrated, so it cannot decide"
                      + "".join(f"; {n}" for n in th.get("notes", [])))
        elif (rule == "combined" and calibration.rule("active").calibrated
              and not active_answers and not cut_answers and not model_answers):
            reason = _no_active_answer(analysis)
        elif not analysis.model_estimates and (rule == "model" or (
                isinstance(combined := calibration.rule(rule), CombinedRule)
                and combined.uses_model
                and not any(t.evaluable for t in analysis.transitions))):
            reason = ("no stretch of the trip gives a model-based estimate: it needs the "
                      f"engine warm (coolant ≥ {config.coolant_min:g} °C and near the "
                      "training data's), the sensor ready, and λ̂ moving inside the training "
                      "ranges" + ("" if rule == "model" else
                                  "; nor does the trip hold an evaluable fuel cut-off answer"))
        elif cut_off and calibration.reference is None:
            reason = ("the calibration trips had no evaluable fuel cut-off answers, so the "
                      "transitions rule cannot decide; diagnose with --rule thesis or "
                      "residual_events")
        elif cut_off and analysis.fuel_cut_source is None:
            reason = ("the log shows no fuel cut-off (no cut-off flag, injection time, fuel "
                      "mass or flow, or λ target is mapped): the sensor's answer cannot be "
                      "timed")
        elif cut_off and not analysis.transitions:
            reason = "no fuel cut-off in the trip: the sensor's answer cannot be timed"
        elif cut_off and not any(np.isfinite(t.engine_speed) and t.engine_speed > 0
                                 for t in analysis.transitions):
            reason = (f"{len(analysis.transitions)} fuel cut-off edges, but no engine_speed "
                      "in the log: the answers cannot be compared with the healthy reference, "
                      "which depends on engine speed")
        else:
            parts = []
            for d, v in decided.items():
                what = "" if d == "all" else _label(d) + " "
                if v.method == "sequential":
                    unit = "stretches" if v.source == "model" else "answers"
                    least = config.sequential_min_windows
                    bias = analysis.mixture_bias
                    if v.source == "model" and bias is not None and \
                            abs(bias) > config.mixture_bias_limit:
                        parts.append(f"{what}{unit} not judged (the model and the engine "
                                     f"disagree on the mixture, median residual {bias:+.3f})")
                    elif v.maturity.evaluated < least:
                        parts.append(f"{v.maturity.evaluated} {what}{unit} of {least}")
                    else:
                        parts.append(f"{what}undecided after {v.maturity.evaluated} {unit} "
                                     "(the running median lies between the pass and fault "
                                     f"boundaries{_windows_needed(calibration, v.source, d)})")
                else:
                    parts.append(f"{v.maturity.evaluated} {what}of {need}")
            reason = "too few windows to mature: " + ", ".join(parts)
            reason += "".join(f"; {incapable[d]}" for d in passes if d in incapable)
    directions = {d: {**est[d], "state": decided[d].maturity.state if d in decided else None,
                      "source": decided[d].source if d in decided else None,
                      "capable": d not in incapable}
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
    if outside > config.outside_note_share:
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
        "detected_after_s": (None if detected_at is None
                             else detected_at - start),
        "deciding_windows": deciding,
        "windows": decided_windows(decided),
        "mixture_bias": analysis.mixture_bias, "notes": notes,
        "outside_training_range": outside,
        "iumpr": {"numerator": bool(numerator), "denominator": analysis.iumpr["denominator"],
                  "conditions": analysis.iumpr},
        "transitions": {"found": len(analysis.transitions),
                        "evaluated": len(cut_answers),
                        "fuel_cut_source": analysis.fuel_cut_source},
        "active": {"found": len(analysis.active),
                   "evaluated": len(active_answers)},
        "model_estimates": _model_summary(analysis, calibration.rules["model"].calibrated,
                                          model_answers, joint_answers),
        "rise_share": _share_summary(calibration, rule, analysis),
    }


def _no_active_answer(analysis: TripAnalysis) -> str:
    """Why a trip of a car whose active test decides gave no answer to judge."""
    steps = analysis.active
    if not steps:
        head = ("no active test ran in this trip (no step of the logged λ set point: its "
                "enable conditions, warm, in closed loop at a held operating point, did not "
                "hold long enough)")
    else:
        why = Counter(s.reason for s in steps if s.reason).most_common(1)
        most = why[0][0] if why else "not judged"
        head = (f"the active test's {len(steps)} set-point steps gave no answer to judge "
                f"(most: {most})")
    return head + "; no fuel cut-off answer or model-based estimate decides instead"


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def decided_windows(directions: dict[str, Any]) -> list[dict[str, Any]]:
    """Every window the decision judged, with the flag it gave: what the report draws.

    An answer (cut-off, active test, model stretch) gives its ``time`` [s], ``extra_delay_s``
    (e) [s] and ``tau_factor`` (f) [-]; a residual window its ``time`` (start) and ``stop``
    [s], ``mean`` (μ_r) and ``std`` (σ_r) [-]. ``failed`` is the decision's own flag: beyond
    the thresholds (m of n), or beyond the middle of μ0 and μ1 in either statistic
    (sequential).

    Parameters
    ----------
    directions : mapping of str to DirectionDecision
        A decision's directions (:attr:`~o2diag.monitor.rules.Decision.directions`).
    """
    out: list[dict[str, Any]] = []
    for d, dd in directions.items():
        for w, failed in zip(dd.windows, dd.failed, strict=True):
            if isinstance(w, AnswerWindow):
                out.append({"direction": d, "source": w.source, "time": float(w.time),
                            "extra_delay_s": _finite(w.extra_delay),
                            "tau_factor": _finite(w.tau_factor), "failed": bool(failed)})
            else:
                out.append({"direction": d, "source": dd.source, "time": float(w.start),
                            "stop": float(w.stop), "mean": _finite(w.mean),
                            "std": _finite(w.std), "failed": bool(failed)})
    return sorted(out, key=lambda w: w["time"])


def _passed(passes: dict[str, Any], decided: dict[str, Any], rule: str) -> str:
    """What passed: windows evaluated and failed per direction."""
    return ", ".join(
        f"{mat.evaluated} {'' if d == 'all' else _label(d) + ' '}windows"
        f"{'' if decided[d].source == rule else ' (' + _SOURCE[decided[d].source] + ')'} "
        f"evaluated, {mat.failed} failed" for d, mat in passes.items())


def _share_test(calibration: Calibration, rule: str) -> RiseShareTest | None:
    combined = calibration.rules.get(rule)
    return combined.asymmetry if isinstance(combined, CombinedRule) else None


def _share_pattern(calibration: Calibration, rule: str, analysis: TripAnalysis,
                   faults: dict[str, Any], pattern: str | None) -> str | None:
    """The slow pattern the rise share names for a fault: the direction the share failed
    where it alone found the fault, else the one it reads slow
    (:meth:`~o2diag.monitor.asymmetry.RiseShareTest.slower`) where the pattern named
    otherwise is that direction's, symmetric or none (a delay does not move the share, a lag
    in both directions neither). None: the name stands (or is already that)."""
    test = _share_test(calibration, rule)
    if test is None or analysis.rise_share is None:
        return None
    alone = [d for d, dd in faults.items() if dd.source == "asymmetry"]
    named: str | None = None
    if alone and len(alone) == len(faults):
        named = f"{alone[0]}_slow" if len(alone) == 1 else None
    else:
        slow = test.slower(analysis.rise_share)
        where = None if pattern is None else pattern.rsplit("_", 1)[0]
        if slow is not None and where in (None, "symmetric", slow):
            named = f"{slow}_slow"
    return None if named == pattern else named


def _share_words(calibration: Calibration, rule: str, analysis: TripAnalysis,
                 direction: str) -> str:
    test = _share_test(calibration, rule)
    share = analysis.rise_share
    if test is None or share is None or direction not in DIRECTIONS:
        return "no rise share"
    return (f"share {share.share:.3f} of {share.steps} steps against the healthy "
            f"{test.centre:.3f}: {test.deviation(share, direction):+.3f} toward a slow "
            f"sensor, boundary {test.boundary(direction, share.blocks):.3f}")


def _share_summary(calibration: Calibration, rule: str, analysis: TripAnalysis
                   ) -> dict[str, Any] | None:
    """The trip's rise share against the test, per direction (None without either)."""
    test = _share_test(calibration, rule)
    share = analysis.rise_share
    if share is None:
        return None
    out: dict[str, Any] = {"share": share.share, "steps": share.steps,
                           "blocks": share.blocks}
    if test is not None:
        fails = test.decide(share)
        out["directions"] = {d: {"deviation": test.deviation(share, d),
                                 "boundary": test.boundary(d, share.blocks),
                                 "informative": test.informative(d), "failed": fails[d]}
                             for d in DIRECTIONS}
    return out


#: How a reason names the source of a direction's windows.
_SOURCE = {"transitions": "fuel cut-off answers", "model": "model-based estimates",
           "active": "answers to the active test's set-point steps"}


def _windows_needed(calibration: Calibration, source: str, direction: str) -> str:
    """What an undecided direction's reason adds: after how many windows a part at the
    must-detect level fails half the time on this car, per statistic (the calibration's
    ``windows_to_detect``; empty for a calibration stored before it)."""
    rule = calibration.rules.get(source)
    needed = ((rule.record.get("windows_to_detect") or {}) if rule is not None
              else {}).get(direction)
    stored = ((rule.record.get("sequential") or {}) if rule is not None else {}).get(direction)
    blind = [STATISTIC_SYMBOLS.get(k, k) for k, t in (stored or {}).items()
             if not SequentialTest.from_dict(t).closes]
    blind_words = ("" if not blind else
                   f"; {' and '.join(blind)} cannot pass a part in specification here (its "
                   "must-detect level lies within the trips' scatter of the must-pass one)")
    if not needed:
        return blind_words
    counts = ", ".join(("never" if half is None else f"after {half}")
                       + f" for {STATISTIC_SYMBOLS.get(k, k)}" for k, (half, _) in needed.items())
    return f"; a must-detect part fails {counts} here, half the time" + blind_words


def _within_specification(calibration: Calibration, decision: Decision) -> set[str]:
    """The directions whose own tests read them within specification: no statistic's median
    of the direction's windows lies z_pass standard deviations above its must-pass level
    (:meth:`~o2diag.monitor.decision.SequentialTest.beyond_must_pass`); where the direction
    was decided without sequential tests (m of the last n), those it passed."""
    out = set()
    for d, dd in decision.directions.items():
        tests = getattr(calibration.rules.get(dd.source), "tests", None)
        mine = (tests or {}).get(d)
        if not mine or not dd.windows:
            if dd.maturity.state == "pass":
                out.add(d)
            continue
        values = {"extra_delay_s": [w.extra_delay for w in dd.windows],
                  "tau_factor": [w.tau_factor for w in dd.windows]}
        if not any(t.beyond_must_pass(values[key]) for key, t in mine.items()
                   if key in values):
            out.add(d)
    return out


def _signatures(calibration: Calibration, decision: Decision) -> dict[str, Any] | None:
    """The injected copies' form signatures of the directions whose pattern answers to
    fuel cut-offs or to set-point steps name (:func:`~o2diag.monitor.isolation.
    form_signatures`, of the rule that decided the direction, the cut-off answers' where
    it has no windows; None: none)."""
    mine = {}
    for d in DIRECTIONS:
        dd = decision.directions.get(d)
        source = dd.source if dd is not None and dd.windows else "transitions"
        rule = calibration.rules.get(source)
        signatures = rule.form_signatures() if isinstance(rule, TransitionsRule) else None
        if signatures and d in signatures:
            mine[d] = signatures[d]
    return mine or None


def _isolation_inputs(calibration: Calibration, decision: Decision,
                      cut_answers: list[Any]) -> tuple[list[Any], dict[str, Any] | None]:
    """The answers that name the pattern and the limits they are judged by: per direction,
    those of the rule that decided it (the fuel cut-off answers for the residual rules and
    where a direction has no windows)."""
    windows: list[Any] = []
    iso: dict[str, Any] = {}
    for d in DIRECTIONS:
        dd = decision.directions.get(d)
        decided = dd is not None and bool(dd.windows)
        source = dd.source if decided and dd is not None else "transitions"
        limits = calibration.isolation_values(source)
        if limits is None:
            continue
        windows += (dd.windows if decided and dd is not None
                    else [w for w in cut_answers if w.direction == d])
        iso[d] = limits[d]
    return windows, (iso or None)


def _joint_isolation(calibration: Calibration, analysis: TripAnalysis, windows: list[Any],
                     faulted: list[str], in_specification: Collection[str] = ()
                     ) -> tuple[str | None, float | None] | None:
    """The pattern (and its confidence) from the stretches fitted in both directions
    together, against their own healthy limits; None where the calibration has none. A
    fault in one direction shifts the other's own fit too, in closed loop: the joint fit
    tells which direction is late. ``windows``: the trip's joint answers."""
    rule = calibration.rules["model"]
    if not isinstance(rule, ModelRule):
        return None
    limits = rule.joint_isolation_values()
    if limits is None or not windows:
        return None
    # the directions by the statistic of the form that explains the reading better: the
    # other form's fit takes up the fault too, in both directions (a delay read as a lag)
    form = model_form(analysis.model_estimates, faulted)
    if form == "delay":
        windows = [replace(w, tau_factor=1.0) for w in windows]
    elif form == "slow":
        windows = [replace(w, extra_delay=0.0) for w in windows]
    pattern, confidence = isolate(windows, limits, calibration.config, in_specification)
    if pattern is None:  # decided on an earlier look, or in the grey zone
        pattern = strongest_pattern(windows, calibration.config)
    return pattern, confidence


def diagnose_trips(analyses: Sequence[TripAnalysis], calibration: Calibration,
                   rule: str | None = None, carry_over: bool = False) -> list[dict[str, Any]]:
    """The diagnoses of consecutive trips of one car, in driving order.

    With ``carry_over``, a direction that a trip leaves undecided for too few windows (fewer
    answers or stretches than a decision needs: ``sequential_min_windows``, or
    ``maturation_last`` for the m-of-n rule) hands them on to the next trip, as OBD monitors
    carry an incomplete test over driving cycles: that trip decides the direction on the
    carried windows followed by its own. A direction whose windows sufficed but left its
    running median between the boundaries starts afresh in the next trip (carrying ambiguous
    windows on would keep later trips from deciding). A direction's carry ends when it has
    enough windows; every carry ends at a ``fault`` or ``implausible`` verdict. The residual
    rules (``thesis``, ``residual_events``) decide each trip alone. A diagnosis that used
    carried windows says how many under ``carried_over``; their times are those of the trips
    they came from.

    The sequential tests were calibrated on single trips: carried windows add looks, so a
    car's false-alarm rate per decision is somewhat above the calibrated one (off by
    default).

    Parameters
    ----------
    analyses : sequence of TripAnalysis
        Trips of one car in the order driven, analysed with the calibration's configuration.
    calibration : Calibration
        Reference and thresholds.
    rule : str, optional
        Decision rule; default the configuration's.
    carry_over : bool
        Carry undecided directions over to the next trip.
    """
    name = rule or calibration.config.rule
    if not carry_over or not calibration.rule(name).directional:
        return [diagnose(a, calibration, name) for a in analyses]
    config = calibration.config
    least = (config.sequential_min_windows if config.decision == "sequential"
             else config.maturation_last)
    # per direction, the windows a trip too short to decide hands on: evaluable cut-off
    # answers and model-based stretches (both fits)
    fields = ("transitions", "active", "model_estimates", "joint_estimates")
    carried: dict[str, dict[str, list[Any]]] = {d: {f: [] for f in fields}
                                                for d in DIRECTIONS}
    out = []
    for a in analyses:
        counts = {d: len(c["transitions"]) + len(c["active"]) + len(c["model_estimates"])
                  for d, c in carried.items()}
        merged = replace(a, **{f: [x for c in carried.values() for x in c[f]] + getattr(a, f)
                               for f in fields}) if any(counts.values()) else a
        decision = calibration.decide(merged, name)
        diagnosis = _diagnosis(merged, calibration, name, decision)
        if any(counts.values()):
            diagnosis["carried_over"] = counts
            diagnosis["notes"].append(
                "carried over from the previous trip(s), undecided there: " + ", ".join(
                    f"{n} {_label(d)} windows" for d, n in counts.items() if n))
        for d in DIRECTIONS:
            maturity = decision.directions[d].maturity
            short = maturity.state == "pending" and maturity.evaluated < least
            if diagnosis["verdict"] in ("fault", "implausible") or not short:
                carried[d] = {f: [] for f in fields}
                continue
            own: dict[str, list[Any]] = {
                "transitions": [t for t in a.transitions if t.evaluable],
                "active": [t for t in a.active if t.evaluable],
                "model_estimates": a.model_estimates, "joint_estimates": a.joint_estimates}
            for f in fields:
                carried[d][f] += [x for x in own[f] if x.direction == d]
        out.append(diagnosis)
    return out


def _joint_answers(calibration: Calibration, analysis: TripAnalysis) -> list[Any]:
    rule = calibration.rules["model"]
    return rule.joint_answers(analysis) if isinstance(rule, ModelRule) else []


def _model_summary(analysis: TripAnalysis, calibrated: bool, answers: list[Any],
                   joint: list[Any]) -> dict[str, Any]:
    """Per direction, the trip's model-based ΔT̂ and k̂ against the healthy bias (medians of
    its stretches), the stretches they came from, and the same with both directions fitted
    together (``joint``: what names the directions). Where the model rule is not calibrated
    (a model whose held-out fit is below ``model_min_fit``, or too few healthy trips) there is
    no healthy bias: the raw estimates against λ̂ are given, marked so (``reference``), and
    take no part in the verdict."""
    raw = not calibrated
    if raw:
        answers, joint = list(analysis.model_estimates), list(analysis.joint_estimates)
    est = estimates(answers)
    stretches = {d: [[e.start, e.stop] for e in analysis.model_estimates if e.direction == d]
                 for d in DIRECTIONS}
    left_out = {e.index: e.unexplained for e in analysis.model_estimates}
    t = analysis.trace.time
    raster = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return {"calibrated": calibrated,
            "reference": ("none: the model rule is not calibrated, so these raw estimates "
                          "against the model's λ̂ take no part in the verdict" if raw
                          else "the healthy trips' own bias"),
            "stretches": len(left_out),
            "unexplained_s": raster * sum(left_out.values()),
            "directions": {d: {**est[d], "spans_s": stretches[d]} for d in DIRECTIONS},
            "joint": estimates(joint) if joint else None}
