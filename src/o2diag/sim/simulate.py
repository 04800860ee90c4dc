"""The simulation chain: drive programme → driveline → engine, ECU, exhaust, sensor → logger.

Like pvlib's ModelChain, a short chain of named stages over the pure physics functions; each
stage's parameters are a dataclass (:mod:`o2diag.sim.params`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from o2diag import __version__
from o2diag.conventions import CANONICAL_CHANNELS, is_flag
from o2diag.exceptions import ParameterError
from o2diag.faults.fault import Fault
from o2diag.recording import Recording, Segment
from o2diag.sim.cycles import DriveProgramme, get_cycle
from o2diag.sim.params import (
    EcuParams,
    EngineParams,
    Environment,
    SensorParams,
    VehicleParams,
    as_kernel_tuple,
    params_dict,
)
from o2diag.sim.sensor import FAULT_CODES

__all__ = ["EXTRA_CHANNELS", "simulate"]

#: Channels the simulator logs beyond the canonical ones: the truth a car cannot log.
EXTRA_CHANNELS = {
    "gear": ("-", "engaged gear, 0 with the clutch open"),
    "boost_pressure": ("hPa", "pressure upstream of the throttle"),
    "air_mass_cylinder": ("mg/stroke", "true air charge per cylinder and cycle"),
    "lambda_engine_out": ("-", "true λ at the exhaust valves (≤ 10)"),
    "lambda_at_sensor": ("-", "true λ of the gas at the sensor tip, before its lag (≤ 10)"),
}


def simulate(
    cycle: DriveProgramme | str = "wltc",
    *,
    fault: Fault | None = None,
    vehicle: VehicleParams | None = None,
    engine: EngineParams | None = None,
    ecu: EcuParams | None = None,
    sensor: SensorParams | None = None,
    environment: Environment | None = None,
    raster: float = 0.01,
    dt: float = 0.005,
    random_state: int | None = 0,
) -> Recording:
    """Simulate one trip of the car and log it.

    Parameters
    ----------
    cycle : DriveProgramme or str
        The programme, or its name (see :func:`o2diag.sim.cycles.get_cycle`; synthetic trips
        are drawn with ``random_state``).
    fault : Fault, optional
        A sensor fault; None for a healthy sensor.
    vehicle, engine, ecu, sensor, environment : parameter dataclasses, optional
        Defaults: the 1.5 L turbo GDI car of :mod:`o2diag.sim.params`, warm start at 20 °C,
        sea level.
    raster : float
        Logging raster; a multiple of ``dt`` is sampled, else interpolated. [s]
    dt : float
        Internal simulation step, at most 0.01 s. [s]
    random_state : int, optional
        Seed of every random choice (noise, the ECU's map error, synthetic trips).

    Returns
    -------
    Recording
        One segment with the canonical channels (DESIGN.md §3) and :data:`EXTRA_CHANNELS`;
        metadata holds the seed, the fault and every parameter.

    Examples
    --------
    >>> from o2diag.sim import simulate
    >>> rec = simulate("steady_map", raster=0.1)
    >>> rec.units["lambda_sensor"], round(float(rec["lambda_sensor"].mean()), 1)
    ('-', 1.0)
    """
    if not 0 < dt <= 0.01:
        raise ParameterError(f"internal step dt = {dt} s must be within (0, 0.01] s")
    if not raster >= dt:
        raise ParameterError(f"raster {raster} s must be at least the internal step {dt} s")
    vehicle = vehicle or VehicleParams()
    engine = engine or EngineParams()
    ecu = ecu or EcuParams()
    sensor = sensor or SensorParams()
    environment = environment or Environment()
    programme = get_cycle(cycle, random_state) if isinstance(cycle, str) else cycle
    if not programme.is_road and not 1 <= programme.gear <= len(vehicle.gear_ratios):
        raise ParameterError(f"cycle {programme.name!r}: gear {programme.gear} does not exist")
    if programme.duration > 6 * 3600:
        raise ParameterError(f"cycle {programme.name!r} lasts {programme.duration:.0f} s; "
                             "at most 6 h per simulation")

    from o2diag.sim.kernel import OUTPUTS, run_kernel
    from o2diag.sim.vehicle import drive

    rng = np.random.default_rng(random_state)
    idle = np.full(round(programme.duration / dt) + 1, ecu.idle_speed)
    line = drive(programme, dt, vehicle, idle)
    n_steps = line.time.size
    noise = rng.standard_normal((n_steps, 5))
    ecu_phase = rng.uniform(0.0, 2.0 * np.pi, 2)
    # slow random loads: alternator and pumps [N·m], idle-speed control error [rpm]
    accessory = _ornstein_uhlenbeck(rng.standard_normal(n_steps), dt, 3.0, 1.5)
    idle_wobble = _ornstein_uhlenbeck(rng.standard_normal(n_steps), dt, 0.3, 12.0)
    coolant0 = (engine.thermostat_temperature if environment.start == "warm"
                else environment.ambient_temperature)
    ambient = np.array([environment.pressure * 100.0, environment.ambient_temperature, coolant0])
    code = FAULT_CODES[fault.pattern] if fault else 0
    fault_arr = np.array([code, fault.severity if fault else 0.0, fault.onset if fault else 0.0])
    engine_speed = line.engine_speed + np.where(line.gear == 0, idle_wobble, 0.0)
    stride = raster / dt
    log_every = round(stride) if abs(stride - round(stride)) < 1e-9 else 1
    out = run_kernel(
        line.time, engine_speed, line.torque_request + accessory, line.gear, line.fuel_trim,
        noise,
        as_kernel_tuple(engine), as_kernel_tuple(ecu), as_kernel_tuple(sensor),
        np.asarray(engine.friction_mep, dtype=np.float64),
        np.asarray(engine.boost_limit_speeds, dtype=np.float64),
        np.asarray(engine.boost_limit_pressures, dtype=np.float64),
        ambient, fault_arr, ecu_phase, log_every,
    )
    columns: dict[str, np.ndarray] = {name: out[i] for i, (name, _) in enumerate(OUTPUTS)}
    columns["vehicle_speed"] = line.vehicle_speed[::log_every]
    columns["gear"] = line.gear[::log_every]
    n_logged = out.shape[1]
    columns["ambient_temperature"] = np.full(n_logged, environment.ambient_temperature)
    columns["ambient_pressure"] = np.full(n_logged, environment.pressure)
    units = {name: unit for name, unit in OUTPUTS}
    units.update({c.name: c.unit for c in CANONICAL_CHANNELS})
    units.update({name: unit for name, (unit, _) in EXTRA_CHANNELS.items()})
    order = [c.name for c in CANONICAL_CHANNELS] + list(EXTRA_CHANNELS)
    time, logged = _log(line.time[::log_every], columns, raster, dt * log_every)
    metadata: dict[str, Any] = {
        "source": "o2diag.sim",
        "o2diag_version": __version__,
        "cycle": programme.name,
        "seed": random_state,
        "fault": None if fault is None else {"pattern": fault.pattern,
                                             "severity": fault.severity,
                                             "onset_s": fault.onset},
        "raster": raster,
        "dt": dt,
        "parameters": {
            "vehicle": params_dict(vehicle), "engine": params_dict(engine),
            "ecu": params_dict(ecu), "sensor": params_dict(sensor),
            "environment": params_dict(environment),
        },
    }
    segment = Segment(time, {name: logged[name] for name in order})
    return Recording([segment], {name: units[name] for name in order}, metadata, raster)


def _ornstein_uhlenbeck(white: np.ndarray, dt: float, tau: float, std: float) -> np.ndarray:
    """Coloured noise: white noise through a first-order lag, scaled to ``std``, from rest."""
    from scipy.signal import lfilter

    a = np.exp(-dt / tau)
    out: np.ndarray = lfilter([std * np.sqrt(1.0 - a * a)], [1.0, -a], white)
    return out


def _log(time: np.ndarray, columns: dict[str, np.ndarray], raster: float,
         dt: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The logger: point samples on the raster, as an ECU measurement does (no filter)."""
    if abs(raster / dt - 1.0) < 1e-9:  # the kernel already logged on the raster
        # time stamps: exact multiples of the raster, independent of accumulated rounding
        return np.arange(time.size) * raster, columns
    grid = np.arange(int(np.floor(time[-1] / raster + 1e-9)) + 1) * raster
    pos = np.searchsorted(time, grid, side="right") - 1
    logged = {}
    for name, values in columns.items():
        if is_flag(name) or name == "gear":
            logged[name] = values[pos]
        else:
            logged[name] = np.interp(grid, time, values)
    return grid, logged
