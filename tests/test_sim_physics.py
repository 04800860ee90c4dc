"""Physical plausibility of the simulator, measured from its logged signals."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import welch

from o2diag.sim import EcuParams, Environment, SensorParams, simulate
from o2diag.sim.cycles import _Builder
from o2diag.sim.steptest import fuel_step_programme, step_responses
from o2diag.sim.summary import summarize_trip


def _hold(speed: float, torque: float, seconds: float = 30.0):
    b = _Builder(speed, torque)
    b.hold(seconds)
    return b.build("hold", 4)


def test_wltc_distance_and_top_speed(wltc_warm):
    s = summarize_trip(wltc_warm)
    assert s.distance == pytest.approx(23.266, rel=0.005)
    assert s.max_vehicle_speed == pytest.approx(131.3, abs=0.05)
    assert wltc_warm.duration == pytest.approx(1800.0, abs=0.02)


def test_wltc_closed_loop_holds_lambda(wltc_warm):
    s = summarize_trip(wltc_warm)
    assert s.closed_loop_fraction > 0.7
    assert s.lambda_within_3pct >= 0.95
    # the true gas λ too, not only the sensor's view of it
    cl = wltc_warm["closed_loop_active"] > 0.5
    dev = np.abs(wltc_warm["lambda_at_sensor"] / wltc_warm["lambda_setpoint"] - 1)[cl]
    assert np.mean(dev <= 0.03) >= 0.95


def test_warm_idle_air_mass(wltc_warm):
    idle = summarize_trip(wltc_warm).idle_air_mass
    assert 100.0 <= idle <= 200.0


def test_full_boost_air_mass():
    rec = simulate(_hold(2500.0, 320.0, 12.0), random_state=2)
    late = rec.time > 6.0
    assert np.median(rec["air_mass"][late]) >= 600.0
    assert np.median(rec["manifold_pressure"][late]) > 1700.0  # boosted
    # at 1500 m the compressor limit and thinner air cut the charge
    high = simulate(_hold(1500.0, 320.0, 12.0), environment=Environment(altitude=2000.0))
    low = simulate(_hold(1500.0, 320.0, 12.0))
    assert np.median(high["air_mass"][late]) < np.median(low["air_mass"][late])


def _tip_in(ecu: EcuParams | None = None):
    b = _Builder(2000.0, 30.0)
    b.hold(8.0)
    b.to(0.2, torque=180.0)
    b.hold(6.0)
    return simulate(b.build("tip_in", 4), ecu=ecu, random_state=4)


def _time_to_half(t, x, t0):
    base, top = np.median(x[(t > t0 - 1) & (t < t0)]), np.median(x[(t > t0 + 4) & (t < t0 + 6)])
    after = np.flatnonzero((t >= t0) & (x > base + 0.5 * (top - base)))
    return t[after[0]] - t0


def test_maf_leads_cylinder_charge_on_tip_in():
    rec = _tip_in()
    t = rec.time
    maf_mg = rec["maf"] / 3.6 / (4 * rec["engine_speed"] / 120.0) * 1e3  # kg/h → mg/stroke
    lead_maf = _time_to_half(t, maf_mg, 8.0)
    lead_charge = _time_to_half(t, rec["air_mass_cylinder"], 8.0)
    assert lead_maf < lead_charge - 0.01
    assert np.max(maf_mg[(t > 8) & (t < 10)]) > np.max(rec["air_mass_cylinder"][(t > 8) & (t < 10)])


def test_lean_excursion_on_tip_in_from_film_compensation():
    def excursion(rec):  # largest 50 ms mean of λ − 1 after the tip-in
        t = rec.time
        lam = rec["lambda_engine_out"][(t > 8.0) & (t < 9.5)] - 1.0
        return np.max(np.convolve(lam, np.ones(5) / 5, mode="valid"))

    lean = excursion(_tip_in())
    assert lean > 0.04
    perfect = _tip_in(replace(EcuParams(), film_fraction_factor=1.0, film_time_factor=1.0,
                              map_prediction=1.0))
    assert excursion(perfect) < 0.5 * lean


def test_fuel_cut_reaches_lean_clamp(wltc_warm):
    s = summarize_trip(wltc_warm, lean_limit=SensorParams().lean_limit)
    assert s.fuel_cuts >= 20
    assert s.fuel_cuts_at_clamp > 0.8
    cut = wltc_warm["fuel_cut"] > 0.5
    assert np.all(wltc_warm["fuel_mass"][cut] == 0.0)
    assert np.max(wltc_warm["lambda_sensor"]) == SensorParams().lean_limit
    assert np.min(wltc_warm["lambda_sensor"]) >= SensorParams().rich_limit


def test_cut_off_ramp_fades_the_injection_over_cylinders():
    ramp = simulate("nedc", ecu=EcuParams(fuel_cut_ramp=0.3), random_state=1)
    cut = ramp["fuel_cut"] > 0.5
    start = np.flatnonzero(np.diff(cut.astype(int)) == 1)[0] + 1
    fuel = ramp["fuel_mass"][start - 5:start + 40]
    # the injection falls over 0.3 s (30 samples at 10 ms), not in one step
    assert fuel[5] > 0 and fuel[5 + 15] > 0 and np.all(fuel[5 + 31:] == 0)
    assert np.all(np.diff(fuel[6:5 + 30]) <= 1e-12)
    with pytest.raises(ValueError, match="lag_shape"):
        SensorParams(lag_shape=3)


@pytest.mark.parametrize("shape", [1, 2])
def test_other_lag_shapes_answer_the_cut_off_differently(shape):
    from o2diag.monitor.transitions import find_transitions

    def exits(sensor):
        rec = simulate("nedc", sensor=sensor, random_state=1)
        return np.median([t.dead_time for t in find_transitions(rec)
                          if t.evaluable and t.direction == "lean_to_rich"])

    # a lag on λ leaves the lean clamp late (λ falls from the air's value); two lags of τ/2
    # start slower than one of τ
    assert exits(SensorParams(lag_shape=shape)) > exits(SensorParams()) + 0.02


@pytest.mark.parametrize(("speed", "torque", "lo", "hi"),
                         [(780.0, 5.0, 0.25, 0.40), (1500.0, 60.0, 0.07, 0.15)])
def test_fuel_to_lambda_delay_identified(speed, torque, lo, hi):
    """The delay is measured from the signals: forced fuel steps, FOPDT fit of λ."""
    rec = simulate(fuel_step_programme(speed, torque), random_state=3)
    fits = [s for s in step_responses(rec) if s.time > 12.5]
    assert len(fits) >= 6
    delays = np.array([s.delay for s in fits])
    assert 0.1 <= np.median(delays) <= 0.4 or speed > 1000  # DESIGN.md: idle 0.3–0.5 s
    assert lo <= np.median(delays) <= hi
    taus = np.array([s.time_constant for s in fits])
    assert np.all((taus > 0.04) & (taus < 0.25))  # installed sensor, mixing included


def test_delay_and_lag_shrink_with_exhaust_flow():
    delays, taus = [], []
    for speed, torque in [(1000.0, 30.0), (2500.0, 120.0), (4000.0, 200.0)]:
        fits = [s for s in step_responses(simulate(fuel_step_programme(speed, torque)))
                if s.time > 12.5]
        delays.append(np.median([s.delay for s in fits]))
        taus.append(np.median([s.time_constant for s in fits]))
    assert delays[0] > delays[1] > delays[2]
    assert 0.02 <= delays[2] <= 0.06  # high load, DESIGN.md ≈ 0.03–0.05 s
    assert taus[0] > taus[1] > taus[2]  # the sensor (and mixing) answer faster at high flow
    assert 0.04 < taus[2] < 0.075


def _peak_frequency(rec):
    lam = rec["lambda_sensor"][rec.time > 10]
    f, p = welch(lam - lam.mean(), fs=1 / rec.raster, nperseg=1024)
    band = (f > 0.2) & (f < 6)
    return f[band][np.argmax(p[band])], p[band].max()


def test_limit_cycle_emerges_from_the_loop():
    """The controller's oscillation comes from the loop: its frequency falls as the loop
    delay grows, and it vanishes when the integral gain is made small."""
    quiet = replace(SensorParams(), noise_std=0.0)
    f_idle, p_idle = _peak_frequency(simulate(_hold(800.0, 20.0, 60.0), sensor=quiet))
    f_part, _ = _peak_frequency(simulate(_hold(1500.0, 60.0, 60.0), sensor=quiet))
    assert f_idle < f_part
    assert 1.2 < 1 / f_idle / 4 / 0.35 + 0.4 < 2.2  # period ≈ 4 loop delays at idle
    soft = replace(EcuParams(), controller_gain=0.3)
    _, p_soft = _peak_frequency(simulate(_hold(800.0, 20.0, 60.0), sensor=quiet, ecu=soft))
    assert p_soft < 0.05 * p_idle
    # a delayed sensor slows the loop: the cycle's frequency drops
    from o2diag.sim import Fault

    f_slow, _ = _peak_frequency(simulate(_hold(1500.0, 60.0, 60.0), sensor=quiet,
                                         fault=Fault("symmetric_delay", 0.2)))
    assert f_slow < 0.8 * f_part


def test_cold_start_warms_up_and_enriches():
    rec = simulate("nedc", environment=Environment(start="cold", ambient_temperature=10.0))
    t = rec.time
    cool = rec["coolant_temperature"]
    assert cool[0] == pytest.approx(10.0, abs=0.5)
    assert cool[-1] > 60.0
    ready = np.flatnonzero(rec["sensor_ready"] > 0.5)[0] * rec.raster
    assert ready >= 15.0  # the sensor heats longer from cold
    assert np.min(rec["lambda_setpoint"][t < 10]) < 0.97  # cold-start enrichment
    assert not np.any(rec["closed_loop_active"][t < ready] > 0.5)


def test_same_seed_same_trip_other_seed_other_noise():
    a = simulate("urban", random_state=11)
    b = simulate("urban", random_state=11)
    c = simulate("urban", random_state=12)
    assert a.equals(b)
    assert not np.array_equal(a["lambda_sensor"][:1000], c["lambda_sensor"][:1000])


def test_raster_sampling_and_interpolation():
    fine = simulate("steady_map", raster=0.01, random_state=1)
    coarse = simulate("steady_map", raster=0.1, random_state=1)
    np.testing.assert_array_equal(coarse["engine_speed"], fine["engine_speed"][::10])
    odd = simulate("steady_map", raster=0.0125, random_state=1)
    assert odd.raster == 0.0125
    assert set(np.unique(odd["fuel_cut"])) <= {0.0, 1.0}


def test_user_speed_trace(tmp_path):
    path = tmp_path / "trace.csv"
    t = np.arange(0, 121.0)
    v = np.clip(np.minimum(t - 10, 110 - t), 0, 50)
    np.savetxt(path, np.c_[t, v], delimiter=",", header="time_s,speed_kmh", comments="")
    rec = simulate(str(path), raster=0.1)
    assert rec.metadata["cycle"] == "trace"
    assert np.max(rec["vehicle_speed"]) == pytest.approx(50.0, abs=0.5)


def test_narrow_band_disturbance_line():
    sensor = replace(SensorParams(), disturbance_amplitude=0.01)
    rec = simulate(_hold(2000.0, 80.0, 40.0), sensor=sensor, random_state=2)
    lam = rec["lambda_sensor"][rec.time > 5]
    f, p = welch(lam - lam.mean(), fs=100.0, nperseg=2048)
    assert abs(f[np.argmax(p)] - 2.45) < 0.05
    plain = simulate(_hold(2000.0, 80.0, 40.0), random_state=2)["lambda_sensor"][rec.time > 5]
    _, p0 = welch(plain - plain.mean(), fs=100.0, nperseg=2048)
    line = np.argmin(np.abs(f - 2.45))
    assert p[line] > 30 * p0[line]
