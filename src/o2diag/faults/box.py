"""Fault injection into recorded λ, as a fault-simulation box does in the car (DESIGN.md §2,
"What production-ECU logs look like"): OEMs make threshold parts by delaying or filtering the
sensor's signal; o2diag does the same to logs of a healthy sensor.

The box acts on the pump-current-like signal φ = 1/λ (the sensor's output is proportional to
the oxygen excess, not to λ):

- **delay** (``*_delay``, severity ΔT [s]): φ_f(t) = φ(t − ΔT). One direction only: the
  lean-to-rich delay lets λ's *fall* (φ rising) come late, ``min(φ, φ_d)``; the rich-to-lean
  delay its rise, ``max(φ, φ_d)``. A pure extra dead time is exact.
- **slow** (``*_slow``, severity k): an extra first-order lag on φ whose time constant
  (k − 1)·τ_nom makes the effective time constant about k·τ_nom (the sum of two cascaded
  lags' time constants), as a box that filters the signal does. One direction only: the lag
  acts while φ rises (lean-to-rich) or falls (rich-to-lean), and follows at once otherwise.
  It approximates a slow sensor: its cascade with the sensor's own lag starts the answer a
  little late where a sensor of k·τ_nom would not. (The filter (1 + s·τ_nom)/(1 + s·k·τ_nom)
  would turn a first-order sensor into one of k·τ_nom exactly, but a must-detect part made
  with it reads less than one made with a box's lag, and on the shared BMW log the monitor
  calibrated with it then found 10 of 12 box-made must-detect parts instead of 12.)

The box sits before the reading's clamp. Where the log holds λ at its lean limit (a fuel
cut-off read as λ 1.38 by a production ECU), the sensor's φ went on falling towards air
behind the clamp: the box filters that φ, not the held value, or a slowed answer would creep
up to the clamp instead of crossing it, and leave it at once on the way back. So φ is first
continued behind the clamp as the nominal sensor would have moved it (:func:`unclamped_phi`),
then faulted, then clamped again.

The faulted reading keeps the log's raster, its refresh (values held over the same frames as
logged) and its quantization (rounded to the log's own step). What injection cannot show is
the ECU's reaction to a faulty reading in closed loop; at a fuel cut-off answer the
controller is frozen, so there it is exact.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from o2diag.conventions import TAU_NOMINAL
from o2diag.exceptions import ParameterError
from o2diag.faults.fault import Fault
from o2diag.recording import Recording, Segment, mask_runs

__all__ = ["MUST_PASS", "faulted_phi", "faulted_phi_rows", "inject_fault", "inject_must_pass",
           "inject_slow", "lambda_quantum", "lean_clamp", "refresh_mask", "unclamped_phi"]

#: The ``injected`` label of a worst-acceptable copy (:func:`inject_must_pass`).
MUST_PASS = "must_pass"

FloatArray = NDArray[np.float64]


def lambda_quantum(values: FloatArray) -> tuple[float, float]:
    """The step a logger quantizes λ to and the grid's offset, ``(0, 0)`` where it does not
    quantize: the values are ``offset + n · step``.

    Parameters
    ----------
    values : array
        The logged λ. [-]
    """
    x = np.unique(np.round(values[np.isfinite(values)], 9))
    if x.size < 3:
        return 0.0, 0.0
    steps = np.diff(x)
    q = float(np.min(steps))
    ratio = steps / q
    # a quantized channel has (nearly) every step a multiple of its quantum
    if not (q > 1e-6 and np.mean(np.abs(ratio - np.round(ratio)) < 0.02) > 0.95):
        return 0.0, 0.0
    q = float((x[-1] - x[0]) / np.round((x[-1] - x[0]) / q))  # refined over the whole range
    offset = float(np.median(x - np.round(x / q) * q))
    return q, offset


def refresh_mask(values: FloatArray) -> NDArray[np.bool_]:
    """The samples at which a logger refreshed a channel: where it changes, or every sample
    when it changes on most (a channel refreshed every second frame repeats each value).

    Parameters
    ----------
    values : array
        The logged channel.
    """
    change = np.r_[True, np.diff(values) != 0]
    if change.mean() > 0.75:  # refreshed every frame
        return np.ones(values.size, bool)
    # refreshed every m-th frame: the changes fall on one phase of that period
    idx = np.flatnonzero(change)
    gaps = np.diff(idx)
    if gaps.size == 0:
        return np.ones(values.size, bool)
    m = int(np.min(gaps[gaps > 0]))
    phase = int(np.bincount(idx % m).argmax()) if m > 1 else 0
    mask = np.zeros(values.size, bool)
    mask[phase::m] = True
    mask[0] = True
    return mask


#: Fewest consecutive samples at the reading's largest value for it to be a clamp, and for a
#: stretch to be continued behind it [-].
_MIN_CLAMPED = 5
_MIN_HELD = 3
#: Samples after a clamped stretch whose median is the level the reading returns to [-].
_RETURN_SAMPLES = 10


def lean_clamp(values: FloatArray, quantum: float = 0.0) -> float:
    """The λ at which a log holds its reading on the lean side (NaN: none): the largest
    value above λ 1.1, where the log holds it on at least five consecutive samples (a
    fuel cut-off read at the limit; a noisy lean reading touching its maximum now and then
    is not a clamp).

    Parameters
    ----------
    values : array
        The logged λ. [-]
    quantum : float
        The log's quantization step (:func:`lambda_quantum`). [-]

    Examples
    --------
    >>> lean_clamp(np.array([1.0, 1.2] + [1.38] * 5 + [1.1, 1.0]))
    1.38
    >>> lean_clamp(np.array([1.0, 1.38, 1.2, 1.38, 1.1, 1.38, 1.38, 1.0]))
    nan
    """
    good = values[np.isfinite(values)]
    if good.size == 0:
        return float("nan")
    top = float(np.max(good))
    held = max(b - a for a, b in mask_runs(good >= top - max(0.5 * quantum, 1e-9 * top)))
    return top if top > 1.1 and held >= _MIN_CLAMPED else float("nan")


def unclamped_phi(phi: FloatArray, time: FloatArray, phi_clamp: float, tau: float
                  ) -> FloatArray:
    """φ = 1/λ continued behind the reading's lean clamp as a first-order sensor of time
    constant ``tau`` would have moved it: on each stretch held at the clamp (three samples
    or more, entered by a step of more than 0.1 %: a reading that settles at its largest
    value is not clamped), falling from the clamp towards air (0) from where the reading
    reached it, and rising back towards the level it returns to so as to leave the clamp where
    the reading does (the larger of the two, never below 0).

    Parameters
    ----------
    phi : array
        φ on the log's raster (NaN where there is no reading). [-]
    time : array
        Its time stamps. [s]
    phi_clamp : float
        The clamp in φ (1 / the lean limit; NaN: none, φ returned as it is). [-]
    tau : float
        The nominal sensor's time constant. [s]

    Returns
    -------
    array
        φ, at most ``phi_clamp`` on the held stretches and unchanged elsewhere.

    Examples
    --------
    >>> t = np.arange(0.0, 1.0, 0.1)
    >>> phi = np.array([1.0, 1.0, 0.8, 0.7, 0.7, 0.7, 0.7, 0.9, 1.0, 1.0])
    >>> np.round(unclamped_phi(phi, t, 0.7, 0.05), 3)[3:7].tolist()
    [0.108, 0.015, 0.002, 0.255]
    """
    out = np.array(phi, dtype=np.float64)
    if not np.isfinite(phi_clamp) or not tau > 0:
        return out
    n = phi.size
    for i0, stop in mask_runs(np.isfinite(phi) & (phi <= phi_clamp * (1.0 + 1e-9))):
        if stop - i0 < _MIN_HELD:  # touched the clamp, not held there
            continue
        before = phi[i0 - 1] if i0 > 0 else np.nan
        if np.isfinite(before) and before < phi_clamp * (1.0 + 1e-3):
            continue  # the reading settled at this value, it did not cross into a clamp
        i1 = stop - 1
        tt = time[i0:stop]
        parts = []
        if np.isfinite(before):
            # reached the clamp between the last sample above it and the first at it
            gap = time[i0] - time[i0 - 1]
            hit = time[i0 - 1] + min(tau * np.log(before / phi_clamp), gap)
            parts.append(phi_clamp * np.exp(-np.maximum(tt - hit, 0.0) / tau))
        after = phi[i1 + 1] if i1 + 1 < n else np.nan
        if np.isfinite(after) and after > phi_clamp:
            follow = phi[i1 + 1:i1 + 1 + _RETURN_SAMPLES]
            level = max(float(np.nanmedian(follow)), after) * (1.0 + 1e-3)
            gap = time[i1 + 1] - time[i1]
            leave = time[i1 + 1] - min(tau * np.log((level - phi_clamp) / (level - after)),
                                       gap)
            back = np.minimum(np.maximum(leave - tt, 0.0) / tau, 50.0)  # beyond: air
            parts.append(level - (level - phi_clamp) * np.exp(back))
        if parts:
            out[i0:stop] = np.clip(np.maximum.reduce(parts), 0.0, phi_clamp)
    return out


@njit(cache=True)
def _lag_kernel(phi, a, mode):  # type: ignore[no-untyped-def]
    """The lag's recursion over each row of ``phi`` with that row's factor ``a`` (compiled:
    the estimator runs it for every trial value)."""
    out = np.empty_like(phi)
    for r in range(phi.shape[0]):
        s = phi[r, 0]
        for i in range(phi.shape[1]):
            x = phi[r, i]
            if not (np.isfinite(x) and np.isfinite(s)):
                s = x
            elif mode == 0 or (x > s) == (mode > 0):
                s = s + a[r] * (x - s)
            else:
                s = x
            out[r, i] = s
    return out


def _direction(pattern: str) -> bool | None:
    """The faulted direction of ``pattern``: True lean-to-rich (φ rising), False rich-to-lean,
    None both."""
    return None if pattern.startswith("symmetric") else pattern.startswith("lean_to_rich")


def faulted_phi(phi: FloatArray, time: FloatArray, raster: float, pattern: str,
                severity: float, tau_nominal: float = TAU_NOMINAL) -> FloatArray:
    """The fault-simulation box on one stretch of φ = 1/λ: an extra dead time ΔT
    (``*_delay``) or an extra first-order lag of (k − 1)·τ_nom (``*_slow``), on both
    directions or on one (lean-to-rich: φ rising; rich-to-lean: φ falling).

    Parameters
    ----------
    phi : array
        φ = 1/λ on a uniform raster (NaN where there is no reading). [-]
    time : array
        Its time stamps. [s]
    raster : float
        The raster. [s]
    pattern : str
        One of the six fault patterns.
    severity : float
        ΔT [s] or k [-].
    tau_nominal : float
        τ_nom for the slow patterns. [s]
    """
    direction = _direction(pattern)
    if pattern.endswith("_slow"):
        return _lag(phi, raster, (severity - 1.0) * tau_nominal, direction)
    good = np.isfinite(phi)
    if good.sum() < 2 or severity == 0:
        return phi.copy()
    late = np.interp(time - severity, time[good], phi[good])
    late = np.where(time - severity < time[0], phi[0], late)
    if direction is None:
        return np.asarray(late, dtype=np.float64)
    return np.minimum(phi, late) if direction else np.maximum(phi, late)


def _lag(phi: FloatArray, dt: float, tau: float, rising: bool | None) -> FloatArray:
    """First-order lag on samples held between instants (exact for a zero-order-held input);
    ``rising`` True: lags only while the input is above the state, False: below, None: both."""
    row = np.ascontiguousarray(phi, dtype=np.float64)[None, :]
    out: FloatArray = _lag_kernel(row, np.array([_lag_factor(dt, tau)]), _lag_mode(rising))[0]
    return out


def _lag_factor(dt: float, tau: float) -> float:
    """The lag's step from sample to sample: 1 − e^(−dt/τ) (1 without a lag). [-]"""
    return float(1.0 - np.exp(-dt / tau)) if tau > 0 else 1.0


