"""The loggers tuners and OEMs use, each written here in its own layout (header, unit rows,
sections, time base, binary descriptors) from one synthetic drive with an overrun fuel
cut-off, read through the channel map ``o2diag map`` proposes: the right units, conventions
and flags, with nothing written by hand."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from o2diag.io import read_raw
from o2diag.io.channelmap import channel_map_from_dict
from o2diag.io.proposal import propose_channel_map
from o2diag.io.raw import build_recording

T = np.round(np.arange(0.0, 60.0, 0.1), 3)
CUT = ((T >= 30.0) & (T < 36.0)) | ((T >= 45.0) & (T < 50.0))  # two overrun cut-offs [s]
RPM = np.where(T < 10, 800.0, 2500.0) - np.where(CUT, 150.0 * (T % 15.0), 0.0)
LAMBDA = np.where(CUT, 16.0, 1.0 + 0.02 * np.sin(2 * np.pi * T / 1.3))
AFR = LAMBDA * 14.7
STFT = 3.0 * np.sin(2 * np.pi * T / 1.7)   # [%], 0 = no correction
COOLANT_F = 140.0 + 50.0 * T / 60.0        # [°F]
COOLANT_C = (COOLANT_F - 32.0) / 1.8
MAP_KPA = np.where(CUT, 25.0, np.where(T < 10, 35.0, 60.0 + 20 * np.sin(T / 5)))
BOOST_PSI = (MAP_KPA - 101.325) / 6.894757  # a gauge against the standard atmosphere
PW = np.where(CUT, 0.77, 2.5 + 0.3 * np.sin(T))  # [ms], the injector's offset time in a cut
TPS = np.where(CUT, 0.0, np.where(T < 10, 1.5, 18.0 + 5 * np.sin(T / 3)))
SPEED_KMH = np.where(T < 10, 0.0, 60.0)


def _csv(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _rows(*columns: np.ndarray, fmt: str = "{:.4f}") -> list[str]:
    return [",".join(fmt.format(c[i]) for c in columns) for i in range(T.size)]


def _load(*paths: Path):
    raws = [read_raw(p) for p in paths]
    proposal = propose_channel_map(raws)
    cmap = channel_map_from_dict(proposal.to_dict(), "proposed")
    return proposal, raws[0], build_recording(raws[0], cmap)


def _at(rec, channel: str, t: float) -> float:
    """The channel at ``t`` s after the log's first sample."""
    return float(rec[channel][np.argmin(np.abs(rec.time - rec.time[0] - t))])


def _drive_checks(rec, proposal, cut_from: str = "flag") -> None:
    assert abs(_at(rec, "engine_speed", 20.0) - 2500.0) < 1.0
    assert abs(_at(rec, "lambda_sensor", 33.0) - 16.0) < 0.05
    assert abs(_at(rec, "lambda_sensor", 20.0) - LAMBDA[200]) < 0.01  # raster phase
    if "coolant_temperature" in proposal.choices:
        assert abs(_at(rec, "coolant_temperature", 30.0) - COOLANT_C[300]) < 0.05
    from o2diag.recording import fuel_cut_source

    cut, t = rec["fuel_cut"] > 0.5, rec.time - rec.time[0]
    assert cut[(t > 31) & (t < 35)].all()
    assert cut[(t > 46) & (t < 49)].all()
    assert not cut[(t > 15) & (t < 29)].any()
    assert fuel_cut_source(rec) == cut_from


