"""Evaluation of a calibrated monitor on labelled trips (DESIGN.md §2.8): every rate with its
count and Clopper–Pearson interval.

Labels (DESIGN.md §4): ``fault`` is one of the six patterns, empty for a healthy sensor, or a
non-sensor condition (:data:`NON_SENSOR`: the sensor is healthy, something else moves λ);
``severity`` is ΔT [s] or k; ``aged`` marks a sensor aged within specification; ``onset_s``
when the fault starts (default 0).
"""

from __future__ import annotations

import csv
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS
from o2diag.exceptions import FileFormatError
from o2diag.monitor.config import CONFIDENCE_BINS, IUMPR_MINIMUM_RATIO, MonitorConfig
from o2diag.monitor.stats import rate

__all__ = ["NON_SENSOR", "TripLabel", "evaluate_diagnoses", "read_labels"]

#: Non-sensor conditions an evaluation may contain: the sensor must not be blamed.
NON_SENSOR = ("injector_drift", "maf_drift", "exhaust_leak")


@dataclass(frozen=True)
class TripLabel:
    """The truth about one trip.

    Attributes
    ----------
    fault : a pattern of :data:`o2diag.conventions.FAULT_PATTERNS`, a
        :data:`NON_SENSOR` condition, or None for a healthy sensor
    severity : ΔT [s] or k [-] of a sensor fault; the condition's size otherwise
    aged : aged within specification
    onset : when the fault starts [s]
    kind : trip type (``wltc``, ``urban`` …), for the IUMPR breakdown
    """

    fault: str | None = None
    severity: float | None = None
    aged: bool = False
    onset: float = 0.0
    kind: str = ""

    @property
    def sensor_fault(self) -> bool:
        """Whether the sensor itself is faulty."""
        return self.fault in FAULT_PATTERNS


def _severity_class(label: TripLabel, config: MonitorConfig) -> str:
    if label.fault in NON_SENSOR:
        return "non_sensor"
    if not label.sensor_fault:
        return "aged" if label.aged else "healthy"
    assert label.severity is not None
    if label.fault in DELAY_PATTERNS:
        return "must_detect" if label.severity >= config.must_detect_delay - 1e-9 else "grey"
    return "must_detect" if label.severity >= config.must_detect_factor - 1e-9 else "grey"


def evaluate_diagnoses(diagnoses: Sequence[dict[str, Any]], labels: Sequence[TripLabel],
                       config: MonitorConfig,
                       minimum_iumpr: float = IUMPR_MINIMUM_RATIO) -> dict[str, Any]:
    """Detection, false alarms, isolation, time to detection and IUMPR.

    Parameters
    ----------
    diagnoses : sequence of dict
        :func:`~o2diag.monitor.diagnose.diagnose` objects, one per trip.
    labels : sequence of TripLabel
        The truth, in the same order.
    config : MonitorConfig
        Must-detect severities (which faults a monitor must find).
    minimum_iumpr : float
        Required ratio. [-]
    """
    classes: dict[str, list[tuple[dict[str, Any], TripLabel]]] = {}
    for d, lab in zip(diagnoses, labels, strict=True):
        classes.setdefault(_severity_class(lab, config), []).append((d, lab))

    def count(cls: str, test: Any) -> dict[str, Any]:
        rows = classes.get(cls, [])
        return rate(sum(bool(test(d, lab)) for d, lab in rows), len(rows))

    def is_fault(d: dict[str, Any], _: TripLabel) -> bool:
        return d["verdict"] == "fault"

    out: dict[str, Any] = {
        "trips": {k: len(v) for k, v in sorted(classes.items())},
        "false_alarms": {"healthy": count("healthy", is_fault),
                         "aged": count("aged", is_fault)},
        "implausible_on_working_sensors": rate(
            sum(d["verdict"] == "implausible" for c in ("healthy", "aged")
                for d, _ in classes.get(c, [])),
            sum(len(classes.get(c, [])) for c in ("healthy", "aged"))),
        "detection": {"must_detect": count("must_detect", is_fault),
                      "must_detect_matured": rate(
                          sum(d["verdict"] == "fault" for d, _ in classes.get("must_detect", [])),
                          sum(d["verdict"] in ("fault", "ok")
                              for d, _ in classes.get("must_detect", [])))},
        "false_isolation_non_sensor": count(
            "non_sensor", lambda d, _: d["verdict"] in ("fault", "implausible")),
        "not_evaluated": rate(sum(d["verdict"] == "not_evaluated" for d in diagnoses),
                              len(diagnoses)),
    }
    per_pattern = {}
    for p in FAULT_PATTERNS:
        rows = [(d, lab) for d, lab in classes.get("must_detect", []) if lab.fault == p]
        per_pattern[p] = rate(sum(d["verdict"] == "fault" for d, _ in rows), len(rows))
    out["detection"]["per_pattern"] = per_pattern
    # severity curve: detection probability against severity per pattern, on the trips whose
    # decision matured (the others are counted beside it)
    curve: dict[str, list[dict[str, Any]]] = {}
    for d, lab in zip(diagnoses, labels, strict=True):
        if lab.sensor_fault:
            curve.setdefault(str(lab.fault), []).append(
                {"severity": lab.severity, "detected": d["verdict"] == "fault",
                 "matured": d["verdict"] in ("fault", "ok")})
    out["severity_curve"] = {
        p: [{"severity": s,
             **rate(sum(r["detected"] for r in rows if r["severity"] == s),
                    sum(r["matured"] for r in rows if r["severity"] == s)),
             "not_evaluated": sum(not r["matured"] for r in rows if r["severity"] == s)}
            for s in sorted({r["severity"] for r in rows})]
        for p, rows in sorted(curve.items())}
    # isolation among detected sensor faults
    detected = [(d, lab) for c in ("must_detect", "grey") for d, lab in classes.get(c, [])
                if d["verdict"] == "fault"]
    confusion: dict[str, dict[str, int]] = {p: {} for p in FAULT_PATTERNS}
    for d, lab in detected:
        pred = d["pattern"] or "none"
        confusion[str(lab.fault)][pred] = confusion[str(lab.fault)].get(pred, 0) + 1
    correct = [d["pattern"] == lab.fault for d, lab in detected]
    must = [d["pattern"] == lab.fault for d, lab in detected
            if _severity_class(lab, config) == "must_detect"]
    out["isolation"] = {"accuracy": rate(sum(correct), len(correct)),
                        "accuracy_must_detect": rate(sum(must), len(must)),
                        "confusion": {k: v for k, v in confusion.items() if v},
                        "reliability": _reliability(detected)}
    # from the fault's onset or the trip's start, whichever is later (a log's clock may
    # start at 35,000 s; an onset of 0 then means from the trip's start)
    delays = [d["detected_at_s"] - max(lab.onset, d.get("trip_start_s") or 0.0)
              for d, lab in detected if d.get("detected_at_s") is not None]
    out["time_to_detection_s"] = ({"n": len(delays), "median": float(np.median(delays)),
                                   "max": float(np.max(delays))} if delays else {"n": 0})
    num = sum(bool(d["iumpr"]["numerator"]) for d in diagnoses)
    den = sum(bool(d["iumpr"]["denominator"]) for d in diagnoses)
    both = sum(bool(d["iumpr"]["numerator"]) and bool(d["iumpr"]["denominator"])
               for d in diagnoses)
    by_kind: dict[str, list[int]] = {}
    for d, lab in zip(diagnoses, labels, strict=True):
        k = by_kind.setdefault(lab.kind or "logged (type not known)", [0, 0, 0])
        k[0] += 1
        k[1] += bool(d["iumpr"]["numerator"])
        k[2] += bool(d["iumpr"]["denominator"])
    out["iumpr"] = {"numerator": num, "denominator": den,
                    "ratio": (num / den) if den else None,
                    "minimum": minimum_iumpr,
                    "matured_among_denominator_trips": rate(both, den),
                    "by_trip_type": {k: {"trips": v[0], "numerator": v[1], "denominator": v[2]}
                                     for k, v in sorted(by_kind.items())}}
    return out


