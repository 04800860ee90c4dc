"""Decision rules as units (DESIGN.md §2.7): each rule is fitted on healthy trips and then
decides a trip, one registry by name.

A rule follows the :class:`Rule` protocol: ``fit(healthy, faulty=()) -> self`` (the
thresholds, from :mod:`o2diag.monitor.thresholds`), ``decide(analysis) -> Decision`` (the
windows, their failures and the maturation per direction, from
:mod:`o2diag.monitor.decision`), ``to_dict`` / ``from_dict`` (the model file's entry).

- ``transitions``: the sensor's dead time and time constant at each fuel cut-off entry and
  exit, against the healthy reference in engine speed.
- ``model``: ΔT̂ and k̂ through the healthy-sensor model on each stretch of the trip
  (:func:`~o2diag.monitor.estimation.stretch_estimates`), against the healthy trips' own bias.
- ``combined``: per direction, the fuel cut-off answers where they decide (pass or fault),
  the model-based estimates where they do not (too few or no cut-offs); a direction also
  fails where the reading's rise share in closed loop says the sensor is slow there
  (:mod:`o2diag.monitor.asymmetry`).
- ``thesis`` and ``residual_events``: eq. 5.4 on steady or event windows of the residual (not
  directional).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any, ClassVar, Protocol

import numpy as np

from o2diag.exceptions import ParameterError
from o2diag.faults.box import MUST_PASS
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.asymmetry import RiseShareTest
from o2diag.monitor.config import ACTIVE_HOLD_MAX, RULES, MonitorConfig
from o2diag.monitor.decision import Maturity, SequentialTest, mature, sequential
from o2diag.monitor.isolation import form_signatures
from o2diag.monitor.reference import (
    DIRECTIONS,
    AnswerWindow,
    ModelReference,
    TransitionReference,
)
from o2diag.monitor.thresholds import (
    directional_thresholds,
    residual_thresholds,
    sequential_thresholds,
    window_failures,
)
from o2diag.monitor.transitions import Transition

__all__ = ["REGISTRY", "Decision", "DirectionDecision", "DirectionThresholds",
           "ResidualThresholds", "Rule", "RuleType", "make_rule", "rule_from_dict"]


@dataclass(frozen=True)
class DirectionThresholds:
    """A directional rule's thresholds in one direction.

    Attributes
    ----------
    extra_delay_s : J_delay on e [s]
    tau_factor : J_factor on f [-]
    """

    extra_delay_s: float
    tau_factor: float


@dataclass(frozen=True)
class ResidualThresholds:
    """Eq. 5.4's thresholds.

    Attributes
    ----------
    J_mu : on |μ_r| [-]
    J_sigma : on σ_r [-]
    """

    J_mu: float
    J_sigma: float


@dataclass(frozen=True)
class DirectionDecision:
    """One direction of a trip's decision (``"all"`` for the residual rules).

    Attributes
    ----------
    windows : the evaluated windows in time order (AnswerWindow or ResidualWindow)
    failed : whether each failed
    maturity : the maturation
    source : the rule whose windows these are (``combined`` takes them from two)
    method : ``"m_of_n"`` or ``"sequential"``
    """

    windows: list[Any]
    failed: list[bool]
    maturity: Maturity
    source: str
    method: str = "m_of_n"


@dataclass(frozen=True)
class Decision:
    """A rule's decision on one trip.

    Attributes
    ----------
    rule : the rule's name
    directions : per direction
    """

    rule: str
    directions: dict[str, DirectionDecision]

    @property
    def faults(self) -> dict[str, DirectionDecision]:
        """The directions that matured to a fault."""
        return {d: v for d, v in self.directions.items() if v.maturity.state == "fault"}


class Rule(Protocol):
    """What every decision rule offers."""

    config: MonitorConfig

    @property
    def name(self) -> str:
        """The rule's name in :data:`~o2diag.monitor.config.RULES`."""
        ...

    @property
    def directional(self) -> bool:
        """Whether it decides per direction (rich-to-lean, lean-to-rich)."""
        ...

    @property
    def calibrated(self) -> bool:
        """Whether the rule has thresholds and can decide."""
        ...

    @property
    def record(self) -> dict[str, Any]:
        """The thresholds and the figures behind them (JSON-friendly; ``values`` None when
        not calibrated)."""
        ...

    def fit(self, healthy: Sequence[TripAnalysis], faulty: Sequence[TripAnalysis] = ()
            ) -> Rule:
        """Calibrate on healthy trips.

        Parameters
        ----------
        healthy : sequence of TripAnalysis
            Trips with a sensor within specification.
        faulty : sequence of TripAnalysis, optional
            Trips with a known or injected fault: they split the false-alarm budget.
        """
        ...

    def decide(self, analysis: TripAnalysis) -> Decision:
        """Windows, failures and maturation of one trip.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip, analysed with the rule's configuration.
        """
        ...

    def to_dict(self) -> dict[str, Any]:
        """The model file's entry."""
        ...


