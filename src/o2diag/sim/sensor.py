"""The wideband sensor and its faults: pure functions (compiled with numba).

The sensor sees the fuel/air equivalence ratio φ = 1/λ of the gas at its tip and answers with
a first-order lag (thesis eq. 2.2 around stoichiometry; the pump current is linear in φ, and φ
mixes linearly with gas mass, so the lag acts on φ). Faults (DESIGN.md §1), severity against the
nominal sensor:

- slow, factor k: effective time constant k·τ_nom — in both directions (symmetric) or only when
  λ falls (lean-to-rich, φ rising) or rises (rich-to-lean); the direction is the sign of
  (input − state);
- delay, ΔT: extra dead time; asymmetric with the delayed copy x_d: lean-to-rich
  ``max(λ, λ_d)`` (the fall comes late, the rise does not), rich-to-lean ``min(λ, λ_d)``.
"""

from __future__ import annotations

import math

from numba import njit

#: Fault codes used inside the kernel: 0 none, then the six patterns in
#: :data:`o2diag.conventions.FAULT_PATTERNS` order.
FAULT_CODES = {"none": 0, "symmetric_delay": 1, "lean_to_rich_delay": 2,
               "rich_to_lean_delay": 3, "symmetric_slow": 4, "lean_to_rich_slow": 5,
               "rich_to_lean_slow": 6}


@njit(cache=True)
def sensor_time_constants(tau0: float, tau_nominal: float, aged_factor: float, code: int,
                          severity: float, active: bool) -> tuple[float, float]:
    """Time constants (lean-to-rich, rich-to-lean) of the element [s].

    A part's own τ0 holds unless ageing or a slow fault sets an effective k·τ_nom above it.
    """
    k_lr = aged_factor
    k_rl = aged_factor
    if active and code >= 4:
        if code == 4 or code == 5:
            k_lr = max(k_lr, severity)
        if code == 4 or code == 6:
            k_rl = max(k_rl, severity)
    return max(tau0, k_lr * tau_nominal), max(tau0, k_rl * tau_nominal)


@njit(cache=True)
def lag_step(state: float, gas: float, tau_lean_to_rich: float, tau_rich_to_lean: float,
             flow_scale: float, dt: float) -> float:
    """One exact step of the direction-dependent first-order lag on φ.

    λ falling (lean-to-rich) is φ rising: ``gas > state`` uses ``tau_lean_to_rich``.
    """
    tau = (tau_lean_to_rich if gas > state else tau_rich_to_lean) * flow_scale
    return state + (gas - state) * (1.0 - math.exp(-dt / tau))


@njit(cache=True)
def apply_delay_fault(phi: float, phi_delayed: float, code: int) -> float:
    """Combine the element's φ with its delayed copy for a delay fault (code 1–3).

    In λ = 1/φ: symmetric → λ_d; lean-to-rich → max(λ, λ_d) = 1/min(φ, φ_d);
    rich-to-lean → min(λ, λ_d) = 1/max(φ, φ_d).
    """
    if code == 1:
        return phi_delayed
    if code == 2:
        return min(phi, phi_delayed)
    if code == 3:
        return max(phi, phi_delayed)
    return phi


@njit(cache=True)
def reading(phi: float, offset: float, gain_error: float, noise: float, rich_limit: float,
            lean_limit: float) -> float:
    """The sensor's λ reading from φ: calibration error, noise, then the range clamp [-]."""
    lam = 1.0 / max(phi, 1.0e-3)
    lam = 1.0 + offset + (1.0 + gain_error) * (lam - 1.0) + noise
    return min(max(lam, rich_limit), lean_limit)
