"""Fault injection into recorded λ (a fault-simulation box on φ = 1/λ): exact delays, the
direction of asymmetric faults, the slow fault's effective time constant, and the log's own
raster, refresh and quantization kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from o2diag.cli import main
from o2diag.exceptions import ParameterError
from o2diag.faults.box import (
    faulted_phi,
    faulted_phi_rows,
    inject_fault,
    lambda_quantum,
    refresh_mask,
)
from o2diag.recording import Recording, Segment
from o2diag.sim import Fault


def _sensor(phi_gas, raster, tau):
    """φ as a sensor with a first-order lag of τ on φ reads the gas's ``phi_gas``."""
    a = 1 - np.exp(-raster / tau)
    phi = np.empty_like(phi_gas)
    s = 1.0
    for i, x in enumerate(phi_gas):
        s += a * (x - s)
        phi[i] = s
    return phi


def _steps(raster=0.01, tau=0.075):
    """λ stepping lean (1 → 2) at 2 s and back rich at 6 s, through a first-order lag of
    τ on φ, as a healthy sensor answers."""
    t = np.arange(0, 10, raster)
    phi = _sensor(np.where((t >= 2) & (t < 6), 0.5, 1.0), raster, tau)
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
    for k in (1.5, 3.0, 5.0):
        phi = 1 / inject_fault(rec, Fault("symmetric_slow", k), tau_nominal=tau)[
            "lambda_sensor"]
        # φ falls from 1 to 0.5 at 2 s and rises back at 6 s: through the sensor's lag and
        # the box's, 63 % of the way is reached after about k·τ (within a sample here)
        t63 = _crossing(t, phi, 1 - 0.632 * 0.5, False) - 2.0
        assert t63 == pytest.approx(k * tau, abs=0.011), (k, t63)
        back = _crossing(t[t > 6], phi[t > 6], 0.5 + 0.632 * 0.5, True) - 6.0
        assert back == pytest.approx(k * tau, abs=0.011), (k, back)
    r2l = 1 / inject_fault(rec, Fault("rich_to_lean_slow", 3.0), tau_nominal=tau)[
        "lambda_sensor"]
    healthy = 1 / rec["lambda_sensor"]
    after = t > 6
    np.testing.assert_allclose(r2l[after], healthy[after], atol=1e-12)  # rich step untouched
    assert not np.allclose(r2l[~after], healthy[~after])


def _cut_off(tau, raster=0.02, clamp=1.38):
    """A fuel cut-off from 1 s to 4 s (the gas goes to air, φ 0) read by a sensor of
    first-order τ on φ and logged clamped at λ ``clamp``, as a production ECU logs it."""
    t = np.arange(0, 6, raster)
    phi = _sensor(np.where((t >= 1) & (t < 4), 0.0, 1.0), raster, tau)
    lam = np.minimum(1 / np.maximum(phi, 1e-12), clamp)
    return Recording([Segment(t, {"lambda_sensor": lam})], {"lambda_sensor": "-"}, {}, raster)


@pytest.mark.parametrize("pattern", ["symmetric_slow", "rich_to_lean_slow",
                                     "lean_to_rich_slow"])
def test_a_slowed_answer_crosses_the_clamp_as_a_slow_sensor_does(pattern):
    # the box filters the sensor's φ before the ECU clamps it: a slow sensor's answer
    # reaches the clamp later and leaves it later, it does not creep up to it and leave it
    # at once (as a lag on the clamped reading would)
    tau, k, clamp = 0.05, 3.0, 1.38
    healthy, truth = _cut_off(tau), _cut_off(k * tau)
    out = inject_fault(healthy, Fault(pattern, k), tau_nominal=tau)["lambda_sensor"]
    assert out.max() == pytest.approx(clamp)
    t = healthy.time

    def hit(lam):  # first sample at the clamp after the cut-off starts
        return _crossing(t[t >= 1], lam[t >= 1], clamp - 1e-9, True)

    def leave(lam):  # first sample below it after the cut-off ends
        return _crossing(t[t >= 4], lam[t >= 4], clamp - 1e-9, False)

    lam_h, lam_k = healthy["lambda_sensor"], truth["lambda_sensor"]
    assert hit(lam_k) - hit(lam_h) > 0.02 and leave(lam_k) - leave(lam_h) > 0.1
    # within a sample of where the slow sensor crosses the clamp (the box's lag in cascade
    # with the sensor's own starts a little late)
    if pattern != "lean_to_rich_slow":  # the slowed rise reaches the clamp when a slow one does
        assert hit(out) == pytest.approx(hit(lam_k), abs=0.021)
    else:
        assert hit(out) == pytest.approx(hit(lam_h), abs=1e-9)
    if pattern != "rich_to_lean_slow":  # and leaves it when a slow one does
        assert leave(out) == pytest.approx(leave(lam_k), abs=0.021)
    else:
        assert leave(out) == pytest.approx(leave(lam_h), abs=1e-9)