def _directional_decision(name: str, windows: Sequence[AnswerWindow],
                          values: dict[str, DirectionThresholds] | None,
                          config: MonitorConfig) -> Decision:
    m, n = config.maturation_failing, config.maturation_last
    out = {}
    plain = {d: {"extra_delay_s": v.extra_delay_s, "tau_factor": v.tau_factor}
             for d, v in (values or {}).items()}
    for d in DIRECTIONS:
        mine = [w for w in windows if w.direction == d] if values is not None else []
        fails = window_failures(mine, plain)
        out[d] = DirectionDecision(mine, fails, mature(fails, m, n), name)
    return Decision(name, out)


def _sequential_decision(name: str, windows: Sequence[AnswerWindow],
                         tests: dict[str, dict[str, SequentialTest]] | None,
                         min_windows: int) -> Decision:
    """Per direction, the sequential tests of the running medians of e and f
    (:func:`~o2diag.monitor.decision.sequential`); a window counts as failing (for display)
    when it lies beyond the middle of μ0 and μ1 in either statistic."""
    out = {}
    for d in DIRECTIONS:
        mine = [w for w in windows if w.direction == d]
        if not mine or tests is None:
            out[d] = DirectionDecision(mine, [False] * len(mine),
                                       Maturity("pending", None, len(mine), 0), name,
                                       "sequential")
            continue
        stats = {"extra_delay_s": [w.extra_delay for w in mine],
                 "tau_factor": [w.tau_factor for w in mine]}
        mat, fails = sequential(stats, tests[d], min_windows)
        out[d] = DirectionDecision(mine, fails, mat, name, "sequential")
    return Decision(name, out)


def _tests(record: dict[str, Any]) -> dict[str, dict[str, SequentialTest]] | None:
    seq = record.get("sequential")
    if not seq:
        return None
    return {d: {k: SequentialTest.from_dict(t)
                for k, t in v.items()} for d, v in seq.items()}


def _typed(values: dict[str, dict[str, float]] | None) -> dict[str, DirectionThresholds] | None:
    if values is None:
        return None
    return {d: DirectionThresholds(float(v["extra_delay_s"]), float(v["tau_factor"]))
            for d, v in values.items()}


def _uncalibrated(name: str, why: str) -> dict[str, Any]:
    return {"rule": name, "values": None, "notes": [why]}


class _DirectionalRule:
    """What the directional rules share: thresholds per direction on e and f (m of n), or
    sequential tests of their running medians, and the limits that name a pattern."""

    name: ClassVar[str] = ""
    directional: ClassVar[bool] = True

    def __init__(self, config: MonitorConfig, share: float = 1.0) -> None:
        self.config = config
        #: this rule's share of the directional false-alarm budget (the combined rule's
        #: evidence sources share it: :func:`~o2diag.monitor.calibration.fit_rules`)
        self.share = float(share)
        self.values: dict[str, DirectionThresholds] | None = None
        self.tests: dict[str, dict[str, SequentialTest]] | None = None
        self._record: dict[str, Any] = _uncalibrated(self.name, "not calibrated")

    @property
    def alpha(self) -> float:
        """The per-trip false-alarm probability this rule's tests are set for [-]."""
        return self.config.directional_false_alarm * self.share

    @property
    def calibrated(self) -> bool:
        return self.values is not None

    @property
    def record(self) -> dict[str, Any]:
        return self._record

    def _load(self, record: dict[str, Any] | None) -> None:
        """Thresholds and tests from a record (None: not calibrated)."""
        if record is None:
            self.values, self.tests = None, None
            return
        self._record = record
        self.tests = _tests(record)
        self.values = _typed(record.get("values"))

    def isolation_values(self) -> dict[str, dict[str, float]] | None:
        """The data-calibrated limits above the must-pass sensor that name a pattern."""
        return self._record.get("isolation_values") or self._record.get("values")

    def to_dict(self) -> dict[str, Any]:
        return self._record


