"""A fault of the sensor's response (DESIGN.md §1): one of the six OBD patterns with its
severity against the nominal sensor."""

from __future__ import annotations

import math
from dataclasses import dataclass

from o2diag.conventions import DELAY_PATTERNS, FAULT_PATTERNS, SLOW_PATTERNS
from o2diag.exceptions import ParameterError

__all__ = ["Fault", "parse_fault"]


@dataclass(frozen=True)
class Fault:
    """One of the six OBD response-rate faults (DESIGN.md §1), severity against the nominal
    sensor.

    Attributes
    ----------
    pattern : one of :data:`o2diag.conventions.FAULT_PATTERNS`
    severity : extra dead time ΔT [s] for a delay pattern; factor k (effective time constant
        k·τ_nom, k ≥ 1) for a slow pattern
    onset : time from which the fault acts [s]
    """

    pattern: str
    severity: float
    onset: float = 0.0

    def __post_init__(self) -> None:
        if self.pattern not in FAULT_PATTERNS:
            raise ParameterError(f"unknown fault pattern {self.pattern!r}; expected one of "
                                 f"{', '.join(FAULT_PATTERNS)}")
        if not math.isfinite(self.severity):
            raise ParameterError(f"fault severity {self.severity} must be finite")
        if self.pattern in DELAY_PATTERNS and not 0 <= self.severity <= 2.0:
            raise ParameterError(f"{self.pattern}: extra delay {self.severity} s must be within "
                                 "0 … 2 s")
        if self.pattern in SLOW_PATTERNS and not 1 <= self.severity <= 50:
            raise ParameterError(f"{self.pattern}: time-constant factor {self.severity} must "
                                 "be within 1 … 50 (k·τ_nom)")
        if not self.onset >= 0:
            raise ParameterError(f"fault onset {self.onset} s must be ≥ 0")

    @property
    def kind(self) -> str:
        """``"delay"`` or ``"slow"``."""
        return "delay" if self.pattern in DELAY_PATTERNS else "slow"

    @property
    def directions(self) -> tuple[bool, bool]:
        """(acts lean-to-rich, acts rich-to-lean)."""
        if self.pattern.startswith("symmetric"):
            return True, True
        return self.pattern.startswith("lean_to_rich"), self.pattern.startswith("rich_to_lean")


def parse_fault(text: str) -> Fault:
    """Parse ``"pattern:severity"`` (as in ``--fault lean_to_rich_delay:0.3``).

    Parameters
    ----------
    text : str
        Pattern name, a colon, and the severity (ΔT in s or factor k).
    """
    pattern, sep, value = text.partition(":")
    if not sep:
        raise ParameterError(f"fault {text!r} must read PATTERN:SEVERITY, e.g. "
                             "lean_to_rich_delay:0.3")
    try:
        severity = float(value)
    except ValueError:
        raise ParameterError(f"fault severity {value!r} in {text!r} is not a number") from None
    return Fault(pattern.strip(), severity)
