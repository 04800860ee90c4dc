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
from typing import Any

import numpy as np

from o2diag._files import write_json, write_text
from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS
from o2diag.exceptions import ParameterError as O2DiagErrorAlias

__all__ = [
    "DEMO_SEVERITY",
    "MODEL28_INPUTS",
    "inspect_file",
    "linear_tables",
    "load_grid",
    "run_demo",
    "sweep_models",
    "train_model",
    "training_data",
]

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
             progress: Progress = _no_progress, stages: bool = True) -> dict[str, Any]:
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
    result = {"workdir": Path(workdir).name, "seed": seed, "raster": raster, "trips": trips_out,
              "step_tests": step_rows}
    if stages:
        result.update(_later_stages(workdir, plan, progress, seed))
    write_json(workdir / "simulation.json", result)
    return result


def _later_stages(workdir: Path, plan: list[_Trip], progress: Progress, seed: int
                  ) -> dict[str, Any]:
    """Inspect, linear tables, NARX training and residuals on the demo's files."""
    from o2diag.io import load_measurement
    from o2diag.narx import load

    train_files = [workdir / t.file for t in plan if t.file.startswith("train_")]
    steps = ["inspect", "linear", "train", "sweep", "residuals", "calibrate", "diagnose",
             "evaluate", "report"]
    figures = workdir / "figures"
    figures.mkdir(exist_ok=True)
    out: dict[str, Any] = {}
    for step in progress(steps, "later stages"):
        if step == "inspect":
            report = inspect_file(workdir / "wltc_healthy.mf4", raster=0.1, plots=figures)
            write_json(workdir / "inspect.json", {"kind": "inspection", "version": 1,
                                                  "files": [report]})
            out["inspect"] = {"lines": report["lines"], "pca_table": report["pca"]["table"]
                              if report["pca"] else None}
        elif step == "linear":
            tables = linear_tables(train_files, input_sets=[("air_mass", "fuel_mass"),
                                                            MODEL28_INPUTS], workdir=workdir,
                                   plots=figures)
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
            sweep = sweep_models(train_files, DEMO_SWEEP, epochs=40, workdir=workdir)
            out["sweep"] = [{k: r[k] for k in ("number", "r_train", "r_validation", "r_test",
                                               "closed_loop_fit_test")}
                            for r in sweep["rows"]]
        elif step == "residuals":
            from o2diag.monitor.residuals import generate_residuals

            model, meta = load(workdir / "model.o2m")
            rows = []
            for trip in plan:
                if trip.file.startswith("train_"):
                    continue
                rec = load_measurement(workdir / trip.file, raster=0.1)
                trace = generate_residuals(model, rec, meta["inputs"], meta["output"])
                r = trace.residual[trace.evaluable]
                rows.append({"file": trip.file, "label": trip.label,
                             "residual_rms": float(np.sqrt(np.mean(r ** 2))),
                             "residual_std": float(np.std(r))})
            out["residuals"] = rows
        elif step == "calibrate":
            out["calibration"] = _demo_calibration(workdir, seed)
        elif step == "diagnose":  # what the report shows: the verdicts and the trip records
            from o2diag.monitoring import diagnose_files, write_diagnoses

            tests = [workdir / t.file for t in plan if not t.file.startswith("train_")]
            write_diagnoses(diagnose_files(workdir / "model.o2m", tests,
                                           records=workdir / "trips"), workdir)
        elif step == "evaluate":
            out["evaluation"] = _demo_evaluation(workdir, seed)
        else:
            from o2diag.report.html import build_report

            out["report"] = str(build_report(workdir, workdir / "report.html"))
    write_json(workdir / "demo.json", out)
    return out


#: Rows of thesis Table 4.8 the demo trains (delay 3 and 5, one and two layers, LM and SCG).
DEMO_SWEEP = "thesis:3,14,23,28"

