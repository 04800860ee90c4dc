"""Simulated fleets (``o2diag evaluate --simulate``, the demo's calibration): healthy parts in
varied environments, aged parts within specification, the six faults and non-sensor faults
over a mix of trip types."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from o2diag._parallel import map_tasks
from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS, TAU_NOMINAL
from o2diag.exceptions import ParameterError
from o2diag.jobs._shared import (
    Progress,
    load_calibrated,
)
from o2diag.jobs.evaluation import _evaluate
from o2diag.jobs.reading import analyse_recording
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.calibration import Calibration, calibrate
from o2diag.monitor.config import RULES, MonitorConfig
from o2diag.monitor.diagnose import diagnose
from o2diag.monitor.evaluate import NON_SENSOR, TripLabel

__all__ = ["TRIP_MIX", "analyse_spec", "calibrate_fleet", "evaluate_fleet", "evaluate_simulated",
           "log_like_ecu", "simulate_spec", "simulated_specs", "varied_car"]

#: Trip types of a simulated fleet, in turn.
TRIP_MIX = ("wltc", "urban", "mixed", "highway", "idle_heavy", "nedc", "mixed")


# --- simulated fleets -------------------------------------------------------------------------
def varied_car(random_state: int, raster: float | None = None) -> dict[str, Any]:
    """One car unlike the simulator's default, and how its logger records it (issue 17's
    transfer fleet): exhaust and mixing volumes, combustion delay, the sensor's nominal τ, the
    shape of its lag (first order on φ or on λ, second order) and its reading's lean clamp, the
    cut-off's ramp over cylinders; the logging raster, the λ refresh, its quantization, and the
    latency and jitter of the logged cut-off flag.

    Parameters
    ----------
    random_state : int
        Seed of the draw.
    raster : float, optional
        The logging raster; default drawn from 10–100 ms. [s]

    Returns
    -------
    dict
        ``{"car": {...}, "logger": {...}}``, to be merged into :func:`simulated_specs`
        entries (its ``car`` argument).
    """
    rng = np.random.default_rng(random_state)
    step = float(raster if raster is not None else rng.choice([0.01, 0.02, 0.05, 0.08, 0.1]))
    return {
        "car": {"exhaust_volume": float(1.0e-3 * rng.uniform(0.6, 1.8)),
                "mixing_volume": float(0.35e-3 * rng.uniform(0.5, 2.5)),
                "combustion_delay": float(rng.uniform(360.0, 720.0)),
                "tau_nominal": float(rng.choice([0.05, TAU_NOMINAL, 0.1, 0.15])),
                "lean_limit": float(rng.choice([1.38, 2.0, 4.0, 16.0])),
                "lag_shape": int(rng.choice([0, 1, 2])),
                "fuel_cut_ramp": float(rng.choice([0.0, 0.0, 0.1, 0.3]))},
        "logger": {"raster": step,
                   "refresh": int(rng.choice([1, 1, 2])),
                   "quantum": float(rng.choice([0.0, 0.115 / 14.7, 0.01])),
                   "flag_latency": float(rng.uniform(0.0, 0.3)),
                   "flag_jitter": float(rng.uniform(0.0, 0.05))},
    }


def log_like_ecu(recording: Any, logger: dict[str, Any], random_state: int = 0) -> Any:
    """A simulated recording as a production ECU's logger would record it: on ``raster``,
    λ refreshed every ``refresh``-th frame and rounded to ``quantum``, the cut-off flag's
    edges ``flag_latency`` late with a uniform ``± flag_jitter``.

    Parameters
    ----------
    recording : Recording
        A simulated trip on a raster that divides ``logger["raster"]``.
    logger : dict
        As :func:`varied_car` draws it.
    random_state : int
        Seed of the jitter.
    """
    from o2diag.recording import Recording, Segment

    step = float(logger.get("raster", recording.raster))
    every = max(1, round(step / recording.raster))
    rng = np.random.default_rng(random_state)
    segments = []
    for seg in recording.segments:
        data = {k: v[::every].copy() for k, v in seg.data.items()}
        t = seg.time[::every]
        lam = data["lambda_sensor"]
        refresh = int(logger.get("refresh", 1))
        if refresh > 1:
            lam = lam[(np.arange(lam.size) // refresh) * refresh]
        q = float(logger.get("quantum", 0.0))
        if q > 0:
            lam = np.round(lam / q) * q
        data["lambda_sensor"] = lam
        if "fuel_cut" in data:
            cut = data["fuel_cut"] > 0.5
            edges = np.diff(np.r_[0, cut.astype(np.int8), 0])
            shown = np.zeros(cut.size, dtype=np.float64)

            def late() -> int:
                shift = float(logger.get("flag_latency", 0.0)) + float(
                    rng.uniform(-1.0, 1.0) * logger.get("flag_jitter", 0.0))
                return max(0, round(shift / step))

            for a, b in zip(np.flatnonzero(edges == 1).tolist(),
                            np.flatnonzero(edges == -1).tolist(), strict=True):
                a2, b2 = a + late(), b + late()
                shown[min(a2, cut.size):min(max(b2, a2 + 1), cut.size)] = 1.0
            data["fuel_cut"] = shown
        segments.append(Segment(t, data))
    meta = {**recording.metadata, "logger_model": dict(logger)}
    return Recording(segments, recording.units, meta, step, recording.origin)


def simulated_specs(n_healthy: int, random_state: int = 0, n_aged: int | None = None,
                    per_pattern: int | None = None, severities: dict[str, tuple[float, ...]]
                    | None = None, non_sensor: int | None = None, fuel_cut: bool = True,
                    car: dict[str, Any] | None = None,
                    active_test: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """A simulated evaluation fleet: healthy parts in varied environments, aged parts within
    specification, the six patterns, and non-sensor faults, over a mix of trip types.

    Parameters
    ----------
    n_healthy : int
        Healthy trips.
    random_state : int
        Seed of every draw (parts, environments, trips, noise).
    n_aged : int, optional
        Aged-within-specification trips; default ``n_healthy // 2``.
    per_pattern : int, optional
        Trips per pattern and severity; default ``max(2, n_healthy // 10)``.
    severities : dict, optional
        ``{"delay": (ΔT, …), "slow": (k, …)}``; default two grey-zone values, the
        must-detect one and one above: (0.1, 0.2, 0.3, 0.5) s and (2, 2.5, 3, 5).
    non_sensor : int, optional
        Trips per non-sensor condition; default ``max(1, n_healthy // 20)``.
    fuel_cut : bool
        False: every car of the fleet has its overrun fuel cut-off disabled (many hobby ECUs,
        DFCO switched off), so no trip holds a cut-off answer.
    car : dict, optional
        One car and logger for every trip (:func:`varied_car`); default the simulator's car,
        logged exactly.
    active_test : dict, optional
        Every car's ECU runs an active A/F test once per trip, with these settings of
        :meth:`o2diag.sim.params.EcuParams.with_active_test` (``amplitude``, ``period``,
        ``switches``, ``after``); default none.
    """
    if n_healthy < 0:
        raise ParameterError(f"{n_healthy} healthy trips")
    rng = np.random.default_rng(random_state)
    sev = severities or {"delay": (0.1, 0.2, 0.3, 0.5), "slow": (2.0, 2.5, 3.0, 5.0)}
    n_aged = n_healthy // 2 if n_aged is None else n_aged
    per = max(2, n_healthy // 10) if per_pattern is None else per_pattern
    ns = max(1, n_healthy // 20) if non_sensor is None else non_sensor
    specs: list[dict[str, Any]] = []

    def add(kind: str, **extra: Any) -> None:
        what = extra.get("fault") or ("aged" if extra.get("aged") else "healthy")
        specs.append({"name": f"trip{len(specs):04d}_{kind}_{what}",
                      "cycle": kind, "seed": int(rng.integers(1 << 30)),
                      "ambient": float(rng.uniform(-5, 35)),
                      "altitude": float(rng.uniform(0, 1500)),
                      "start": "cold" if rng.random() < 0.2 else "warm",
                      **({} if fuel_cut else {"fuel_cut": False}),
                      **({} if active_test is None else {"active_test": dict(active_test)}),
                      **(car or {}), **extra})

    for i in range(n_healthy):
        add(TRIP_MIX[i % len(TRIP_MIX)])
    for i in range(n_aged):
        add(TRIP_MIX[i % len(TRIP_MIX)], aged=True,
            aged_factor=float(rng.uniform(1.0, 1.5)), aged_delay=float(rng.uniform(0, 0.05)))
    j = 0
    for p in FAULT_PATTERNS:
        for s in sev["delay" if p in DELAY_PATTERNS else "slow"]:
            for _ in range(per):
                add(("wltc", "nedc", "urban", "highway")[j % 4], fault=p, severity=float(s))
                j += 1
    sizes = {"injector_drift": (0.08, -0.08), "maf_drift": (0.10, -0.10),
             "exhaust_leak": (0.03, 0.05)}
    for cond in NON_SENSOR:
        for i in range(ns):
            add(("wltc", "nedc")[i % 2], fault=cond, severity=sizes[cond][i % 2])
    return specs


def simulate_spec(spec: dict[str, Any], raster: float = 0.01) -> tuple[Any, TripLabel]:
    """The recording and truth of one :func:`simulated_specs` entry.

    Parameters
    ----------
    spec : dict
        One entry.
    raster : float
        Logging raster. [s]
    """
    from o2diag.recording import Recording, Segment
    from o2diag.sim import Fault, SensorParams, simulate
    from o2diag.sim.params import EcuParams, EngineParams, Environment

    seed = int(spec["seed"])
    car = dict(spec.get("car") or {})
    tau_nominal = float(car.pop("tau_nominal", SensorParams.tau_nominal))
    sensor = SensorParams(tau_nominal=tau_nominal, tau0=tau_nominal,
                          lean_limit=float(car.pop("lean_limit", SensorParams.lean_limit)),
                          lag_shape=int(car.pop("lag_shape", 0)),
                          flow_exponent=float(car.pop("flow_exponent",
                                                      SensorParams.flow_exponent))).sample(seed)
    ramp = float(car.pop("fuel_cut_ramp", 0.0))
    engine = replace(EngineParams(), **car).sample(seed + 1)
    if spec.get("aged"):
        sensor = replace(sensor, aged_tau_factor=spec["aged_factor"],
                         aged_extra_delay=spec["aged_delay"])
    fault = None
    cond = spec.get("fault")
    if cond in FAULT_PATTERNS:
        fault = Fault(cond, spec["severity"])
    elif cond == "injector_drift":
        engine = replace(engine, injector_bias=engine.injector_bias + spec["severity"])
    elif cond == "exhaust_leak":
        engine = replace(engine, exhaust_leak=spec["severity"])
    env = Environment(ambient_temperature=spec["ambient"], altitude=spec["altitude"],
                      start=spec["start"])
    ecu = EcuParams(fuel_cut_ramp=ramp)
    ecu = ecu if spec.get("fuel_cut", True) else ecu.without_fuel_cut()
    if spec.get("active_test"):
        ecu = ecu.with_active_test(**spec["active_test"])
    rec = simulate(spec["cycle"], fault=fault, sensor=sensor, engine=engine, ecu=ecu,
                   environment=env, raster=raster, random_state=seed + 2)
    if cond == "maf_drift":  # the ECU fuels by speed density: a drifted MAF misleads the model
        scale = 1.0 + spec["severity"]
        rec = Recording([Segment(s.time, {**s.data, "maf": s.data["maf"] * scale})
                         for s in rec.segments], rec.units, rec.metadata, rec.raster)
    if spec.get("logger"):
        rec = log_like_ecu(rec, spec["logger"], seed + 3)
    label = TripLabel(cond, spec.get("severity"), bool(spec.get("aged")), 0.0, spec["cycle"])
    return rec, label


def analyse_spec(spec: dict[str, Any], model: Any, meta: dict[str, Any],
                 config: MonitorConfig) -> tuple[TripAnalysis, TripLabel]:
    """Simulate one :func:`simulated_specs` entry and analyse it (a task of the fleet jobs).

    Parameters
    ----------
    spec : dict
        The entry.
    model : NARX
        The healthy-sensor model.
    meta : dict
        Its metadata.
    config : MonitorConfig
        The monitor's configuration.
    """
    rec, label = simulate_spec(spec)
    return analyse_recording(spec["name"], rec, model, meta, config), label


def evaluate_simulated(model_path: str | Path, n_healthy: int, random_state: int = 0,
                       workers: int | None = None, scheduler: str | None = None,
                       progress: Progress | None = None, n_aged: int | None = None,
                       per_pattern: int | None = None, non_sensor: int | None = None,
                       fuel_cut: bool = True, active_test: dict[str, float] | None = None
                       ) -> dict[str, Any]:
    """Evaluate a calibrated model on a simulated fleet (:func:`simulated_specs`).

    Parameters
    ----------
    model_path : path-like
        A calibrated model.
    n_healthy : int
        Healthy trips (the other classes scale with it).
    random_state : int
        Seed of the fleet.
    workers, scheduler : optional
        Parallel simulation and analysis.
    progress : callable, optional
        Wraps the iteration over finished trips.
    n_aged, per_pattern, non_sensor : int, optional
        Class sizes, as :func:`simulated_specs`.
    fuel_cut : bool
        False: a fleet whose cars never cut the fuel in overrun.
    active_test : dict, optional
        The cars' ECUs run an active test (:func:`simulated_specs`).
    """
    model, meta, cal = load_calibrated(model_path)
    specs = simulated_specs(n_healthy, random_state, n_aged=n_aged, per_pattern=per_pattern,
                            non_sensor=non_sensor, fuel_cut=fuel_cut, active_test=active_test)
    return evaluate_fleet(model, meta, cal, specs, workers, scheduler, progress)


def evaluate_fleet(model: Any, meta: dict[str, Any], cal: Calibration,
                   specs: Sequence[dict[str, Any]], workers: int | None = None,
                   scheduler: str | None = None, progress: Progress | None = None
                   ) -> dict[str, Any]:
    """Evaluate a model and calibration held in memory on simulated trips.

    Parameters
    ----------
    model : NARX
        The healthy-sensor model.
    meta : dict
        Its metadata.
    cal : Calibration
        The monitor's calibration.
    specs : sequence of dict
        :func:`simulated_specs` entries.
    workers, scheduler : optional
        Parallel simulation and analysis.
    progress : callable, optional
        Wraps the iteration over finished trips.
    """
    done = map_tasks(analyse_spec, list(specs), (model, meta, cal.config), workers,
                     scheduler, progress)
    analyses = [a for a, _ in done]
    labels = [lab for _, lab in done]
    by_rule = {rule: [diagnose(a, cal, rule) for a in analyses] for rule in RULES}
    result = _evaluate(by_rule, labels, cal)
    result["fleet"] = list(specs)
    result["diagnoses"] = by_rule[cal.config.rule]
    return result


def calibrate_fleet(model: Any, meta: dict[str, Any], healthy: Sequence[dict[str, Any]],
                    config: MonitorConfig | None = None, workers: int | None = None,
                    scheduler: str | None = None, progress: Progress | None = None
                    ) -> Calibration:
    """Calibrate on simulated healthy trips held in memory (the demo's calibration trips).

    Parameters
    ----------
    model : NARX
        The healthy-sensor model.
    meta : dict
        Its metadata (inputs, output, ranges).
    healthy : sequence of dict
        :func:`simulated_specs` entries of healthy or aged-within-specification sensors.
    config : MonitorConfig, optional
        The monitor's configuration.
    workers, scheduler : optional
        Parallel simulation and analysis.
    progress : callable, optional
        Wraps the iteration over finished trips.
    """
    config = config or MonitorConfig()
    done = map_tasks(analyse_spec, list(healthy), (model, meta, config), workers,
                     scheduler, progress)
    if any(lab.fault for _, lab in done):
        raise ParameterError("calibration trips must have a healthy sensor")
    return calibrate([a for a, _ in done], config,
                     model_fit=meta.get("closed_loop_fit_percent_test"))
