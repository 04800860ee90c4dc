"""The Recording: the one in-memory type every stage of o2diag passes on.

A recording is a list of contiguous **segments** on one uniform raster ``T_s`` (DESIGN.md §2.1):
a gap in the time stamps splits it, and no lag, filter or window of a later stage crosses a
segment boundary (MATLAB's ``merge(iddata)``). Each segment holds the time stamps [s] and one
``float64`` array per channel (array convention in :mod:`o2diag.conventions`). Units are per
channel; metadata (source, seed, fault, parameters) is a JSON-serialisable dict.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from o2diag.exceptions import ChannelError, ParameterError

__all__ = ["GAP_FACTOR", "Recording", "Segment", "fuel_cut_source", "mask_runs"]

#: A time step larger than ``GAP_FACTOR`` rasters is a gap and starts a new segment.
GAP_FACTOR = 1.5
_RASTER_RTOL = 1e-6

FloatArray = NDArray[np.float64]


def _raster_of(time: FloatArray) -> float:
    if time.size < 2:
        return math.nan
    return float((time[-1] - time[0]) / (time.size - 1))


def mask_runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """The ``(start, stop)`` index pairs (stop exclusive) of the runs where ``mask`` holds.

    Parameters
    ----------
    mask : bool array
        One flag per sample.

    Examples
    --------
    >>> mask_runs(np.array([True, True, False, True]))
    [(0, 2), (3, 4)]
    """
    edges = np.diff(np.r_[0, np.asarray(mask).astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(),
                    strict=True))


def fuel_cut_source(recording: Recording) -> str | None:
    """Where a recording's ``fuel_cut`` came from (None: no cut-off can be seen): its
    metadata's ``fuel_cut_source`` where the reader derived the flag
    (:func:`o2diag.io.fallbacks.add_fallbacks`), ``"flag"`` where the log carries it.

    Parameters
    ----------
    recording : Recording
        A recording as the readers return it.
    """
    source = recording.metadata.get("fuel_cut_source")
    if source is None and "fuel_cut" in recording.channels \
            and "fuel_cut" not in recording.metadata.get("fallbacks", {}):
        return "flag"
    return str(source) if source is not None else None


@dataclass(eq=False)
class Segment:
    """A contiguous stretch of samples on a uniform raster.

    Parameters
    ----------
    time : array, shape (n_samples,)
        Time stamps, strictly increasing and uniformly spaced. [s]
    data : mapping of str to array, shape (n_samples,)
        One array per channel, converted to ``float64``.
    """

    time: FloatArray
    data: dict[str, FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.time = np.ascontiguousarray(self.time, dtype=np.float64)
        if self.time.ndim != 1 or self.time.size == 0:
            raise ParameterError(f"segment time must be a non-empty 1-D array, got shape "
                                 f"{self.time.shape}")
        if not np.all(np.isfinite(self.time)):
            raise ParameterError("segment time holds NaN or inf")
        self.data = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in self.data.items()}
        for name, values in self.data.items():
            if values.shape != self.time.shape:
                raise ChannelError(f"channel {name!r}: {values.shape[0] if values.ndim else 0} "
                                   f"samples, the segment's time has {self.time.size}")
        if self.time.size > 1:
            step = np.diff(self.time)
            raster = _raster_of(self.time)
            if raster <= 0 or np.any(step <= 0):
                raise ParameterError("segment time is not strictly increasing")
            if np.max(np.abs(step - raster)) > _RASTER_RTOL * raster + 1e-9:
                raise ParameterError(f"segment time is not on a uniform raster (steps "
                                     f"{step.min():.6g} to {step.max():.6g} s)")

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time.size)

    @property
    def raster(self) -> float:
        """Sample time T_s (NaN for a one-sample segment). [s]"""
        return _raster_of(self.time)

    @property
    def start(self) -> float:
        """First time stamp. [s]"""
        return float(self.time[0])

    @property
    def stop(self) -> float:
        """Last time stamp. [s]"""
        return float(self.time[-1])


class Recording:
    """Canonical channels with units, as segments on one raster, with metadata.

    Parameters
    ----------
    segments : sequence of Segment
        In time order, not overlapping, all with the same channels and raster.
    units : mapping of str to str
        Unit of every channel (``"-"`` for dimensionless), see :mod:`o2diag.conventions`.
    metadata : mapping, optional
        JSON-serialisable description: source, seed, fault, parameters.
    raster : float, optional
        The raster T_s [s]; required when every segment has a single sample.
    origin : str, optional
        Where the samples came from (a file path), for messages; not part of :meth:`equals`.

    Examples
    --------
    >>> import numpy as np
    >>> rec = Recording.from_arrays(np.r_[0.0, 0.1, 0.2, 5.0, 5.1],
    ...                             {"lambda_sensor": np.ones(5)}, {"lambda_sensor": "-"})
    >>> len(rec.segments), rec.raster
    (2, 0.1)
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        units: Mapping[str, str],
        metadata: Mapping[str, Any] | None = None,
        raster: float | None = None,
        origin: str | None = None,
    ) -> None:
        self.origin = origin
        if not segments:
            raise ParameterError("a recording needs at least one segment")
        self.segments: list[Segment] = list(segments)
        channels = tuple(self.segments[0].data)
        for i, seg in enumerate(self.segments):
            if tuple(seg.data) != channels:
                raise ChannelError(f"segment {i} has channels {sorted(seg.data)}, segment 0 "
                                   f"has {sorted(channels)}")
        missing = [c for c in channels if c not in units]
        if missing:
            raise ChannelError(f"no unit given for channel(s) {missing}")
        self.channels: tuple[str, ...] = channels
        self.units: dict[str, str] = {c: str(units[c]) for c in channels}
        self.metadata: dict[str, Any] = json.loads(json.dumps(dict(metadata or {})))
        rasters = [s.raster for s in self.segments if s.n_samples > 1]
        if raster is None:
            if not rasters:
                raise ParameterError("raster must be given when every segment has one sample")
            raster = rasters[0]
        self.raster = float(raster)
        if not self.raster > 0:
            raise ParameterError(f"raster {self.raster} s must be positive")
        for i, r in enumerate(rasters):
            if abs(r - self.raster) > _RASTER_RTOL * self.raster + 1e-9:
                raise ParameterError(f"segment {i} has raster {r:.9g} s, the recording "
                                     f"{self.raster:.9g} s")
        for i in range(1, len(self.segments)):
            if self.segments[i].start - self.segments[i - 1].stop <= GAP_FACTOR * self.raster:
                raise ParameterError(f"segments {i - 1} and {i} are not separated by a gap "
                                     f"(> {GAP_FACTOR} rasters); join them")

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        time: ArrayLike,
        data: Mapping[str, ArrayLike],
        units: Mapping[str, str],
        metadata: Mapping[str, Any] | None = None,
        raster: float | None = None,
        origin: str | None = None,
    ) -> Recording:
        """Build a recording from flat arrays, splitting at gaps into segments.

        Parameters
        ----------
        time : array, shape (n_samples,)
            Strictly increasing time stamps. [s]
        data : mapping of str to array, shape (n_samples,)
            Channel values.
        units : mapping of str to str
            Unit of every channel.
        metadata : mapping, optional
            Recording metadata.
        raster : float, optional
            T_s [s]; by default the median time step.
        origin : str, optional
            Where the samples came from, for messages.
        """
        t = np.asarray(time, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ParameterError(f"time must be a non-empty 1-D array, got shape {t.shape}")
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in data.items()}
        for name, values in arrays.items():
            if values.shape != t.shape:
                raise ChannelError(f"channel {name!r} has shape {values.shape}, time has "
                                   f"{t.shape}")
        step = np.diff(t)
        if raster is None:
            raster = float(np.median(step)) if step.size else None
        cuts = np.flatnonzero(step > GAP_FACTOR * raster) + 1 if raster else np.array([], int)
        bounds = np.r_[0, cuts, t.size]
        segments = [
            Segment(t[a:b], {k: v[a:b] for k, v in arrays.items()})
            for a, b in itertools.pairwise(bounds)
        ]
        return cls(segments, units, metadata, raster, origin)

    # --- access -------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        """Total number of samples over all segments."""
        return sum(s.n_samples for s in self.segments)

    @property
    def duration(self) -> float:
        """Summed duration of the segments, last minus first time stamp each (gaps
        excluded). [s]"""
        return float(sum(s.stop - s.start for s in self.segments))

    @property
    def time(self) -> FloatArray:
        """Time stamps of all segments, concatenated. [s]"""
        return np.concatenate([s.time for s in self.segments])

    def __getitem__(self, name: str) -> FloatArray:
        """Values of channel ``name`` over all segments, concatenated."""
        self._check_channel(name)
        return np.concatenate([s.data[name] for s in self.segments])

    def __contains__(self, name: object) -> bool:
        return name in self.channels

    def segment_values(self, name: str) -> list[FloatArray]:
        """Values of a channel, one array per segment.

        Parameters
        ----------
        name : str
            Channel name.
        """
        self._check_channel(name)
        return [s.data[name] for s in self.segments]

    def select(self, channels: Iterable[str]) -> Recording:
        """A recording with only some channels (same segments and metadata).

        Parameters
        ----------
        channels : iterable of str
            The channels to keep, in this order.
        """
        names = list(channels)
        for n in names:
            self._check_channel(n)
        segs = [Segment(s.time, {n: s.data[n] for n in names}) for s in self.segments]
        return Recording(segs, {n: self.units[n] for n in names}, self.metadata, self.raster,
                         self.origin)

    def equals(self, other: Recording) -> bool:
        """True when both hold bit-identical samples, channels, units, raster and metadata.

        Parameters
        ----------
        other : Recording
            The recording to compare with.
        """
        if (self.channels != other.channels or self.units != other.units
                or self.metadata != other.metadata or len(self.segments) != len(other.segments)
                or self.raster != other.raster):
            return False
        for a, b in zip(self.segments, other.segments, strict=True):
            if not np.array_equal(a.time, b.time):
                return False
            for c in self.channels:
                if not np.array_equal(a.data[c], b.data[c], equal_nan=True):
                    return False
        return True

    def _check_channel(self, name: str) -> None:
        if name not in self.channels:
            import difflib

            close = difflib.get_close_matches(name, self.channels, n=3, cutoff=0.0)
            source = self.origin or "recording"
            raise ChannelError(f"{source}: no channel {name!r}; closest: {', '.join(close)}")

    def __repr__(self) -> str:
        return (f"Recording({len(self.channels)} channels, {len(self.segments)} segment(s), "
                f"{self.n_samples} samples at {self.raster:g} s)")
