"""Mean-value engine physics: pure functions (compiled with numba), SI units inside.

Air path: compressible throttle flow (isentropic orifice), manifold filling, speed-density
cylinder charge (thesis eq. 4.1: m = η_v · p · V_h / (R · T)), boost with a flow-dependent
turbo lag. Fuel path: the x-τ wall film (Aquino). Torque: indicated work of the burnt fuel minus
friction and pumping. Exhaust: plug-flow transport from the valves to the sensor.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

R_AIR = 287.05  # specific gas constant of air [J/(kg·K)]
KAPPA = 1.4  # ratio of specific heats of air [-]
_PSI_CRIT = math.sqrt(KAPPA * (2.0 / (KAPPA + 1.0)) ** ((KAPPA + 1.0) / (KAPPA - 1.0)))
_PR_CRIT = (2.0 / (KAPPA + 1.0)) ** (KAPPA / (KAPPA - 1.0))


@njit(cache=True)
def flow_function(pressure_ratio: float) -> float:
    """Isentropic flow function Ψ(p_down / p_up) of an orifice [-] (choked below 0.528)."""
    return flow_function_and_slope(pressure_ratio)[0]


@njit(cache=True)
def flow_function_and_slope(pressure_ratio: float) -> tuple[float, float]:
    """Ψ(pr) and dΨ/dpr, with Ψ² = 2κ/(κ−1)·(pr^(2/κ) − pr^((κ+1)/κ)) above the critical
    ratio 0.528 and Ψ constant (choked) below it."""
    pr = min(max(pressure_ratio, 0.0), 0.99999)
    if pr <= _PR_CRIT:
        return _PSI_CRIT, 0.0
    root = pr ** (1.0 / KAPPA)
    c = 2.0 * KAPPA / (KAPPA - 1.0)
    psi = math.sqrt(max(c * (root * root - pr * root), 1e-12))
    dpsi2 = c * ((2.0 / KAPPA) * root * root / pr - ((KAPPA + 1.0) / KAPPA) * root)
    return psi, dpsi2 / (2.0 * psi)


@njit(cache=True)
def throttle_flow(area: float, p_up: float, p_down: float, t_up: float) -> tuple[float, float]:
    """Mass flow through the throttle [kg/s] and its slope d flow / d p_down [kg/(s·Pa)];
    area [m²], pressures [Pa], temperature [K]."""
    psi, dpsi = flow_function_and_slope(p_down / p_up)
    scale = area * p_up / math.sqrt(R_AIR * t_up)
    return scale * psi, scale * dpsi / p_up


@njit(cache=True)
def interp1(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """Linear interpolation of a scalar in a short table, held flat outside it."""
    if x <= xp[0]:
        return fp[0]
    last = xp.size - 1
    if x >= xp[last]:
        return fp[last]
    i = 1
    while xp[i] < x:
        i += 1
    w = (x - xp[i - 1]) / (xp[i] - xp[i - 1])
    return fp[i - 1] + w * (fp[i] - fp[i - 1])


@njit(cache=True)
def volumetric_efficiency(speed: float, p_man: float, p_exh: float, peak: float) -> float:
    """Volumetric efficiency η_v [-] from engine speed [rpm] and manifold / exhaust pressure
    [Pa]: a speed curve with its peak at 3500 rpm and the residual-gas loss at low load."""
    x = (speed - 3500.0) / 3000.0
    eta = peak - 0.10 * x * x
    eta *= 1.0 - 0.04 * max(p_exh / max(p_man, 1.0e3) - 1.0, 0.0)
    return max(eta, 0.45)


@njit(cache=True)
def cylinder_charge(speed: float, p_man: float, t_man: float, p_exh: float,
                    displacement: float, n_cyl: float, peak: float) -> float:
    """Air mass per cylinder and cycle by speed density (thesis eq. 4.1) [kg]."""
    eta = volumetric_efficiency(speed, p_man, p_exh, peak)
    return eta * p_man * displacement / n_cyl / (R_AIR * t_man)


@njit(cache=True)
def friction_torque(speed: float, coolant: float, fmep0: float, fmep1: float, fmep2: float,
                    displacement: float) -> float:
    """Friction torque [N·m] from speed [rpm] and coolant temperature [°C]: fmep polynomial
    in speed, raised up to 80 % on a cold engine."""
    s = speed / 1000.0
    fmep = fmep0 + fmep1 * s + fmep2 * s * s
    cold = 1.0 + 0.8 * min(max((90.0 - coolant) / 70.0, 0.0), 1.0)
    return fmep * cold * displacement / (4.0 * math.pi)


@njit(cache=True)
def indicated_efficiency(speed: float, air_charge: float, peak: float) -> float:
    """Indicated efficiency [-] from speed [rpm] and air charge per cylinder [kg]."""
    x = (speed - 3000.0) / 3000.0
    return peak * (1.0 - 0.25 * math.exp(-air_charge / 150e-6)) * (1.0 - 0.04 * x * x)


@njit(cache=True)
def boost_limit(speed: float, speeds: np.ndarray, pressures: np.ndarray) -> float:
    """Full-load boost pressure [Pa] from engine speed [rpm] (table in hPa)."""
    return interp1(speed, speeds, pressures) * 100.0


@njit(cache=True)
def film_parameters(speed: float, coolant: float, x_warm: float, x_cold: float,
                    tau_warm: float, tau_cold: float) -> tuple[float, float]:
    """x [-] and τ [s] of the x-τ fuel film from speed [rpm] and coolant [°C]: a cold wall
    holds more fuel for longer; the film evaporates faster at high speed."""
    cold = min(max((90.0 - coolant) / 70.0, 0.0), 1.0)
    x = x_warm + (x_cold - x_warm) * cold
    tau = (tau_warm + (tau_cold - tau_warm) * cold) * math.sqrt(1500.0 / max(speed, 500.0))
    return x, max(tau, 0.03)


@njit(cache=True)
def exhaust_temperature(speed: float, air_charge: float) -> float:
    """Exhaust gas temperature at the sensor [K] from speed [rpm] and air charge [kg]."""
    return 780.0 + 300.0 * min(air_charge / 800e-6, 1.2) + 60.0 * speed / 6000.0


@njit(cache=True)
def delayed_value(coord: np.ndarray, values: np.ndarray, k: int, target: float,
                  j: int) -> tuple[float, int]:
    """Value of a history at coordinate ``target`` ≤ coord[k], by linear interpolation.

    ``coord`` is non-decreasing (time, cumulative crank angle or cumulative exhaust volume:
    plug flow); ``j`` is the search start from the previous step (the answer's index never
    decreases). Returns the value and the new start.
    """
    if target <= coord[0]:
        return values[0], 0
    while j < k and coord[j + 1] <= target:
        j += 1
    if j >= k:
        return values[k], k
    span = coord[j + 1] - coord[j]
    w = (target - coord[j]) / span if span > 0.0 else 1.0
    return values[j] + w * (values[j + 1] - values[j]), j
