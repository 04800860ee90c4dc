"""Drive programmes: regulatory speed traces, dynamometer programmes and synthetic trips.

A :class:`DriveProgramme` is either a **road** programme (a vehicle-speed trace that the vehicle
model turns into gear, engine speed and torque) or a **dynamometer** programme (engine speed and
torque request prescribed, the car held in one gear on a chassis dynamometer, as the thesis's
training data, Figs 4.2–4.4). Dynamometer programmes contain tip-ins, tip-outs and overrun fuel
cut-offs (DESIGN.md, where the information is).

The WLTC class 3b and NEDC traces are package data taken from the public repository
JRCSTU/wltp (EUPL 1.1+), files ``wltp/cycles/V_class3b.txt`` and ``V_nedc.txt``; the speed
tables are regulatory facts (UN GTR No. 15, Reg. (EU) 2017/1151 Annex XXI; UN R83).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import FileFormatError, ParameterError

__all__ = [
    "CYCLE_NAMES",
    "DriveProgramme",
    "from_speed_file",
    "get_cycle",
    "highway_trip",
    "idle_heavy_trip",
    "mixed_trip",
    "nedc",
    "speed_torque_sweep",
    "steady_state_map",
    "urban_trip",
    "wltc",
]

FloatArray = NDArray[np.float64]

#: The thesis's operating points (Tables 4.2–4.7). [rpm]
THESIS_SPEEDS = (1000.0, 1500.0, 2000.0, 2600.0, 3100.0)


@dataclass(frozen=True)
class DriveProgramme:
    """What the car is asked to do.

    Attributes
    ----------
    name : str
        Short name (``"wltc"``, ``"steady_map"``, ...).
    time : array
        Breakpoint times, strictly increasing. [s]
    vehicle_speed : array or None
        Road programme: vehicle speed at the breakpoints (interpolated monotonically). [km/h]
    engine_speed, torque : array or None
        Dynamometer programme: engine speed [rpm] and brake-torque request [N·m] at the
        breakpoints (interpolated linearly; negative torque is overrun).
    gear : int
        Dynamometer programme: the gear the car is held in.
    fuel_trim : array or None
        Forced open-loop fuel factor at the breakpoints (held), for step tests; 1 = none.
    """

    name: str
    time: FloatArray
    vehicle_speed: FloatArray | None = None
    engine_speed: FloatArray | None = None
    torque: FloatArray | None = None
    gear: int = 4
    fuel_trim: FloatArray | None = field(default=None)

    def __post_init__(self) -> None:
        t = np.asarray(self.time, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0) or t[0] != 0:
            raise ParameterError(f"cycle {self.name!r}: time must start at 0 and increase")
        road = self.vehicle_speed is not None
        dyno = self.engine_speed is not None and self.torque is not None
        if road == dyno:
            raise ParameterError(f"cycle {self.name!r}: give a vehicle speed trace, or engine "
                                 "speed and torque")
        for name in ("vehicle_speed", "engine_speed", "torque", "fuel_trim"):
            arr = getattr(self, name)
            if arr is not None and np.asarray(arr).shape != t.shape:
                raise ParameterError(f"cycle {self.name!r}: {name} has "
                                     f"{np.asarray(arr).shape} values, time {t.shape}")
        if road and np.any(np.asarray(self.vehicle_speed) < 0):
            raise ParameterError(f"cycle {self.name!r}: negative vehicle speed")

    @property
    def duration(self) -> float:
        """Length of the programme. [s]"""
        return float(self.time[-1])

    @property
    def is_road(self) -> bool:
        """True for a vehicle-speed trace."""
        return self.vehicle_speed is not None


def _read_trace(path: Path | os.PathLike[str], name: str) -> DriveProgramme:
    try:
        raw = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: cannot read a speed trace (columns time_s, speed_kmh): "
                              f"{exc}") from exc
    if raw.shape[1] < 2 or raw.shape[0] < 2:
        raise FileFormatError(f"{path}: expected columns time_s, speed_kmh and ≥ 2 rows")
    t, v = raw[:, 0] - raw[0, 0], raw[:, 1]
    if np.any(np.diff(t) <= 0):
        raise FileFormatError(f"{path}: time_s must increase strictly")
    if np.any(v < 0) or np.any(v > 300):
        raise FileFormatError(f"{path}: speed_kmh must be within 0 … 300 km/h")
    return DriveProgramme(name, t, vehicle_speed=v)


def wltc() -> DriveProgramme:
    """WLTC class 3b, 1800 s, 23.27 km (package data)."""
    return _read_trace(Path(str(files("o2diag.sim") / "data" / "wltc_class3b.csv")), "wltc")


def nedc() -> DriveProgramme:
    """NEDC (4 × ECE-15 + EUDC), 1180 s, 11.0 km (package data)."""
    return _read_trace(Path(str(files("o2diag.sim") / "data" / "nedc.csv")), "nedc")


def from_speed_file(path: str | os.PathLike[str]) -> DriveProgramme:
    """A road programme from a CSV speed trace.

    Parameters
    ----------
    path : path-like
        CSV with a header row and the columns ``time_s`` [s] and ``speed_kmh`` [km/h].
    """
    return _read_trace(Path(path), Path(path).stem)


class _Builder:
    """Piecewise-linear dynamometer programme: hold, ramp, step."""

    def __init__(self, speed: float, torque: float) -> None:
        self.t, self.n, self.q = [0.0], [speed], [torque]

    def to(self, duration: float, speed: float | None = None, torque: float | None = None) -> None:
        self.t.append(self.t[-1] + duration)
        self.n.append(self.n[-1] if speed is None else speed)
        self.q.append(self.q[-1] if torque is None else torque)

    def hold(self, duration: float) -> None:
        self.to(duration)

    def build(self, name: str, gear: int) -> DriveProgramme:
        return DriveProgramme(name, np.array(self.t), engine_speed=np.array(self.n),
                              torque=np.array(self.q), gear=gear)


def _max_torque(speed: float) -> float:
    """Approximate full-load brake torque of the default engine, for programme limits [N·m]."""
    return float(np.interp(speed, [1000, 1500, 1750, 2000, 4500, 5500, 6500],
                           [140, 205, 225, 235, 235, 220, 195]))


def steady_state_map(
    speeds: tuple[float, ...] = THESIS_SPEEDS,
    torques: tuple[float, ...] = (20.0, 50.0, 80.0, 110.0, 140.0, 170.0),
    hold: float = 8.0,
    gear: int = 4,
) -> DriveProgramme:
    """Grid of engine-speed × torque points held ``hold`` seconds (thesis Fig 4.4).

    Within a speed the torque rises in steps (0.3 s) and, every second point, falls back; each
    speed row ends with a large tip-out and tip-in (lowest ↔ highest torque) and an overrun fuel
    cut-off (4 s); the next speed is reached by a 3 s ramp. Torques above 90 % of full load
    are skipped.

    Parameters
    ----------
    speeds : tuple of float
        Engine speeds of the grid, by default the thesis's operating points. [rpm]
    torques : tuple of float
        Brake torques of the grid. [N·m]
    hold : float
        Time at each point. [s]
    gear : int
        Gear on the chassis dynamometer.
    """
    b = _Builder(speeds[0], torques[0])
    b.hold(hold)
    for i, n in enumerate(speeds):
        if i:
            b.to(3.0, speed=n, torque=torques[0])
            b.hold(hold)
        feasible = [q for q in torques if q <= 0.9 * _max_torque(n)]
        for j, q in enumerate(feasible[1:], start=1):
            b.to(0.3, torque=q)
            b.hold(hold)
            if j % 2 == 0:
                b.to(0.3, torque=feasible[j - 1])
                b.hold(hold / 2)
                b.to(0.3, torque=q)
                b.hold(hold / 2)
        b.to(0.3, torque=feasible[0])  # tip-out
        b.hold(hold / 2)
        b.to(0.3, torque=feasible[-1])  # tip-in
        b.hold(hold / 2)
        b.to(0.4, torque=-20.0)
        b.hold(4.0)
        b.to(0.3, torque=torques[0])
        b.hold(hold / 2)
    return b.build("steady_map", gear)


def speed_torque_sweep(
    torques: tuple[float, ...] = (40.0, 90.0, 140.0),
    speeds: tuple[float, ...] = (1500.0, 2500.0, 3500.0),
    n_range: tuple[float, float] = (1000.0, 3600.0),
    ramp: float = 40.0,
    gear: int = 4,
) -> DriveProgramme:
    """Speed ramps at constant torque and torque ramps at constant speed (thesis Fig 4.3).

    Between the ramps: tip-ins to 90 % of full load, tip-outs, and overrun fuel cut-offs.

    Parameters
    ----------
    torques : tuple of float
        Brake torques of the speed ramps. [N·m]
    speeds : tuple of float
        Engine speeds of the torque ramps. [rpm]
    n_range : tuple of float
        Lowest and highest engine speed of the speed ramps. [rpm]
    ramp : float
        Duration of one speed ramp (a torque ramp takes half of it each way). [s]
    gear : int
        Gear on the chassis dynamometer.
    """
    lo, hi = n_range
    b = _Builder(lo, torques[0])
    b.hold(5.0)
    for q in torques:
        b.to(1.0, torque=q)
        b.to(ramp, speed=hi)
        b.to(ramp, speed=lo)
        b.to(0.4, torque=-20.0)
        b.hold(3.0)
        b.to(0.3, torque=q)
        b.hold(3.0)
    for n in speeds:
        b.to(3.0, speed=n, torque=20.0)
        b.hold(3.0)
        b.to(ramp / 2, torque=0.95 * _max_torque(n))
        b.to(ramp / 2, torque=20.0)
        b.to(0.3, torque=0.9 * _max_torque(n))
        b.hold(4.0)
        b.to(0.3, torque=30.0)
        b.hold(4.0)
        b.to(0.4, torque=-20.0)
        b.hold(4.0)
        b.to(0.3, torque=60.0)
        b.hold(4.0)
    return b.build("sweep", gear)


def _trip_from_phases(name: str, phases: list[tuple[float, float]]) -> DriveProgramme:
    """A 1 Hz speed trace from (duration [s], target speed [km/h]) phases with ramps."""
    t, v = [0.0], [0.0]
    for duration, target in phases:
        t.append(t[-1] + max(duration, 1.0))
        v.append(max(target, 0.0))
    grid = np.arange(0.0, np.floor(t[-1]) + 1.0)
    return DriveProgramme(name, grid, vehicle_speed=np.interp(grid, t, v))


def _accel_time(dv_kmh: float, accel: float) -> float:
    return abs(dv_kmh) / 3.6 / accel


def urban_trip(random_state: int | np.random.Generator | None = 0) -> DriveProgramme:
    """A short urban trip: 4–7 stop-and-go legs up to 30–50 km/h, stops of 5–40 s (IUMPR).

    Parameters
    ----------
    random_state : int or Generator, optional
        Seed of the trip's random choices.
    """
    rng = np.random.default_rng(random_state)
    phases: list[tuple[float, float]] = [(rng.uniform(10, 25), 0.0)]
    for _ in range(int(rng.integers(4, 8))):
        vmax = rng.uniform(30, 50)
        phases.append((_accel_time(vmax, rng.uniform(0.8, 1.4)), vmax))
        phases.append((rng.uniform(8, 40), vmax + rng.uniform(-5, 5)))
        phases.append((_accel_time(vmax, rng.uniform(0.7, 1.2)), 0.0))
        phases.append((rng.uniform(5, 40), 0.0))
    return _trip_from_phases("urban", phases)


def idle_heavy_trip(random_state: int | np.random.Generator | None = 0) -> DriveProgramme:
    """Congested driving: long idles (40–150 s) and short crawls up to 15–30 km/h (IUMPR).

    Parameters
    ----------
    random_state : int or Generator, optional
        Seed of the trip's random choices.
    """
    rng = np.random.default_rng(random_state)
    phases: list[tuple[float, float]] = [(rng.uniform(30, 60), 0.0)]
    for _ in range(int(rng.integers(5, 9))):
        vmax = rng.uniform(15, 30)
        phases.append((_accel_time(vmax, rng.uniform(0.6, 1.0)), vmax))
        phases.append((rng.uniform(5, 20), vmax))
        phases.append((_accel_time(vmax, rng.uniform(0.6, 1.0)), 0.0))
        phases.append((rng.uniform(40, 150), 0.0))
    return _trip_from_phases("idle_heavy", phases)


def highway_trip(random_state: int | np.random.Generator | None = 0) -> DriveProgramme:
    """A highway trip: on-ramp, 100–130 km/h cruise with speed changes and an overtaking,
    off-ramp, 12–20 min (IUMPR).

    Parameters
    ----------
    random_state : int or Generator, optional
        Seed of the trip's random choices.
    """
    rng = np.random.default_rng(random_state)
    phases: list[tuple[float, float]] = [(15.0, 0.0), (12.0, 50.0), (rng.uniform(20, 60), 50.0)]
    cruise = rng.uniform(100, 130)
    phases.append((_accel_time(cruise - 50, 0.8), cruise))
    total = 0.0
    target = rng.uniform(700, 1100)
    while total < target:
        hold = rng.uniform(40, 160)
        phases.append((hold, cruise))
        new = float(np.clip(cruise + rng.uniform(-25, 15), 80, 135))
        phases.append((_accel_time(new - cruise, 0.5), new))
        total += hold + phases[-1][0]
        cruise = new
    phases.append((_accel_time(cruise - 60, 0.8), 60.0))
    phases.append((30.0, 50.0))
    phases.append((_accel_time(50, 1.0), 0.0))
    phases.append((15.0, 0.0))
    return _trip_from_phases("highway", phases)


def mixed_trip(random_state: int | np.random.Generator | None = 0) -> DriveProgramme:
    """A commute of 12–20 min: urban legs, an idle of 35–70 s, 5–9 min of rural driving at
    60–90 km/h, more urban legs. It meets the IUMPR general denominator (DESIGN.md §1) with
    few fuel cut-offs, which is what the completion rate is about.

    Parameters
    ----------
    random_state : int or Generator, optional
        Seed of the trip's random choices.
    """
    rng = np.random.default_rng(random_state)

    def legs(count: int) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for _ in range(count):
            vmax = rng.uniform(30, 50)
            out.append((_accel_time(vmax, rng.uniform(0.8, 1.4)), vmax))
            out.append((rng.uniform(8, 40), vmax + rng.uniform(-5, 5)))
            out.append((_accel_time(vmax, rng.uniform(0.7, 1.2)), 0.0))
            out.append((rng.uniform(5, 25), 0.0))
        return out

    phases: list[tuple[float, float]] = [(rng.uniform(10, 25), 0.0)]
    phases += legs(int(rng.integers(2, 5)))
    phases.append((rng.uniform(35, 70), 0.0))
    cruise = rng.uniform(60, 90)
    phases.append((_accel_time(cruise, 1.0), cruise))
    total, target = 0.0, rng.uniform(300, 540)
    while total < target:
        hold = rng.uniform(40, 120)
        new = float(np.clip(cruise + rng.uniform(-20, 20), 55, 95))
        phases += [(hold, cruise), (_accel_time(new - cruise, 0.6), new)]
        total += hold + phases[-1][0]
        cruise = new
    phases.append((_accel_time(cruise, 1.0), 0.0))
    phases.append((rng.uniform(5, 20), 0.0))
    phases += legs(int(rng.integers(2, 5)))
    return _trip_from_phases("mixed", phases)


#: Names accepted by :func:`get_cycle` (and ``o2diag simulate --cycle``).
CYCLE_NAMES = ("wltc", "nedc", "steady_map", "sweep", "urban", "idle_heavy", "highway",
               "mixed")


def get_cycle(name: str, random_state: int | np.random.Generator | None = 0) -> DriveProgramme:
    """A drive programme by name, or from a speed-trace CSV file when ``name`` is a path.

    Parameters
    ----------
    name : str
        One of :data:`CYCLE_NAMES`, or the path of a ``time_s, speed_kmh`` CSV file.
    random_state : int or Generator, optional
        Seed of the synthetic trips (``urban``, ``idle_heavy``, ``highway``, ``mixed``).
    """
    builders = {"wltc": wltc, "nedc": nedc, "steady_map": steady_state_map,
                "sweep": speed_torque_sweep}
    if name in builders:
        return builders[name]()
    synthetic = {"urban": urban_trip, "idle_heavy": idle_heavy_trip, "highway": highway_trip,
                 "mixed": mixed_trip}
    if name in synthetic:
        return synthetic[name](random_state)
    if name.lower().endswith((".csv", ".txt")):
        if not Path(name).is_file():
            raise ParameterError(f"cycle file {name} does not exist")
        return from_speed_file(name)
    raise ParameterError(f"unknown cycle {name!r}; expected one of {', '.join(CYCLE_NAMES)} "
                         "or a CSV speed trace (time_s, speed_kmh)")