class TransitionsRule(_DirectionalRule):
    """The answers to fuel cut-offs against the healthy reference in engine speed.

    Parameters
    ----------
    config : MonitorConfig
        Specification, maturation, false-alarm target.
    """

    name: ClassVar[str] = "transitions"
    #: what the answers answer, in the rule's notes
    what: ClassVar[str] = "fuel cut-offs"

    def __init__(self, config: MonitorConfig, share: float = 1.0) -> None:
        super().__init__(config, share)
        self.reference: TransitionReference | None = None

    def events(self, analysis: TripAnalysis) -> list[Transition]:
        """The trip's answers this rule judges: its fuel cut-off entries and exits.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        return analysis.transitions

    def answers(self, analysis: TripAnalysis) -> list[AnswerWindow]:
        """The trip's evaluated answers against the healthy reference (none without one).

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        if self.reference is None:
            return []
        return self.reference.windows(self.events(analysis), self.config.tau_nominal,
                                      source=self.name)

    def fit(self, healthy: Sequence[TripAnalysis], faulty: Sequence[TripAnalysis] = ()
            ) -> TransitionsRule:
        try:
            self.reference = TransitionReference.fit([t for a in healthy
                                                      for t in self.events(a)], self.what)
        except ParameterError as exc:
            self.reference = None
            self._load(None)
            self._record = _uncalibrated(self.name, f"{exc}: the rule cannot decide; the "
                                         "other rules still can")
            return self
        per_trip = [self.answers(a) for a in healthy]
        bad = [self.answers(a) for a in faulty]
        patterns = [a.injected for a in faulty]
        record = directional_thresholds(self.name, per_trip, self.config, bad,
                                        within_trip=True, faulty_patterns=patterns,
                                        alpha=self.alpha)
        record["budget_share"] = self.share
        # what each fault form does to the answers here: it names delay against slow
        detect = [(ws, p) for ws, p in zip(bad, patterns, strict=True) if p != MUST_PASS]
        record["form_signatures"] = form_signatures(
            per_trip, [ws for ws, _ in detect], [p for _, p in detect],
            (self.config.spread_floor_delay, self.config.spread_floor_factor))
        if self.config.decision == "sequential":
            try:
                seq = sequential_thresholds(self.name, per_trip, self.config, bad, patterns,
                                            alpha=self.alpha)
            except ParameterError as exc:
                record["notes"].append(f"{exc}: the answers decide by "
                                       f"{self.config.maturation_failing} of the last "
                                       f"{self.config.maturation_last} instead")
            else:
                record.update(values=seq["values"], isolation_values=seq["isolation_values"],
                              sequential=seq["sequential"], looks=seq["looks"],
                              windows_to_detect=seq["windows_to_detect"],
                              notes=record["notes"] + seq["notes"])
        self._load(record)
        return self

    def form_signatures(self) -> dict[str, Any] | None:
        """What each fault form does to the answers, from the injected copies
        (:func:`~o2diag.monitor.isolation.form_signatures`; None without them)."""
        signatures: dict[str, Any] | None = self._record.get("form_signatures")
        return signatures

    def decide(self, analysis: TripAnalysis) -> Decision:
        if self.tests is not None:
            return _sequential_decision(self.name, self.answers(analysis), self.tests,
                                        self.config.sequential_min_windows)
        return _directional_decision(self.name, self.answers(analysis), self.values,
                                     self.config)

    @classmethod
    def from_dict(cls, config: MonitorConfig, data: dict[str, Any],
                  reference: dict[str, Any] | None = None) -> TransitionsRule:
        """Inverse of :meth:`to_dict` (the reference is stored beside it).

        Parameters
        ----------
        config : MonitorConfig
            The calibration's configuration.
        data : dict
            The rule's entry.
        reference : dict, optional
            :meth:`TransitionReference.to_dict` (default: the entry's own ``reference``).
        """
        rule = cls(config, float(data.get("budget_share", 1.0)))
        rule._record = dict(data)
        reference = reference if reference is not None else data.get("reference")
        rule.reference = None if reference is None else TransitionReference.from_dict(reference)
        rule._load(rule._record if rule.reference is not None else None)
        return rule