#: The demo's calibration fleet (healthy parts, varied trips and environments) and its fresh
#: evaluation fleet (never seen by the model nor the calibration).
DEMO_CALIBRATION_TRIPS = 10
DEMO_EVALUATION_TRIPS = 10


def _demo_calibration(workdir: Path, seed: int) -> dict[str, Any]:
    """Calibrate the demo's model on a simulated healthy fleet; write it into model.o2m."""
    from o2diag.monitoring import calibrate_fleet, simulated_specs
    from o2diag.narx import load, save

    model, meta = load(workdir / "model.o2m")
    specs = simulated_specs(DEMO_CALIBRATION_TRIPS, seed + 1000, n_aged=0, per_pattern=0,
                            non_sensor=0)
    cal = calibrate_fleet(model, meta, specs)
    meta["monitor"] = cal.to_dict()
    meta["enable"] = {"rule": cal.config.rule, "config": cal.config.to_dict()}
    meta["thresholds"] = {r: t["values"] for r, t in cal.thresholds.items()}
    save(model, workdir / "model.o2m", meta)
    result = {"kind": "calibration", "version": 1,
              "trips": [s["cycle"] for s in specs], "thresholds": cal.thresholds,
              "reference": cal.to_dict()["reference"], "held_out": cal.held_out}
    write_json(workdir / "calibration.json", result)
    return result


def _demo_evaluation(workdir: Path, seed: int) -> dict[str, Any]:
    """Evaluate the calibrated model on the demo's WLTC files and on a fresh fleet."""
    from o2diag.monitoring import evaluate_fleet, evaluate_labels, load_calibrated, simulated_specs

    files = evaluate_labels(workdir / "model.o2m", workdir / "labels.csv")
    model, meta, cal = load_calibrated(workdir / "model.o2m")
    fleet = evaluate_fleet(model, meta, cal, simulated_specs(DEMO_EVALUATION_TRIPS, seed + 2000,
                                                             n_aged=5, per_pattern=1,
                                                             non_sensor=1))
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


def _noise_stretches(recording: Any, channel: str, min_duration: float) -> Any:
    """Where the spectrum of λ means something: closed loop (or a ready sensor off its
    clamps), in stretches of at least ``min_duration`` seconds."""
    from o2diag.prep import select_runs

    if "closed_loop_active" in recording.channels:
        mask = recording["closed_loop_active"] > 0.5
    else:
        x = recording[channel]
        lo, hi = np.nanmin(x), np.nanmax(x)
        mask = np.isfinite(x) & (x > lo) & (x < hi)
        if "sensor_ready" in recording.channels:
            mask &= recording["sensor_ready"] > 0.5
    return select_runs(recording, mask, min_duration)


