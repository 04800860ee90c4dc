"""Real logs as users have them: logger layouts (MHD, DS1, ME7Logger), header names that
carry their unit, slow channels between blank cells, fuel cut-offs without a flag, several
trips in one log, and a model that remembers its channel map."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from o2diag.cli import main
from o2diag.exceptions import ChannelError, ParameterError
from o2diag.io import load_measurement, load_measurements, read_raw
from o2diag.io.channelmap import channel_map_from_dict, load_channel_map
from o2diag.prep.trips import TripRule, fuel_cut_events, split_trips
from o2diag.recording import Recording, Segment

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
LOGS = "data/logs"


def _run(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


# --- channel maps ------------------------------------------------------------------------------
def test_time_under_channels_scale_offset_and_status_flags(tmp_path):
    path = tmp_path / "log.csv"
    rows = ["t,n,raw_lam,status,mode", "ms,rpm,,,"]
    for i in range(200):
        status = 8 if 50 <= i < 120 else 0          # bit 3 set
        mode = 2 if i >= 100 else 1
        rows.append(f"{20 * i},{1500 + i},{8192 + i},{status},{mode}")
    path.write_text("\n".join(rows) + "\n")
    cmap = channel_map_from_dict({
        "options": {"raster": 0.02},
        "channels": {"time": "t", "engine_speed": "n",
                     "lambda_sensor": {"name": "raw_lam", "scale": 1 / 8192, "offset": 0.0},
                     "sensor_ready": {"name": "status", "bit": 3},
                     "closed_loop_active": {"name": "mode", "on": [2]}}})
    assert cmap.time == "t" and "time" not in [s.target for s in cmap.sources]
    rec = load_measurement(path, cmap)
    assert rec.time[0] == 0.0 and rec.time[-1] == pytest.approx(3.98)  # ms → s
    np.testing.assert_allclose(rec["lambda_sensor"], (8192 + np.arange(200)) / 8192)
    np.testing.assert_array_equal(rec["sensor_ready"], (np.arange(200) >= 50)
                                  & (np.arange(200) < 120))
    np.testing.assert_array_equal(rec["closed_loop_active"], np.arange(200) >= 100)
    # the map's content goes round trip through its dict (what a model file stores)
    again = channel_map_from_dict(cmap.to_dict())
    assert again.sources == cmap.sources and again.time == "t" and again.raster == 0.02


def test_map_refuses_what_it_cannot_mean(tmp_path):
    with pytest.raises(ParameterError, match="did you mean 'lambda_sensor'"):
        channel_map_from_dict({"channels": {"lamda_sensor": "x"}})
    with pytest.raises(ParameterError, match="named twice"):
        channel_map_from_dict({"options": {"time": "a"}, "channels": {"time": "b", "x": "c"}})
    with pytest.raises(ParameterError, match="on or bit, not both"):
        channel_map_from_dict({"channels": {"fuel_cut": {"name": "s", "on": [1], "bit": 2}}})
    with pytest.raises(ParameterError, match="scale 0"):
        channel_map_from_dict({"channels": {"maf": {"name": "m", "scale": 0}}})
    path = tmp_path / "two.csv"
    path.write_text("time,Lambda (bank 1),Lambda (bank 2)\n0,1,1\n0.1,1,1\n0.2,1,1\n")
    # "(bank 1)" is no unit: the whole header is the name
    rec = load_measurement(path, channel_map_from_dict(
        {"channels": {"lambda_sensor": "Lambda (bank 1)"}}))
    assert rec.units["lambda_sensor"] == "-"
    amb = tmp_path / "amb.csv"
    amb.write_text("time,MAF (g/s),MAF (kg/h)\n0,1,3.6\n0.1,1,3.6\n0.2,1,3.6\n")
    with pytest.raises(ChannelError, match="'MAF' matches 2 channels"):
        load_measurement(amb, channel_map_from_dict({"channels": {"maf": "MAF"}}))


def test_header_units_and_aliases_without_a_unit_row(tmp_path):
    path = tmp_path / "hdr.csv"
    lines = ["Time,RPM (rpm),MAF (g/s),Coolant (*C),Lambda bank 1 (AFR),Boost (PSI),"
             "Lambda act(lamsoni_w)(-),Eng spd(nmot_w)(1/min)"]
    lines += [f"{0.1 * i:.1f},2000,10,90,14.7,14.5,1.0,2000" for i in range(50)]
    path.write_text("\n".join(lines) + "\n")
    raw = read_raw(path)
    assert raw.channels["Coolant (*C)"].unit == "*C"
    assert raw.channels["Eng spd(nmot_w)(1/min)"].aliases == ("Eng spd", "nmot_w")
    cmap = channel_map_from_dict({"channels": {
        "engine_speed": "RPM", "maf": "MAF", "coolant_temperature": "coolant",  # any case
        "lambda_sensor": "Lambda bank 1", "manifold_pressure": "Boost",
        "lambda_sensor_b2": "lamsoni_w", "speed_from_ecu": "Eng spd"}})
    rec = load_measurement(path, cmap)
    assert rec["maf"][0] == pytest.approx(36.0)                  # g/s → kg/h
    assert rec["lambda_sensor"][0] == pytest.approx(1.0)         # AFR → λ
    assert rec["manifold_pressure"][0] == pytest.approx(999.74, abs=0.01)  # psi → hPa
    assert rec.units["coolant_temperature"] == "degC"
    assert rec["speed_from_ecu"][0] == 2000 and rec.units["speed_from_ecu"] == "1/min"


# --- logger layouts ----------------------------------------------------------------------------
def _me7_file(path: Path, rec: Recording) -> None:
    """A log laid out as ME7Logger v1.20 writes it: info lines, then the TimeStamp row of ECU
    variables, a unit row, an alias row, space-padded values."""
    t = rec.time
    cols = [("nmot_w", "rpm", "EngineSpeed", rec["engine_speed"]),
            ("mshfm_w", "kg/h", "MassAirFlow", rec["maf"]),
            ("pvdks_w", "mbar", "BoostPressureActual", rec["manifold_pressure"]),
            ("wdkba", "%", "ThrottlePlateAngle", rec["throttle"]),
            ("lamsoni_w", "-", "Lambda", rec["lambda_sensor"]),
            ("lamsbg_w", "-", "LambdaSetpoint", rec["lambda_setpoint"]),
            ("fr_w", "-", "LambdaControl", rec["lambda_controller"]),
            ("B_lr", "", "", rec["closed_loop_active"]),
            ("B_sa", "", "", rec["fuel_cut"]),
            ("tmot", "°C", "CoolantTemperature", rec["coolant_temperature"]),
            ("ti_w", "ms", "InjectorTime", rec["fuel_mass"] * 0.12)]
    lines = [";" + "#" * 60,
             "Logfile created by ME7-Logger v1.20 (c) mki, 12/2010-07/2013",
             "ECU identified with following data:",
             "SWNumber    = 1037360288",
             "Logging with:    20 samples/second",
             "",
             "TimeStamp, " + ", ".join(f"{c[0]:<10}" for c in cols),
             "  sec.ms , " + ", ".join(f"{c[1]:<10}" for c in cols),
             "TIME," + ",".join(c[2] for c in cols)]
    for i in range(t.size):
        lines.append(f"{t[i]:9.3f}, " + ", ".join(f"{c[3][i]:10.4f}" for c in cols))
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")


def test_me7logger_layout(tmp_path, wltc_warm):
    from o2diag.io import resample_recording

    rec = resample_recording(wltc_warm, 0.05)
    path = tmp_path / "me7.csv"
    _me7_file(path, rec)
    raw = read_raw(path)
    assert raw.logger and "ME7-Logger v1.20" in raw.logger
    assert any("SWNumber" in h for h in raw.header)
    assert raw.channels["nmot_w"].aliases == ("EngineSpeed",)
    assert raw.channels["pvdks_w"].unit == "mbar"
    loaded = load_measurement(path, EXAMPLES / "me7logger.toml", raster=0.05)
    np.testing.assert_allclose(loaded["engine_speed"], rec["engine_speed"], atol=1e-3)
    np.testing.assert_allclose(loaded["manifold_pressure"], rec["manifold_pressure"],
                               atol=1e-3)  # mbar = hPa
    assert loaded.metadata["fuel_cut_source"] == "flag"
    by_alias = load_measurement(path, channel_map_from_dict(
        {"channels": {"time": "TIME", "engine_speed": "EngineSpeed"}}), raster=0.05)
    np.testing.assert_allclose(by_alias["engine_speed"], rec["engine_speed"], atol=1e-3)


def test_ds1_layout_holds_slow_channels(tmp_path):
    path = tmp_path / "ds1.csv"
    lines = ["DS1 firmware:1651-g2247e173b,VIN,VAG MED17_1_62 8V0907404E__0005,Modified",
             "Time(s),Eng spd(nmot_w)(1/min),Lambda setpoint(lamsbg_w)(-),"
             "Temp coolant(tmot)(Grad C)"]
    for i in range(300):  # fast channel every 10 ms, slow ones every 100 ms, blank between
        t = 100 + 0.01 * i
        slow = i % 10 == 0
        sp = f"{0.80 + 0.01 * (i // 100):.2f}" if slow else ""
        lines.append(f"{t:.3f},{2000 + i},{sp},{'90' if slow else ''}")
    path.write_text("\n".join(lines) + "\n")
    raw = read_raw(path)
    assert raw.logger.startswith("DS1")
    assert raw.channels["Lambda setpoint(lamsbg_w)(-)"].held
    assert raw.channels["Lambda setpoint(lamsbg_w)(-)"].time.size == 30
    cmap = channel_map_from_dict({"channels": {"time": "Time", "engine_speed": "nmot_w",
                                               "lambda_setpoint": "lamsbg_w",
                                               "coolant_temperature": "tmot"}})
    rec = load_measurement(path, cmap, raster=0.01)
    sp = rec["lambda_setpoint"]
    assert np.all(sp >= 0.80) and not np.any(sp == 0)  # held, never zero-filled
    # held between refreshes: a step at each refresh, constant in between
    assert set(np.round(sp, 3)) == {0.80, 0.81, 0.82}
    assert rec.metadata["time_checks"]["channels"]["lambda_setpoint"]["median_step"] \
        == pytest.approx(0.1)
    assert rec.units["coolant_temperature"] == "degC"


def test_med17_ds1_log(shared_dir):
    path = shared_dir / LOGS / "audi_rs3_med17_ds1_2023-05-19_90hz.csv"
    fine, coarse = load_measurements(path, (0.01, 0.1), EXAMPLES / "audi_med17_ds1.toml")
    for rec in (fine, coarse):
        assert len(rec.segments) == 1
        assert rec.metadata["fuel_cut_source"] == "fuel_flow"
        assert np.nanmin(rec["lambda_setpoint"]) > 0.75  # held, not zero-filled
        assert np.all(np.isfinite(rec["coolant_temperature"]))
        events = [e for e in fuel_cut_events(rec) if e["duration"] >= 1.0]
        assert sum(e["complete"] for e in events) == 4  # its four overrun cut-offs
        # the reading goes lean in each of them
        for e in events:
            inside = (rec.time >= e["start"]) & (rec.time <= e["end"])
            assert rec["lambda_sensor"][inside].max() > 5
    rates = fine.metadata["time_checks"]["channels"]
    assert 1 / rates["engine_speed"]["median_step"] == pytest.approx(90.9, abs=1)
    assert 1 / rates["lambda_setpoint"]["median_step"] == pytest.approx(10, abs=0.1)


def test_bmw_mhd_log(shared_dir, tmp_path):
    from o2diag.jobs import inspect_file

    path = shared_dir / LOGS / "bmw_n55_mhd_2020-02-25_drive_13hz.csv"
    raw = read_raw(path)
    assert raw.logger.startswith("MHD version 1.7")
    assert not any(name.startswith("MHD") for name in raw.channels)  # not a channel
    r = inspect_file(path, EXAMPLES / "bmw_mhd.toml")
    assert r["source_rate_hz"] == pytest.approx(12.7, abs=0.1)
    assert r["fuel_cut"]["source"] == "lambda_setpoint"
    # every overrun of ≥ 1 s with the DME's target leaner than λ 1.5 until it leaves its
    # overrun plateau; SOURCES.md counts the 12 whose target passes λ 6.8 (100 AFR)
    assert r["fuel_cut"]["at_least_1s"] == 22
    assert r["coolant"]["start"] == 38 and r["coolant"]["end"] > 95
    # one drive of 1458 s, cut by the example map into five pieces of at most 300 s
    assert [round(t["duration"]) for t in r["trips"]] == [292] * 5


# --- fuel cut-off without a flag ---------------------------------------------------------------
def _denso_like(path: Path, rec: Recording, offset: float = 0.0) -> None:
    """A log as Denso ECUs give it: injector pulse width (with the injector's ``offset``
    time added, as some ECUs log it, also through a cut), A/F in AFR (0.115 AFR steps,
    refreshed every second frame), no cut-off flag."""
    afr = np.round(rec["lambda_sensor"] * 14.7 / 0.115) * 0.115
    afr[1::2] = afr[0:afr.size - 1:2][:afr[1::2].size]  # refreshed every second frame
    pw = rec["fuel_mass"] * 0.12 + offset  # ms per mg
    lines = ["Time,Engine Speed (rpm),Injector PW (ms),A/F (AFR),Coolant (*C)"]
    lines += [f"{t:.3f},{n:.0f},{p:.3f},{a:.3f},{c:.0f}" for t, n, p, a, c in
              zip(rec.time, rec["engine_speed"], pw, afr, rec["coolant_temperature"],
                  strict=True)]
    path.write_text("\n".join(lines) + "\n")


def test_cut_off_from_the_injector_pulse_width(tmp_path, wltc_warm):
    from o2diag.io import resample_recording

    rec = resample_recording(wltc_warm, 0.04)
    path = tmp_path / "denso.csv"
    _denso_like(path, rec)
    cmap = channel_map_from_dict({"options": {"raster": 0.04}, "channels": {
        "engine_speed": "Engine Speed", "injector_pulse_width": "Injector PW",
        "lambda_sensor": "A/F", "coolant_temperature": "Coolant"}})
    loaded = load_measurement(path, cmap)
    assert loaded.metadata["fuel_cut_source"] == "injector_pulse_width"
    truth = [e for e in fuel_cut_events(rec) if e["duration"] >= 1.0]
    found = [e for e in fuel_cut_events(loaded) if e["duration"] >= 1.0]
    assert len(truth) >= 5 and len(found) == len(truth)
    for a, b in zip(truth, found, strict=True):
        assert abs(a["start"] - b["start"]) <= 0.041 and abs(a["end"] - b["end"]) <= 0.041


def test_cut_off_from_a_pulse_width_held_at_the_injector_offset(tmp_path, wltc_warm):
    # the ECU logs the injector's offset time (0.77 ms), not zero, through each cut: that
    # floor is no injection; the same car without overrun cut-off has no such floor
    from o2diag.io import resample_recording
    from o2diag.sim import simulate
    from o2diag.sim.params import EcuParams

    cmap = channel_map_from_dict({"options": {"raster": 0.04}, "channels": {
        "engine_speed": "Engine Speed", "injector_pulse_width": "Injector PW",
        "lambda_sensor": "A/F", "coolant_temperature": "Coolant"}})
    rec = resample_recording(wltc_warm, 0.04)
    _denso_like(tmp_path / "offset.csv", rec, offset=0.77)
    loaded = load_measurement(tmp_path / "offset.csv", cmap)
    assert "at its floor 0.77 ms" in loaded.metadata["fallbacks"]["fuel_cut"]
    truth = [e for e in fuel_cut_events(rec) if e["duration"] >= 1.0]
    found = [e for e in fuel_cut_events(loaded) if e["duration"] >= 1.0]
    assert len(truth) >= 5 and len(found) == len(truth)
    for a, b in zip(truth, found, strict=True):
        assert abs(a["start"] - b["start"]) <= 0.041 and abs(a["end"] - b["end"]) <= 0.041
    never = simulate("wltc", ecu=EcuParams(fuel_cut_speed_in=1e9), random_state=0)
    _denso_like(tmp_path / "no_cut.csv", resample_recording(never, 0.04), offset=0.77)
    plain = load_measurement(tmp_path / "no_cut.csv", cmap)
    assert "floor" not in plain.metadata["fallbacks"]["fuel_cut"]
    assert not [e for e in fuel_cut_events(plain) if e["duration"] >= 0.2]


def test_cut_off_from_a_ramped_lambda_target_ends_where_its_ramp_begins():
    from o2diag.io.fallbacks import add_fallbacks

    # the target climbs from λ 1 to 16 over 1 s, holds, and falls back over 0.5 s
    t = np.arange(0.0, 20.0, 0.02)
    target = np.interp(t, [0, 5, 6, 12, 12.5, 20], [1, 1, 16, 16, 1, 1])
    data = {"engine_speed": np.full(t.size, 2000.0), "lambda_setpoint": target,
            "lambda_sensor": np.ones(t.size)}
    rec = add_fallbacks(Recording([Segment(t, data)], dict.fromkeys(data, "-"), {}, 0.02))
    cut = rec["fuel_cut"] > 0.5
    edges = t[np.flatnonzero(np.diff(cut.astype(int)) != 0) + 1]
    # entry where it passes λ 1.5 (its climb may begin while the engine still fires), exit
    # just after it leaves its plateau (within 10 % of the way down to λ 1.5 until 12.05 s),
    # not where it passes λ 1.5 again at 12.48 s
    assert edges == pytest.approx([5.04, 12.06], abs=0.015)
    assert "plateau" in rec.metadata["fallbacks"]["fuel_cut"]


def test_overrun_from_closed_throttle_and_engine_speed(wltc_warm):
    """No flag, fuel quantity or λ target: the overrun from a closed throttle above idle
    speed (never from λ), every true cut-off of ≥ 1 s found, its edges within the ECU's
    unlogged delay, and that uncertainty carried into the answers' dead-time errors."""
    from o2diag.io.fallbacks import CUT_DELAY_MAX, add_fallbacks
    from o2diag.monitor.transitions import find_transitions

    keep = ("engine_speed", "throttle", "lambda_sensor", "coolant_temperature")
    plain = wltc_warm.select(list(keep))
    rec = add_fallbacks(Recording(plain.segments, plain.units, {}, plain.raster))
    assert rec.metadata["fuel_cut_source"] == "throttle"
    assert "overrun position" in rec.metadata["fallbacks"]["fuel_cut"]
    truth = [e for e in fuel_cut_events(wltc_warm) if e["duration"] >= 1.0]
    found = fuel_cut_events(rec)
    assert len(truth) >= 5
    for e in truth:
        match = [f for f in found if f["start"] <= e["start"] + 0.05 and f["end"] >= e["start"]]
        assert match, e
        assert e["start"] - match[0]["start"] <= CUT_DELAY_MAX + 0.05
    sd = rec.metadata["fuel_cut_timing_std"]
    answers = [a for a in find_transitions(rec) if np.isfinite(a.dead_time)]
    assert answers and all(a.dead_time_std >= sd for a in answers)