class ActiveRule(TransitionsRule):
    """The answers to an active test's set-point steps (:mod:`o2diag.monitor.active`)
    against their healthy reference in engine speed, decided as the fuel cut-off answers
    are. Near λ 1 no clamp cuts an answer short: the time constant resolves in both
    directions.

    Parameters
    ----------
    config : MonitorConfig
        Specification, maturation, false-alarm target.
    share : float
        Its share of the directional false-alarm budget.
    """

    name: ClassVar[str] = "active"
    what: ClassVar[str] = "set-point steps"

    def events(self, analysis: TripAnalysis) -> list[Transition]:
        """The trip's answers to the set point's steps.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        return analysis.active

    def fit(self, healthy: Sequence[TripAnalysis], faulty: Sequence[TripAnalysis] = ()
            ) -> ActiveRule:
        super().fit(healthy, faulty)
        if self.reference is not None:
            answers = [t for a in healthy for t in self.events(a) if t.evaluable]
            self._record["reference"] = self.reference.to_dict()
            # the test the healthy trips held: what a plan scales from
            self._record["test"] = {
                "step": float(np.median([abs(t.lambda_end - t.lambda_start) for t in answers])),
                "engine_speed": float(np.median([t.engine_speed for t in answers])),
                "answers_per_trip": float(np.median([sum(t.evaluable for t in self.events(a))
                                                     for a in healthy])),
                "evaluable_share": len(answers) / max(
                    sum(len(self.events(a)) for a in healthy), 1),
                "hold": _typical_hold([self.events(a) for a in healthy])}
        return self


def _typical_hold(per_trip: Sequence[Sequence[Transition]]) -> float | None:
    """The median time between consecutive set-point steps of a test (steps at most
    :data:`~o2diag.monitor.config.ACTIVE_HOLD_MAX` apart), None where no trip held two. [s]"""
    gaps = [b.time - a.time for steps in per_trip
            for a, b in pairwise(steps) if 0 < b.time - a.time <= ACTIVE_HOLD_MAX]
    return float(np.median(gaps)) if gaps else None


class ModelRule(_DirectionalRule):
    """ΔT̂ and k̂ through the healthy-sensor model, stretch by stretch, against the healthy
    trips' bias, decided by sequential tests of their running medians per direction (a trip
    with a few clear stretches decides, one with many ambiguous ones does not). The
    directions of a fault it found are named by the estimates with both directions fitted
    together (:attr:`TripAnalysis.joint_estimates`), against their own healthy bias and
    limits (:meth:`joint_answers`, :meth:`joint_isolation_values`).

    Parameters
    ----------
    config : MonitorConfig
        Specification, maturation, false-alarm target.
    """

    name: ClassVar[str] = "model"

    def __init__(self, config: MonitorConfig, share: float = 1.0) -> None:
        super().__init__(config, share)
        self.reference: ModelReference | None = None
        self.joint_reference: ModelReference | None = None

    def answers(self, analysis: TripAnalysis) -> list[AnswerWindow]:
        """The trip's stretches as statistics against the healthy bias.

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        if self.reference is None:
            return []
        return self.reference.windows(analysis.model_estimates)

    def joint_answers(self, analysis: TripAnalysis) -> list[AnswerWindow]:
        """The trip's stretches fitted in both directions together, against their healthy
        bias (none where the healthy trips gave too few).

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        if self.joint_reference is None:
            return []
        return self.joint_reference.windows(analysis.joint_estimates)

    def joint_isolation_values(self) -> dict[str, dict[str, float]] | None:
        """The limits that name the directions on :meth:`joint_answers`."""
        values: dict[str, dict[str, float]] | None = self._record.get(
            "joint_isolation_values")
        return values if self.joint_reference is not None else None

    def fit(self, healthy: Sequence[TripAnalysis], faulty: Sequence[TripAnalysis] = ()
            ) -> ModelRule:
        # worst-acceptable copies do not set this rule's levels: each one-statistic fit takes
        # their delay for lag and their lag for delay (k̂ well above k_pass), so their level
        # would move μ0 most of the way to the fault (a DFCO-off fleet: must-detect trips found
        # 54 → 38 of 60); they judge the rule instead (calibrate's must_pass_copies_failed)
        faulty = [a for a in faulty if a.injected != MUST_PASS]
        try:
            self.reference = ModelReference.fit([e for a in healthy
                                                 for e in a.model_estimates])
            record = sequential_thresholds(
                self.name, [self.answers(a) for a in healthy], self.config,
                [self.answers(a) for a in faulty], [a.injected for a in faulty],
                alpha=self.alpha)
        except ParameterError as exc:
            self.reference = None
            self._load(None)
            self._record = _uncalibrated(self.name, f"{exc}: the rule cannot decide")
            return self
        record["reference"] = self.reference.to_dict()
        record["budget_share"] = self.share
        # the same machinery on the joint fits: their limits name the directions
        try:
            self.joint_reference = ModelReference.fit([e for a in healthy
                                                       for e in a.joint_estimates])
            joint = sequential_thresholds(
                self.name, [self.joint_answers(a) for a in healthy], self.config,
                [self.joint_answers(a) for a in faulty], [a.injected for a in faulty],
                alpha=self.alpha)
        except ParameterError as exc:
            self.joint_reference = None
            record["notes"].append(f"both directions fitted together: {exc}; the "
                                   "directions are named by each direction's own fit")
        else:
            record["joint_reference"] = self.joint_reference.to_dict()
            record["joint_isolation_values"] = joint["isolation_values"]
        self._load(record)
        return self

    def decide(self, analysis: TripAnalysis) -> Decision:
        """Per direction, the sequential tests of the running medians of e and f over the
        trip's stretches (:func:`~o2diag.monitor.decision.sequential`).

        Parameters
        ----------
        analysis : TripAnalysis
            The trip.
        """
        bias = analysis.mixture_bias
        # where the model and the engine disagree on the mixture, λ̂ is not what a healthy
        # sensor would read on this trip, so its estimates do not decide
        disagree = bias is not None and abs(bias) > self.config.mixture_bias_limit
        return _sequential_decision(self.name, self.answers(analysis),
                                    None if disagree else self.tests,
                                    self.config.sequential_min_windows)

    @classmethod
    def from_dict(cls, config: MonitorConfig, data: dict[str, Any]) -> ModelRule:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        config : MonitorConfig
            The calibration's configuration.
        data : dict
            The rule's entry.
        """
        rule = cls(config, float(data.get("budget_share", 1.0)))
        rule._record = dict(data)
        ref = data.get("reference")
        rule.reference = None if ref is None else ModelReference.from_dict(ref)
        joint = data.get("joint_reference")  # absent in files calibrated before it
        rule.joint_reference = None if joint is None else ModelReference.from_dict(joint)
        rule._load(rule._record if rule.reference is not None else None)
        return rule


