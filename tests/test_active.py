"""The active A/F test: the simulator's ECU steps the λ set point, the monitor finds the steps
in the logged set point alone and times the sensor's answer to each, and the ``active`` rule
decides from them under its share of the one false-alarm budget."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from o2diag.exceptions import ParameterError
from o2diag.monitor import MonitorConfig
from o2diag.monitor.active import find_active_answers, fit_step_answer, set_point_steps
from o2diag.monitor.transitions import LEAN_TO_RICH, RICH_TO_LEAN, logger_kernel
from o2diag.recording import Recording, Segment
from o2diag.sim import Fault, parse_active_test, simulate
from o2diag.sim.params import EcuParams

TEST = {"amplitude": 0.03, "period": 1.6, "switches": 10}


@pytest.fixture(scope="module")
def nedc_test() -> Recording:
    return simulate("nedc", ecu=EcuParams().with_active_test(**TEST), raster=0.01,
                    random_state=3)


def test_without_a_test_the_simulator_is_unchanged(wltc_warm):
    again = simulate("wltc", ecu=EcuParams(active_test_amplitude=0.0), raster=0.01,
                     random_state=0)
    for name in ("lambda_sensor", "lambda_controller", "fuel_mass", "lambda_setpoint"):
        np.testing.assert_array_equal(again[name], wltc_warm[name])


def test_the_ecu_steps_the_set_point_in_closed_loop(nedc_test):
    seg = nedc_test.segments[0]
    t, sp = seg.time, seg.data["lambda_setpoint"]
    steps = set_point_steps(t, sp)
    test = [s for s in steps if abs(s.before - 1.0) < 0.05 and abs(s.after - 1.0) < 0.05]
    # one complete test: 1 → 1.03, ten reversals, back to 1 (12 edges), every half period
    assert len(test) == TEST["switches"] + 2
    gaps = np.diff([s.time for s in test])
    np.testing.assert_allclose(gaps, TEST["period"] / 2, atol=0.011)
    assert {round(s.after, 3) for s in test[:-1]} == {0.97, 1.03}
    during = (t >= test[0].time) & (t <= test[-1].time)
    assert np.all(seg.data["closed_loop_active"][during] > 0.5)  # the controller tracks
    assert test[0].time >= 60.0  # not before the test's earliest start


def test_active_test_settings_are_checked():
    assert parse_active_test("0.05") == {"amplitude": 0.05}
    assert parse_active_test("0.03:2:6:30") == {"amplitude": 0.03, "period": 2.0,
                                                "switches": 6, "after": 30.0}
    for bad in ("0.5", "0.03:0.1", "0.03:1.6:2.5", "x", "0.03::4"):
        with pytest.raises(ParameterError, match="active test"):
            parse_active_test(bad)


def test_set_point_steps_through_a_logger():
    t = np.arange(0.0, 12.0, 0.1)
    sp = np.where((t >= 3.0) & (t < 6.0), 1.03, np.where(t >= 6.0, 0.97, 1.0))
    blank = sp.copy()
    blank[1::2] = np.nan  # a MED17-like channel refreshed every second frame, blanks between
    fine = np.arange(0.0, 12.0, 0.01)
    ramped = np.interp(fine, t, sp)  # linear interpolation onto a finer raster
    held = np.interp(fine, t[::2], sp[::2])  # the blank-celled channel interpolated
    for tt, x in ((t, sp), (t, blank), (fine, ramped), (fine, held)):
        steps = set_point_steps(tt, x)
        assert [s.direction for s in steps] == [RICH_TO_LEAN, LEAN_TO_RICH]
        # the edge lies within the frames that show it
        assert abs(steps[0].time - 2.95) <= 0.11 and abs(steps[1].time - 5.95) <= 0.11
    drift = 1.0 - 0.05 * np.exp(-t / 3.0)  # a cold start's enrichment fading: no step
    assert set_point_steps(t, drift) == []
    assert set_point_steps(t, np.where(t > 6, 1.01, 1.0)) == []  # smaller than min_step


def test_step_answer_fit_recovers_dead_time_and_lag_through_the_logger():
    rng = np.random.default_rng(0)
    step, td, tau = 0.08, 0.21, 0.09
    lags, weights = logger_kernel(0.01, step, refresh=1)
    fine = np.arange(-0.3, 0.8, 0.001)
    phi_fine = 1 / 1.03 + (1 / 0.97 - 1 / 1.03) * (1 - np.exp(-np.maximum(fine - td, 0) / tau))
    for phase in (0.0, 0.03, 0.061):
        logged_t = np.arange(-0.3, 0.8, step) + phase
        logged = np.interp(logged_t, fine, phi_fine) + rng.normal(0, 0.001, logged_t.size)
        t = np.arange(-0.3, 0.8, 0.01)
        phi = np.interp(t, logged_t, logged)
        out = fit_step_answer(t, phi, (0.15, 0.05, 1 / 1.03, 1 / 0.97), lags, weights,
                              samples_per_log=step / 0.01, earliest=step)
        assert abs(out[0] - td) < max(3 * out[4], 0.02)
        assert abs(out[1] - tau) < max(3 * out[5], 0.03)
        assert 0 < out[4] < 0.05 and 0 < out[5] < 0.05


@pytest.mark.parametrize("fault, late, slow", [
    (Fault("rich_to_lean_slow", 3.0), None, RICH_TO_LEAN),
    (Fault("lean_to_rich_delay", 0.3), LEAN_TO_RICH, None),
])
def test_answers_move_in_the_faulted_direction_only(nedc_test, fault, late, slow):
    faulty = simulate("nedc", ecu=EcuParams().with_active_test(**TEST), raster=0.01,
                      random_state=3, fault=fault)

    def medians(rec):
        ans = [a for a in find_active_answers(rec) if a.evaluable]
        return {d: (np.median([a.dead_time for a in ans if a.direction == d]),
                    np.median([a.time_constant for a in ans if a.direction == d]))
                for d in (RICH_TO_LEAN, LEAN_TO_RICH)}

    healthy, bad = medians(nedc_test), medians(faulty)
    for d in (RICH_TO_LEAN, LEAN_TO_RICH):
        extra = bad[d][0] - healthy[d][0]
        if d == late:  # the dead time rises by the fault's ΔT (the loop's reaction aside)
            assert extra == pytest.approx(0.3, abs=0.08)
        else:  # a lag, or the other direction, leaves the dead time where it was
            assert abs(extra) < 0.06
    if slow is not None:
        # the time constant rises by at least most of the sensor's own (k − 1)·τ_nom (the
        # tracking controller answers the slow reading and stretches it further), the other
        # direction's by far less
        other = LEAN_TO_RICH if slow == RICH_TO_LEAN else RICH_TO_LEAN
        rise = bad[slow][1] - healthy[slow][1]
        assert rise > 0.7 * 2 * 0.075
        assert abs(bad[other][1] - healthy[other][1]) < rise / 3


def test_steps_without_closed_loop_or_near_a_cut_off_are_no_answers(nedc_test):
    seg = nedc_test.segments[0]
    open_loop = {**seg.data, "closed_loop_active": np.zeros(seg.time.size)}
    rec = Recording([Segment(seg.time, open_loop)], nedc_test.units,
                    nedc_test.metadata, nedc_test.raster)
    answers = find_active_answers(rec)
    assert answers and not any(a.evaluable for a in answers)
    assert all("closed loop" in a.reason or "moves" in a.reason for a in answers)
    # the purge's steps after each cut-off are no test's: left out
    assert not any(abs(a.lambda_end - 0.93) < 0.01 or abs(a.lambda_start - 0.93) < 0.01
                   for a in find_active_answers(nedc_test))
    # a set point that is only the fallback of 1 holds no test
    meta = {**nedc_test.metadata, "fallbacks": {"lambda_setpoint": "1"}}
    assert find_active_answers(Recording(nedc_test.segments, nedc_test.units, meta,
                                         nedc_test.raster)) == []


# --- the rule, end to end on a small DFCO-off fleet (simulated: a hypothesis) --------------
@pytest.fixture(scope="module")
def active_fleet(small_model):
    from o2diag._parallel import map_tasks
    from o2diag.jobs.fleet import analyse_spec, simulated_specs

    model, meta = small_model
    config = MonitorConfig()
    healthy = [s for s in simulated_specs(8, 5, n_aged=0, per_pattern=0, non_sensor=0,
                                          fuel_cut=False, active_test=TEST)
               if s["start"] == "warm"]
    faulty = simulated_specs(0, 9, n_aged=0, per_pattern=1,
                             severities={"delay": (0.3,), "slow": (3.0,)}, non_sensor=0,
                             fuel_cut=False, active_test=TEST)
    faulty = [dict(s, cycle="nedc", start="warm") for s in faulty]
    done = map_tasks(analyse_spec, healthy + faulty, (model, meta, config), 2)
    return ([a for a, _ in done[:len(healthy)]],
            [(a, s) for (a, _), s in zip(done[len(healthy):], faulty, strict=True)],
            (model, meta))


@pytest.fixture(scope="module")
def active_cal(active_fleet):
    from o2diag.monitor.calibration import calibrate

    return calibrate(active_fleet[0], MonitorConfig())


def test_the_active_rule_finds_and_names_faults_a_dfco_off_car_cannot_show(active_fleet,
                                                                           active_cal):
    from o2diag.monitor import diagnose
    from o2diag.monitor.calibration import Calibration

    healthy, faulty, _ = active_fleet
    cal = active_cal
    assert cal.rules["active"].calibrated and not cal.rules["transitions"].calibrated
    split = cal.data["budget"]
    # one budget: the sources that decide share it, with the rise-share test's part
    assert split["transitions"] == 0.0 and split["active"] > 0
    assert split["active"] + split["model"] + split["rise_share"] <= split["false_alarm"] + 1e-15
    assert cal.held_out["active"]["false_alarm_trips"]["count"] == 0
    for a in healthy:
        assert diagnose(a, cal, "active")["verdict"] == "ok"
    back = Calibration.from_dict(cal.to_dict())
    named = 0
    for a, spec in faulty:
        d = diagnose(a, cal)
        assert d["verdict"] == "fault", spec["fault"]
        assert diagnose(a, back) == d  # the stored calibration decides the same
        named += d["pattern"] == spec["fault"]
    assert named >= len(faulty) - 1


def test_joint_fit_jacobian_matches_finite_differences_and_overlaps_are_resolved():
    from scipy.optimize import approx_fprime

    from o2diag.monitor.active import _steps_model, fit_step_answers

    t = np.arange(-0.3, 2.4, 0.01)
    edges = np.array([0.0, 0.8, 1.6])
    lags, weights = logger_kernel(0.01, 0.05)
    theta = np.array([0.97, 0.4513, 0.2037, 0.06, 0.1317, 0.0713, -0.06, 0.4429, 0.2113, 0.06])
    _, jac = _steps_model(theta, t, edges, lags, weights)
    for row in (10, 60, 95, 150, 230):
        def value(x, row=row):
            return _steps_model(x, t, edges, lags, weights)[0][row]

        np.testing.assert_allclose(jac[row], approx_fprime(theta, value, 1e-7), atol=2e-5)
    # a late answer (T_d 0.45 s + 3 τ reaches past the next edge at 0.8 s) and the next one
    # recovered together, where a fit edge by edge would take its tail for the next start
    phi = _steps_model(theta, t, edges, lags, weights)[0]
    rows, level = fit_step_answers(t, phi, edges, [(0.2, 0.1, 0.06), (0.2, 0.1, -0.06),
                                                   (0.2, 0.1, 0.06)], 0.97, lags, weights)
    np.testing.assert_allclose(rows[:, :3].ravel(), theta[1:], atol=2e-4)
    assert level == pytest.approx(0.97, abs=1e-5)


def test_the_plan_finds_what_it_promises_on_simulated_trips(active_fleet, active_cal):
    """The plan's test, run by the simulator's ECU on must-detect parts of every pattern, finds
    them as the plan predicts (95 % each; a hypothesis on any other car)."""
    from o2diag._parallel import map_tasks
    from o2diag.jobs.fleet import analyse_spec, simulated_specs
    from o2diag.monitor import diagnose
    from o2diag.monitor.plan import plan_active_test

    plan = plan_active_test(active_cal, raster=0.01)
    assert plan["detect_probability"] == pytest.approx(0.95)
    assert plan["answers"]["rich_to_lean"] + plan["answers"]["lean_to_rich"] == plan["switches"]
    assert plan["duration_s"] == pytest.approx((plan["switches"] + 1) * plan["period_s"] / 2)
    assert plan["cost_lambda_s"] == pytest.approx(plan["amplitude"] * plan["duration_s"])
    # at the calibrated amplitude, each direction with the answers its patterns need
    assert plan["amplitude"] == pytest.approx(TEST["amplitude"], abs=0.003)
    for d, n in plan["answers"].items():
        need = max(k for p, k in plan["patterns"].items() if d in p or "symmetric" in p)
        assert n >= need / plan["calibrated"]["evaluable_share"] - 1e-9
    planned = {"amplitude": plan["amplitude"], "period": plan["period_s"],
               "switches": plan["switches"]}
    specs = [dict(s, cycle="nedc", start="warm") for s in simulated_specs(
        0, 21, n_aged=0, per_pattern=1, severities={"delay": (0.3,), "slow": (3.0,)},
        non_sensor=0, fuel_cut=False, active_test=planned)]
    model, meta = active_fleet[2]
    done = map_tasks(analyse_spec, specs, (model, meta, active_cal.config), 2)
    found = sum(diagnose(a, active_cal)["verdict"] == "fault" for a, _ in done)
    assert found >= len(specs) - 1  # 95 % each: at most one of six missed


def test_a_plan_needs_a_calibrated_active_rule(active_fleet):
    from o2diag.monitor.calibration import calibrate
    from o2diag.monitor.plan import plan_active_test

    healthy = active_fleet[0]
    bare = [dataclasses.replace(a, active=[]) for a in healthy]
    with pytest.raises(ParameterError, match="no calibrated active rule"):
        plan_active_test(calibrate(bare, MonitorConfig()))


def test_plan_command_writes_the_plan_and_refuses_a_model_without_a_test(active_fleet,
                                                                         active_cal, tmp_path,
                                                                         capsys):
    import json

    from o2diag.cli import main
    from o2diag.narx import save

    model, meta = active_fleet[2]
    path = tmp_path / "m.o2m"
    save(model, path, {**meta, "monitor": active_cal.to_dict()})
    out = tmp_path / "plan.json"
    assert main(["plan", str(path), "--raster", "0.02", "-o", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert printed == written and written["kind"] == "active_test_plan"
    assert round(written["period_s"] / 2 / 0.02, 9) == round(written["period_s"] / 2 / 0.02)
    bare = tmp_path / "bare.o2m"
    save(model, bare, meta)
    assert main(["plan", str(bare)]) != 0
    assert "no monitor calibration" in capsys.readouterr().err


def test_the_report_states_the_budget_and_the_active_tests(active_cal):
    from o2diag.report.html import _calibration

    html = _calibration(active_cal)
    assert "false-alarm budget 0.001 per trip: active test" in html
    for d in ("rich-to-lean", "lean-to-rich"):  # its sequential tests, two statistics each
        assert html.count(f"<td class='l'>active</td><td>{d}</td>") == 2


@pytest.mark.parametrize("log, channel_map", [
    ("bmw_n55_mhd_2020-02-25_drive_13hz.csv", "bmw_mhd.toml"),
    ("audi_rs3_med17_ds1_2023-05-19_90hz.csv", "audi_med17_ds1.toml"),
])
def test_real_drives_without_a_test_give_no_active_answer(shared_dir, log, channel_map):
    """The shared production-ECU drives log a λ target that steps now and then (component
    protection, tip-ins) but run no active test: every such step is refused with its reason
    (engine speed moving, reading not settled, a lag the samples do not resolve)."""
    from pathlib import Path

    from o2diag.io import load_measurement

    examples = Path(__file__).resolve().parents[1] / "examples"
    rec = load_measurement(shared_dir / "data" / "logs" / log,
                           channel_map=examples / channel_map)
    answers = find_active_answers(rec)
    assert answers and not any(a.evaluable for a in answers)
    assert all(a.reason for a in answers)


def test_a_trip_without_the_test_on_a_car_it_decides_says_so(active_fleet, active_cal):
    """A DFCO-off car whose monitor decides by its active test: a trip on which the test did
    not run (and the model gives no estimate) is not evaluated, and the reason says the test
    did not run (not that the car has no cut-offs, which its calibration already knows)."""
    from o2diag.jobs.fleet import analyse_spec, simulated_specs
    from o2diag.monitor import diagnose

    _, _, (model, meta) = active_fleet
    spec = simulated_specs(1, 77, n_aged=0, per_pattern=0, non_sensor=0, fuel_cut=False)[0]
    analysis, _ = analyse_spec(dict(spec, start="warm"), model, meta, MonitorConfig())
    assert not analysis.active
    assert diagnose(analysis, active_cal)["verdict"] == "ok"  # the model-based estimates
    analysis = dataclasses.replace(analysis, model_estimates=[], joint_estimates=[])
    d = diagnose(analysis, active_cal)
    assert d["verdict"] == "not_evaluated", d["reason"]
    assert d["reason"].startswith("no active test ran in this trip"), d["reason"]
    assert "diagnose with --rule" not in d["reason"]
