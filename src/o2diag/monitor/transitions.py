"""The sensor's answer to fuel cut-off entries and exits: a dead time and a time constant per
event and direction.

Where the information is (DESIGN.md §2, "Where the information is"): a fuel cut-off entry
is a rich-to-lean step of the gas at the sensor (φ = 1/λ falls to 0, pure air) and its exit a
lean-to-rich step (φ rises back). The ECU's own fuel cut-off flag says when the step was made,
independently of the sensor; the sensor's reading says when and how fast it answered.

Per event, the reading is taken as a first-order lag with dead time on φ (thesis eq. 2.2):
from φ_start to φ_end, it crosses a level φ_x at

    t_x = T_d + τ · ln((φ_start − φ_end) / (φ_x − φ_end)),

so two crossings (at 20 % and 80 % of the way to the reading's clamp) give both T_d (the
apparent dead time after the flag: combustion, transport, mixing and the sensor's own delay)
and τ. A delay fault raises T_d of its direction; a slow fault raises τ. Transport depends on
the exhaust flow, so T_d and τ are compared with a healthy reference at the same engine speed
(:mod:`o2diag.monitor.calibration`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from o2diag.recording import Recording

__all__ = ["LEAN_TO_RICH", "RICH_TO_LEAN", "Transition", "find_transitions"]

#: λ rising (fuel cut-off entry): the direction a ``rich_to_lean_*`` fault acts on.
RICH_TO_LEAN = "rich_to_lean"
#: λ falling (fuel cut-off exit): the direction a ``lean_to_rich_*`` fault acts on.
LEAN_TO_RICH = "lean_to_rich"


@dataclass(frozen=True)
class Transition:
    """One fuel cut-off entry or exit and the sensor's answer to it.

    Attributes
    ----------
    direction : ``"rich_to_lean"`` (entry, λ rising) or ``"lean_to_rich"`` (exit, λ falling)
    time : the fuel cut-off flag's edge [s]
    engine_speed : at the edge [rpm]
    dead_time : apparent dead time T_d from the edge (NaN when not evaluable) [s]
    time_constant : apparent time constant τ (NaN when not evaluable) [s]
    lambda_start, lambda_end : reading before the step and the level it heads for (the clamp
        on entry) [-]
    reason : why the event is not evaluable; empty when it is
    """

    direction: str
    time: float
    engine_speed: float
    dead_time: float
    time_constant: float
    lambda_start: float
    lambda_end: float
    reason: str = ""

    @property
    def evaluable(self) -> bool:
        """Whether both crossings were found."""
        return not self.reason

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly form (NaN as None)."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in asdict(self).items()}


def _crossing(t: NDArray[np.float64], x: NDArray[np.float64], level: float, rising: bool
              ) -> float:
    """First time ``x`` crosses ``level`` (linear interpolation), NaN if it never does."""
    above = x >= level if rising else x <= level
    idx = np.flatnonzero(above)
    if idx.size == 0:
        return float("nan")
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    x0, x1 = x[i - 1], x[i]
    frac = (level - x0) / (x1 - x0) if x1 != x0 else 0.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _fopdt(t_first: float, t_second: float, a_first: float, a_second: float
           ) -> tuple[float, float]:
    """(T_d, τ) from two crossing times and their log factors ln((φs − φe)/(φx − φe))."""
    tau = (t_second - t_first) / (a_second - a_first)
    return t_first - tau * a_first, tau


def find_transitions(recording: Recording, window: float = 5.0, min_cut: float = 1.5,
                     settle: float = 2.0, levels: tuple[float, float] = (0.2, 0.8),
                     min_span: float = 0.25, lambda_channel: str = "lambda_sensor"
                     ) -> list[Transition]:
    """Every fuel cut-off entry and exit of a recording, with the sensor's T_d and τ.

    Parameters
    ----------
    recording : Recording
        With ``fuel_cut`` (logged or the fallback of :mod:`o2diag.io.fallbacks`),
        ``engine_speed`` and the λ channel; a raster of 10–50 ms resolves the answer best.
    window : float
        Longest answer looked for after the edge. [s]
    min_cut : float
        A cut-off shorter than this has no evaluable exit (the reading has not settled at
        its clamp), nor an entry. [s]
    settle : float
        Before an entry, this long without cut-off; the level after an exit is the reading's
        median between ``settle`` and ``settle + 1`` s after the edge. [s]
    levels : (float, float)
        Crossing levels as fractions of the way from the start reading to the end reading,
        in φ = 1/λ.
    min_span : float
        Smallest change of φ between start and end for an evaluable event. [-]
    lambda_channel : str
        The sensor's reading.
    """
    out: list[Transition] = []
    for seg in recording.segments:
        t = seg.time
        if "fuel_cut" not in seg.data or t.size < 4:
            continue
        lam = seg.data[lambda_channel]
        cut = seg.data["fuel_cut"] > 0.5
        speed = seg.data.get("engine_speed", np.full(t.size, np.nan))
        edges = np.diff(cut.astype(np.int8))
        starts = np.flatnonzero(edges == 1) + 1
        stops = np.flatnonzero(edges == -1) + 1
        for a in starts.tolist():
            end = stops[stops > a]
            out.append(_entry(t, lam, cut, speed, a, int(end[0]) if end.size else t.size,
                              window, min_cut, settle, levels, min_span))
        for b in stops.tolist():
            begin = starts[starts < b]
            out.append(_exit(t, lam, cut, speed, int(begin[-1]) if begin.size else 0, b,
                             window, min_cut, settle, levels, min_span))
    out.sort(key=lambda e: e.time)
    return out


def _entry(t: NDArray[np.float64], lam: NDArray[np.float64], cut: NDArray[np.bool_],
           speed: NDArray[np.float64], i0: int, i1: int, window: float, min_cut: float,
           settle: float, levels: tuple[float, float], min_span: float) -> Transition:
    t0 = float(t[i0])
    before = (t >= t0 - settle) & (t < t0)
    during = (t >= t0) & (t < min(t0 + window, float(t[i1 - 1]) + 1e-9))
    nan = float("nan")

    def fail(reason: str, start: float = nan, end: float = nan) -> Transition:
        return Transition(RICH_TO_LEAN, t0, float(speed[i0]), nan, nan, start, end, reason)

    if t0 - float(t[0]) < settle or np.any(cut[before]):
        return fail("no settled reading before the cut-off")
    if float(t[i1 - 1]) - t0 < min_cut:
        return fail(f"cut-off shorter than {min_cut:g} s")
    seg_lam = lam[during]
    if not np.all(np.isfinite(seg_lam)) or not np.all(np.isfinite(lam[before])):
        return fail("reading missing")
    lam0 = float(np.median(lam[before][-max(3, before.sum() // 4):]))
    clamp = float(np.max(seg_lam))
    phi_s, phi_c = 1.0 / lam0, 1.0 / clamp
    if phi_s - phi_c < min_span:
        return fail("the reading does not rise far enough", lam0, clamp)
    phis = [phi_s - f * (phi_s - phi_c) for f in levels]
    # φ heads for 0 (air): t_x = T_d + τ ln(φ_s / φ_x)
    tx = [_crossing(t[during], 1.0 / seg_lam, p, rising=False) for p in phis]
    if not all(np.isfinite(tx)):
        return fail("no answer within the window", lam0, clamp)
    td, tau = _fopdt(tx[0] - t0, tx[1] - t0, *[float(np.log(phi_s / p)) for p in phis])
    return Transition(RICH_TO_LEAN, t0, float(speed[i0]), td, tau, lam0, clamp)


def _exit(t: NDArray[np.float64], lam: NDArray[np.float64], cut: NDArray[np.bool_],
          speed: NDArray[np.float64], i0: int, i1: int, window: float, min_cut: float,
          settle: float, levels: tuple[float, float], min_span: float) -> Transition:
    t1 = float(t[i1])
    nan = float("nan")

    def fail(reason: str, start: float = nan, end: float = nan) -> Transition:
        return Transition(LEAN_TO_RICH, t1, float(speed[i1]), nan, nan, start, end, reason)

    if t1 - float(t[i0]) < min_cut:
        return fail(f"cut-off shorter than {min_cut:g} s")
    if float(t[-1]) - t1 < settle + 1.0:
        return fail("recording ends before the reading settles")
    plateau = (t >= t1 - 0.5) & (t < t1)
    after = (t >= t1 + settle) & (t < t1 + settle + 1.0)
    during = (t >= t1) & (t < t1 + window)
    if np.any(cut[(t > t1) & (t < t1 + settle + 1.0)]):
        return fail("another cut-off follows within the settling time")
    seg_lam = lam[during]
    if not (np.all(np.isfinite(seg_lam)) and np.all(np.isfinite(lam[plateau]))
            and np.all(np.isfinite(lam[after]))):
        return fail("reading missing")
    clamp = float(np.median(lam[plateau]))
    lam_end = float(np.median(lam[after]))
    phi_c, phi_e = 1.0 / clamp, 1.0 / lam_end
    if phi_e - phi_c < min_span:
        return fail("the reading was not lean at the exit", clamp, lam_end)
    phis = [phi_c + f * (phi_e - phi_c) for f in levels]
    # φ heads for φ_e from 0 (air): t_x = T_d + τ ln(φ_e / (φ_e − φ_x))
    tx = [_crossing(t[during], 1.0 / seg_lam, p, rising=True) for p in phis]
    if not all(np.isfinite(tx)):
        return fail("no answer within the window", clamp, lam_end)
    td, tau = _fopdt(tx[0] - t1, tx[1] - t1,
                     *[float(np.log(phi_e / (phi_e - p))) for p in phis])
    return Transition(LEAN_TO_RICH, t1, float(speed[i1]), td, tau, clamp, lam_end)