class CombinedRule:
    """Per direction, the answers to an active test's set-point steps where they decide, then
    the fuel cut-off answers, then the model-based estimates. Where the car has cut-off
    answers, the model-based estimates
    supplement them only if they held on the held-out healthy trips
    (:meth:`without_model`, set by :func:`~o2diag.monitor.calibration.calibrate`). A
    direction fails too where the rise-share test (:class:`~o2diag.monitor.asymmetry.
    RiseShareTest`, on its share of the false-alarm target) fails the trip there.

    Parameters
    ----------
    config : MonitorConfig
        Specification, maturation, false-alarm target.
    """

    name: ClassVar[str] = "combined"
    directional: ClassVar[bool] = True

    def __init__(self, config: MonitorConfig) -> None:
        self.config = config
        self.transitions = TransitionsRule(config)
        self.model = ModelRule(config)
        self.active = ActiveRule(config)
        #: why the model-based estimates do not supplement the cut-off answers (None: they do)
        self.model_left_out: str | None = None
        #: the rise-share test (None: too few healthy trips moved in closed loop, or off)
        self.asymmetry: RiseShareTest | None = None
        #: why there is no rise-share test (None: not calibrated)
        self._asymmetry_why: str | None = None

    @property
    def calibrated(self) -> bool:
        return self.transitions.calibrated or self.model.calibrated or self.active.calibrated

    @property
    def uses_model(self) -> bool:
        """Whether the model-based estimates decide the directions the cut-offs leave open."""
        return self.model.calibrated and (self.model_left_out is None
                                          or not self.transitions.calibrated)

    @property
    def record(self) -> dict[str, Any]:
        values = None
        if self.calibrated:
            values = {"transitions": self.transitions.record.get("values"),
                      "model": self.model.record.get("values") if self.uses_model else None,
                      "active": self.active.record.get("values")}
        notes = ["per direction: the answers to an active test's set-point steps where they "
                 "decide, then the fuel cut-off answers, then the model-based estimates"]
        if self.model_left_out is not None and self.transitions.calibrated:
            notes.append(self.model_left_out)
        notes.append(self._asymmetry_note())
        return {"rule": self.name, "values": values, "notes": notes,
                "model_left_out": self.model_left_out,
                "asymmetry": None if self.asymmetry is None else self.asymmetry.to_dict()}

    def fit_asymmetry(self, healthy: Sequence[TripAnalysis]) -> CombinedRule:
        """Learn the rise-share test from the healthy trips (not from injected copies: each
        trip's own shifts stand for them).

        Parameters
        ----------
        healthy : sequence of TripAnalysis
            Trips with a sensor within specification.
        """
        try:
            test = RiseShareTest.fit([a.rise_share for a in healthy], self.config)
        except ParameterError as exc:
            return self.with_asymmetry(None, f"rise-share test: {exc}; it does not decide")
        return self.with_asymmetry(test)

    def with_asymmetry(self, test: RiseShareTest | None, why: str | None = None
                       ) -> CombinedRule:
        """Use a rise-share test (a stored one, or None with the reason).

        Parameters
        ----------
        test : RiseShareTest or None
        why : str, optional
            Why there is none.
        """
        self.asymmetry, self._asymmetry_why = test, why
        return self

    def _asymmetry_note(self) -> str:
        """What the rise-share test decides, or why there is none."""
        test = self.asymmetry
        if test is None:
            return self._asymmetry_why or "rise-share test: not calibrated"
        said = []
        for d in DIRECTIONS:
            where = d.replace("_", "-")
            if test.informative(d):
                said.append(f"{where} fails at a deviation of {test.boundary(d):.3f} "
                            f"(a worst-acceptable part shifts it {test.pass_level[d]:.3f}, a "
                            f"must-detect one {test.detect_level[d]:.3f})")
            else:
                said.append(f"{where} does not decide (a must-detect part shifts it "
                            f"{test.detect_level[d]:.3f}, within the boundary "
                            f"{test.boundary(d):.3f})")
        return (f"rise-share test, from {test.trips} healthy trips (centre {test.centre:.3f}, "
                f"z = {test.z:.2f} on its {self.config.asymmetry_share:g} of the false-alarm "
                "target): " + "; ".join(said))

    def without_model(self, why: str) -> CombinedRule:
        """Decide by the fuel cut-off answers alone where the car has them (the model-based
        estimates false-alarmed on held-out healthy trips); a car without cut-off answers
        keeps them, its only evidence.

        Parameters
        ----------
        why : str
            The reason, recorded.
        """
        self.model_left_out = why
        return self

    def fit(self, healthy: Sequence[TripAnalysis], faulty: Sequence[TripAnalysis] = ()
            ) -> CombinedRule:
        self.transitions.fit(healthy, faulty)
        self.model.fit(healthy, faulty)
        self.active.fit(healthy, faulty)
        return self.fit_asymmetry(healthy)

    def parts(self, transitions: TransitionsRule, model: ModelRule,
              active: ActiveRule | None = None) -> CombinedRule:
        """Use rules already fitted on the same trips (the calibration fits each once).

        Parameters
        ----------
        transitions, model, active : the fitted rules (``active`` None: not calibrated)
        """
        self.transitions, self.model = transitions, model
        self.active = active if active is not None else ActiveRule(self.config)
        return self

    @staticmethod
    def _after(rule: _DirectionalRule, first: DirectionDecision, then: DirectionDecision,
               direction: str) -> DirectionDecision:
        """``first`` where it decided, else ``then``; but a pass of ``then`` does not stand
        where ``first``'s own windows read beyond the must-pass part (a weaker source's pass
        against stronger evidence that has not closed: the direction stays undecided), nor
        does an empty ``then`` replace ``first``'s windows."""
        if first.maturity.state != "pending":
            return first
        if then.maturity.state == "pending" and not then.windows:
            return first
        if then.maturity.state == "pass" and first.windows and rule.tests is not None:
            values = {"extra_delay_s": [w.extra_delay for w in first.windows],
                      "tau_factor": [w.tau_factor for w in first.windows]}
            tests = rule.tests.get(direction, {})
            if any(t.beyond_must_pass(values[k]) for k, t in tests.items() if k in values):
                return first
        return then

    def decide(self, analysis: TripAnalysis) -> Decision:
        first = self.transitions.decide(analysis).directions
        out = first
        if self.uses_model:
            second = self.model.decide(analysis).directions
            out = {d: self._after(self.transitions, first[d], second[d], d)
                   for d in DIRECTIONS}
        if self.active.calibrated:
            active = self.active.decide(analysis).directions
            out = {d: self._after(self.active, active[d], out[d], d) for d in DIRECTIONS}
        if self.asymmetry is not None:
            for d, slow in self.asymmetry.decide(analysis.rise_share).items():
                if slow and out[d].maturity.state != "fault":
                    out[d] = DirectionDecision([], [], Maturity("fault", 0, 1, 1),
                                               "asymmetry", "rise_share")
        return Decision(self.name, out)

    def to_dict(self) -> dict[str, Any]:
        return self.record


