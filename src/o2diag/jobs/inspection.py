"""``o2diag inspect``: what a log holds — channels, units, ranges and rates, trips, fuel
cut-offs, gaps, narrow-band lines, PCA and an output-aware ranking — and what is weak in it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from o2diag.exceptions import ParameterError as O2DiagErrorAlias

__all__ = ["inspect_file"]

def _noise_stretches(recording: Any, channel: str, min_duration: float) -> Any:
    """Where the spectrum of λ means something: closed loop (or a ready sensor off its
    clamps), in stretches of at least ``min_duration`` seconds."""
    from o2diag.prep import select_runs

    if "closed_loop_active" in recording.channels:
        mask = recording["closed_loop_active"] > 0.5
    else:
        x = recording[channel]
        lo, hi = np.nanmin(x), np.nanmax(x)
        mask = np.isfinite(x) & (x > lo) & (x < hi)
        if "sensor_ready" in recording.channels:
            mask &= recording["sensor_ready"] > 0.5
    return select_runs(recording, mask, min_duration)


#: Channels whose being constant while the engine runs makes a log useless for the model.
_WATCHED = ("engine_speed", "air_mass", "fuel_mass", "maf", "rail_pressure", "throttle",
            "manifold_pressure", "lambda_controller", "lambda_sensor", "coolant_temperature")


def inspect_file(path: str | Path, channel_map: Any = None, raster: float | None = None,
                 channel: str = "lambda_sensor", plots: Path | None = None,
                 delimiter: str | None = None, decimal: str | None = None) -> dict[str, Any]:
    """Load one measurement and describe it: channels and ranges, rates and gaps, narrow-band
    lines of ``channel`` (and whether they move with engine speed), PCA and input ranking.

    Parameters
    ----------
    path : path-like
        The measurement.
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float, optional
        Target raster [s]; files o2diag wrote keep theirs by default.
    channel : str
        The channel whose spectrum is analysed.
    plots : Path, optional
        Folder for the figures (spectrum, PCA explained variance, loadings).
    delimiter, decimal : str, optional
        CSV only: column separator and decimal mark (detected by default).
    """
    from o2diag.io import load_measurement
    from o2diag.io.channelmap import as_channel_map
    from o2diag.prep import derive_from_map, recording_spectrum, track_lines
    from o2diag.prep.trips import ENGINE_OFF_SPEED, TripRule, fuel_cut_events, split_trips
    from o2diag.recording import fuel_cut_source
    from o2diag.select import principal_components, rank_inputs

    cmap = as_channel_map(channel_map)
    rec = derive_from_map(load_measurement(path, cmap, raster, delimiter=delimiter,
                                           decimal=decimal), cmap)
    checks = rec.metadata.get("time_checks", {})
    running = np.ones(rec.n_samples, bool)
    if "engine_speed" in rec.channels:
        running = np.nan_to_num(rec["engine_speed"]) >= ENGINE_OFF_SPEED
    channels = []
    for c in rec.channels:
        x = rec[c]
        finite = np.isfinite(x) & (running if running.any() else True)
        channels.append({
            "name": c, "unit": rec.units[c],
            "min": float(np.min(x[finite])) if finite.any() else None,
            "max": float(np.max(x[finite])) if finite.any() else None,
            "mean": float(np.mean(x[finite])) if finite.any() else None,
            "nan_share": float(1 - np.isfinite(x).mean()),
            "source_rate_hz": (1.0 / checks["channels"][c]["median_step"]
                               if c in checks.get("channels", {}) else 1.0 / rec.raster),
        })
    gaps = checks.get("gaps") or [[a.stop, b.start] for a, b in
                                  zip(rec.segments[:-1], rec.segments[1:], strict=True)]
    trips = split_trips(rec, TripRule.from_map(cmap))
    events = fuel_cut_events(rec)
    source = fuel_cut_source(rec)
    warnings = []
    if running.mean() < 0.995:
        warnings.append(f"{100 * (1 - running.mean()):.0f} % of the samples have the engine "
                        f"off (engine_speed < {ENGINE_OFF_SPEED:g} rpm): left out of the "
                        "channel statistics")
    if source is None:
        warnings.append("no fuel cut-off can be read: map a cut-off flag, an injection time "
                        "(injector_pulse_width), a fuel mass or flow, or the λ target "
                        "(lambda_setpoint)")
    elif not events:
        warnings.append(f"no fuel cut-off found (from {source})")
    made = set(rec.metadata.get("fallbacks", {})) | set(rec.metadata.get("derived", {}))
    for ch in channels:
        if ch["name"] in _WATCHED and ch["min"] is not None and ch["min"] == ch["max"] \
                and ch["name"] not in made:
            warnings.append(f"{ch['name']} is constant ({ch['min']:.4g}) while the engine runs")
    rates = [1.0 / r["median_step"] for r in checks.get("channels", {}).values()
             if r.get("median_step")]
    coolant = None
    if "coolant_temperature" in rec.channels:
        x = rec["coolant_temperature"][running] if running.any() else rec["coolant_temperature"]
        x = x[np.isfinite(x)]
        if x.size:
            coolant = {"start": float(x[0]), "end": float(x[-1]), "min": float(x.min()),
                       "max": float(x.max())}
    result: dict[str, Any] = {
        "kind": "inspection", "version": 1,
        "file": Path(path).name, "raster": rec.raster, "segments": len(rec.segments),
        "duration": rec.duration, "samples": rec.n_samples,
        "source_rate_hz": float(np.median(rates)) if rates else None,
        "logger": rec.metadata.get("logger"),
        "gaps": [{"start": g[0], "end": g[1], "length": g[1] - g[0]} for g in gaps],
        "channels": channels, "notes": rec.metadata.get("notes", []),
        "derived": rec.metadata.get("derived", {}),
        "fallbacks": rec.metadata.get("fallbacks", {}),
        "markers": len(rec.metadata.get("markers", [])),
        "trips": [{"index": t.index, "start": t.start, "stop": t.stop,
                   "duration": t.duration} for t in trips],
        "fuel_cut": {"source": source, "events": len(events),
                     "at_least_1s": sum(e["duration"] >= 1.0 for e in events),
                     "complete_at_least_1s": sum(e["duration"] >= 1.0 and e["complete"]
                                                 for e in events),
                     "list": events},
        "coolant": coolant, "engine_off_share": float(1 - running.mean()),
        "warnings": warnings,
        "lines": [], "pca": None, "ranking": [],
    }
    stem = Path(path).stem
    if channel in rec.channels:
        stretches = _noise_stretches(rec, channel, 20.0)
        if stretches is not None:
            n = round(20.0 / rec.raster)
            lines = track_lines(stretches, channel, min_duration=20.0)
            result["lines"] = [{"frequency": ln.frequency, "amplitude": ln.amplitude,
                                "prominence_db": ln.prominence_db,
                                "moves_with_operating_point": ln.moves_with_operating_point,
                                "by_operating_point": ln.by_operating_point} for ln in lines]
            if plots is not None:
                from o2diag.report.figures import plot_spectrum

                spec = recording_spectrum(stretches, channel, nperseg=n)
                plot_spectrum(spec, lines, plots / f"{stem}_spectrum.png",
                              f"{stem}: {channel}", rec.units[channel])
    try:
        pca = principal_components(rec)
    except O2DiagErrorAlias:
        pca = None
    if pca is not None:
        result["pca"] = {**pca.to_dict(), "table": pca.table()}
        if plots is not None:
            from o2diag.report.figures import plot_explained_variance, plot_loadings

            plot_explained_variance(pca, plots / f"{stem}_pca_explained.png")
            plot_loadings(pca, plots / f"{stem}_pca_loadings.png")
    if channel in rec.channels:
        result["ranking"] = [{"channel": r.channel, "correlation": r.correlation,
                              "lag": r.lag, "reason": r.reason}
                             for r in rank_inputs(rec, channel)]
    return result