def inspect_file(path: str | Path, channel_map: Any = None, raster: float | None = None,
                 channel: str = "lambda_sensor", plots: Path | None = None,
                 delimiter: str | None = None, decimal: str | None = None) -> dict[str, Any]:
    """Load one measurement and describe it: channels and ranges, rates and gaps, narrow-band
    lines of ``channel`` (and whether they move with engine speed), PCA and input ranking.

    Parameters
    ----------
    path : path-like
        The measurement.
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float, optional
        Target raster [s]; files o2diag wrote keep theirs by default.
    channel : str
        The channel whose spectrum is analysed.
    plots : Path, optional
        Folder for the figures (spectrum, PCA explained variance, loadings).
    delimiter, decimal : str, optional
        CSV only: column separator and decimal mark (detected by default).
    """
    from o2diag.io import load_measurement
    from o2diag.io.channelmap import as_channel_map
    from o2diag.io.fallbacks import fuel_cut_source
    from o2diag.prep import derive_from_map, recording_spectrum, track_lines
    from o2diag.prep.trips import ENGINE_OFF_SPEED, TripRule, fuel_cut_events, split_trips
    from o2diag.select import principal_components, rank_inputs

    cmap = as_channel_map(channel_map)
    rec = derive_from_map(load_measurement(path, cmap, raster, delimiter=delimiter,
                                           decimal=decimal), cmap)
    checks = rec.metadata.get("time_checks", {})
    running = np.ones(rec.n_samples, bool)
    if "engine_speed" in rec.channels:
        running = np.nan_to_num(rec["engine_speed"]) >= ENGINE_OFF_SPEED
    channels = []
    for c in rec.channels:
        x = rec[c]
        finite = np.isfinite(x) & (running if running.any() else True)
        channels.append({
            "name": c, "unit": rec.units[c],
            "min": float(np.min(x[finite])) if finite.any() else None,
            "max": float(np.max(x[finite])) if finite.any() else None,
            "mean": float(np.mean(x[finite])) if finite.any() else None,
            "nan_share": float(1 - np.isfinite(x).mean()),
            "source_rate_hz": (1.0 / checks["channels"][c]["median_step"]
                               if c in checks.get("channels", {}) else 1.0 / rec.raster),
        })
    gaps = checks.get("gaps") or [[a.stop, b.start] for a, b in
                                  zip(rec.segments[:-1], rec.segments[1:], strict=True)]
    trips = split_trips(rec, TripRule.from_map(cmap))
    events = fuel_cut_events(rec)
    source = fuel_cut_source(rec)
    warnings = []
    if running.mean() < 0.995:
        warnings.append(f"{100 * (1 - running.mean()):.0f} % of the samples have the engine "
                        f"off (engine_speed < {ENGINE_OFF_SPEED:g} rpm): left out of the "
                        "channel statistics")
    if source is None:
        warnings.append("no fuel cut-off can be read: map a cut-off flag, an injection time "
                        "(injector_pulse_width), a fuel mass or flow, or the λ target "
                        "(lambda_setpoint)")
    elif not events:
        warnings.append(f"no fuel cut-off found (from {source})")
    made = set(rec.metadata.get("fallbacks", {})) | set(rec.metadata.get("derived", {}))
    for ch in channels:
        if ch["name"] in _WATCHED and ch["min"] is not None and ch["min"] == ch["max"] \
                and ch["name"] not in made:
            warnings.append(f"{ch['name']} is constant ({ch['min']:.4g}) while the engine runs")
    rates = [1.0 / r["median_step"] for r in checks.get("channels", {}).values()
             if r.get("median_step")]
    coolant = None
    if "coolant_temperature" in rec.channels:
        x = rec["coolant_temperature"][running] if running.any() else rec["coolant_temperature"]
        x = x[np.isfinite(x)]
        if x.size:
            coolant = {"start": float(x[0]), "end": float(x[-1]), "min": float(x.min()),
                       "max": float(x.max())}
    result: dict[str, Any] = {
        "kind": "inspection", "version": 1,
        "file": Path(path).name, "raster": rec.raster, "segments": len(rec.segments),
        "duration": rec.duration, "samples": rec.n_samples,
        "source_rate_hz": float(np.median(rates)) if rates else None,
        "logger": rec.metadata.get("logger"),
        "gaps": [{"start": g[0], "end": g[1], "length": g[1] - g[0]} for g in gaps],
        "channels": channels, "notes": rec.metadata.get("notes", []),
        "derived": rec.metadata.get("derived", {}),
        "fallbacks": rec.metadata.get("fallbacks", {}),
        "markers": len(rec.metadata.get("markers", [])),
        "trips": [{"index": t.index, "start": t.start, "stop": t.stop,
                   "duration": t.duration} for t in trips],
        "fuel_cut": {"source": source, "events": len(events),
                     "at_least_1s": sum(e["duration"] >= 1.0 for e in events),
                     "complete_at_least_1s": sum(e["duration"] >= 1.0 and e["complete"]
                                                 for e in events),
                     "list": events},
        "coolant": coolant, "engine_off_share": float(1 - running.mean()),
        "warnings": warnings,
        "lines": [], "pca": None, "ranking": [],
    }
    stem = Path(path).stem
    if channel in rec.channels:
        stretches = _noise_stretches(rec, channel, 20.0)
        if stretches is not None:
            n = round(20.0 / rec.raster)
            lines = track_lines(stretches, channel, min_duration=20.0)
            result["lines"] = [{"frequency": ln.frequency, "amplitude": ln.amplitude,
                                "prominence_db": ln.prominence_db,
                                "moves_with_operating_point": ln.moves_with_operating_point,
                                "by_operating_point": ln.by_operating_point} for ln in lines]
            if plots is not None:
                from o2diag.report.figures import plot_spectrum

                spec = recording_spectrum(stretches, channel, nperseg=n)
                plot_spectrum(spec, lines, plots / f"{stem}_spectrum.png",
                              f"{stem}: {channel}", rec.units[channel])
    try:
        pca = principal_components(rec)
    except O2DiagErrorAlias:
        pca = None
    if pca is not None:
        result["pca"] = {**pca.to_dict(), "table": pca.table()}
        if plots is not None:
            from o2diag.report.figures import plot_explained_variance, plot_loadings

            plot_explained_variance(pca, plots / f"{stem}_pca_explained.png")
            plot_loadings(pca, plots / f"{stem}_pca_loadings.png")
    if channel in rec.channels:
        result["ranking"] = [{"channel": r.channel, "correlation": r.correlation,
                              "lag": r.lag, "reason": r.reason}
                             for r in rank_inputs(rec, channel)]
    return result


