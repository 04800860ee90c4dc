"""``o2diag evaluate --labels``: detection, false alarms, isolation and IUMPR of a calibrated
model on labelled logs, under every rule."""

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

__all__ = ["evaluate_labels"]

def _evaluate(diagnoses_by_rule: dict[str, list[dict[str, Any]]], labels: list[TripLabel],
              cal: Calibration) -> dict[str, Any]:
    return {"rules": {rule: evaluate_diagnoses(ds, labels, cal.config)
                      for rule, ds in diagnoses_by_rule.items()},
            "default_rule": cal.config.rule}


def evaluate_labels(model_path: str | Path, labels_path: str | Path, channel_map: Any = None,
                    workers: int | None = None, scheduler: str | None = None,
                    progress: Progress | None = None) -> dict[str, Any]:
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
    """
    model, meta, cal = load_calibrated(model_path)
    pairs = read_labels(labels_path)
    cmap, _ = resolve_channel_map(meta, channel_map, model_path)
    trips = TripRule.from_model(meta, cmap)
    per_file = _analyse_files([p for p, _ in pairs], model, meta, cal.config, cmap,
                              workers, scheduler, progress, trips)
    analyses = _flatten(per_file)  # every trip of a file carries the file's label
    labels = [lab for (_, lab), trips_ in zip(pairs, per_file, strict=True)
              for _ in trips_]
    by_rule = {rule: [diagnose(a, cal, rule) for a in analyses] for rule in RULES}
    result = _evaluate(by_rule, labels, cal)
    result["diagnoses"] = by_rule[cal.config.rule]
    return result
