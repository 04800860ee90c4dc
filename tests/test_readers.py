"""Reading foreign measurements: channel maps, units, time checks, gaps, rasters, errors."""

import numpy as np
import pytest

from o2diag.cli import main
from o2diag.exceptions import ChannelError, FileFormatError, ParameterError, UnitError
from o2diag.io import load_measurement, read_raw
from o2diag.io.channelmap import channel_map_from_dict, load_channel_map


def _two_raster_mf4(path, fast=0.01, slow=0.05, duration=20.0):
    from asammdf import MDF, Signal

    tf = np.arange(0, duration + 1e-9, fast)
    ts = np.arange(0, duration + 1e-9, slow)
    with MDF(version="4.10") as mdf:
        mdf.append([Signal(tf * 1.0, tf, name="rampA", unit="s"),
                    Signal(100.0 + 0 * tf, tf, name="nEng", unit="1/min"),
                    Signal(np.round(tf) % 2, tf, name="flag", unit="")])
        mdf.append([Signal(2.0 * ts + 1.0, ts, name="rampB", unit="kPa"),
                    Signal(np.sin(2 * np.pi * 0.2 * ts), ts, name="lamSnsUp", unit="-")])
        mdf.save(path, overwrite=True)
    return path


def test_mf4_with_two_rasters_resamples_a_ramp_exactly(tmp_path):
    path = _two_raster_mf4(tmp_path / "two.mf4")
    cmap = channel_map_from_dict({"channels": {
        "ramp_a": "rampA", "manifold_pressure": "rampB", "engine_speed": "nEng",
        "lambda_sensor": "lamSnsUp", "mode": {"name": "flag", "kind": "flag"}}})
    rec = load_measurement(path, cmap, raster=0.02)
    t = rec.time
    np.testing.assert_allclose(rec["ramp_a"], t, atol=1e-9)
    np.testing.assert_allclose(rec["manifold_pressure"], (2.0 * t + 1.0) * 10.0, atol=1e-7)
    assert rec.units["manifold_pressure"] == "hPa" and rec.units["engine_speed"] == "rpm"
    assert set(np.unique(rec["mode"])) <= {0.0, 1.0}
    # the slow channel is interpolated, the fast one anti-aliased; both on one raster
    assert rec.raster == 0.02 and len(rec.segments) == 1


@pytest.mark.parametrize("target", [0.1, 0.05])
def test_resampling_adds_no_delay(tmp_path, target):
    """A 10 ms signal resampled to 100 ms or 50 ms: shift against the true signal ≤ 1 ms."""
    from asammdf import MDF, Signal

    t = np.arange(0, 120.0 + 1e-9, 0.01)
    rng = np.random.default_rng(1)
    freqs, phases = rng.uniform(0.05, 1.0, 6), rng.uniform(0, 2 * np.pi, 6)

    def signal(tt):
        return np.sum([np.sin(2 * np.pi * f * tt + p) for f, p in zip(freqs, phases,
                                                                        strict=True)], axis=0)

    path = tmp_path / "fast.mf4"
    with MDF(version="4.10") as mdf:
        mdf.append([Signal(signal(t), t, name="x", unit="-"),
                    Signal(t.copy(), t, name="ref", unit="s")])
        mdf.save(path, overwrite=True)
    rec = load_measurement(path, raster=target)
    grid = rec.time
    inner = (grid > 5) & (grid < 115)
    err = rec["x"][inner] - signal(grid[inner])
    slope = (signal(grid[inner] + 1e-4) - signal(grid[inner] - 1e-4)) / 2e-4
    shift = -np.sum(err * slope) / np.sum(slope ** 2)  # x_res(t) ≈ x(t − shift)
    assert abs(shift) < 1e-3
    np.testing.assert_allclose(rec["ref"][inner], grid[inner], atol=1e-9)


def test_channels_resampled_together_are_each_resampled_alone():
    # the channels of a segment are filtered as one block: no channel may leak into another,
    # and a channel with NaN (bridged, then restored) or none at all keeps its own samples
    from o2diag.io.resample import resample_continuous, resample_recording
    from o2diag.recording import Recording

    t = np.arange(0, 30.0, 0.01)
    rng = np.random.default_rng(3)
    chans = {"lambda_sensor": 1 + 0.05 * np.sign(np.sin(2 * np.pi * 0.7 * t)),
             "engine_speed": 2000 + 300 * np.sin(t) + rng.standard_normal(t.size),
             "maf": 40 + 0.2 * t, "throttle": np.full(t.size, np.nan)}
    chans["maf"][1000:1040] = np.nan
    rec = Recording.from_arrays(t, chans, {k: "-" for k in chans})
    out = resample_recording(rec, 0.1)
    for name, values in chans.items():
        alone = resample_continuous(t, values, out.time, 0.1)
        np.testing.assert_array_equal(out[name], alone, err_msg=name)
    assert np.isnan(out["maf"][(out.time > 10.0) & (out.time < 10.4)]).all()
    assert np.isnan(out["throttle"]).all() and np.isfinite(out["engine_speed"]).all()


