"""The whole job on the embedded default (``o2diag demo``), composed from the stages.

At this stage of the project: simulate the calibration data (steady-state map and speed–torque
sweep, DESIGN.md §2.1) and test trips (healthy, aged within specification, and each of the six
faults at must-detect severity on a WLTC), measure every sensor's response with forced fuel
steps, and write the trips, a ``labels.csv`` (DESIGN.md §4) and ``simulation.json``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from o2diag._files import atomic_path
from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS

__all__ = ["DEMO_SEVERITY", "run_demo"]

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
             progress: Progress = _no_progress) -> dict[str, Any]:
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
    """
    from o2diag.io import write_recording
    from o2diag.sim import Fault, SensorParams, simulate
    from o2diag.sim.steptest import fuel_step_programme, step_responses
    from o2diag.sim.summary import summarize_trip

    sensor = SensorParams()
    trips_out = []
    plan = _plan()
    for i, trip in enumerate(progress(plan, "simulating trips")):
        fault = Fault(trip.fault, trip.severity) if trip.fault and trip.severity else None
        part = replace(sensor, aged_tau_factor=1.4, aged_extra_delay=0.04) if trip.aged else sensor
        rec = simulate(trip.cycle, fault=fault, sensor=part, raster=raster, random_state=seed + i)
        write_recording(rec, workdir / trip.file)
        trips_out.append({"file": trip.file, "cycle": trip.cycle, "label": trip.label,
                          "fault": trip.fault, "severity": trip.severity, "aged": trip.aged,
                          "seed": seed + i,
                          "summary": summarize_trip(rec, sensor.lean_limit).to_dict()})
    step_rows = []
    cases: list[tuple[str, Fault | None]] = [("healthy", None)]
    cases += [(f"{p}:{DEMO_SEVERITY[p]:g}", Fault(p, DEMO_SEVERITY[p])) for p in FAULT_PATTERNS]
    programme = fuel_step_programme(1500.0, 60.0)
    for label, fault in progress(cases, "forced fuel steps"):
        rec = simulate(programme, fault=fault, raster=0.01, random_state=seed)
        fits = [s for s in step_responses(rec) if s.time > 12.5]
        row: dict[str, Any] = {"label": label}
        for d in ("lean_to_rich", "rich_to_lean"):
            mine = [s for s in fits if s.direction == d]
            row[f"delay_{d}"] = float(np.mean([s.delay for s in mine]))
            row[f"tau_{d}"] = float(np.mean([s.time_constant for s in mine]))
        step_rows.append(row)
    _write_labels(workdir / "labels.csv", trips_out)
    result = {"workdir": str(workdir), "seed": seed, "raster": raster, "trips": trips_out,
              "step_tests": step_rows}
    with atomic_path(workdir / "simulation.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return result


def _write_labels(path: Path, trips: list[dict[str, Any]]) -> None:
    """labels.csv of DESIGN.md §4 for the test trips (the training files are left out)."""
    lines = ["file,fault,severity,aged,onset_s"]
    for t in trips:
        if t["file"].startswith("train_"):
            continue
        sev = "" if t["severity"] is None else f"{t['severity']:g}"
        lines.append(f"{t['file']},{t['fault'] or ''},{sev},{str(t['aged']).lower()},")
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
