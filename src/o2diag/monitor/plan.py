"""The shortest active test that finds each must-detect pattern: period, reversals, duration
and its cost at the calibrated amplitude, from a calibration of the ``active`` rule
(``o2diag plan``).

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
Each level holds as long as in the healthy trips' tests; the plan says how long a must-detect
answer needs to come most of the way (T_d + ΔT_detect + 3·(τ + (k_detect − 1)·τ_nom)).

The plan keeps the amplitude and the level's hold the healthy trips' tests made, and sets
the number of reversals: answers to another step or hold are not known to keep the healthy
reference and spreads (on the simulator, a step of λ 1 ± 0.02
against a calibration at ± 0.03 gave an aged part's false alarm and found half the
must-detect parts, where σ_w scaled as 1 / step had promised 95 %: the limit cycle and the
tracking controller's reaction do not scale with the step; a plan that also lengthened each
level to a must-detect answer's 1.1 s found 4–5 of 10 one-sided slow parts). Each direction
gets as many more steps as the healthy trips' steps were not evaluable. The plan is checked
against simulated trips with the planned test (``tests/test_active.py``), a hypothesis on any
car but the one simulated until real tests agree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from o2diag.exceptions import ParameterError
from o2diag.monitor.calibration import Calibration
from o2diag.monitor.config import LEAST_TAU_BOUND, MOST_SWITCHES
from o2diag.monitor.decision import SequentialTest
from o2diag.monitor.reference import DIRECTIONS, TransitionReference
from o2diag.monitor.rules import ActiveRule

__all__ = ["plan_active_test"]

#: The patterns, with the directions they act in and the statistic that finds them.
_PATTERNS = {
    "rich_to_lean_delay": (("rich_to_lean",), "extra_delay_s"),
    "lean_to_rich_delay": (("lean_to_rich",), "extra_delay_s"),
    "symmetric_delay": (DIRECTIONS, "extra_delay_s"),
    "rich_to_lean_slow": (("rich_to_lean",), "tau_factor"),
    "lean_to_rich_slow": (("lean_to_rich",), "tau_factor"),
    "symmetric_slow": (DIRECTIONS, "tau_factor"),
}


def _answers_needed(tests: dict[str, dict[str, SequentialTest]], least: int
                    ) -> dict[str, int | None]:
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
            n = test.windows_to_fail(test.mu1, test.z_pass, most=MOST_SWITCHES // 2)
            counts.append(None if n is None else max(n, least))
        out[pattern] = None if None in counts else max(c for c in counts if c is not None)
    return out


def plan_active_test(calibration: Calibration, raster: float | None = None
                     ) -> dict[str, Any]:
    """The shortest active test at the calibrated amplitude and hold that finds every must-detect
    pattern with probability 1 − ``miss_probability``, and its cost in λ·s away from
    stoichiometry.

    Parameters
    ----------
    calibration : Calibration
        With a calibrated ``active`` rule (healthy trips that held an active test).
    raster : float, optional
        The logger's raster: each level's hold is a whole number of frames. [s]

    Returns
    -------
    dict
        ``amplitude``, ``period_s``, ``switches``, ``answers`` per direction, ``duration_s``,
        ``cost_lambda_s``, per pattern the answers it needs (``patterns``), the test it was
        calibrated at (``calibrated``) and what the plan assumes (``assumptions``).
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
    needs = _hold(rule.reference, speed, config, raster)
    hold = float(test.get("hold") or needs)
    # a step's answer is evaluable as often as the healthy trips' were
    share = float(test.get("evaluable_share") or 1.0)
    amplitude = round(step / 2.0, 3)
    needed = _answers_needed(rule.tests, config.sequential_min_windows)
    candidates: list[dict[str, Any]] = []
    if all(n is not None for n in needed.values()):
        each = {d: math.ceil(max(n or 0 for p, n in needed.items() if d in _PATTERNS[p][0])
                             / share - 1e-9) for d in DIRECTIONS}
        # S reversals: ⌈S/2⌉ lean-to-rich answers, ⌊S/2⌋ rich-to-lean ones
        switches = max(2 * each["lean_to_rich"] - 1, 2 * each["rich_to_lean"])
        if switches <= MOST_SWITCHES:
            duration = (switches + 1) * hold
            candidates.append({"amplitude": amplitude, "finds_every_pattern": True,
                               "switches": switches, "duration_s": duration,
                               "cost_lambda_s": amplitude * duration, "patterns": needed,
                               "answers": {"rich_to_lean": switches // 2,
                                           "lean_to_rich": (switches + 1) // 2}})
    able = [c for c in candidates if c["finds_every_pattern"]]
    if not able:
        blind = sorted(p for p, n in needed.items() if n is None)
        raise ParameterError(
            f"no square wave of at most {MOST_SWITCHES} reversals at the calibrated "
            f"amplitude {amplitude:g} finds every must-detect pattern with probability "
            f"{1 - config.miss_probability:g} on this calibration"
            + (f" ({', '.join(blind)}: no number of answers does; the healthy answers scatter "
               "too much between trips)" if blind else "")
            + "; calibrate on healthy trips with a larger test step")
    best = min(able, key=lambda c: (c["cost_lambda_s"], c["duration_s"]))
    return {
        "kind": "active_test_plan", "version": 1,
        "amplitude": best["amplitude"], "period_s": 2.0 * hold, "switches": best["switches"],
        "answers": best["answers"], "duration_s": best["duration_s"],
        "cost_lambda_s": best["cost_lambda_s"], "patterns": best["patterns"],
        "detect_probability": 1.0 - config.miss_probability,
        "false_alarm": calibration.data.get("budget", {}).get("active"),
        "calibrated": {"step": step, "amplitude": step / 2.0, "engine_speed": speed,
                       "answers_per_trip": test.get("answers_per_trip"),
                       "evaluable_share": share},
        "assumptions": [
            "the calibrated amplitude: the healthy reference and spreads of answers to "
            "other steps are not known (the closed loop's reaction and the limit cycle do "
            "not scale with the step)",
            f"a step's answer is evaluable as often as in the healthy trips "
            f"({100 * share:.0f} %), and each direction gets that many more steps",
            f"each level holds {hold:.2f} s, as in the healthy trips' tests (a must-detect "
            f"answer at {speed:.0f} rpm comes most of the way in {needs:.2f} s; answers that "
            "outlast a level are fitted together with the next)",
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
        td, tau = a + b * x, max(c + e * x, LEAST_TAU_BOUND)
        slow = tau + (config.must_detect_factor - 1.0) * config.tau_nominal
        longest = max(longest, td + config.must_detect_delay + 3.0 * slow)
    hold = max(longest, config.active_min_hold)
    if raster:
        hold = math.ceil(hold / raster - 1e-9) * raster
    return float(hold)
