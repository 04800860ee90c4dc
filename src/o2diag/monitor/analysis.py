"""Everything the monitor measures on one trip, before any threshold: the sensor's answers to
fuel cut-offs and to an active test's set-point steps, the closed-loop residual and its
windows, plausibility, the IUMPR denominator.

The analysis depends on the model and the configuration only; thresholds are applied by
:mod:`o2diag.monitor.calibration` and :mod:`o2diag.monitor.diagnose`, so one analysis serves
calibration, diagnosis and evaluation alike.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag._timing import timed
from o2diag.monitor.active import find_active_answers
from o2diag.monitor.asymmetry import RiseShare, rise_share
from o2diag.monitor.config import (
    COARSE_LOG,
    FOLLOW_CLIP,
    FOLLOW_LAG,
    FOLLOW_MOVES,
    FOLLOW_SAMPLES,
    MAD_TO_SD,
    OFF_SAMPLES,
    OFF_SHARE,
    MonitorConfig,
)
from o2diag.monitor.estimation import stretch_estimates
from o2diag.monitor.iumpr import IumprDefinition, iumpr_denominator
from o2diag.monitor.reference import ModelEstimate
from o2diag.monitor.residuals import ResidualTrace, generate_residuals
from o2diag.monitor.transitions import RICH_TO_LEAN, Transition, find_transitions
from o2diag.monitor.windows import ResidualWindow, event_windows, lambda_steps, steady_windows
from o2diag.recording import Recording, fuel_cut_source

__all__ = ["TripAnalysis", "analyse_trip", "coarse_log"]


@dataclass
class TripAnalysis:
    """What one trip showed.

    Attributes
    ----------
    name : the trip (file name)
    duration : [s]
    transitions : every fuel cut-off entry and exit, with the reason where not evaluable
    trace : the closed-loop residual on T_s
    steady : the thesis's windows
    events : residual windows after λ events
    implausible : why the reading is not a working sensor's, or None
    mixture_bias : median residual in steady closed loop (a mixture fault, not the sensor) [-]
    iumpr : the denominator's conditions (:func:`~o2diag.monitor.iumpr.iumpr_denominator`)
    file : the file the trip came from
    trip : the trip's 1-based index in its file
    trip_start, trip_stop : the trip's span in the file's time [s]
    fuel_cut_source : where the cut-off flag came from (``"flag"``, a fuel channel,
        ``"lambda_setpoint"``), None where the log shows no cut-off
    logger : the logger and its version, where the log's header says
    model_estimates : ΔT̂ and k̂ per stretch and direction through the healthy-sensor model,
        each direction fitted alone (they detect)
    joint_estimates : the same stretches with both directions fitted together (they name
        the direction: :func:`~o2diag.monitor.estimation.estimate_fault_parameters_jointly`)
    injected : the fault pattern injected into this copy of a recorded trip
        (:func:`o2diag.faults.box.inject_fault`), None for a trip as logged
    rise_share : how the reading moved in closed loop (:func:`~o2diag.monitor.asymmetry.
        rise_share`), None where it hardly did
    piece : the trip is a piece cut from a longer drive (:attr:`o2diag.prep.trips.TripRule.
        length`), not a driving cycle of its own
    timings : wall time of each stage of the analysis (``reading`` and resampling, a share
        of its file's; ``answers``, the fuel cut-off and active-test answers;
        ``residuals``, the model's closed-loop run; ``estimation``, the model-based
        estimates) [s]
    active : every step of the logged λ set point (an active A/F test's edges) and the
        sensor's answer to it (:func:`~o2diag.monitor.active.find_active_answers`)
    """

    name: str
    duration: float
    transitions: list[Transition]
    trace: ResidualTrace
    steady: list[ResidualWindow]
    events: list[ResidualWindow]
    implausible: str | None
    mixture_bias: float | None
    iumpr: dict[str, Any] = field(default_factory=dict)
    file: str = ""
    trip: int = 1
    trip_start: float | None = None
    trip_stop: float | None = None
    fuel_cut_source: str | None = "flag"
    logger: str | None = None
    model_estimates: list[ModelEstimate] = field(default_factory=list)
    injected: str | None = None
    joint_estimates: list[ModelEstimate] = field(default_factory=list)
    rise_share: RiseShare | None = None
    piece: bool = False
    timings: dict[str, float] = field(default_factory=dict)
    active: list[Transition] = field(default_factory=list)


def _value_at(recording: Recording, name: str, t: float) -> float:
    for seg in recording.segments:
        if seg.start - 1e-9 <= t <= seg.stop + 1e-9 and name in seg.data:
            return float(np.interp(t, seg.time, seg.data[name]))
    return float("nan")


def _enable(transitions: list[Transition], recording: Recording, config: MonitorConfig
            ) -> list[Transition]:
    """Mark the answers the enable conditions exclude (cold engine, sensor not ready)."""
    out = []
    for tr in transitions:
        reason = tr.reason
        if not reason and "coolant_temperature" in recording.channels:
            if _value_at(recording, "coolant_temperature", tr.time) < config.coolant_min:
                reason = f"coolant below {config.coolant_min:g} °C"
        if not reason and "sensor_ready" in recording.channels:
            if _value_at(recording, "sensor_ready", tr.time) < 0.5:
                reason = "sensor not ready"
        out.append(replace(tr, reason=reason) if reason != tr.reason else tr)
    return out


def _off_set_point(recording: Recording, running: np.ndarray, config: MonitorConfig,
                   output: str) -> str | None:
    """A reading far from the set point through the whole trip while the λ controller makes
    no correction: in closed loop a working sensor's reading is driven back to the set point,
    so this reading is not the gas's (a sensor stuck at a plausible-looking value)."""
    if "lambda_controller" not in recording.channels:
        return None
    mask = running.copy()
    if "closed_loop_active" in recording.channels:
        mask &= recording["closed_loop_active"] > 0.5
    if mask.sum() < OFF_SAMPLES:
        return None
    lam = recording[output][mask]
    ctl = recording["lambda_controller"][mask]
    logged = ("lambda_setpoint" in recording.channels
              and "lambda_setpoint" not in recording.metadata.get("fallbacks", {}))
    setpoint = recording["lambda_setpoint"][mask] if logged else np.ones(lam.size)
    limit = config.implausible_offset * (1.0 if logged else 2.0)
    far = np.abs(lam - setpoint) > limit
    neutral = np.abs(ctl - 1.0) < config.neutral_band
    if far.mean() >= OFF_SHARE and neutral.mean() >= OFF_SHARE:
        return (f"{output} reads {float(np.median(lam)):.3g} against a set point of "
                f"{float(np.median(setpoint)):.3g}{'' if logged else ' (assumed)'} on "
                f"{100 * far.mean():.0f} % of the trip's closed-loop samples while the λ "
                f"controller makes no correction (factor {float(np.median(ctl)):.3f}): the "
                "loop would drive a working sensor back to its set point, so the reading is "
                "not the gas's")
    return None


def _winsorized(x: NDArray[np.float64], ok: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``x`` clipped at ±:data:`~o2diag.monitor.config.FOLLOW_CLIP` robust standard deviations
    of its ``ok`` samples (about its median), so that a few large swings do not make the
    correlation."""
    v = x[ok]
    if v.size == 0:
        return x
    centre = float(np.median(v))
    scale = MAD_TO_SD * float(np.median(np.abs(v - centre)))
    if not scale > 0:
        return x
    out: NDArray[np.float64] = np.clip(x, centre - FOLLOW_CLIP * scale,
                                       centre + FOLLOW_CLIP * scale)
    return out


def _does_not_follow(trace: ResidualTrace, raster: float, metadata: Mapping[str, Any],
                     config: MonitorConfig, output: str) -> str | None:
    """A reading that does not follow λ̂ in sign or timing: the correlation of the fast parts
    (the ``model_detrend`` moving mean removed) of λ and λ̂, at the best lag up to 2 s, stays
    below ``follow_correlation`` on most of the trip's stretches (``model_stretch``: their
    median). Only with a model whose held-out fit reaches ``model_min_fit``: λ̂ is then what
    the engine's fuelling makes, and a working sensor, however late or slow, moves with it.
    Stretch by stretch, not over the whole trip: a few seconds where the model's free run
    strays far (its fast part is then much larger than the reading's) must not outweigh the
    rest of a trip on which the reading follows. For the same reason each stretch's fast
    parts are clipped at three robust standard deviations of their own before they are
    correlated: where the free run strays on many short swings, the reading's correlation
    with the rest of λ̂ decides, and a slow sensor (k 4.5) that follows is not called
    implausible. A reading of noise alone stays uncorrelated however it is clipped."""
    fit = metadata.get("closed_loop_fit_percent_test")
    if fit is None or not float(fit) >= config.model_min_fit:
        return None
    ok = np.isfinite(trace.measured) & np.isfinite(trace.predicted) & trace.in_range
    if ok.sum() < FOLLOW_SAMPLES:
        return None
    width = max(3, round(config.model_detrend / raster))
    kernel = np.ones(width) / width

    def fast(x: NDArray[np.float64]) -> NDArray[np.float64]:
        filled = np.where(ok, x, 0.0)
        weight = np.convolve(ok.astype(float), kernel, mode="same")
        mean = np.convolve(filled, kernel, mode="same") / np.maximum(weight, 1e-9)
        out: NDArray[np.float64] = np.where(ok, x - mean, 0.0)
        return out

    lam, hat = fast(trace.measured), fast(trace.predicted)
    if float(np.std(hat[ok])) < FOLLOW_MOVES:
        return None
    size = max(round(config.model_stretch / raster), FOLLOW_SAMPLES)
    lags = max(1, round(FOLLOW_LAG / raster))
    found = []
    for a in range(0, lam.size, size):
        b = min(lam.size, a + size)
        best = _best_correlation(lam[a:b], hat[a:b], ok[a:b], lags)
        if best is not None:
            found.append(best)
    if not found:  # no stretch long enough: the whole trip as one
        whole = _best_correlation(lam, hat, ok, lags)
        found = [] if whole is None else [whole]
    if not found:
        return None
    typical = float(np.median(found))
    if typical < config.follow_correlation:
        below = sum(c < config.follow_correlation for c in found)
        return (f"{output} does not follow the model's λ̂: the correlation of their "
                f"fast parts is {typical:.2f} at the best lag up to {FOLLOW_LAG:g} s on the "
                f"typical stretch (below {config.follow_correlation:g} on {below} of "
                f"{len(found)} stretches, {int(ok.sum())} samples; a working sensor, even a "
                "late or slow one, moves with the engine's fuelling)")
    return None


def _best_correlation(lam: NDArray[np.float64], hat: NDArray[np.float64],
                      ok: NDArray[np.bool_], lags: int) -> float | None:
    """The largest correlation of ``lam`` with ``hat`` delayed by 0 … ``lags`` samples, on
    the samples where both are ``ok``, each first clipped (:func:`_winsorized`); None where
    fewer than the check needs."""
    lam, hat = _winsorized(lam, ok), _winsorized(hat, ok)
    best: float | None = None
    for lag in range(0, lags + 1):
        both = ok[lag:] & ok[:ok.size - lag]
        if both.sum() < FOLLOW_SAMPLES:
            break
        x, y = lam[lag:][both], hat[:hat.size - lag][both]
        den = float(np.sqrt(np.sum(x * x) * np.sum(y * y)))
        if den > 0:
            value = float(np.sum(x * y)) / den
            best = value if best is None else max(best, value)
    return best


def _implausible(recording: Recording, transitions: list[Transition],
                 config: MonitorConfig, output: str) -> str | None:
    lam = recording[output]
    running = np.isfinite(lam)
    if "engine_speed" in recording.channels:
        running &= recording["engine_speed"] > config.running_speed
    if "fuel_cut" in recording.channels:
        running &= recording["fuel_cut"] < 0.5
    if running.sum() < 10:
        return None
    values = lam[running]
    if float(np.std(values)) < config.stuck_std:
        return (f"{output} stuck at {float(np.median(values)):.4g} while the engine runs "
                f"({running.sum()} samples)")
    off = _off_set_point(recording, running, config, output)
    if off:
        return off
    entries = [t for t in transitions if t.direction == RICH_TO_LEAN
               and t.reason in ("", "the reading does not rise far enough",
                                "no answer within the window")]
    silent = [t for t in entries if t.reason]
    if len(entries) >= 3 and len(silent) == len(entries):
        return (f"{output} does not answer fuel cut-offs: no rise at any of {len(entries)} "
                "cut-off entries")
    return None


def coarse_log(step: float, config: MonitorConfig) -> bool:
    """Whether a log is coarser than the event raster: its answers are then timed on its own
    samples, not on an interpolation of them.

    Parameters
    ----------
    step : float
        The log's own step [s] (:func:`~o2diag.monitor.transitions.log_step`).
    config : MonitorConfig
        Holds the event raster [s].
    """
    return step > COARSE_LOG * config.event_raster


def analyse_trip(name: str, recording: Recording, fine: Recording, model: Any,
                 metadata: Mapping[str, Any], config: MonitorConfig,
                 iumpr: IumprDefinition | None = None,
                 answers: Recording | None = None) -> TripAnalysis:
    """Analyse one trip.

    Parameters
    ----------
    name : str
        How the trip is called in results (its file name).
    recording : Recording
        The trip on the model raster T_s.
    fine : Recording
        The same trip on ``config.event_raster`` (fuel cut-off answers).
    model : NARX
        The healthy-sensor model.
    metadata : mapping
        The model file's metadata (inputs, output, training ranges).
    config : MonitorConfig
        Enable conditions and windows.
    iumpr : IumprDefinition, optional
        The denominator's conditions.
    answers : Recording, optional
        The same trip on the log's own raster where that is coarser than the event raster:
        the fuel cut-off answers are timed on its samples (each as the logger took it).
    """
    output = str(metadata.get("output", "lambda_sensor"))
    inputs = list(metadata["inputs"])
    ranges = {k: v for k, v in dict(metadata.get("training_ranges") or {}).items()
              if not k.startswith("|") or k == f"|d{output}/dt|"}
    timings: dict[str, float] = {}
    with timed(timings, "answers"):
        transitions = find_transitions(answers or fine, window=config.event_window,
                                       min_cut=config.min_cut, settle=config.settle,
                                       levels=config.levels,
                                       min_span=config.min_span, lambda_channel=output,
                                       timing=config.answer_timing, pre=config.answer_pre)
        transitions = _enable(transitions, fine, config)
        active = _enable(find_active_answers(
            answers or fine, min_step=config.active_min_step, min_hold=config.active_min_hold,
            ramp=config.active_ramp, window=config.event_window, levels=config.levels,
            settle=config.settle, steady=config.active_steady, lambda_channel=output), fine,
            config)
    with timed(timings, "residuals"):
        trace = generate_residuals(model, recording, inputs, output, ranges,
                                   config.range_margin, config.lean_clamp_min)
    steady = steady_windows(trace, recording, config.window, config.coolant_min)
    events = [(t.time, t.direction) for t in transitions]
    events += lambda_steps(trace, recording.raster, config.lambda_step, config.lambda_step_time)
    ev_windows = event_windows(trace, events, config.window)
    bias = float(np.median([w.mean for w in steady])) if steady else None
    speed = (np.concatenate([seg.data["engine_speed"] for seg in recording.segments])
             if "engine_speed" in recording.channels else None)
    enabled = np.ones(trace.time.size, dtype=bool)
    if "coolant_temperature" in recording.channels:
        # warm, and at least as warm as the training data (a colder wall film lags the fuel
        # in a way the model never saw)
        trained = (metadata.get("operating_ranges") or {}).get("coolant_temperature")
        floor = max(config.coolant_min, float(trained[0]) - config.coolant_margin if trained
                    else config.coolant_min)
        enabled &= np.concatenate([seg.data["coolant_temperature"]
                                   for seg in recording.segments]) >= floor
    if "sensor_ready" in recording.channels:
        enabled &= np.concatenate([seg.data["sensor_ready"]
                                   for seg in recording.segments]) >= 0.5
    trip = dict(recording.metadata.get("trip") or {})
    stretches = (trace, recording.raster, config.model_stretch, config.model_min_samples,
                 config.tau_nominal, config.model_detrend, speed, enabled,
                 config.model_mismatch_limit)
    with timed(timings, "estimation"):
        alone = stretch_estimates(*stretches)
        jointly = stretch_estimates(*stretches, jointly=True)
    return TripAnalysis(
        name=name, duration=float(recording.duration), transitions=transitions, trace=trace,
        steady=steady, events=ev_windows,
        implausible=(_implausible(recording, transitions, config, output)
                     or _does_not_follow(trace, recording.raster, metadata, config, output)),
        mixture_bias=bias, iumpr=iumpr_denominator(recording, iumpr),
        file=str(recording.metadata.get("file") or name), trip=int(trip.get("index", 1)),
        trip_start=trip.get("start"), trip_stop=trip.get("stop"),
        fuel_cut_source=fuel_cut_source(fine), logger=recording.metadata.get("logger"),
        model_estimates=alone,
        injected=(recording.metadata.get("injected") or {}).get("pattern"),
        joint_estimates=jointly,
        rise_share=rise_share(answers or fine, config, output),
        piece=bool(trip.get("piece", False)), timings=timings, active=active)