def test_no_cut_off_source_is_said(tmp_path):
    path = tmp_path / "plain.csv"
    path.write_text("time,rpm,lam\n" + "".join(f"{0.1 * i:.1f},1500,1.0\n" for i in range(40)))
    rec = load_measurement(path, channel_map_from_dict(
        {"channels": {"engine_speed": "rpm", "lambda_sensor": "lam"}}))
    assert "fuel_cut" not in rec.channels
    assert rec.metadata["fuel_cut_source"] is None
    assert rec.metadata["fallbacks"]["fuel_cut"].startswith("none")


# --- trips ---------------------------------------------------------------------------------------
def _drive(rpm: np.ndarray, t0: float = 0.0, raster: float = 1.0) -> Segment:
    t = t0 + raster * np.arange(rpm.size)
    return Segment(t, {"engine_speed": rpm.astype(float)})


def test_trips_split_at_long_stops_and_pauses():
    on, off = np.full(300, 1500.0), np.zeros(120)
    stall = np.zeros(20)
    # drive, 20 s stall (kept), drive, 120 s engine off, drive; a 200 s logging pause; drive
    first = np.r_[on, stall, on, off, on]
    rec = Recording([_drive(first), _drive(on, first.size + 200.0)], {"engine_speed": "rpm"})
    trips = split_trips(rec)
    assert [(t.index, t.start, t.stop) for t in trips] == [
        (1, 0.0, 619.0), (2, 740.0, 1039.0), (3, 1240.0, 1539.0)]
    assert [t.index for t in split_trips(rec, TripRule(pause=10.0))] == [1, 2, 3, 4]
    pieces = split_trips(rec, TripRule(length=250.0))
    assert len(pieces) == 3 + 2 + 2 and all(p.duration <= 250 for p in pieces)
    assert all(p.piece for p in pieces)
    short = Recording([_drive(np.r_[np.full(5, 900.0), np.zeros(100)])],
                      {"engine_speed": "rpm"})
    assert split_trips(short) == []  # a start that stalled is no trip


