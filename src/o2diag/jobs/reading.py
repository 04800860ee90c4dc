"""Reading logs into trips and analysing them: the composition of the readers
(:mod:`o2diag.io`), the trip split (:mod:`o2diag.prep.trips`) and the monitor's per-trip
analysis (:func:`o2diag.monitor.analysis.analyse_trip`), which itself reads no file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from o2diag._timing import timed
from o2diag.exceptions import ParameterError
from o2diag.io import load_measurements, resample_recording
from o2diag.io.channelmap import as_channel_map
from o2diag.monitor.analysis import TripAnalysis, analyse_trip, coarse_log
from o2diag.monitor.config import MonitorConfig
from o2diag.monitor.iumpr import IumprDefinition
from o2diag.monitor.transitions import log_step
from o2diag.prep.derived import derive_from_map
from o2diag.prep.trips import Trip, TripRule, slice_recording, split_trips, trip_name
from o2diag.recording import Recording

__all__ = ["analyse_file", "analyse_recording", "load_trips"]


def load_trips(path: Any, channel_map: Any = None, rasters: tuple[float | None, ...] = (None,),
               rule: TripRule | None = None, native: str | None = None
               ) -> list[tuple[Trip, list[Recording]]]:
    """Read a measurement once, onto each raster, and cut it into its trips.

    Each trip's recordings carry ``trip`` (index, start, stop, piece) in their metadata, and
    derived channels (the map's ``[engine]``) where the map asks for them.

    Parameters
    ----------
    path : path-like
        Any file :func:`o2diag.io.load_measurement` reads.
    channel_map : ChannelMap or path-like, optional
        The file's channel map.
    rasters : tuple of float or None
        Target rasters [s] (None: the map's, else 0.1 s); the trips are found on the first.
    rule : TripRule, optional
        Default the map's (``trip_pause``, ``trip_length``), else :class:`TripRule`'s.
    native : str, optional
        Also (last) the recording on this channel's own logging step
        (:func:`o2diag.io.load_measurements`).

    Raises
    ------
    ParameterError
        Where the engine never runs long enough for a trip.
    """
    cmap = as_channel_map(channel_map)
    rule = rule or TripRule.from_map(cmap)
    recs = [derive_from_map(r, cmap) for r in load_measurements(path, rasters, cmap,
                                                                native=native)]
    trips = split_trips(recs[0], rule)
    if not trips:
        raise ParameterError(f"{path}: no trip: the engine never runs for "
                             f"{rule.min_duration:g} s (engine_speed ≥ "
                             f"{rule.engine_off_speed:g} rpm)")
    out = []
    for trip in trips:
        info = {"trip": {"index": trip.index, "start": trip.start, "stop": trip.stop,
                         "piece": trip.piece, "of": len(trips)}}
        out.append((trip, [slice_recording(r, trip.start, trip.stop, info) for r in recs]))
    return out


def analyse_recording(name: str, recording: Recording, model: Any,
                      metadata: Mapping[str, Any], config: MonitorConfig,
                      iumpr: IumprDefinition | None = None) -> TripAnalysis:
    """Analyse a trip held in memory (any raster at least as fine as the event raster).

    Parameters
    ----------
    name : str
        How the trip is called in results.
    recording : Recording
        The trip.
    model : NARX
        The healthy-sensor model.
    metadata : mapping
        The model file's metadata.
    config : MonitorConfig
        Enable conditions and windows.
    iumpr : IumprDefinition, optional
        The denominator's conditions.
    """
    raster = float(metadata.get("raster", 0.1))
    output = str(metadata.get("output", "lambda_sensor"))
    coarse = recording if (config.answer_timing == "least_squares"
                           and coarse_log(log_step(recording, output), config)) else None
    return analyse_trip(name, resample_recording(recording, raster),
                        resample_recording(recording, config.event_raster), model, metadata,
                        config, iumpr, coarse)


def analyse_file(path: Any, model: Any, metadata: Mapping[str, Any], config: MonitorConfig,
                 channel_map: Any = None, iumpr: IumprDefinition | None = None,
                 trips: TripRule | None = None) -> list[TripAnalysis]:
    """Analyse each trip of a measurement file, read once onto the model raster and the event
    raster (:func:`load_trips`).

    Parameters
    ----------
    path : path-like
        The log (any format :func:`o2diag.io.load_measurement` reads).
    model : NARX
        The healthy-sensor model.
    metadata : mapping
        The model file's metadata.
    config : MonitorConfig
        Enable conditions and windows.
    channel_map : ChannelMap or path-like, optional
        The log's channel map (its ``[engine]`` data derive the air charge when needed).
    iumpr : IumprDefinition, optional
        The denominator's conditions.
    trips : TripRule, optional
        How the log splits into trips; default the map's.

    Returns
    -------
    list of TripAnalysis
        One per trip, named by :func:`~o2diag.prep.trips.trip_name`.
    """
    raster = float(metadata.get("raster", 0.1))
    file = Path(path).name
    output = str(metadata.get("output", "lambda_sensor"))
    # with the log on its own step too: a coarse log's answers are fitted on its samples
    least = config.answer_timing == "least_squares"
    reading: dict[str, float] = {}
    with timed(reading, "reading"):
        parts = load_trips(path, channel_map, (raster, config.event_raster), trips,
                           native=output if least else None)
    logged = max(sum(r[0].duration for _, r in parts), 1e-9)
    out = []
    for trip, recs in parts:
        coarse, fine = recs[0], recs[1]
        coarse.metadata["file"] = file
        own = recs[2] if least and coarse_log(recs[2].raster, config) else None
        analysis = analyse_trip(trip_name(file, trip, len(parts)), coarse, fine, model,
                                metadata, config, iumpr, own)
        # each trip carries its share of the file's reading, by duration
        analysis.timings["reading"] = reading["reading"] * (analysis.duration / logged)
        out.append(analysis)
    return out
