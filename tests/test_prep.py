import numpy as np
import pytest

from o2diag.exceptions import ParameterError
from o2diag.prep import (
    MinMaxScaler,
    ZScoreScaler,
    add_derived_channels,
    amplitude_spectrum,
    bandstop,
    block_split,
    block_split_indices,
    detrend,
    find_lines,
    hampel,
    relative_charge,
    scaler_from_dict,
    speed_density_air_mass,
    split_by_speed,
    track_lines,
)
from o2diag.prep.derived import standardized_charge
from o2diag.recording import Recording

RASTER = 0.01


def _noisy_line(seconds=300.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, RASTER)
    broadband = rng.standard_normal(t.size)
    return t, broadband + 0.3 * np.sin(2 * np.pi * 2.45 * t)


@pytest.mark.parametrize("method", ["welch", "fft"])
def test_line_found_in_broadband_noise(method):
    _t, x = _noisy_line()
    lines = find_lines(amplitude_spectrum(x, RASTER, method, nperseg=4000))
    assert lines and abs(lines[0].frequency - 2.45) < 0.05
    assert lines[0].amplitude == pytest.approx(0.3, rel=0.35)
    if method == "welch":  # averaged: no forest of false lines (a raw periodogram has some)
        assert len(lines) <= 3


def test_bandstop_removes_the_line_and_leaves_the_rest():
    _t, x = _noisy_line()
    y = bandstop(x, RASTER, 2.3, 2.6)
    sx = amplitude_spectrum(x, RASTER, nperseg=4000)
    sy = amplitude_spectrum(y, RASTER, nperseg=4000)
    line = np.argmin(np.abs(sx.frequency - 2.45))
    assert 20 * np.log10(sx.amplitude[line] / sy.amplitude[line]) >= 20.0
    low = (sx.frequency > 0.05) & (sx.frequency < 1.5)
    change = 20 * np.log10(sy.amplitude[low] / sx.amplitude[low])
    assert np.max(np.abs(change)) < 0.5
    causal = bandstop(x, RASTER, 2.3, 2.6, zero_phase=False)
    assert not np.allclose(causal, y)
    with pytest.raises(ParameterError, match="Nyquist"):
        bandstop(x, RASTER, 2.0, 60.0)


def _recording(speed, signal, raster=0.1):
    t = np.arange(speed.size) * raster
    return Recording.from_arrays(t, {"engine_speed": speed, "lambda_sensor": signal},
                                 {"engine_speed": "rpm", "lambda_sensor": "-"})


def test_line_moving_with_operating_point_is_reported():
    """One line at engine_speed / 1250 Hz (like a loop limit cycle whose delay falls with
    speed), one fixed at 2.45 Hz (electrical)."""
    raster = 0.05
    rng = np.random.default_rng(3)
    speeds = np.repeat([1000.0, 1500.0, 2000.0, 2600.0, 3100.0], int(120 / raster))
    t = np.arange(speeds.size) * raster
    phase = 2 * np.pi * np.cumsum(speeds / 1250.0) * raster
    x = (1 + 0.02 * np.sin(phase) + 0.01 * np.sin(2 * np.pi * 2.45 * t)
         + 0.003 * rng.standard_normal(t.size))
    lines = track_lines(_recording(speeds, x, raster))
    fixed = [ln for ln in lines if abs(ln.frequency - 2.45) < 0.05]
    assert fixed and fixed[0].moves_with_operating_point is False
    moving = [ln for ln in lines if ln.moves_with_operating_point]
    assert moving
    spread = moving[0].by_operating_point
    assert max(spread.values()) - min(spread.values()) > 0.5


def test_hampel_replaces_spikes_only():
    rng = np.random.default_rng(0)
    x = np.sin(np.linspace(0, 10, 1000)) + 0.01 * rng.standard_normal(1000)
    spiky = x.copy()
    spiky[[100, 500, 900]] += [1.0, -2.0, 3.0]
    y, out = hampel(spiky, window=10, n_sigmas=5.0)
    assert set(np.flatnonzero(out)) == {100, 500, 900}
    assert np.max(np.abs(y - x)) < 0.05