def test_cobb_accessport(tmp_path):
    """COBB Accessport: units in the headers' parentheses (F for °F, psi gauge boost), the
    fuel cut as a count of cylinders, the logger's version as the last header cell."""
    header = ("Time (sec),AF Correction 1 (%),AF Sens 1 Ratio (AFR),Boost (psi),"
              "Coolant Temp (F),Engine Speed (RPM),Fuel Cut (cylinders),Throttle Pos (%),"
              "Vehicle Speed (mph),AP Info:[AP3-SUB-004 v1.7.4.0-17367][2021 USDM WRX 6MT]")
    rows = _rows(T, STFT, AFR, BOOST_PSI, COOLANT_F, RPM, np.where(CUT, 4.0, 0.0), TPS,
                 SPEED_KMH / 1.609344)
    rows[0] += ",[Reflash: 20G_stage1]"
    rows[1:] = [r + "," for r in rows[1:]]
    proposal, raw, rec = _load(_csv(tmp_path / "cobb.csv", [header, *rows]))
    assert raw.logger.startswith("COBB Accessport") and "AP3-SUB-004" in raw.logger
    assert proposal.choices["fuel_cut"].on == (4.0,)  # every cylinder cut
    assert proposal.choices["lambda_controller"].convention == "fuel_trim_percent"
    assert proposal.choices["manifold_pressure"].gauge
    _drive_checks(rec, proposal)
    # boost (gauge, psi) made absolute with the standard atmosphere: MAP in hPa
    assert abs(_at(rec, "manifold_pressure", 20.0) - 10 * MAP_KPA[200]) < 0.5
    assert abs(_at(rec, "vehicle_speed", 20.0) - 60.0) < 0.01
    assert any("standard atmosphere" in n for n in rec.metadata["notes"])


def test_hp_tuners_vcm_scanner(tmp_path):
    """HP Tuners VCM Scanner's CSV export: sections, a row of channel ids, names and units
    under [Channel Information], the samples under [Channel Data], time as Offset."""
    names = ["Offset", "Engine RPM", "Vehicle Speed", "Equivalence Ratio Commanded",
             "Wideband EQ Ratio", "Short Term Fuel Trim Bank 1", "Engine Coolant Temp",
             "Manifold Absolute Pressure", "Throttle Position", "DFCO Active"]
    lines = ["HP Tuners CSV Export Version 5.0", "", "[Log Information]",
             "Creation Time,2024-05-01 10:00:00", "Vehicle,2016 Chevrolet Camaro SS", "",
             "[Channel Information]", ",".join(["0"] + [str(12 + i) for i in range(9)]),
             ",".join(names), "s,rpm,mph,λ,λ,%,°F,kPa,%,", "", "[Channel Data]",
             *_rows(T, RPM, SPEED_KMH / 1.609344, np.ones_like(T), LAMBDA, STFT, COOLANT_F,
                    MAP_KPA, TPS, CUT.astype(float))]
    proposal, raw, rec = _load(_csv(tmp_path / "hpt.csv", lines))
    assert "HP Tuners" in raw.logger
    assert proposal.choices["lambda_sensor"].column == "Wideband EQ Ratio"
    assert proposal.choices["lambda_setpoint"].column == "Equivalence Ratio Commanded"
    _drive_checks(rec, proposal)
    assert abs(_at(rec, "manifold_pressure", 20.0) - 10 * MAP_KPA[200]) < 0.01
    assert rec.time[0] == pytest.approx(0.0)


def test_evoscan(tmp_path):
    """EvoScan (Mitsubishi MUT): date and time text columns, LogEntrySeconds the time,
    no units; the cut-off from the injector pulse width at its floor."""
    header = ("LogID,LogEntryDate,LogEntryTime,LogEntrySeconds,LogNotes,RPM,WideBand AFR,"
              "STFT,ECT,TPS,MAP,IPW")
    rows = [f"{i},2024-05-01,10:00:{T[i]:06.3f},{T[i] + 12.5:.3f},,{RPM[i]:.0f},"
            f"{AFR[i]:.3f},{STFT[i]:.2f},{COOLANT_C[i]:.2f},{TPS[i]:.2f},{MAP_KPA[i]:.2f},"
            f"{PW[i]:.3f}" for i in range(T.size)]
    proposal, raw, rec = _load(_csv(tmp_path / "evoscan.csv", [header, *rows]))
    assert raw.logger == "EvoScan"
    assert rec.time[0] == pytest.approx(12.5)  # LogEntrySeconds, not LogID
    assert proposal.choices["lambda_sensor"].unit == "AFR"  # unitless 14.7: an AFR
    assert proposal.choices["injector_pulse_width"].column == "IPW"
    _drive_checks(rec, proposal, cut_from="injector_pulse_width")


