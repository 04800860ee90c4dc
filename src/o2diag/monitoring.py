"""The monitor's jobs on files and simulated fleets, composed from the stages: calibrate a
model file, diagnose trips, evaluate on labelled or simulated trips (``o2diag calibrate``,
``diagnose``, ``evaluate``).

Trips are analysed one per task (serially, or on dask.distributed with ``workers`` or
``scheduler``); the analysis holds no threshold, so one analysis serves every rule.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from o2diag._parallel import map_tasks
from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS
from o2diag.exceptions import FileFormatError, ParameterError
from o2diag.io.channelmap import (
    ChannelMap,
    as_channel_map,
    store_channel_map,
    stored_channel_map,
)
from o2diag.monitor.analysis import TripAnalysis, analyse_file, analyse_recording
from o2diag.monitor.calibration import Calibration, calibrate
from o2diag.monitor.config import RULES, MonitorConfig, window_samples
from o2diag.monitor.decision import trouble_codes
from o2diag.monitor.diagnose import diagnose
from o2diag.monitor.evaluate import NON_SENSOR, TripLabel, evaluate_diagnoses, read_labels
from o2diag.monitor.records import record_name, save_trip_record
from o2diag.prep.trips import TripRule

__all__ = [
    "TRIP_MIX",
    "calibrate_fleet",
    "calibrate_model",
    "calibration_warnings",
    "diagnose_files",
    "evaluate_fleet",
    "evaluate_labels",
    "evaluate_simulated",
    "load_calibrated",
    "read_labels",
    "resolve_channel_map",
    "simulate_spec",
    "simulated_specs",
    "trip_warnings",
]

Progress = Callable[[Iterable[Any]], Iterable[Any]]

_log = logging.getLogger(__name__)

#: Trip types of a simulated fleet, in turn.
TRIP_MIX = ("wltc", "urban", "mixed", "highway", "idle_heavy", "nedc", "mixed")


def _analyse_file_task(path: str, model: Any, meta: dict[str, Any], config: MonitorConfig,
                       channel_map: Any, trips: TripRule | None) -> list[TripAnalysis]:
    analyses = analyse_file(path, model, meta, config, channel_map, trips=trips)
    for a in analyses:
        _log.info("%s: %d fuel cut-off edges (%d evaluable), %d steady and %d event windows",
                  a.name, len(a.transitions), sum(t.evaluable for t in a.transitions),
                  len(a.steady), len(a.events))
    return analyses


def _analyse_files(files: Sequence[str | Path], model: Any, meta: dict[str, Any],
                   config: MonitorConfig, channel_map: Any, workers: int | None,
                   scheduler: str | None, progress: Progress | None,
                   trips: TripRule | None = None) -> list[list[TripAnalysis]]:
    """The trips of each file, in the files' order (absolute paths: dask workers may run in
    another folder)."""
    return map_tasks(_analyse_file_task, [str(Path(f).resolve()) for f in files],
                     (model, meta, config, channel_map, trips), workers, scheduler, progress)


def resolve_channel_map(meta: dict[str, Any], channel_map: Any, model_path: str | Path
                        ) -> tuple[ChannelMap | None, str]:
    """The channel map a command uses: ``--channels`` where given (it overrides the model's,
    and says so), else the one stored in the model file, else none.

    Parameters
    ----------
    meta : dict
        The model file's metadata.
    channel_map : ChannelMap, path-like or None
        What the user gave.
    model_path : path-like
        The model file, for messages.

    Returns
    -------
    ChannelMap or None
        The map.
    str
        Where it came from, one line for results and logs.
    """
    stored = stored_channel_map(meta.get("channel_map"), Path(model_path).name)
    given = as_channel_map(channel_map)
    if given is not None:
        if stored is not None:
            note = (f"--channels {given.name} overrides the channel map stored in "
                    f"{Path(model_path).name} ({stored.name.split(' (')[0]})")
            _log.warning(note)
            return given, note
        return given, f"--channels {given.name}"
    if stored is not None:
        return stored, f"the channel map stored in {Path(model_path).name}"
    return None, "no channel map (files with o2diag's channel names)"


def _trip_rule(cmap: ChannelMap | None, pause: float | None, length: float | None
               ) -> TripRule:
    return TripRule.from_map(cmap, pause, length)


def _flatten(per_file: list[list[TripAnalysis]]) -> list[TripAnalysis]:
    return [a for trips in per_file for a in trips]


def _cut_off_notes(analyses: Sequence[TripAnalysis]) -> list[str]:
    """One line per file whose log shows no fuel cut-off at all."""
    files = sorted({a.file or a.name for a in analyses if a.fuel_cut_source is None})
    return [f"{f}: no fuel cut-off can be read (no cut-off flag, injection time, fuel mass "
            "or flow, or λ target is mapped): the transitions rule cannot time this log's "
            "answers" for f in files]


def load_calibrated(model_path: str | Path) -> tuple[Any, dict[str, Any], Calibration]:
    """A model file with its monitor calibration.

    Parameters
    ----------
    model_path : path-like
        A model written by ``o2diag calibrate``.
    """
    from o2diag.narx import load

    model, meta = load(model_path)
    if not meta.get("monitor"):
        raise ParameterError(f"{model_path}: the model has no monitor calibration; run "
                             "o2diag calibrate MODEL.o2m HEALTHY... first")
    try:
        cal = Calibration.from_dict(meta["monitor"])
    except ParameterError as exc:
        raise FileFormatError(f"{model_path}: {exc}") from None
    return model, meta, cal


def calibrate_model(model_path: str | Path, healthy: Sequence[str | Path],
                    faulty: Sequence[str | Path] = (), output: str | Path | None = None,
                    channel_map: Any = None, config: MonitorConfig | None = None,
                    workers: int | None = None, scheduler: str | None = None,
                    progress: Progress | None = None, window: str | int | None = None,
                    trip_pause: float | None = None, trip_length: float | None = None,
                    rule: str | None = None) -> dict[str, Any]:
    """Calibrate the monitor on trips and write the thresholds into a model file.

    Every trip of every file counts (:mod:`o2diag.prep.trips`). Nothing is written unless the
    calibration succeeds.

    Parameters
    ----------
    model_path : path-like
        The trained model (``o2diag train``).
    healthy : sequence of path-like
        Logs with a sensor within specification.
    faulty : sequence of path-like, optional
        Logs with a known sensor fault (they split the false-alarm budget).
    output : path-like, optional
        The calibrated model; default: replace ``model_path`` atomically.
    channel_map : ChannelMap or path-like, optional
        The logs' channel map; default the one stored in the model.
    config : MonitorConfig, optional
        Enable conditions, maturation, specification, false-alarm target.
    workers, scheduler : optional
        Parallel analysis (see :func:`o2diag._parallel.map_tasks`).
    progress : callable, optional
        Wraps the iteration over analysed files.
    window : str or int, optional
        Residual window: samples (``50``) or seconds (``"5s"``); overrides ``config``'s.
    trip_pause, trip_length : float, optional
        How logs split into trips [s]; default the channel map's.
    rule : str, optional
        The default decision rule; overrides ``config``'s. None: ``config``'s rule, or
        ``residual_events`` when no healthy trip shows a fuel cut-off answer (said in the
        notes).
    """
    from o2diag.narx import load, save

    model, meta = load(model_path)
    config = config or MonitorConfig()
    if rule is not None:
        config = replace(config, rule=rule)
    if window is not None:
        config = replace(config, window=window_samples(window, float(meta.get("raster", 0.1))))
    cmap, map_note = resolve_channel_map(meta, channel_map, model_path)
    trips = _trip_rule(cmap, trip_pause, trip_length)
    per_file = _analyse_files([*healthy, *faulty], model, meta, config, cmap, workers,
                              scheduler, progress, trips)
    good = _flatten(per_file[:len(healthy)])
    bad = _flatten(per_file[len(healthy):])
    if len(good) < 2:
        raise ParameterError(
            f"calibration needs at least 2 healthy trips, got {len(good)} from "
            f"{len(healthy)} file(s) (a trip ends where the engine is off or the log pauses "
            f"for more than {trips.pause:g} s); give more logs, or cut a long drive into "
            "pieces with --trip-length SECONDS")
    notes = [f"channel map: {map_note}", *_cut_off_notes(good)]
    if trips.length is not None:
        notes.append(f"drives cut into pieces of at most {trips.length:g} s "
                     "(--trip-length): pieces are not OBD driving cycles")
    cal = calibrate(good, config, bad)
    if cal.thresholds[config.rule]["values"] is None or (
            config.rule != "transitions"
            and cal.thresholds[config.rule]["values"]["J_mu"] is None):
        why = "; ".join(cal.thresholds[config.rule].get("notes", []))
        if rule is None and config.rule == "transitions" and \
                cal.thresholds["residual_events"]["values"]["J_mu"] is not None:
            config = replace(config, rule="residual_events")
            cal = replace(cal, config=config)
            notes.append(f"default rule residual_events: {why}")
        else:
            raise ParameterError(f"rule {config.rule} cannot be calibrated on these "
                                 f"{len(good)} healthy trips: {why}")
    warnings = calibration_warnings(cal, len(good))
    meta = dict(meta)
    meta["monitor"] = cal.to_dict()
    meta["calibration_warnings"] = warnings
    meta["enable"] = {"rule": config.rule, "config": config.to_dict(),
                      "trips": trips.to_dict()}
    meta["thresholds"] = {r: t["values"] for r, t in cal.thresholds.items()}
    if cmap is not None:
        meta["channel_map"] = store_channel_map(cmap)
    target = Path(output) if output else Path(model_path)
    save(model, target, meta)
    _log.info("calibrated on %d healthy and %d faulty trips; wrote %s", len(good), len(bad),
              target)
    return {"kind": "calibration", "version": 1, "model": str(target),
            "rule": config.rule, "thresholds": cal.thresholds,
            "reference": cal.to_dict()["reference"], "held_out": cal.held_out,
            "data": cal.data, "trips": {"healthy": len(good), "faulty": len(bad),
                                        "files": len(healthy) + len(faulty),
                                        "rule": trips.to_dict()},
            "notes": notes, "warnings": warnings}


#: A residual threshold wider than this lets most faults pass (λ is held within a few
#: per cent of its set point; a must-detect fault moves it by about as much) [-].
WIDE_RESIDUAL_THRESHOLD = 0.05
#: Fewer healthy trips than this bound the per-trip false-alarm rate only loosely.
FEW_TRIPS = 10


def calibration_warnings(cal: Calibration, n_healthy: int) -> list[str]:
    """What is weak in a calibration: thresholds that cannot find a must-detect fault or
    that hardly any fault crosses, and too few trips to show the false-alarm rate.

    Parameters
    ----------
    cal : Calibration
        The calibration.
    n_healthy : int
        Healthy trips it was made on.
    """
    out = []
    cfg = cal.config
    values = cal.thresholds["transitions"]["values"]
    for d, v in (values or {}).items():
        if v["extra_delay_s"] >= cfg.must_detect_delay:
            out.append(f"transitions, {d.replace('_', '-')}: the extra-dead-time threshold "
                       f"{v['extra_delay_s']:.3f} s is at or above the must-detect ΔT "
                       f"{cfg.must_detect_delay:g} s: a must-detect delay can pass")
        if v["tau_factor"] >= cfg.must_detect_factor:
            out.append(f"transitions, {d.replace('_', '-')}: the time-constant threshold "
                       f"{v['tau_factor']:.2f} is at or above the must-detect k "
                       f"{cfg.must_detect_factor:g}: a must-detect slow sensor can pass")
    for rule in ("thesis", "residual_events"):
        v = cal.thresholds[rule]["values"]
        if v["J_mu"] is not None and max(v["J_mu"], v["J_sigma"]) > WIDE_RESIDUAL_THRESHOLD:
            out.append(f"{rule}: J_mu {v['J_mu']:.3f} / J_sigma {v['J_sigma']:.3f} λ are wider "
                       f"than {WIDE_RESIDUAL_THRESHOLD:g} λ: the model's own error on these "
                       "trips is that large, and few faults will cross them")
    if n_healthy < FEW_TRIPS:
        out.append(f"{n_healthy} healthy trips: 0 false alarms in {n_healthy} bounds the "
                   f"per-trip rate only at ≈ {min(1.0, 3 / n_healthy):.2f} (95 %); "
                   "calibrate on more trips for a rate you can defend")
    return out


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
                   records: Path | None = None) -> list[dict[str, Any]]:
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
    """
    model, meta, cal = load_calibrated(model_path)
    if rule is not None and rule not in RULES:
        raise ParameterError(f"rule {rule!r}; expected one of {', '.join(RULES)}")
    cmap, map_note = resolve_channel_map(meta, channel_map, model_path)
    stored = (meta.get("enable") or {}).get("trips") or {}
    trips = _trip_rule(cmap, trip_pause if trip_pause is not None else stored.get("pause_s"),
                       trip_length if trip_length is not None else stored.get("length_s"))
    per_file = _analyse_files(files, model, meta, cal.config, cmap, workers, scheduler,
                              progress, trips)
    analyses = _flatten(per_file)
    paths = [str(f) for f, trips_ in zip(files, per_file, strict=True) for _ in trips_]
    out = [{**diagnose(a, cal, rule), "path": p}
           for a, p in zip(analyses, paths, strict=True)]
    codes = trouble_codes([d["pattern"] if d["verdict"] == "fault" else None for d in out],
                          [d["verdict"] for d in out])
    loggers = list(meta.get("loggers") or [])
    for a, d, code in zip(analyses, out, codes, strict=True):
        d["dtc"] = code
        d["channel_map"] = map_note
        d["warnings"] = trip_warnings(d, cal)
        if records is not None:
            records.mkdir(parents=True, exist_ok=True)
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
            plot_trip_timeline(a, d, cal.transition_windows(a), values,
                               plots / f"{stem}_timeline.png")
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
        lines.append(json.dumps({**r, "path": rel}, sort_keys=True, allow_nan=False) + "\n")
    return write_text(workdir / "diagnosis.ndjson", "".join(lines))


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
    stored = (meta.get("enable") or {}).get("trips") or {}
    trips = _trip_rule(cmap, stored.get("pause_s"), stored.get("length_s"))
    per_file = _analyse_files([p for p, _ in pairs], model, meta, cal.config, cmap,
                              workers, scheduler, progress, trips)
    analyses = _flatten(per_file)  # every trip of a file carries the file's label
    labels = [lab for (_, lab), trips_ in zip(pairs, per_file, strict=True)
              for _ in trips_]
    by_rule = {rule: [diagnose(a, cal, rule) for a in analyses] for rule in RULES}
    result = _evaluate(by_rule, labels, cal)
    result["diagnoses"] = by_rule[cal.config.rule]
    return result


