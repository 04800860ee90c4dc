"""Simulator of the car, the closed-loop λ controller and the UEGO sensor with its six faults.

Stages (each a module): :mod:`~o2diag.sim.cycles` (drive programmes), :mod:`~o2diag.sim.vehicle`
(road load, gearbox), :mod:`~o2diag.sim.engine` (mean-value engine physics),
:mod:`~o2diag.sim.sensor` (sensor lag and faults), :mod:`~o2diag.sim.kernel` (the compiled loop),
:mod:`~o2diag.sim.simulate` (the chain), :mod:`~o2diag.sim.steptest` (forced fuel steps and
their response metrics).
"""

from o2diag.faults.fault import Fault, parse_fault
from o2diag.sim.cycles import CYCLE_NAMES, DriveProgramme, get_cycle
from o2diag.sim.params import (
    EcuParams,
    EngineParams,
    Environment,
    SensorParams,
    VehicleParams,
    parse_active_test,
)
from o2diag.sim.simulate import EXTRA_CHANNELS, simulate

__all__ = [
    "CYCLE_NAMES",
    "EXTRA_CHANNELS",
    "DriveProgramme",
    "EcuParams",
    "EngineParams",
    "Environment",
    "Fault",
    "SensorParams",
    "VehicleParams",
    "get_cycle",
    "parse_active_test",
    "parse_fault",
    "simulate",
]
