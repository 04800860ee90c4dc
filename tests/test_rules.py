"""Decision rules as units: the registry, the sequential test, the model-based rule and the
combined one on analyses whose statistics are known, thresholds placed by injected copies."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import norm

from o2diag.exceptions import ParameterError
from o2diag.monitor import RULES, Calibration, MonitorConfig, TripAnalysis, calibrate, diagnose
from o2diag.monitor.decision import SequentialTest, sequential
from o2diag.monitor.reference import AnswerWindow, ModelEstimate, ModelReference
from o2diag.monitor.residuals import ResidualTrace
from o2diag.monitor.rules import ModelRule, make_rule
from o2diag.monitor.thresholds import directional_thresholds

DIRS = ("rich_to_lean", "lean_to_rich")


def _trace() -> ResidualTrace:
    t = np.arange(0.0, 10.0, 0.1)
    z = np.zeros(t.size)
    return ResidualTrace(t, z.astype(np.int64), z + 1, z + 1, z, np.ones(t.size, bool))


def _estimates(delays: dict[str, list[float]], factors: dict[str, list[float]] | None,
               speed: float, form: str | None) -> list[ModelEstimate]:
    loss = {None: (1e-4, 1e-4), "delay": (0.5e-4, 0.8e-4), "slow": (0.8e-4, 0.5e-4)}[form]
    est = []
    for d in DIRS:
        for i, e in enumerate(delays[d]):
            k = (factors or {}).get(d, [1.0] * len(delays[d]))[i]
            est.append(ModelEstimate(i, d, 120.0 * i, 120.0 * (i + 1), e, k, 0.01, 0.1, 500,
                                     1e-4, *loss, speed))
    return est


def _trip(name: str, delays: dict[str, list[float]], factors: dict[str, list[float]] | None
          = None, speed: float = 1500.0, injected: str | None = None,
          form: str | None = None, joint: dict[str, list[float]] | None = None,
          joint_factors: dict[str, list[float]] | None = None) -> TripAnalysis:
    """A trip without fuel cut-offs whose model-based stretches read the given ΔT̂ and k̂;
    ``form`` (delay or slow) is the fit that leaves the smaller error; ``joint``,
    ``joint_factors``: the ΔT̂ and k̂ of both directions fitted together (default the same as
    each alone)."""
    return TripAnalysis(name=name, duration=1200.0, transitions=[], trace=_trace(),
                        steady=[], events=[], implausible=None, mixture_bias=None,
                        iumpr={"denominator": True}, fuel_cut_source=None,
                        model_estimates=_estimates(delays, factors, speed, form),
                        injected=injected,
                        joint_estimates=_estimates(joint or delays, joint_factors or factors,
                                                   speed, form))


def _healthy(n: int, seed: int = 0, stretches: int = 8) -> list[TripAnalysis]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        bias = rng.normal(0.0, 0.01)  # the model's trip-to-trip bias
        out.append(_trip(f"h{i}", {d: list(bias + rng.normal(0.0, 0.02, stretches))
                                   for d in DIRS},
                         {d: list(1.0 + np.abs(rng.normal(0.0, 0.1, stretches)))
                          for d in DIRS}))
    return out


def test_registry_builds_every_rule_and_refuses_others():
    from o2diag.monitor.rules import REGISTRY, rule_from_dict

    config = MonitorConfig()
    assert list(REGISTRY) == list(RULES)
    for name in RULES:
        assert make_rule(name, config).name == name
    with pytest.raises(ParameterError, match="not restored on its own"):
        rule_from_dict("combined", config, {})
    with pytest.raises(ParameterError, match="expected one of"):
        make_rule("nonsense", config)


def test_sequential_test_decides_on_few_clear_windows_and_not_on_ambiguous_ones():
    test = SequentialTest(mu0=0.05, mu1=0.30, sigma_within=0.05, sigma_between=0.0,
                          z_fail=3.0, z_pass=1.64)
    assert sequential({"e": [0.32, 0.31]}, {"e": test}, 2)[0].state == "fault"
    assert sequential({"e": [0.0, 0.01]}, {"e": test}, 2)[0].state == "pass"
    # ten windows midway between the levels, with a wide spread: neither
    broad = SequentialTest(0.05, 0.30, 0.2, 0.0, 3.0, 1.64)
    mid, _ = sequential({"e": [0.175] * 10}, {"e": broad}, 2)
    assert mid.state == "pending" and mid.evaluated == 10
    # a trip-to-trip part that does not shrink keeps a midway trip pending for ever
    wide = SequentialTest(0.05, 0.30, 0.05, 0.1, 3.0, 1.64)
    assert wide.boundary(1000) == pytest.approx(0.05 + 3.0 * np.sqrt(0.5 * np.pi * 0.05 ** 2
                                                                     / 1000 + 0.01))
    # a few wild windows do not move the running median
    assert sequential({"e": [0.0, 0.0, 0.9, 0.0, 0.0]}, {"e": test}, 2)[0].state == "pass"


def test_model_reference_follows_engine_speed():
    ests = []
    for i, n in enumerate(np.linspace(800, 3000, 12)):
        for d in DIRS:
            e = 0.02 + 0.1 * 1000 / n  # the model's bias grows at low flow
            ests.append(ModelEstimate(i, d, 0, 1, e, 1.0, 0.01, 0.1, 100, 1, 1, 1, float(n)))
    ref = ModelReference.fit(ests)
    a, b = ref.extra_delay["rich_to_lean"]
    assert a == pytest.approx(0.02, abs=1e-9) and b == pytest.approx(0.1, abs=1e-9)
    assert max(abs(w.extra_delay) for w in ref.windows(ests)) < 1e-9


def test_model_rule_finds_a_delay_passes_healthy_trips_and_round_trips():
    config = MonitorConfig()
    healthy = _healthy(12)
    rule = ModelRule(config).fit(healthy)
    assert rule.calibrated
    tests = rule.tests
    assert tests is not None
    # the boundary follows the stated false-alarm probability, less the rise-share test's
    # share, over 2 × 2 statistics, spent over every look: 6/(π² k²) of it at look k
    looks = rule.record["looks"]
    test = tests["rich_to_lean"]["extra_delay_s"]
    spent = config.false_alarm * (1 - config.asymmetry_share) / 4
    assert test.alpha == pytest.approx(spent)
    first = config.sequential_min_windows  # the spending starts at the first deciding look
    assert (test.first_look, test.looks) == (first, looks)
    span = looks - first + 1
    for k in (first, looks):  # within the calibration trips' looks: equal shares
        assert test.z_at(k) == pytest.approx(norm.isf(0.9 * spent / span))
    for k in (looks + 1, 10 * looks):  # beyond them, a falling share of the last tenth
        j = k - looks
        assert test.z_at(k) == pytest.approx(norm.isf(0.1 * spent * 6 / (np.pi ** 2 * j ** 2)))
    assert test.z_fail == pytest.approx(test.z_at(looks))
    # a stored test without the spending keeps its one z at every look
    old = SequentialTest.from_dict({k: v for k, v in test.to_dict().items()
                                    if k not in ("alpha", "first_look", "looks")})
    assert old.z_at(1) == old.z_at(100) == test.z_fail
    for a in _healthy(20, seed=7):
        assert not rule.decide(a).faults
    late = _trip("late", {"rich_to_lean": [0.31, 0.29, 0.30, 0.32, 0.3, 0.28],
                          "lean_to_rich": [0.0, 0.01, -0.01, 0.0, 0.02, 0.0]}, form="delay")
    decision = rule.decide(late)
    assert set(decision.faults) == {"rich_to_lean"}
    assert decision.directions["lean_to_rich"].maturity.state == "pass"
    # the model file's entry gives back a rule that decides the same
    cal = calibrate(healthy, config)
    back = Calibration.from_dict(cal.to_dict())
    d1, d2 = diagnose(late, cal, "model"), diagnose(late, back, "model")
    assert d1 == d2
    assert d1["verdict"] == "fault" and d1["pattern"] == "rich_to_lean_delay"
    assert "running median" in d1["reason"]
    assert d1["model_estimates"]["directions"]["rich_to_lean"]["extra_delay_s"] > 0.25
    assert d1["model_estimates"]["reference"] == "the healthy trips' own bias"


def test_a_calibration_from_before_the_mismatch_limit_keeps_every_sample():
    cal = calibrate(_healthy(6), MonitorConfig())
    data = cal.to_dict()
    assert Calibration.from_dict(data).config.model_mismatch_limit == 0.05
    del data["config"]["model_mismatch_limit"]
    assert Calibration.from_dict(data).config.model_mismatch_limit == float("inf")


def test_combined_rule_takes_the_model_where_no_cut_off_decides():
    healthy = _healthy(12)
    cal = calibrate(healthy, MonitorConfig())
    assert not cal.rule("transitions").calibrated  # no cut-offs anywhere
    slow = _trip("slow", {d: [0.0] * 6 for d in DIRS},
                 {"rich_to_lean": [1.0] * 6, "lean_to_rich": [3.2, 3.0, 2.9, 3.1, 3.3, 3.0]},
                 form="slow")
    d = diagnose(slow, cal, "combined")
    assert d["verdict"] == "fault" and d["pattern"] == "lean_to_rich_slow"
    assert d["directions"]["lean_to_rich"]["source"] == "model"
    assert diagnose(healthy[0], cal, "combined")["verdict"] == "ok"
    assert diagnose(slow, cal, "transitions")["verdict"] == "not_evaluated"
    # a trip with no stretch to estimate on (a short one that never warmed up) says that,
    # not that the cut-off rule lacks a calibration
    cold = _trip("cold", {d: [] for d in DIRS})
    d = diagnose(cold, cal, "combined")
    assert d["verdict"] == "not_evaluated"
    assert d["reason"].startswith("no stretch of the trip gives a model-based estimate")
    assert "engine warm" in d["reason"] and "fuel cut-off answer" in d["reason"]
    # the form comes from which fit explains the reading better, not from the sizes
    as_delay = _trip("slow_as_delay", {d: [0.0] * 6 for d in DIRS},
                     {"rich_to_lean": [1.0] * 6,
                      "lean_to_rich": [3.2, 3.0, 2.9, 3.1, 3.3, 3.0]}, form="delay")
    assert diagnose(as_delay, cal, "combined")["pattern"] == "lean_to_rich_delay"


def test_the_joint_fit_names_the_late_direction():
    """Each direction's own fit sees a one-direction delay in both (closed loop); the joint
    fit, calibrated on the same healthy trips, names the direction that is late."""
    healthy = _healthy(12)
    cal = calibrate(healthy, MonitorConfig())
    rule = cal.rules["model"]
    assert isinstance(rule, ModelRule) and rule.joint_isolation_values() is not None
    alone = {"rich_to_lean": [0.2, 0.21, 0.19, 0.2, 0.22, 0.2],
             "lean_to_rich": [0.31, 0.29, 0.30, 0.32, 0.3, 0.28]}
    joint = {"rich_to_lean": [0.01, 0.0, 0.02, -0.01, 0.0, 0.01],
             "lean_to_rich": [0.3, 0.28, 0.29, 0.31, 0.3, 0.27]}
    # the joint lag fit takes up the delay in both directions; the delay form names it
    lags = {"rich_to_lean": [2.4, 2.6, 2.5, 2.5, 2.3, 2.7], "lean_to_rich": [4.0] * 6}
    late = _trip("late", alone, form="delay", joint=joint, joint_factors=lags)
    d = diagnose(late, cal)
    assert d["verdict"] == "fault" and d["pattern"] == "lean_to_rich_delay"
    assert d["model_estimates"]["joint"]["rich_to_lean"]["extra_delay_s"] < 0.05
    # a grey-zone delay that crosses no limit of the joint fit: named by its strongest
    # direction, not by every direction that decided
    grey = _trip("grey", alone, form="delay",
                 joint={"rich_to_lean": [0.03] * 6, "lean_to_rich": [0.15] * 6})
    assert diagnose(grey, cal)["pattern"] == "lean_to_rich_delay"
    # each direction's own fit alone would have called it symmetric
    both = _trip("both", alone, form="delay")
    assert diagnose(both, cal)["pattern"] == "symmetric_delay"
    # the model file keeps the joint reference and limits
    back = Calibration.from_dict(cal.to_dict())
    assert diagnose(late, back) == d
    # a calibration without joint estimates (trips analysed before them) names as before
    old = [replace(a, joint_estimates=[]) for a in healthy]
    plain = calibrate(old, MonitorConfig())
    assert plain.rules["model"].joint_isolation_values() is None
    assert any("fitted together" in n for n in plain.thresholds["model"]["notes"])
    assert diagnose(late, plain)["pattern"] == "symmetric_delay"


def _windows(values: dict[str, list[float]], key: str = "e") -> list[AnswerWindow]:
    return [AnswerWindow(i, d, float(i), v if key == "e" else 0.0,
                         v if key == "f" else 1.0) for d in DIRS
            for i, v in enumerate(values[d])]


def test_injected_copies_place_thresholds_between_healthy_and_faulty():
    rng = np.random.default_rng(3)
    config = MonitorConfig()
    healthy = [_windows({d: list(rng.normal(0, 0.01, 8)) for d in DIRS}) for _ in range(10)]
    plain = directional_thresholds("x", healthy, config)
    # without injected parts the grey zone's middle floors the delay threshold
    assert plain["values"]["rich_to_lean"]["extra_delay_s"] == pytest.approx(0.175)
    assert plain["bound_by"]["rich_to_lean"]["extra_delay_s"] == "grey-zone middle"
    injected = [_windows({"rich_to_lean": list(0.25 + rng.normal(0, 0.01, 8)),
                          "lean_to_rich": list(rng.normal(0, 0.01, 8))}) for _ in range(4)]
    placed = directional_thresholds("x", healthy, config, injected, faulty_patterns=[
        "rich_to_lean_delay"] * 4)
    th = placed["values"]["rich_to_lean"]["extra_delay_s"]
    data = placed["isolation_values"]["rich_to_lean"]["extra_delay_s"]
    level = placed["injected_levels"]["rich_to_lean"]["extra_delay_s"]
    assert data < th < level and th == pytest.approx(0.5 * (data + level))
    assert placed["bound_by"]["rich_to_lean"]["extra_delay_s"] == "between healthy and injected"
    # the other direction saw no injected delay: the grey zone still floors it
    assert placed["bound_by"]["lean_to_rich"]["extra_delay_s"] == "grey-zone middle"


def test_a_fault_decided_on_an_earlier_look_is_still_named():
    from o2diag.monitor.isolation import pattern_of_directions

    cfg = MonitorConfig()
    late = [AnswerWindow(i, "rich_to_lean", float(i), 0.4, 1.1) for i in range(3)]
    assert pattern_of_directions(late, ["rich_to_lean"], cfg) == "rich_to_lean_delay"
    slow = [AnswerWindow(i, d, float(i), 0.02, 2.8, tau_scale=0.6)
            for i in range(3) for d in ("rich_to_lean", "lean_to_rich")]
    # f 2.8 where a must-detect sensor reads 1 + 2 · 0.6 = 2.2: slow, in both directions
    assert pattern_of_directions(slow, ["rich_to_lean", "lean_to_rich"], cfg) == \
        "symmetric_slow"
    assert pattern_of_directions(slow, [], cfg) is None
    # a symmetric slow part whose rich-to-lean direction reads beyond the must-pass part but
    # did not fault (the demo fleet's WLTC: f 1.59 against 1.87): symmetric where its own
    # test does not read it within specification, the faulted direction alone where it does
    half = [AnswerWindow(i, "lean_to_rich", float(i), 0.0, 1.87, tau_scale=0.6)
            for i in range(4)] + [AnswerWindow(i, "rich_to_lean", float(i), 0.0, 1.59,
                                               tau_scale=0.6) for i in range(4)]
    assert pattern_of_directions(half, ["lean_to_rich"], cfg) == "lean_to_rich_slow"
    assert pattern_of_directions(half, ["lean_to_rich"], cfg, set()) == "symmetric_slow"
    assert pattern_of_directions(half, ["lean_to_rich"], cfg, {"rich_to_lean"}) == \
        "lean_to_rich_slow"


def test_a_running_median_beyond_the_grey_zones_middle_never_passes():
    """μ1 is what the injected copies read; a real sensor whose lag has another shape can
    read less while lying clearly beyond the must-pass part. A running median that stays
    between the middle of μ0 and μ1 and μ1 does not pass once enough windows shrink sd
    (μ1 − z_pass·sd reaches it by 40 windows here, while the healthy tails still hold
    the fault boundary up): it fails as soon as the boundary comes down to the middle."""
    test = SequentialTest(1.2, 1.85, 0.3, 0.0, 4.4, 1.64, tail=(2.0,) * 40)
    assert test.mu1 - test.z_pass * test._sd(40) >= 1.75 > test.pass_level(40) == 1.525
    assert test.run([1.75] * 45) == ("fault", 40)
    # a healthy-looking median still passes as it did
    assert test.run([1.3] * 45)[0] == "pass"
    assert test.pass_level(1) == pytest.approx(1.85 - 1.64 * test._sd(1))


def test_a_statistic_that_cannot_close_fails_but_never_passes():
    """The transfer fleet's 50 ms car with a lag on λ and a λ 2 clamp: injected lean-to-rich
    slow copies read f 1.33 against the must-pass level 1.19, with σ_b 0.107 between trips.
    The pass level μ1 − z_pass·sd stays below 1.16 however many answers come, so f cannot
    tell an aged part reading 1.28 from a must-detect one: the direction stays undecided
    (no ok without evidence), while a reading beyond the boundary still fails on f alone; a
    test that can close keeps its grey zone."""
    from o2diag.monitor.decision import sequential

    e = SequentialTest(0.069, 0.276, 0.023, 0.021, 4.39, 1.64)
    f = SequentialTest(1.192, 1.333, 0.068, 0.107, 4.39, 1.64)
    assert e.closes and not f.closes
    assert max(f.pass_level(k) for k in range(1, 200)) < 1.16
    aged = {"extra_delay_s": [0.04] * 42, "tau_factor": [1.28] * 42}
    tests = {"extra_delay_s": e, "tau_factor": f}
    assert f.run(aged["tau_factor"]) == ("pending", None)
    mat, _ = sequential(aged, tests, 3)
    assert (mat.state, mat.decided_at) == ("pending", None)
    # e alone passes the same answers: it is f that cannot
    assert sequential({"extra_delay_s": aged["extra_delay_s"]}, {"extra_delay_s": e},
                      3)[0].state == "pass"
    # a reading beyond the boundary still fails, on f alone
    slow = {"extra_delay_s": [0.04] * 12, "tau_factor": [2.6] * 12}
    assert sequential(slow, tests, 3)[0].state == "fault"
    # a statistic that can close and stays in its grey zone keeps the trip undecided
    wide = SequentialTest(1.192, 1.9, 0.068, 0.107, 4.39, 1.64)
    assert wide.closes
    grey = {"extra_delay_s": [0.04] * 42, "tau_factor": [1.6] * 42}
    assert sequential(grey, {"extra_delay_s": e, "tau_factor": wide}, 3)[0].state == \
        "pending"


def test_the_copies_signatures_name_a_lag_that_reads_as_dead_time():
    """Where a logger samples an answer a few times, a lag reads partly as extra dead time:
    here a rich-to-lean k 3 copy reads e +0.10 s and f +0.25 where a ΔT 0.3 s copy reads
    e +0.30 s, and a must-detect sensor would read f +1 by the specification. By its
    severities alone (e / 0.3 s against f's share of that) a part reading like the slow
    copies is named a delay; by the form whose copies explain it better, slow. A late part
    is still a delay, and forms the copies cannot tell apart (a slow copy that only reads as
    a smaller delay) give no signature."""
    from o2diag.monitor.isolation import form_signatures, isolate

    cfg = MonitorConfig()
    rng = np.random.default_rng(0)

    def trip(e, f, n=6):
        return [AnswerWindow(i, "rich_to_lean", float(i), e + 0.03 * rng.standard_normal(),
                             f + 0.1 * rng.standard_normal(), tau_scale=0.5)
                for i in range(n)]

    healthy = [trip(0.0, 1.0) for _ in range(4)]
    patterns = ["rich_to_lean_delay", "symmetric_delay"] * 2 + \
        ["rich_to_lean_slow", "symmetric_slow"] * 2
    copies = [trip(0.30, 1.0) for _ in range(4)] + [trip(0.10, 1.25) for _ in range(4)]
    sig = form_signatures(healthy, copies, patterns)
    assert sig is not None and set(sig) == {"rich_to_lean"}
    limits = {"rich_to_lean": {"extra_delay_s": 0.08, "tau_factor": 2.0},
              "lean_to_rich": {"extra_delay_s": 0.08, "tau_factor": 2.0}}
    slow = [replace(w, extra_delay=0.11 + 0.01 * (i % 3), tau_factor=1.25 + 0.02 * (i % 2))
            for i, w in enumerate(trip(0.0, 1.0, 8))]
    assert isolate(slow, limits, cfg)[0] == "rich_to_lean_delay"
    assert isolate(slow, limits, cfg, signatures=sig)[0] == "rich_to_lean_slow"
    late = [replace(w, extra_delay=0.32, tau_factor=1.0 + 0.02 * (i % 2))
            for i, w in enumerate(slow)]
    assert isolate(late, limits, cfg, signatures=sig)[0] == "rich_to_lean_delay"
    parallel = [trip(0.30, 1.0) for _ in range(4)] + [trip(0.10, 1.0) for _ in range(4)]
    assert form_signatures(healthy, parallel, patterns) is None


def test_a_direction_its_own_test_reads_in_specification_is_not_named_for_a_noisy_statistic():
    """A one-direction delay on a log whose other direction's f reads high while healthy
    (the shared BMW log's piece 2: lean-to-rich f 1.54 where a must-detect sensor reads 1.26):
    by severity alone the healthy direction carries more than half the delay's score and the
    pattern would be symmetric; where that direction's own test reads it within
    specification, the pattern is the faulted direction's alone, and a direction that crosses
    its limit still counts."""
    from o2diag.monitor.decision import SequentialTest
    from o2diag.monitor.isolation import isolate

    cfg = MonitorConfig()
    late = [AnswerWindow(i, "rich_to_lean", float(i), 0.35, 0.96, tau_scale=0.13)
            for i in range(6)]
    high = [AnswerWindow(i, "lean_to_rich", float(i), 0.07, 1.55, tau_scale=0.13)
            for i in range(4)]
    limits = {"rich_to_lean": {"extra_delay_s": 0.21, "tau_factor": 2.6},
              "lean_to_rich": {"extra_delay_s": 0.20, "tau_factor": 2.6}}
    assert isolate(late + high, limits, cfg)[0] == "symmetric_delay"
    pattern, confidence = isolate(late + high, limits, cfg, in_specification={"lean_to_rich"})
    assert pattern == "rich_to_lean_delay" and confidence == 1.0
    # a direction read in specification whose own median crosses its limit still counts
    both = late + [replace(w, extra_delay=0.3) for w in high]
    assert isolate(both, limits, cfg, in_specification={"lean_to_rich"})[0] == \
        "symmetric_delay"
    # what its own test says: f 1.55 on four answers of a log whose trips scatter (σ_b 0.25)
    # is within a part in specification; on forty answers of a steady one it is not
    noisy = SequentialTest(1.3, 1.8, 0.3, 0.25, 4.4, 1.64)
    steady = SequentialTest(1.3, 1.8, 0.3, 0.02, 4.4, 1.64)
    assert not noisy.beyond_must_pass([1.55] * 4)
    assert steady.beyond_must_pass([1.55] * 40)


def test_the_must_pass_level_of_f_is_diluted_by_the_exhaust_as_the_must_detect_one():
    """Where the healthy answer's τ_ref is four times τ_nom (mixing, a cut-off ramped over
    cylinders), one unit of k − 1 adds s = 0.25 to f, for an aged sensor as for a slow one:
    the must-pass level is 1 + 0.5·s and the must-detect one 1 + 2·s above the centre, so an
    aged sensor at the specification's limit passes and a k = 3 one fails. (With the
    must-pass level left at 1.5, the must-detect level fell below it and no slow sensor on
    that car could fail.)"""
    from o2diag.monitor.thresholds import sequential_thresholds

    rng = np.random.default_rng(3)
    s = 0.25

    def trip(f_centre: float, n: int = 8) -> list[AnswerWindow]:
        return [AnswerWindow(i, d, float(i), float(rng.normal(0.0, 0.01)),
                             float(f_centre + rng.normal(0.0, 0.03)), tau_scale=s)
                for i in range(n) for d in DIRS]

    record = sequential_thresholds("transitions", [trip(1.0) for _ in range(6)],
                                   MonitorConfig())
    test = SequentialTest(**record["sequential"]["rich_to_lean"]["tau_factor"])
    assert test.mu0 == pytest.approx(1.0 + 0.5 * s, abs=0.02)
    assert test.mu1 == pytest.approx(1.0 + 2.0 * s, abs=0.02)
    assert not any("hardly more than the must-pass" in n for n in record["notes"])
    aged = [w.tau_factor for w in trip(1.0 + 0.5 * s, 12) if w.direction == "rich_to_lean"]
    slow = [w.tau_factor for w in trip(1.0 + 2.0 * s, 12) if w.direction == "rich_to_lean"]
    assert test.run(aged, first=2)[0] == "pass"
    assert test.run(slow, first=2)[0] == "fault"


def test_short_trips_do_not_read_as_a_spread_between_trips():
    """Trips of one car with the same centre, two long and five short, and a heavy-tailed
    within-trip noise (a tenth of the answers read f + 0.8), leave no spread between trips;
    a spread that is there (trip offsets of ±0.15) is found. On the lean-to-rich f of a
    transfer car (second-order sensor, 0.3 s cut-off ramp), whose two trips of four answers
    read 0.77 and 1.31 while the long ones read 0.95–0.99, the unweighted variance of the
    medians less their mean variance gives σ_b 0.127, which held the fault boundary above a
    must-detect part for good; weighted by each median's precision it is 0.05."""
    from o2diag.monitor.thresholds import between_trip_variance, sequential_thresholds

    rng = np.random.default_rng(5)

    def trip(offset: float, n: int) -> list[AnswerWindow]:
        f = 1.0 + offset + rng.normal(0.0, 0.1, n) + 0.8 * (rng.random(n) < 0.1)
        return [AnswerWindow(i, d, float(i), 0.0, float(f[i]), tau_scale=0.5)
                for i in range(n) for d in DIRS]

    def sigma_b(trips: list[list[AnswerWindow]]) -> float:
        record = sequential_thresholds("transitions", trips, MonitorConfig())
        return float(record["sequential"]["lean_to_rich"]["tau_factor"]["sigma_between"])

    assert sigma_b([trip(0.0, 40), trip(0.0, 40)] + [trip(0.0, 4) for _ in range(5)]) < 0.04
    assert 0.08 < sigma_b([trip(o, 40) for o in (0.15, -0.15, 0.0, 0.15, -0.15, 0.1)]) < 0.2
    medians = np.array([0.99, 0.909, 0.772, 1.312, 1.031, 0.847, 0.947])
    variances = 0.5 * np.pi * 0.259 ** 2 / np.array([41.0, 8, 4, 4, 13, 6, 40])
    naive = np.var(medians, ddof=1) - np.mean(variances)
    assert np.sqrt(naive) == pytest.approx(0.127, abs=0.005)
    assert np.sqrt(between_trip_variance(medians, variances)) == pytest.approx(0.05, abs=0.01)


