"""The monitor's calibration: every rule (:mod:`o2diag.monitor.rules`) fitted on the same
healthy trips, for a stated per-trip false-alarm probability (DESIGN.md §2.7), and checked on
held-out healthy trips.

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

from scipy.stats import binom

from o2diag.exceptions import ParameterError
from o2diag.faults.box import MUST_PASS
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.asymmetry import RiseShareTest
from o2diag.monitor.config import FOLDS, HELD_OUT_LEVEL, RULES, MonitorConfig
from o2diag.monitor.reference import (
    DIRECTIONS,
    AnswerWindow,
    TransitionReference,
    TransitionWindow,
)
from o2diag.monitor.rules import (
    ActiveRule,
    CombinedRule,
    Decision,
    ModelRule,
    Rule,
    TransitionsRule,
    make_rule,
    rule_from_dict,
)
from o2diag.monitor.stats import rate

__all__ = ["DIRECTIONS", "EVIDENCE_SOURCES", "AnswerWindow", "Calibration",
           "TransitionReference", "TransitionWindow", "budget", "budget_line", "calibrate",
           "fit_rules", "not_capable"]




def fit_rules(healthy: Sequence[TripAnalysis], config: MonitorConfig,
              faulty: Sequence[TripAnalysis] = (), model_fit: float | None = None
              ) -> dict[str, Rule]:
    """Every rule of :data:`~o2diag.monitor.config.RULES`, fitted on the same trips (the
    combined rule reuses the fitted ``active``, ``transitions`` and ``model`` rules, each at
    its share of the directional budget).

    Parameters
    ----------
    healthy : sequence of TripAnalysis
        Trips with a sensor within specification.
    config : MonitorConfig
        The configuration.
    faulty : sequence of TripAnalysis, optional
        Trips with a known (or injected) fault.
    model_fit : float, optional
        The model's closed-loop fit on its held-out test blocks [%]: below
        ``config.model_min_fit`` the ``model`` rule is left uncalibrated (λ̂ that hardly follows
        λ cannot say what a healthy sensor would read).
    """
    rules: dict[str, Rule] = {}
    for name in RULES:
        if name == "combined":
            continue  # built from the fitted evidence sources below
        if name == "model" and model_fit is not None and model_fit < config.model_min_fit:
            weak = ModelRule(config)
            weak.record["notes"] = [
                f"the model's closed-loop fit on its held-out test blocks is {model_fit:.0f} % "
                f"(below {config.model_min_fit:g} %): λ̂ does not follow λ closely enough to "
                "say what a healthy sensor would read, so the model rule does not decide"]
            rules[name] = weak
        else:
            rules[name] = make_rule(name, config).fit(healthy, faulty)
    # one budget: the evidence sources that can decide share the directional false-alarm
    # probability equally (the combined rule's false alarm is at most the sum of theirs)
    deciding = [n for n in EVIDENCE_SOURCES if rules[n].calibrated]
    if len(deciding) > 1:
        rules.update({n: make_rule(n, config, 1.0 / len(deciding)).fit(healthy, faulty)
                      for n in deciding})
    trans, model, active = rules["transitions"], rules["model"], rules["active"]
    assert isinstance(trans, TransitionsRule) and isinstance(model, ModelRule)
    assert isinstance(active, ActiveRule)
    rules["combined"] = CombinedRule(config).parts(trans, model, active).fit_asymmetry(healthy)
    return {name: rules[name] for name in RULES}


#: The directional rules whose evidence the combined rule decides by; they share its
#: false-alarm budget.
EVIDENCE_SOURCES = ("active", "transitions", "model")


def budget_line(split: dict[str, float] | None) -> str:
    """How the false-alarm budget is split, in one line (``budget`` of a calibration's data).

    Parameters
    ----------
    split : dict or None
        :func:`budget`; None for a calibration stored before the split was recorded.

    Examples
    --------
    >>> print(budget_line({"false_alarm": 1e-3, "rise_share": 1e-4, "active": 4.5e-4,
    ...                    "transitions": 0.0, "model": 4.5e-4}))
    ... # doctest: +NORMALIZE_WHITESPACE
    false-alarm budget 0.001 per trip: active test 0.00045, model-based estimates 0.00045,
    rise-share test 0.0001 (fuel cut-off answers cannot decide)
    """
    if not split:
        return "false-alarm budget: not recorded (calibrated before the split was stored)"
    names = {"active": "active test", "transitions": "fuel cut-off answers",
             "model": "model-based estimates", "rise_share": "rise-share test"}
    shares = [f"{names[k]} {split[k]:.2g}" for k in (*EVIDENCE_SOURCES, "rise_share")
              if split.get(k)]
    idle = [names[k] for k in EVIDENCE_SOURCES if not split.get(k)]
    return (f"false-alarm budget {split['false_alarm']:g} per trip: " + ", ".join(shares)
            + (f" ({', '.join(idle)} cannot decide)" if idle else ""))


def budget(rules: dict[str, Rule], config: MonitorConfig) -> dict[str, float]:
    """How the per-trip false-alarm probability is split: the rise-share test's share and
    each evidence source's (0 where a source cannot decide).

    Parameters
    ----------
    rules : dict
        The fitted rules (:func:`fit_rules`).
    config : MonitorConfig
        Their configuration.
    """
    combined = rules.get("combined")
    share = (config.false_alarm * config.asymmetry_share
             if isinstance(combined, CombinedRule) and combined.asymmetry is not None else 0.0)
    out = {"false_alarm": config.false_alarm, "rise_share": share}
    for name in EVIDENCE_SOURCES:
        rule = rules.get(name)
        out[name] = (rule.alpha if isinstance(rule, TransitionsRule | ModelRule)
                     and rule.calibrated else 0.0)
    return out


@dataclass
class Calibration:
    """Every rule, fitted, and where the thresholds came from; stored in the model file.

    Attributes
    ----------
    config : MonitorConfig
    rules : per name, the fitted rule
    data : the trips and window counts the calibration used
    held_out : per rule, false alarms of the whole decision on held-out healthy trips
    """

    config: MonitorConfig
    rules: dict[str, Rule]
    data: dict[str, Any] = field(default_factory=dict)
    held_out: dict[str, Any] = field(default_factory=dict)

    @property
    def reference(self) -> TransitionReference | None:
        """The healthy answer to fuel cut-offs (None when the healthy trips had too few)."""
        rule = self.rules["transitions"]
        assert isinstance(rule, TransitionsRule)
        return rule.reference

    @property
    def thresholds(self) -> dict[str, dict[str, Any]]:
        """Per rule, the thresholds (``values``, None where it is not calibrated) and the
        figures behind them."""
        return {name: rule.record for name, rule in self.rules.items()}

    def rule(self, name: str | None = None) -> Rule:
        """A fitted rule by name; default the configuration's.

        Parameters
        ----------
        name : str, optional
            One of :data:`~o2diag.monitor.config.RULES`.
        """
        name = name or self.config.rule
        if name not in self.rules:
            raise ParameterError(f"rule {name!r}; expected one of {', '.join(self.rules)}")
        return self.rules[name]

    def _directional(self, source: str) -> TransitionsRule | ModelRule:
        rule = self.rules[source]
        assert isinstance(rule, TransitionsRule | ModelRule), source
        return rule

    def answers(self, analysis: TripAnalysis, source: str = "transitions"
                ) -> list[AnswerWindow]:
        """The trip's evaluated answers of a directional rule against its healthy reference.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        source : str
            ``"transitions"`` (fuel cut-off answers), ``"active"`` (answers to set-point
            steps) or ``"model"`` (model-based stretches).
        """
        return self._directional(source).answers(analysis)

    def isolation_values(self, source: str = "transitions"
                         ) -> dict[str, dict[str, float]] | None:
        """The limits that name a pattern, of a directional rule.

        Parameters
        ----------
        source : str
            ``"transitions"`` or ``"model"``.
        """
        return self._directional(source).isolation_values()

    def transition_windows(self, analysis: TripAnalysis) -> list[AnswerWindow]:
        """The trip's evaluated answers to fuel cut-offs (:meth:`answers`).

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        return self.answers(analysis, "transitions")

    def decide(self, analysis: TripAnalysis, rule: str | None = None) -> Decision:
        """The rule's decision on one trip.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        rule : str, optional
            Default the configuration's.
        """
        return self.rule(rule).decide(analysis)

    # -- files ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (the model file's ``monitor`` entry)."""
        ref = self.reference
        return {"config": self.config.to_dict(),
                "reference": None if ref is None else ref.to_dict(),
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
            stored = dict(data["config"])
            # a calibration made before the mismatch limit existed used every sample, and
            # the trips it judges are analysed as it was calibrated
            stored.setdefault("model_mismatch_limit", float("inf"))
            config = MonitorConfig.from_dict(stored)
            thresholds = dict(data["thresholds"])
            ref = data["reference"]
            rules: dict[str, Rule] = {}
            for name in RULES:
                entry = thresholds.get(name)
                if name == "combined":
                    trans, model, active = rules["transitions"], rules["model"], rules["active"]
                    assert isinstance(trans, TransitionsRule)
                    assert isinstance(model, ModelRule) and isinstance(active, ActiveRule)
                    combined = CombinedRule(config).parts(trans, model, active)
                    why = (entry or {}).get("model_left_out")
                    rules[name] = combined if why is None else combined.without_model(why)
                    stored_test = (entry or {}).get("asymmetry")
                    if stored_test is not None:  # a calibration made before it has none
                        combined.with_asymmetry(RiseShareTest.from_dict(stored_test))
                    else:
                        why = [n for n in (entry or {}).get("notes", [])
                               if n.startswith("rise-share test")]
                        combined.with_asymmetry(None, why[0] if why else None)
                    continue
                rules[name] = rule_from_dict(name, config,
                                             None if entry is None else dict(entry),
                                             None if ref is None else dict(ref))
            return cls(config, rules, dict(data.get("data", {})),
                       dict(data.get("held_out", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"the model file's monitor calibration is malformed "
                                 f"({type(exc).__name__}: {exc})") from None


def _source(analysis: TripAnalysis) -> str:
    """The name of the trip an injected copy was made from (its own name otherwise)."""
    return analysis.name.split(" + ", 1)[0] if analysis.injected else analysis.name


def _faulted(rule: Rule, analyses: Sequence[TripAnalysis]) -> int:
    """How many of ``analyses`` the rule decides faulty."""
    return sum(bool(rule.decide(a).faults) for a in analyses)


def _model_left_out(rules: dict[str, Rule], config: MonitorConfig, count: int, n: int,
                    what: str) -> None:
    """Leave the model-based estimates out of the combined rule where the model rule failed
    ``count`` of ``n`` trips it had to pass, more than the false-alarm target makes
    plausible, on a car with cut-off answers (a car without them keeps them, its only
    evidence). ``what`` says what it did, for the note."""
    combined, model, ref = rules["combined"], rules["model"], rules["transitions"]
    assert isinstance(combined, CombinedRule)
    p = float(binom.sf(count - 1, n, config.false_alarm)) if count else 1.0
    if model.calibrated and ref.calibrated and p < HELD_OUT_LEVEL \
            and combined.model_left_out is None:
        combined.without_model(f"the model rule {what} (p = {p:.2g} at the "
                               f"{config.false_alarm:g} target): the combined rule decides by "
                               "the fuel cut-off answers alone")


def calibrate(healthy: Sequence[TripAnalysis], config: MonitorConfig | None = None,
              faulty: Sequence[TripAnalysis] = (), folds: int = FOLDS,
              model_fit: float | None = None) -> Calibration:
    """Calibrate every rule on the same healthy trips.

    Parameters
    ----------
    healthy : sequence of TripAnalysis
        Trips with a sensor known to be within specification.
    config : MonitorConfig, optional
        Enable conditions, maturation, specification and the false-alarm target.
    faulty : sequence of TripAnalysis, optional
        Trips with a known sensor fault (or copies of healthy trips with one injected): they
        choose how the false-alarm budget is split between the statistics of the directional
        rules.
    folds : int
        Held-out check: the healthy trips are split into this many folds by trip; each fold
        is judged with thresholds calibrated on the others.
    model_fit : float, optional
        The model's held-out closed-loop fit [%] (:func:`fit_rules`).
    """
    config = config or MonitorConfig()
    if len(healthy) < 2:
        raise ParameterError(f"calibration needs at least 2 healthy trips, got {len(healthy)}")
    rules = fit_rules(healthy, config, faulty, model_fit)
    ref = rules["transitions"]
    assert isinstance(ref, TransitionsRule)
    model, active = rules["model"], rules["active"]
    assert isinstance(model, ModelRule) and isinstance(active, ActiveRule)
    cal = Calibration(config, rules,
                      data={"healthy": [a.name for a in healthy],
                            "faulty": [a.name for a in faulty],
                            "transitions": None if ref.reference is None
                            else ref.reference.n_events,
                            "model_stretches": None if model.reference is None
                            else model.reference.n_estimates,
                            "active_answers": None if active.reference is None
                            else active.reference.n_events,
                            "budget": budget(rules, config)})
    k = min(folds, len(healthy))
    if k >= 2:
        alarms, judged, unvalidated = (dict.fromkeys(rules, 0) for _ in range(3))
        for fold in range(k):
            train = [a for i, a in enumerate(healthy) if i % k != fold]
            test = [a for i, a in enumerate(healthy) if i % k == fold]
            # injected copies fold out with their source trip: a held-out trip's own copies
            # never place the thresholds it is judged by
            held = {a.name for a in test}
            part = fit_rules(train, config, [a for a in faulty if _source(a) not in held],
                             model_fit)
            for name, rule in part.items():
                if not rule.calibrated:  # the fold cannot test the shipped rule: not counted
                    unvalidated[name] += 1
                    continue
                alarms[name] += _faulted(rule, test)
                judged[name] += len(test)
        cal.held_out = {name: {"folds": k, "folds_not_validated": unvalidated[name],
                               "false_alarm_trips": rate(alarms[name], judged[name])}
                        for name in rules}
        # more false alarms than the target makes plausible: the model-based estimates do
        # not supplement the cut-off answers (a car without them keeps them)
        _model_left_out(rules, config, alarms["model"], judged["model"],
                        f"false-alarmed on {alarms['model']} of {judged['model']} held-out "
                        "healthy trips")
    worst = [a for a in faulty if a.injected == MUST_PASS]
    if worst:
        # the worst-acceptable parts must pass: each rule's faults on them are reported, and
        # model-based estimates that fail them do not supplement the cut-off answers
        failed = {name: _faulted(rule, worst) for name, rule in rules.items()
                  if name != "combined"}
        _model_left_out(rules, config, failed["model"], len(worst),
                        f"failed {failed['model']} of {len(worst)} worst-acceptable copies of "
                        f"the healthy trips, ΔT {config.must_pass_delay:g} s and k "
                        f"{config.must_pass_factor:g} injected in both directions")
        # the combined rule as it now decides
        failed["combined"] = _faulted(rules["combined"], worst)
        for name in rules:
            cal.held_out.setdefault(name, {})["must_pass_copies_failed"] = rate(failed[name],
                                                                                len(worst))
    detect = [a for a in faulty if a.injected not in (None, MUST_PASS)]
    if detect:
        # the must-detect copies that set the levels, decided by them (in sample: what a
        # calibration review checks first, not an estimate of detection on new trips)
        for name, rule in rules.items():
            decisions = [(a.injected or "", rule.decide(a)) for a in detect]
            cal.held_out.setdefault(name, {})["must_detect_copies_found"] = rate(
                sum(bool(dec.faults) for _, dec in decisions), len(detect))
            if rule.directional:
                cal.held_out[name]["capability"] = _capability(decisions)
    return cal


def _capability(decisions: Sequence[tuple[str, Decision]]) -> dict[str, Any]:
    """Per direction, of the must-detect copies whose pattern acts in it (``decisions``: each
    copy's injected pattern and the rule's decision on it), how many the rule fails there,
    passes there, or leaves undecided (its power, measured in sample). What a pass is worth
    is the share of the decided copies that fail: ``rate`` (count / n over the decided ones);
    an undecided copy is neither a miss nor a find."""
    out: dict[str, Any] = {}
    for d in DIRECTIONS:
        states = [dec.directions[d].maturity.state if d in dec.directions else "pending"
                  for pattern, dec in decisions
                  if pattern.startswith(d) or pattern.startswith("symmetric")]
        found, passed = states.count("fault"), states.count("pass")
        out[d] = {**rate(found, found + passed), "found": found, "passed": passed,
                  "undecided": len(states) - found - passed}
    return out


def not_capable(calibration: Calibration, rule: str) -> dict[str, str]:
    """The directions in which ``rule`` found fewer than ``capable_share`` of the
    calibration's must-detect copies, each with the reason (empty where the calibration made
    no copies, or the rule found enough).

    Parameters
    ----------
    calibration : Calibration
        The calibration (its ``held_out`` record).
    rule : str
        The rule.
    """
    share = calibration.config.capable_share
    out = {}
    for d, r in (calibration.held_out.get(rule, {}).get("capability") or {}).items():
        n, found = int(r.get("n", 0)), int(r.get("found", r.get("count", 0)))
        if found < share * n or not n:
            what = (f"found {found} of the {n} must-detect copies it decided in the "
                    f"{d.replace('_', '-')} direction ({int(r.get('undecided', 0))} more "
                    f"undecided), below {100 * share:g} %" if n else
                    f"decided none of its must-detect copies in the {d.replace('_', '-')} "
                    "direction")
            out[d] = (f"the calibration's {rule} rule {what}: a pass there is no evidence "
                      "(more healthy trips with fuel cut-offs, a model that follows λ, or an "
                      "active test would make it capable)")
    return out