def test_csv_delimiter_decimal_units_and_gaps(tmp_path):
    path = tmp_path / "export.csv"
    t = np.r_[np.arange(0, 10, 0.1), np.arange(20, 30, 0.1)]
    lines = ["Zeit;nMot;pSaug;lam", "s;U/min;mbar;-"]
    lines += [f"{a:.1f};{2000 + a:.1f};{900 + a:.2f};1,0".replace(".", ",") for a in t]
    path.write_text("\ufeff" + "\r\n".join(lines) + "\r\n", encoding="utf-8")
    cmap = channel_map_from_dict({"channels": {"engine_speed": "nMot",
                                               "manifold_pressure": "pSaug",
                                               "lambda_sensor": "lam"}})
    rec = load_measurement(path, cmap, raster=0.1)
    assert len(rec.segments) == 2  # the 10 s logging gap splits, never interpolated across
    assert rec.metadata["time_checks"]["gaps"] == [[pytest.approx(9.9), pytest.approx(20.0)]]
    np.testing.assert_allclose(rec["engine_speed"], 2000 + rec.time, atol=1e-9)
    np.testing.assert_allclose(rec["manifold_pressure"], 900 + rec.time, atol=1e-9)
    # the same values with another delimiter and decimal mark load identically
    other = tmp_path / "export2.csv"
    lines2 = ["Zeit,nMot,pSaug,lam", "s,U/min,mbar,-"]
    lines2 += [f"{a:.1f},{2000 + a:.1f},{900 + a:.2f},1.0" for a in t]
    other.write_text("\n".join(lines2) + "\n")
    assert load_measurement(other, cmap, raster=0.1).segments[1].data["engine_speed"].tolist() \
        == rec.segments[1].data["engine_speed"].tolist()


def test_duplicate_time_stamps_dropped_rows_out_of_order_repaired_a_restart_refused(tmp_path):
    path = tmp_path / "dup.csv"
    path.write_text("time,x\n0,1\n0.1,2\n0.1,2\n0.2,3\n0.3,4\n0.4,5\n")
    rec = load_measurement(path, raster=0.1)
    assert rec.metadata["time_checks"]["channels"]["x"]["duplicates"] == 1
    # two rows swapped in a log of 3000: put back in order, said once, the samples as logged
    t = 0.01 * np.arange(3000)
    rows = [(f"{a:.2f}", f"{1000 + a:.2f}", f"{2 * a:.2f}") for a in t]
    rows[2000], rows[2001] = rows[2001], rows[2000]
    swapped = tmp_path / "swapped.csv"
    swapped.write_text("time,rpm,x\n" + "".join(",".join(r) + "\n" for r in rows))
    rec = load_measurement(swapped, raster=0.01)
    np.testing.assert_allclose(rec["x"], 2 * rec.time, atol=1e-9)
    notes = [n for n in rec.metadata["notes"] if "out of time order" in n]
    assert len(notes) == 1 and "2 samples out of time order (at most 0.01 s back)" in notes[0]
    # a clock that restarts is no local reversal: refused, saying what it looks like
    back = tmp_path / "back.csv"
    back.write_text("time,x\n" + "".join(f"{a:.1f},1\n" for a in (*range(20), *range(20))))
    with pytest.raises(FileFormatError, match=r"back\.csv: x: time goes backwards at sample "
                                              r"20 \(19 s → 0 s.*restarted its clock"):
        load_measurement(back, raster=0.1)


def test_missing_channel_names_file_channel_and_three_closest(tmp_path):
    path = _two_raster_mf4(tmp_path / "two.mf4")
    cmap = channel_map_from_dict({"channels": {"lambda_sensor": "lamSnsUP1"}}, "map.toml")
    with pytest.raises(ChannelError) as err:
        load_measurement(path, cmap)
    msg = str(err.value)
    assert "two.mf4" in msg and "'lamSnsUP1'" in msg and "lambda_sensor" in msg
    assert "closest: 'lamSnsUp'" in msg and msg.count("'") >= 8


