"""In-use monitor performance ratio (DESIGN.md §1): numerator / denominator over trips.

The denominator follows CARB 13 CCR 1968.2 (d)(4.3.2) as commonly cited (verify before relying
on the exact figures; every number is a parameter): at least 600 s since engine start, at an
ambient ≥ −7 °C and below 2440 m (ambient pressure ≥ 750 hPa), with at least 300 s cumulative
at ≥ 40 km/h and 30 s of continuous idle (≤ 1.6 km/h). Where a log lacks ambient temperature or
pressure, that condition is taken as met (and said so). The numerator counts trips in which
the monitor matured a decision (fault or pass).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from o2diag.monitor.config import (
    IUMPR_IDLE_SPEED,
    IUMPR_MIN_AMBIENT_PRESSURE,
    IUMPR_MIN_AMBIENT_TEMPERATURE,
    IUMPR_MIN_DURATION,
    IUMPR_MIN_IDLE,
    IUMPR_MIN_SPEED_TIME,
    IUMPR_MINIMUM_RATIO,
    IUMPR_SPEED,
)
from o2diag.recording import Recording, mask_runs

__all__ = ["IumprDefinition", "iumpr_denominator"]


@dataclass(frozen=True)
class IumprDefinition:
    """The general denominator's conditions.

    Attributes
    ----------
    min_duration : since engine start [s]
    min_ambient_temperature : [°C]
    min_ambient_pressure : 2440 m altitude [hPa]
    speed : vehicle speed counted as driving [km/h]
    min_speed_time : cumulative time at or above ``speed`` [s]
    idle_speed : vehicle speed counted as idle [km/h]
    min_idle : continuous idle [s]
    minimum_ratio : required ratio (CARB 0.336; EU 0.1) [-]
    """

    min_duration: float = IUMPR_MIN_DURATION
    min_ambient_temperature: float = IUMPR_MIN_AMBIENT_TEMPERATURE
    min_ambient_pressure: float = IUMPR_MIN_AMBIENT_PRESSURE
    speed: float = IUMPR_SPEED
    min_speed_time: float = IUMPR_MIN_SPEED_TIME
    idle_speed: float = IUMPR_IDLE_SPEED
    min_idle: float = IUMPR_MIN_IDLE
    minimum_ratio: float = IUMPR_MINIMUM_RATIO

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return asdict(self)


def iumpr_denominator(recording: Recording, definition: IumprDefinition | None = None
                      ) -> dict[str, Any]:
    """Whether a trip counts in the denominator, with each condition's value.

    Parameters
    ----------
    recording : Recording
        The trip (any raster).
    definition : IumprDefinition, optional
        The conditions; default CARB's general denominator.
    """
    d = definition or IumprDefinition()
    raster = recording.raster
    duration = float(recording.time[-1] - recording.time[0]) + raster
    notes = []
    speed_time = idle = 0.0
    if "vehicle_speed" in recording.channels:
        for seg in recording.segments:
            v = seg.data["vehicle_speed"]
            speed_time += float(np.sum(v >= d.speed)) * raster
            runs = [b - a for a, b in mask_runs(v <= d.idle_speed)]
            if runs:
                idle = max(idle, float(max(runs)) * raster)
    else:
        notes.append("no vehicle_speed: the driving and idle conditions cannot be met")
    ambient_ok = True
    for name, limit in (("ambient_temperature", d.min_ambient_temperature),
                        ("ambient_pressure", d.min_ambient_pressure)):
        if name in recording.channels:
            ambient_ok &= bool(np.nanmedian(recording[name]) >= limit)
        else:
            notes.append(f"no {name}: its condition is taken as met")
    counts = (duration >= d.min_duration and speed_time >= d.min_speed_time
              and idle >= d.min_idle and ambient_ok)
    return {"denominator": bool(counts), "duration_s": duration, "time_at_speed_s": speed_time,
            "longest_idle_s": idle, "ambient_ok": bool(ambient_ok), "notes": notes}
