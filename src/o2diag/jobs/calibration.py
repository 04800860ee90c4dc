"""``o2diag calibrate``: the monitor's thresholds from the user's healthy logs, written into the
model file, with what is weak about them."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from o2diag.exceptions import ParameterError
from o2diag.io.channelmap import (
    store_channel_map,
)
from o2diag.jobs._shared import (
    Progress,
    _analyse_files,
    _cut_off_notes,
    _flatten,
    resolve_channel_map,
)
from o2diag.monitor.calibration import Calibration, budget_line, calibrate, not_capable
from o2diag.monitor.config import MonitorConfig, window_samples
from o2diag.monitor.stats import clopper_pearson
from o2diag.prep.trips import CALIBRATION_PIECE, TripRule

__all__ = ["FEW_TRIPS", "WIDE_RESIDUAL_THRESHOLD", "calibrate_model", "calibration_warnings"]

_log = logging.getLogger(__name__)


def calibrate_model(model_path: str | Path, healthy: Sequence[str | Path],
                    faulty: Sequence[str | Path] = (), output: str | Path | None = None,
                    channel_map: Any = None, config: MonitorConfig | None = None,
                    workers: int | None = None, scheduler: str | None = None,
                    progress: Progress | None = None, window: str | int | None = None,
                    trip_pause: float | None = None, trip_length: float | None = None,
                    rule: str | None = None, inject: bool = False) -> dict[str, Any]:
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
        How logs split into trips [s]; default the channel map's. Where neither gives a
        length and the logs hold fewer than two healthy trips, the drives are cut into pieces
        of :data:`~o2diag.prep.trips.CALIBRATION_PIECE` (said in the notes and stored with
        the calibration, so that diagnosis cuts logs the same way).
    rule : str, optional
        The default decision rule; overrides ``config``'s. None: ``config``'s rule, or
        ``residual_events`` when no healthy trip shows a fuel cut-off answer (said in the
        notes).
    inject : bool
        Also make threshold parts from the healthy logs: copies of every healthy trip with
        each of the six patterns injected at the must-detect severity, and one with the
        worst acceptable sensor (ΔT_pass and k_pass in both directions;
        :func:`o2diag.jobs.injection.threshold_parts`); the directional thresholds then sit
        between the healthy and worst-acceptable answers and the must-detect copies' instead
        of at the grey zone's middle.
    """
    from o2diag.narx import load, save

    model, meta = load(model_path)
    config = config or MonitorConfig()
    if rule is not None:
        config = replace(config, rule=rule)
    if window is not None:
        config = replace(config, window=window_samples(window, float(meta.get("raster", 0.1))))
    cmap, map_note = resolve_channel_map(meta, channel_map, model_path)
    trips = TripRule.from_map(cmap, trip_pause, trip_length)
    per_file = _analyse_files([*healthy, *faulty], model, meta, config, cmap, workers,
                              scheduler, progress, trips)
    good = _flatten(per_file[:len(healthy)])
    cut_note = None
    if len(good) < 2 and trips.length is None:
        # one long drive: calibrate on pieces of it, and diagnose with the same pieces; a
        # drive shorter than two pieces is halved (pieces of at least 2 × min_duration)
        longest = max((a.duration for a in good), default=0.0)
        piece = CALIBRATION_PIECE
        if longest < 2 * CALIBRATION_PIECE and longest >= 4 * trips.min_duration:
            piece = float(math.ceil(longest / 2))
        trips = replace(trips, length=piece)
        cut_note = (f"{len(good)} healthy trip(s) in {len(healthy)} file(s): drives cut into "
                    f"pieces of at most {piece:g} s to calibrate on "
                    "(--trip-length to choose); diagnose cuts logs the same way"
                    + (f"; pieces this short ({piece:g} s against the usual "
                       f"{CALIBRATION_PIECE:g} s) hold few overruns each: the thresholds are "
                       "weak" if piece < CALIBRATION_PIECE else ""))
        per_file = _analyse_files([*healthy, *faulty], model, meta, config, cmap, workers,
                                  scheduler, progress, trips)
        good = _flatten(per_file[:len(healthy)])
    bad = _flatten(per_file[len(healthy):])
    if len(good) < 2:
        raise ParameterError(
            f"calibration needs at least 2 healthy trips, got {len(good)} from "
            f"{len(healthy)} file(s) (a trip ends where the engine is off or the log pauses "
            f"for more than {trips.pause:g} s"
            + (f", and pieces are at most {trips.length:g} s" if trips.length else "")
            + "); give more logs, or cut a long drive into shorter pieces with "
            "--trip-length SECONDS")
    if cut_note is not None:
        _log.warning(cut_note)
    if inject:
        from o2diag.jobs.injection import injected_analyses, threshold_parts

        faults = threshold_parts(config)
        copies = [a for a, _ in injected_analyses(healthy, model, meta, config, faults, cmap,
                                                  trips, workers, scheduler, progress)]
        bad = [*bad, *copies]
        injected_note = (f"{len(copies)} injected copies of the healthy trips (six patterns at "
                         f"ΔT {config.must_detect_delay:g} s / k "
                         f"{config.must_detect_factor:g}, and a worst-acceptable part at ΔT "
                         f"{config.must_pass_delay:g} s with k {config.must_pass_factor:g} in "
                         "both directions, on φ = 1/λ at the log's raster) place the "
                         "directional thresholds")
    notes = [f"channel map: {map_note}", *_cut_off_notes(good)]
    if inject:
        notes.append(injected_note)
    if cut_note is not None:
        notes.append(cut_note + ": pieces are not OBD driving cycles")
    elif trips.length is not None:
        notes.append(f"drives cut into pieces of at most {trips.length:g} s (the map's "
                     "trip_length or --trip-length): pieces are not OBD driving cycles")
    cal = calibrate(good, config, bad, model_fit=meta.get("closed_loop_fit_percent_test"))
    if not cal.rule(config.rule).calibrated:
        # the combined rule is uncalibrated when both its parts are: their notes say why
        parts = (("active", "transitions", "model") if config.rule == "combined"
                 else (config.rule,))
        why = "; ".join(n for r in parts for n in cal.thresholds[r].get("notes", []))
        fallback = next((r for r in ("model", "residual_events") if cal.rule(r).calibrated),
                        None)
        if rule is None and config.rule in ("transitions", "combined") and \
                fallback is not None:
            config = replace(config, rule=fallback)
            cal = replace(cal, config=config)
            notes.append(f"default rule {fallback}: {why}")
        elif rule is None:
            # no rule decides on these logs: the calibration is kept, and every verdict with
            # it is not_evaluated, saying why (never ok without evidence)
            notes.append(f"no rule can be calibrated on these {len(good)} healthy trips "
                         f"({why}): every trip diagnosed with this calibration is "
                         "not_evaluated; give more healthy logs (with fuel cut-offs) to "
                         "calibrate")
        else:
            raise ParameterError(f"rule {config.rule} cannot be calibrated on these "
                                 f"{len(good)} healthy trips: {why}")
    elif config.rule == "combined" and not cal.rule("transitions").calibrated:
        by = [what for name, what in (("active", "the active test's answers"),
                                      ("model", "the model-based estimates"))
              if cal.rule(name).calibrated]
        notes.append("no fuel cut-off answers to calibrate on ("
                     + "; ".join(cal.thresholds["transitions"].get("notes", []))
                     + f"): the combined rule decides by {' and '.join(by)} alone")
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
            "data": cal.data, "budget_line": budget_line(cal.data.get("budget")),
            "trips": {"healthy": len(good), "faulty": len(bad),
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
    if not cal.rule(cfg.rule).calibrated:
        out.append(f"the rule {cfg.rule} is not calibrated: every trip diagnosed with this "
                   "calibration is not_evaluated")
    for d, why in not_capable(cal, cfg.rule).items():
        out.append(f"not capable in the {d.replace('_', '-')} direction: {why}; diagnose "
                   "says not_evaluated there unless it finds a fault")
    for name in ("active", "transitions", "model"):
        values = cal.thresholds[name]["values"]
        detect = cal.thresholds[name].get("must_detect_tau_factor") or {}
        for d, v in (values or {}).items():
            if v["extra_delay_s"] >= cfg.must_detect_delay:
                out.append(f"{name}, {d.replace('_', '-')}: the extra-dead-time threshold "
                           f"{v['extra_delay_s']:.3f} s is at or above the must-detect ΔT "
                           f"{cfg.must_detect_delay:g} s: a must-detect delay can pass")
            level = float(detect.get(d, cfg.must_detect_factor))
            if v["tau_factor"] >= level:
                out.append(f"{name}, {d.replace('_', '-')}: the time-constant threshold "
                           f"{v['tau_factor']:.2f} is at or above what a must-detect sensor "
                           f"(k {cfg.must_detect_factor:g}) reads here, {level:.2f}: a "
                           "must-detect slow sensor can pass")
    for rule in ("thesis", "residual_events"):
        v = cal.thresholds[rule]["values"]
        if not v or v["J_mu"] is None:
            continue
        wide = [f"{symbol} {v[key]:.3f} λ" for key, symbol in (("J_mu", "J_μ"),
                                                               ("J_sigma", "J_σ"))
                if v[key] > WIDE_RESIDUAL_THRESHOLD]
        if wide:
            out.append(f"{rule}: {' and '.join(wide)} {'is' if len(wide) == 1 else 'are'} "
                       f"wider than {WIDE_RESIDUAL_THRESHOLD:g} λ: the model's own error on "
                       "these trips is that large, and few faults will cross "
                       f"{'it' if len(wide) == 1 else 'them'}")
    for name in ("active", "transitions", "model", "combined"):
        worst = cal.held_out.get(name, {}).get("must_pass_copies_failed")
        if worst and worst["count"]:
            out.append(f"{name}: {worst['count']} of {worst['n']} worst-acceptable copies of the "
                       f"healthy trips (ΔT {cfg.must_pass_delay:g} s and k "
                       f"{cfg.must_pass_factor:g} in both directions) fail: a sensor at the "
                       "specification's limit can be called faulty")
    for name in ("active", "transitions", "combined"):
        found = cal.held_out.get(name, {}).get("must_detect_copies_found")
        if found and found["count"] < found["n"]:
            out.append(f"{name}: {found['count']} of {found['n']} must-detect copies of the "
                       "healthy trips (the six patterns injected) are found by the "
                       "thresholds they placed: a must-detect part like those missed can pass "
                       "on this car")
    if n_healthy < FEW_TRIPS:
        upper = clopper_pearson(0, n_healthy)[1]
        out.append(f"{n_healthy} healthy trips: 0 false alarms in {n_healthy} bound the "
                   f"per-trip rate only below {upper:.3f} (the 95 % Clopper–Pearson "
                   "interval's upper end); calibrate on more trips for a rate you can defend")
    return out
