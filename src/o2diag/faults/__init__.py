"""Faults of the sensor's response (DESIGN.md §1): the six OBD patterns
(:mod:`~o2diag.faults.fault`) and the fault-simulation box that makes threshold parts from
logs of a healthy sensor (:mod:`~o2diag.faults.box`).

A stage of its own below every other: the simulator's sensor takes a :class:`Fault`, the
monitor's calibration injects with the box, and neither imports the other.
"""

from o2diag.faults.box import (
    MUST_PASS,
    faulted_phi,
    faulted_phi_rows,
    inject_fault,
    inject_must_pass,
    inject_slow,
    lambda_quantum,
    lean_clamp,
    refresh_mask,
    unclamped_phi,
)
from o2diag.faults.fault import Fault, parse_fault

__all__ = ["MUST_PASS", "Fault", "faulted_phi", "faulted_phi_rows", "inject_fault",
           "inject_must_pass", "inject_slow", "lambda_quantum", "lean_clamp", "parse_fault",
           "refresh_mask", "unclamped_phi"]
