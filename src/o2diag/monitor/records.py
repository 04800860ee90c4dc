"""Trip records: what the monitor measured on one trip, kept as data so that the report draws
exactly what ``diagnose`` judged, without reading the log again.

A record is one ``.npz`` archive (written atomically, read with ``allow_pickle=False``): the
residual trace on the model raster (``time``, ``segment``, ``measured``, ``predicted``,
``residual``, ``in_range``) and one JSON text (``record``) with the trip's identity, its fuel
cut-off answers, its model-based estimates, its residual windows, plausibility and IUMPR
conditions.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from o2diag._files import atomic_path
from o2diag.exceptions import FileFormatError
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.asymmetry import RiseShare
from o2diag.monitor.reference import ModelEstimate
from o2diag.monitor.residuals import ResidualTrace
from o2diag.monitor.transitions import Transition
from o2diag.monitor.windows import ResidualWindow

__all__ = ["RECORD_VERSION", "load_trip_record", "record_name", "save_trip_record"]

#: Layout version of a trip record.
RECORD_VERSION = 1
_TRACE = ("time", "segment", "measured", "predicted", "residual", "in_range")
# timings: wall times, not the trip's (a record is data)
_LISTS = ("transitions", "active", "trace", "steady", "events", "model_estimates",
          "joint_estimates", "rise_share", "timings")


def record_name(analysis: TripAnalysis) -> str:
    """A file name for the trip's record: its log's name and trip index, safe characters.

    Parameters
    ----------
    analysis : TripAnalysis
        The trip.
    """
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(analysis.file or analysis.name).name)
    return f"{stem}.trip{analysis.trip}.npz"


def _nan_free(value: Any) -> Any:
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_free(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_nan_free(v) for v in value]
    return value


def save_trip_record(analysis: TripAnalysis, path: str | os.PathLike[str]) -> Path:
    """Write one trip's analysis as a record, atomically.

    Parameters
    ----------
    analysis : TripAnalysis
        The trip.
    path : path-like
        The ``.npz`` file.
    """
    tr = analysis.trace
    doc = {"kind": "trip_record", "version": RECORD_VERSION,
           **{f.name: getattr(analysis, f.name) for f in fields(TripAnalysis)
              if f.name not in _LISTS},
           "transitions": [asdict(t) for t in analysis.transitions],
           "active": [asdict(t) for t in analysis.active],
           "model_estimates": [asdict(e) for e in analysis.model_estimates],
           "joint_estimates": [asdict(e) for e in analysis.joint_estimates],
           "steady": [asdict(w) for w in analysis.steady],
           "events": [asdict(w) for w in analysis.events],
           "rise_share": (None if analysis.rise_share is None
                          else analysis.rise_share.to_dict())}
    arrays: dict[str, Any] = {name: np.asarray(getattr(tr, name)) for name in _TRACE}
    target = Path(path)
    arrays["record"] = np.array(json.dumps(_nan_free(doc), sort_keys=True))
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return target


def load_trip_record(path: str | os.PathLike[str]) -> TripAnalysis:
    """Read a record written by :func:`save_trip_record` (no pickle, no code).

    Parameters
    ----------
    path : path-like
        The ``.npz`` file.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            doc = json.loads(str(data["record"]))
            trace = ResidualTrace(*(np.asarray(data[name]) for name in _TRACE))
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise FileFormatError(f"{path}: not a trip record ({type(exc).__name__}: {exc})"
                              ) from None
    if doc.get("kind") != "trip_record" or doc.get("version") != RECORD_VERSION:
        raise FileFormatError(f"{path}: not a trip record of version {RECORD_VERSION}")

    def nan(v: Any) -> Any:
        return float("nan") if v is None else v

    numbers = ("dead_time", "time_constant", "lambda_start", "lambda_end", "engine_speed",
               "dead_time_std", "time_constant_std")
    try:
        transitions, active = ([Transition(**{k: nan(v) if k in numbers else v
                                              for k, v in t.items()}) for t in doc.get(key, [])]
                               for key in ("transitions", "active"))
        steady = [ResidualWindow(**w) for w in doc["steady"]]
        events = [ResidualWindow(**w) for w in doc["events"]]
        rest = {f.name: doc[f.name] for f in fields(TripAnalysis)
                if f.name not in _LISTS and f.name in doc}
        model, joint = ([ModelEstimate(**{k: nan(v) for k, v in e.items()})
                         for e in doc.get(key, [])]
                        for key in ("model_estimates", "joint_estimates"))
        share = doc.get("rise_share")  # a record written before it has none
        return TripAnalysis(transitions=transitions, active=active, trace=trace, steady=steady,
                            events=events, model_estimates=model, joint_estimates=joint,
                            rise_share=None if share is None else RiseShare.from_dict(share),
                            **rest)
    except (KeyError, TypeError) as exc:
        raise FileFormatError(f"{path}: malformed trip record ({exc})") from None
