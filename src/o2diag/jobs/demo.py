"""The whole job on the embedded default (``o2diag demo``), composed from the stages.

At this stage of the project: simulate the calibration data (steady-state map and speed–torque
sweep, DESIGN.md §2.1) and test trips (healthy, aged within specification, and each of the six
faults at must-detect severity on a WLTC), measure every sensor's response with forced fuel
steps, and write the trips, a ``labels.csv`` (DESIGN.md §4) and ``simulation.json``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from o2diag._files import write_json, write_text
from o2diag._timing import timed
from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS
from o2diag.jobs.inspection import inspect_file
from o2diag.jobs.linear import linear_tables
from o2diag.jobs.search import sweep_models
from o2diag.jobs.training import MODEL28_INPUTS, train_model

__all__ = ["DEMO_SEVERITY", "run_demo"]

_log = logging.getLogger(__name__)


#: Must-detect severities of DESIGN.md §1: ΔT = 0.30 s, k = 3.
DEMO_SEVERITY = {p: (0.30 if p in DELAY_PATTERNS else 3.0) for p in FAULT_PATTERNS}


Progress = Callable[[Sequence[Any], str], Iterable[Any]]


@dataclass(frozen=True)
class _Trip:
    file: str
    cycle: str
    label: str
    fault: str | None = None
    severity: float | None = None
    aged: bool = False


def _plan() -> list[_Trip]:
    trips = [_Trip("train_steady_map.mf4", "steady_map", "healthy (training)"),
             _Trip("train_sweep.mf4", "sweep", "healthy (training)"),
             _Trip("wltc_healthy.mf4", "wltc", "healthy"),
             _Trip("wltc_aged.mf4", "wltc", "aged k=1.4, ΔT=0.04 s", aged=True)]
    for p in FAULT_PATTERNS:
        sev = DEMO_SEVERITY[p]
        trips.append(_Trip(f"wltc_{p}.mf4", "wltc", f"{p}:{sev:g}", p, sev))
    return trips


def _no_progress(items: Sequence[Any], label: str) -> Iterable[Any]:
    return items


def run_demo(workdir: Path, seed: int = 0, raster: float = 0.01,
             progress: Progress = _no_progress, stages: bool = True,
             workers: int | None = None) -> dict[str, Any]:
    """Run the demo into ``workdir`` and return its summary (also in ``simulation.json``).

    Parameters
    ----------
    workdir : Path
        Existing, writable folder.
    seed : int
        Base seed; trip i uses ``seed + i``.
    raster : float
        Logging raster of the trips. [s]
    progress : callable, optional
        Wraps each loop (items, label) for a progress display.
    stages : bool
        Also run the later stages on the simulated files: inspect the healthy WLTC, the
        linear tables on the training data, a NARX (Model 28) trained on it, and each test
        trip's closed-loop residual.
    workers : int, optional
        Local worker processes for the simulations, the linear tables, the residuals and the
        trips' analyses (the calibration and evaluation fleets, the diagnoses); None: in this
        process. The results do not depend on it.
    """
    from o2diag._parallel import map_tasks
    from o2diag.faults import Fault

    plan = _plan()
    timings: dict[str, float] = {}
    start = perf_counter()
    # every trip and every forced-step case on its own seed: the pool changes no number
    trips_out = map_tasks(_simulate_trip, list(enumerate(plan)),
                          (str(workdir), seed, raster), workers)
    cases: list[tuple[str, Any]] = [("healthy", None)]
    cases += [(f"{p}:{DEMO_SEVERITY[p]:g}", Fault(p, DEMO_SEVERITY[p])) for p in FAULT_PATTERNS]
    step_rows = map_tasks(_step_case, cases, (seed,), workers)
    _write_labels(workdir / "labels.csv", trips_out)
    timings["simulate"] = perf_counter() - start
    result = {"workdir": Path(workdir).name, "seed": seed, "raster": raster, "trips": trips_out,
              "step_tests": step_rows}
    if stages:
        result.update(_later_stages(workdir, plan, progress, seed, workers, timings))
    write_json(workdir / "simulation.json", result)
    # wall times go to the caller, not into the result files (a rerun writes the same bytes)
    return {**result, "timings": timings}


def _residual_row(item: tuple[str, str], model: Any, meta: dict[str, Any]) -> dict[str, Any]:
    """The closed-loop residual's RMS and standard deviation on one test trip."""
    from o2diag.io import load_measurement
    from o2diag.monitor.residuals import generate_residuals

    path, label = item
    rec = load_measurement(path, raster=0.1)
    trace = generate_residuals(model, rec, meta["inputs"], meta["output"])
    r = trace.residual[trace.evaluable]
    return {"file": Path(path).name, "label": label,
            "residual_rms": float(np.sqrt(np.mean(r ** 2))), "residual_std": float(np.std(r))}