def test_mx5_long_log_trains_calibrates_and_diagnoses_per_drive(shared_dir, tmp_path):
    log = str(shared_dir / LOGS / "speeduino_mx5_2020-08-16_long.mlg")
    model, cal = str(tmp_path / "m.o2m"), str(tmp_path / "c.o2m")
    code, out, err = _run(["train", log, "--channels", str(EXAMPLES / "speeduino_mx5.toml"),
                           "--epochs", "20", "-o", model, "--json"])
    assert code == 0, err
    assert json.loads(out)["trips"] == 3
    code, out, err = _run(["calibrate", model, log, "-o", cal, "--json"])
    assert code == 0, err
    result = json.loads(out)
    assert result["trips"]["healthy"] == 3
    assert "the channel map stored in m.o2m" in result["notes"][0]
    code, out, err = _run(["diagnose", cal, log, "--json"])  # no --channels
    assert code == 0, err
    verdicts = [json.loads(line) for line in out.splitlines()]
    assert [v["trip"] for v in verdicts] == [1, 2, 3]
    assert [round(v["trip_start_s"]) for v in verdicts] == [0, 1486, 2560]
    assert all(v["verdict"] in ("ok", "fault", "not_evaluated") for v in verdicts)
    assert not any(v["verdict"] == "implausible" for v in verdicts)
    # the model-based estimates are in the report, raw and marked so: the model's held-out
    # fit is far below model_min_fit, so the model rule is not calibrated and they do not decide
    for v in verdicts:
        me = v["model_estimates"]
        assert me["calibrated"] is False and me["reference"].startswith("none")
        assert me["stretches"] > 0 and me["directions"]["rich_to_lean"]["n"] > 0
    # --channels overrides the stored map and says so
    code, out, err = _run(["diagnose", cal, log, "--json", "--channels",
                           str(EXAMPLES / "speeduino_mx5.toml")])
    assert code == 0 and "overrides the channel map stored" in out
    # the same car with a wideband stuck near AFR 8.5 and the controller at neutral
    from o2diag.io import write_recording
    from o2diag.io.channelmap import as_channel_map
    from o2diag.prep import derive_from_map

    cmap = as_channel_map(EXAMPLES / "speeduino_mx5.toml")
    rec = derive_from_map(load_measurement(log, cmap, raster=0.02), cmap)
    rng = np.random.default_rng(5)
    stuck = Recording([Segment(seg.time, {
        **seg.data,
        "lambda_sensor": np.where(seg.data["engine_speed"] > 300,
                                  0.575 + 0.015 * rng.uniform(-1, 1, seg.n_samples),
                                  seg.data["lambda_sensor"]),
        "lambda_controller": np.ones(seg.n_samples)}) for seg in rec.segments],
        rec.units, rec.metadata, rec.raster)
    bad = write_recording(stuck, tmp_path / "stuck.mf4")
    code, out, err = _run(["diagnose", cal, str(bad), "--json"])
    assert code == 0, err
    verdicts = [json.loads(line) for line in out.splitlines()]
    assert [v["verdict"] for v in verdicts] == ["implausible"] * 3
    assert all("no correction" in v["reason"] for v in verdicts)


