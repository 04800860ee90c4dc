"""Heavy quality checks of the simulator (``pytest -m slow``; run by .ci/run)."""

import numpy as np
import pytest

from o2diag.conventions import FAULT_PATTERNS
from o2diag.sim import EngineParams, Environment, Fault, SensorParams, simulate
from o2diag.sim.steptest import fuel_step_programme, step_responses
from o2diag.sim.summary import summarize_trip

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("seed", range(8))
def test_healthy_production_parts_hold_lambda(seed):
    """Part-to-part sensors and injectors, warm or cold, hot or cold day, sea level or
    altitude: with a warm engine the closed loop keeps λ within ±3 % for ≥ 95 % of
    closed-loop time; during a cold start's warm-up (larger, worse compensated fuel film) for
    ≥ 85 %."""
    rng = np.random.default_rng(seed)
    env = Environment(ambient_temperature=float(rng.uniform(-5, 35)),
                      altitude=float(rng.uniform(0, 1500)),
                      start="cold" if seed % 2 else "warm")
    rec = simulate("wltc", sensor=SensorParams().sample(seed), engine=EngineParams().sample(seed),
                   environment=env, random_state=seed)
    s = summarize_trip(rec)
    closed = rec["closed_loop_active"] > 0.5
    warm = rec["coolant_temperature"] >= 70.0
    inside = np.abs(rec["lambda_sensor"] / rec["lambda_setpoint"] - 1.0) <= 0.03
    assert np.mean(inside[closed & warm]) >= 0.95, s
    if env.start == "cold":
        assert np.mean(inside[closed & ~warm]) >= 0.85, s
    assert s.distance == pytest.approx(23.266, rel=0.005)


@pytest.mark.parametrize(("speed", "torque"), [(1000.0, 30.0), (2500.0, 120.0)])
@pytest.mark.parametrize("pattern", FAULT_PATTERNS)
def test_patterns_at_other_operating_points(pattern, speed, torque):
    severity = 0.3 if "delay" in pattern else 3.0
    fault = Fault(pattern, severity)

    def measure(f):
        fits = [s for s in step_responses(simulate(fuel_step_programme(speed, torque), fault=f))
                if s.time > 15.5]
        return {d: (np.median([s.delay for s in fits if s.direction == d]),
                    np.median([s.time_constant for s in fits if s.direction == d]))
                for d in ("lean_to_rich", "rich_to_lean")}

    healthy, faulty = measure(None), measure(fault)
    for d, acts in zip(("lean_to_rich", "rich_to_lean"), fault.directions, strict=True):
        idx = 0 if fault.kind == "delay" else 1
        change = faulty[d][idx] - healthy[d][idx]
        if acts:
            assert change > (0.2 if fault.kind == "delay" else 0.08), (d, change)
        else:
            assert abs(change) < 0.03, (d, change)


def test_every_cycle_simulates_plausibly():
    for name in ("nedc", "urban", "idle_heavy", "highway", "sweep"):
        rec = simulate(name, random_state=2)
        s = summarize_trip(rec)
        assert np.all(np.isfinite(rec["lambda_sensor"])), name
        assert s.lambda_within_3pct >= 0.95, (name, s)
        assert np.nanmax(rec["air_mass"]) < 900 and np.nanmin(rec["air_mass"]) > 30, name


def test_demo_runs_every_stage_and_faults_raise_the_residual(tmp_path):
    from o2diag.jobs import run_demo

    result = run_demo(tmp_path, seed=0, raster=0.01)
    for name in ("model.o2m", "linear.csv", "linear.json", "labels.csv", "simulation.json",
                 "demo.json"):
        assert (tmp_path / name).exists(), name
    rms = {r["label"]: r["residual_rms"] for r in result["residuals"]}
    healthy = max(rms["healthy"], rms["aged k=1.4, ΔT=0.04 s"])
    faults = {k: v for k, v in rms.items() if ":" in k}
    assert len(faults) == 6
    assert all(v > healthy for v in faults.values()), rms
    assert result["train"]["metrics"]["test"]["R"] > 0.8
    # the monitor, calibrated on a healthy fleet, judges trips it never saw
    for name in ("calibration.json", "evaluation.json"):
        assert (tmp_path / name).exists(), name
    for part in ("files", "fleet"):
        ev = result["evaluation"][part]["rules"]["transitions"]
        assert ev["false_alarms"]["healthy"]["count"] == 0, part
        assert ev["false_alarms"]["aged"]["count"] == 0, part
        must = ev["detection"]["must_detect"]
        matured = ev["detection"]["must_detect_matured"]
        assert must["n"] >= 6 and matured["count"] == matured["n"], (part, must, matured)
        assert must["n"] - matured["n"] <= 2  # short trips may not mature: not_evaluated
        assert ev["isolation"]["accuracy"]["count"] == ev["isolation"]["accuracy"]["n"]
        assert ev["false_isolation_non_sensor"]["count"] == 0
    # the thesis's literal rule ships too: whatever it detects, it must not alarm on healthy
    # or aged sensors either
    thesis = result["evaluation"]["fleet"]["rules"]["thesis"]
    assert thesis["false_alarms"]["healthy"]["count"] == 0
    assert thesis["false_alarms"]["aged"]["count"] == 0


@pytest.mark.parametrize("tau_nominal", [0.05, 0.1, 0.15])
def test_time_constant_factor_reads_an_aged_sensor_within_specification(tau_nominal):
    """Issue 17, item 2: f = τ / τ_ref keeps an aged sensor (k = 1.5) near 1.5 whatever its
    nominal τ; the older (τ − τ_ref + τ_nom) / τ_nom read 1.62–1.79 here (the sensor is 1.3 ×
    slower at overrun flow), a must-detect k = 3 sensor still reads far above it."""
    from o2diag.monitor.reference import TransitionReference
    from o2diag.monitor.transitions import find_transitions
    from o2diag.sim import Fault, SensorParams, simulate

    def answers(seed, cycle="wltc", **kw):
        sensor = SensorParams(tau_nominal=tau_nominal, tau0=tau_nominal,
                              aged_tau_factor=kw.pop("aged", 1.0))
        rec = simulate(cycle, sensor=sensor, raster=0.02, random_state=seed, **kw)
        return [t for t in find_transitions(rec) if t.evaluable]

    ref = TransitionReference.fit([t for seed in range(3) for t in answers(seed)])

    def medians(**kw):
        w = ref.windows(answers(7, "nedc", **kw), tau_nominal)
        return [float(np.median([x.tau_factor for x in w if x.direction == d]))
                for d in ("rich_to_lean", "lean_to_rich")]

    aged, slow = medians(aged=1.5), medians(fault=Fault("symmetric_slow", 3.0))
    assert max(aged) < 1.65 and min(aged) > 1.3
    assert min(slow) > max(aged) + 0.7
