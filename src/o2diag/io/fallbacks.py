"""Fallbacks for the optional canonical channels, computed in one place (DESIGN.md §3).

- ``lambda_setpoint``: 1 (stoichiometric operation) when the log lacks it;
- ``fuel_cut``: from a mapped DFCO flag when there is one (the channel map maps it to
  ``fuel_cut``), else where ``fuel_mass`` is below 2 % of its median while the engine turns
  (> 800 rpm);
- ``sensor_ready``: where the λ reading is finite and inside the sensor's range (0.6 … 20).

Each fallback used is listed in the metadata under ``"fallbacks"``.
"""

from __future__ import annotations

import numpy as np

from o2diag.recording import Recording, Segment

__all__ = ["add_fallbacks"]


def add_fallbacks(recording: Recording) -> Recording:
    """Add the fallbacks a recording needs; recordings that have the channels pass unchanged.

    Parameters
    ----------
    recording : Recording
        A mapped recording.
    """
    have = set(recording.channels)
    rules: dict[str, str] = {}
    if "lambda_sensor" in have and "lambda_setpoint" not in have:
        rules["lambda_setpoint"] = "constant 1"
    if "fuel_cut" not in have and {"fuel_mass", "engine_speed"} <= have:
        rules["fuel_cut"] = "fuel_mass < 2 % of its median while engine_speed > 800 rpm"
    if "sensor_ready" not in have and "lambda_sensor" in have:
        rules["sensor_ready"] = "lambda_sensor finite and within 0.6 … 20"
    if not rules:
        return recording
    median_fuel = (float(np.nanmedian(recording["fuel_mass"])) if "fuel_cut" in rules
                   else 0.0)
    segments = []
    for seg in recording.segments:
        data = dict(seg.data)
        if "lambda_setpoint" in rules:
            data["lambda_setpoint"] = np.ones(seg.n_samples)
        if "fuel_cut" in rules:  # a fuel mass without a positive median has no cut-off to see
            cut = ((data["fuel_mass"] < 0.02 * median_fuel) & (data["engine_speed"] > 800)
                   & (median_fuel > 0))
            data["fuel_cut"] = cut.astype(np.float64)
        if "sensor_ready" in rules:
            lam = data["lambda_sensor"]
            data["sensor_ready"] = (np.isfinite(lam) & (lam > 0.6) & (lam < 20)).astype(float)
        segments.append(Segment(seg.time, data))
    units = dict(recording.units)
    units.update(dict.fromkeys(rules, "-"))
    metadata = dict(recording.metadata)
    metadata["fallbacks"] = rules
    return Recording(segments, units, metadata, recording.raster, recording.origin)
