"""Trips inside one log, and the fuel cut-off events of a recording.

A logger often records across several drives: the engine stops, the logger pauses or keeps
running. OBD judges a monitor per driving cycle, so o2diag judges per **trip**: a stretch in
which the engine runs, ended where the engine is off (engine speed below
:data:`ENGINE_OFF_SPEED`) or nothing is logged for longer than the pause limit (default 60 s,
``[options] trip_pause`` in the channel map, ``--trip-pause`` on the command line). Shorter
stops (a stall, a start–stop halt at a light) stay inside the trip. A long single drive may be
cut into pieces of a given length (``trip_length``) to calibrate on one log; such pieces are
not OBD driving cycles, and the results say so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording, Segment, mask_runs

__all__ = ["CALIBRATION_PIECE", "ENGINE_OFF_SPEED", "Trip", "TripRule", "fuel_cut_events",
           "slice_recording", "split_trips", "trip_name"]

#: Below this engine speed the engine is off (cranking runs at ≈ 150–300 rpm) [rpm].
ENGINE_OFF_SPEED = 250.0
#: Pieces a calibration cuts drives into when the logs hold fewer than two trips: five
#: minutes, so that a ten-minute drive gives two and each piece holds several overruns of an
#: ordinary drive [s].
CALIBRATION_PIECE = 300.0


@dataclass(frozen=True)
class TripRule:
    """How a log is split into trips.

    Attributes
    ----------
    pause : engine off or no samples for longer than this ends a trip [s]
    length : trips longer than this are cut into equal pieces no longer than it, optional [s]
    min_duration : shorter stretches of running engine are no trip (a start that stalled) [s]
    engine_off_speed : engine speed below which the engine is off [rpm]
    """

    pause: float = 60.0
    length: float | None = None
    min_duration: float = 10.0
    engine_off_speed: float = ENGINE_OFF_SPEED

    def __post_init__(self) -> None:
        if not self.pause > 0:
            raise ParameterError(f"trip pause {self.pause!r} must be > 0 s")
        if self.length is not None and not self.length > 0:
            raise ParameterError(f"trip length {self.length!r} must be > 0 s")

    @classmethod
    def from_map(cls, channel_map: Any, pause: float | None = None,
                 length: float | None = None) -> TripRule:
        """The rule of a channel map (``[options] trip_pause``, ``trip_length``), with the
        command line's values where given.

        Parameters
        ----------
        channel_map : ChannelMap or None
            The map; None for the defaults.
        pause, length : float, optional
            Overrides. [s]
        """
        base_pause = getattr(channel_map, "trip_pause", None) or cls.pause
        base_length = getattr(channel_map, "trip_length", None)
        return cls(pause=float(pause if pause is not None else base_pause),
                   length=length if length is not None else base_length)

    @classmethod
    def from_model(cls, metadata: dict[str, Any], channel_map: Any,
                   pause: float | None = None, length: float | None = None) -> TripRule:
        """The rule a calibrated model was calibrated with (``enable.trips`` of its file), so
        that diagnosis cuts logs as calibration did; then the map's; the command line's
        values where given.

        Parameters
        ----------
        metadata : dict
            The model file's metadata.
        channel_map : ChannelMap or None
            The logs' map.
        pause, length : float, optional
            Overrides. [s]
        """
        stored = (metadata.get("enable") or {}).get("trips") or {}
        return cls.from_map(channel_map, pause if pause is not None else stored.get("pause_s"),
                            length if length is not None else stored.get("length_s"))

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"pause_s": self.pause, "length_s": self.length,
                "min_duration_s": self.min_duration,
                "engine_off_speed_rpm": self.engine_off_speed}


@dataclass(frozen=True)
class Trip:
    """One trip of a log.

    Attributes
    ----------
    index : 1-based position in the log
    start, stop : first and last sample [s]
    piece : the trip was cut from a longer drive by :attr:`TripRule.length`
    """

    index: int
    start: float
    stop: float
    piece: bool = False

    @property
    def duration(self) -> float:
        """[s]"""
        return self.stop - self.start


def trip_name(file: str, trip: Trip, n_trips: int) -> str:
    """How results call a trip: the file's name, with the trip's index where the file holds
    several (``drive.csv trip 2``).

    Parameters
    ----------
    file : str
        The file's name.
    trip : Trip
        The trip.
    n_trips : int
        Trips in the file.
    """
    return file if n_trips == 1 else f"{file} trip {trip.index}"


def split_trips(recording: Recording, rule: TripRule | None = None) -> list[Trip]:
    """The trips of a recording.

    Parameters
    ----------
    recording : Recording
        A whole log.
    rule : TripRule, optional
        Pause limit, piece length, shortest trip; default :class:`TripRule`'s.

    Returns
    -------
    list of Trip
        In time order; empty where the engine never runs for ``rule.min_duration``.
    """
    rule = rule or TripRule()
    time = recording.time
    if "engine_speed" in recording.channels:
        rpm = recording["engine_speed"]
        running = np.isfinite(rpm) & (rpm >= rule.engine_off_speed)
    else:  # no engine speed: only the log's own pauses split it
        running = np.ones(time.size, bool)
    t = time[running]
    if t.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(t) > rule.pause)
    starts = np.r_[0, breaks + 1]
    stops = np.r_[breaks, t.size - 1]
    spans = [(float(t[a]), float(t[b])) for a, b in zip(starts, stops, strict=True)
             if t[b] - t[a] >= rule.min_duration]
    trips: list[Trip] = []
    for a, b in spans:
        pieces = 1 if rule.length is None else max(1, int(np.ceil((b - a) / rule.length
                                                                 - 1e-9)))
        edges = np.linspace(a, b, pieces + 1)
        for k in range(pieces):
            trips.append(Trip(len(trips) + 1, float(edges[k]), float(edges[k + 1]),
                              piece=pieces > 1))
    return trips


def slice_recording(recording: Recording, start: float, stop: float,
                    metadata: dict[str, Any] | None = None) -> Recording:
    """The part of a recording from ``start`` to ``stop`` (both included), its segments
    clipped.

    Parameters
    ----------
    recording : Recording
        The whole log.
    start, stop : float
        The span. [s]
    metadata : dict, optional
        Entries added to the metadata (the trip's index and span).
    """
    eps = 1e-9 * max(1.0, abs(stop))
    segments = []
    for seg in recording.segments:
        keep = (seg.time >= start - eps) & (seg.time <= stop + eps)
        if keep.sum() >= 2:
            segments.append(Segment(seg.time[keep], {k: v[keep] for k, v in seg.data.items()}))
    if not segments:
        raise ParameterError(f"{recording.origin or 'recording'}: no samples between "
                             f"{start:g} and {stop:g} s")
    meta = {**recording.metadata, **(metadata or {})}
    return Recording(segments, recording.units, meta, recording.raster, recording.origin)


def fuel_cut_events(recording: Recording) -> list[dict[str, Any]]:
    """The overrun fuel cut-offs of a recording (runs of its ``fuel_cut`` flag).

    Parameters
    ----------
    recording : Recording
        With a ``fuel_cut`` channel (logged or from :mod:`o2diag.io.fallbacks`).

    Returns
    -------
    list of dict
        ``start``, ``end``, ``duration`` [s] and ``complete`` (both edges inside the log: a
        cut-off running into the log's start or end, or a gap, has no measurable answer at that
        edge).
    """
    if "fuel_cut" not in recording.channels:
        return []
    out = []
    for seg in recording.segments:
        for a, b in mask_runs(seg.data["fuel_cut"] > 0.5):
            out.append({"start": float(seg.time[a]), "end": float(seg.time[b - 1]),
                        "duration": float(seg.time[b - 1] - seg.time[a]),
                        "complete": bool(a > 0 and b < seg.n_samples)})
    return out