def _lag_mode(rising: bool | None) -> int:
    """The kernel's direction code: 0 both, 1 rising only, −1 falling only."""
    return 0 if rising is None else (1 if rising else -1)


def faulted_phi_rows(phi: FloatArray, time: FloatArray, raster: float, pattern: str,
                     severities: FloatArray, tau_nominal: float) -> FloatArray:
    """:func:`faulted_phi` at many severities at once, one row each (what a grid search
    over ΔT or k needs, in one pass instead of a call per value).

    Parameters
    ----------
    phi : array, (n_samples,) or (n_severities, n_samples)
        φ = 1/λ: one stretch for every severity, or a stretch per severity. [-]
    time : array, (n_samples,)
        Its time stamps. [s]
    raster : float
        The raster. [s]
    pattern : str
        One of the six fault patterns.
    severities : array, (n_severities,)
        ΔT [s] or k [-] of each row.
    tau_nominal : float
        τ_nom for the slow patterns. [s]

    Returns
    -------
    array, (n_severities, n_samples)
        Row i equals ``faulted_phi(phi_i, time, raster, pattern, severities[i])``, sample for
        sample (the delays interpolate every shifted instant of a shared stretch at once).
    """
    values = np.asarray(severities, dtype=np.float64).ravel()
    phi = np.asarray(phi, dtype=np.float64)
    rows = np.broadcast_to(phi, (values.size, phi.shape[-1]))
    direction = _direction(pattern)
    if pattern.endswith("_slow"):
        a = np.array([_lag_factor(raster, (float(k) - 1.0) * tau_nominal) for k in values])
        out: FloatArray = _lag_kernel(np.ascontiguousarray(rows), a, _lag_mode(direction))
        return out
    if phi.ndim == 2:  # a stretch per row: each row's own interpolation
        out = rows.copy()
        for i, row in enumerate(rows):
            out[i] = _delayed(row, time, values[i:i + 1], direction)[0]
        return out
    return _delayed(phi, time, values, direction)