def linear_tables(files: Sequence[str | Path], channel_map: Any = None,
                  raster: float | None = 0.1, input_sets: Sequence[Sequence[str]] | None = None,
                  by: str | None = "engine_speed", output: str = "lambda_sensor",
                  plots: Path | None = None, workdir: Path | None = None) -> dict[str, Any]:
    """The thesis's linear tables (4.2–4.7) for measurements, with Figs 4.8–4.14.

    Parameters
    ----------
    files : sequence of path-like
        Mapping data (several files count as several experiments).
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float, optional
        Model raster T_s [s] (default 0.1 s, DESIGN.md §2.1).
    input_sets : sequence of sequences of str, optional
        Input combinations; default those of :data:`o2diag.ident.tables.DEFAULT_INPUT_SETS`.
    by : str or None
        Operating-point channel for the ranges.
    output : str
        Modelled channel.
    plots : Path, optional
        Folder for the figures.
    workdir : Path, optional
        Folder for ``linear.json`` and ``linear.csv``.
    """
    from o2diag.ident.tables import linear_fit_table
    from o2diag.io import load_measurement

    recs = [load_measurement(f, channel_map, raster) for f in files]
    table = linear_fit_table(recs, input_sets, output=output, by=by)
    if plots is not None:
        from o2diag.report.figures import plot_best_fit, plot_structure_search

        for k, (inputs, search) in enumerate(table.searches.items(), start=1):
            plot_structure_search(search, plots / f"linear_arx_structure_{k}.png",
                                  f"ARX on {', '.join(inputs)}")
        for k, (inputs, (time, y, sims)) in enumerate(table.validation.items(), start=1):
            plot_best_fit(time, y, sims, plots / f"linear_best_fit_{k}.png",
                          f"{output} from {', '.join(inputs)}")
    result = {"kind": "linear", "version": 1, **table.to_dict()}
    result["files"] = [Path(f).name for f in files]
    if workdir is not None:
        write_json(workdir / "linear.json", result)
        table.write_csv(workdir / "linear.csv")
    return result


#: Channels whose being constant while the engine runs makes a log useless for the model.
_WATCHED = ("engine_speed", "air_mass", "fuel_mass", "maf", "rail_pressure", "throttle",
            "manifold_pressure", "lambda_controller", "lambda_sensor", "coolant_temperature")