def test_a_heavy_tail_of_healthy_answers_raises_the_boundary_where_the_normal_one_fails():
    """Healthy answers whose fit sometimes splits dead time and time constant the other way
    (a tenth of them read f + 0.8, on a car whose exhaust lag is 4 τ_nom, so the must-pass
    and must-detect levels lie 0.125 and 0.5 above the centre): the normal approximation of
    the running median fails a healthy trip with three such answers of five; the boundary
    from the healthy answers' own distribution does not, and a slow sensor still fails. The
    margins survive the model file."""
    from o2diag.monitor.decision import empirical_margins
    from o2diag.monitor.thresholds import sequential_thresholds

    rng = np.random.default_rng(5)

    def trip(centre: float, n: int = 10) -> list[AnswerWindow]:
        f = centre + rng.normal(0.0, 0.05, n) + np.where(rng.random(n) < 0.1, 0.8, 0.0)
        return [AnswerWindow(i, d, float(i), 0.0, float(f[i]), tau_scale=0.25)
                for i in range(n) for d in DIRS]

    record = sequential_thresholds("transitions", [trip(1.0) for _ in range(8)],
                                   MonitorConfig())
    stored = record["sequential"]["lean_to_rich"]["tau_factor"]
    test = SequentialTest.from_dict(stored)
    assert len(test.tail) == record["looks"]
    normal = replace(test, tail=())
    healthy = [1.0, 1.8, 1.8, 1.82, 1.0, 1.01]
    assert normal.run(healthy, first=2)[0] == "fault"
    assert test.run(healthy, first=2)[0] != "fault"
    assert test.run([2.2, 2.3, 2.25, 2.4, 2.3, 2.2], first=2)[0] == "fault"
    # without margins (a file from before them) the test is the normal one
    old = {k: v for k, v in stored.items() if k != "tail"}
    assert SequentialTest.from_dict(old) == normal
    # the margins shrink as windows accumulate and never lie below the data's own tail
    margins = empirical_margins(rng.normal(0.0, 1.0, 400), 1e-4, 15)
    assert margins[0] == pytest.approx(max(margins)) and margins[-1] < margins[0]


