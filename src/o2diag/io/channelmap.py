"""TOML channel maps: which source channel feeds each canonical channel (DESIGN.md §3).

.. code-block:: toml

    [options]
    raster = 0.1                 # model raster T_s [s]
    stoichiometric_afr = 14.7
    time = "Time"                # source time channel (default: found by name)
    trip_pause = 60.0            # engine off or log paused longer than this ends a trip [s]
    trip_length = 600.0          # optional: cut longer trips into pieces of this length [s]
    cut_off_lambda_target = 1.5  # a λ target above this marks an overrun fuel cut-off [-]

    [engine]                     # for derived channels (thesis eq. 4.1–4.3)
    displacement = 1.839e-3      # [m³]
    cylinders = 4
    volumetric_efficiency = 0.85

    [channels]
    time = "t"                   # the time channel may also be named here
    engine_speed = "RPM"         # a header "RPM (rpm)" is found by "RPM", its unit taken
    manifold_pressure = { name = "MAP", unit = "kPa" }
    lambda_controller = { name = "Gego", convention = "percent_neutral_100" }
    injector_pulse_width = { name = "PW", unit = "ms" }   # a channel of one's own naming
    fuel_cut = { name = "DFCO", kind = "flag" }
    closed_loop_active = { name = "Fuel mode", on = [2, 4] }  # status values meaning "on"
    sensor_ready = { name = "Status", bit = 3 }                # one bit of a status word
    air_mass = { name = "rl_raw", scale = 0.0234, offset = 0.0, unit = "mg/stroke" }

A ``unit`` given in the map is the source's unit when the file has none, and must agree with
the file's when it has one, unless ``override_unit = true`` says the file's is wrong;
``to_unit`` sets the unit of a channel of one's own naming (a canonical channel always gets
its canonical unit); ``gauge = true`` (or a unit such as ``psig``) marks a gauge pressure,
made absolute with the logged ``ambient_pressure`` (its median) or else the standard
atmosphere, with a note; a header that carries its unit (``MAF (g/s)``,
``Eng spd(nmot_w)(1/min)``) gives it where the file has no unit row. ``scale`` and ``offset``
turn raw counts into the unit: physical = raw · scale + offset, before any unit conversion.
``on`` (a list of values) or ``bit`` (a bit number of an integer status word) make a flag of
a status channel. Channels outside the canonical list keep their (converted) unit.

A source ``name`` is matched against the file's channel names exactly, then against the
parts of a header that carries a unit or an alias: ``RPM`` finds ``RPM (rpm)``, ``lamsoni_w``
and ``Lambda act`` both find ``Lambda act(lamsoni_w)(-)``; a name that matches several
channels is an error that lists them.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from o2diag.conventions import CANONICAL_CHANNELS, STOICHIOMETRIC_AFR, canonical_unit, is_flag
from o2diag.exceptions import ParameterError
from o2diag.io.units import CONTROLLER_CONVENTIONS

__all__ = ["CUT_OFF_LAMBDA_TARGET", "TRIP_PAUSE", "ChannelMap", "ChannelSource", "EngineGeometry",
           "as_channel_map", "channel_map_from_dict", "load_channel_map", "store_channel_map",
           "stored_channel_map"]

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

#: Default of ``[options] trip_pause``: engine off or no samples for longer ends a trip [s].
TRIP_PAUSE = 60.0
#: Default of ``[options] cut_off_lambda_target``: no combustion runs leaner; a λ target
#: above it is the ECU's overrun target (MHD logs 235 AFR) [-].
CUT_OFF_LAMBDA_TARGET = 1.5
_KEYS = ("name", "unit", "to_unit", "convention", "kind", "scale", "offset", "on", "bit",
         "gauge", "override_unit")


@dataclass(frozen=True)
class ChannelSource:
    """Where one target channel comes from.

    Attributes
    ----------
    target : the name in the recording (canonical or of one's choosing)
    name : the source channel's name in the file
    unit : the source unit when the file gives none (or to check it against), optional
    target_unit : unit in the recording; the canonical unit, else ``to_unit`` or the source's
    convention : λ controller convention, optional
    kind : ``"continuous"`` or ``"flag"`` (held, not interpolated, when resampled)
    scale, offset : raw counts to the unit, physical = raw · scale + offset
    on : values of a status channel that make the flag true, optional
    bit : bit of an integer status word that makes the flag true, optional
    gauge : a gauge pressure (against the ambient): made absolute on loading
    override_unit : ``unit`` replaces the unit the file gives (a logger that writes a wrong
        one), with a note
    """

    target: str
    name: str
    unit: str | None = None
    target_unit: str | None = None
    convention: str | None = None
    kind: str = "continuous"
    scale: float = 1.0
    offset: float = 0.0
    on: tuple[float, ...] | None = None
    bit: int | None = None
    gauge: bool = False
    override_unit: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The map entry (TOML table) this source was read from."""
        out: dict[str, Any] = {"name": self.name}
        if self.unit is not None:
            out["unit"] = self.unit
        if self.target_unit is not None and canonical_unit(self.target) is None:
            out["to_unit"] = self.target_unit
        if self.convention is not None:
            out["convention"] = self.convention
        if self.kind != ("flag" if is_flag(self.target) else "continuous"):
            out["kind"] = self.kind
        if self.scale != 1.0:
            out["scale"] = self.scale
        if self.offset != 0.0:
            out["offset"] = self.offset
        if self.on is not None:
            out["on"] = list(self.on)
        if self.bit is not None:
            out["bit"] = self.bit
        if self.gauge:
            out["gauge"] = True
        if self.override_unit:
            out["override_unit"] = True
        return out


@dataclass(frozen=True)
class EngineGeometry:
    """Engine constants for derived channels.

    Attributes
    ----------
    displacement : swept volume of all cylinders [m³]
    cylinders : number of cylinders [-]
    volumetric_efficiency : constant estimate of η_v for speed density [-]
    """

    displacement: float | None = None
    cylinders: int = 4
    volumetric_efficiency: float = 0.85


@dataclass(frozen=True)
class ChannelMap:
    """A parsed channel map.

    Attributes
    ----------
    sources : one :class:`ChannelSource` per target channel
    raster : model raster T_s [s], optional
    stoichiometric_afr : for AFR → λ [-]
    time : source time channel name, optional
    engine : :class:`EngineGeometry`
    origin : the map's file, for messages
    trip_pause : engine off or log paused longer than this ends a trip [s]
    trip_length : longer trips are cut into pieces of this length, optional [s]
    cut_off_lambda_target : a λ target above this marks a fuel cut-off [-]
    time_unit : unit of the time channel, optional (default s)
    """

    sources: tuple[ChannelSource, ...]
    raster: float | None = None
    stoichiometric_afr: float = STOICHIOMETRIC_AFR
    time: str | None = None
    engine: EngineGeometry = field(default_factory=EngineGeometry)
    origin: str = "channel map"
    trip_pause: float = TRIP_PAUSE
    trip_length: float | None = None
    cut_off_lambda_target: float = CUT_OFF_LAMBDA_TARGET
    time_unit: str | None = None

    @property
    def name(self) -> str:
        """The map's file name (no folders), for result files."""
        return Path(self.origin).name

    def to_dict(self) -> dict[str, Any]:
        """The map's TOML tables, as :func:`channel_map_from_dict` reads them back (what a
        model file stores, so that later commands need no ``--channels``)."""
        options: dict[str, Any] = {"stoichiometric_afr": self.stoichiometric_afr,
                                   "trip_pause": self.trip_pause,
                                   "cut_off_lambda_target": self.cut_off_lambda_target}
        if self.raster is not None:
            options["raster"] = self.raster
        if self.trip_length is not None:
            options["trip_length"] = self.trip_length
        channels: dict[str, Any] = {}
        if self.time is not None:
            channels["time"] = ({"name": self.time, "unit": self.time_unit}
                                if self.time_unit else self.time)
        channels.update({s.target: s.to_dict() for s in self.sources})
        engine = {"displacement": self.engine.displacement, "cylinders": self.engine.cylinders,
                  "volumetric_efficiency": self.engine.volumetric_efficiency}
        if engine["displacement"] is None:
            del engine["displacement"]
        return {"options": options, "engine": engine, "channels": channels}


def _source(origin: str, target: str, spec: Any) -> ChannelSource:
    where = f"{origin}: [channels] {target}"
    if not _NAME.fullmatch(target):
        raise ParameterError(f"{where}: a channel name must be an identifier")
    canonical = {c.name: c for c in CANONICAL_CHANNELS}
    base = target[:-3] if target.endswith("_b2") else target
    if base not in canonical:
        close = difflib.get_close_matches(base, list(canonical), n=1, cutoff=0.85)
        if close:
            raise ParameterError(f"{where}: {target!r} is not a canonical channel; did you "
                                 f"mean {close[0]!r}? (a channel of one's own naming must "
                                 "not look like a misspelled canonical one)")
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise ParameterError(f"{where}: expected a source name or a table with 'name'")
    unknown = set(spec) - set(_KEYS)
    if unknown:
        raise ParameterError(f"{where}: unknown key(s) {sorted(unknown)}; expected "
                             f"{', '.join(_KEYS)}")
    for key in ("scale", "offset"):
        if key in spec and not (isinstance(spec[key], int | float)
                                and not isinstance(spec[key], bool)
                                and math.isfinite(spec[key])):
            raise ParameterError(f"{where}: {key} {spec[key]!r} must be a number")
    if "scale" in spec and spec["scale"] == 0:
        raise ParameterError(f"{where}: scale 0 would erase the channel")
    on = spec.get("on")
    if on is not None and (not isinstance(on, list) or not on
                           or not all(isinstance(v, int | float) for v in on)):
        raise ParameterError(f"{where}: on must be a list of numbers (the status values "
                             "that mean true)")
    bit = spec.get("bit")
    if bit is not None and (not isinstance(bit, int) or isinstance(bit, bool)
                            or not 0 <= bit < 63):
        raise ParameterError(f"{where}: bit {bit!r} must be a bit number 0 … 62")
    if on is not None and bit is not None:
        raise ParameterError(f"{where}: give on or bit, not both")
    convention = spec.get("convention")
    if convention is not None and convention not in CONTROLLER_CONVENTIONS:
        raise ParameterError(f"{where}: convention {convention!r} must be one of "
                             f"{', '.join(CONTROLLER_CONVENTIONS)}")
    kind = spec.get("kind", "flag" if is_flag(target) or on is not None or bit is not None
                    else "continuous")
    if kind not in ("continuous", "flag"):
        raise ParameterError(f"{where}: kind {kind!r} must be 'continuous' or 'flag'")
    for key in ("gauge", "override_unit"):
        if key in spec and not isinstance(spec[key], bool):
            raise ParameterError(f"{where}: {key} must be true or false")
    if spec.get("override_unit") and not spec.get("unit"):
        raise ParameterError(f"{where}: override_unit needs the unit that replaces the file's")
    target_unit = canonical[target].unit if target in canonical else spec.get("to_unit")
    return ChannelSource(target, spec["name"], spec.get("unit"), target_unit, convention, kind,
                         float(spec.get("scale", 1.0)), float(spec.get("offset", 0.0)),
                         None if on is None else tuple(float(v) for v in on), bit,
                         bool(spec.get("gauge", False)), bool(spec.get("override_unit", False)))


def load_channel_map(path: str | os.PathLike[str]) -> ChannelMap:
    """Read a TOML channel map.

    Parameters
    ----------
    path : path-like
        The ``.toml`` file.
    """
    origin = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ParameterError(f"{origin}: cannot read channel map ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{origin}: not valid TOML ({exc})") from None
    return channel_map_from_dict(data, origin)


def channel_map_from_dict(data: dict[str, Any], origin: str = "channel map") -> ChannelMap:
    """A channel map from its parsed TOML tables.

    Parameters
    ----------
    data : dict
        Tables ``channels`` (required), ``options`` and ``engine``.
    origin : str
        Name for messages.
    """
    unknown = set(data) - {"channels", "options", "engine"}
    if unknown:
        raise ParameterError(f"{origin}: unknown table(s) {sorted(unknown)}")
    channels = data.get("channels")
    if not isinstance(channels, dict) or not channels:
        raise ParameterError(f"{origin}: a [channels] table with at least one entry is needed")
    options = data.get("options", {})
    known = ("raster", "stoichiometric_afr", "time", "trip_pause", "trip_length",
             "cut_off_lambda_target")
    bad = set(options) - set(known)
    if bad:
        raise ParameterError(f"{origin}: unknown option(s) {sorted(bad)}; expected "
                             f"{', '.join(known)}")
    for key in ("raster", "stoichiometric_afr", "trip_pause", "trip_length",
                "cut_off_lambda_target"):
        value = options.get(key)
        if value is not None and not (isinstance(value, int | float)
                                      and not isinstance(value, bool) and value > 0):
            raise ParameterError(f"{origin}: [options] {key} {value!r} must be a positive "
                                 "number")
    raster = options.get("raster")
    channels = dict(channels)
    time_name, time_unit = options.get("time"), None
    if "time" in channels:  # DESIGN.md §3 lists time among the canonical channels
        spec = channels.pop("time")
        if isinstance(spec, dict):
            extra = set(spec) - {"name", "unit"}
            if extra or not isinstance(spec.get("name"), str):
                raise ParameterError(f"{origin}: [channels] time: expected a source name or "
                                     "a table with 'name' (and 'unit')")
            spec, time_unit = spec["name"], spec.get("unit")
        if not isinstance(spec, str):
            raise ParameterError(f"{origin}: [channels] time: expected a source name")
        if time_name is not None and time_name != spec:
            raise ParameterError(f"{origin}: the time channel is named twice, {time_name!r} "
                                 f"under [options] and {spec!r} under [channels]")
        time_name = spec
    if not channels:
        raise ParameterError(f"{origin}: [channels] needs at least one channel besides time")
    engine = data.get("engine", {})
    bad = set(engine) - {"displacement", "cylinders", "volumetric_efficiency"}
    if bad:
        raise ParameterError(f"{origin}: unknown [engine] key(s) {sorted(bad)}")
    return ChannelMap(
        sources=tuple(_source(origin, t, s) for t, s in channels.items()),
        raster=float(raster) if raster is not None else None,
        stoichiometric_afr=float(options.get("stoichiometric_afr", STOICHIOMETRIC_AFR)),
        time=time_name,
        engine=EngineGeometry(**engine),
        origin=origin,
        trip_pause=float(options.get("trip_pause", TRIP_PAUSE)),
        trip_length=(float(options["trip_length"]) if options.get("trip_length") is not None
                     else None),
        cut_off_lambda_target=float(options.get("cut_off_lambda_target",
                                                CUT_OFF_LAMBDA_TARGET)),
        time_unit=time_unit,
    )


def as_channel_map(channel_map: Any) -> ChannelMap | None:
    """A parsed map from a map, a TOML file's path, or None.

    Parameters
    ----------
    channel_map : ChannelMap, path-like or None
        What a caller was given.
    """
    if channel_map is None or isinstance(channel_map, ChannelMap):
        return channel_map
    return load_channel_map(channel_map)


def stored_channel_map(entry: Any, where: str = "model file") -> ChannelMap | None:
    """The channel map a model file stored (``model.json``'s ``channel_map``), or None where
    it stored none (or only a file name, as files of o2diag 0.1 did).

    Parameters
    ----------
    entry : dict, str or None
        ``{"name": ..., "tables": {...}}`` as :func:`store_channel_map` made it.
    where : str
        The model file, for messages.
    """
    if not isinstance(entry, dict) or not isinstance(entry.get("tables"), dict):
        return None
    name = str(entry.get("name") or "channel map")
    return channel_map_from_dict(entry["tables"], f"{name} (stored in {where})")


def store_channel_map(channel_map: ChannelMap | None) -> dict[str, Any] | None:
    """What a model file stores of a channel map: its name and its whole content, so that
    later commands need no ``--channels``.

    Parameters
    ----------
    channel_map : ChannelMap or None
        The map the model was trained with.
    """
    if channel_map is None:
        return None
    name = channel_map.name.split(" (stored in ")[0]
    return {"name": name, "tables": channel_map.to_dict()}
