"""Fault injection into recorded λ (a fault-simulation box on φ = 1/λ): exact delays, the
direction of asymmetric faults, the slow fault's effective time constant, and the log's own
raster, refresh and quantization kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from o2diag.cli import main
from o2diag.exceptions import ParameterError
from o2diag.prep.inject import inject_fault, lambda_quantum, refresh_mask
from o2diag.recording import Recording, Segment
from o2diag.sim import Fault


def _steps(raster=0.01, tau=0.075):
    """λ stepping lean (1 → 2) at 2 s and back rich at 6 s, through a first-order lag of
    τ on φ, as a healthy sensor answers."""
    t = np.arange(0, 10, raster)
    phi_gas = np.where((t >= 2) & (t < 6), 0.5, 1.0)
    a = 1 - np.exp(-raster / tau)
    phi = np.empty_like(phi_gas)
    s = 1.0
    for i, x in enumerate(phi_gas):
        s += a * (x - s)
        phi[i] = s
    return Recording([Segment(t, {"lambda_sensor": 1 / phi})], {"lambda_sensor": "-"},
                     {}, raster)


def _crossing(t, x, level, rising):
    idx = np.flatnonzero(x >= level if rising else x <= level)
    return t[idx[0]]


def test_delays_are_exact_and_asymmetric_ones_act_on_one_direction():
    rec = _steps()
    t, lam = rec.time, rec["lambda_sensor"]
    up = _crossing(t, lam, 1.5, True)
    down = _crossing(t[t > 6], lam[t > 6], 1.5, False)
    sym = inject_fault(rec, Fault("symmetric_delay", 0.3))["lambda_sensor"]
    assert _crossing(t, sym, 1.5, True) - up == pytest.approx(0.3, abs=0.011)
    assert _crossing(t[t > 6], sym[t > 6], 1.5, False) - down == pytest.approx(0.3, abs=0.011)
    l2r = inject_fault(rec, Fault("lean_to_rich_delay", 0.3))["lambda_sensor"]
    assert _crossing(t, l2r, 1.5, True) == pytest.approx(up, abs=1e-9)  # the rise on time
    assert _crossing(t[t > 6], l2r[t > 6], 1.5, False) - down == pytest.approx(0.3, abs=0.011)
    r2l = inject_fault(rec, Fault("rich_to_lean_delay", 0.3))["lambda_sensor"]
    assert _crossing(t, r2l, 1.5, True) - up == pytest.approx(0.3, abs=0.011)
    assert _crossing(t[t > 6], r2l[t > 6], 1.5, False) == pytest.approx(down, abs=1e-9)


def test_slow_fault_makes_the_effective_time_constant_about_k_tau_nominal():
    tau = 0.075
    rec = _steps(tau=tau)
    t = rec.time
    for k in (3.0, 5.0):
        phi = 1 / inject_fault(rec, Fault("symmetric_slow", k), tau_nominal=tau)[
            "lambda_sensor"]
        # φ falls from 1 to 0.5 at 2 s: 63 % of the way is reached after ≈ k·τ
        t63 = _crossing(t, phi, 1 - 0.632 * 0.5, False) - 2.0
        assert t63 == pytest.approx(k * tau, rel=0.2), (k, t63)
    r2l = 1 / inject_fault(rec, Fault("rich_to_lean_slow", 3.0), tau_nominal=tau)[
        "lambda_sensor"]
    healthy = 1 / rec["lambda_sensor"]
    after = t > 6
    np.testing.assert_allclose(r2l[after], healthy[after], atol=1e-12)  # rich step untouched
    assert not np.allclose(r2l[~after], healthy[~after])


def test_the_logs_quantization_and_refresh_are_kept():
    raster = 0.04
    rec = _steps(raster=raster)
    q = 0.115 / 14.7
    lam = np.round(rec["lambda_sensor"] / q) * q
    lam[1::2] = lam[0:lam.size - 1:2][:lam[1::2].size]  # refreshed every second frame
    logged = Recording([Segment(rec.time, {"lambda_sensor": lam})], rec.units, {}, raster)
    assert lambda_quantum(lam)[0] == pytest.approx(q, rel=1e-9)
    assert refresh_mask(lam)[::2].all() and not refresh_mask(lam)[1::2].any()
    out = inject_fault(logged, Fault("symmetric_delay", 0.25))["lambda_sensor"]
    ratio = out / q
    np.testing.assert_allclose(ratio, np.round(ratio), atol=1e-6)
    np.testing.assert_array_equal(out[1::2], out[0:out.size - 1:2][:out[1::2].size])
    assert out.max() <= lam.max() and out.min() >= lam.min()  # the logged clamps hold


def test_injection_refuses_what_a_box_cannot_do():
    rec = _steps()
    with pytest.raises(ParameterError, match="within 1 … 50"):
        inject_fault(rec, Fault("symmetric_slow", 0.5))
    with pytest.raises(ParameterError, match="tau_nominal"):
        inject_fault(rec, Fault("symmetric_slow", 2.0), tau_nominal=0.0)
    other = Recording([Segment(rec.time, {"x": rec.time})], {"x": "-"}, {}, rec.raster)
    with pytest.raises(ParameterError, match="no lambda_sensor"):
        inject_fault(other, Fault("symmetric_delay", 0.1))


def test_inject_command_writes_copies_and_labels(tmp_path, capsys):
    from o2diag.io import read_recording
    from o2diag.jobs import read_labels
    from o2diag.sim import simulate

    log = tmp_path / "trip.csv"
    from o2diag.io import write_recording

    write_recording(simulate("nedc", raster=0.05, random_state=2), log)
    out = tmp_path / "parts"
    assert main(["inject", str(log), "--fault", "lean_to_rich_delay:0.3", "--fault",
                 "rich_to_lean_slow:3", "-o", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [f["pattern"] for f in result["files"]] == ["lean_to_rich_delay", "rich_to_lean_slow"]
    labels = read_labels(out / "labels.csv")
    assert [(p.name, lab.fault, lab.severity) for p, lab in labels] == [
        ("trip.lean_to_rich_delay_0.3.mf4", "lean_to_rich_delay", 0.3),
        ("trip.rich_to_lean_slow_3.mf4", "rich_to_lean_slow", 3.0)]
    copy = read_recording(out / "trip.lean_to_rich_delay_0.3.mf4")
    assert copy.raster == pytest.approx(0.05)  # the log's raster
    assert copy.metadata["injected"]["pattern"] == "lean_to_rich_delay"
    assert main(["inject", str(log), "--fault", "slowish:2", "-o", str(out)]) == 2
    assert "unknown fault pattern" in capsys.readouterr().err