def test_worst_acceptable_copies_set_the_cut_off_tests_must_pass_level_and_judge_the_model():
    """Injected copies at the specification's must-pass limit (``must_pass``) that read more
    than the analytic must-pass level (here e 0.19 s where ΔT_pass is 0.05 s: on a clamped,
    ramped answer the injected lag reads as delay) raise the cut-off test's μ0 to what they
    read, so a part at that limit passes and a must-detect delay still fails; they are no
    faults to detect. The model rule keeps its levels (its one-statistic fits read such parts
    far above the limit), and the calibration reports and warns how many it fails."""
    from o2diag.faults.box import MUST_PASS
    from o2diag.jobs.calibration import calibration_warnings
    from o2diag.monitor.thresholds import sequential_thresholds

    rng = np.random.default_rng(11)
    config = MonitorConfig()

    def windows(e: float, f: float, n: int = 8) -> list[AnswerWindow]:
        return [AnswerWindow(i, d, float(i), float(e + rng.normal(0.0, 0.01)),
                             float(f + rng.normal(0.0, 0.03))) for i in range(n) for d in DIRS]

    healthy = [windows(0.0, 1.0) for _ in range(6)]
    worst = [windows(0.19, 1.3) for _ in range(6)]
    plain = sequential_thresholds("transitions", healthy, config)
    parts = sequential_thresholds("transitions", healthy, config, worst, [MUST_PASS] * 6)
    before = SequentialTest.from_dict(plain["sequential"]["rich_to_lean"]["extra_delay_s"])
    after = SequentialTest.from_dict(parts["sequential"]["rich_to_lean"]["extra_delay_s"])
    assert before.mu0 == pytest.approx(0.05, abs=0.01) and 0.18 < after.mu0 < 0.2
    assert after.mu1 == pytest.approx(0.3, abs=0.01)
    assert parts["injected_levels"] == {}  # no fault to detect among them
    new = [w.extra_delay for w in windows(0.19, 1.3) if w.direction == "rich_to_lean"]
    assert before.run(new, first=2)[0] == "fault" and after.run(new, first=2)[0] != "fault"
    late = [w.extra_delay for w in windows(0.31, 1.0) if w.direction == "rich_to_lean"]
    assert after.run(late, first=2)[0] == "fault"

    # the model rule: copies reading ΔT̂ 0.19 s fail it, and it keeps its levels
    def copy(i: int) -> TripAnalysis:
        return _trip(f"w{i}", {d: list(0.19 + rng.normal(0.0, 0.01, 8)) for d in DIRS},
                     {d: list(1.5 + rng.normal(0.0, 0.05, 8)) for d in DIRS},
                     injected=MUST_PASS)

    copies = [copy(i) for i in range(8)]
    trips = _healthy(8)
    alone, judged = ModelRule(config).fit(trips), ModelRule(config).fit(trips, copies)
    assert alone.tests is not None and judged.tests is not None
    assert judged.tests["rich_to_lean"]["extra_delay_s"] == alone.tests["rich_to_lean"][
        "extra_delay_s"]
    cal = calibrate(trips, config, copies)
    failed = cal.held_out["model"]["must_pass_copies_failed"]
    assert failed["n"] == 8 and failed["count"] >= 6
    warnings = calibration_warnings(cal, 8)
    assert any("worst-acceptable copies" in w and w.startswith("model") for w in warnings)
    # 0 false alarms in 8 trips: the bound is the interval's upper end, 1 − 0.025^(1/8)
    few = [w for w in warnings if w.startswith("8 healthy trips")]
    assert len(few) == 1 and f"below {1 - 0.025 ** (1 / 8):.3f}" in few[0]


