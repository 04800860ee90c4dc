"""The sensor monitor (thesis chapter 5, DESIGN.md §2.6–2.8): residuals, enable conditions,
window statistics, calibrated thresholds, maturation, isolation of the six patterns, IUMPR,
and evaluation.

One module per concept:

- :mod:`~o2diag.monitor.config`: every setting, with its unit.
- :mod:`~o2diag.monitor.transitions`: the sensor's dead time and time constant at each fuel
  cut-off entry (λ rising) and exit (λ falling).
- :mod:`~o2diag.monitor.residuals`: r = λ − λ̂ from the closed-loop NARX (eq. 5.1).
- :mod:`~o2diag.monitor.windows`: μ_r and σ_r (eq. 5.2, 5.3) on steady or event windows.
- :mod:`~o2diag.monitor.analysis`: all of that for one trip, before any threshold.
- :mod:`~o2diag.monitor.decision`: maturation (m of the last n), per-trip false-alarm
  probability, trouble codes.
- :mod:`~o2diag.monitor.calibration`: the healthy reference and thresholds for a stated
  false-alarm probability.
- :mod:`~o2diag.monitor.isolation`: the pattern, its confidence, per-direction ΔT and k.
- :mod:`~o2diag.monitor.diagnose`: the verdict object of a trip.
- :mod:`~o2diag.monitor.iumpr`, :mod:`~o2diag.monitor.evaluate`,
  :mod:`~o2diag.monitor.stats`: completion rate, evaluation, Clopper–Pearson intervals.
"""

from o2diag.monitor.analysis import TripAnalysis, analyse_trip
from o2diag.monitor.calibration import Calibration, TransitionReference, calibrate
from o2diag.monitor.config import RULES, MonitorConfig
from o2diag.monitor.decision import mature, trip_false_alarm, trouble_codes
from o2diag.monitor.diagnose import VERDICTS, diagnose, diagnose_trips
from o2diag.monitor.evaluate import NON_SENSOR, TripLabel, evaluate_diagnoses
from o2diag.monitor.iumpr import IumprDefinition, iumpr_denominator
from o2diag.monitor.stats import clopper_pearson, rate
from o2diag.monitor.transitions import LEAN_TO_RICH, RICH_TO_LEAN, Transition, find_transitions

__all__ = [
    "LEAN_TO_RICH",
    "NON_SENSOR",
    "RICH_TO_LEAN",
    "RULES",
    "VERDICTS",
    "Calibration",
    "IumprDefinition",
    "MonitorConfig",
    "Transition",
    "TransitionReference",
    "TripAnalysis",
    "TripLabel",
    "analyse_trip",
    "calibrate",
    "clopper_pearson",
    "diagnose",
    "diagnose_trips",
    "evaluate_diagnoses",
    "find_transitions",
    "iumpr_denominator",
    "mature",
    "rate",
    "trip_false_alarm",
    "trouble_codes",
]
