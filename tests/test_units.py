import numpy as np
import pytest

from o2diag.exceptions import ParameterError, UnitError
from o2diag.io.units import convert, normalize_unit

CASES = [  # value, from, value, to — each checked both ways
    (1.0, "g/s", 3.6, "kg/h"),
    (101.3, "kPa", 1013.0, "hPa"),
    (0.1013, "MPa", 1.013, "bar"),
    (1013.0, "mbar", 1013.0, "hPa"),
    (300.0, "K", 26.85, "degC"),
    (20.0, "°C", 20.0, "degC"),
    (20.0, "grad C", 293.15, "K"),
    (212.0, "F", 100.0, "degC"),        # COBB "Coolant Temp (F)": Fahrenheit, not farad
    (41.0, "° F", 5.0, "degC"),         # "Coolant Temp (° F)"
    (-40.0, "ºF", -40.0, "°C"),
    (50.0, "degF", 10.0, "° C"),
    (40.0, "DK", 0.4, "-"),             # ME7Logger's throttle in % of travel
    (3000.0, "1/min", 3000.0, "rpm"),
    (3000.0, "U/min", 3000.0, "rpm"),
    (12.5, "mg/Hub", 12.5, "mg/stroke"),
    (12.5, "mg/stroke", 0.0125, "g/stroke"),
    (2.5, "ms", 0.0025, "s"),
    (50.0, "%", 0.5, "-"),
    (0.5, "1", 0.5, ""),
    (100.0, "km/h", 62.1371192, "mph"),
    (100.0, "Nm", 100.0, "N*m"),
]


@pytest.mark.parametrize(("a", "ua", "b", "ub"), CASES)
def test_conversions_both_ways(a, ua, b, ub):
    np.testing.assert_allclose(convert(np.array([a]), ua, ub), [b], rtol=1e-7)
    np.testing.assert_allclose(convert(np.array([b]), ub, ua), [a], rtol=1e-7)


def test_afr_to_lambda_with_configurable_stoichiometry():
    np.testing.assert_allclose(convert(np.array([14.7, 22.05]), "AFR", "-"), [1.0, 1.5])
    np.testing.assert_allclose(convert(np.array([14.0]), "O2", "-", stoichiometric_afr=14.0),
                               [1.0])
    with pytest.raises(UnitError, match="air/fuel ratio converts to λ only"):
        convert(np.array([14.7]), "AFR", "hPa")


def test_controller_conventions():
    np.testing.assert_allclose(convert(np.array([85.0, 100.0, 110.0]), "%", "-",
                                       convention="percent_neutral_100"), [0.85, 1.0, 1.1])
    np.testing.assert_allclose(convert(np.array([-5.0, 0.0, 12.5]), "%", "-",
                                       convention="fuel_trim_percent"), [0.95, 1.0, 1.125])
    np.testing.assert_allclose(convert(np.array([0.97]), "-", "-", convention="factor"), [0.97])
    with pytest.raises(UnitError, match="unknown controller convention 'ppm'"):
        convert(np.array([1.0]), "%", "-", convention="ppm")


def test_unit_errors_name_the_channel():
    with pytest.raises(UnitError, match=r"trip\.csv: MAP: unknown unit 'blorp'"):
        convert(np.array([1.0]), "blorp", "hPa", where="trip.csv: MAP")
    with pytest.raises(UnitError, match=r"cannot convert 'kg/h' to 'hPa'"):
        convert(np.array([1.0]), "kg/h", "hPa", where="trip.csv: MAP")


def test_spellings():
    assert normalize_unit("-") == normalize_unit("") == normalize_unit("1") == ""
    assert normalize_unit("kpa") == "kPa"  # as MegaLogViewer writes it
    assert normalize_unit("degC") == normalize_unit("°C") == "degC"


def test_headers_with_fahrenheit_split_into_name_and_unit():
    from o2diag.io.raw import header_parts
    from o2diag.io.units import normalize_unit

    assert header_parts("Coolant Temp (F)") == (("Coolant Temp",), "F")
    assert header_parts("Coolant Temp (° F)") == (("Coolant Temp",), "° F")
    assert header_parts("Throttle Pos (DK)") == (("Throttle Pos",), "DK")
    # a count in parentheses (COBB's cylinders cut) is dimensionless: "Fuel Cut" finds it
    assert header_parts("Fuel Cut (cylinders)") == (("Fuel Cut",), "cylinders")
    assert normalize_unit("cylinders") == ""
    # text in parentheses that is neither a unit nor a count stays part of the name
    assert header_parts("Lambda (bank 2)") == ((), None)
    # gauge pressures are units, made absolute on loading
    assert header_parts("Boost (psig)") == (("Boost",), "psig")


def _raw_log(**columns):
    from o2diag.io.raw import RawChannel, RawLog

    t = np.arange(0.0, 10.0, 0.1)
    log = RawLog("synthetic.csv", "csv")
    for name, (values, unit) in columns.items():
        log.channels[name] = RawChannel(name, t, np.broadcast_to(values, t.shape).copy(), unit)
    return log


def test_a_unit_the_file_states_can_be_overridden():
    from o2diag.exceptions import ChannelError
    from o2diag.io.channelmap import channel_map_from_dict
    from o2diag.io.raw import build_recording

    raw = _raw_log(rpm=(2000.0, "rpm"), thr=(25.0, "V"))
    plain = {"channels": {"engine_speed": "rpm", "throttle": {"name": "thr", "unit": "%"}}}
    with pytest.raises(ChannelError, match="override_unit = true"):
        build_recording(raw, channel_map_from_dict(plain))
    plain["channels"]["throttle"]["override_unit"] = True
    rec = build_recording(raw, channel_map_from_dict(plain))
    assert rec.units["throttle"] == "%" and np.allclose(rec["throttle"], 25.0)
    assert any("instead of the file's 'V'" in n for n in rec.metadata["notes"])
    with pytest.raises(ParameterError, match="override_unit needs the unit"):
        channel_map_from_dict({"channels": {"throttle": {"name": "thr",
                                                         "override_unit": True}}})


def test_gauge_pressures_are_made_absolute():
    from o2diag.io.channelmap import channel_map_from_dict
    from o2diag.io.raw import build_recording

    raw = _raw_log(rpm=(2000.0, "rpm"), boost=(-5.0, "psi"), baro=(95.0, "kPa"),
                   mapg=(-30.0, "kPag"))
    cmap = channel_map_from_dict({"channels": {
        "engine_speed": "rpm", "manifold_pressure": {"name": "boost", "gauge": True},
        "ambient_pressure": "baro"}})
    rec = build_recording(raw, cmap)
    # -5 psi against the logged 950 hPa
    assert np.allclose(rec["manifold_pressure"], 950.0 - 5 * 68.947572932, atol=1e-6)
    assert any("logged ambient pressure" in n for n in rec.metadata["notes"])
    # a gauge unit (kPag) without an ambient channel: the standard atmosphere, said
    rec = build_recording(raw, channel_map_from_dict({"channels": {
        "engine_speed": "rpm", "manifold_pressure": "mapg"}}))
    assert np.allclose(rec["manifold_pressure"], 1013.25 - 300.0)
    assert any("standard atmosphere" in n for n in rec.metadata["notes"])