def test_a_reading_that_only_touches_its_maximum_is_not_continued():
    from o2diag.faults.box import lean_clamp

    t = np.arange(0, 2, 0.02)
    lam = np.round((1.2 + 0.05 * np.sin(2 * np.pi * 3 * t)) / 0.01) * 0.01  # quantized
    assert np.isnan(lean_clamp(lam, 0.01))  # its maximum recurs on a few samples at a time
    rec = Recording([Segment(t, {"lambda_sensor": lam})], {"lambda_sensor": "-"}, {}, 0.02)
    assert inject_fault(rec, Fault("symmetric_slow", 3.0))["lambda_sensor"].max() <= lam.max()
    assert inject_fault(rec, Fault("symmetric_slow", 3.0)).metadata["injected"][
        "lean_clamp"] is None
    assert inject_fault(_cut_off(0.05), Fault("symmetric_slow", 3.0)).metadata["injected"][
        "lean_clamp"] == pytest.approx(1.38)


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


@pytest.mark.parametrize("pattern", ["symmetric_delay", "lean_to_rich_delay",
                                     "rich_to_lean_delay", "symmetric_slow",
                                     "lean_to_rich_slow", "rich_to_lean_slow"])
def test_the_box_at_many_severities_is_the_box_at_each(pattern):
    # a grid search filters one stretch for every severity at once: each row must be, sample
    # for sample, what one call at that severity gives (a NaN gap included), for one shared
    # stretch and for a stretch per row
    rng = np.random.default_rng(5)
    time = 0.1 * np.arange(400)
    phi = 1.0 + 0.05 * np.sign(np.sin(2 * np.pi * time / 3.1)) + 0.01 * rng.standard_normal(400)
    phi[50:53] = np.nan
    grid = np.array([0.0, 0.02, 0.3, 0.77]) if pattern.endswith("delay") \
        else np.array([1.0, 1.5, 3.0, 7.25])
    rows = faulted_phi_rows(phi, time, 0.1, pattern, grid, 0.08)
    for i, v in enumerate(grid):
        one = faulted_phi(phi, time, 0.1, pattern, float(v), 0.08)
        np.testing.assert_array_equal(rows[i], one)
    stacked = np.stack([phi, phi[::-1], 1.0 + 0.5 * (phi - 1.0), phi])
    per_row = faulted_phi_rows(stacked, time, 0.1, pattern, grid, 0.08)
    for i, v in enumerate(grid):
        np.testing.assert_array_equal(per_row[i],
                                      faulted_phi(stacked[i], time, 0.1, pattern, float(v), 0.08))
    assert not np.array_equal(rows[0], rows[-1])  # the severities do act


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
    # the simulator's reading holds λ 2 through its fuel cut-offs: the box saw that clamp
    assert [f["lean_clamp"] for f in result["files"]] == [pytest.approx(2.0)] * 2
    assert main(["inject", str(log), "--fault", "slowish:2", "-o", str(out)]) == 2
    assert "unknown fault pattern" in capsys.readouterr().err


def test_calibration_copies_fault_the_models_own_output_channel():
    """A bank-2 model's copies get the fault on lambda_sensor_b2, bank 1 stays as logged."""
    import numpy as np

    from o2diag.jobs.injection import injected_copy
    from o2diag.monitor.config import MonitorConfig
    from o2diag.recording import Recording
    from o2diag.sim import Fault, simulate

    rec = simulate("nedc", raster=0.02, random_state=0)
    segs = [type(s)(s.time, {**s.data, "lambda_sensor_b2": s.data["lambda_sensor"].copy()})
            for s in rec.segments]
    two = Recording(segs, {**rec.units, "lambda_sensor_b2": "-"}, rec.metadata, rec.raster)
    copy, label = injected_copy(two, Fault("symmetric_delay", 0.3), MonitorConfig(),
                                "lambda_sensor_b2")
    assert label == "symmetric_delay:0.3"
    assert np.array_equal(copy["lambda_sensor"], two["lambda_sensor"])
    assert not np.allclose(copy["lambda_sensor_b2"], two["lambda_sensor_b2"])
