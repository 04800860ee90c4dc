"""Preprocessing (thesis §4.2, DESIGN.md §2.3): spectra and narrow-band lines, filters,
outliers, scalers, detrending, block split, segmentation, derived channels.

Modules: :mod:`~o2diag.prep.spectrum`, :mod:`~o2diag.prep.filters`,
:mod:`~o2diag.prep.scaling`, :mod:`~o2diag.prep.segments`, :mod:`~o2diag.prep.derived`.
"""

from o2diag.prep.derived import (
    add_derived_channels,
    derive_from_map,
    relative_charge,
    speed_density_air_mass,
)
from o2diag.prep.filters import bandstop, hampel
from o2diag.prep.scaling import MinMaxScaler, ZScoreScaler, scaler_from_dict
from o2diag.prep.segments import (
    SPEED_BIN_EDGES,
    block_split,
    block_split_indices,
    detrend,
    select_runs,
    split_by_speed,
)
from o2diag.prep.spectrum import (
    Line,
    Spectrum,
    amplitude_spectrum,
    find_lines,
    recording_spectrum,
    track_lines,
)

__all__ = [
    "SPEED_BIN_EDGES",
    "Line",
    "MinMaxScaler",
    "Spectrum",
    "ZScoreScaler",
    "add_derived_channels",
    "amplitude_spectrum",
    "bandstop",
    "block_split",
    "block_split_indices",
    "derive_from_map",
    "detrend",
    "find_lines",
    "hampel",
    "recording_spectrum",
    "relative_charge",
    "scaler_from_dict",
    "select_runs",
    "speed_density_air_mass",
    "split_by_speed",
    "track_lines",
]