def test_calibration_says_how_many_answers_a_must_detect_part_needs():
    """A calibration review asks why a trip stayed undecided: per direction and statistic,
    the answers after which a trip at the must-detect level fails half the time and with
    probability 1 − miss. Checked against the closed form of the normal boundary, and by
    running the test itself on trips drawn at μ1."""
    from o2diag.monitor.thresholds import sequential_thresholds

    # closed form (no tails, no spread between trips): μ1 − z·sd(k) ≥ μ0 + z_fail·sd(k)
    t = SequentialTest(1.5, 3.0, 0.5, 0.0, 3.0, 1.64)
    k = int(np.ceil(0.5 * np.pi * 0.5 ** 2 * (3.0 + 1.64) ** 2 / 1.5 ** 2))
    assert t.windows_to_fail(3.0, z=1.64) == k == 4
    assert t.windows_to_fail(3.0) == 2
    # within z_fail·σ_b of μ0 no number of answers fails a trip
    assert SequentialTest(1.5, 3.0, 0.5, 0.6, 3.0, 1.64).windows_to_fail(3.0) is None
    rng = np.random.default_rng(4)

    def trip(n: int = 8) -> list[AnswerWindow]:
        return [AnswerWindow(i, d, float(i), float(rng.normal(0.0, 0.02)),
                             float(1.0 + rng.normal(0.0, 0.6)), tau_scale=1.0)
                for i in range(n) for d in DIRS]

    record = sequential_thresholds("transitions", [trip() for _ in range(8)], MonitorConfig())
    half, sure = record["windows_to_detect"]["rich_to_lean"]["tau_factor"]
    assert (half, sure) == (4, 8)
    assert any(n.startswith("answers a trip needs") and "k 4 / 8" in n
               for n in record["notes"])
    test = SequentialTest(**record["sequential"]["rich_to_lean"]["tau_factor"])

    def found(n: int) -> float:
        return float(np.mean([test.run(list(test.mu1 + rng.normal(0, test.sigma_within, n)))[0]
                              == "fault" for _ in range(1000)]))

    assert found(half - 1) < 0.5 and 0.35 < found(half) < 0.75 and found(sure) > 0.88