def _delayed(phi: FloatArray, time: FloatArray, values: FloatArray,
             direction: bool | None) -> FloatArray:
    """One stretch of φ behind each dead time of ``values``, a row each (the first sample
    held before the stretch); lean-to-rich: only its rises late, rich-to-lean: its falls."""
    good = np.isfinite(phi)
    if good.sum() < 2:
        return np.array(np.broadcast_to(phi, (values.size, phi.size)))
    shifted = time[None, :] - values[:, None]
    late = np.interp(shifted, time[good], phi[good])
    late = np.where(shifted < time[0], phi[0], late)
    if direction is not None:
        late = np.minimum(phi, late) if direction else np.maximum(phi, late)
    late[values == 0] = phi
    return np.asarray(late, dtype=np.float64)


def inject_fault(recording: Recording, fault: Fault, tau_nominal: float = TAU_NOMINAL,
                 channel: str = "lambda_sensor") -> Recording:
    """A copy of ``recording`` with ``fault`` added to its λ reading.

    Parameters
    ----------
    recording : Recording
        A log of a healthy sensor, on the log's own raster.
    fault : Fault
        Pattern and severity (ΔT in s, or k against the nominal sensor); ``onset`` [s] on the
        recording's time.
    tau_nominal : float
        The nominal sensor's time constant τ_nom, which sets the slow fault's extra lag
        (k − 1)·τ_nom and with which φ is continued behind the clamp; the default is an
        LSU-class value (DESIGN.md §1: 50–100 ms). [s]
    channel : str
        The λ channel.

    Returns
    -------
    Recording
        The same channels, λ faulted (re-quantized and held as the log's), metadata with the
        injected fault under ``"injected"``.
    """
    if channel not in recording.channels:
        raise ParameterError(f"{recording.origin or 'recording'}: no {channel} to inject into")
    if not tau_nominal > 0:
        raise ParameterError(f"tau_nominal {tau_nominal!r} must be > 0 s")
    quantum, grid = lambda_quantum(recording[channel])
    clamp = lean_clamp(recording[channel], quantum)
    segments = []
    for seg in recording.segments:
        lam = seg.data[channel]
        ok = np.isfinite(lam) & (lam > 0)
        phi = np.where(ok, 1.0 / np.where(ok, lam, 1.0), np.nan)
        t = seg.time
        behind = unclamped_phi(phi, t, 1.0 / clamp, tau_nominal)
        faulted = faulted_phi(behind, t, recording.raster, fault.pattern, fault.severity,
                              tau_nominal)
        faulted = np.where(t >= fault.onset, faulted, phi)
        # φ at or behind the clamp (down to air, 0) reads as the clamp again
        out = np.where(np.isfinite(faulted) & (faulted >= 0),
                       1.0 / np.maximum(faulted, 1e-12), lam)
        if quantum > 0:
            out = grid + np.round((out - grid) / quantum) * quantum
        out = np.clip(out, np.nanmin(lam), np.nanmax(lam))  # the logged clamps hold
        held = refresh_mask(lam)
        if not held.all():
            idx = np.maximum.accumulate(np.where(held, np.arange(out.size), 0))
            out = out[idx]
        segments.append(Segment(seg.time, {**seg.data, channel: np.where(ok, out, lam)}))
    meta = {**recording.metadata,
            "injected": {"pattern": fault.pattern, "severity": fault.severity,
                         "onset": fault.onset, "tau_nominal": tau_nominal,
                         "quantum": quantum, "on": "phi = 1/lambda",
                         "lean_clamp": None if not np.isfinite(clamp) else clamp}}
    return Recording(segments, recording.units, meta, recording.raster, recording.origin)


