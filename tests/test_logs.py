"""The measured Speeduino logs in ../shared/data/logs (skipped where ../shared is absent)."""

from pathlib import Path

import numpy as np
import pytest

from o2diag.exceptions import ParameterError
from o2diag.io import load_measurement, read_raw
from o2diag.jobs import inspect_file

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _data_lines(path):
    return sum(1 for ln in path.read_text(errors="replace").splitlines()
               if ln[:1].isdigit())


def test_mx5_mlg(shared_dir):
    path = shared_dir / "data/logs/speeduino_mx5_2020-08-16_long.mlg"
    raw = read_raw(path)
    assert raw.channels["RPM"].values.size == 27616
    assert len(raw.channels) == 66  # 67 fields, Time is the time base
    assert len(raw.markers) > 0
    t = raw.channels["RPM"].time
    assert 14.0 < 1 / np.median(np.diff(t)) < 15.0  # ≈ 14.5 Hz
    steps = np.diff(t)
    assert np.sum(np.abs(steps - 421) < 10) + np.sum(np.abs(steps - 711) < 10) == 2
    rec = load_measurement(path, EXAMPLES / "speeduino_mx5.toml")
    lam, gego = rec["lambda_sensor"], rec["lambda_controller"]
    assert 0.45 < np.nanmin(lam) < 0.55 and 1.3 < np.nanmax(lam) < 1.6
    assert np.nanmin(gego) == pytest.approx(0.85) and np.nanmax(gego) <= 1.10
    assert 5000 < np.nanmax(rec["engine_speed"]) < 7000
    assert 200 < np.nanmedian(rec["manifold_pressure"][rec["engine_speed"] > 600]) < 1100
    gaps = rec.metadata["time_checks"]["gaps"]
    assert any(b - a > 400 for a, b in gaps)
    assert 2 <= len(rec.segments) <= len(gaps) + 1  # stretches under 3 rasters are dropped


def test_mx5_inspection_derives_air_mass(shared_dir):
    path = shared_dir / "data/logs/speeduino_mx5_2020-08-16_long.mlg"
    result = inspect_file(path, EXAMPLES / "speeduino_mx5.toml")
    names = {c["name"]: c for c in result["channels"]}
    for channel in ("lambda_sensor", "engine_speed", "manifold_pressure",
                    "injector_pulse_width", "lambda_controller"):
        assert names[channel]["min"] is not None
    assert "air_mass" in result["derived"] and "relative_charge" in result["derived"]
    assert 50 < names["air_mass"]["min"] < names["air_mass"]["max"] < 700
    assert len(result["gaps"]) >= 2


@pytest.mark.parametrize("name", [
    "speeduino_scudderfish_2025-05-17_16-58-50_nogps.msl",
    "speeduino_scudderfish_2025-06-23_08-30-57_nogps.msl",
    "speeduino_scudderfish_2025-07-08_15-44-43_nogps.msl",
])
def test_scudderfish_msl(shared_dir, name):
    path = shared_dir / "data/logs" / name
    raw = read_raw(path)
    assert raw.channels["RPM"].values.size == _data_lines(path)
    assert raw.markers and "DROPOUT" in raw.markers[0][1]
    rec = load_measurement(path, EXAMPLES / "speeduino_scudderfish.toml")
    assert np.nanmax(rec["lambda_controller"]) == pytest.approx(1.0)  # Gego fixed at 100
    assert 0.6 < np.nanmedian(rec["lambda_sensor"]) < 1.4
    assert rec.duration > 150


def test_mx5_monitor_on_the_unseen_part_of_the_log(shared_dir, tmp_path):
    """A model trained on the first part of the MX-5 log, calibrated on the first two parts
    (healthy, unlabelled), judges the last part: only false alarms can be measured. The log
    has no fuel cut-off (DFCO never active), so the fuel cut-off rule cannot decide there and
    says why; this small model's closed-loop fit is too weak for model-based estimates, so
    the default falls back to residual_events and says why; the residual rules give
    verdicts."""
    from o2diag.io import write_recording
    from o2diag.io.channelmap import as_channel_map
    from o2diag.jobs import calibrate_model, diagnose_files, train_model
    from o2diag.prep import derive_from_map
    from o2diag.recording import Recording

    cmap = as_channel_map(EXAMPLES / "speeduino_mx5.toml")
    rec = derive_from_map(load_measurement(
        shared_dir / "data/logs/speeduino_mx5_2020-08-16_long.mlg", cmap, raster=0.02), cmap)
    files = []
    for i, (a, b) in enumerate([(0, 1000), (1300, 1900), (2400, 3200)]):
        part = Recording([s for s in rec.segments if s.start >= a and s.stop <= b],
                         rec.units, rec.metadata, rec.raster)
        files.append(write_recording(part, tmp_path / f"part{i}.mf4"))
    trained = train_model(files[:1], tmp_path / "m.o2m", epochs=60, training="closed")
    assert trained["inputs"] == ["air_mass", "lambda_controller"]  # what the log has
    assert trained["closed_loop_fit_percent_test"] < 50
    cal = calibrate_model(tmp_path / "m.o2m", files[:2], output=tmp_path / "c.o2m")
    assert cal["thresholds"]["transitions"]["values"] is None
    assert cal["thresholds"]["model"]["values"] is None
    assert "closed-loop fit" in cal["thresholds"]["model"]["notes"][0]
    assert cal["rule"] == "residual_events"
    (fallback,) = [n for n in cal["notes"] if n.startswith("default rule residual_events")]
    # it says why neither part of the combined default could decide
    assert "fuel cut-offs" in fallback and "closed-loop fit" in fallback
    (cut,) = diagnose_files(tmp_path / "c.o2m", files[2:], rule="transitions")
    assert cut["verdict"] == "not_evaluated"
    assert "no evaluable fuel cut-off" in cut["reason"]
    with pytest.raises(ParameterError, match="rule transitions cannot be calibrated"):
        calibrate_model(tmp_path / "m.o2m", files[:2], output=tmp_path / "d.o2m",
                        rule="transitions")
    assert not (tmp_path / "d.o2m").exists()  # nothing written by a failed calibration
    for rule in ("thesis", "residual_events"):
        (d,) = diagnose_files(tmp_path / "c.o2m", files[2:], rule=rule)
        assert d["verdict"] == "ok", (rule, d["reason"])
        assert d["windows_evaluated"] >= 15