def test_an_undecided_trip_says_how_many_windows_a_must_detect_part_needs():
    config = MonitorConfig()
    cal = Calibration.from_dict(calibrate(_healthy(12), config).to_dict())  # as stored
    needed = cal.rule("model").record["windows_to_detect"]["rich_to_lean"]
    half_e, sure_e = needed["extra_delay_s"]
    assert 2 <= half_e <= sure_e
    # two stretches midway between the levels: neither passes nor fails
    grey = _trip("grey", {"rich_to_lean": [0.17, 0.18], "lean_to_rich": [0.0, 0.01]},
                 form="delay")
    d = diagnose(grey, cal, "model")
    assert d["verdict"] == "not_evaluated"
    half_k = needed["tau_factor"][0]
    assert (f"a must-detect part fails after {half_e} for ΔT, "
            f"{'never' if half_k is None else f'after {half_k}'} for k here, half the time"
            ) in d["reason"]
    assert "after never" not in d["reason"]
    # the same trip with as many stretches as a must-detect part needs, at that level, fails
    late = _trip("late", {"rich_to_lean": [0.3] * sure_e, "lean_to_rich": [0.0] * sure_e},
                 form="delay")
    assert diagnose(late, cal, "model")["verdict"] == "fault"
    # a statistic that cannot close is named in the reason of a direction it leaves open
    stored = cal.to_dict()
    k_test = stored["thresholds"]["model"]["sequential"]["rich_to_lean"]["tau_factor"]
    k_test["sigma_between"] = 10 * (k_test["mu1"] - k_test["mu0"])
    blind = Calibration.from_dict(stored)
    reason = diagnose(grey, blind, "model")["reason"]
    assert "k cannot pass a part in specification here" in reason
    assert "cannot pass" not in d["reason"]


