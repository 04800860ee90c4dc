"""TOML channel maps: which source channel feeds each canonical channel (DESIGN.md §3).

.. code-block:: toml

    [options]
    raster = 0.1                 # model raster T_s [s]
    stoichiometric_afr = 14.7
    time = "Time"                # source time channel (default: found by name)

    [engine]                     # for derived channels (thesis eq. 4.1–4.3)
    displacement = 1.839e-3      # [m³]
    cylinders = 4
    volumetric_efficiency = 0.85

    [channels]
    engine_speed = "RPM"
    manifold_pressure = { name = "MAP", unit = "kPa" }
    lambda_controller = { name = "Gego", convention = "percent_neutral_100" }
    injector_pulse_width = { name = "PW", unit = "ms" }   # a channel of one's own naming
    fuel_cut = { name = "DFCO", kind = "flag" }

A ``unit`` given in the map is the source's unit when the file has none, and must agree with
the file's when it has one. Channels outside the canonical list keep their (converted) unit.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from o2diag.conventions import CANONICAL_CHANNELS, STOICHIOMETRIC_AFR, is_flag
from o2diag.exceptions import ParameterError
from o2diag.io.units import CONTROLLER_CONVENTIONS

__all__ = ["ChannelMap", "ChannelSource", "EngineGeometry", "load_channel_map"]

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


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
    """

    target: str
    name: str
    unit: str | None = None
    target_unit: str | None = None
    convention: str | None = None
    kind: str = "continuous"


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
    """

    sources: tuple[ChannelSource, ...]
    raster: float | None = None
    stoichiometric_afr: float = STOICHIOMETRIC_AFR
    time: str | None = None
    engine: EngineGeometry = field(default_factory=EngineGeometry)
    origin: str = "channel map"


def _source(origin: str, target: str, spec: Any) -> ChannelSource:
    where = f"{origin}: [channels] {target}"
    if not _NAME.fullmatch(target):
        raise ParameterError(f"{where}: a channel name must be an identifier")
    canonical = {c.name: c for c in CANONICAL_CHANNELS}
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise ParameterError(f"{where}: expected a source name or a table with 'name'")
    unknown = set(spec) - {"name", "unit", "to_unit", "convention", "kind"}
    if unknown:
        raise ParameterError(f"{where}: unknown key(s) {sorted(unknown)}")
    convention = spec.get("convention")
    if convention is not None and convention not in CONTROLLER_CONVENTIONS:
        raise ParameterError(f"{where}: convention {convention!r} must be one of "
                             f"{', '.join(CONTROLLER_CONVENTIONS)}")
    kind = spec.get("kind", "flag" if is_flag(target) else "continuous")
    if kind not in ("continuous", "flag"):
        raise ParameterError(f"{where}: kind {kind!r} must be 'continuous' or 'flag'")
    target_unit = canonical[target].unit if target in canonical else spec.get("to_unit")
    return ChannelSource(target, spec["name"], spec.get("unit"), target_unit, convention, kind)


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
    bad = set(options) - {"raster", "stoichiometric_afr", "time"}
    if bad:
        raise ParameterError(f"{origin}: unknown option(s) {sorted(bad)}")
    raster = options.get("raster")
    if raster is not None and not (isinstance(raster, int | float) and raster > 0):
        raise ParameterError(f"{origin}: raster {raster!r} must be a positive number [s]")
    engine = data.get("engine", {})
    bad = set(engine) - {"displacement", "cylinders", "volumetric_efficiency"}
    if bad:
        raise ParameterError(f"{origin}: unknown [engine] key(s) {sorted(bad)}")
    return ChannelMap(
        sources=tuple(_source(origin, t, s) for t, s in channels.items()),
        raster=float(raster) if raster is not None else None,
        stoichiometric_afr=float(options.get("stoichiometric_afr", STOICHIOMETRIC_AFR)),
        time=options.get("time"),
        engine=EngineGeometry(**engine),
        origin=origin,
    )
