"""``o2diag inject``: threshold parts from the user's own logs — copies of recorded trips with a
fault added to the λ reading as a fault-simulation box would (:mod:`o2diag.faults.box`), on
the log's own raster, with ``labels.csv`` beside them."""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from o2diag._files import write_text
from o2diag.conventions import TAU_NOMINAL
from o2diag.exceptions import ParameterError
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.config import MonitorConfig
from o2diag.prep.trips import TripRule

__all__ = ["inject_files", "injected_analyses", "injected_copy", "must_detect_faults",
           "threshold_parts"]

_log = logging.getLogger(__name__)


def inject_files(files: Sequence[str | Path], faults: Sequence[Any], output: str | Path,
                 channel_map: Any = None, tau_nominal: float = TAU_NOMINAL, fmt: str = ".mf4",
                 trips: TripRule | None = None) -> dict[str, Any]:
    """Write a faulted copy of every trip of every log for every fault, and ``labels.csv``.

    Parameters
    ----------
    files : sequence of path-like
        Logs of a healthy sensor.
    faults : sequence of Fault
        What to inject (pattern, severity, onset).
    output : path-like
        Folder for the copies and ``labels.csv``.
    channel_map : ChannelMap or path-like, optional
        The logs' channel map.
    tau_nominal : float
        τ_nom of the nominal sensor, for the slow faults (k·τ_nom). [s]
    fmt : str
        ``".mf4"``, ``".csv"`` or ``".parquet"``.
    trips : TripRule, optional
        How logs split into trips; default the map's.
    """
    from o2diag.faults.box import inject_fault
    from o2diag.io import write_recording
    from o2diag.io.channelmap import as_channel_map
    from o2diag.jobs.reading import load_trips

    if fmt not in (".mf4", ".csv", ".parquet"):
        raise ParameterError(f"format {fmt!r}: expected .mf4, .csv or .parquet")
    if not faults:
        raise ParameterError("give at least one --fault PATTERN:SEVERITY")
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    cmap = as_channel_map(channel_map)
    rows, written = ["file,fault,severity,aged,onset_s"], []
    for path in files:
        parts = load_trips(path, cmap, (), trips, native="lambda_sensor")  # its own step
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(path).stem)
        for trip, (rec,) in parts:
            for fault in faults:
                faulted = inject_fault(rec, fault, tau_nominal)
                name = (f"{stem}{'' if len(parts) == 1 else f'.trip{trip.index}'}."
                        f"{fault.pattern}_{fault.severity:g}{fmt}")
                write_recording(faulted, out / name)
                rows.append(f"{name},{fault.pattern},{fault.severity:g},false,{fault.onset:g}")
                written.append({"file": name, "source": Path(path).name, "trip": trip.index,
                                "pattern": fault.pattern, "severity": fault.severity,
                                "raster": rec.raster,
                                "quantum": faulted.metadata["injected"]["quantum"],
                                "lean_clamp": faulted.metadata["injected"]["lean_clamp"]})
                _log.info("wrote %s", out / name)
    write_text(out / "labels.csv", "\n".join(rows) + "\n")
    return {"kind": "injection", "version": 1, "folder": str(out), "files": written,
            "labels": "labels.csv", "tau_nominal": tau_nominal,
            "notes": ["injected on φ = 1/λ as a fault-simulation box; it cannot show the "
                      "ECU's closed-loop reaction to a faulty reading (exact at fuel cut-off "
                      "answers, where the controller is frozen)",
                      "where a log holds λ at its lean limit (lean_clamp), φ is continued "
                      "behind the clamp as the nominal sensor would move it before the box, "
                      "and clamped again after it"]}


def threshold_parts(config: MonitorConfig) -> list[Any]:
    """What ``calibrate --inject`` injects into every healthy trip: the six patterns at the
    must-detect severities (:func:`must_detect_faults`) and one worst-acceptable part,
    :data:`~o2diag.faults.box.MUST_PASS` (ΔT_pass and k_pass in both directions,
    :func:`~o2diag.faults.box.inject_must_pass`).

    Parameters
    ----------
    config : MonitorConfig
        Its must-pass and must-detect severities.
    """
    from o2diag.faults.box import MUST_PASS

    return [*must_detect_faults(config), MUST_PASS]


