"""Derived channels from physics (thesis eq. 4.1–4.3).

Speed density: the air mass trapped per cylinder and cycle is m = η_v · p · V_h / (R · T)
(eq. 4.1), with the manifold pressure p and temperature T, the displacement per cylinder V_h and
a volumetric efficiency η_v. The standardized charge m_std = p0 · V_h / (R · T0) (eq. 4.2,
p0 = 1013 hPa, T0 = 273 K) is a constant of the engine, so the useful channel is the relative
charge m / m_std (eq. 4.3). A log without an air-mass channel (the MX-5 log logs MAP, RPM and
injector pulse width only) so still offers the thesis's inputs, labelled as derived.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording, Segment

__all__ = ["add_derived_channels", "derive_from_map", "relative_charge", "speed_density_air_mass",
           "standardized_charge"]

R_AIR = 287.05  # [J/(kg·K)]
P0 = 101300.0  # [Pa]
T0 = 273.15  # [K]

FloatArray = NDArray[np.float64]


def speed_density_air_mass(manifold_pressure: FloatArray, manifold_temperature: FloatArray,
                           displacement: float, cylinders: int = 4,
                           volumetric_efficiency: float | FloatArray = 0.85) -> FloatArray:
    """Air mass per cylinder and cycle by speed density (thesis eq. 4.1).

    Parameters
    ----------
    manifold_pressure : array
        Intake manifold pressure. [hPa]
    manifold_temperature : array
        Intake air temperature. [°C]
    displacement : float
        Swept volume of all cylinders. [m³]
    cylinders : int
        Number of cylinders.
    volumetric_efficiency : float or array
        η_v estimate. [-]

    Returns
    -------
    array
        [mg per cylinder and cycle]

    Examples
    --------
    >>> round(float(speed_density_air_mass(1013.0, 20.0, 1.5e-3, 4, 1.0)), 1)
    451.4
    """
    if not displacement > 0 or cylinders < 1:
        raise ParameterError("displacement must be > 0 m³ and cylinders ≥ 1")
    p = np.asarray(manifold_pressure, dtype=np.float64) * 100.0
    t = np.asarray(manifold_temperature, dtype=np.float64) + T0
    m = np.asarray(volumetric_efficiency) * p * (displacement / cylinders) / (R_AIR * t) * 1e6
    return np.asarray(m, dtype=np.float64)


def standardized_charge(displacement: float, cylinders: int = 4) -> float:
    """m_std = p0 · V_h / (R · T0) (thesis eq. 4.2) [mg per cylinder and cycle].

    Parameters
    ----------
    displacement : float
        Swept volume of all cylinders. [m³]
    cylinders : int
        Number of cylinders.
    """
    return P0 * displacement / cylinders / (R_AIR * T0) * 1e6


def relative_charge(air_mass: FloatArray, displacement: float, cylinders: int = 4
                    ) -> FloatArray:
    """Relative charge m / m_std (thesis eq. 4.3) [-].

    Parameters
    ----------
    air_mass : array
        Air mass per cylinder and cycle. [mg]
    displacement : float
        Swept volume of all cylinders. [m³]
    cylinders : int
        Number of cylinders.
    """
    out = np.asarray(air_mass, dtype=np.float64) / standardized_charge(displacement, cylinders)
    return np.asarray(out, dtype=np.float64)


def add_derived_channels(recording: Recording, displacement: float | None, cylinders: int = 4,
                         volumetric_efficiency: float = 0.85) -> Recording:
    """Add ``air_mass`` by speed density when the log lacks it, and ``relative_charge``.

    The metadata's ``"derived"`` lists each added channel with its formula.

    Parameters
    ----------
    recording : Recording
        Needs ``manifold_pressure`` [hPa] and ``manifold_temperature`` [°C] for the air mass.
    displacement : float or None
        Swept volume of all cylinders [m³]; None adds nothing.
    cylinders : int
        Number of cylinders.
    volumetric_efficiency : float
        η_v estimate for speed density. [-]
    """
    if displacement is None:
        return recording
    have = set(recording.channels)
    derived: dict[str, str] = {}
    add_air = "air_mass" not in have and {"manifold_pressure", "manifold_temperature"} <= have
    if add_air:
        derived["air_mass"] = (f"speed density, eq. 4.1: η_v = {volumetric_efficiency:g}, "
                               f"V_h = {displacement / cylinders:.4g} m³")
    if add_air or "air_mass" in have:
        derived["relative_charge"] = (f"m / m_std, eq. 4.3: m_std = "
                                      f"{standardized_charge(displacement, cylinders):.1f} mg")
    if not derived:
        return recording
    segments = []
    for seg in recording.segments:
        data = dict(seg.data)
        if add_air:
            data["air_mass"] = speed_density_air_mass(
                data["manifold_pressure"], data["manifold_temperature"], displacement,
                cylinders, volumetric_efficiency)
        data["relative_charge"] = relative_charge(data["air_mass"], displacement, cylinders)
        segments.append(Segment(seg.time, data))
    units = dict(recording.units)
    units.update({"air_mass": "mg/stroke", "relative_charge": "-"})
    metadata = dict(recording.metadata)
    metadata["derived"] = {**metadata.get("derived", {}), **derived}
    return Recording(segments, {c: units[c] for c in segments[0].data}, metadata,
                     recording.raster, recording.origin)


def derive_from_map(recording: Recording, channel_map: Any) -> Recording:
    """:func:`add_derived_channels` with the engine data of a channel map (``[engine]``);
    unchanged without a map.

    Parameters
    ----------
    recording : Recording
        A mapped recording.
    channel_map : ChannelMap, optional
        Its channel map, read (:func:`o2diag.io.channelmap.as_channel_map`).
    """
    if channel_map is None:
        return recording
    engine = getattr(channel_map, "engine", None)
    if engine is None:
        raise ParameterError(f"derive_from_map: expected a read channel map (ChannelMap), got "
                             f"{type(channel_map).__name__}; read a file with "
                             "o2diag.io.channelmap.as_channel_map")
    return add_derived_channels(recording, engine.displacement, engine.cylinders,
                                engine.volumetric_efficiency)
