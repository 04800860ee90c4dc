"""The rise-share test (:mod:`o2diag.monitor.asymmetry`): which way a sensor is slow, read
from how its reading moves in closed loop, on synthetic limit cycles and the shared BMW log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from o2diag.faults import Fault
from o2diag.faults.box import inject_fault, inject_must_pass
from o2diag.monitor import MonitorConfig
from o2diag.monitor.asymmetry import RiseShareTest, rise_share
from o2diag.recording import Recording, Segment

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CONFIG = MonitorConfig()
UNITS = {"lambda_sensor": "-", "fuel_cut": "-", "engine_speed": "rpm", "lambda_setpoint": "-"}


def _closed_loop(seed: int, minutes: float = 5.0, raster: float = 0.05) -> Recording:
    """A reading in closed loop: the gas's λ wanders about the set point (a limit cycle of
    drifting period and amplitude, plus mixture noise) and the sensor follows it with
    τ_nom; a short fuel cut-off in the middle."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 60.0 * minutes, raster)
    period = 1.2 + 0.4 * np.sin(2 * np.pi * t / rng.uniform(40, 90))
    gas = 1.0 + rng.uniform(0.015, 0.03) * np.sin(2 * np.pi * np.cumsum(raster / period))
    gas += np.convolve(rng.normal(0.0, 0.01, t.size), np.ones(4) / 4, "same")
    a = 1.0 - np.exp(-raster / CONFIG.tau_nominal)
    phi = np.empty_like(t)
    s = 1.0 / gas[0]
    for i, g in enumerate(1.0 / gas):
        s += a * (g - s)
        phi[i] = s
    lam = 1.0 / phi
    cut = (t > 100.0) & (t < 106.0)
    lam = np.where(cut, 1.6, lam)
    data = {"lambda_sensor": lam, "fuel_cut": cut.astype(float),
            "engine_speed": np.full(t.size, 2000.0)}
    return Recording([Segment(t, data)], UNITS, {}, raster)


def test_the_rise_share_tells_a_one_sided_lag_from_a_delay_and_a_two_sided_lag():
    rec = _closed_loop(1)
    base = rise_share(rec, CONFIG)
    assert base is not None and abs(base.share - 0.5) < 0.03
    shares = {p: rise_share(inject_fault(rec, Fault(p, s)), CONFIG).share  # type: ignore[union-attr]
              for p, s in (("lean_to_rich_slow", 3.0), ("rich_to_lean_slow", 3.0),
                           ("symmetric_slow", 3.0), ("lean_to_rich_delay", 0.3),
                           ("symmetric_delay", 0.3))}
    # a lean-to-rich lag (φ rising) stretches the rises, a rich-to-lean one the falls
    assert shares["lean_to_rich_slow"] > base.share + 0.05
    assert shares["rich_to_lean_slow"] < base.share - 0.05
    # dead times and a lag in both directions leave the share where it was
    for p in ("symmetric_slow", "lean_to_rich_delay", "symmetric_delay"):
        assert abs(shares[p] - base.share) < 0.015, p
    # the trip measures on itself what a worst-acceptable and a must-detect part would do
    for d, moved in (("lean_to_rich", shares["lean_to_rich_slow"]),
                     ("rich_to_lean", shares["rich_to_lean_slow"])):
        assert 0 < base.pass_shift[d] < base.detect_shift[d]
        assert base.detect_shift[d] == pytest.approx(abs(moved - base.share), abs=1e-12)
    # the cut-off and the seconds after it are no closed loop
    assert base.steps < 0.98 * (rec.segments[0].n_samples - 1)


