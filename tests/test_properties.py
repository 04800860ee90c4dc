"""Property-based checks (hypothesis) of the readers and writers: any bytes end in a
Recording or a typed error naming the file; any finite recording round-trips exactly."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from o2diag.exceptions import O2DiagError
from o2diag.io import load_measurement, read_recording, write_recording
from o2diag.recording import Recording

_SETTINGS = settings(max_examples=60, deadline=None,
                     suppress_health_check=[HealthCheck.function_scoped_fixture])


@_SETTINGS
@given(data=st.binary(max_size=600), ext=st.sampled_from([".csv", ".msl", ".mlg"]),
       prefix=st.sampled_from([b"", b"Time\tRPM\tLambda\n", b"MLVLG\x00\x00\x01",
                               b"t;nMot;lam\ns;1/min;-\n"]))
def test_any_bytes_load_or_raise_a_typed_error(data, ext, prefix):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"case{ext}"
        path.write_bytes(prefix + data)
        try:
            rec = load_measurement(path)
        except O2DiagError as exc:
            assert path.name in str(exc)
        else:
            assert rec.n_samples >= 3


@_SETTINGS
@given(values=arrays(np.float64, st.integers(3, 40),
                     elements=st.floats(-1e9, 1e9, allow_nan=False, allow_infinity=False)),
       raster=st.sampled_from([0.01, 0.02, 0.1]), ext=st.sampled_from([".csv", ".parquet"]))
def test_finite_recordings_round_trip_exactly(values, raster, ext):
    t = np.arange(values.size) * raster
    rec = Recording.from_arrays(t, {"lambda_sensor": values, "engine_speed": values * 2},
                                {"lambda_sensor": "-", "engine_speed": "rpm"})
    with tempfile.TemporaryDirectory() as tmp:
        path = write_recording(rec, Path(tmp) / f"r{ext}")
        back = read_recording(path)
    assert back.equals(rec)
