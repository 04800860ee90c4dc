"""The monitor: fuel cut-off answers, maturation and trip rates, calibration, isolation,
verdicts, IUMPR, intervals, model-file round trip."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import binomtest

from o2diag.exceptions import FileFormatError, ParameterError
from o2diag.jobs.reading import analyse_recording
from o2diag.monitor import (
    LEAN_TO_RICH,
    RICH_TO_LEAN,
    Calibration,
    MonitorConfig,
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


def _logged(rec: Recording, step: float, phase: float = 0.0, refresh: int = 1,
            quantum: float = 0.0, noise: float = 0.0, seed: int = 0,
            interpolated: bool = False) -> Recording:
    """``rec`` as a logger at ``step`` records it (sampled ``phase`` after the grid, λ held over
    ``refresh`` frames and rounded to ``quantum``); ``interpolated``: back on the 20 ms event
    raster."""
    from o2diag.io import resample_recording

    seg = rec.segments[0]
    t = np.arange(phase, seg.time[-1] - step, step)
    lam = np.interp(t, seg.time, seg.data["lambda_sensor"])
    lam = lam + noise * np.random.default_rng(seed).standard_normal(t.size)
    if refresh > 1:
        lam = lam[(np.arange(t.size) // refresh) * refresh]
    if quantum:
        lam = np.round(lam / quantum) * quantum
    cut = np.interp(t, seg.time, seg.data["fuel_cut"]) > 0.5
    data = {"lambda_sensor": lam, "fuel_cut": cut.astype(float),
            "engine_speed": np.full(t.size, 2000.0)}
    logged = Recording([Segment(t, data)], dict.fromkeys(data, "-"), {}, step)
    return resample_recording(logged, 0.02) if interpolated else logged


@pytest.mark.parametrize("step", [0.05, 0.08])
def test_least_squares_answers_see_a_delay_at_coarse_rasters(step):
    # a reading delayed by ΔT reads T_d + ΔT on average over the sampling phase, within
    # about half a logging step for each answer (the entry's visible part, λ 1 → 2, lasts
    # 0.7 τ: less than one sample)
    shift = []
    for phase in np.linspace(0.0, step, 5, endpoint=False):
        base = find_transitions(_logged(_cut_recording(0.15, 0.075, 0.25, 0.075, raster=0.001),
                                        step, phase))
        late = find_transitions(_logged(_cut_recording(0.45, 0.075, 0.55, 0.075, raster=0.001),
                                        step, phase))
        shift += [b.dead_time - a.dead_time for a, b in zip(base, late, strict=True)]
        assert base[1].time_constant == pytest.approx(0.075, abs=0.02)
    assert np.mean(shift) == pytest.approx(0.3, abs=0.01)
    assert np.max(np.abs(np.array(shift) - 0.3)) < 0.6 * step


def test_least_squares_answers_separate_a_slow_exit_through_hold_and_quantization():
    # 12.5 Hz, refreshed every second frame, 0.115 AFR steps: the exit's τ still tells k = 3
    taus = {}
    for k in (1.0, 3.0):
        taus[k] = [find_transitions(_logged(_cut_recording(0.15, 0.075 * k, 0.25, 0.075 * k,
                                                           raster=0.001),
                                            0.08, phase, refresh=2, quantum=0.115 / 14.7)
                                    )[1].time_constant
                   for phase in np.linspace(0.0, 0.08, 4, endpoint=False)]
    assert max(taus[1.0]) < 0.16 < min(taus[3.0])
    assert np.median(taus[3.0]) == pytest.approx(0.225, rel=0.2)


def test_answer_uncertainty_matches_the_scatter_over_noise():
    from o2diag.monitor.transitions import fit_answer

    rng = np.random.default_rng(4)
    t = np.arange(-1.0, 2.0, 0.02)
    truth = np.where(t < 0.25, 0.0, 1.05 * (1.0 - np.exp(-(t - 0.25) / 0.1)))
    fits = np.array([fit_answer(t, np.maximum(truth, 0.5) + 0.01 * rng.standard_normal(t.size),
                                False, (0.2, 0.08, 1.0), 0.5) for _ in range(60)])
    assert np.mean(fits[:, 0]) == pytest.approx(0.25, abs=0.005)
    assert np.mean(fits[:, 1]) == pytest.approx(0.1, abs=0.005)
    # the reported standard errors within 40 % of the observed scatter
    assert np.median(fits[:, 3]) == pytest.approx(np.std(fits[:, 0]), rel=0.4)
    assert np.median(fits[:, 4]) == pytest.approx(np.std(fits[:, 1]), rel=0.4)


def test_a_late_answer_is_timed_not_refused():
    # the reading stays at its lean clamp 2.5 s after the fuel returns: longer than the
    # settling time, so its level is looked for later; a late sensor is a delay to measure
    _, exit_ = find_transitions(_cut_recording(0.15, 0.08, 2.5, 0.11, cut=(10.0, 16.0)))
    assert exit_.evaluable and exit_.dead_time == pytest.approx(2.5, abs=0.01)


def test_an_answer_before_a_late_flag_is_found():
    # the logger shows the cut-off flag 0.25 s after the injection stopped: the reading has
    # reached its clamp by then; the answer is fitted from before the edge (negative T_d)
    rec = _cut_recording(0.1, 0.08, 0.1, 0.11)
    seg = rec.segments[0]
    late = np.roll(seg.data["fuel_cut"], 25)
    rec = Recording([Segment(seg.time, {**seg.data, "fuel_cut": late})], rec.units, {},
                    rec.raster)
    entry, exit_ = find_transitions(rec)
    assert entry.dead_time == pytest.approx(-0.15, abs=0.01)
    assert entry.time_constant == pytest.approx(0.08, abs=0.005)
    assert exit_.dead_time == pytest.approx(-0.15, abs=0.01)
    assert exit_.time_constant == pytest.approx(0.11, abs=0.005)


def test_logger_kernel_holds_and_interpolates():
    from o2diag.monitor.transitions import logger_kernel

    for step, refresh in ((0.02, 1), (0.08, 1), (0.08, 2), (0.04, 3)):
        lags, w = logger_kernel(0.02, step, refresh)
        assert w.sum() == pytest.approx(1.0)
        # interpolation does not lag; the hold lags by half its length
        assert lags @ w == pytest.approx(0.5 * (refresh - 1) * step, abs=1e-9)
    lags, _ = logger_kernel(0.02, 0.08, 1)
    assert lags.min() == pytest.approx(-0.08 + 0.005) and lags.max() == pytest.approx(0.075)


def test_answer_timing_is_a_profile_setting():
    with pytest.raises(ParameterError, match="answer timing"):
        MonitorConfig(answer_timing="eyeball")
    cfg = MonitorConfig(answer_timing="crossings", min_span=0.1, settle=1.5)
    assert MonitorConfig.from_dict(cfg.to_dict()) == cfg
    rec = _cut_recording(0.15, 0.08, 0.22, 0.11)
    entry, _ = find_transitions(rec, timing="crossings")
    assert np.isnan(entry.dead_time_std)
    entry, _ = find_transitions(rec)
    assert entry.dead_time_std < 1e-3


def test_varied_car_is_logged_like_a_production_ecu():
    from o2diag.jobs.fleet import simulate_spec, simulated_specs, varied_car

    car = varied_car(1, raster=0.08)
    car["logger"].update(refresh=2, quantum=0.01, flag_latency=0.16, flag_jitter=0.0)
    car["car"]["lean_limit"] = 1.38
    spec = simulated_specs(1, 3, n_aged=0, per_pattern=0, non_sensor=0, car=car)[0]
    spec["cycle"] = "nedc"
    rec, _ = simulate_spec(spec)
    lam = rec["lambda_sensor"]
    assert rec.raster == pytest.approx(0.08)
    assert np.all(lam[1::2][: lam[0::2].size - 1] == lam[0::2][: lam[1::2].size][:-1]
                  if lam.size % 2 else lam[1::2] == lam[0::2])
    assert np.allclose(lam / 0.01, np.round(lam / 0.01)) and lam.max() <= 1.38 + 0.01
    plain = dict(spec, logger={"raster": 0.08})
    exact, _ = simulate_spec(plain)
    first = np.flatnonzero(np.diff(rec["fuel_cut"]) > 0)[0]
    assert first - np.flatnonzero(np.diff(exact["fuel_cut"]) > 0)[0] == 2  # 0.16 s late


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
        # f is the ratio to the healthy answer's τ_ref (> τ_nom here: mixing, low overrun
        # flow), so a must-detect sensor reads 1 + 2·τ_nom/τ_ref: the grey zone's middle moves
        detect = th["must_detect_tau_factor"][d]
        assert 1.8 < detect < 2.9
        assert np.sqrt(1.5 * detect) - 1e-9 <= th["values"][d]["tau_factor"] < detect
    assert 0 < th["window_failure_probability"] < 0.5
    assert th["trip_false_alarm_must_pass"] <= 1e-3
    assert m_of_n.held_out["transitions"]["false_alarm_trips"]["count"] == 0
    assert m_of_n.reference.n_events[RICH_TO_LEAN] >= 40
    # the sequential default: per direction and statistic the fault boundary lies between
    # the must-pass and the must-detect levels, its z from the false-alarm target; in f both
    # levels carry the same scale τ_nom/τ_ref, (k − 1)·s: 0.5·s and 2·s above the centre
    seq = calibrated.thresholds["transitions"]
    for d in (RICH_TO_LEAN, LEAN_TO_RICH):
        detect_f = seq["must_detect_tau_factor"][d]
        for key, (passing, detect) in (("extra_delay_s", (0.05, 0.3)),
                                       ("tau_factor",
                                        (1.0 + 0.25 * (detect_f - 1.0), detect_f))):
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
    # the windows as judged, with the decision's own flags: what the report draws
    stored = d["windows"]
    assert len(stored) == d["windows_evaluated"]
    assert sum(w["failed"] for w in stored) == d["windows_failed"]
    assert [w["time"] for w in stored] == sorted(w["time"] for w in stored)
    for w in d["deciding_windows"]:
        if w["window"] is not None:
            assert any(s["time"] == w["time"] and s["failed"] == w["failed"] for s in stored)
    if expected is not None and not expected.startswith("symmetric"):
        acting = expected.rsplit("_", 1)[0]
        assert sum(w["failed"] for w in stored if w["direction"] == acting) > \
            sum(w["failed"] for w in stored if w["direction"] != acting)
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
        # the reason's times are the trip's, from its start: a piece that starts 10 s later
        # in its log reads 10 s less
        late = diagnose(replace(analysis, trip_start=10.0), calibrated)
        assert f"{d['detected_at_s']:.1f} s into the trip" in d["reason"]
        assert f"{d['detected_at_s'] - 10.0:.1f} s into the trip" in late["reason"]
        assert late["detected_after_s"] == pytest.approx(d["detected_after_s"] - 10.0)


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
        elif f.name in ("transitions", "active", "model_estimates", "joint_estimates"):
            assert [repr(t) for t in a] == [repr(t) for t in b]  # NaN: compare as written
            # the delay gives stretches to estimate
            assert f.name in ("transitions", "active") or a
        elif f.name == "timings":  # wall times of the analysis that made it, not the trip's
            assert set(a) == {"answers", "residuals", "estimation"} and b == {}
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


def test_a_few_seconds_of_a_straying_model_do_not_make_a_reading_implausible():
    """The follow check is decided stretch by stretch: a model whose free run strays far for
    a few seconds (its fast part then outweighs the whole trip's) leaves a reading that
    follows it everywhere else plausible; a reading that follows nowhere stays implausible."""
    from o2diag.monitor.analysis import _best_correlation, _does_not_follow
    from o2diag.monitor.residuals import ResidualTrace

    rng = np.random.default_rng(4)
    t = np.arange(0.0, 1200.0, 0.1)
    gas = 1.0 + 0.03 * np.sin(2 * np.pi * t / 1.7) + 0.01 * rng.standard_normal(t.size)
    hat = gas.copy()
    stray = (t > 600) & (t < 660)
    hat[stray] += 2.0 * np.sin(2 * np.pi * t[stray] / 3.0)  # the model's own excursion
    reading = np.roll(gas, 3) + 0.005 * rng.standard_normal(t.size)  # 0.3 s late: follows
    ones = np.ones(t.size, dtype=bool)

    def trace(measured):
        return ResidualTrace(t, np.zeros(t.size, np.int64), measured, hat, measured - hat, ones)

    meta = {"closed_loop_fit_percent_test": 80.0}
    config = MonitorConfig()
    # over the whole trip at once, unclipped, the excursion would decide: the plain
    # correlation falls below the limit at every lag the check tries
    x, y = reading - reading.mean(), hat - hat.mean()
    plain = max(float(np.corrcoef(x[lag:], y[:y.size - lag])[0, 1]) for lag in range(21))
    assert plain < config.follow_correlation
    # clipped at three robust standard deviations, the rest of the trip decides
    whole = _best_correlation(x, y, ones, 20)
    assert whole is not None and whole > 0.5
    assert _does_not_follow(trace(reading), 0.1, meta, config, "lambda_sensor") is None
    wander = 1.0 + 0.02 * np.sin(t / 3) + 0.004 * rng.standard_normal(t.size)
    why = _does_not_follow(trace(wander), 0.1, meta, config, "lambda_sensor")
    assert why and "does not follow the model" in why and "of 10 stretches" in why


def test_a_model_straying_on_every_stretch_leaves_a_slow_reading_plausible():
    """Short, large swings of the free run on every stretch (a model trained on one car, run
    on a trip it strays on) would outweigh a slow sensor's smaller fast moves in a plain
    correlation: the clipped one still sees the reading follow, and still sees noise not."""
    from scipy.signal import lfilter

    from o2diag.monitor.analysis import _does_not_follow
    from o2diag.monitor.residuals import ResidualTrace

    rng = np.random.default_rng(8)
    t = np.arange(0.0, 1200.0, 0.1)
    gas = 1.0 + 0.03 * np.sin(2 * np.pi * t / 1.7) + 0.01 * rng.standard_normal(t.size)
    hat = gas.copy()
    swings = rng.random(t.size) < 0.03  # 3 % of the samples, on every stretch
    hat[swings] += rng.choice([-1.0, 1.0], swings.sum()) * 1.5
    a = np.exp(-0.1 / 0.26)  # a k = 4.5 sensor on τ_nom 75 ms: τ 0.34 s, 0.26 s extra
    slow = lfilter([1 - a], [1, -a], gas - 1.0, zi=[0.0])[0] + 1.0
    reading = np.roll(slow, 2) + 0.003 * rng.standard_normal(t.size)
    ones = np.ones(t.size, dtype=bool)
    meta = {"closed_loop_fit_percent_test": 80.0}
    config = MonitorConfig()

    def trace(measured):
        return ResidualTrace(t, np.zeros(t.size, np.int64), measured, hat, measured - hat, ones)

    assert _does_not_follow(trace(reading), 0.1, meta, config, "lambda_sensor") is None
    noise = 1.0 + 0.004 * rng.standard_normal(t.size)
    why = _does_not_follow(trace(noise), 0.1, meta, config, "lambda_sensor")
    assert why and "does not follow the model" in why


def test_a_reading_that_does_not_follow_the_model_is_implausible(small_model):
    from o2diag.sim import EcuParams, Fault, simulate

    model, meta = small_model
    meta = {**meta, "closed_loop_fit_percent_test": 80.0}  # λ̂ trusted
    no_cut = EcuParams().without_fuel_cut()  # no cut-off answers to fall back on
    rec = simulate("nedc", raster=0.02, random_state=41, ecu=no_cut)
    assert analyse_recording("healthy", rec, model, meta, MonitorConfig()).implausible is None
    # a late or slow sensor still follows: a fault, never implausible
    slow = simulate("nedc", raster=0.02, random_state=41, ecu=no_cut,
                    fault=Fault("symmetric_slow", 5.0))
    assert analyse_recording("slow", slow, model, meta, MonitorConfig()).implausible is None
    rng = np.random.default_rng(1)
    flat = _with(rec, lambda_sensor=lambda s: 1.0 + 0.02 * np.sin(s.time / 3)
                 + 0.004 * rng.standard_normal(s.n_samples))
    a = analyse_recording("flat", flat, model, meta, MonitorConfig())
    assert a.implausible and "does not follow the model" in a.implausible
    # with a model that does not reach model_min_fit the check stays silent
    weak = {**meta, "closed_loop_fit_percent_test": 20.0}
    assert analyse_recording("flat", flat, model, weak, MonitorConfig()).implausible is None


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


def test_model_estimates_that_false_alarm_held_out_do_not_supplement_cut_offs(small_model):
    healthy = [_trip(small_model, s)[1] for s in (11, 12, 13, 14)]
    cal = calibrate(healthy, MonitorConfig())
    combined = cal.rules["combined"]
    assert cal.held_out["model"]["false_alarm_trips"]["count"] == 0
    assert combined.uses_model and combined.model_left_out is None
    # one healthy trip whose model-based stretches read a late sensor: held out, the model
    # rule false-alarms on it, far more often than the 1e-3 target allows
    odd = replace(healthy[0], model_estimates=[replace(e, extra_delay=0.6)
                                                for e in healthy[0].model_estimates])
    cal = calibrate([odd, *healthy[1:]], MonitorConfig())
    assert cal.held_out["model"]["false_alarm_trips"]["count"] >= 1
    combined = cal.rules["combined"]
    assert not combined.uses_model and "held-out" in combined.model_left_out
    assert any("cut-off answers alone" in n for n in cal.thresholds["combined"]["notes"])
    # the cut-off answers decide alone; the model file keeps the choice
    trip = _trip(small_model, 31)[1]
    first = cal.rules["transitions"].decide(trip).directions
    assert {d: v.source for d, v in cal.decide(trip).directions.items()} == \
        {d: v.source for d, v in first.items()}
    back = Calibration.from_dict(cal.to_dict())
    assert not back.rules["combined"].uses_model
    assert diagnose(trip, back) == diagnose(trip, cal)


@pytest.fixture(scope="module")
def healthy_reading():
    """A healthy NEDC reading at 0.1 s, off the clamp: what the model of the healthy sensor
    would give (λ̂) in these tests of the estimator alone."""
    from o2diag.io import resample_recording
    from o2diag.sim import simulate

    rec = resample_recording(simulate("nedc", raster=0.01, random_state=5), 0.1)
    return np.minimum(rec["lambda_sensor"], 1.6)


@pytest.mark.parametrize("jointly", [False, True])
@pytest.mark.parametrize(("pattern", "severity"), [
    ("lean_to_rich_delay", 0.3), ("rich_to_lean_delay", 0.4), ("symmetric_delay", 0.2),
    ("symmetric_slow", 3.0), ("rich_to_lean_slow", 4.0), ("lean_to_rich_slow", 2.5)])
def test_fault_parameters_recovered_through_the_model(healthy_reading, pattern, severity,
                                                      jointly):
    from o2diag.faults.box import faulted_phi
    from o2diag.monitor.estimation import (
        estimate_fault_parameters,
        estimate_fault_parameters_jointly,
    )

    hat = healthy_reading
    t = 0.1 * np.arange(hat.size)
    noise = 0.003 * np.random.default_rng(1).standard_normal(hat.size)
    measured = 1 / faulted_phi(1 / hat, t, 0.1, pattern, severity) + noise
    estimate = estimate_fault_parameters_jointly if jointly else estimate_fault_parameters
    est = estimate(measured, hat, 0.1)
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


@pytest.mark.parametrize(("form", "severities"), [("delay", (0.4, 0.1)), ("delay", (0.0, 0.3)),
                                                   ("slow", (1.5, 3.0)), ("slow", (4.0, 1.0))])
def test_joint_fit_recovers_a_fault_of_each_direction(healthy_reading, form, severities):
    from o2diag.faults.box import faulted_phi
    from o2diag.monitor.estimation import estimate_fault_parameters_jointly

    hat = healthy_reading
    t = 0.1 * np.arange(hat.size)
    phi = 1 / hat
    for d, severity in zip(("rich_to_lean", "lean_to_rich"), severities, strict=True):
        phi = faulted_phi(phi, t, 0.1, f"{d}_{form}", severity)
    noise = 0.003 * np.random.default_rng(3).standard_normal(hat.size)
    est = estimate_fault_parameters_jointly(1 / phi + noise, hat, 0.1)
    key = "extra_delay_s" if form == "delay" else "tau_factor"
    for (d, e), severity in zip(est.items(), severities, strict=True):
        if form == "delay":
            assert e[key] == pytest.approx(severity, abs=0.021), d
        elif severity == 1.0:  # the healthy direction, as a single direction's fit reads it
            assert e[key] <= 1.3, d
        else:
            assert e[key] == pytest.approx(severity, rel=0.1), d
        assert e["loss_delay" if form == "delay" else "loss_slow"] <= e["loss_healthy"]


def test_joint_fit_names_the_late_direction_in_closed_loop(small_model):
    """In closed loop a one-direction delay raises the other direction's own fit too (the
    model's inputs carry the controller's answer to the late reading); fitted together, the
    other direction reads healthy."""
    from o2diag.sim import Fault, simulate
    from o2diag.sim.params import EcuParams

    model, meta = small_model
    for late, other in (("lean_to_rich", "rich_to_lean"), ("rich_to_lean", "lean_to_rich")):
        rec = simulate("wltc", fault=Fault(f"{late}_delay", 0.3),
                       ecu=EcuParams().without_fuel_cut(), raster=0.02, random_state=3)
        trip = analyse_recording("late", rec, model, meta, MonitorConfig())

        def median(estimates, d):
            return float(np.median([e.extra_delay for e in estimates if e.direction == d]))

        alone, joint = trip.model_estimates, trip.joint_estimates
        assert len(joint) == len(alone) >= 20
        assert median(joint, late) >= 0.2 and median(alone, late) >= 0.2
        assert median(joint, other) <= 0.04
        assert median(alone, other) >= median(joint, other) + 0.08


def _straying_model(gas):
    """λ̂ of a model whose free run strays rich twice for 15 s and comes back within 1 s (an
    overrun it did not learn) while the gas, and a healthy sensor, stay at the set point."""
    hat = gas.copy()
    for start in (200, 800):  # samples at 0.1 s
        hat[start: start + 140] -= 0.18 * np.linspace(0, 1, 140) ** 1.5
        hat[start + 140: start + 150] -= 0.18 * np.linspace(1, 0, 10)
    return hat


@pytest.mark.parametrize("jointly", [False, True])
def test_samples_no_fault_of_the_model_output_explains_take_no_part(jointly):
    """Where the model strays from the gas, no delay or lag of λ̂ makes the reading; fitted
    anyway, the rich-to-lean lag takes the grid's largest value on a healthy sensor and on a
    slow one alike. Left out (the reading more than 0.05 outside λ̂'s recent range), the
    healthy sensor reads healthy and the slow one its own k."""
    from o2diag.faults.box import faulted_phi
    from o2diag.io import resample_recording
    from o2diag.monitor.estimation import (
        estimate_fault_parameters,
        estimate_fault_parameters_jointly,
    )
    from o2diag.sim import simulate
    from o2diag.sim.params import EcuParams

    rec = resample_recording(simulate("nedc", ecu=EcuParams().without_fuel_cut(), raster=0.01,
                                      random_state=5), 0.1)
    gas = np.minimum(rec["lambda_sensor"], 1.6)[4000:5200]  # a 120 s stretch
    hat = _straying_model(gas)
    t = 0.1 * np.arange(gas.size)
    noise = 0.003 * np.random.default_rng(4).standard_normal(gas.size)
    estimate = estimate_fault_parameters_jointly if jointly else estimate_fault_parameters
    healthy = gas + noise
    slow = 1 / faulted_phi(1 / gas, t, 0.1, "rich_to_lean_slow", 3.0) + noise
    for reading in (healthy, slow):
        fooled = estimate(reading, hat, 0.1, detrend=5.0)["rich_to_lean"]
        assert fooled["tau_factor"] >= 7.0
    kept = estimate(healthy, hat, 0.1, detrend=5.0, mismatch_limit=0.05)
    for e in kept.values():
        assert e["tau_factor"] <= 1.5 and e["extra_delay_s"] <= 0.02
    assert kept["rich_to_lean"]["n"] >= 0.8 * fooled["n"]
    # what was left out is counted: both strays' 15 s, not the whole stretch
    assert fooled["unexplained"] == 0 and 100 <= kept["rich_to_lean"]["unexplained"] <= 400
    found = estimate(slow, hat, 0.1, detrend=5.0, mismatch_limit=0.05)["rich_to_lean"]
    assert found["tau_factor"] == pytest.approx(3.0, rel=0.15)
    # a limit that nothing exceeds keeps every sample
    same = estimate(healthy, hat, 0.1, detrend=5.0, mismatch_limit=np.inf)
    every = estimate(healthy, hat, 0.1, detrend=5.0)
    for d, e in same.items():
        assert [e[k] for k in ("extra_delay_s", "tau_factor", "n", "loss_slow")] == \
            [every[d][k] for k in ("extra_delay_s", "tau_factor", "n", "loss_slow")]


def test_the_sequential_test_is_not_decided_by_one_window_of_two():
    from o2diag.monitor.decision import SequentialTest

    test = SequentialTest(1.5, 3.0, 0.5, 0.0, 3.0, 1.64)
    assert test.run([1.4, 8.0], first=2) == ("pending", None)  # the mean would fail it
    assert test.run([8.0, 1.4, 1.5], first=2) == ("pass", 2)  # its median
    assert test.run([3.9, 4.1], first=2) == ("fault", 1)
    assert test.run([0.0, 2.9], first=2) == ("pending", None)  # the mean would pass it
    assert test.run([0.0, 0.2], first=2) == ("pass", 1)


@pytest.mark.parametrize("jointly", [False, True])
def test_a_healthy_reading_estimates_healthy(healthy_reading, jointly):
    from o2diag.monitor.estimation import (
        estimate_fault_parameters,
        estimate_fault_parameters_jointly,
    )

    estimate = estimate_fault_parameters_jointly if jointly else estimate_fault_parameters
    noisy = healthy_reading + 0.003 * np.random.default_rng(2).standard_normal(
        healthy_reading.size)
    for e in estimate(noisy, healthy_reading, 0.1).values():
        assert e["extra_delay_s"] <= 0.02 and e["tau_factor"] <= 1.3
    short = estimate(noisy[:20], healthy_reading[:20], 0.1)
    assert all(np.isnan(e["extra_delay_s"]) for e in short.values())


def test_carry_over_decides_a_direction_over_trips_too_short_alone(small_model, calibrated):
    """Trips of one cut-off each leave both directions undecided; carried over, the answers
    of consecutive trips decide: a delayed sensor fails, a healthy one passes, and a carry
    ends with the decision."""
    from o2diag.faults import Fault
    from o2diag.monitor import diagnose_trips

    def pieces(analysis):
        entries = [t for t in analysis.transitions
                   if t.evaluable and t.direction == RICH_TO_LEAN]
        exits = [t for t in analysis.transitions
                 if t.evaluable and t.direction == LEAN_TO_RICH]
        return [replace(analysis, name=f"{analysis.name}/{i}", transitions=[a, b],
                        model_estimates=[], joint_estimates=[])
                for i, (a, b) in enumerate(zip(entries, exits, strict=False))]

    _, late = _trip(small_model, 81, fault=Fault("symmetric_delay", 0.4))
    _, fine = _trip(small_model, 82)
    for analysis, verdict in ((late, "fault"), (fine, "ok")):
        trips = pieces(analysis)
        assert len(trips) >= 3
        alone = diagnose_trips(trips, calibrated, carry_over=False)
        assert {d["verdict"] for d in alone} == {"not_evaluated"}
        carried = diagnose_trips(trips, calibrated, carry_over=True)
        assert carried[0]["verdict"] == "not_evaluated" and "carried_over" not in carried[0]
        decided = [i for i, d in enumerate(carried) if d["verdict"] != "not_evaluated"]
        assert decided and carried[decided[0]]["verdict"] == verdict
        assert carried[decided[0]]["carried_over"] == {RICH_TO_LEAN: decided[0],
                                                       LEAN_TO_RICH: decided[0]}
        if verdict == "fault":  # named by the direction(s) failed by then
            assert carried[decided[0]]["pattern"].endswith("_delay")
        after = decided[0] + 1
        if after < len(trips):  # the decision ended the carry
            assert "carried_over" not in carried[after]


@pytest.mark.parametrize("form", ["delay", "slow"])
def test_the_batched_joint_search_is_the_search_value_by_value(healthy_reading, form):
    # the joint fit sweeps each direction's grid as one batch of rows; a plain loop over the
    # grid, one faulted λ̂ and one sum per trial, must give the same profiles bit for bit
    from o2diag.faults.box import faulted_phi
    from o2diag.monitor.estimation import (
        _JOINT_ROUNDS,
        DELAY_GRID,
        FACTOR_GRID,
        _coordinate_search,
        _without_trend,
    )
    from o2diag.monitor.reference import DIRECTIONS

    rng = np.random.default_rng(9)
    hat = healthy_reading[3000:3600]
    time = 0.1 * np.arange(hat.size)
    phi_hat = 1.0 / hat
    truth = faulted_phi(phi_hat, time, 0.1, f"lean_to_rich_{form}",
                        0.3 if form == "delay" else 3.0, 0.075)
    measured = 1.0 / truth + 0.003 * rng.standard_normal(hat.size)
    measured[100:104] = np.nan
    mask = np.isfinite(measured) & (rng.random(hat.size) < 0.6)
    grid = DELAY_GRID if form == "delay" else FACTOR_GRID

    def loss(values):
        out = phi_hat
        for direction, v in zip(DIRECTIONS, values, strict=True):
            out = faulted_phi(out, time, 0.1, f"{direction}_{form}", float(v), 0.075)
        d = _without_trend(measured - 1.0 / out, 50)[mask]
        return float(np.nansum(d * d))

    symmetric = np.array([loss((v, v)) for v in grid])
    x = [float(grid[int(np.argmin(symmetric))])] * 2
    expected = [symmetric, symmetric]
    for _ in range(_JOINT_ROUNDS):
        before = list(x)
        for j in (1, 0):
            sse = np.array([loss([v, x[1]] if j == 0 else [x[0], v]) for v in grid])
            x[j], expected[j] = float(grid[int(np.argmin(sse))]), sse
        if x == before:
            break
    got = _coordinate_search(measured, phi_hat, time, 0.1, form, grid, mask, 0.075, 50)
    for j in (0, 1):
        np.testing.assert_array_equal(got[j], expected[j])
    assert x[0] < x[1] and x[1] > grid[0]  # the lean-to-rich fault is seen, in its direction


@pytest.mark.parametrize("name", ["thesis", "residual_events"])
def test_an_uncalibrated_residual_rule_is_not_evaluated_never_ok(small_model, calibrated, name):
    # a rule without thresholds has seen no evidence: its verdict is not_evaluated, with the
    # reason, however many windows the trip holds; the calibrated rule decides the same trip
    from o2diag.monitor.rules import ResidualRule

    _, trip = _trip(small_model, 31)
    rules = dict(calibrated.rules)
    rules[name] = ResidualRule(calibrated.config, name)
    bare = replace(calibrated, rules=rules)
    d = diagnose(trip, bare, name)
    windows = trip.steady if name == "thesis" else trip.events
    assert len(windows) >= calibrated.config.maturation_last
    assert d["verdict"] == "not_evaluated" and d["windows_failed"] == 0
    assert f"the {name} rule is not calibrated" in d["reason"]
    if calibrated.rule(name).calibrated:
        assert diagnose(trip, calibrated, name)["verdict"] in ("ok", "fault")


def test_a_trip_whose_lambda_is_all_missing_says_so(small_model, calibrated):
    from o2diag.sim import simulate

    model, meta = small_model
    rec = simulate("nedc", raster=0.02, random_state=41)
    empty = Recording([Segment(s.time, {**s.data, "lambda_sensor": np.full(s.n_samples,
                                                                          np.nan)})
                       for s in rec.segments], rec.units, rec.metadata, rec.raster)
    d = diagnose(analyse_recording("empty", empty, model, meta, MonitorConfig()), calibrated)
    assert d["verdict"] == "not_evaluated"
    assert d["reason"].startswith("the λ reading holds no number in this trip")


def test_held_out_folds_cannot_leak_and_say_what_they_could_not_test(small_model,
                                                                       monkeypatch):
    """Each fold refits without the injected copies of its held-out trips, and a fold that
    cannot calibrate a rule is not counted as a fold without false alarms."""
    from dataclasses import replace as dc_replace

    import o2diag.monitor.calibration as calmod

    healthy = [_trip(small_model, s)[1] for s in (11, 12, 13, 14)]
    copies = [dc_replace(a, name=f"{a.name} + lean_to_rich_delay:0.3",
                         injected="lean_to_rich_delay") for a in healthy]
    seen: list[set[str]] = []
    real = calmod.fit_rules

    def spy(train, config, faulty, model_fit=None):
        seen.append({a.name for a in faulty})
        return real(train, config, faulty, model_fit)

    monkeypatch.setattr(calmod, "fit_rules", spy)
    cal = calmod.calibrate(healthy, MonitorConfig(), copies, folds=2)
    assert len(seen) == 3  # the shipped rules, then one refit per fold
    assert seen[0] == {c.name for c in copies}
    for fold, names in enumerate(seen[1:]):
        held = {a.name for i, a in enumerate(healthy) if i % 2 == fold}
        assert names == {f"{h} + lean_to_rich_delay:0.3" for h in set(
            a.name for a in healthy) - held}
    ho = cal.held_out["transitions"]
    assert ho["folds_not_validated"] == 0 and ho["false_alarm_trips"]["n"] == 4
    # on one training trip per fold the model rule cannot calibrate (too few model-based
    # estimates): it is not validated, where it used to count "0 false alarms in 2"
    few = calmod.calibrate(healthy[:2], MonitorConfig())
    assert few.held_out["model"]["folds_not_validated"] == 2
    assert few.held_out["model"]["false_alarm_trips"]["n"] == 0
    assert few.held_out["transitions"]["false_alarm_trips"]["n"] == 2


def test_time_to_detection_counts_from_the_trip_start_on_a_logs_clock():
    """A log whose clock starts at 34,953 s: a fault found 343 s into the trip is found
    after 343 s, not after 35,296 s."""
    from o2diag.monitor.evaluate import TripLabel, evaluate_diagnoses

    def diagnosis(start: float, found: float) -> dict:
        return {"verdict": "fault", "pattern": "lean_to_rich_delay", "confidence": None,
                "detected_at_s": found, "trip_start_s": start,
                "iumpr": {"numerator": True, "denominator": True}}

    diags = [diagnosis(34953.0, 35296.0), diagnosis(0.0, 100.0), diagnosis(10.0, 80.0)]
    labels = [TripLabel("lean_to_rich_delay", 0.3, False, 0.0),
              TripLabel("lean_to_rich_delay", 0.3, False, 0.0),
              TripLabel("lean_to_rich_delay", 0.3, False, 50.0)]  # onset after the start
    ttd = evaluate_diagnoses(diags, labels, MonitorConfig())["time_to_detection_s"]
    assert ttd == {"n": 3, "median": 100.0, "max": 343.0}


def test_a_fit_that_did_not_converge_is_no_answer(monkeypatch):
    """least_squares out of evaluations (status 0) gives no answer, not its last iterate."""
    import scipy.optimize

    from o2diag.monitor.transitions import fit_answer

    t = np.arange(-0.5, 3.0, 0.08) + 0.037
    phi = np.maximum(np.where(t < 0.2, 1.0, np.exp(-(t - 0.2) / 0.1)), 0.1)
    assert np.isfinite(fit_answer(t, phi, True, (0.25, 0.05, 1.0), 0.1)[0])
    real = scipy.optimize.least_squares

    def exhausted(*args, **kwargs):
        res = real(*args, **kwargs)
        res.status = 0
        return res

    monkeypatch.setattr(scipy.optimize, "least_squares", exhausted)
    assert np.all(np.isnan(fit_answer(t, phi, True, (0.25, 0.05, 1.0), 0.1)))


def test_the_reports_grey_zone_is_the_profiles():
    from types import SimpleNamespace

    from o2diag.report.html import _grey_zone

    cal = SimpleNamespace(config=MonitorConfig(must_pass_delay=0.04, must_detect_factor=2.5))
    assert _grey_zone(cal) == "must-pass (ΔT 0.04 s, k 1.5) and must-detect (ΔT 0.3 s, k 2.5)"
    assert "ΔT 0.05 s" in _grey_zone(None)  # no calibration: the defaults