def test_bmw_log_train_calibrate_diagnose(shared_dir, tmp_path):
    log = str(shared_dir / LOGS / "bmw_n55_mhd_2020-02-25_drive_13hz.csv")
    model, cal = str(tmp_path / "bmw.o2m"), str(tmp_path / "bmw_cal.o2m")
    code, _, err = _run(["train", log, "--channels", str(EXAMPLES / "bmw_mhd.toml"),
                         "--epochs", "30", "-o", model])
    assert code == 0, err
    # one drive, not cut: calibration needs trips, and says how to get them
    code, _, err = _run(["calibrate", model, log, "--trip-length", "100000", "-o", cal])
    assert code == 2 and err.count("\n") == 1 and "--trip-length" in err
    assert not Path(cal).exists()
    # the example map cuts the drive into pieces of 300 s: no option beyond the first --channels
    code, out, err = _run(["calibrate", model, log, "-o", cal, "--json"])
    assert code == 0, err
    assert json.loads(out)["trips"]["healthy"] == 5
    work = tmp_path / "work"
    code, out, err = _run(["diagnose", cal, log, "--json", "--workdir", str(work)])
    assert code == 0, err  # the trip rule is remembered
    verdicts = [json.loads(line) for line in out.splitlines()]
    assert len(verdicts) == 5 and all(v["transitions"]["fuel_cut_source"] == "lambda_setpoint"
                                      for v in verdicts)
    # the report shows what diagnose decided, per trip, with the log found where it lies
    code, _, err = _run(["report", str(work), "-o", str(work / "r.html"), "--model", cal])
    assert code == 0, err
    page = (work / "r.html").read_text(encoding="utf-8")
    summary = page[page.index("Summary: diagnosed trips"):page.index("<h2 id='data'>")]
    assert "5 trip(s) from 1 file(s)" in summary
    # thresholds in words, not as JSON; trip starts in seconds, not as 3.5e+04
    assert "; thresholds " in summary and "-to-" in summary and "ΔT " in summary
    assert "&quot;" not in summary
    assert "e+0" not in summary
    for v in verdicts:
        assert f"{v['name']}</td>" in summary and v["verdict"] in summary
    assert page.count("trip 5: λ, λ̂") == 2  # its timeline (alt text and caption)
    # a map without trip_length: calibration cuts the one drive into pieces of its own
    # default length instead of refusing, says so, and diagnosis cuts the log the same way
    from o2diag.prep.trips import CALIBRATION_PIECE

    plain = tmp_path / "no_length.toml"
    plain.write_text("".join(line for line in (EXAMPLES / "bmw_mhd.toml").read_text(
        encoding="utf-8").splitlines(keepends=True) if not line.startswith("trip_length")),
        encoding="utf-8")
    cut = str(tmp_path / "bmw_cut.o2m")
    code, out, err = _run(["calibrate", model, log, "--channels", str(plain), "-o", cut,
                           "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["trips"]["healthy"] == 5 and doc["trips"]["rule"]["length_s"] == CALIBRATION_PIECE
    assert sum(f"pieces of at most {CALIBRATION_PIECE:g} s" in line
               for line in err.splitlines()) == 1
    code, out, err = _run(["diagnose", cut, log, "--channels", str(plain), "--json"])
    assert code == 0, err
    pieces = [json.loads(line) for line in out.splitlines()]
    assert [round(v["trip_end_s"] - v["trip_start_s"]) for v in pieces] == [292] * 5
    assert all(any(n.startswith(f"a piece of at most {CALIBRATION_PIECE:g} s cut from a longer "
                                "drive (the length the model was calibrated with)")
                   for n in v["notes"]) for v in pieces)


# --- one line, exit 2, in text and JSON mode ------------------------------------------------
@pytest.fixture(scope="module")
def small_model(tmp_path_factory):
    """A small model trained on a simulated CSV with o2diag's names and a map."""
    from o2diag.io import write_recording
    from o2diag.sim import simulate

    root = tmp_path_factory.mktemp("bad_logs")
    for i, seed in enumerate((21, 22)):
        write_recording(simulate("urban", raster=0.02, random_state=seed),
                        root / f"ok{i}.csv")
    model = root / "m.o2m"
    code, _, err = _run(["train", str(root / "ok0.csv"), "--delays", "2", "--hidden", "3",
                         "--epochs", "5", "-o", str(model)])
    assert code == 0, err
    return root, model


def _strip(rec: Recording, drop: tuple[str, ...]) -> Recording:
    keep = [c for c in rec.channels if c not in drop]
    return rec.select(keep)


def _never_cut(rec: Recording) -> Recording:
    """The trip with its cut-off flag never set (an ECU with DFCO disabled)."""
    segs = [Segment(s.time, {**s.data, "fuel_cut": np.zeros(s.n_samples)})
            for s in rec.segments]
    return Recording(segs, rec.units, rec.metadata, rec.raster)


@pytest.mark.parametrize("mode", ["text", "json"])
def test_bad_logs_give_one_line(small_model, tmp_path, mode):
    from o2diag.io import read_recording, write_recording

    root, model = small_model
    json_flag = ["--json"] if mode == "json" else []
    ok = read_recording(root / "ok1.csv")
    no_ctl = write_recording(_strip(ok, ("lambda_controller",)), tmp_path / "no_ctl.csv")
    code, out, err = _run(["calibrate", str(model), str(no_ctl), str(no_ctl), *json_flag])
    assert code == 2 and err.count("\n") == 1 and "lambda_controller" in err \
        and "no_ctl.csv" in err, err
    # one trip too short to halve (under four times a trip's minimum duration): refused,
    # nothing written (a drive shorter than two pieces is otherwise halved)
    from o2diag.prep.trips import TripRule, slice_recording

    short = write_recording(slice_recording(ok, 0.0, 3.5 * TripRule().min_duration),
                            tmp_path / "short.csv")
    target = tmp_path / "c.o2m"
    code, out, err = _run(["calibrate", str(model), str(short), "-o", str(target),
                           *json_flag])
    assert code == 2 and err.count("\n") == 1 and "at least 2 healthy trips" in err
    assert "pieces are at most" in err
    assert not target.exists()
    # no cut-off: --rule transitions cannot be calibrated, one line
    no_cut = write_recording(_never_cut(ok), tmp_path / "no_cut.csv")
    code, out, err = _run(["calibrate", str(model), str(no_cut), str(no_cut),
                           "--rule", "transitions", "-o", str(target), *json_flag])
    assert code == 2 and err.count("\n") == 1 and "cannot be calibrated" in err, err
    assert not target.exists()
    # two trips cannot show how trips scatter: the default falls back to a residual rule
    # and says why
    code, out, err = _run(["calibrate", str(model), str(no_cut), str(no_cut), "-o",
                           str(target), *json_flag])
    assert code == 0, err
    assert "default rule residual_events" in out
    code, out, err = _run(["diagnose", str(target), str(no_cut), "--rule", "transitions",
                           *json_flag])
    assert code == 0, err
    assert "no evaluable fuel cut-off" in out
    # no engine speed: the trip is the whole log, the verdict says what it could judge
    no_rpm = write_recording(_strip(ok, ("engine_speed",)), tmp_path / "no_rpm.csv")
    full = tmp_path / "full.o2m"
    code, out, err = _run(["calibrate", str(model), str(root / "ok0.csv"),
                           str(root / "ok1.csv"), "-o", str(full), *json_flag])
    assert code == 0, err
    code, out, err = _run(["diagnose", str(full), str(no_rpm), *json_flag])
    assert code == 0, err
    assert "not_evaluated" in out and "no engine_speed in the log" in out
    labels = tmp_path / "labels.csv"
    labels.write_text("file,fault\nno_ctl.csv,\n")
    code, out, err = _run(["evaluate", str(target), "--labels", str(labels), *json_flag])
    assert code == 2 and err.count("\n") == 1 and "lambda_controller" in err, err


def test_example_maps_parse():
    for path in sorted(EXAMPLES.glob("*.toml")):
        cmap = load_channel_map(path)
        assert cmap.sources, path
