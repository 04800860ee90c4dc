"""Vehicle: road load, gearbox with a shift schedule, clutch → engine speed and torque request.

Backward-facing: the vehicle follows the speed trace (as a driver on a chassis dynamometer
within the trace tolerance); the road load (rolling resistance, aerodynamic drag, inertia)
gives the wheel torque, the gear gives engine speed and the brake-torque request at the
crankshaft. Negative requests are overrun (pedal released); the brakes take what the engine's
drag does not. Gear changes open the clutch for ``shift_time`` with the pedal lifted, so every
shift is a tip-out followed by a tip-in, as on a manual car.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator

from o2diag.sim.cycles import DriveProgramme
from o2diag.sim.engine import interp1
from o2diag.sim.params import VehicleParams, as_kernel_tuple

__all__ = ["DrivelineTrace", "drive"]

FloatArray = NDArray[np.float64]

_G = 9.81
_RHO_AIR = 1.2

# approximate full-load brake torque used by the shift schedule [rpm], [N·m]
_FL_SPEED = np.array([800.0, 1000, 1500, 1750, 2000, 4500, 5500, 6500])
_FL_TORQUE = np.array([110.0, 140, 205, 225, 235, 235, 220, 195])


@dataclass(frozen=True)
class DrivelineTrace:
    """Driveline quantities on the simulation grid.

    Attributes
    ----------
    time : [s]; vehicle_speed : [km/h]; engine_speed : [rpm]; torque_request : brake torque
    wanted at the crankshaft [N·m]; gear : engaged gear, 0 with the clutch open [-];
    fuel_trim : forced fuel factor [-]
    """

    time: FloatArray
    vehicle_speed: FloatArray
    engine_speed: FloatArray
    torque_request: FloatArray
    gear: FloatArray
    fuel_trim: FloatArray


@njit(cache=True)
def _full_load(n: float) -> float:
    return interp1(n, _FL_SPEED, _FL_TORQUE)


@njit(cache=True)
def _gearbox(v: FloatArray, a: FloatArray, dt: float, p, ratios: FloatArray,  # type: ignore[no-untyped-def]
             idle: FloatArray):
    """Shift schedule, clutch and shift events (sequential, hence compiled)."""
    n_steps = v.size
    n_out = np.empty(n_steps)
    torque = np.empty(n_steps)
    gear_out = np.zeros(n_steps)
    n_gears = ratios.size
    gear = 0
    shift_left = 0.0
    shift_from = 0.0
    hold = 0.0
    for k in range(n_steps):
        vk = v[k]
        force = (p.mass * _G * p.rolling_resistance * (1.0 if vk > 0.05 else 0.0)
                 + 0.5 * _RHO_AIR * p.drag_area * vk * vk
                 + p.mass * p.rotating_mass_factor * a[k])
        wheel_torque = force * p.wheel_radius
        wheel_rpm = vk / p.wheel_radius * 60.0 / (2.0 * np.pi)
        hold = max(hold - dt, 0.0)
        if vk < 0.3 / 3.6:
            gear = 0
            shift_left = 0.0
        elif gear == 0:
            # engage when the driver accelerates: the highest gear that keeps the engine
            # above the loaded downshift speed, first gear (slipping clutch) from standstill
            if a[k] > 0.0:
                gear = 1
                for g in range(2, n_gears + 1):
                    if wheel_rpm * ratios[g - 1] * p.final_drive > p.downshift_speed_high:
                        gear = g
                hold = 2.0
        elif shift_left <= 0.0 and hold <= 0.0:
            n_kin = wheel_rpm * ratios[gear - 1] * p.final_drive
            need = wheel_torque / (ratios[gear - 1] * p.final_drive * p.driveline_efficiency)
            load = min(max(need / _full_load(n_kin), 0.0), 1.0)
            n_up = p.upshift_speed_low + (p.upshift_speed_high - p.upshift_speed_low) * load
            n_dn = p.downshift_speed_low + (p.downshift_speed_high - p.downshift_speed_low) * load
            new = gear
            if gear < n_gears and n_kin > n_up:
                n_next = wheel_rpm * ratios[gear] * p.final_drive
                if n_next > n_dn + 150.0:
                    new = gear + 1
            elif gear > 1 and (n_kin < n_dn or need > 0.95 * _full_load(n_kin)) and a[k] >= 0:
                new = gear - 1
            elif a[k] < 0 and n_kin < p.declutch_speed:
                new = 0
            if new != gear:
                if new > 0:
                    shift_from = n_kin
                    shift_left = p.shift_time
                    hold = 2.5
                gear = new
        # engine speed and torque request
        if gear == 0:
            n_k = idle[k]
            q = p.accessory_torque
        else:
            ratio = ratios[gear - 1] * p.final_drive
            n_kin = wheel_rpm * ratio
            need = wheel_torque / (ratio * p.driveline_efficiency)
            if need < 0:
                need = wheel_torque / ratio * p.driveline_efficiency
            if shift_left > 0.0:
                frac = 1.0 - shift_left / p.shift_time
                n_k = shift_from + (n_kin - shift_from) * frac
                q = p.accessory_torque
                shift_left -= dt
            else:
                slip_speed = p.launch_speed + 400.0 * min(max(need / 150.0, 0.0), 1.0)
                if gear == 1 and n_kin < slip_speed and need > 0:
                    n_k = slip_speed  # clutch slipping on a start
                else:
                    n_k = n_kin
                q = need + p.accessory_torque
        n_out[k] = max(n_k, idle[k] * 0.85)
        torque[k] = min(q, _full_load(n_out[k]) * 1.05)
        gear_out[k] = gear
    return n_out, torque, gear_out


def drive(
    programme: DriveProgramme,
    dt: float,
    vehicle: VehicleParams,
    idle_speed: FloatArray,
) -> DrivelineTrace:
    """Run the driveline stage of a programme on the grid ``k·dt``.

    Parameters
    ----------
    programme : DriveProgramme
        Road trace or dynamometer programme.
    dt : float
        Simulation step. [s]
    vehicle : VehicleParams
        Road load and driveline.
    idle_speed : array
        Idle speed on the grid (from the ECU, depends on coolant). [rpm]
    """
    t = np.arange(round(programme.duration / dt) + 1, dtype=np.float64) * dt
    ratios = np.asarray(vehicle.gear_ratios, dtype=np.float64)
    trim = (np.ones_like(t) if programme.fuel_trim is None else
            np.asarray(programme.fuel_trim)[np.searchsorted(programme.time, t, "right") - 1])
    if programme.is_road:
        assert programme.vehicle_speed is not None
        spline = PchipInterpolator(programme.time, np.asarray(programme.vehicle_speed) / 3.6)
        v = np.maximum(spline(t), 0.0)
        a = spline(t, 1)
        n, q, gear = _gearbox(v, a, dt, as_kernel_tuple(vehicle), ratios, idle_speed)
        return DrivelineTrace(t, v * 3.6, n, q, gear, np.asarray(trim, dtype=np.float64))
    assert programme.engine_speed is not None and programme.torque is not None
    n = np.interp(t, programme.time, programme.engine_speed)
    q = np.interp(t, programme.time, programme.torque)
    ratio = ratios[programme.gear - 1] * vehicle.final_drive
    v = n / ratio * 2.0 * np.pi / 60.0 * vehicle.wheel_radius * 3.6
    return DrivelineTrace(t, v, n, q, np.full_like(t, float(programme.gear)),
                          np.asarray(trim, dtype=np.float64))
