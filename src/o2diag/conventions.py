"""Conventions written down once: canonical channels, their units, the array convention.

Array convention
----------------
Time first: a signal is an array of shape ``(n_samples,)``, several signals ``(n_samples,
n_signals)``. A :class:`~o2diag.recording.Recording` holds one array per channel and segment.
Continuous channels and flags are all ``float64`` in memory (flags are 0.0 / 1.0; NaN marks a
missing value).

Units
-----
Every canonical channel has one unit after conversion (DESIGN.md §3). Unit strings are written as
measurement tools and pint read them (``"N*m"`` for N·m, ``"degC"`` for °C, ``"-"`` for
dimensionless). ``air_mass`` and ``fuel_mass`` are per cylinder and per engine cycle
(``"mg/stroke"``, German ``mg/Hub``).

Fault patterns
--------------
The six OBD response-rate patterns of DESIGN.md §1; "lean-to-rich" means λ falling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = [
    "CANONICAL_CHANNELS",
    "DELAY_PATTERNS",
    "FAULT_PATTERNS",
    "SLOW_PATTERNS",
    "STOICHIOMETRIC_AFR",
    "TAU_NOMINAL",
    "ChannelSpec",
    "canonical_unit",
    "is_flag",
]

#: Stoichiometric air/fuel ratio of E0 gasoline (thesis eq. 1.1, 1.2) [-].
STOICHIOMETRIC_AFR = 14.7
#: Default nominal time constant τ_nom of the installed sensor: an LSU 4.9-class wideband
#: sensor's step response (DESIGN.md §1) [s]; the monitor's profile (``[monitor]
#: tau_nominal``) sets the user's own sensor's.
TAU_NOMINAL = 0.075


@dataclass(frozen=True)
class ChannelSpec:
    """One canonical channel: its name, unit after conversion, kind and meaning."""

    name: str
    unit: str
    kind: Literal["continuous", "flag"]
    optional: bool
    description: str


_C = ChannelSpec
#: The canonical channels of DESIGN.md §3, in this order in every file o2diag writes.
CANONICAL_CHANNELS: tuple[ChannelSpec, ...] = (
    _C("vehicle_speed", "km/h", "continuous", False, "vehicle speed"),
    _C("engine_speed", "rpm", "continuous", False, "engine speed"),
    _C("torque", "N*m", "continuous", False, "engine brake torque at the crankshaft"),
    _C("air_mass", "mg/stroke", "continuous", False,
       "ECU air-charge estimate per cylinder and cycle"),
    _C("fuel_mass", "mg/stroke", "continuous", False,
       "commanded fuel mass per cylinder and cycle, all injections, after the λ correction"),
    _C("maf", "kg/h", "continuous", False, "mass air flow meter (upstream of the manifold)"),
    _C("rail_pressure", "bar", "continuous", False, "fuel rail pressure"),
    _C("manifold_pressure", "hPa", "continuous", False, "intake manifold pressure (MAP)"),
    _C("manifold_temperature", "degC", "continuous", False, "intake manifold air temperature"),
    _C("throttle", "%", "continuous", False, "throttle opening"),
    _C("lambda_controller", "-", "continuous", False,
       "closed-loop λ controller output as a fuel factor (1 = no correction)"),
    _C("lambda_sensor", "-", "continuous", False, "upstream wideband sensor reading λ"),
    _C("coolant_temperature", "degC", "continuous", False, "engine coolant temperature"),
    _C("lambda_setpoint", "-", "continuous", True, "λ set point"),
    _C("closed_loop_active", "-", "flag", True, "λ closed loop active"),
    _C("fuel_cut", "-", "flag", True, "overrun fuel cut-off active"),
    _C("sensor_ready", "-", "flag", True, "sensor heated and its signal valid"),
    _C("ambient_temperature", "degC", "continuous", True, "ambient air temperature"),
    _C("ambient_pressure", "hPa", "continuous", True, "ambient (barometric) pressure"),
)

_BY_NAME = {c.name: c for c in CANONICAL_CHANNELS}

FAULT_PATTERNS: tuple[str, ...] = (
    "symmetric_delay",
    "lean_to_rich_delay",
    "rich_to_lean_delay",
    "symmetric_slow",
    "lean_to_rich_slow",
    "rich_to_lean_slow",
)
DELAY_PATTERNS: tuple[str, ...] = FAULT_PATTERNS[:3]
SLOW_PATTERNS: tuple[str, ...] = FAULT_PATTERNS[3:]


def canonical_unit(name: str) -> str | None:
    """Unit of a canonical channel after conversion, or None for a non-canonical one.

    Parameters
    ----------
    name : str
        Channel name.
    """
    spec = _BY_NAME.get(name)
    return spec.unit if spec else None


def is_flag(name: str) -> bool:
    """True for the canonical flag channels (0/1 values, held rather than interpolated).

    Parameters
    ----------
    name : str
        Channel name.
    """
    spec = _BY_NAME.get(name)
    return spec is not None and spec.kind == "flag"
