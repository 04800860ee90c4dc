"""Fallbacks for the optional canonical channels, computed in one place (DESIGN.md §3).

- ``fuel_cut`` (overrun fuel cut-off), from the first source the log has:

  1. a mapped flag (a DFCO bit, or a status channel through the map's ``on`` / ``bit``);
  2. a fuel quantity — ``injector_pulse_width`` (Denso, Speeduino ``PW``), ``fuel_mass`` or
     ``fuel_flow`` (MED17 ``dmkrhdev_w``), in that order — below :data:`CUT_SHARE` of its
     light-load level while the engine turns (``engine_speed`` above :data:`RUNNING_SPEED`).
     The level is the running :data:`LEVEL_QUANTILE` quantile of the positive values over
     :data:`LEVEL_WINDOW`: a median would sit at full-load values during pulls, where a
     tip-out's small but real injection would read as a cut-off. Where the quantity never
     reaches zero, its floor counts as zero when the ECU logs it as one (a pulse width at the
     injector's offset time through the cut): the smallest value, held to the logged digit
     for :data:`FLOOR_HOLD` or longer at least twice, and below :data:`FLOOR_SHARE` of the
     quantity's median while the engine turns (:func:`_held_floor`);
  3. a logged λ target (``lambda_setpoint``) above a lean limit (default 1.5, the map's
     ``cut_off_lambda_target``): no combustion target is that lean, an overrun target is
     (MHD logs 235 AFR). An ECU ramps that target back over a second or more at the
     cut-off's end, so the exit is moved to where the target leaves its overrun plateau
     (:func:`_ramp_edges`);
  4. the overrun read from the driver's and the engine's side, where none of those is
     logged: the ``throttle`` closed (within :data:`THROTTLE_CLOSED_MARGIN` of its own
     overrun position, learnt from the log: :func:`_overrun_levels`) with ``engine_speed`` above
     :data:`OVERRUN_SPEED_RATIO` times the idle speed (the 10th percentile of engine speed
     with the throttle closed), for at least :data:`OVERRUN_MIN` — never from the sensor's
     own reading, which would time the sensor by itself. An ECU cuts some time after the
     throttle closes and resumes as engine speed nears idle, and neither instant is logged:
     the edges' timing is uncertain by up to :data:`CUT_DELAY_MAX`, carried into each
     answer's ``dead_time_std`` (a uniform spread, ``CUT_DELAY_MAX / √12``, in quadrature)
     and said in the metadata (``fuel_cut_timing_std``);
  5. none: the recording gets no ``fuel_cut`` channel, its metadata says so, and every
     command that needs the cut-offs says so in one line.

- ``lambda_setpoint``: 1 (stoichiometric operation) when the log lacks it;
- ``sensor_ready``: where the λ reading is finite and inside the sensor's range (0.6 … 20).

Each fallback used is listed in the metadata under ``"fallbacks"``, and the cut-off's source
under ``"fuel_cut_source"`` (``"flag"``, the channel's name, or None).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from o2diag.recording import Recording, Segment, mask_runs

__all__ = ["CUT_DELAY_MAX", "CUT_SHARE", "CUT_TIMING_STD", "FLOOR_HOLD", "FLOOR_SHARE",
           "FUEL_QUANTITIES", "LEVEL_QUANTILE", "LEVEL_WINDOW", "OVERRUN_MIN",
           "OVERRUN_SPEED_RATIO", "RUNNING_SPEED", "THROTTLE_CLOSED_MARGIN", "add_fallbacks"]

#: Fuel-quantity channels a cut-off is read from, in order of preference.
FUEL_QUANTITIES = ("injector_pulse_width", "fuel_mass", "fuel_flow")
#: A fuel quantity below this share of its light-load level is no injection [-].
CUT_SHARE = 0.05
#: Length of the running window of the light-load level [s].
LEVEL_WINDOW = 60.0
#: Quantile of the positive fuel quantities in the window that is the light-load level [-].
LEVEL_QUANTILE = 0.1
#: Above this engine speed the engine turns under its own power: a fuel quantity of zero is
#: a cut-off, not a stopped engine [rpm].
RUNNING_SPEED = 500.0
#: A floor of the fuel quantity held this long (to the logged digit) is the ECU's value for
#: no injection: no combustion holds its injection that constant for so long in an overrun,
#: where engine speed and load fall [s].
FLOOR_HOLD = 1.0
#: ... and lies below this share of the quantity's median while the engine turns (an
#: injector's offset time, e.g. 0.77 ms, against pulse widths of 2–3 ms at idle) [-].
FLOOR_SHARE = 0.5


#: A throttle (or pedal) held within this many %-points of its overrun position is closed:
#: the ECU (or the pedal's rest) holds that position to the logged digit, where a driver's
#: foot on a light load moves it [%].
THROTTLE_CLOSED_MARGIN = 0.1
#: With the throttle closed, engine speed above this multiple of the idle speed is an overrun
#: (ECUs cut above about 1.3–1.6 × idle and resume just above idle) [-].
OVERRUN_SPEED_RATIO = 1.3
#: Engine speed falling faster than this marks the coasting in which the throttle's overrun
#: position is read [rpm/s].
FALLING_SPEED = 50.0
#: ... which must hold at least this share of those samples (else no position is learnt) [-].
CLOSED_SHARE = 0.2
#: A closed throttle above that speed for less than this is a gear change, not an overrun [s].
OVERRUN_MIN = 1.0
#: An ECU cuts up to this long after the throttle closes (its torque ramp) and resumes when
#: engine speed nears idle; neither instant is logged [s].
CUT_DELAY_MAX = 1.5
#: ... which, spread uniformly over that span, is this standard deviation of an edge's time [s].
CUT_TIMING_STD = CUT_DELAY_MAX / float(np.sqrt(12.0))


def _running_level(x: NDArray[np.float64], valid: NDArray[np.bool_],
                   samples: int) -> NDArray[np.float64]:
    series = pd.Series(np.where(valid, x, np.nan))
    level = series.rolling(samples, center=True, min_periods=1).quantile(LEVEL_QUANTILE)
    return np.asarray(level.to_numpy(), dtype=np.float64)


def _ramp_edges(cut: NDArray[np.bool_], target: NDArray[np.float64], limit: float
                ) -> NDArray[np.bool_]:
    """A cut-off read from a λ target above ``limit``, its exit moved back to where the
    target leaves its overrun plateau (the last sample within 10 % of the way from the
    target's largest value in the cut-off down to ``limit``): the ECU ramps the fuel back in
    from there. The entry stays where the target passes ``limit``: its climb may begin while
    the engine still fires (the overrun's wait before the cut)."""
    out = cut.copy()
    edges = np.diff(np.r_[0, cut.astype(np.int8), 0])
    for a, b in zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(),
                    strict=True):
        top = float(np.nanmax(target[a:b]))
        high = np.flatnonzero(target[a:b] >= top - 0.1 * (top - limit))
        out[a + int(high[-1]) + 1 if high.size else b:b] = False
    return out


def _turning(data: dict[str, NDArray[np.float64]], n: int) -> NDArray[np.bool_]:
    """Where the engine turns under its own power (every sample without engine_speed)."""
    if "engine_speed" in data:
        return np.asarray(data["engine_speed"] > RUNNING_SPEED)
    return np.ones(n, bool)


def _at(x: NDArray[np.float64], floor: float) -> NDArray[np.bool_]:
    """The samples logged at ``floor`` (to the logged digit)."""
    return np.asarray(np.abs(x - floor) <= 1e-9 * max(abs(floor), 1.0))


def _held_floor(recording: Recording, quantity: str) -> float | None:
    """The value ``quantity`` is logged at through a cut-off where that is not zero (see the
    module's rule 2), or None where its smallest value is zero or not such a floor."""

    values, turning = [], []
    for seg in recording.segments:
        x = seg.data[quantity]
        values.append(x)
        turning.append(_turning(seg.data, x.size))
    x, on = np.concatenate(values), np.concatenate(turning)
    on &= np.isfinite(x)
    if not on.any():
        return None
    floor = float(x[on].min())
    at_floor = on & _at(x, floor)
    if not floor > 0 or not floor < FLOOR_SHARE * float(np.median(x[on & ~at_floor])
                                                        if (on & ~at_floor).any() else 0.0):
        return None
    hold = max(2, round(FLOOR_HOLD / recording.raster))
    held = [b - a for seg_at in _split(at_floor, recording) for a, b in mask_runs(seg_at)
            if b - a >= hold]
    return floor if len(held) >= 2 else None


def _split(mask: NDArray[np.bool_], recording: Recording) -> list[NDArray[np.bool_]]:
    """``mask`` over the concatenated segments, cut back into one array per segment."""
    edges = np.cumsum([seg.n_samples for seg in recording.segments])[:-1]
    return list(np.split(mask, edges))


def add_fallbacks(recording: Recording, cut_off_lambda_target: float = 1.5) -> Recording:
    """Add the fallbacks a recording needs; recordings that have the channels pass unchanged.

    Parameters
    ----------
    recording : Recording
        A mapped recording.
    cut_off_lambda_target : float
        A logged λ target above this marks a fuel cut-off. [-]
    """
    have = set(recording.channels)
    rules: dict[str, str] = {}
    none: str | None = None  # why no cut-off can be read
    source: str | None = "flag" if "fuel_cut" in have else None
    floor: float | None = None  # a fuel quantity's value through a cut, where not zero
    overrun: tuple[float, float] | None = None  # the throttle's overrun position, idle speed
    if "fuel_cut" not in have:
        quantity = next((c for c in FUEL_QUANTITIES if c in have), None)
        running = ("engine_speed" in have)
        if quantity is not None:
            source = quantity
            floor = _held_floor(recording, quantity)
            unit = recording.units.get(quantity, "")
            rules["fuel_cut"] = (f"{quantity} below {100 * CUT_SHARE:g} % of its light-load "
                                 f"level (running {100 * LEVEL_QUANTILE:g} % quantile of "
                                 f"{LEVEL_WINDOW:g} s)"
                                 + ("" if floor is None else
                                    f" or at its floor {floor:g} {unit}".rstrip()
                                    + " (the ECU's value for no injection: held "
                                    f"{FLOOR_HOLD:g} s or longer, below {100 * FLOOR_SHARE:g} % "
                                    "of its median)")
                                 + (f" while engine_speed > {RUNNING_SPEED:g} rpm" if running
                                    else " (no engine_speed: every sample counts)"))
        elif "lambda_setpoint" in have:
            source = "lambda_setpoint"
            rules["fuel_cut"] = (f"lambda_setpoint above {cut_off_lambda_target:g}, the end "
                                 "moved to where it leaves its overrun plateau")
        elif {"throttle", "engine_speed"} <= have and \
                (overrun := _overrun_levels(recording)) is not None:
            source = "throttle"
            closed, idle = overrun
            rules["fuel_cut"] = (f"throttle held at its overrun position ({closed:.3g} ± "
                                 f"{THROTTLE_CLOSED_MARGIN:g} %) with engine_speed above "
                                 f"{OVERRUN_SPEED_RATIO:g} × idle "
                                 f"({OVERRUN_SPEED_RATIO * idle:.0f} rpm) for ≥ {OVERRUN_MIN:g} s: "
                                 "the overrun, not the cut "
                                 f"itself; the ECU cuts up to {CUT_DELAY_MAX:g} s later, so each "
                                 f"answer's dead time carries ± {CUT_TIMING_STD:.2f} s")
        else:
            none = ("none: the log has no fuel cut-off flag, injection time, fuel mass or "
                    "flow, λ target, or throttle with engine speed")
    if "lambda_sensor" in have and "lambda_setpoint" not in have:
        rules["lambda_setpoint"] = "constant 1"
    if "sensor_ready" not in have and "lambda_sensor" in have:
        rules["sensor_ready"] = "lambda_sensor finite and within 0.6 … 20"
    if not rules and none is None:
        return recording
    segments = []
    for seg in recording.segments:
        data = dict(seg.data)
        turning = _turning(data, seg.n_samples)
        if source in FUEL_QUANTITIES and "fuel_cut" in rules:
            x = data[str(source)]
            window = max(3, round(LEVEL_WINDOW / recording.raster))
            injecting = turning & np.isfinite(x) & (x > 0)
            if floor is not None:  # the floor is no injection: out of the level, a cut
                injecting &= ~_at(x, floor)
            level = np.nan_to_num(_running_level(x, injecting, window))
            cut = turning & (x < CUT_SHARE * level) & (level > 0)
            if floor is not None:
                cut |= turning & _at(x, floor)
            data["fuel_cut"] = cut.astype(np.float64)
        elif overrun is not None and "fuel_cut" in rules:
            closed, idle = overrun
            held = np.abs(np.nan_to_num(data["throttle"], nan=np.inf) - closed) \
                <= THROTTLE_CLOSED_MARGIN
            over = turning & held \
                & (np.nan_to_num(data["engine_speed"]) > OVERRUN_SPEED_RATIO * idle)
            data["fuel_cut"] = _at_least(over, round(OVERRUN_MIN / recording.raster)
                                         ).astype(np.float64)
        elif source == "lambda_setpoint" and "fuel_cut" in rules:
            target = data["lambda_setpoint"]
            cut = turning & (target > cut_off_lambda_target)
            data["fuel_cut"] = _ramp_edges(cut, target, cut_off_lambda_target
                                           ).astype(np.float64)
        if "lambda_setpoint" in rules:
            data["lambda_setpoint"] = np.ones(seg.n_samples)
        if "sensor_ready" in rules:
            lam = data["lambda_sensor"]
            data["sensor_ready"] = (np.isfinite(lam) & (lam > 0.6) & (lam < 20)).astype(float)
        segments.append(Segment(seg.time, data))
    units = dict(recording.units)
    units.update(dict.fromkeys(rules, "-"))
    metadata = dict(recording.metadata)
    metadata["fallbacks"] = {**metadata.get("fallbacks", {}), **rules,
                             **({"fuel_cut": none} if none else {})}
    metadata["fuel_cut_source"] = source
    if overrun is not None and "fuel_cut" in rules:
        metadata["fuel_cut_timing_std"] = CUT_TIMING_STD
    return Recording(segments, units, metadata, recording.raster, recording.origin)


def _overrun_levels(recording: Recording) -> tuple[float, float] | None:
    """(closed throttle [%], idle speed [rpm]) learnt from the recording, None where no
    overrun position can be read.

    The closed throttle is the position the throttle holds most while engine speed falls
    faster than :data:`FALLING_SPEED` (to 0.1 % of travel): a pedal's 0, or the plate's
    overrun position under drive-by-wire, which need not be its smallest value; it must hold
    at least :data:`CLOSED_SHARE` of those samples. The idle speed is the 10th percentile of
    engine speed with the throttle there."""
    thr = np.concatenate([s.data["throttle"] for s in recording.segments])
    speed = np.concatenate([s.data["engine_speed"] for s in recording.segments])
    rate = np.concatenate([np.gradient(s.data["engine_speed"], s.time) if s.n_samples > 1
                           else np.zeros(s.n_samples) for s in recording.segments])
    ok = np.isfinite(thr) & np.isfinite(speed) & (speed > RUNNING_SPEED)
    falling = ok & (np.nan_to_num(rate) < -FALLING_SPEED)
    if falling.sum() < 10:
        return None
    values, counts = np.unique(np.round(thr[falling], 1), return_counts=True)
    if counts.max() < CLOSED_SHARE * falling.sum():
        return None
    closed = float(values[np.argmax(counts)])
    shut = ok & (np.abs(thr - closed) <= THROTTLE_CLOSED_MARGIN)
    if shut.sum() < 10:
        return None
    return closed, float(np.percentile(speed[ok & (thr <= closed + THROTTLE_CLOSED_MARGIN)],
                                       10))


def _at_least(mask: NDArray[np.bool_], samples: int) -> NDArray[np.bool_]:
    """``mask`` without its runs shorter than ``samples``."""

    out = mask.copy()
    for a, b in mask_runs(mask):
        if b - a < samples:
            out[a:b] = False
    return out