def test_romraider_time_in_milliseconds(tmp_path):
    """RomRaider Logger: a Time column counting milliseconds without a unit."""
    header = ("Time,Engine Speed (rpm),A/F Sensor #1 (AFR),A/F Correction #1 (%),"
              "Coolant Temperature (C),Throttle Opening Angle (%),"
              "Manifold Absolute Pressure (psi),Fuel Injector #1 Pulse Width (ms)")
    rows = [f"{round(1000 * T[i]) + 654321},{RPM[i]:.0f},{AFR[i]:.2f},{STFT[i]:.2f},"
            f"{COOLANT_C[i]:.1f},{TPS[i]:.1f},{MAP_KPA[i] / 6.894757:.3f},{PW[i]:.3f}"
            for i in range(T.size)]
    proposal, raw, rec = _load(_csv(tmp_path / "romraider.csv", [header, *rows]))
    assert any("milliseconds" in n for n in raw.notes)
    assert rec.duration == pytest.approx(T[-1], abs=0.15)
    _drive_checks(rec, proposal, cut_from="injector_pulse_width")
    assert abs(_at(rec, "manifold_pressure", 20.0) - 10 * MAP_KPA[200]) < 3.0  # phase


@pytest.mark.parametrize("layout", ["ecutek", "hondata"])
def test_ecutek_and_hondata(tmp_path, layout):
    """EcuTek (units in the header, no space before the parenthesis) and Hondata FlashPro
    (a unit row under the header; λ in lambda, pulse width as Inj)."""
    if layout == "ecutek":
        lines = ["Time(s),Engine Speed(rpm),AFR Sensor 1(AFR),Fuel Trim Short Bank 1(%),"
                 "Coolant Temp(°C),Throttle Position(%),Manifold Pressure(kPa),"
                 "Injector Pulse Width(ms)",
                 *_rows(T, RPM, AFR, STFT, COOLANT_C, TPS, MAP_KPA, PW)]
    else:
        lines = ["Time,RPM,Speed,MAP,TPS,AF Ratio,S.Trim,ECT,Inj",
                 "s,rpm,km/h,kPa,%,Lambda,%,°C,ms",
                 *_rows(T, RPM, SPEED_KMH, MAP_KPA, TPS, LAMBDA, STFT, COOLANT_C, PW)]
    proposal, _, rec = _load(_csv(tmp_path / f"{layout}.csv", lines))
    assert proposal.choices["lambda_controller"].convention == "fuel_trim_percent"
    _drive_checks(rec, proposal, cut_from="injector_pulse_width")
    t = rec.time - rec.time[0]
    ctl = rec["lambda_controller"][(t > 15) & (t < 29)]
    assert np.allclose(ctl, 1 + STFT[(T > 15) & (T < 29)][:ctl.size] / 100, atol=0.002)


# --- MegaLogViewer binary logs (MLVLG v2), as rusEFI and current Speeduino write them ------

def _mlg_v2(path: Path, fields: list[tuple[int, str, str, float, float, np.ndarray]],
            markers: tuple[tuple[int, str], ...] = ()) -> Path:
    """An MLG v2 file: a 24-byte big-endian header, 89-byte field descriptors (type, name
    [34], units [10], display style, scale, transform, digits, category [34]), then data
    blocks (type 0, counter, a 16-bit time stamp, the record, a checksum byte: the sum of
    the record's bytes mod 256) and marker blocks (type 1, 50-byte text)."""
    widths = {0: "B", 1: "b", 2: "H", 3: "h", 4: "I", 5: "i", 6: "q", 7: "f", 10: "B",
              11: "H", 12: "I", 16: "B", 17: "H", 18: "I"}
    record_fmt = ">" + "".join(widths[f[0]] for f in fields)
    record_length = struct.calcsize(record_fmt)
    descriptors = b""
    for kind, name, unit, scale, transform, _ in fields:
        descriptors += struct.pack(">B34s10sBffb34s", kind, name.encode(), unit.encode(), 0,
                                   scale, transform, 2, b"Main")
    begin = 24 + len(descriptors)
    header = b"MLVLG\0" + struct.pack(">HIIIHH", 2, 1_700_000_000, begin, begin,
                                      record_length, len(fields))
    blocks = b""
    marks = dict(markers)
    for i in range(fields[0][5].size):
        if i in marks:
            blocks += struct.pack(">BBH50s", 1, i % 256, 0, marks[i].encode())
        values = []
        for kind, _, _, scale, transform, x in fields:
            raw = x[i] if kind == 7 else round(x[i] / scale - transform)
            values.append(raw)
        body = struct.pack(record_fmt, *values)
        blocks += struct.pack(">BBH", 0, i % 256, i % 65536) + body + bytes([sum(body) % 256])
    path.write_bytes(header + descriptors + blocks)
    return path


