import numpy as np
import pytest
from scipy.integrate import trapezoid

from o2diag.exceptions import FileFormatError, ParameterError
from o2diag.sim import simulate
from o2diag.sim.cycles import (
    CYCLE_NAMES,
    get_cycle,
    highway_trip,
    idle_heavy_trip,
    mixed_trip,
    nedc,
    speed_torque_sweep,
    steady_state_map,
    urban_trip,
    wltc,
)


def test_wltc_trace_matches_its_sources():
    c = wltc()
    assert c.time.size == 1801 and c.duration == 1800.0
    assert c.vehicle_speed.max() == pytest.approx(131.3)
    assert c.time[np.argmax(c.vehicle_speed)] == 1724.0
    assert c.vehicle_speed.sum() == pytest.approx(83758.6, abs=0.05)
    assert trapezoid(c.vehicle_speed / 3.6, c.time) / 1000 == pytest.approx(23.266, abs=0.001)


def test_shared_traces_are_the_package_data(shared_dir):
    shipped = wltc()
    raw = np.loadtxt(shared_dir / "data/cycles/wltc_class3b.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(shipped.vehicle_speed, raw[:, 1])
    raw = np.loadtxt(shared_dir / "data/cycles/nedc.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(nedc().vehicle_speed, raw[:, 1])


def test_nedc_distance():
    c = nedc()
    assert c.vehicle_speed.max() == 120.0
    assert trapezoid(c.vehicle_speed / 3.6, c.time) / 1000 == pytest.approx(11.01, abs=0.05)


@pytest.mark.parametrize("build", [steady_state_map, speed_torque_sweep])
def test_dynamometer_programmes_have_events(build):
    c = build()
    assert not c.is_road
    dq = np.diff(c.torque) / np.diff(c.time)
    assert np.sum(dq > 200) >= 3  # tip-ins (≥ 200 N·m/s)
    assert np.sum(dq < -200) >= 3  # tip-outs
    assert np.sum(np.diff((c.torque < 0).astype(int)) == 1) >= 3  # overrun → fuel cut-off
    rec = simulate(c, raster=0.1)
    cuts = np.sum(np.diff(rec["fuel_cut"]) > 0.5)
    assert cuts >= 3


def test_steady_map_visits_the_thesis_operating_points():
    rec = simulate(steady_state_map(), raster=0.1)
    n = rec["engine_speed"]
    for target in (1000, 1500, 2000, 2600, 3100):
        held = np.abs(n - target) < 10
        assert held.sum() * rec.raster > 30.0, target


def _longest_run(mask):
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def test_iumpr_trip_types():
    urban = urban_trip(1)
    idle = idle_heavy_trip(1)
    highway = highway_trip(1)
    assert urban.duration < 700 and urban.vehicle_speed.max() <= 55
    # idle-heavy: ≥ 30 s continuous idle (CARB general denominator)
    assert _longest_run(idle.vehicle_speed <= 1.6) >= 30
    # highway: ≥ 300 s cumulative at ≥ 40 km/h and ≥ 600 s since start
    assert np.sum(highway.vehicle_speed >= 40) >= 300 and highway.duration >= 600
    assert highway.vehicle_speed.max() >= 95
    # mixed: meets the whole general denominator in one trip
    for seed in range(4):
        mixed = mixed_trip(seed)
        assert mixed.duration >= 600 and np.sum(mixed.vehicle_speed >= 40) >= 300
        assert _longest_run(mixed.vehicle_speed <= 1.6) >= 30


def test_synthetic_trips_follow_the_seed():
    np.testing.assert_array_equal(urban_trip(3).vehicle_speed, urban_trip(3).vehicle_speed)
    assert urban_trip(3).duration != urban_trip(4).duration or not np.array_equal(
        urban_trip(3).vehicle_speed, urban_trip(4).vehicle_speed)


def test_get_cycle_names_and_errors(tmp_path):
    for name in CYCLE_NAMES:
        assert get_cycle(name, 0).duration > 100
    with pytest.raises(ParameterError, match="unknown cycle 'ftp'"):
        get_cycle("ftp")
    with pytest.raises(ParameterError, match="does not exist"):
        get_cycle(str(tmp_path / "none.csv"))
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,speed_kmh\n0,0\n1,-5\n")
    with pytest.raises(FileFormatError, match="within 0"):
        get_cycle(str(bad))
    bad.write_text("time_s,speed_kmh\n0,0\n0,5\n")
    with pytest.raises(FileFormatError, match="increase"):
        get_cycle(str(bad))