def test_unit_conflict_and_unknown_unit(tmp_path):
    path = tmp_path / "u.csv"
    path.write_text("time,p,q\ns,furlongs,kPa\n0,1,1\n0.1,2,2\n0.2,3,3\n0.3,4,4\n")
    with pytest.raises(UnitError, match=r"u\.csv: p: cannot convert 'furlongs' to 'hPa'"):
        load_measurement(path, channel_map_from_dict({"channels": {"manifold_pressure": "p"}}))
    with pytest.raises(ChannelError, match="the file gives unit 'kPa', the channel map 'bar'"):
        load_measurement(path, channel_map_from_dict(
            {"channels": {"manifold_pressure": {"name": "q", "unit": "bar"}}}))


def test_non_numeric_and_empty_files(tmp_path):
    text = tmp_path / "text.csv"
    text.write_text("time,mode\n0,auto\n0.1,auto\n0.2,manual\n")
    with pytest.raises(ChannelError, match=r"text\.csv: channel 'mode' for gear_mode is not"):
        load_measurement(text, channel_map_from_dict({"channels": {"gear_mode": "mode"}}))
    assert "column 'mode' is not numeric; skipped" in read_raw(text).notes
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(FileFormatError, match="empty file"):
        load_measurement(empty)
    comments = tmp_path / "comments.csv"
    comments.write_text("; exported by a logger\n# nothing else\n")
    with pytest.raises(FileFormatError, match=r"comments\.csv: only comment lines"):
        load_measurement(comments)
    head = tmp_path / "head.csv"
    head.write_text("time,x\n")
    with pytest.raises(FileFormatError, match="no data rows"):
        load_measurement(head)


def test_truncated_and_foreign_mlg(tmp_path, shared_dir):
    data = (shared_dir / "data/logs/speeduino_mx5_2020-08-16_long.mlg").read_bytes()
    cut = tmp_path / "cut.mlg"
    cut.write_bytes(data[:200_000])
    with pytest.raises(FileFormatError, match=r"cut\.mlg: truncated at byte 200000"):
        read_raw(cut)
    head = tmp_path / "head.mlg"
    head.write_bytes(data[:500])
    with pytest.raises(FileFormatError, match="truncated at byte 500"):
        read_raw(head)
    bad = tmp_path / "bad.mlg"
    bad.write_bytes(b"NOTMLG" + data[6:1000])
    with pytest.raises(FileFormatError, match="not an MLG file"):
        read_raw(bad)
    flipped = bytearray(data)
    flipped[5000] ^= 0xFF
    (tmp_path / "flip.mlg").write_bytes(bytes(flipped))
    with pytest.raises(FileFormatError, match="checksum error in record"):
        read_raw(tmp_path / "flip.mlg")