# --- simulated fleets -------------------------------------------------------------------------
def simulated_specs(n_healthy: int, random_state: int = 0, n_aged: int | None = None,
                    per_pattern: int | None = None, severities: dict[str, tuple[float, ...]]
                    | None = None, non_sensor: int | None = None) -> list[dict[str, Any]]:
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
                      "start": "cold" if rng.random() < 0.2 else "warm", **extra})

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
    from o2diag.sim.params import EngineParams, Environment

    seed = int(spec["seed"])
    sensor = SensorParams().sample(seed)
    engine = EngineParams().sample(seed + 1)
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
    rec = simulate(spec["cycle"], fault=fault, sensor=sensor, engine=engine, environment=env,
                   raster=raster, random_state=seed + 2)
    if cond == "maf_drift":  # the ECU fuels by speed density: a drifted MAF misleads the model
        scale = 1.0 + spec["severity"]
        rec = Recording([Segment(s.time, {**s.data, "maf": s.data["maf"] * scale})
                         for s in rec.segments], rec.units, rec.metadata, rec.raster)
    label = TripLabel(cond, spec.get("severity"), bool(spec.get("aged")), 0.0, spec["cycle"])
    return rec, label


def _simulated_task(spec: dict[str, Any], model: Any, meta: dict[str, Any],
                    config: MonitorConfig) -> tuple[TripAnalysis, TripLabel]:
    rec, label = simulate_spec(spec)
    return analyse_recording(spec["name"], rec, model, meta, config), label


def evaluate_simulated(model_path: str | Path, n_healthy: int, random_state: int = 0,
                       workers: int | None = None, scheduler: str | None = None,
                       progress: Progress | None = None, n_aged: int | None = None,
                       per_pattern: int | None = None, non_sensor: int | None = None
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
    """
    model, meta, cal = load_calibrated(model_path)
    specs = simulated_specs(n_healthy, random_state, n_aged=n_aged, per_pattern=per_pattern,
                            non_sensor=non_sensor)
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
    done = map_tasks(_simulated_task, list(specs), (model, meta, cal.config), workers,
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
    done = map_tasks(_simulated_task, list(healthy), (model, meta, config), workers,
                     scheduler, progress)
    if any(lab.fault for _, lab in done):
        raise ParameterError("calibration trips must have a healthy sensor")
    return calibrate([a for a, _ in done], config)