def test_the_rise_share_test_fails_a_one_sided_slow_trip_and_passes_in_specification():
    healthy = [rise_share(_closed_loop(seed), CONFIG) for seed in range(10, 16)]
    test = RiseShareTest.fit(healthy, CONFIG)
    assert test.trips == 6 and abs(test.centre - 0.5) < 0.02
    assert test.informative("lean_to_rich") and test.informative("rich_to_lean")
    for seed in range(20, 24):
        rec = _closed_loop(seed)
        assert not any(test.decide(rise_share(rec, CONFIG)).values()), seed
        # a worst-acceptable part (k_pass in one direction, or ΔT_pass with k_pass in both)
        for part in (inject_fault(rec, Fault("lean_to_rich_slow", CONFIG.must_pass_factor)),
                     inject_fault(rec, Fault("rich_to_lean_slow", CONFIG.must_pass_factor)),
                     inject_must_pass(rec, CONFIG.must_pass_delay, CONFIG.must_pass_factor)):
            assert not any(test.decide(rise_share(part, CONFIG)).values()), seed
        for d in ("lean_to_rich", "rich_to_lean"):
            slow = rise_share(inject_fault(rec, Fault(f"{d}_slow", 3.0)), CONFIG)
            assert test.decide(slow) == {"rich_to_lean": d == "rich_to_lean",
                                         "lean_to_rich": d == "lean_to_rich"}, seed
            assert test.slower(slow) == d
        late = rise_share(inject_fault(rec, Fault("symmetric_delay", 0.3)), CONFIG)
        assert not any(test.decide(late).values()) and test.slower(late) is None
    # the stored test decides as the fitted one
    again = RiseShareTest.from_dict(test.to_dict())
    assert again == test
    # too few healthy trips: no test, said why
    with pytest.raises(Exception, match="at least 3"):
        RiseShareTest.fit(healthy[:2], CONFIG)


def test_a_found_fault_is_named_slow_by_a_share_nearer_a_lag_than_no_lag():
    """Naming a fault found otherwise asks lag in that direction (μ1) or none (a dead time:
    0), not pass or fail: the BMW log's piece 2 with a rich-to-lean k = 3 part read 0.054
    toward rich-to-lean, with μ0 0.018 and μ1 0.091 (below their middle, 0.0545)."""
    from o2diag.monitor.asymmetry import RiseShare

    levels = {"rich_to_lean": 0.018, "lean_to_rich": 0.018}
    test = RiseShareTest(0.482, 0.04, 0.01, levels,
                         {"rich_to_lean": 0.091, "lean_to_rich": 0.091}, 3.89, 8, 3)
    assert test.informative("rich_to_lean") and 2 * test.sd(8) < 0.054

    def share(rises: int) -> RiseShare:
        return RiseShare((rises,) * 8, (1000 - rises,) * 8, levels, levels)

    assert test.deviation(share(428), "rich_to_lean") == pytest.approx(0.054)
    assert not any(test.decide(share(428)).values())
    assert test.slower(share(428)) == "rich_to_lean"
    assert test.slower(share(536)) == "lean_to_rich"
    # within 2σ of the centre (a dead time, or a worst-acceptable lag at μ0): no name
    assert test.slower(share(452)) is None and test.slower(share(500)) is None


def test_a_reading_that_hardly_moves_in_closed_loop_gives_no_share():
    rec = _closed_loop(3, minutes=0.1)  # 120 samples
    assert rise_share(rec, CONFIG) is None
    rich = _closed_loop(4)  # the set point far from λ 1: no closed loop near stoichiometry
    seg = rich.segments[0]
    setpoint = np.full(seg.n_samples, 0.8)
    rich = Recording([Segment(seg.time, {**seg.data, "lambda_setpoint": setpoint})], UNITS,
                     {}, rich.raster)
    assert rise_share(rich, CONFIG) is None


def test_the_bmw_logs_pieces_show_which_way_an_injected_slow_part_is_slow(shared_dir):
    """The shared production-ECU log (12.7 Hz, quantized): the test learned on three of its
    300 s pieces passes the other two as logged and with a delay or a worst-acceptable part
    injected, and fails a one-sided k = 3 part in its own direction."""
    from o2diag.io.channelmap import as_channel_map
    from o2diag.jobs.reading import load_trips
    from o2diag.prep.trips import TripRule

    log = shared_dir / "data/logs/bmw_n55_mhd_2020-02-25_drive_13hz.csv"
    cmap = as_channel_map(EXAMPLES / "bmw_mhd.toml")
    parts = [recs[-1] for _, recs in load_trips(log, cmap, (1 / 12.7,), TripRule(length=300),
                                                native="lambda_sensor")]
    assert len(parts) == 5
    test = RiseShareTest.fit([rise_share(r, CONFIG) for r in parts[0::2]], CONFIG)
    assert test.informative("lean_to_rich") and test.informative("rich_to_lean")
    for rec in parts[1::2]:
        for copy in (rec, inject_fault(rec, Fault("symmetric_delay", 0.3)),
                     inject_fault(rec, Fault("lean_to_rich_delay", 0.3)),
                     inject_must_pass(rec, CONFIG.must_pass_delay, CONFIG.must_pass_factor)):
            assert not any(test.decide(rise_share(copy, CONFIG)).values())
        slow = rise_share(inject_fault(rec, Fault("lean_to_rich_slow", 3.0)), CONFIG)
        assert test.decide(slow) == {"rich_to_lean": False, "lean_to_rich": True}
        fast = rise_share(inject_fault(rec, Fault("rich_to_lean_slow", 3.0)), CONFIG)
        assert not test.decide(fast)["lean_to_rich"]
        # a rich-to-lean lag found otherwise is named by the share, the delays are not
        assert test.slower(fast) == "rich_to_lean" and test.slower(slow) == "lean_to_rich"
        for p in ("symmetric_delay", "rich_to_lean_delay", "lean_to_rich_delay"):
            assert test.slower(rise_share(inject_fault(rec, Fault(p, 0.3)), CONFIG)) is None