def _simulate_trip(item: tuple[int, _Trip], workdir: str, seed: int,
                   raster: float) -> dict[str, Any]:
    """Simulate trip ``i`` of the plan on seed ``seed + i``, write it, and summarize it."""
    from o2diag.io import write_recording
    from o2diag.sim import Fault, SensorParams, simulate
    from o2diag.sim.summary import summarize_trip

    i, trip = item
    sensor = SensorParams()
    fault = Fault(trip.fault, trip.severity) if trip.fault and trip.severity else None
    part = replace(sensor, aged_tau_factor=1.4, aged_extra_delay=0.04) if trip.aged else sensor
    rec = simulate(trip.cycle, fault=fault, sensor=part, raster=raster, random_state=seed + i)
    write_recording(rec, Path(workdir) / trip.file)
    return {"file": trip.file, "cycle": trip.cycle, "label": trip.label, "fault": trip.fault,
            "severity": trip.severity, "aged": trip.aged, "seed": seed + i,
            "summary": summarize_trip(rec, sensor.lean_limit).to_dict()}


def _step_case(case: tuple[str, Any], seed: int) -> dict[str, Any]:
    """The forced fuel steps of one sensor (healthy, or with one fault): mean dead time and
    time constant per direction."""
    from o2diag.sim import simulate
    from o2diag.sim.steptest import fuel_step_programme, step_responses

    label, fault = case
    rec = simulate(fuel_step_programme(1500.0, 60.0), fault=fault, raster=0.01,
                   random_state=seed)
    fits = [s for s in step_responses(rec) if s.time > 12.5]
    row: dict[str, Any] = {"label": label}
    for d in ("lean_to_rich", "rich_to_lean"):
        mine = [s for s in fits if s.direction == d]
        row[f"delay_{d}"] = float(np.mean([s.delay for s in mine]))
        row[f"tau_{d}"] = float(np.mean([s.time_constant for s in mine]))
    return row


def _later_stages(workdir: Path, plan: list[_Trip], progress: Progress, seed: int,
                  workers: int | None = None, timings: dict[str, float] | None = None
                  ) -> dict[str, Any]:
    """Inspect, linear tables, NARX training and residuals on the demo's files; each step's
    wall time added to ``timings`` [s]."""
    train_files = [workdir / t.file for t in plan if t.file.startswith("train_")]
    steps = ["inspect", "linear", "train", "sweep", "residuals", "calibrate", "diagnose",
             "evaluate", "report"]
    figures = workdir / "figures"
    figures.mkdir(exist_ok=True)
    out: dict[str, Any] = {}
    timings = {} if timings is None else timings
    cache: dict[Any, Any] = {}  # the test trips' analyses: diagnosed, then evaluated
    for step in progress(steps, "later stages"):
        with timed(timings, step):
            _later_stage(step, workdir, plan, seed, workers, train_files, figures, out, cache)
    write_json(workdir / "demo.json", out)
    return out


