"""The reading's rise share in closed loop: which way a sensor is slow, without a model.

In closed-loop λ control the reading moves up and down about the set point all the time. A
sensor slower in one direction takes longer over its moves in that direction: a
lean-to-rich lag (φ = 1/λ rising) makes more of the reading's steps rises, a rich-to-lean lag
more of them falls. A dead time shifts the moves but does not stretch them, and a lag in
both directions stretches both, so neither moves the share. The share of rising steps
among the reading's moving steps (φ's nonzero increments on the samples the logger took) is
therefore a directional slow-response statistic that needs no model and no fuel cut-off.

What one unit of slowness does to the share depends on the car (how fast the gas's own λ
moves against the sensor's lag, how much of the reading's motion is noise after the
sensor): each trip measures it on itself, with the lag of a worst-acceptable part (k_pass)
and of a must-detect part (k_detect) added to its own reading in one direction, as a
fault-simulation box would (:func:`o2diag.faults.box.inject_slow`). Those shifts set the
test's must-pass and must-detect levels; the healthy trips' own shares set its centre and
spread (within a trip, over blocks of closed-loop time, and between trips).

A reading whose motion is mostly noise added after the sensor (white noise at a fine
raster) shows no share shift on a slow sensor: there the copies' shift says more than a real
slow part would show, the test decides nothing the healthy spread does not allow, and the
fuel cut-off answers and the model-based estimates decide alone.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

from o2diag.exceptions import ParameterError
from o2diag.faults.box import inject_slow
from o2diag.monitor.config import DETECT_QUANTILE, MIN_BLOCK_STEPS, MIN_TRIP_STEPS, MonitorConfig
from o2diag.monitor.reference import DIRECTIONS, LEAN_TO_RICH
from o2diag.recording import Recording

__all__ = ["RiseShare", "RiseShareTest", "closed_loop_mask", "rise_share"]

FloatArray = NDArray[np.float64]

#: Fewest healthy trips the test learns its spread between trips from [-].
MIN_TRIPS = 3


def _sign(direction: str) -> float:
    """+1 where a slow sensor in ``direction`` raises the share (lean-to-rich: φ rising)."""
    return 1.0 if direction == LEAN_TO_RICH else -1.0


@dataclass(frozen=True)
class RiseShare:
    """How one trip's reading moved in closed loop.

    Attributes
    ----------
    rises, falls : per block of closed-loop time, the reading's rising and falling steps in
        φ = 1/λ (steps on which it did not change are left out: a held or quantized reading)
    pass_shift, detect_shift : per direction, how much the trip's share moves toward a slow
        sensor in that direction when the lag of a worst-acceptable part (k_pass) or a
        must-detect part (k_detect) is added to its own reading there (positive toward the
        fault) [-]
    """

    rises: tuple[int, ...]
    falls: tuple[int, ...]
    pass_shift: dict[str, float]
    detect_shift: dict[str, float]

    @property
    def steps(self) -> int:
        """Moving steps in all [-]."""
        return int(sum(self.rises) + sum(self.falls))

    @property
    def share(self) -> float:
        """Rising steps among the moving ones [-]."""
        n = self.steps
        return float(sum(self.rises)) / n if n else float("nan")

    @property
    def blocks(self) -> int:
        """Blocks with enough moving steps to count, m [-]."""
        return int(self.block_shares().size)

    def block_shares(self) -> FloatArray:
        """Each block's share, for the blocks with enough moving steps [-]."""
        r = np.asarray(self.rises, dtype=float)
        n = r + np.asarray(self.falls, dtype=float)
        keep = n >= MIN_BLOCK_STEPS
        out: FloatArray = r[keep] / n[keep]
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"rises": list(self.rises), "falls": list(self.falls),
                "pass_shift": dict(self.pass_shift), "detect_shift": dict(self.detect_shift)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RiseShare:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : mapping
            As written by :meth:`to_dict`.
        """
        return cls(tuple(int(v) for v in data["rises"]), tuple(int(v) for v in data["falls"]),
                   {d: float(v) for d, v in dict(data["pass_shift"]).items()},
                   {d: float(v) for d, v in dict(data["detect_shift"]).items()})


def closed_loop_mask(recording: Recording, config: MonitorConfig,
                     lambda_channel: str = "lambda_sensor") -> list[NDArray[np.bool_]]:
    """Per segment, the samples in closed-loop λ control near stoichiometry.

    The engine runs (``engine_speed`` above 400 rpm where logged), warm and with the sensor
    ready (as the other rules' enable conditions), the set point (where logged, else λ 1)
    within ``config.asymmetry_band`` of 1 and the reading within that band of it, and no
    fuel cut-off from ``config.answer_pre`` before one to ``config.event_window`` after it
    (the answers to it, the purge and the controller's return).

    Parameters
    ----------
    recording : Recording
        The trip.
    config : MonitorConfig
        ``asymmetry_band``, ``answer_pre``, ``event_window``, ``coolant_min``.
    lambda_channel : str
        The reading.
    """
    band = config.asymmetry_band
    out = []
    for seg in recording.segments:
        lam = np.asarray(seg.data[lambda_channel], dtype=float)
        t = seg.time
        ok = np.isfinite(lam) & (lam > 0)
        ref = (np.asarray(seg.data["lambda_setpoint"], dtype=float)
               if "lambda_setpoint" in seg.data else np.ones_like(lam))
        ok &= np.isfinite(ref) & (np.abs(ref - 1.0) <= band)
        ok &= np.abs(np.where(ok, lam, 1.0) - np.where(ok, ref, 1.0)) <= band
        if "engine_speed" in seg.data:
            ok &= np.asarray(seg.data["engine_speed"]) > config.running_speed
        if "coolant_temperature" in seg.data:
            ok &= np.asarray(seg.data["coolant_temperature"]) >= config.coolant_min
        if "sensor_ready" in seg.data:
            ok &= np.asarray(seg.data["sensor_ready"]) >= 0.5
        if "fuel_cut" in seg.data:
            cut = np.asarray(seg.data["fuel_cut"]) > 0.5
            edges = np.diff(np.r_[0, cut.astype(np.int8), 0])
            for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1),
                            strict=True):
                start, stop = float(t[a]), float(t[b - 1])
                ok &= ~((t >= start - config.answer_pre) & (t <= stop + config.event_window))
        out.append(ok)
    return out


def _counts(recording: Recording, masks: Sequence[NDArray[np.bool_]], block: float,
            lambda_channel: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Rising and falling steps of φ per block of ``block`` seconds of masked time."""
    rises: list[int] = []
    falls: list[int] = []
    elapsed = 0.0
    for seg, ok in zip(recording.segments, masks, strict=True):
        lam = np.asarray(seg.data[lambda_channel], dtype=float)
        if lam.size < 2:
            continue
        phi = 1.0 / np.where(ok, lam, 1.0)
        step = np.diff(phi)
        both = ok[1:] & ok[:-1]
        dt = np.diff(seg.time)
        t_in = elapsed + np.cumsum(np.where(both, dt, 0.0))
        elapsed = float(t_in[-1]) if t_in.size else elapsed
        idx = (t_in[both] // block).astype(int)
        if idx.size == 0:
            continue
        size = int(idx.max()) + 1
        up = np.bincount(idx, weights=(step[both] > 0).astype(float), minlength=size)
        down = np.bincount(idx, weights=(step[both] < 0).astype(float), minlength=size)
        while len(rises) < size:
            rises.append(0)
            falls.append(0)
        for i in np.flatnonzero(up + down):
            rises[i] += int(up[i])
            falls[i] += int(down[i])
    return tuple(rises), tuple(falls)


def rise_share(recording: Recording, config: MonitorConfig,
               lambda_channel: str = "lambda_sensor") -> RiseShare | None:
    """The trip's rise share in closed loop, with the shifts a slower sensor would make.

    Parameters
    ----------
    recording : Recording
        The trip on the log's own raster (or one that interpolates it linearly: each logged
        step then counts once per sample it spans, in time).
    config : MonitorConfig
        Closed-loop band, block length, specification (k_pass, k_detect, τ_nom).
    lambda_channel : str
        The reading.

    Returns
    -------
    RiseShare or None
        None where the trip moves in closed loop on fewer than 200 steps.

    Examples
    --------
    A limit cycle read by a sensor that is slow lean-to-rich rises on more steps than it
    falls:

    >>> from o2diag.recording import Recording, Segment
    >>> from o2diag.faults.box import inject_slow
    >>> t = np.arange(0.0, 120.0, 0.02)
    >>> lam = 1.0 + 0.03 * np.sin(2 * np.pi * 0.8 * t)
    >>> rec = Recording([Segment(t, {"lambda_sensor": lam})], {"lambda_sensor": "-"}, {}, 0.02)
    >>> config = MonitorConfig()
    >>> round(rise_share(rec, config).share, 2)
    0.5
    >>> slow = inject_slow(rec, "lean_to_rich", 3.0)
    >>> rise_share(slow, config).share > 0.55
    True
    """
    if lambda_channel not in recording.channels:
        return None
    masks = closed_loop_mask(recording, config, lambda_channel)
    block = config.asymmetry_block
    rises, falls = _counts(recording, masks, block, lambda_channel)
    if sum(rises) + sum(falls) < MIN_TRIP_STEPS:
        return None
    share = float(sum(rises)) / (sum(rises) + sum(falls))
    shifts: dict[str, dict[str, float]] = {"pass": {}, "detect": {}}
    for level, k in (("pass", config.must_pass_factor), ("detect", config.must_detect_factor)):
        for d in DIRECTIONS:
            copy = inject_slow(recording, d, k, config.tau_nominal, lambda_channel)
            r, f = _counts(copy, masks, block, lambda_channel)
            n = sum(r) + sum(f)
            moved = float(sum(r)) / n if n else share
            shifts[level][d] = _sign(d) * (moved - share)
    return RiseShare(rises, falls, shifts["pass"], shifts["detect"])


@dataclass(frozen=True)
class RiseShareTest:
    """The rise-share test, learned from healthy trips.

    A trip fails in direction d when its deviation from the healthy centre toward a slow
    sensor there, x_d = ±(s − c), exceeds μ0_d + z·σ(m): μ0_d the shift of a worst-acceptable
    part (the healthy trips' median ``pass_shift``), σ(m)² = σ_b² + σ_w²/m for a trip of m
    blocks, z for the test's share of the per-trip false-alarm target over the two
    directions. It decides only where the must-detect level μ1_d (the lower quartile of the
    healthy trips' ``detect_shift``) lies beyond that boundary on a trip as long as the
    median healthy one (``informative``): elsewhere the statistic cannot tell a must-detect
    part from a worst-acceptable one.

    Attributes
    ----------
    centre : the healthy trips' pooled share c [-]
    sigma_within : spread of a block's share within a trip, a standard deviation [-]
    sigma_between : what trips' shares scatter beyond their blocks', a standard deviation [-]
    pass_level, detect_level : μ0_d and μ1_d per direction [-]
    z : the fault boundary's standard deviations [-]
    blocks : the median healthy trip's blocks [-]
    trips : healthy trips learned from [-]
    """

    centre: float
    sigma_within: float
    sigma_between: float
    pass_level: dict[str, float]
    detect_level: dict[str, float]
    z: float
    blocks: int
    trips: int

    @classmethod
    def fit(cls, shares: Sequence[RiseShare | None], config: MonitorConfig) -> RiseShareTest:
        """Learn the test from healthy trips (None entries are trips without a share).

        Parameters
        ----------
        shares : sequence of RiseShare or None
            The healthy trips'.
        config : MonitorConfig
            ``false_alarm`` and ``asymmetry_share``.

        Raises
        ------
        ParameterError
            Fewer than three healthy trips with a share, or no false-alarm share.
        """
        have = [s for s in shares if s is not None]
        if len(have) < MIN_TRIPS:
            raise ParameterError(f"{len(have)} healthy trips move in closed loop on enough "
                                 f"steps: the rise-share test needs at least {MIN_TRIPS}")
        if not config.asymmetry_share > 0:
            raise ParameterError("asymmetry_share is 0: the rise-share test is off")
        rises = sum(sum(s.rises) for s in have)
        centre = float(rises) / sum(s.steps for s in have)
        within, sizes = [], []
        for s in have:
            b = s.block_shares()
            sizes.append(max(s.blocks, 1))
            if b.size >= 2:
                within.append(b - s.share)
        dev = np.concatenate(within) if within else np.zeros(0)
        # a standard deviation of one block's share, floored at the binomial spread of a
        # block with the median block's steps
        steps = np.median([n for s in have for n in np.add(s.rises, s.falls)
                           if n >= MIN_BLOCK_STEPS] or [MIN_BLOCK_STEPS])
        floor = float(np.sqrt(centre * (1.0 - centre) / steps))
        sigma_w = max(float(np.sqrt(np.sum(dev ** 2) / max(dev.size - len(within), 1)))
                      if dev.size > len(within) else 0.0, floor)
        trip = np.array([s.share for s in have])
        m = np.array(sizes, dtype=float)
        sigma_b = float(np.sqrt(max(0.0, float(np.var(trip, ddof=1))
                                    - float(np.mean(sigma_w ** 2 / m)))))
        pass_level = {d: float(np.median([s.pass_shift[d] for s in have]))
                      for d in DIRECTIONS}
        detect_level = {d: float(np.quantile([s.detect_shift[d] for s in have], DETECT_QUANTILE))
                        for d in DIRECTIONS}
        z = float(norm.isf(config.false_alarm * config.asymmetry_share / len(DIRECTIONS)))
        return cls(centre, sigma_w, sigma_b, pass_level, detect_level, z,
                   int(np.median(m)), len(have))

    def sd(self, blocks: int) -> float:
        """σ(m) of a trip's share [-].

        Parameters
        ----------
        blocks : int
            The trip's blocks m.
        """
        return float(np.sqrt(self.sigma_between ** 2
                             + self.sigma_within ** 2 / max(blocks, 1)))

    def boundary(self, direction: str, blocks: int | None = None) -> float:
        """The fault boundary on x_d, μ0_d + z·σ(m) [-].

        Parameters
        ----------
        direction : str
            ``"rich_to_lean"`` or ``"lean_to_rich"``.
        blocks : int, optional
            The trip's blocks m; default the median healthy trip's.
        """
        return self.pass_level[direction] + self.z * self.sd(
            self.blocks if blocks is None else blocks)

    def informative(self, direction: str) -> bool:
        """Whether a must-detect part reads beyond the boundary on the median trip.

        Parameters
        ----------
        direction : str
            ``"rich_to_lean"`` or ``"lean_to_rich"``.
        """
        return self.detect_level[direction] > self.boundary(direction)

    def deviation(self, share: RiseShare, direction: str) -> float:
        """x_d: the trip's share from the centre, toward a slow sensor in the direction [-].

        Parameters
        ----------
        share : RiseShare
            The trip's.
        direction : str
            ``"rich_to_lean"`` or ``"lean_to_rich"``.
        """
        return _sign(direction) * (share.share - self.centre)

    def decide(self, share: RiseShare | None) -> dict[str, bool]:
        """Per direction, whether the trip fails (never where the test is not
        informative; no direction fails on a trip without a share).

        Parameters
        ----------
        share : RiseShare or None
            The trip's.
        """
        if share is None:
            return dict.fromkeys(DIRECTIONS, False)
        return {d: self.informative(d)
                and self.deviation(share, d) > self.boundary(d, share.blocks)
                for d in DIRECTIONS}

    def slower(self, share: RiseShare | None) -> str | None:
        """The direction the trip's share says is slow, for naming a fault found otherwise:
        the one whose deviation lies beyond half of μ1 (what a must-detect lag in that
        direction does) and beyond 2σ, where the test is informative; None where neither or
        no share. The fault is already found, so the question is not pass or fail but a lag
        in that direction or not: a dead time, or a lag in both directions, leaves the share
        at 0, and the middle of 0 and μ1 parts the two.

        Parameters
        ----------
        share : RiseShare or None
            The trip's.
        """
        if share is None:
            return None
        named = [d for d in DIRECTIONS if self.informative(d) and self.deviation(share, d)
                 > max(0.5 * self.detect_level[d], 2.0 * self.sd(share.blocks))]
        return named[0] if len(named) == 1 else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (the model file's entry)."""
        return {"centre": self.centre, "sigma_within": self.sigma_within,
                "sigma_between": self.sigma_between, "pass_level": dict(self.pass_level),
                "detect_level": dict(self.detect_level), "z": self.z, "blocks": self.blocks,
                "trips": self.trips,
                "informative": {d: self.informative(d) for d in DIRECTIONS}}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RiseShareTest:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        data : mapping
            As written by :meth:`to_dict`.
        """
        return cls(float(data["centre"]), float(data["sigma_within"]),
                   float(data["sigma_between"]),
                   {d: float(v) for d, v in dict(data["pass_level"]).items()},
                   {d: float(v) for d, v in dict(data["detect_level"]).items()},
                   float(data["z"]), int(data["blocks"]), int(data["trips"]))