def test_scalers_round_trip_through_json():
    import json

    rng = np.random.default_rng(1)
    x = rng.normal([5.0, -3.0], [2.0, 0.5], size=(500, 2))
    x[3, 0] = np.nan  # ignored in fit
    for scaler in (ZScoreScaler(), MinMaxScaler(), MinMaxScaler(feature_range=(-1, 1))):
        scaler.fit(x)
        restored = scaler_from_dict(json.loads(json.dumps(scaler.to_dict())))
        np.testing.assert_allclose(restored.transform(x[5:]), scaler.transform(x[5:]))
        np.testing.assert_allclose(restored.inverse_transform(restored.transform(x[5:])), x[5:])
    z = ZScoreScaler().fit(x[5:])
    np.testing.assert_allclose(np.nanmean(z.transform(x[5:]), axis=0), 0, atol=1e-12)
    m = MinMaxScaler().fit(x[5:])
    assert np.nanmin(m.transform(x[5:])) == 0 and np.nanmax(m.transform(x[5:])) == 1
    with pytest.raises(ParameterError, match="unknown scaler kind"):
        scaler_from_dict({"kind": "robust"})


def test_detrend_per_segment():
    t = np.r_[np.arange(100) * 0.1, 50 + np.arange(100) * 0.1]
    x = np.r_[3 + 0.5 * np.arange(100), -2 + 0.1 * np.arange(100)]
    rec = Recording.from_arrays(t, {"x": x}, {"x": "-"})
    np.testing.assert_allclose(detrend(rec, kind="linear")["x"], 0, atol=1e-9)
    const = detrend(rec, kind="constant")
    for seg in const.segments:
        assert abs(seg.data["x"].mean()) < 1e-9


def test_block_split_per_segment():
    assert block_split_indices(100) == (slice(0, 70), slice(70, 85), slice(85, 100))
    t = np.r_[np.arange(200) * 0.1, 100 + np.arange(100) * 0.1]
    rec = Recording.from_arrays(t, {"x": np.arange(300.0)}, {"x": "-"})
    train, val, test = block_split(rec)
    assert [s.n_samples for s in train.segments] == [140, 70]
    assert [s.n_samples for s in val.segments] == [30, 15]
    assert [s.n_samples for s in test.segments] == [30, 15]
    with pytest.raises(ParameterError, match="summing to 1"):
        block_split_indices(10, (0.5, 0.5, 0.5))


def test_split_by_speed_uses_the_thesis_bins():
    speeds = np.repeat([1000.0, 1500.0, 2000.0, 2600.0, 3100.0, 1000.0], 100)
    rec = _recording(speeds, np.ones(speeds.size))
    parts = split_by_speed(rec)
    assert list(parts) == ["<1250", "1250-1750", "1750-2300", "2300-2850", ">=2850"]
    assert len(parts["<1250"].segments) == 2
    assert all(np.all(p["engine_speed"] >= 1250) for p in [parts["1250-1750"]])


def test_speed_density_and_relative_charge():
    # 1.5 L, 4 cylinders, 1013 hPa, 0 °C, η_v = 1: exactly the standardized charge (eq. 4.2)
    m = speed_density_air_mass(np.array([1013.0]), np.array([0.0]), 1.5e-3, 4, 1.0)
    assert m[0] == pytest.approx(standardized_charge(1.5e-3, 4), rel=1e-12)
    assert standardized_charge(1.5e-3, 4) == pytest.approx(484.5, abs=0.5)
    assert relative_charge(m, 1.5e-3, 4)[0] == pytest.approx(1.0)
    t = np.arange(50) * 0.1
    rec = Recording.from_arrays(t, {"manifold_pressure": np.full(50, 400.0),
                                    "manifold_temperature": np.full(50, 30.0)},
                                {"manifold_pressure": "hPa", "manifold_temperature": "degC"})
    out = add_derived_channels(rec, 1.8e-3, 4, 0.85)
    assert {"air_mass", "relative_charge"} <= set(out.channels)
    assert "speed density" in out.metadata["derived"]["air_mass"]
    expected = 0.85 * 40000 * 0.45e-3 / (287.05 * 303.15) * 1e6
    assert out["air_mass"][0] == pytest.approx(expected)