def _mlg_fields(extra: list[tuple[int, str, str, float, float, np.ndarray]]):
    return [(4, "Time", "sec", 0.001, 0.0, T), (2, "RPM", "rpm", 1.0, 0.0, RPM),
            (3, "CLT", "C", 0.01, 0.0, COOLANT_C), (3, "TPS", "%", 0.01, 0.0, TPS),
            (2, "MAP", "kPa", 1 / 30, 0.0, MAP_KPA), (2, "Lambda", "", 1e-3, 0.0, LAMBDA),
            *extra]


def test_rusefi_mlg(tmp_path):
    """rusEFI's SD-card log: MLG v2, a 32-bit bit field of status bits, the injection time
    falling to 0 in the cut."""
    status = np.where(CUT, 5, 1).astype(float)
    path = _mlg_v2(tmp_path / "rusefi.mlg", _mlg_fields([
        (12, "Status bits", "", 1.0, 0.0, status),
        (2, "fuel: Injection duration", "ms", 1 / 300, 0.0, np.where(CUT, 0.0, PW)),
        (3, "fuel: Short-term fuel trim", "%", 0.01, 0.0, STFT)]), ((10, "start"),))
    proposal, raw, rec = _load(path)
    assert raw.markers and raw.markers[0][1] == "start"
    assert np.array_equal(raw.channels["Status bits"].values, status)
    assert proposal.choices["injector_pulse_width"].column == "fuel: Injection duration"
    _drive_checks(rec, proposal, cut_from="injector_pulse_width")
    ctl = rec["lambda_controller"][(rec.time > 15) & (rec.time < 29)]
    assert np.allclose(ctl, 1 + STFT[(T > 15) & (T < 29)][:ctl.size] / 100, atol=2e-4)


def test_speeduino_2025_mlg_with_bit_field_types_16_to_18(tmp_path):
    """Current Speeduino firmware (2025.01) writes field types 16–18, which the published
    format does not list: read by the bit fields' sizes (1, 2, 4 bytes), with a note."""
    dfco = CUT.astype(float)
    path = _mlg_v2(tmp_path / "speeduino.mlg", _mlg_fields([
        (16, "DFCO", "", 1.0, 0.0, dfco), (17, "Engine", "bits", 1.0, 0.0, dfco * 64 + 9),
        (18, "Status3", "bits", 1.0, 0.0, np.full(T.size, 70000.0)),
        (2, "Gego", "%", 1.0, 0.0, 100 + np.round(STFT)), (2, "PW", "ms", 0.001, 0.0, PW)]))
    proposal, raw, rec = _load(path)
    assert any("field type 16" in n and "1-byte" in n for n in raw.notes)
    assert np.array_equal(raw.channels["Status3"].values, np.full(T.size, 70000.0))
    assert proposal.choices["fuel_cut"].column == "DFCO"
    assert proposal.choices["lambda_controller"].convention == "percent_neutral_100"
    _drive_checks(rec, proposal)


def test_mlg_type_that_does_not_add_up_is_named(tmp_path):
    from o2diag.exceptions import FileFormatError

    path = _mlg_v2(tmp_path / "odd.mlg", _mlg_fields([(16, "DFCO", "", 1.0, 0.0,
                                                         CUT.astype(float))]))
    data = bytearray(path.read_bytes())
    first = 24 + 6 * 89  # the DFCO descriptor's type byte
    data[first] = 21
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match=r"odd\.mlg: field 6 has unknown type 21"):
        read_raw(path)
