"""The six fault patterns, measured from the sensor output with forced fuel steps."""

import numpy as np
import pytest

from o2diag.conventions import FAULT_PATTERNS
from o2diag.exceptions import ParameterError
from o2diag.sim import Fault, SensorParams, parse_fault, simulate
from o2diag.sim.steptest import fuel_step_programme, step_responses

DIRECTIONS = ("lean_to_rich", "rich_to_lean")


def _measure(fault, speed=1500.0, torque=60.0, seed=3, sensor=None):
    rec = simulate(fuel_step_programme(speed, torque), fault=fault, sensor=sensor,
                   random_state=seed)
    fits = [s for s in step_responses(rec) if s.time > 12.5]
    return {d: (np.median([s.delay for s in fits if s.direction == d]),
                np.median([s.time_constant for s in fits if s.direction == d]))
            for d in DIRECTIONS}


@pytest.fixture(scope="module")
def healthy():
    return _measure(None)


@pytest.mark.parametrize("pattern", FAULT_PATTERNS)
def test_fault_shows_only_in_its_directions(healthy, pattern):
    severity = 0.3 if "delay" in pattern else 3.0
    fault = Fault(pattern, severity)
    faulty = _measure(fault)
    acts = dict(zip(DIRECTIONS, fault.directions, strict=True))
    tau_nom = SensorParams().tau_nominal
    for d in DIRECTIONS:
        d_delay = faulty[d][0] - healthy[d][0]
        d_tau = faulty[d][1] - healthy[d][1]
        if fault.kind == "delay":
            expected = severity if acts[d] else 0.0
            assert d_delay == pytest.approx(expected, abs=0.03), d
            assert abs(d_tau) < 0.03, d
        else:
            # effective τ = k·τ_nom in the faulty direction, the part's own elsewhere
            if acts[d]:
                assert d_tau > 0.6 * (severity - 1) * tau_nom, d
            else:
                assert abs(d_tau) < 0.02, d
            assert abs(d_delay) < 0.03, d


def test_severity_is_against_the_nominal_sensor():
    """A slow part (τ0 = 1.25 τ_nom) with k = 3 answers as slowly as a nominal one with
    k = 3: the fault sets k·τ_nom, not k·τ0."""
    slow_part = SensorParams(tau0=1.25 * SensorParams().tau_nominal)
    a = _measure(Fault("symmetric_slow", 3.0), sensor=slow_part)
    b = _measure(Fault("symmetric_slow", 3.0))
    for d in DIRECTIONS:
        assert a[d][1] == pytest.approx(b[d][1], rel=0.08)


def test_fault_onset():
    rec = simulate(fuel_step_programme(1500.0, 60.0, n_steps=10),
                   fault=Fault("lean_to_rich_delay", 0.3, onset=25.0), random_state=3)
    fits = [s for s in step_responses(rec) if s.time > 12.5 and s.direction == "lean_to_rich"]
    before = [s.delay for s in fits if s.time < 24.0]
    after = [s.delay for s in fits if s.time > 26.0]
    assert np.median(after) - np.median(before) == pytest.approx(0.3, abs=0.04)


def test_parse_and_validate():
    assert parse_fault("lean_to_rich_delay:0.3") == Fault("lean_to_rich_delay", 0.3)
    with pytest.raises(ParameterError, match="unknown fault pattern 'slow'"):
        parse_fault("slow:3")
    with pytest.raises(ParameterError, match="must be within 0"):
        parse_fault("symmetric_delay:-0.1")
    with pytest.raises(ParameterError, match="within 1"):
        parse_fault("symmetric_slow:0.5")
    with pytest.raises(ParameterError, match="PATTERN:SEVERITY"):
        parse_fault("symmetric_slow")
    with pytest.raises(ParameterError, match="not a number"):
        parse_fault("symmetric_slow:x")


def test_healthy_part_variation_within_specification():
    parts = [SensorParams().sample(seed) for seed in range(200)]
    ratios = np.array([p.tau0 / p.tau_nominal for p in parts])
    assert ratios.min() >= 0.75 and ratios.max() <= 1.25
    assert ratios.std() > 0.1
    assert SensorParams().sample(4) == SensorParams().sample(4)


def test_aged_within_specification_acts_in_both_directions(healthy):
    aged = SensorParams(aged_tau_factor=1.5, aged_extra_delay=0.05)
    m = _measure(None, sensor=aged)
    for d in DIRECTIONS:
        assert m[d][0] - healthy[d][0] == pytest.approx(0.05, abs=0.02)
        assert m[d][1] > healthy[d][1] + 0.02