def _nan_trip(name: str) -> TripAnalysis:
    """A trip whose every model stretch is NaN (a reading the model never followed)."""
    nan = float("nan")
    return _trip(name, {d: [nan] * 6 for d in DIRS}, {d: [nan] * 6 for d in DIRS})


@pytest.mark.parametrize("name", RULES)
def test_every_rule_conforms(name):
    """Every rule: uncalibrated, it never says ``ok``; its model-file entry gives back a rule
    that decides the same; the same trips calibrate it to the same record; an empty, an
    all-NaN and a one-window trip are not evaluated, never ``ok``, and nothing raises."""
    config = MonitorConfig()
    # two healthy trips calibrate no rule
    bare = calibrate(_healthy(2), config)
    for trip in (_healthy(1, seed=3)[0], _trip("late", {d: [0.3] * 6 for d in DIRS},
                                                form="delay")):
        d = diagnose(trip, bare, name)
        assert d["verdict"] == "not_evaluated", (name, d["verdict"], d["reason"])
    cal = calibrate(_healthy(12), config)
    again = calibrate(_healthy(12), config)
    assert json.dumps(cal.to_dict(), sort_keys=True) == json.dumps(again.to_dict(),
                                                                   sort_keys=True)
    back = Calibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    trips = [*_healthy(4, seed=9),
             _trip("late", {"rich_to_lean": [0.31, 0.29, 0.30, 0.32, 0.3, 0.28],
                            "lean_to_rich": [0.0, 0.01, -0.01, 0.0, 0.02, 0.0]}, form="delay")]
    for trip in trips:
        assert diagnose(trip, cal, name) == diagnose(trip, back, name)
    edge = [_trip("empty", {d: [] for d in DIRS}), _nan_trip("nan"),
            _trip("one", {d: [0.0] for d in DIRS})]
    for trip in edge:
        d = diagnose(trip, cal, name)
        assert d["verdict"] == "not_evaluated", (name, trip.name, d["verdict"], d["reason"])
        assert d["reason"]
