"""Physical checks of a simulated (or measured) trip, as numbers.

What a calibration engineer looks at first: distance and top speed against the cycle's
definition, how well the closed loop holds λ, how often the engine cut fuel and whether the
sensor reached its lean clamp, the warm-idle air charge.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from o2diag.recording import Recording

__all__ = ["TripSummary", "summarize_trip"]


@dataclass(frozen=True)
class TripSummary:
    """Key numbers of one trip.

    Attributes
    ----------
    duration : recorded time [s]
    distance : integral of vehicle speed (trapezoid) [km]
    max_vehicle_speed : [km/h]
    closed_loop_fraction : share of the time with the λ closed loop active [-]
    lambda_within_3pct : share of closed-loop time with |λ / λ_set − 1| ≤ 3 % [-]
    fuel_cuts : number of overrun fuel cut-offs [-]
    fuel_cuts_at_clamp : share of fuel cut-offs in which the sensor reached its lean clamp [-]
    idle_air_mass : median air charge at warm idle (clutch open, coolant ≥ 70 °C), NaN if none
        [mg/stroke]
    """

    duration: float
    distance: float
    max_vehicle_speed: float
    closed_loop_fraction: float
    lambda_within_3pct: float
    fuel_cuts: int
    fuel_cuts_at_clamp: float
    idle_air_mass: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in asdict(self).items()}


def summarize_trip(recording: Recording, lean_limit: float | None = None) -> TripSummary:
    """Summarise a trip with the canonical channels (and ``gear`` when present).

    Parameters
    ----------
    recording : Recording
        The trip.
    lean_limit : float, optional
        The sensor's lean clamp [-]; by default the largest λ reading of the trip.
    """
    distance = 0.0
    cuts = 0
    cuts_clamped = 0
    lam_all = recording["lambda_sensor"]
    clamp = float(np.nanmax(lam_all)) if lean_limit is None else lean_limit
    for seg in recording.segments:
        v = seg.data["vehicle_speed"] / 3.6
        distance += float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(seg.time))) / 1000.0
        cut = seg.data["fuel_cut"] > 0.5
        starts = np.flatnonzero(np.diff(cut.astype(np.int8)) == 1) + 1
        ends = np.r_[np.flatnonzero(np.diff(cut.astype(np.int8)) == -1) + 1, cut.size]
        for a in starts:
            b = ends[ends > a][0]
            cuts += 1
            cuts_clamped += bool(np.any(seg.data["lambda_sensor"][a:b] >= clamp - 1e-9))
    closed = recording["closed_loop_active"] > 0.5
    dev = np.abs(lam_all / recording["lambda_setpoint"] - 1.0)
    idle = np.zeros(closed.shape, bool)
    if "gear" in recording:
        idle = (recording["gear"] == 0) & (recording["coolant_temperature"] >= 70.0)
    return TripSummary(
        duration=recording.duration,
        distance=distance,
        max_vehicle_speed=float(np.nanmax(recording["vehicle_speed"])),
        closed_loop_fraction=float(closed.mean()),
        lambda_within_3pct=float(np.mean(dev[closed] <= 0.03)) if closed.any() else float("nan"),
        fuel_cuts=cuts,
        fuel_cuts_at_clamp=cuts_clamped / cuts if cuts else float("nan"),
        idle_air_mass=float(np.median(recording["air_mass"][idle])) if idle.any()
        else float("nan"),
    )