class ResidualRule:
    """Eq. 5.4 on residual windows: ``thesis`` (steady closed loop, as the thesis wrote it) or
    ``residual_events`` (the windows after each λ event).

    Parameters
    ----------
    config : MonitorConfig
        Maturation and false-alarm target.
    name : str
        ``"thesis"`` or ``"residual_events"``.
    """

    directional: ClassVar[bool] = False

    def __init__(self, config: MonitorConfig, name: str = "thesis") -> None:
        if name not in ("thesis", "residual_events"):
            raise ParameterError(f"residual rule {name!r}; expected thesis or residual_events")
        self.config = config
        self.name = name
        self.values: ResidualThresholds | None = None
        self._record: dict[str, Any] = _uncalibrated(name, "not calibrated")

    @property
    def calibrated(self) -> bool:
        return self.values is not None

    @property
    def record(self) -> dict[str, Any]:
        return self._record

    def _windows(self, analysis: TripAnalysis) -> list[Any]:
        return list(analysis.steady if self.name == "thesis" else analysis.events)

    def fit(self, healthy: Sequence[TripAnalysis], faulty: Sequence[TripAnalysis] = ()
            ) -> ResidualRule:
        self._record = residual_thresholds(self.name, [self._windows(a) for a in healthy],
                                           self.config)
        v = self._record["values"]
        self.values = (None if v is None or v.get("J_mu") is None
                       else ResidualThresholds(float(v["J_mu"]), float(v["J_sigma"])))
        return self

    def decide(self, analysis: TripAnalysis) -> Decision:
        m, n = self.config.maturation_failing, self.config.maturation_last
        wins = self._windows(analysis)
        th = self.values
        if th is None:  # no thresholds, no evidence: undecided, never a pass
            return Decision(self.name, {"all": DirectionDecision(
                wins, [False] * len(wins), Maturity("pending", None, len(wins), 0),
                self.name)})
        fails = [abs(w.mean) >= th.J_mu and w.std >= th.J_sigma for w in wins]
        return Decision(self.name, {"all": DirectionDecision(wins, fails,
                                                             mature(fails, m, n), self.name)})

    def to_dict(self) -> dict[str, Any]:
        return self._record

    @classmethod
    def from_dict(cls, config: MonitorConfig, data: dict[str, Any]) -> ResidualRule:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        config : MonitorConfig
            The calibration's configuration.
        data : dict
            The rule's entry.
        """
        rule = cls(config, str(data.get("rule", "thesis")))
        rule._record = dict(data)
        v = data.get("values")
        rule.values = (None if not v or v.get("J_mu") is None
                       else ResidualThresholds(float(v["J_mu"]), float(v["J_sigma"])))
        return rule


def make_rule(name: str, config: MonitorConfig, share: float = 1.0) -> Rule:
    """A new, unfitted rule by name (one of :data:`~o2diag.monitor.config.RULES`).

    Parameters
    ----------
    name : str
        The rule.
    config : MonitorConfig
        Its configuration.
    share : float
        An evidence source's share of the directional false-alarm budget (the directional
        rules ``transitions``, ``active`` and ``model``).
    """
    if name not in REGISTRY:
        raise ParameterError(f"rule {name!r}; expected one of {', '.join(RULES)}")
    return REGISTRY[name].make(config, share)


def rule_from_dict(name: str, config: MonitorConfig, data: dict[str, Any] | None,
                   reference: dict[str, Any] | None = None) -> Rule:
    """A fitted rule from the model file (an unfitted one, with a note, where the file was
    calibrated before the rule existed).

    Parameters
    ----------
    name : str
        The rule.
    config : MonitorConfig
        The calibration's configuration.
    data : dict or None
        The rule's entry.
    reference : dict, optional
        The fuel cut-off reference (for ``transitions``).
    """
    kind = REGISTRY.get(name)
    if kind is None or kind.restore is None:
        raise ParameterError(f"rule {name!r}: not restored on its own; expected one of "
                             f"{', '.join(n for n, k in REGISTRY.items() if k.restore)}")
    if data is None:
        rule = kind.make(config, 1.0)
        rule.record.update(_uncalibrated(name, "this model file was calibrated before the "
                                         f"{name} rule existed; calibrate it again"))
        return rule
    return kind.restore(config, data, reference)


@dataclass(frozen=True)
class RuleType:
    """How a rule of :data:`REGISTRY` is made and restored.

    Attributes
    ----------
    make : a new, unfitted rule from the configuration and the rule's share of the
        directional false-alarm budget
    restore : the fitted rule from its model-file entry and the fuel cut-off reference; None
        for the ``combined`` rule, which the calibration restores from its parts
    """

    make: Callable[[MonitorConfig, float], Rule]
    restore: Callable[[MonitorConfig, dict[str, Any], dict[str, Any] | None], Rule] | None


#: Every rule of :data:`~o2diag.monitor.config.RULES` by name: the one place a name becomes
#: a rule.
REGISTRY: dict[str, RuleType] = {
    "transitions": RuleType(TransitionsRule, TransitionsRule.from_dict),
    "thesis": RuleType(lambda c, s: ResidualRule(c, "thesis"),
                       lambda c, d, r: ResidualRule.from_dict(c, d)),
    "residual_events": RuleType(lambda c, s: ResidualRule(c, "residual_events"),
                                lambda c, d, r: ResidualRule.from_dict(c, d)),
    "model": RuleType(ModelRule, lambda c, d, r: ModelRule.from_dict(c, d)),
    "active": RuleType(ActiveRule, lambda c, d, r: ActiveRule.from_dict(c, d)),
    "combined": RuleType(lambda c, s: CombinedRule(c), None),
}