def must_detect_faults(config: MonitorConfig) -> list[Any]:
    """The six patterns at the configuration's must-detect severities (ΔT, k), from the start
    of each trip: the unacceptable threshold parts ``calibrate --inject`` makes.

    Parameters
    ----------
    config : MonitorConfig
        Its ``must_detect_delay`` and ``must_detect_factor``.
    """
    from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS
    from o2diag.faults import Fault

    return [Fault(p, config.must_detect_delay if p in DELAY_PATTERNS
                  else config.must_detect_factor) for p in FAULT_PATTERNS]


def _injected_task(path: str, model: Any, meta: dict[str, Any], config: MonitorConfig,
                   channel_map: Any, trips: TripRule | None, faults: Sequence[Any]
                   ) -> list[tuple[TripAnalysis, Any]]:
    from o2diag.jobs.reading import analyse_recording, load_trips
    from o2diag.prep.trips import trip_name

    parts = load_trips(path, channel_map, (), trips, native="lambda_sensor")  # its own step
    file = Path(path).name
    out = []
    for trip, (rec,) in parts:
        for fault in faults:
            faulted, label = injected_copy(rec, fault, config,
                                           str(meta.get("output") or "lambda_sensor"))
            faulted.metadata["file"] = f"{file} + {label}"
            name = f"{trip_name(file, trip, len(parts))} + {label}"
            out.append((analyse_recording(name, faulted, model, meta, config), fault))
    return out


def injected_copy(recording: Any, fault: Any, config: MonitorConfig,
                  channel: str = "lambda_sensor") -> tuple[Any, str]:
    """A copy of a healthy trip with ``fault`` injected (a Fault, or
    :data:`~o2diag.faults.box.MUST_PASS` for the worst-acceptable part), and its label.

    Parameters
    ----------
    recording : Recording
        The trip, on the log's own raster.
    fault : Fault or str
        What to inject.
    config : MonitorConfig
        τ_nom and the must-pass severities.
    channel : str
        The sensor's reading that gets the fault: the model's output channel (a bank-2
        model's ``lambda_sensor_b2``).
    """
    from o2diag.faults.box import MUST_PASS, inject_fault, inject_must_pass

    if fault == MUST_PASS:
        return (inject_must_pass(recording, config.must_pass_delay, config.must_pass_factor,
                                 config.tau_nominal, channel),
                f"{MUST_PASS}:{config.must_pass_delay:g}s/{config.must_pass_factor:g}")
    return (inject_fault(recording, fault, config.tau_nominal, channel),
            f"{fault.pattern}:{fault.severity:g}")


def injected_analyses(files: Sequence[str | Path], model: Any, meta: dict[str, Any],
                      config: MonitorConfig, faults: Sequence[Any], channel_map: Any = None,
                      trips: TripRule | None = None, workers: int | None = None,
                      scheduler: str | None = None, progress: Any = None
                      ) -> list[tuple[TripAnalysis, Any]]:
    """Analyses of injected copies of every trip of the healthy logs, held in memory (the
    injected parts of ``calibrate --inject`` and ``evaluate --healthy``), each with the fault
    injected into it.

    Parameters
    ----------
    files : sequence of path-like
        Logs of a healthy sensor.
    model : NARX
        The healthy-sensor model.
    meta : dict
        Its metadata.
    config : MonitorConfig
        The monitor's configuration (its ``tau_nominal`` scales the slow faults).
    faults : sequence of Fault
        What to inject into each trip.
    channel_map : ChannelMap, optional
        The logs' channel map.
    trips : TripRule, optional
        How logs split into trips.
    workers, scheduler : optional
        Parallel analysis, one file per task.
    progress : callable, optional
        Wraps the iteration over finished files.
    """
    from o2diag._parallel import map_tasks

    done = map_tasks(_injected_task, [str(Path(f).resolve()) for f in files],
                     (model, meta, config, channel_map, trips, list(faults)), workers,
                     scheduler, progress)
    return [a for part in done for a in part]