#: A closed-loop fit on the training data below this is reported as weak [%].
WEAK_FIT_PERCENT = 50.0

#: The thesis's NARX inputs (DESIGN.md §2.2).
MODEL28_INPUTS = ("air_mass", "fuel_mass", "maf", "rail_pressure", "lambda_controller")


def training_data(recordings: Sequence[Any], inputs: Sequence[str], output: str,
                  min_duration: float) -> tuple[list[Any], list[Any], dict[str, Any]]:
    """Input and output segments where the output is a valid sensor response (no fuel
    cut-off, sensor ready), with the ranges the model file records.

    Parameters
    ----------
    recordings : sequence of Recording
        On one raster.
    inputs : sequence of str
        Input channels.
    output : str
        Output channel.
    min_duration : float
        Shortest stretch used. [s]
    """
    from o2diag.prep.segments import valid_output_stretches

    us, ys = [], []
    for rec in recordings:
        part = valid_output_stretches(rec, output, min_duration)
        if part is None:
            continue
        for seg in part.segments:
            us.append(np.column_stack([seg.data[c] for c in inputs]))
            ys.append(seg.data[output])
    if not us:
        raise O2DiagErrorAlias(f"no stretch of {min_duration} s with a valid {output} in the "
                               "training data")
    raster = recordings[0].raster
    allu, ally = np.vstack(us), np.concatenate(ys)
    slope = np.concatenate([np.abs(np.diff(y)) / raster for y in ys])
    ranges = {c: [float(np.min(allu[:, j])), float(np.max(allu[:, j]))]
              for j, c in enumerate(inputs)}
    ranges[output] = [float(ally.min()), float(ally.max())]
    ranges[f"|d{output}/dt|"] = [0.0, float(slope.max())]
    return us, ys, ranges