def test_the_combined_rule_finds_and_names_a_one_sided_slow_part_on_the_bmw_log(shared_dir,
                                                                                tmp_path):
    """The user guide's walk-through on the shared BMW log, calibrated with injected parts on
    every other 300 s piece: a lean-to-rich k = 3 part injected into the others, which the
    cut-off answers pass (its extra lag hides in the exhaust's own second of answer), is
    found by the rise share and named. The pieces as logged raise no alarm, but they are
    ``not_evaluated``, not ``ok``: the calibration finds too few of its own must-detect copies
    (the delays hide in the answers' lag too), so a pass there is no evidence."""
    from o2diag.io import write_recording
    from o2diag.io.channelmap import as_channel_map
    from o2diag.jobs import calibrate_model, diagnose_files, train_model
    from o2diag.jobs.injection import inject_files
    from o2diag.jobs.reading import load_trips
    from o2diag.prep.trips import TripRule

    log = shared_dir / "data/logs/bmw_n55_mhd_2020-02-25_drive_13hz.csv"
    cmap = as_channel_map(EXAMPLES / "bmw_mhd.toml")
    train_model([log], tmp_path / "model.o2m", channel_map=cmap, epochs=5)
    files = [write_recording(rec, tmp_path / f"piece{trip.index}.mf4")
             for trip, (rec,) in load_trips(log, cmap, (1 / 12.7,), TripRule(length=300))]
    res = calibrate_model(tmp_path / "model.o2m", files[0::2], output=tmp_path / "cal.o2m",
                          inject=True)
    share = res["thresholds"]["combined"]["asymmetry"]
    assert share["trips"] == 3 and all(share["informative"].values())
    power = res["held_out"]["combined"]["capability"]
    assert all(p["found"] < 0.9 * p["n"] for p in power.values()), power
    healthy = diagnose_files(tmp_path / "cal.o2m", files[1::2])
    assert [d["verdict"] for d in healthy] == ["not_evaluated", "not_evaluated"]
    for d in healthy:
        assert "must-detect copies" in d["reason"] and "no evidence" in d["reason"]
        assert not any(v["capable"] for v in d["directions"].values())
        assert not any(v["state"] == "fault" for v in d["directions"].values())
    inj = inject_files(files[1::2], [Fault("lean_to_rich_slow", 3.0)], tmp_path / "inj")
    slow = diagnose_files(tmp_path / "cal.o2m", [tmp_path / "inj" / f["file"]
                                                 for f in inj["files"]])
    for d in slow:
        assert d["verdict"] == "fault" and d["pattern"] == "lean_to_rich_slow", d["reason"]
        assert "rise share" in d["reason"]
        assert d["directions"]["lean_to_rich"]["source"] == "asymmetry"
        rs = d["rise_share"]["directions"]["lean_to_rich"]
        assert rs["failed"] and rs["deviation"] > rs["boundary"]


def test_a_gap_splits_the_count_but_not_the_share():
    """Two segments (a logger pause) count as the one recording less the step across the
    gap; blocks run on over the gap in closed-loop time."""
    rec = _closed_loop(6)
    seg = rec.segments[0]
    half = seg.n_samples // 2
    parts = [Segment(seg.time[s] + pause, {k: v[s] for k, v in seg.data.items()})
             for s, pause in ((slice(0, half), 0.0), (slice(half, None), 10.0))]
    split = Recording(parts, UNITS, {}, rec.raster)
    one, two = rise_share(rec, CONFIG), rise_share(split, CONFIG)
    assert one is not None and two is not None
    assert one.steps - two.steps in (0, 1)
    assert two.share == pytest.approx(one.share, abs=1e-3)
    assert len(two.rises) == len(one.rises)
