"""The monitor: fuel cut-off answers, maturation and trip rates, calibration, isolation,
verdicts, IUMPR, intervals, model-file round trip."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import binomtest

from o2diag.exceptions import FileFormatError, ParameterError
from o2diag.monitor import (
    LEAN_TO_RICH,
    RICH_TO_LEAN,
    Calibration,
    MonitorConfig,
    analyse_recording,
    calibrate,
    clopper_pearson,
    diagnose,
    find_transitions,
    iumpr_denominator,
    mature,
    trip_false_alarm,
    trouble_codes,
)
from o2diag.recording import Recording, Segment


# --- fuel cut-off answers against a closed form ------------------------------------------------
def _cut_recording(td_in: float, tau_in: float, td_out: float, tau_out: float,
                   cut: tuple[float, float] = (10.0, 16.0), lam_after: float = 0.95,
                   clamp: float = 2.0, raster: float = 0.01) -> Recording:
    """A reading that answers a fuel cut-off as a first-order lag with dead time on φ."""
    t = np.arange(0.0, 25.0, raster)
    t0, t1 = cut
    phi = np.ones_like(t)
    a = t >= t0 + td_in
    phi[a] = np.exp(-(t[a] - t0 - td_in) / tau_in)  # φ → 0 (air)
    b = t >= t1 + td_out
    phi_e = 1.0 / lam_after
    phi[b] = phi_e * (1.0 - np.exp(-(t[b] - t1 - td_out) / tau_out))
    phi[(t >= t1) & (t < t1 + td_out)] = 0.0 if td_out > 0 else phi[(t >= t1)][0]
    lam = np.minimum(1.0 / np.maximum(phi, 1e-6), clamp)
    data = {"lambda_sensor": lam, "fuel_cut": ((t >= t0) & (t < t1)).astype(float),
            "engine_speed": np.full(t.size, 2000.0)}
    return Recording([Segment(t, data)], dict.fromkeys(data, "-"), {}, raster)


def test_transitions_recover_dead_time_and_time_constant():
    rec = _cut_recording(0.15, 0.08, 0.22, 0.11)
    entry, exit_ = find_transitions(rec)
    assert entry.direction == RICH_TO_LEAN and exit_.direction == LEAN_TO_RICH
    assert entry.dead_time == pytest.approx(0.15, abs=2e-3)
    assert entry.time_constant == pytest.approx(0.08, abs=2e-3)
    assert exit_.dead_time == pytest.approx(0.22, abs=2e-3)
    assert exit_.time_constant == pytest.approx(0.11, abs=2e-3)
    assert entry.lambda_end == pytest.approx(2.0) and exit_.lambda_end == pytest.approx(0.95)


def test_transitions_refuse_short_cuts_and_a_silent_reading():
    short = _cut_recording(0.1, 0.08, 0.1, 0.08, cut=(10.0, 10.8))
    assert all("shorter" in t.reason for t in find_transitions(short))
    silent = _cut_recording(0.1, 0.08, 0.1, 0.08)
    for seg in silent.segments:
        seg.data["lambda_sensor"][:] = 1.0
    reasons = {t.reason for t in find_transitions(silent)}
    assert reasons == {"the reading does not rise far enough",
                       "the reading was not lean at the exit"}


# --- maturation, trip rates, codes, intervals ---------------------------------------------------
def test_trip_false_alarm_matches_monte_carlo():
    rng = np.random.default_rng(1)
    p, windows, m, n = 0.2, 40, 3, 4
    hits = [mature(rng.random(windows) < p, m, n).state == "fault" for _ in range(20000)]
    assert trip_false_alarm(p, windows, m, n) == pytest.approx(np.mean(hits), abs=0.012)
    assert trip_false_alarm(p, 2, m, n) == 0.0  # two windows can never hold three failures


def test_mature_and_trouble_codes():
    assert mature([True, True, False, True], 3, 4).decided_at == 3
    assert mature([True, True], 3, 4).state == "pending"
    codes = trouble_codes(["lean_to_rich_delay", None, "symmetric_delay", "symmetric_delay"])
    assert [c["status"] for c in codes] == ["pending", None, "pending", "confirmed"]
    assert codes[3]["codes"] == ["P015A", "P015B"]
    # a trip that did not mature neither breaks the sequence nor heals; three passes heal
    seq = ["symmetric_slow", None, "symmetric_slow", None, None, None, None]
    verdicts = ["fault", "not_evaluated", "fault", "ok", "ok", "not_evaluated", "ok"]
    states = [c["status"] for c in trouble_codes(seq, verdicts)]
    assert states == ["pending", "pending", "confirmed", "confirmed", "confirmed", "confirmed",
                      None]


@pytest.mark.parametrize(("k", "n"), [(0, 20), (3, 20), (20, 20), (7, 113)])
def test_clopper_pearson_against_scipy(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert clopper_pearson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_iumpr_denominator_conditions():
    t = np.arange(0.0, 700.0, 1.0)
    speed = np.where(t < 40, 0.0, 60.0)  # 40 s idle, then 660 s at 60 km/h
    rec = Recording.from_arrays(t, {"vehicle_speed": speed}, {"vehicle_speed": "km/h"})
    d = iumpr_denominator(rec)
    assert d["denominator"] and d["longest_idle_s"] == pytest.approx(40.0)
    short = Recording.from_arrays(t[:500], {"vehicle_speed": speed[:500]},
                                  {"vehicle_speed": "km/h"})
    assert not iumpr_denominator(short)["denominator"]


def test_config_checks_and_round_trip():
    cfg = MonitorConfig(window=30, false_alarm=1e-2)
    assert MonitorConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ParameterError, match="rule"):
        MonitorConfig(rule="fuzzy")
    with pytest.raises(ParameterError, match="unknown monitor setting"):
        MonitorConfig.from_dict({"windw": 3})


# --- end to end on simulated trips ----------------------------------------------------------
@pytest.fixture(scope="module")
def small_model():
    from o2diag.jobs import training_data
    from o2diag.narx import NARX
    from o2diag.sim import simulate

    rec = simulate("nedc", raster=0.1, random_state=0)
    inputs = ["air_mass", "fuel_mass", "lambda_controller"]
    us, ys, ranges = training_data([rec], inputs, "lambda_sensor", 3.0)
    model = NARX(3, 3, (4,), epochs=15, random_state=0).fit(us, ys)
    meta = {"raster": 0.1, "inputs": inputs, "output": "lambda_sensor",
            "training_ranges": ranges}
    return model, meta


def _trip(model_meta, seed, fault=None, sensor=None, engine=None, cycle="nedc"):
    from o2diag.sim import SensorParams, simulate
    from o2diag.sim.params import EngineParams

    model, meta = model_meta
    rec = simulate(cycle, fault=fault, sensor=sensor or SensorParams().sample(seed),
                   engine=engine or EngineParams().sample(seed), raster=0.02,
                   random_state=seed)
    return rec, analyse_recording(f"trip{seed}", rec, model, meta, MonitorConfig())


@pytest.fixture(scope="module")
def calibrated(small_model):
    healthy = [_trip(small_model, s)[1] for s in (11, 12, 13, 14)]
    return calibrate(healthy, MonitorConfig())


def test_calibration_holds_thresholds_above_the_must_pass_sensor(small_model, calibrated):
    healthy = [_trip(small_model, s)[1] for s in (11, 12, 13, 14)]
    m_of_n = calibrate(healthy, MonitorConfig(decision="m_of_n"))
    th = m_of_n.thresholds["transitions"]
    for d in (RICH_TO_LEAN, LEAN_TO_RICH):
        assert 0.175 <= th["values"][d]["extra_delay_s"] < 0.3
        assert 2.12 <= th["values"][d]["tau_factor"] < 3.0
    assert 0 < th["window_failure_probability"] < 0.5
    assert th["trip_false_alarm_must_pass"] <= 1e-3
    assert m_of_n.held_out["transitions"]["false_alarm_trips"]["count"] == 0
    assert m_of_n.reference.n_events[RICH_TO_LEAN] >= 40
    # the sequential default: per direction and statistic the fault boundary lies between
    # the must-pass and the must-detect levels, its z from the false-alarm target
    seq = calibrated.thresholds["transitions"]
    for d in (RICH_TO_LEAN, LEAN_TO_RICH):
        for key, (passing, detect) in (("extra_delay_s", (0.05, 0.3)),
                                       ("tau_factor", (1.5, 3.0))):
            test = seq["sequential"][d][key]
            assert test["mu1"] - test["mu0"] == pytest.approx(detect - passing)
            assert test["mu0"] < seq["values"][d][key] < test["mu1"]
            assert test["z_fail"] > 3.5
    assert calibrated.held_out["transitions"]["false_alarm_trips"]["count"] == 0


@pytest.mark.parametrize(("fault", "expected"), [
    (None, None),
    ("aged", None),
    (("symmetric_delay", 0.3), "symmetric_delay"),
    (("rich_to_lean_delay", 0.3), "rich_to_lean_delay"),
    (("lean_to_rich_slow", 3.0), "lean_to_rich_slow"),
    (("symmetric_slow", 3.0), "symmetric_slow"),
])
def test_verdicts_and_patterns(small_model, calibrated, fault, expected):
    from o2diag.sim import Fault, SensorParams

    sensor = None
    if fault == "aged":  # at the must-pass limit: k = 1.5, ΔT = 0.05 s
        sensor = replace(SensorParams().sample(21), aged_tau_factor=1.5, aged_extra_delay=0.05)
    f = Fault(*fault) if isinstance(fault, tuple) else None
    _, analysis = _trip(small_model, 21, fault=f, sensor=sensor)
    d = diagnose(analysis, calibrated)
    if expected is None:
        assert d["verdict"] == "ok", d["reason"]
        assert d["windows_failed"] <= 2
    else:
        assert d["verdict"] == "fault" and d["pattern"] == expected, d["reason"]
        assert d["confidence"] >= 0.9
        kind, sev = fault
        for direction in (RICH_TO_LEAN, LEAN_TO_RICH):
            est = d["directions"][direction]
            acts = (kind.startswith("symmetric") or kind.startswith(direction))
            if "delay" in kind:
                target = sev if acts else 0.0
                assert est["extra_delay_s"] == pytest.approx(target, abs=0.05), direction
            else:
                assert (est["tau_factor"] > 2.2) == acts, direction
        assert d["deciding_windows"] and d["detected_at_s"] is not None


def test_non_sensor_fault_and_stuck_reading(small_model, calibrated):
    from o2diag.sim.params import EngineParams

    engine = replace(EngineParams().sample(31), injector_bias=0.08, exhaust_leak=0.03)
    _, analysis = _trip(small_model, 31, engine=engine)
    assert diagnose(analysis, calibrated)["verdict"] == "ok"
    rec, _ = _trip(small_model, 32)
    stuck = Recording([Segment(s.time, {**s.data, "lambda_sensor": np.full(s.n_samples, 1.0)})
                       for s in rec.segments], rec.units, rec.metadata, rec.raster)
    model, meta = small_model
    d = diagnose(analyse_recording("stuck", stuck, model, meta, MonitorConfig()), calibrated)
    assert d["verdict"] == "implausible" and "stuck" in d["reason"]


def test_short_trip_is_not_evaluated_and_counts_no_numerator(small_model, calibrated):
    _, analysis = _trip(small_model, 41, cycle="highway")
    d = diagnose(analysis, calibrated)
    if d["verdict"] == "not_evaluated":
        assert not d["iumpr"]["numerator"] and "of 4" in d["reason"]
    else:  # a highway trip with enough cut-offs matures, and passes
        assert d["verdict"] == "ok"


def test_calibration_survives_the_model_file(small_model, calibrated, tmp_path):
    from o2diag.jobs import load_calibrated
    from o2diag.narx import save

    model, meta = small_model
    save(model, tmp_path / "m.o2m", {**meta, "monitor": calibrated.to_dict()})
    _, _, back = load_calibrated(tmp_path / "m.o2m")
    assert back.to_dict() == Calibration.from_dict(calibrated.to_dict()).to_dict()
    _, analysis = _trip(small_model, 51)
    assert diagnose(analysis, back) == diagnose(analysis, calibrated)


def test_calibration_needs_healthy_trips(small_model):
    with pytest.raises(ParameterError, match="at least 2 healthy"):
        calibrate([_trip(small_model, 61)[1]])


def test_gaps_reinitialize_the_model_and_windows_never_span_them(small_model, calibrated):
    """NaN inside a trip splits it: the residual restarts after the gap from measured values,
    and no window crosses it."""
    rec, _ = _trip(small_model, 71)
    model, meta = small_model
    seg = rec.segments[0]
    lam = seg.data["lambda_sensor"].copy()
    hole = (seg.time > 300) & (seg.time < 305)
    lam[hole] = np.nan
    from o2diag.io import resample_recording
    from o2diag.monitor.residuals import generate_residuals
    from o2diag.monitor.windows import steady_windows

    holed = Recording([Segment(seg.time, {**seg.data, "lambda_sensor": lam})], rec.units,
                      rec.metadata, rec.raster)
    coarse = resample_recording(holed, 0.1)
    trace = generate_residuals(model, coarse, meta["inputs"], "lambda_sensor")
    gap = (trace.time > 300) & (trace.time < 305)
    assert not np.any(np.isfinite(trace.residual[gap]))
    after = np.flatnonzero(trace.time >= 305)[:model.max_lag_ + 1]
    assert np.isnan(trace.residual[after[0]])  # re-initialized: its first samples are data
    for w in steady_windows(trace, coarse, 50, 60.0):
        assert not (w.start < 305 and w.stop > 300)
    d = diagnose(analyse_recording("holed", holed, model, meta, MonitorConfig()), calibrated)
    assert d["verdict"] == "ok", d["reason"]  # a healthy sensor, the hole notwithstanding


def test_a_reading_pinned_at_its_clamp_is_implausible(small_model, calibrated):
    rec, _ = _trip(small_model, 72)
    pinned = Recording([Segment(s.time, {**s.data, "lambda_sensor": np.full(s.n_samples, 2.0)})
                        for s in rec.segments], rec.units, rec.metadata, rec.raster)
    model, meta = small_model
    d = diagnose(analyse_recording("pinned", pinned, model, meta, MonitorConfig()), calibrated)
    assert d["verdict"] == "implausible" and "stuck at 2" in d["reason"]


def test_operation_outside_the_training_ranges_is_reported(small_model, calibrated):
    model, meta = small_model
    narrow = {**meta, "training_ranges": {**meta["training_ranges"],
                                          "air_mass": [100.0, 150.0]}}
    _, analysis = _trip((model, narrow), 73)
    d = diagnose(analysis, calibrated)
    assert d["outside_training_range"] > 0.3
    assert any("outside the training data" in n for n in d["notes"])


def test_trip_record_round_trip_is_exact_and_decides_the_same(small_model, calibrated,
                                                              tmp_path):
    import dataclasses
    import zipfile

    from o2diag.monitor.records import load_trip_record, save_trip_record
    from o2diag.sim import Fault

    _, analysis = _trip(small_model, 31, Fault("lean_to_rich_delay", 0.3))
    path = save_trip_record(analysis, tmp_path / "t.npz")
    with zipfile.ZipFile(path) as z:  # arrays and a JSON text only: nothing to unpickle
        assert sorted(z.namelist()) == sorted(f"{n}.npy" for n in (
            "time", "segment", "measured", "predicted", "residual", "in_range", "record"))
    back = load_trip_record(path)
    for f in dataclasses.fields(analysis):
        a, b = getattr(analysis, f.name), getattr(back, f.name)
        if f.name == "trace":
            for name in ("time", "segment", "measured", "predicted", "residual", "in_range"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        elif f.name in ("transitions", "model_estimates"):  # NaN: compare as written
            assert [repr(t) for t in a] == [repr(t) for t in b]
        else:
            assert a == b, f.name
    assert diagnose(back, calibrated) == diagnose(analysis, calibrated)
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(FileFormatError, match="not a trip record"):
        load_trip_record(bad)


def _with(rec, **channels):
    """The recording with some channels replaced by functions of each segment."""
    segs = [Segment(s.time, {**s.data, **{k: f(s) for k, f in channels.items()}})
            for s in rec.segments]
    return Recording(segs, rec.units, rec.metadata, rec.raster)


def test_readings_the_loop_cannot_make_are_implausible(small_model):
    model, meta = small_model
    rec, healthy = _trip(small_model, 41)
    assert healthy.implausible is None
    rng = np.random.default_rng(0)
    # the MX-5 case: a wideband stuck near AFR 8.5 while the controller sits at neutral
    stuck_rich = _with(rec, lambda_sensor=lambda s: 0.575 + 0.012 * np.sin(s.time / 7)
                       + 0.004 * rng.standard_normal(s.n_samples),
                       lambda_controller=lambda s: 1.0 + 0.002 * rng.standard_normal(
                           s.n_samples))
    a = analyse_recording("rich", stuck_rich, model, meta, MonitorConfig())
    assert a.implausible and "no correction" in a.implausible and "0.57" in a.implausible
    constant = _with(rec, lambda_sensor=lambda s: np.full(s.n_samples, 1.0))
    c = analyse_recording("constant", constant, model, meta, MonitorConfig())
    assert c.implausible and "stuck at 1" in c.implausible
    # as far from the set point, but the controller correcting hard: no verdict on the
    # sensor from this check (a mixture problem the controller fights)
    fought = _with(rec, lambda_sensor=lambda s: np.where(
        s.data["fuel_cut"] > 0.5, s.data["lambda_sensor"], s.data["lambda_sensor"] - 0.2),
        lambda_controller=lambda s: np.full(s.n_samples, 1.2))
    assert analyse_recording("fought", fought, model, meta, MonitorConfig()).implausible \
        is None


def test_trips_without_fuel_cut_off(small_model, calibrated):
    from o2diag.jobs import simulate_spec, simulated_specs

    specs = simulated_specs(4, random_state=3, n_aged=0, per_pattern=0, non_sensor=0,
                            fuel_cut=False)
    assert all(s["fuel_cut"] is False for s in specs)
    rec, _ = simulate_spec(specs[0], raster=0.02)
    assert rec["fuel_cut"].max() == 0  # DFCO off: the engine fuels through every overrun
    model, meta = small_model
    trip = analyse_recording("nocut", rec, model, meta, MonitorConfig())
    d = diagnose(trip, calibrated, "transitions")
    assert d["verdict"] == "not_evaluated" and "no fuel cut-off in the trip" in d["reason"]
    # the default (combined) decides such a trip by its model-based estimates
    d = diagnose(trip, calibrated)
    assert d["rule"] == "combined" and trip.model_estimates
    assert {v["source"] for v in d["directions"].values()} == {"model"}
    assert d["verdict"] == "ok", d["reason"]


@pytest.fixture(scope="module")
def healthy_reading():
    """A healthy NEDC reading at 0.1 s, off the clamp: what the model of the healthy sensor
    would give (λ̂) in these tests of the estimator alone."""
    from o2diag.io import resample_recording
    from o2diag.sim import simulate

    rec = resample_recording(simulate("nedc", raster=0.01, random_state=5), 0.1)
    return np.minimum(rec["lambda_sensor"], 1.6)


@pytest.mark.parametrize(("pattern", "severity"), [
    ("lean_to_rich_delay", 0.3), ("rich_to_lean_delay", 0.4), ("symmetric_delay", 0.2),
    ("symmetric_slow", 3.0), ("rich_to_lean_slow", 4.0), ("lean_to_rich_slow", 2.5)])
def test_fault_parameters_recovered_through_the_model(healthy_reading, pattern, severity):
    from o2diag.monitor.estimation import estimate_fault_parameters
    from o2diag.prep.inject import faulted_phi

    hat = healthy_reading
    t = 0.1 * np.arange(hat.size)
    noise = 0.003 * np.random.default_rng(1).standard_normal(hat.size)
    measured = 1 / faulted_phi(1 / hat, t, 0.1, pattern, severity) + noise
    est = estimate_fault_parameters(measured, hat, 0.1)
    hit = ("rich_to_lean", "lean_to_rich") if pattern.startswith("symmetric") else (
        pattern.rsplit("_", 1)[0],)
    for d, e in est.items():
        assert e["n"] > 100 and e["stretches"]
        if d in hit:
            if pattern.endswith("delay"):
                assert e["extra_delay_s"] == pytest.approx(severity, abs=0.021)
                assert e["loss_delay"] < e["loss_slow"] < e["loss_healthy"]
            else:
                assert e["tau_factor"] == pytest.approx(severity, rel=0.1)
                assert e["loss_slow"] < e["loss_delay"] < e["loss_healthy"]
        else:  # the other direction reads healthy
            assert e["extra_delay_s"] <= 0.02 and e["tau_factor"] <= 1.3


def test_a_healthy_reading_estimates_healthy(healthy_reading):
    from o2diag.monitor.estimation import estimate_fault_parameters

    noisy = healthy_reading + 0.003 * np.random.default_rng(2).standard_normal(
        healthy_reading.size)
    for e in estimate_fault_parameters(noisy, healthy_reading, 0.1).values():
        assert e["extra_delay_s"] <= 0.02 and e["tau_factor"] <= 1.3
    short = estimate_fault_parameters(noisy[:20], healthy_reading[:20], 0.1)
    assert all(np.isnan(e["extra_delay_s"]) for e in short.values())
