import hashlib
import os

import numpy as np
import pytest

from o2diag._files import TMP_MARKER, atomic_path, clean_stale_temporaries
from o2diag.conventions import CANONICAL_CHANNELS
from o2diag.exceptions import FileFormatError
from o2diag.io import read_recording, write_recording
from o2diag.recording import Recording
from o2diag.sim import simulate

EXTS = ["mf4", "csv", "parquet"]


@pytest.fixture(scope="module")
def two_segments() -> Recording:
    rec = simulate("steady_map", raster=0.05, random_state=5)
    seg = rec.segments[0]
    n = seg.n_samples
    t = np.r_[seg.time[: n // 2], seg.time[n // 2 + 20:]]
    data = {c: np.r_[v[: n // 2], v[n // 2 + 20:]] for c, v in seg.data.items()}
    data["lambda_sensor"][7] = np.nan  # a missing value survives too
    data["torque"][8] = -0.0
    data["maf"][9] = 1e-300
    return Recording.from_arrays(t, data, rec.units, rec.metadata, rec.raster)


@pytest.mark.parametrize("ext", EXTS)
def test_round_trip_exact(tmp_path, two_segments, ext):
    path = tmp_path / f"trip.{ext}"
    write_recording(two_segments, path)
    back = read_recording(path)
    assert len(back.segments) == 2
    assert back.equals(two_segments)
    assert back.units["manifold_pressure"] == "hPa"
    assert back.metadata["cycle"] == "steady_map"
    assert back.origin == str(path)


@pytest.mark.parametrize("ext", EXTS)
def test_same_recording_same_bytes(tmp_path, two_segments, ext):
    a, b = tmp_path / f"a.{ext}", tmp_path / f"b.{ext}"
    write_recording(two_segments, a)
    write_recording(two_segments, b)
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()


def test_asammdf_sees_every_canonical_channel_with_unit(tmp_path, two_segments):
    from asammdf import MDF

    path = tmp_path / "t.mf4"
    write_recording(two_segments, path)
    with MDF(str(path)) as mdf:
        for spec in CANONICAL_CHANNELS:
            sig = mdf.get(spec.name, group=0)
            assert sig.unit == spec.unit, spec.name
            assert sig.samples.size == two_segments.segments[0].n_samples


def test_failed_write_keeps_previous_file(tmp_path, two_segments, monkeypatch):
    path = tmp_path / "trip.parquet"
    write_recording(two_segments, path)
    before = path.read_bytes()
    import pyarrow.parquet as pq

    def broken(table, where, **kw):
        with open(where, "wb") as fh:
            fh.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(FileFormatError, match="disk full"):
        write_recording(two_segments, path)
    assert path.read_bytes() == before
    assert not [p for p in os.listdir(tmp_path) if TMP_MARKER in p]


def test_stale_temporaries_are_cleaned(tmp_path):
    stale = tmp_path / f".trip{TMP_MARKER}999999999-1.mf4"
    stale.write_bytes(b"left by a killed run")
    mine = tmp_path / f".x{TMP_MARKER}{os.getpid()}-1.csv"
    mine.write_bytes(b"in progress")
    assert clean_stale_temporaries(tmp_path) == [stale]
    assert mine.exists()
    with atomic_path(tmp_path / "new.csv") as tmp:
        tmp.write_text("x")
    assert (tmp_path / "new.csv").read_text() == "x"


def test_unknown_extension_and_missing_file(tmp_path, two_segments):
    with pytest.raises(FileFormatError, match=r"unknown file type '\.xlsx'"):
        write_recording(two_segments, tmp_path / "t.xlsx")
    with pytest.raises(FileFormatError, match="no such file"):
        read_recording(tmp_path / "nothing.mf4")
    with pytest.raises(FileFormatError, match="does not exist"):
        write_recording(two_segments, tmp_path / "no" / "dir" / "t.csv")


def test_csv_layout_header_then_units(tmp_path, two_segments):
    path = tmp_path / "t.csv"
    write_recording(two_segments, path)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# o2diag ")
    assert lines[1].split(",")[:3] == ["time", "vehicle_speed", "engine_speed"]
    assert lines[2].split(",")[:3] == ["s", "km/h", "rpm"]


def test_damaged_files_raise_typed_errors(tmp_path):
    bad = tmp_path / "bad.mf4"
    bad.write_bytes(b"MDF     4.10" + b"\0" * 50)
    with pytest.raises(FileFormatError, match=r"bad\.mf4"):
        read_recording(bad)
    bad_pq = tmp_path / "bad.parquet"
    bad_pq.write_bytes(b"PAR1garbage")
    with pytest.raises(FileFormatError, match=r"bad\.parquet"):
        read_recording(bad_pq)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(FileFormatError, match="empty file"):
        read_recording(empty)
    text = tmp_path / "text.csv"
    text.write_text("time,x\ns,-\n0,1\n0.1,abc\n")
    with pytest.raises(FileFormatError, match="non-numeric"):
        read_recording(text)


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_a_killed_write_leaves_the_previous_file(tmp_path, sig):
    """A child process rewrites a large file over and over; killed mid-write, the target
    still holds the previous complete file, the leftover temporary carries the marker, and
    the next write cleans it."""
    import signal
    import subprocess
    import sys
    import time

    target = tmp_path / "big.parquet"
    target.write_bytes(b"previous complete file")
    child = subprocess.Popen([sys.executable, "-c", f"""
import numpy as np
from o2diag._files import write_text
big = "x" * 50_000_000
while True:
    write_text({str(target)!r}, big)
"""])
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(f".*{TMP_MARKER}*")):
            assert time.monotonic() < deadline, "the child never started writing"
            assert child.poll() is None
            time.sleep(0.005)
        child.send_signal(getattr(signal, sig))
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    data = target.read_bytes()
    assert data == b"previous complete file" or len(data) == 50_000_000  # never half-written
    left = list(tmp_path.glob(f".*{TMP_MARKER}*"))
    if left:  # a killed writer leaves its temporary, recognisably named
        assert all(TMP_MARKER in p.name for p in left)
    with atomic_path(tmp_path / "next.csv") as tmp:
        tmp.write_text("x")
    assert not list(tmp_path.glob(f".*{TMP_MARKER}*"))  # cleaned by the next write


def _segfault(path):
    import os
    import signal

    os.kill(os.getpid(), signal.SIGSEGV)


def _hostile_ok(path):
    return {"path": path}


def test_mdf_decoding_is_isolated_from_crashes(tmp_path):
    """A decoder that crashes on a damaged file costs a typed error, not the process."""
    from o2diag.io.mdf import decode_isolated

    with pytest.raises(FileFormatError, match="decoder crashed on this file"):
        decode_isolated(_segfault, tmp_path / "bad.mf4")
    assert decode_isolated(_hostile_ok, tmp_path / "x.mf4") == {"path": str(tmp_path / "x.mf4")}


def test_one_read_gives_the_lambda_channels_own_step(tmp_path):
    from o2diag.io import load_measurements
    from o2diag.io.channelmap import channel_map_from_dict

    # λ logged every 80 ms, engine speed every 20 ms, in one CSV with blank cells between
    lines = ["time,rpm,lam"]
    for i in range(500):
        lam = f"{1 + 0.01 * np.sin(i / 9):.4f}" if i % 4 == 0 else ""
        lines.append(f"{0.02 * i:.2f},{1500 + i},{lam}")
    path = tmp_path / "mixed.csv"
    path.write_text("\n".join(lines) + "\n")
    cmap = channel_map_from_dict({"channels": {"engine_speed": "rpm", "lambda_sensor": "lam"}})
    model, fine, own = load_measurements(path, (0.1, 0.02), cmap, native="lambda_sensor")
    assert (model.raster, fine.raster, own.raster) == (0.1, 0.02, 0.08)
    # on its own step the λ samples are the logged ones
    assert own["lambda_sensor"][:5] == pytest.approx([1 + 0.01 * np.sin(4 * k / 9)
                                                      for k in range(5)], abs=1e-4)
    # an o2diag file is its own step
    written = write_recording(own, tmp_path / "own.mf4")
    assert load_measurements(written, (0.02,), native="lambda_sensor")[1].raster == 0.08
