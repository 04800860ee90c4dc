"""The shortest active test that finds each must-detect pattern: amplitude, period, reversals,
duration and its cost, from a calibration of the ``active`` rule (``o2diag plan``).

What a plan rests on, all read from the calibration:

- per direction and statistic, the sequential test (:class:`~o2diag.monitor.decision.
  SequentialTest`): the must-pass and must-detect levels μ0 and μ1, the healthy spread within a
  trip σ_w and between trips σ_b, the false-alarm share z_fail and the miss probability z_pass;
- the healthy answer's dead time and time constant at the test's engine speed (the reference);
- the set-point step the healthy trips' tests made (``test.step`` of the rule's record).

A must-detect part is found with probability 1 − miss (0.95 by default) after the number of
answers :meth:`~o2diag.monitor.decision.SequentialTest.windows_to_fail` gives at μ1 with z_pass.
A delay pattern needs that many answers on e in each direction it acts in, a slow pattern on
f. A square wave of S reversals gives ⌈S/2⌉ lean-to-rich and ⌊S/2⌋ rich-to-lean answers at full
step (its first half-step, leaving the limit cycle, and its return to λ 1 are not counted).
Each level holds long enough for a must-detect answer to come most of the way
(T_d + ΔT_detect + 3·(τ + (k_detect − 1)·τ_nom), at least ``active_min_hold``).

Another amplitude than the calibrated one is a model, stated in the plan: the within-trip
spread of an answer's timing comes from the reading's noise and the limit cycle against the
step, so σ_w (and the healthy tail margins) scale as (calibrated step / step); σ_b, what
healthy trips' answers scatter beyond that, does not. The plan is checked against simulated
trips with the planned test (``tests/test_active.py``), a hypothesis on any car but the one
simulated until real tests agree.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from o2diag.exceptions import ParameterError
from o2diag.monitor.calibration import Calibration
from o2diag.monitor.decision import SequentialTest
from o2diag.monitor.reference import DIRECTIONS, TransitionReference
from o2diag.monitor.rules import ActiveRule

__all__ = ["AMPLITUDES", "plan_active_test"]

#: The set-point amplitudes a plan tries (λ 1 ± each) [-].
AMPLITUDES = tuple(round(0.01 + 0.005 * i, 3) for i in range(19))
#: Most reversals a plan proposes (a test of 20 answers each way) [-].
_MOST_SWITCHES = 40
#: The patterns, with the directions they act in and the statistic that finds them.
_PATTERNS = {
    "rich_to_lean_delay": (("rich_to_lean",), "extra_delay_s"),
    "lean_to_rich_delay": (("lean_to_rich",), "extra_delay_s"),
    "symmetric_delay": (DIRECTIONS, "extra_delay_s"),
    "rich_to_lean_slow": (("rich_to_lean",), "tau_factor"),
    "lean_to_rich_slow": (("lean_to_rich",), "tau_factor"),
    "symmetric_slow": (DIRECTIONS, "tau_factor"),
}


def _scaled(test: SequentialTest, ratio: float) -> SequentialTest:
    """The test at a step ``1 / ratio`` times the calibrated one: σ_w and the tail margins
    scale with ``ratio``."""
    return replace(test, sigma_within=test.sigma_within * ratio,
                   tail=tuple(x * ratio for x in test.tail))


def _answers_needed(tests: dict[str, dict[str, SequentialTest]], ratio: float,
                    least: int) -> dict[str, int | None]:
    """Per pattern, the answers in each direction it acts in that find a must-detect part
    with probability 1 − miss (None: no number up to the plan's most)."""
    out: dict[str, int | None] = {}
    for pattern, (directions, key) in _PATTERNS.items():
        counts: list[int | None] = []
        for d in directions:
            test = tests.get(d, {}).get(key)
            if test is None:
                counts.append(None)
                continue
            n = _scaled(test, ratio).windows_to_fail(test.mu1, test.z_pass,
                                                     most=_MOST_SWITCHES // 2)
            counts.append(None if n is None else max(n, least))
        out[pattern] = None if None in counts else max(c for c in counts if c is not None)
    return out


def plan_active_test(calibration: Calibration, raster: float | None = None,
                     amplitudes: tuple[float, ...] = AMPLITUDES) -> dict[str, Any]:
    """The active test of least cost (λ·s away from stoichiometry) that finds every
    must-detect pattern with probability 1 − ``miss_probability``.

    Parameters
    ----------
    calibration : Calibration
        With a calibrated ``active`` rule (healthy trips that held an active test).
    raster : float, optional
        The logger's raster: each level's hold is a whole number of frames. [s]
    amplitudes : tuple of float
        The amplitudes tried. [-]

    Returns
    -------
    dict
        ``amplitude``, ``period_s``, ``switches``, ``answers`` per direction, ``duration_s``,
        ``cost_lambda_s``, per pattern the answers it needs (``patterns``), the test it was
        calibrated at (``calibrated``), the other amplitudes' costs (``candidates``) and the
        model's assumptions (``assumptions``).
    """
    rule = calibration.rules.get("active")
    if not isinstance(rule, ActiveRule) or rule.tests is None or rule.reference is None:
        raise ParameterError("the calibration has no calibrated active rule: calibrate on "
                             "healthy trips that hold an active test (logged set-point steps) "
                             "and on the sequential decision")
    config = calibration.config
    test = rule.record.get("test") or {}
    step = float(test.get("step") or 0.0)
    if not step > 0:
        raise ParameterError("the active rule's record holds no test step (calibrated before "
                             "plans existed): calibrate again")
    speed = float(test.get("engine_speed") or np.mean(
        [np.mean(v) for v in rule.reference.speed_range.values()]))
    hold = _hold(rule.reference, speed, config, raster)
    candidates: list[dict[str, Any]] = []
    for amplitude in amplitudes:
        ratio = step / (2.0 * amplitude)
        needed = _answers_needed(rule.tests, ratio, config.sequential_min_windows)
        if any(n is None for n in needed.values()):
            candidates.append({"amplitude": amplitude, "finds_every_pattern": False})
            continue
        each = {d: max(n or 0 for p, n in needed.items() if d in _PATTERNS[p][0])
                for d in DIRECTIONS}
        # S reversals: ⌈S/2⌉ lean-to-rich answers, ⌊S/2⌋ rich-to-lean ones
        switches = max(2 * each["lean_to_rich"] - 1, 2 * each["rich_to_lean"])
        if switches > _MOST_SWITCHES:
            candidates.append({"amplitude": amplitude, "finds_every_pattern": False})
            continue
        duration = (switches + 1) * hold
        candidates.append({"amplitude": amplitude, "finds_every_pattern": True,
                           "switches": switches, "duration_s": duration,
                           "cost_lambda_s": amplitude * duration, "patterns": needed,
                           "answers": {"rich_to_lean": switches // 2,
                                       "lean_to_rich": (switches + 1) // 2}})
    able = [c for c in candidates if c["finds_every_pattern"]]
    if not able:
        raise ParameterError(
            f"no square wave of at most {_MOST_SWITCHES} reversals at amplitudes "
            f"{amplitudes[0]:g}–{amplitudes[-1]:g} finds every must-detect pattern with "
            f"probability {1 - config.miss_probability:g} on this calibration (its healthy "
            "answers scatter too much between trips)")
    best = min(able, key=lambda c: (c["cost_lambda_s"], c["duration_s"]))
    return {
        "kind": "active_test_plan", "version": 1,
        "amplitude": best["amplitude"], "period_s": 2.0 * hold, "switches": best["switches"],
        "answers": best["answers"], "duration_s": best["duration_s"],
        "cost_lambda_s": best["cost_lambda_s"], "patterns": best["patterns"],
        "detect_probability": 1.0 - config.miss_probability,
        "false_alarm": calibration.data.get("budget", {}).get("active"),
        "calibrated": {"step": step, "amplitude": step / 2.0, "engine_speed": speed,
                       "answers_per_trip": test.get("answers_per_trip")},
        "candidates": candidates,
        "assumptions": [
            "each answer's within-trip timing spread scales as the calibrated step over the "
            "planned one; the trip-to-trip spread does not",
            f"each level holds {hold:.2f} s: the healthy answer at {speed:.0f} rpm plus the "
            "must-detect delay and lag, three time constants",
            "the first half-step (from the limit cycle) and the return to λ 1 are not counted",
            "run warm, at a held operating point, in closed loop, away from fuel cut-offs"],
    }


def _hold(reference: TransitionReference, speed: float, config: Any,
          raster: float | None) -> float:
    """How long each level of the test holds: a must-detect answer comes most of the way."""
    x = 1000.0 / speed
    longest = 0.0
    for d in DIRECTIONS:
        a, b = reference.dead_time[d]
        c, e = reference.time_constant[d]
        td, tau = a + b * x, max(c + e * x, 1e-3)
        slow = tau + (config.must_detect_factor - 1.0) * config.tau_nominal
        longest = max(longest, td + config.must_detect_delay + 3.0 * slow)
    hold = max(longest, config.active_min_hold)
    if raster:
        hold = math.ceil(hold / raster - 1e-9) * raster
    return float(hold)