def test_channel_map_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[channels]\nengine_speed = 3\n")
    with pytest.raises(ParameterError, match=r"bad\.toml: \[channels\] engine_speed: expected"):
        load_channel_map(bad)
    bad.write_text("[channels\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_channel_map(bad)
    bad.write_text('[channels]\nlambda_controller = { name = "Gego", convention = "x" }\n')
    with pytest.raises(ParameterError, match="convention 'x' must be one of"):
        load_channel_map(bad)
    bad.write_text('[channel]\nx = "y"\n')
    with pytest.raises(ParameterError, match=r"unknown table\(s\) \['channel'\]"):
        load_channel_map(bad)


def test_cli_inspect_errors_exit_2(tmp_path, capsys):
    path = _two_raster_mf4(tmp_path / "two.mf4")
    cmap = tmp_path / "m.toml"
    cmap.write_text('[channels]\nlambda_sensor = "lamSns"\n')
    assert main(["inspect", str(path), "--channels", str(cmap)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "closest: 'lamSnsUp'" in err
    empty = tmp_path / "e.csv"
    empty.write_text("")
    assert main(["inspect", str(empty)]) == 2
    assert "empty file" in capsys.readouterr().err


def test_own_files_load_exactly_and_inspect_finds_disturbance(tmp_path, capsys):
    from dataclasses import replace

    from o2diag.io import write_recording
    from o2diag.sim import SensorParams, simulate

    rec = simulate("wltc", sensor=replace(SensorParams(), disturbance_amplitude=0.005),
                   random_state=4)
    path = tmp_path / "w.mf4"
    write_recording(rec, path)
    assert load_measurement(path).equals(rec)
    assert main(["inspect", str(path), "--raster", "0.1", "--json", "--workdir",
                 str(tmp_path / "wd"), "--plots", str(tmp_path / "plots")]) == 0
    import json

    result = json.loads(capsys.readouterr().out)[0]
    lines = result["lines"]
    assert lines and abs(lines[0]["frequency"] - 2.45) < 0.05
    assert lines[0]["moves_with_operating_point"] is False
    assert result["pca"]["table"][-1][0] == "explained %"
    assert (tmp_path / "wd" / "inspect.json").exists()
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {
        "w_spectrum.png", "w_pca_explained.png", "w_pca_loadings.png"}


def test_mdf3_file(tmp_path):
    from asammdf import MDF, Signal

    t = np.arange(0, 10, 0.02)
    path = tmp_path / "old.mdf"
    with MDF(version="3.30") as mdf:
        mdf.append([Signal(1500 + 10 * t, t, name="N", unit="U/min"),
                    Signal(np.full(t.size, 14.7), t, name="AFR", unit="AFR")])
        mdf.save(path, overwrite=True)
    cmap = channel_map_from_dict({"channels": {"engine_speed": "N", "lambda_sensor": "AFR"}})
    rec = load_measurement(path, cmap, raster=0.1)
    np.testing.assert_allclose(rec["engine_speed"], 1500 + 10 * rec.time, atol=1e-6)
    np.testing.assert_allclose(rec["lambda_sensor"], 1.0)


def test_a_binary_file_named_as_a_text_log_is_named_for_what_it_is(tmp_path):
    from o2diag.io import write_recording
    from o2diag.recording import Recording

    t = np.arange(0, 5, 0.1)
    rec = Recording.from_arrays(t, {"lambda_sensor": np.ones(t.size)}, {"lambda_sensor": "-"})
    mf4 = write_recording(rec, tmp_path / "trip.mf4")
    parquet = write_recording(rec, tmp_path / "trip.parquet")
    for source, what, suffix in ((mf4, "an MDF measurement", ".mf4"),
                                 (parquet, "a Parquet file", ".parquet")):
        for text in (".csv", ".msl"):
            renamed = tmp_path / f"renamed{text}"
            renamed.write_bytes(source.read_bytes())
            with pytest.raises(FileFormatError, match=f"{what}, not a text log: rename it "
                                                      f"to renamed{suffix}"):
                read_raw(renamed)
    (tmp_path / "blob.csv").write_bytes(b"time,x\n0,1\n\0\0\x01garbage")
    with pytest.raises(FileFormatError, match="a binary file"):
        read_raw(tmp_path / "blob.csv")
    (tmp_path / "wide.csv").write_bytes("time,x\n0,1\n".encode("utf-16"))
    with pytest.raises(FileFormatError, match="UTF-16"):
        read_raw(tmp_path / "wide.csv")


@pytest.mark.parametrize("layout", ["plain", "units_row", "decimal_comma", "ragged"])
def test_csv_numbers_from_the_c_parser_equal_the_cell_by_cell_reading(tmp_path, monkeypatch,
                                                                      layout):
    """The C parser's columns are the same floats as reading each cell with float(); text
    columns, blank cells, short rows, a unit row and a decimal comma read alike."""
    import pandas as pd

    from o2diag.io.foreign import read_raw_csv

    rng = np.random.default_rng(3)
    values = rng.standard_normal((200, 3)) * [1e-3, 10.0, 1e5]
    rows = [f"{0.05 * i:.2f},{a!r},{b:.6g},{c:.3f},{'on' if i % 7 else 'off'},"
            f"{'' if i % 5 else 1.5}" for i, (a, b, c) in enumerate(values.tolist())]
    header = "time,a,b,c,mode,sparse"
    lines = [header, *rows]
    if layout == "units_row":
        lines.insert(1, "s,V,kPa,rpm,,%")
    if layout == "decimal_comma":
        lines = [ln.replace(",", ";").replace(".", ",") for ln in lines]
    if layout == "ragged":
        lines[10] = lines[10].rsplit(",", 2)[0]  # a row with two cells fewer
        lines[20] = lines[20] + ",9"  # one cell more than the header
    path = tmp_path / f"{layout}.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    fast = read_raw_csv(path)

    def refuse(*args, **kwargs):
        raise ValueError("cell by cell")

    monkeypatch.setattr(pd, "read_csv", refuse)
    slow = read_raw_csv(path)
    assert fast.channels.keys() == slow.channels.keys() and fast.notes == slow.notes
    assert fast.non_numeric == slow.non_numeric == {"mode"}
    for name, ch in fast.channels.items():
        other = slow.channels[name]
        assert np.array_equal(ch.time, other.time)
        assert np.array_equal(ch.values, other.values, equal_nan=True), name
        assert (ch.unit, ch.held) == (other.unit, other.held)
    assert fast.channels["a"].values[1] == values[1, 0]  # repr round trip, to the bit