def train_model(files: Sequence[str | Path], output_path: Path, channel_map: Any = None,
                raster: float = 0.1, inputs: Sequence[str] | None = None,
                output: str = "lambda_sensor", delays: int = 5,
                hidden: tuple[int, ...] = (8, 8), trainer: str = "lm", restarts: int = 1,
                epochs: int = 1000, random_state: int = 0, training: str = "open",
                plots: Path | None = None) -> dict[str, Any]:
    """Train a NARX of the healthy sensor on measurements and write the model file.

    Parameters
    ----------
    files : sequence of path-like
        Training measurements (the thesis: steady-state map and sweeps).
    output_path : Path
        The ``.o2m`` file to write.
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float
        Model raster T_s. [s]
    inputs : sequence of str, optional
        Input channels; default the thesis's (air, fuel, MAF, rail pressure, λ controller),
        falling back to those the files have.
    output : str
        Modelled channel.
    delays : int
        Input and feedback delays (lags 1 … delays). [samples]
    hidden : tuple of int
        Neurons per hidden layer.
    trainer : str
        ``lm``, ``br``, ``scg`` or ``gdx``.
    restarts : int
        Initialisations tried; the best closed-loop simulation on training data is kept.
    epochs : int
        Largest number of epochs.
    random_state : int
        Seed of the initial weights.
    training : str
        ``"open"`` or ``"closed"`` (closed-loop fine-tuning after the open-loop training).
    plots : Path, optional
        Folder for Figs 4.18–4.20.
    """
    from o2diag.ident import fit_percent
    from o2diag.io.channelmap import as_channel_map, store_channel_map
    from o2diag.narx import NARX, save
    from o2diag.prep.trips import load_trips

    cmap = as_channel_map(channel_map)
    # the trips of every file: engine-off stretches between drives are no training data
    recs = [recs_[0] for f in files for _, recs_ in load_trips(f, cmap, (raster,))]
    notes = []
    wanted = list(inputs) if inputs else list(MODEL28_INPUTS)
    present = [c for c in wanted if all(c in r.channels for r in recs)]
    if inputs and present != wanted:
        missing = sorted(set(wanted) - set(present))
        raise O2DiagErrorAlias(f"input(s) {missing} not in every training file")
    if not present:
        raise O2DiagErrorAlias(f"none of the inputs {wanted} is in the training files")
    if present != wanted:
        notes.append(f"inputs {sorted(set(wanted) - set(present))} are not logged; "
                     f"training on {present}")
    us, ys, ranges = training_data(recs, present, output, max(3.0, 3 * delays * raster))
    _log.info("training a NARX %s on %d samples in %d stretches of %d file(s), inputs %s",
              "-".join(map(str, hidden)), sum(y.size for y in ys), len(ys), len(recs), present)
    model = NARX(delays, delays, hidden, trainer=trainer, epochs=epochs, restarts=restarts,
                 random_state=random_state, training=training).fit(us, ys)
    if plots is not None:
        from o2diag.prep.segments import block_split_indices
        from o2diag.report.figures import plot_narx_splits, plot_regression

        k = model.max_lag_
        blocks: dict[str, tuple[list[Any], list[Any]]] = {"train": ([], []), "val": ([], []),
                                                          "test": ([], [])}
        for y, p in zip(ys, model.predict(us, ys), strict=True):
            for name, sl in zip(blocks, block_split_indices(y.size - k), strict=True):
                blocks[name][0].append(y[k:][sl])
                blocks[name][1].append(p[k:][sl])
        splits = {n: (np.concatenate(a), np.concatenate(b)) for n, (a, b) in blocks.items()
                  if sum(x.size for x in a) > 2}
        plot_narx_splits(splits, plots / "narx_blocks.png")
        plot_regression(splits, plots / "narx_regression.png")
    sims = model.simulate(us, [y[: model.max_lag_] for y in ys])
    fit_sim = fit_percent(np.concatenate(ys), np.concatenate(sims))
    span = delays * raster
    notes.append(f"tapped delays span {span:.2f} s; they must cover the largest transport "
                 "delay plus about 3 τ of the training data (idle: ≈ 0.35 + 3 × 0.15 s)")
    metadata = {
        "raster": raster, "resampling": "zero-phase anti-aliased, linear interpolation",
        "channel_map": store_channel_map(cmap),
        "loggers": sorted({str(r.metadata["logger"]) for r in recs
                           if r.metadata.get("logger")}),
        "inputs": present, "output": output, "training_files": [Path(f).name for f in files],
        "training_ranges": ranges, "closed_loop_fit_percent_train": fit_sim,
        "preprocessing": {"scaling": "min-max (eq. 4.5) on the training blocks",
                          "excluded": "fuel cut-off, sensor not ready"},
        "enable": None, "thresholds": None, "notes": notes,
        "warnings": ([f"the closed-loop fit on the training data is {fit_sim:.0f} % (below "
                      f"{WEAK_FIT_PERCENT:g} %): λ̂ hardly follows λ in free run, so the "
                      "residual rules (thesis, residual_events) will judge weakly"]
                     if not fit_sim >= WEAK_FIT_PERCENT else []),
    }
    save(model, output_path, metadata)
    return {"kind": "training", "version": 1,
            "model": str(output_path), "inputs": present, "output": output,
            "channel_map": cmap.name if cmap is not None else None,
            "trips": len(recs),
            "delays": delays, "hidden": list(hidden), "trainer": trainer,
            "metrics": model.metrics_, "closed_loop_fit_percent_train": fit_sim,
            "stop": model.history_.stop, "epochs": len(model.history_.train),
            "notes": notes, "warnings": metadata["warnings"]}