def _reliability(detected: Sequence[tuple[dict[str, Any], TripLabel]]) -> list[dict[str, Any]]:
    """Stated confidence against achieved accuracy, in bins of confidence."""
    edges = CONFIDENCE_BINS
    rows = []
    for lo, hi in itertools.pairwise(edges):
        inside = [(d, lab) for d, lab in detected
                  if d.get("confidence") is not None and lo <= d["confidence"] < hi]
        if not inside:
            continue
        rows.append({"confidence": [lo, min(hi, 1.0)],
                     "mean_confidence": float(np.mean([d["confidence"] for d, _ in inside])),
                     "accuracy": rate(sum(d["pattern"] == lab.fault for d, lab in inside),
                                      len(inside))})
    return rows


def read_labels(path: str | Path) -> list[tuple[Path, TripLabel]]:
    """The trips of a ``labels.csv`` (DESIGN.md §4) with their truth.

    Parameters
    ----------
    path : path-like
        Columns ``file`` (relative to the labels file), ``fault``, ``severity``, ``aged``,
        ``onset_s`` (the last two optional).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read the labels ({exc})") from None
    rows = list(csv.DictReader(text.splitlines()))
    if not rows or "file" not in rows[0] or "fault" not in rows[0]:
        raise FileFormatError(f"{path}: labels need the columns file and fault")
    out = []
    for i, row in enumerate(rows, start=2):
        where = f"{path}: line {i}"
        fault = (row.get("fault") or "").strip() or None
        if fault is not None and fault not in FAULT_PATTERNS and fault not in NON_SENSOR:
            raise FileFormatError(f"{where}: fault {fault!r} is not one of "
                                  f"{', '.join(FAULT_PATTERNS + NON_SENSOR)}")
        sev_text = (row.get("severity") or "").strip()
        try:
            severity = float(sev_text) if sev_text else None
            onset = float((row.get("onset_s") or "").strip() or 0.0)
        except ValueError:
            raise FileFormatError(f"{where}: severity and onset_s must be numbers") from None
        if fault in FAULT_PATTERNS and severity is None:
            raise FileFormatError(f"{where}: fault {fault} needs a severity")
        aged_text = (row.get("aged") or "").strip().lower()
        if aged_text not in ("", "true", "false", "1", "0", "yes", "no"):
            raise FileFormatError(f"{where}: aged {aged_text!r} must be true or false")
        out.append((path.parent / row["file"].strip(),
                    TripLabel(fault, severity, aged_text in ("true", "1", "yes"), onset)))
    return out