def _later_stage(step: str, workdir: Path, plan: list[_Trip], seed: int, workers: int | None,
                 train_files: list[Path], figures: Path, out: dict[str, Any],
                 cache: dict[Any, Any]) -> None:
    """One step of :func:`_later_stages`, its result put into ``out``; ``cache`` carries
    the test trips' analyses from the diagnosis to the evaluation."""
    from o2diag.narx import load

    if step == "inspect":
        report = inspect_file(workdir / "wltc_healthy.mf4", raster=0.1, plots=figures)
        write_json(workdir / "inspect.json", {"kind": "inspection", "version": 1,
                                              "files": [report]})
        out["inspect"] = {"lines": report["lines"], "pca_table": report["pca"]["table"]
                          if report["pca"] else None}
    elif step == "linear":
        tables = linear_tables(train_files, input_sets=[("air_mass", "fuel_mass"),
                                                        MODEL28_INPUTS], workdir=workdir,
                               plots=figures, workers=workers)
        best: dict[str, float] = {}
        for row in tables["rows"]:
            if row["range"] == "all" and row["fit_simulation"] is not None:
                best[row["model_class"]] = max(best.get(row["model_class"], -1e9),
                                               row["fit_simulation"])
        out["linear_best_fit_all"] = best
    elif step == "train":
        out["train"] = train_model(train_files, workdir / "model.o2m", epochs=200,
                                   training="closed", plots=figures)
    elif step == "sweep":  # a few rows of Table 4.8 (the whole search: o2diag sweep)
        sweep = sweep_models(train_files, DEMO_SWEEP, epochs=40, workdir=workdir,
                             workers=workers)
        out["sweep"] = [{k: r[k] for k in ("number", "r_train", "r_validation", "r_test",
                                           "closed_loop_fit_test")}
                        for r in sweep["rows"]]
    elif step == "residuals":
        from o2diag._parallel import map_tasks

        model, meta = load(workdir / "model.o2m")
        labelled = [(str(workdir / t.file), t.label) for t in plan
                    if not t.file.startswith("train_")]
        out["residuals"] = map_tasks(_residual_row, labelled, (model, meta), workers)
    elif step == "calibrate":
        out["calibration"] = _demo_calibration(workdir, seed, workers)
    elif step == "diagnose":  # what the report shows: the verdicts and the trip records
        from o2diag.jobs.diagnosis import diagnose_files, write_diagnoses

        tests = [workdir / t.file for t in plan if not t.file.startswith("train_")]
        write_diagnoses(diagnose_files(workdir / "model.o2m", tests, workers=workers,
                                       records=workdir / "trips", cache=cache), workdir)
    elif step == "evaluate":
        out["evaluation"] = _demo_evaluation(workdir, seed, workers, cache)
    else:
        from o2diag.jobs.report import write_report

        out["report"] = str(write_report(workdir, workdir / "report.html"))


#: Rows of thesis Table 4.8 the demo trains (delay 3 and 5, one and two layers, LM and SCG).
DEMO_SWEEP = "thesis:3,14,23,28"


#: The demo's calibration fleet (healthy parts, varied trips and environments) and its fresh
#: evaluation fleet (never seen by the model nor the calibration).
DEMO_CALIBRATION_TRIPS = 10


DEMO_EVALUATION_TRIPS = 10


def _demo_calibration(workdir: Path, seed: int, workers: int | None = None) -> dict[str, Any]:
    """Calibrate the demo's model on a simulated healthy fleet; write it into model.o2m."""
    from o2diag.jobs.fleet import calibrate_fleet, simulated_specs
    from o2diag.narx import load, save

    model, meta = load(workdir / "model.o2m")
    specs = simulated_specs(DEMO_CALIBRATION_TRIPS, seed + 1000, n_aged=0, per_pattern=0,
                            non_sensor=0)
    cal = calibrate_fleet(model, meta, specs, workers=workers)
    meta["monitor"] = cal.to_dict()
    meta["enable"] = {"rule": cal.config.rule, "config": cal.config.to_dict()}
    meta["thresholds"] = {r: t["values"] for r, t in cal.thresholds.items()}
    save(model, workdir / "model.o2m", meta)
    result = {"kind": "calibration", "version": 1,
              "trips": [s["cycle"] for s in specs], "thresholds": cal.thresholds,
              "reference": cal.to_dict()["reference"], "held_out": cal.held_out}
    write_json(workdir / "calibration.json", result)
    return result


def _demo_evaluation(workdir: Path, seed: int, workers: int | None = None,
                     cache: dict[Any, Any] | None = None) -> dict[str, Any]:
    """Evaluate the calibrated model on the demo's WLTC files (their analyses from the
    diagnosis, in ``cache``) and on a fresh fleet."""
    from o2diag.jobs import evaluate_fleet, evaluate_labels, load_calibrated, simulated_specs

    files = evaluate_labels(workdir / "model.o2m", workdir / "labels.csv", workers=workers,
                            cache=cache)
    model, meta, cal = load_calibrated(workdir / "model.o2m")
    fleet = evaluate_fleet(model, meta, cal, simulated_specs(DEMO_EVALUATION_TRIPS, seed + 2000,
                                                             n_aged=5, per_pattern=1,
                                                             non_sensor=1),
                           workers=workers)
    result = {"kind": "evaluation", "version": 1, "files": files, "fleet": fleet}
    write_json(workdir / "evaluation.json", result)
    return result


def _write_labels(path: Path, trips: list[dict[str, Any]]) -> None:
    """labels.csv of DESIGN.md §4 for the test trips (the training files are left out)."""
    lines = ["file,fault,severity,aged,onset_s"]
    for t in trips:
        if t["file"].startswith("train_"):
            continue
        sev = "" if t["severity"] is None else f"{t['severity']:g}"
        lines.append(f"{t['file']},{t['fault'] or ''},{sev},{str(t['aged']).lower()},")
    write_text(path, "\n".join(lines) + "\n")
