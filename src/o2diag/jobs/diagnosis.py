"""``o2diag diagnose``: one verdict per trip, trouble codes over the trips in driving order, and
the trip records the report draws."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from o2diag._timing import timed
from o2diag.exceptions import ParameterError
from o2diag.jobs._shared import (
    Progress,
    _analyse_files,
    _analyse_files_skipping,
    _flatten,
    load_calibrated,
    resolve_channel_map,
)
from o2diag.monitor.calibration import Calibration
from o2diag.monitor.config import RULES
from o2diag.monitor.decision import trouble_codes
from o2diag.monitor.diagnose import diagnose_trips
from o2diag.monitor.records import record_name, save_trip_record
from o2diag.prep.trips import TripRule

__all__ = ["diagnose_files", "trip_warnings", "write_diagnoses"]

def trip_warnings(diagnosis: dict[str, Any], cal: Calibration) -> list[str]:
    """What makes one trip's verdict weak: a decision on the least evidence the maturation
    allows, much of the trip outside the training data.

    Parameters
    ----------
    diagnosis : dict
        As :func:`o2diag.monitor.diagnose.diagnose` made it.
    cal : Calibration
        The calibration it was judged with.
    """
    out = []
    need = cal.config.maturation_last
    if diagnosis["verdict"] == "ok":
        states = [e for e in diagnosis["directions"].values() if e.get("state") == "pass"]
        if diagnosis["rule"] == "transitions" and any(e["n"] <= need for e in states):
            out.append(f"judged on the least evidence the maturation allows ({need} "
                       "answers in a direction)")
        if diagnosis["rule"] != "transitions" and diagnosis["windows_evaluated"] <= 2 * need:
            out.append(f"judged on {diagnosis['windows_evaluated']} windows only")
    if diagnosis["outside_training_range"] > 0.25:
        out.append(f"{100 * diagnosis['outside_training_range']:.0f} % of the trip lies "
                   "outside the training data's ranges")
    return out


def diagnose_files(model_path: str | Path, files: Sequence[str | Path],
                   channel_map: Any = None, rule: str | None = None,
                   workers: int | None = None, scheduler: str | None = None,
                   progress: Progress | None = None, plots: Path | None = None,
                   trip_pause: float | None = None, trip_length: float | None = None,
                   records: Path | None = None, carry_over: bool = False,
                   skipped: list[tuple[str, str]] | None = None,
                   cache: dict[Any, Any] | None = None) -> list[dict[str, Any]]:
    """One diagnosis per trip (DESIGN.md §4), with trouble codes over the trips in the
    order given (taken as consecutive driving cycles of one car).

    Parameters
    ----------
    model_path : path-like
        A calibrated model.
    files : sequence of path-like
        The logs; each may hold several trips.
    channel_map : ChannelMap or path-like, optional
        The logs' channel map; default the one stored in the model.
    rule : str, optional
        Decision rule (default the calibration's).
    workers, scheduler : optional
        Parallel analysis.
    progress : callable, optional
        Wraps the iteration over analysed files.
    plots : Path, optional
        Folder for a timeline per trip and the plane of the fuel cut-off answers.
    trip_pause, trip_length : float, optional
        How logs split into trips [s]; default the calibration's, else the channel map's.
    records : Path, optional
        Folder for a record of each trip (:mod:`o2diag.monitor.records`: the residual trace,
        the answers, the windows), named in each diagnosis under ``record``: what the report
        draws.
    carry_over : bool
        A direction a trip leaves undecided for too few windows hands them on to the next trip
        (:func:`o2diag.monitor.diagnose.diagnose_trips`).
    skipped : list, optional
        Where given, a log that cannot be read or analysed is left out and ``(path,
        message)`` appended here, and the other logs are diagnosed (their trouble codes then
        count the trips that were read as consecutive); None: the first such log raises.
    cache : dict, optional
        Analyses made with this model, by file: reused where they fit, filled with the
        others (:func:`~o2diag.jobs.evaluation.evaluate_labels` takes the same; the demo
        diagnoses and evaluates its trips on one analysis each). Not with ``skipped``.

    Returns
    -------
    list of dict
        One diagnosis per trip; ``timings`` holds the wall time of each stage for that trip
        (``reading``, ``answers``, ``residuals``, ``estimation``, ``decision``; [s]), which
        :func:`write_diagnoses` leaves out of the result file.
    """
    model, meta, cal = load_calibrated(model_path)
    if rule is not None and rule not in RULES:
        raise ParameterError(f"rule {rule!r}; expected one of {', '.join(RULES)}")
    cmap, map_note = resolve_channel_map(meta, channel_map, model_path)
    trips = TripRule.from_model(meta, cmap, trip_pause, trip_length)
    if skipped is None:
        per_file = _analyse_files(files, model, meta, cal.config, cmap, workers, scheduler,
                                  progress, trips, cache)
        read = list(files)
    else:
        done = _analyse_files_skipping(files, model, meta, cal.config, cmap, workers,
                                       scheduler, progress, trips)
        skipped.extend((str(f), d) for f, d in zip(files, done, strict=True)
                       if isinstance(d, str))
        read = [f for f, d in zip(files, done, strict=True) if not isinstance(d, str)]
        per_file = [d for d in done if not isinstance(d, str)]
    analyses = _flatten(per_file)
    paths = [str(f) for f, trips_ in zip(read, per_file, strict=True) for _ in trips_]
    decision: dict[str, float] = {}
    with timed(decision, "decision"):
        decided = diagnose_trips(analyses, cal, rule, carry_over)
    total = max(sum(a.duration for a in analyses), 1e-9)
    out = [{**d, "path": p,
            "timings": {**a.timings, "decision": decision["decision"] * a.duration / total}}
           for d, p, a in zip(decided, paths, analyses, strict=True)]
    codes = trouble_codes([d["pattern"] if d["verdict"] == "fault" else None for d in out],
                          [d["verdict"] for d in out])
    if records is not None:
        records.mkdir(parents=True, exist_ok=True)
    loggers = list(meta.get("loggers") or [])
    stored = ((meta.get("enable") or {}).get("trips") or {}).get("length_s")
    cut_by = ("the length the model was calibrated with" if trip_length is None and stored
              else "the channel map's trip_length or --trip-length")
    for a, d, code in zip(analyses, out, codes, strict=True):
        d["dtc"] = code
        d["channel_map"] = map_note
        d["warnings"] = trip_warnings(d, cal)
        if a.piece and trips.length is not None:
            d["notes"].append(f"a piece of at most {trips.length:g} s cut from a longer drive "
                              f"({cut_by}): not an OBD driving cycle")
        if records is not None:
            d["record"] = save_trip_record(a, records / record_name(a)).name
        if loggers and a.logger and a.logger not in loggers:
            d["notes"].append(f"logged with {a.logger}, the model was trained on logs of "
                              f"{', '.join(loggers)}: a calibration belongs to one ECU "
                              "software and logger setup")
    if plots is not None:
        from o2diag.report.monitor_figures import plot_transition_plane, plot_trip_timeline

        values = cal.thresholds["transitions"]["values"]
        for a, d in zip(analyses, out, strict=True):
            stem = Path(a.file or a.name).stem + ("" if a.name == a.file else
                                                  f"_trip{a.trip}")
            plot_trip_timeline(a, d, plots / f"{stem}_timeline.png")
        if values is not None:
            plot_transition_plane({a.name: cal.transition_windows(a) for a in analyses[:9]},
                                  values, plots / "fuel_cut_off_answers.png")
    return out


def write_diagnoses(results: Sequence[dict[str, Any]], workdir: Path) -> Path:
    """``WORKDIR/diagnosis.ndjson``: one diagnosis per line, each log's path relative to the
    workdir (no absolute paths in result files; the report finds the logs and records).

    Parameters
    ----------
    results : sequence of dict
        From :func:`diagnose_files`.
    workdir : Path
        The workdir.
    """
    import json
    import os

    from o2diag._files import write_text

    lines = []
    for r in results:
        rel = os.path.relpath(Path(r["path"]).resolve(), workdir.resolve())
        # no wall times in the result file: the same trips give the same bytes
        doc = {k: v for k, v in r.items() if k != "timings"}
        lines.append(json.dumps({**doc, "path": rel}, sort_keys=True, allow_nan=False) + "\n")
    return write_text(workdir / "diagnosis.ndjson", "".join(lines))