def inject_slow(recording: Recording, direction: str, factor: float,
                tau_nominal: float = TAU_NOMINAL, channel: str = "lambda_sensor") -> Recording:
    """A copy of a trip with its sensor slower in one direction: :func:`inject_fault` with
    that direction's slow pattern, for the stages after this one that measure what a slower
    part would do to a statistic of the trip's own reading.

    Parameters
    ----------
    recording : Recording
        A log, on the log's own raster.
    direction : str
        ``"rich_to_lean"``, ``"lean_to_rich"`` or ``"symmetric"``.
    factor : float
        k against the nominal sensor. [-]
    tau_nominal : float
        τ_nom. [s]
    channel : str
        The λ channel.
    """
    return inject_fault(recording, Fault(f"{direction}_slow", factor), tau_nominal, channel)


def inject_must_pass(recording: Recording, delay: float, factor: float,
                     tau_nominal: float = TAU_NOMINAL, channel: str = "lambda_sensor") -> Recording:
    """A worst-acceptable copy of a healthy trip: the sensor at the specification's
    must-pass limit in both directions at once, an extra dead time ``delay`` and a lag that
    makes its time constant ``factor`` · τ_nom (two :func:`inject_fault` passes), labelled
    :data:`MUST_PASS`. A threshold part for the healthy side: a monitor must pass it.

    Parameters
    ----------
    recording : Recording
        A log of a healthy sensor, on the log's own raster.
    delay : float
        ΔT_pass. [s]
    factor : float
        k_pass against the nominal sensor. [-]
    tau_nominal : float
        τ_nom. [s]
    channel : str
        The λ channel.
    """
    out = inject_fault(recording, Fault("symmetric_delay", delay), tau_nominal, channel)
    out = inject_fault(out, Fault("symmetric_slow", factor), tau_nominal, channel)
    out.metadata["injected"] = {**out.metadata["injected"], "pattern": MUST_PASS,
                                "severity": {"extra_delay_s": delay, "tau_factor": factor}}
    return out
