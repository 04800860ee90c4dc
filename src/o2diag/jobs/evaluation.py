"""``o2diag evaluate --labels`` and ``--healthy``: detection, false alarms, isolation and IUMPR
of a calibrated model on labelled logs, or on the user's healthy logs with faults injected,
under every rule."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from o2diag.jobs._shared import (
    Progress,
    _analyse_files,
    _flatten,
    load_calibrated,
    resolve_channel_map,
)
from o2diag.monitor.calibration import Calibration
from o2diag.monitor.config import RULES
from o2diag.monitor.diagnose import diagnose
from o2diag.monitor.evaluate import TripLabel, evaluate_diagnoses, read_labels
from o2diag.prep.trips import TripRule

__all__ = ["INJECTED_SEVERITIES", "evaluate_injected", "evaluate_labels"]

def _evaluate(diagnoses_by_rule: dict[str, list[dict[str, Any]]], labels: list[TripLabel],
              cal: Calibration) -> dict[str, Any]:
    return {"rules": {rule: evaluate_diagnoses(ds, labels, cal.config)
                      for rule, ds in diagnoses_by_rule.items()},
            "default_rule": cal.config.rule}


def evaluate_labels(model_path: str | Path, labels_path: str | Path, channel_map: Any = None,
                    workers: int | None = None, scheduler: str | None = None,
                    progress: Progress | None = None,
                    cache: dict[Any, Any] | None = None) -> dict[str, Any]:
    """Evaluate a calibrated model on the trips a labels file names, under every rule.

    Parameters
    ----------
    model_path : path-like
        A calibrated model.
    labels_path : path-like
        The labels (DESIGN.md §4).
    channel_map : ChannelMap or path-like, optional
        The trips' channel map.
    workers, scheduler : optional
        Parallel analysis.
    progress : callable, optional
        Wraps the iteration over analysed trips.
    cache : dict, optional
        Analyses made with this model, by file (see
        :func:`~o2diag.jobs.diagnosis.diagnose_files`).
    """
    model, meta, cal = load_calibrated(model_path)
    pairs = read_labels(labels_path)
    cmap, _ = resolve_channel_map(meta, channel_map, model_path)
    trips = TripRule.from_model(meta, cmap)
    per_file = _analyse_files([p for p, _ in pairs], model, meta, cal.config, cmap,
                              workers, scheduler, progress, trips, cache)
    analyses = _flatten(per_file)  # every trip of a file carries the file's label
    labels = [lab for (_, lab), trips_ in zip(pairs, per_file, strict=True)
              for _ in trips_]
    by_rule = {rule: [diagnose(a, cal, rule) for a in analyses] for rule in RULES}
    result = _evaluate(by_rule, labels, cal)
    result["diagnoses"] = by_rule[cal.config.rule]
    return result


#: Severities ``evaluate --healthy`` adds to the user's healthy trips: two in the grey zone, the
#: must-detect one and one above (as the simulated fleets).
INJECTED_SEVERITIES = {"delay": (0.1, 0.2, 0.3, 0.5), "slow": (2.0, 2.5, 3.0, 5.0)}


def evaluate_injected(model_path: str | Path, files: list[str | Path],
                      severities: dict[str, tuple[float, ...]] | None = None,
                      channel_map: Any = None, workers: int | None = None,
                      scheduler: str | None = None, progress: Progress | None = None
                      ) -> dict[str, Any]:
    """The severity curve on the user's own logs: every trip of the healthy logs as logged
    (false alarms) and with each of the six patterns injected at each severity
    (:func:`o2diag.jobs.injection.injected_analyses`), judged under every rule.

    Parameters
    ----------
    model_path : path-like
        A calibrated model.
    files : list of path-like
        Logs of a healthy sensor, best not those the model was calibrated on.
    severities : dict, optional
        ``{"delay": (ΔT, …), "slow": (k, …)}``; default :data:`INJECTED_SEVERITIES`.
    channel_map : ChannelMap or path-like, optional
        The logs' channel map; default the model's.
    workers, scheduler : optional
        Parallel analysis.
    progress : callable, optional
        Wraps the iteration over analysed files.
    """
    from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS
    from o2diag.faults import Fault
    from o2diag.jobs.injection import injected_analyses

    sev = severities or INJECTED_SEVERITIES
    model, meta, cal = load_calibrated(model_path)
    cmap, _ = resolve_channel_map(meta, channel_map, model_path)
    trips = TripRule.from_model(meta, cmap)
    healthy = _flatten(_analyse_files(files, model, meta, cal.config, cmap, workers,
                                      scheduler, progress, trips))
    faults = [Fault(p, s) for p in FAULT_PATTERNS
              for s in sev["delay" if p in DELAY_PATTERNS else "slow"]]
    copies = injected_analyses(files, model, meta, cal.config, faults, cmap, trips, workers,
                               scheduler, progress)
    analyses = [*healthy, *(a for a, _ in copies)]
    labels = [TripLabel(None, None, False, 0.0, "logged") for _ in healthy]
    labels += [TripLabel(f.pattern, f.severity, False, 0.0, "injected") for _, f in copies]
    by_rule = {rule: [diagnose(a, cal, rule) for a in analyses] for rule in RULES}
    result = _evaluate(by_rule, labels, cal)
    result["diagnoses"] = by_rule[cal.config.rule]
    result["injected"] = {"files": [Path(f).name for f in files], "trips": len(healthy),
                          "copies": len(copies), "severities": sev,
                          "notes": ["injected on φ = 1/λ at the log's raster as a "
                                    "fault-simulation box; it cannot show the ECU's "
                                    "closed-loop reaction to a faulty reading"]}
    return result
