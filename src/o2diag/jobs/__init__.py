"""The jobs a user runs, composed from the stages (one module per command): each reads the
user's files, runs the stages, and writes its result into the workdir as JSON with a ``kind``
and a ``version``; the report reads those results (:mod:`o2diag.jobs.report`, the one job that
imports :mod:`o2diag.report.html`).

- :mod:`~o2diag.jobs.mapping` (``o2diag map``), :mod:`~o2diag.jobs.inspection`
  (``inspect``), :mod:`~o2diag.jobs.linear` (``linear``), :mod:`~o2diag.jobs.training`
  (``train``), :mod:`~o2diag.jobs.search` (``sweep``);
- :mod:`~o2diag.jobs.calibration` (``calibrate``), :mod:`~o2diag.jobs.diagnosis`
  (``diagnose``), :mod:`~o2diag.jobs.evaluation` (``evaluate --labels``),
  :mod:`~o2diag.jobs.fleet` (simulated fleets, ``evaluate --simulate``),
  :mod:`~o2diag.jobs.injection` (``inject``: threshold parts from the user's logs);
- :mod:`~o2diag.jobs.report` (``report``), :mod:`~o2diag.jobs.demo` (``demo``).
"""

from o2diag.jobs._shared import load_calibrated, resolve_channel_map
from o2diag.jobs.calibration import calibrate_model, calibration_warnings
from o2diag.jobs.demo import DEMO_SEVERITY, run_demo
from o2diag.jobs.diagnosis import diagnose_files, trip_warnings, write_diagnoses
from o2diag.jobs.evaluation import evaluate_labels
from o2diag.jobs.fleet import (
    TRIP_MIX,
    calibrate_fleet,
    evaluate_fleet,
    evaluate_simulated,
    simulate_spec,
    simulated_specs,
)
from o2diag.jobs.injection import inject_files
from o2diag.jobs.inspection import inspect_file
from o2diag.jobs.linear import linear_tables
from o2diag.jobs.mapping import propose_map
from o2diag.jobs.report import write_report
from o2diag.jobs.search import load_grid, sweep_models
from o2diag.jobs.training import MODEL28_INPUTS, train_model, training_data
from o2diag.monitor.evaluate import read_labels

__all__ = [
    "DEMO_SEVERITY",
    "MODEL28_INPUTS",
    "TRIP_MIX",
    "calibrate_fleet",
    "calibrate_model",
    "calibration_warnings",
    "diagnose_files",
    "evaluate_fleet",
    "evaluate_labels",
    "evaluate_simulated",
    "inject_files",
    "inspect_file",
    "linear_tables",
    "load_calibrated",
    "load_grid",
    "propose_map",
    "read_labels",
    "resolve_channel_map",
    "run_demo",
    "simulate_spec",
    "simulated_specs",
    "sweep_models",
    "train_model",
    "training_data",
    "trip_warnings",
    "write_diagnoses",
    "write_report",
]
