"""Readers under attack: a short fuzz campaign (the full one: benchmarks/fuzz_readers.py) and
validity-preserving variants that must load with the same values."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from o2diag.io import load_measurement
from o2diag.io.channelmap import channel_map_from_dict

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fuzz_readers


def test_short_fuzz_campaign_has_no_crash(tmp_path):
    result = fuzz_readers.run(cases=450, seed=7, folder=tmp_path)
    assert result["crashes"] == [], result["crashes"][:3]
    assert sum(result["outcomes"].values()) == 450
    assert result["outcomes"].get("Recording", 0) > 20  # not everything is refused
    assert result["slowest_case_s"] < fuzz_readers.CASE_SECONDS


def _csv(path, sep=";", decimal=",", bom=False, crlf=False, names=("Zeit", "nMot", "lamSns"),
         order=(0, 1, 2), encoding="utf-8"):
    t = np.arange(0, 5, 0.02)
    cols = [t, 1500 + 100 * np.sin(t), 1 + 0.01 * np.cos(3 * t)]
    units = ["s", "U/min", "-"]
    rows = [sep.join(names[i] for i in order), sep.join(units[i] for i in order)]
    for k in range(t.size):
        rows.append(sep.join(f"{cols[i][k]:.6f}".replace(".", decimal) for i in order))
    end = "\r\n" if crlf else "\n"
    path.write_bytes((("\ufeff" if bom else "") + end.join(rows) + end).encode(encoding))
    return path


@pytest.mark.parametrize("variant", [
    {}, {"sep": ",", "decimal": "."}, {"sep": "\t", "decimal": "."}, {"bom": True},
    {"crlf": True}, {"order": (0, 2, 1)}, {"names": ("Zeit", "nMot_ü", "λ_Sonde")},
    {"encoding": "latin-1", "names": ("Zeit", "nMot_ü", "lam_é")},
])
def test_valid_variants_load_with_the_same_values(tmp_path, variant):
    reference = load_measurement(_csv(tmp_path / "ref.csv"), _map(("Zeit", "nMot", "lamSns")),
                                 raster=0.02)
    names = variant.get("names", ("Zeit", "nMot", "lamSns"))
    rec = load_measurement(_csv(tmp_path / "v.csv", **variant), _map(names), raster=0.02)
    for c in ("engine_speed", "lambda_sensor"):
        np.testing.assert_allclose(rec[c], reference[c], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rec.time, reference.time)


def _map(names):
    return channel_map_from_dict({"options": {"time": names[0]},
                                  "channels": {"engine_speed": names[1],
                                               "lambda_sensor": names[2]}})