def load_grid(spec: str) -> list[Any]:
    """``"thesis"`` (Table 4.8), some of its rows (``"thesis:14,28"``), or a TOML file of
    ``[[config]]`` tables with ``number``, ``delay``, ``hidden`` (list), ``trainer`` and
    optionally ``learning_rate``.

    Parameters
    ----------
    spec : str
        The preset name or the file.
    """
    import tomllib

    from o2diag.narx.sweep import THESIS_GRID, SweepConfig

    if spec == "thesis":
        return list(THESIS_GRID)
    if spec.startswith("thesis:"):
        try:
            numbers = [int(v) for v in spec.split(":", 1)[1].split(",") if v.strip()]
        except ValueError:
            raise O2DiagErrorAlias(f"grid {spec!r} must read like thesis:14,28") from None
        rows = {c.number: c for c in THESIS_GRID}
        unknown = sorted(set(numbers) - set(rows))
        if unknown or not numbers:
            raise O2DiagErrorAlias(f"grid {spec!r}: Table 4.8 has no row(s) {unknown}; rows "
                                   f"are {min(rows)}–{max(rows)}")
        return [rows[n] for n in numbers]
    try:
        data = tomllib.loads(Path(spec).read_text(encoding="utf-8"))
    except OSError as exc:
        raise O2DiagErrorAlias(f"{spec}: cannot read the grid ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise O2DiagErrorAlias(f"{spec}: not valid TOML ({exc})") from None
    configs = []
    for i, entry in enumerate(data.get("config", []), start=1):
        try:
            configs.append(SweepConfig(int(entry.get("number", i)), int(entry["delay"]),
                                       tuple(int(h) for h in entry["hidden"]),
                                       float(entry.get("learning_rate", 0.01)),
                                       str(entry["trainer"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise O2DiagErrorAlias(f"{spec}: [[config]] {i} needs delay, hidden and trainer "
                                   f"({exc})") from None
    if not configs:
        raise O2DiagErrorAlias(f"{spec}: no [[config]] table")
    return configs


def sweep_models(files: Sequence[str | Path], grid: str = "thesis", channel_map: Any = None,
                 raster: float = 0.1, inputs: Sequence[str] | None = None,
                 output: str = "lambda_sensor", epochs: int = 200, workers: int | None = None,
                 scheduler: str | None = None, workdir: Path | None = None,
                 progress: Any = None) -> dict[str, Any]:
    """Run the NARX configuration search on measurements (thesis Table 4.8).

    Parameters
    ----------
    files : sequence of path-like
        Training measurements.
    grid : str
        ``"thesis"`` or a TOML grid file (:func:`load_grid`).
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float
        Model raster T_s. [s]
    inputs : sequence of str, optional
        Input channels; default the thesis's, those logged.
    output : str
        Modelled channel.
    epochs : int
        Epoch cap for every trainer.
    workers : int, optional
        Local dask cluster size.
    scheduler : str, optional
        Address of an existing dask scheduler.
    workdir : Path, optional
        Folder for ``sweep.json`` and ``sweep.csv``.
    progress : callable, optional
        Wraps the iteration over finished rows.
    """
    from dataclasses import asdict

    from o2diag.io import load_measurement
    from o2diag.narx.sweep import run_sweep, sweep_csv

    configs = load_grid(grid)
    recs = [load_measurement(f, channel_map, raster) for f in files]
    wanted = list(inputs) if inputs else list(MODEL28_INPUTS)
    present = [c for c in wanted if all(c in r.channels for r in recs)]
    if not present:
        raise O2DiagErrorAlias(f"none of the inputs {wanted} is in the files")
    longest = max(c.delay for c in configs)
    us, ys, _ = training_data(recs, present, output, max(3.0, 3 * longest * raster))
    rows = run_sweep(us, ys, configs, epochs=epochs, workers=workers, scheduler=scheduler,
                     progress=progress)
    result = {"kind": "sweep", "version": 1,
              "files": [Path(f).name for f in files], "inputs": present, "epochs": epochs,
              "rows": [asdict(r) for r in rows]}
    if workdir is not None:
        write_json(workdir / "sweep.json", result)
        write_text(workdir / "sweep.csv", sweep_csv(rows))
    return result
