"""A channel map proposed from the log itself (``o2diag map``).

For every channel of :data:`TARGETS` the columns whose name is a known one
(``names.toml``, one table of names per logger family and ECU label set) are tried in the
table's order, and the first whose unit converts and whose values behave like the channel is
chosen:

1. **name**: a column's name or one of its parts (a header's label without its unit, a DS1
   header's ECU variable, an ME7Logger alias) equals a known name, ignoring case, spaces,
   dots and underscores;
2. **unit**: the file's unit (or the table's, where the logger writes none) converts to the
   channel's unit, and is one the channel accepts (a throttle in degrees is not one in %);
3. **range**: while the engine turns, the median lies in the channel's typical range and at
   most 1 % of the samples beyond its limits; a channel that must vary does;
4. **behaviour**, for the cut-off's sources: a flag or a fuel quantity must show the overrun
   where the engine turns and λ reads lean (above :data:`LEAN_EXCURSION`): a flag set, a
   fuel quantity at zero or at its held floor, in at least :data:`CUT_AGREEMENT` of those
   samples. λ only chooses the column here; the monitor never times a cut-off from λ.

Every choice keeps its evidence (the name matched, the unit, the median, the agreement),
rendered as comments in the TOML; every refused column keeps its reason; channels not found
say what the monitor loses without them.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.conventions import STOICHIOMETRIC_AFR, canonical_unit
from o2diag.exceptions import O2DiagError, ParameterError
from o2diag.io.raw import RawChannel, RawLog
from o2diag.io.units import STANDARD_ATMOSPHERE, convert, normalize_unit

__all__ = ["CUT_AGREEMENT", "LEAN_EXCURSION", "TARGETS", "Choice", "MapProposal",
           "known_names", "propose_channel_map"]

#: λ above this while the engine turns is an overrun's lean excursion (no combustion runs
#: that lean) [-].
LEAN_EXCURSION = 1.5
#: A cut-off source must show the cut in at least this share of the lean excursions [-].
CUT_AGREEMENT = 0.5
#: Engine speed above which the engine turns (the ranges are judged there) [rpm].
TURNING = 400.0
#: At most this share of the samples while the engine turns may lie beyond a channel's
#: limits [-].
OUTSIDE_SHARE = 0.01
#: A gauge pressure must read below the ambient in at least this share of the samples while
#: the engine turns (idle and overrun are throttled), else it is clipped at 0 [-].
VACUUM_SHARE = 0.05
#: Channels the proposal looks for, in the order they are chosen (engine speed and λ first:
#: the others' checks use them).
TARGETS = ("engine_speed", "lambda_sensor", "lambda_setpoint", "lambda_controller",
           "fuel_cut", "injector_pulse_width", "fuel_flow", "fuel_mass", "air_mass", "maf",
           "manifold_pressure", "rail_pressure", "throttle", "coolant_temperature",
           "manifold_temperature", "ambient_temperature", "ambient_pressure",
           "vehicle_speed", "closed_loop_active", "torque")
#: Targets that are not canonical channels but that o2diag reads (the cut-off's fallbacks).
_OWN = {"injector_pulse_width": None, "fuel_flow": None}
_CUT_SOURCES = ("fuel_cut", "injector_pulse_width", "fuel_flow", "fuel_mass")


def _fold(name: str) -> str:
    """A name as compared: lower case, without spaces, dots, underscores and hyphens."""
    return re.sub(r"[\s._\-]+", "", name.casefold())


@lru_cache(maxsize=1)
def known_names() -> dict[str, dict[str, Any]]:
    """The table of known names (``o2diag/io/names.toml``), one entry per target channel,
    each name as a dict with ``name`` and optional ``unit``, ``convention``, ``family``."""
    text = resources.files("o2diag.io").joinpath("names.toml").read_text(encoding="utf-8")
    table = tomllib.loads(text)
    for entry in table.values():
        entry["names"] = [n if isinstance(n, dict) else {"name": n} for n in entry["names"]]
    return table


@dataclass(frozen=True)
class Choice:
    """The column chosen for one channel.

    Attributes
    ----------
    target : the channel (canonical, or one the cut-off's fallbacks read)
    column : the column's key in the raw log
    name : the name to write in the map (finds the column uniquely)
    unit : the source unit to write, where the file gives none (else None)
    convention : the λ controller's convention, optional
    on : status values meaning "on" for a count flag, optional
    evidence : why: the name matched, the unit, the median, the agreement
    """

    target: str
    column: str
    name: str
    unit: str | None = None
    convention: str | None = None
    on: tuple[float, ...] | None = None
    evidence: str = ""
    gauge: bool = False

    def entry(self) -> dict[str, Any]:
        """The map's entry for this channel (a name, or a table)."""
        spec: dict[str, Any] = {"name": self.name}
        if self.unit:
            spec["unit"] = self.unit
        if self.convention:
            spec["convention"] = self.convention
        if self.gauge:
            spec["gauge"] = True
        if self.on is not None:
            spec["on"] = [int(v) if float(v).is_integer() else v for v in self.on]
        elif self.target == "fuel_cut":
            spec["kind"] = "flag"
        return spec["name"] if len(spec) == 1 else spec


@dataclass
class MapProposal:
    """A channel map proposed for one or more logs.

    Attributes
    ----------
    files : the logs it was made from
    choices : target → :class:`Choice`
    refused : target → list of (column, reason) tried and refused
    missing : target → what the monitor loses without it
    notes : what else the proposal noticed (logger, rate, engine data to fill in)
    raster : the model raster [s]
    engine_hint : the map should say the engine's displacement (MAP but no air mass)
    alternatives : target → other columns that fit as well (the ambiguous channels)
    """

    files: list[str]
    choices: dict[str, Choice] = field(default_factory=dict)
    refused: dict[str, list[tuple[str, str]]] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    raster: float = 0.1
    engine_hint: bool = False
    alternatives: dict[str, list[str]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The map's TOML tables (as :func:`~o2diag.io.channelmap.channel_map_from_dict`
        reads them)."""
        channels = {t: c.entry() for t, c in self.choices.items()}
        return {"options": {"raster": self.raster, "stoichiometric_afr": STOICHIOMETRIC_AFR},
                "channels": channels}

    def summary(self) -> dict[str, Any]:
        """The proposal as JSON: choices with evidence, refusals, missing channels, notes."""
        return {"files": self.files,
                "channels": {t: {"column": c.column, "entry": c.entry(),
                                 "evidence": c.evidence} for t, c in self.choices.items()},
                "refused": {t: [{"column": c, "reason": r} for c, r in v]
                            for t, v in self.refused.items() if v},
                "missing": self.missing, "alternatives": self.alternatives,
                "notes": self.notes, "raster": self.raster}

    def to_toml(self) -> str:
        """The map as TOML, each choice's evidence as a comment."""
        from o2diag import __version__

        out = [f"# Channel map proposed by o2diag {__version__} (`o2diag map`) from",
               *(f"#   {f}" for f in self.files),
               "# Each line says why its column was chosen; check them, then use the map as",
               "# it is: o2diag train LOG --channels THIS.toml ...", ""]
        out += [f"# {n}" for n in self.notes]
        if self.notes:
            out.append("")
        out += ["[options]", f"raster = {self.raster:g}                  # model raster T_s [s]",
                f"stoichiometric_afr = {STOICHIOMETRIC_AFR:g}     # for AFR → λ", ""]
        if self.engine_hint:
            out += ["# [engine]                   # fill in to derive the speed-density air "
                    "charge (thesis", "# displacement = 1.8e-3      # eq. 4.1–4.3) from MAP and "
                    "engine speed: [m³]", "# cylinders = 4", "# volumetric_efficiency = 0.85",
                    ""]
        out.append("[channels]")
        for target, choice in self.choices.items():
            line = f"{target} = {_toml_value(choice.entry())}"
            out.append(f"{line:<58} # {choice.evidence}" if choice.evidence else line)
        refused = {t: v for t, v in self.refused.items() if v and t not in self.choices}
        if self.missing or refused:
            out += ["", "# Not found in the log (what the monitor loses without each):"]
            for target, loses in self.missing.items():
                out.append(f"#   {target}: {loses}")
        if self.alternatives:
            out += ["", "# Also fit (ambiguous: the line above chose the first; name another "
                    "to use it):"]
            for target, columns in self.alternatives.items():
                out.append(f"#   {target}: {', '.join(repr(c) for c in columns)}")
        tried = {t: v for t, v in self.refused.items() if v}
        if tried:
            out += ["", "# Columns tried and refused:"]
            for target, items in tried.items():
                for column, reason in items:
                    out.append(f"#   {target} <- {column!r}: {reason}")
        return "\n".join(out) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"


def _parts(key: str, channel: RawChannel) -> list[str]:
    return [key, *channel.aliases]


def _candidates(raw: RawLog, target: str) -> list[tuple[int, str, dict[str, Any], str]]:
    """(rank, column key, name entry, the name it matched as) for every column whose name
    is a known one for ``target``, best rank first."""
    entries = known_names()[target]["names"]
    folded: dict[str, tuple[int, dict[str, Any]]] = {}
    for rank, entry in enumerate(entries):
        folded.setdefault(_fold(entry["name"]), (rank, entry))
    hits = []
    for key, channel in raw.channels.items():
        best = None
        for part in _parts(key, channel):
            found = folded.get(_fold(part))
            if found is not None and (best is None or found[0] < best[0]):
                best = (found[0], key, found[1], part)
        if best is not None:
            hits.append(best)
    return sorted(hits, key=lambda h: (h[0], h[1]))


def _unique_name(raw: RawLog, key: str, matched: str) -> str:
    """The name to write: the part that matched where it finds this column alone, else the
    full key."""
    from o2diag.io.raw import match_channel

    try:
        if match_channel(matched, {k: c.aliases for k, c in raw.channels.items()}, "") == key:
            return matched
    except O2DiagError:
        pass
    return key


def _on_grid(channel: RawChannel, time: NDArray[np.float64]) -> NDArray[np.float64]:
    """A channel's values at ``time`` (the last value before each instant: no interpolation
    across a flag's edge)."""
    t, v = channel.time, channel.values
    if t.size == 0:
        return np.full(time.size, np.nan)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    i = np.clip(np.searchsorted(t, time, side="right") - 1, 0, t.size - 1)
    return np.where((time >= t[0]) & (time <= t[-1]), v[i], np.nan)


@dataclass
class _Context:
    raw: RawLog
    time: NDArray[np.float64] | None = None
    turning: NDArray[np.bool_] | None = None
    lean: NDArray[np.bool_] | None = None


def _check(ctx: _Context, target: str, key: str, entry: dict[str, Any],
           spec: dict[str, Any]) -> tuple[str | None, dict[str, Any]]:
    """Why ``key`` is not ``target`` (None: it is), and what was measured."""
    channel = ctx.raw.channels[key]
    file_unit = channel.unit.strip()
    want = canonical_unit(target) or ("ms" if target == "injector_pulse_width" else None)
    # neither the file nor the table says: the channel's own unit is assumed (the range
    # check below refuses a column whose values do not fit it)
    unit = file_unit or entry.get("unit") or (want if want and normalize_unit(want) else "")
    if not unit and target in ("lambda_sensor", "lambda_setpoint"):
        finite = channel.values[np.isfinite(channel.values)]
        if finite.size and 5.0 < float(np.median(finite)) < 30.0:
            unit = "AFR"  # a unitless λ channel about 14.7: an air/fuel ratio
    found: dict[str, Any] = {"unit": unit, "file_unit": file_unit}
    values = channel.values.astype(np.float64)
    if target == "fuel_cut":
        return _check_flag(ctx, channel, found)
    allowed = spec.get("units")
    if allowed is not None and normalize_unit(unit) not in allowed:
        return f"unit {unit or 'none'!r}, expected {' or '.join(a or 'none' for a in allowed)}", \
            found
    convention = entry.get("convention")
    # the samples judged: while the engine turns (engine speed itself: above TURNING)
    sel = values
    if ctx.time is not None and ctx.turning is not None and target != "engine_speed":
        sel = _on_grid(channel, ctx.time)[ctx.turning]
    offset = 0.0
    if entry.get("gauge"):
        seen = sel[np.isfinite(sel)]
        if seen.size == 0 or float(np.mean(seen < 0)) < VACUUM_SHARE:
            return ("a gauge that never reads vacuum (clipped at 0 against the ambient): not "
                    "the manifold pressure"), found
        offset = float(convert(np.array([STANDARD_ATMOSPHERE]), "hPa", unit or "hPa")[0])
    if want is not None and target not in _OWN:
        try:
            sel = convert(sel + offset, unit, want, convention=convention)
        except O2DiagError:
            return f"unit {unit or 'none'!r} does not convert to {want!r}", found
    elif target == "injector_pulse_width":
        try:
            convert(np.zeros(1), unit or "ms", "ms")
        except O2DiagError:
            return f"unit {unit or 'none'!r} is not a time", found
    if target == "engine_speed":
        sel = sel[sel > TURNING]
    sel = sel[np.isfinite(sel)]
    if sel.size < 10:
        return "fewer than 10 samples while the engine turns", found
    median = float(np.median(sel))
    found["median"] = median
    typical, limits = spec.get("typical"), spec.get("limits")
    if spec.get("varies") and float(np.ptp(sel)) == 0.0:
        return f"constant ({median:.4g}) while the engine turns: not logged", found
    if typical is not None and not typical[0] <= median <= typical[1]:
        return (f"median {median:.4g} {want or unit} outside the typical {typical[0]:g} … "
                f"{typical[1]:g}"), found
    if limits is not None:
        outside = float(np.mean((sel < limits[0]) | (sel > limits[1])))
        if outside > OUTSIDE_SHARE:
            return (f"{100 * outside:.1f} % of the samples beyond {limits[0]:g} … "
                    f"{limits[1]:g} {want or unit} (max {float(sel.max()):.4g}): artefacts"), \
                found
    if target in ("injector_pulse_width", "fuel_flow", "fuel_mass"):
        reason = _check_quantity(ctx, channel, found)
        if reason is not None:
            return reason, found
    return None, found


def _lean(ctx: _Context) -> NDArray[np.bool_] | None:
    if ctx.lean is None or ctx.turning is None or not (ctx.lean & ctx.turning).any():
        return None
    return ctx.lean & ctx.turning


def _check_flag(ctx: _Context, channel: RawChannel,
                found: dict[str, Any]) -> tuple[str | None, dict[str, Any]]:
    v = channel.values[np.isfinite(channel.values)]
    if v.size == 0:
        return "no samples", found
    if np.any(v < 0) or not np.all(v == np.round(v)):
        return "not a flag or a count (fractional or negative values)", found
    top = float(v.max())
    if top == 0:
        return "never set in this log", found
    found["on"] = (top,) if top > 1 else None
    lean = _lean(ctx)
    if lean is not None and ctx.time is not None:
        at = _on_grid(channel, ctx.time)
        share = float(np.mean(at[lean] >= top))
        found["agreement"] = share
        if share < CUT_AGREEMENT:
            return (f"set in only {100 * share:.0f} % of the samples where λ reads above "
                    f"{LEAN_EXCURSION:g} with the engine turning"), found
    return None, found


def _check_quantity(ctx: _Context, channel: RawChannel,
                    found: dict[str, Any]) -> str | None:
    lean = _lean(ctx)
    if lean is None or ctx.time is None or ctx.turning is None:
        return None if ctx.lean is None else "no lean excursion to check the cut against"
    at = _on_grid(channel, ctx.time)
    running = at[ctx.turning & np.isfinite(at)]
    if running.size == 0:
        return "no samples while the engine turns"
    floor = float(np.min(running))
    levels = np.unique(running)
    digit = max(1e-9, float(np.median(np.diff(levels))) / 2 if levels.size > 1 else 1e-9)
    median = float(np.median(running))
    zero = floor <= 0.05 * max(median, 1e-12)
    if not zero and floor >= 0.5 * median:
        return (f"never falls below half its median ({floor:.4g} against {median:.4g}): "
                "no cut-off can be read from it")
    share = float(np.mean(at[lean] <= floor + digit))
    found["agreement"] = share
    found["floor"] = floor
    if share < CUT_AGREEMENT:
        return (f"at its {'zero' if zero else 'floor'} ({floor:.4g}) in only "
                f"{100 * share:.0f} % of the samples where λ reads above {LEAN_EXCURSION:g} "
                "with the engine turning: it is not cut in overrun")
    return None


def _evidence(target: str, key: str, matched: str, entry: dict[str, Any],
              found: dict[str, Any]) -> str:
    words = [f"{key!r}" if matched == key else f"{key!r} (as {matched!r})"]
    unit, file_unit = found.get("unit"), found.get("file_unit")
    if entry.get("family") and not (entry.get("unit") and file_unit):
        words.append(entry["family"])
    want = canonical_unit(target)
    if unit and not file_unit:
        words.append(f"no unit in the file: {unit} assumed")
    elif unit and want and normalize_unit(unit) != normalize_unit(want):
        shown = want if normalize_unit(want) else "λ" if target.startswith("lambda_s") \
            else "factor"
        words.append(f"{unit} → {shown}")
    if entry.get("convention"):
        words.append(entry["convention"])
    if entry.get("gauge"):
        words.append("gauge: made absolute with the ambient")
    if "median" in found:
        words.append(f"median {found['median']:.4g} while the engine turns")
    if "agreement" in found:
        what = "set" if target == "fuel_cut" else (
            "at zero" if found.get("floor", 1.0) <= 0 else "at its floor")
        words.append(f"{what} in {100 * found['agreement']:.0f} % of the lean excursions "
                     "→ cut-off")
    if found.get("on"):
        words.append(f"a count: on = its largest value ({found['on'][0]:g}, every cylinder "
                     "cut)")
    return "; ".join(words)


def propose_channel_map(raws: list[RawLog]) -> MapProposal:
    """Propose a channel map for the logs ``raws`` (the first decides; the others must hold
    the chosen columns).

    Parameters
    ----------
    raws : list of RawLog
        What the readers returned (:func:`o2diag.io.read_raw`).

    Returns
    -------
    MapProposal
    """
    if not raws:
        raise ParameterError("no log to propose a channel map for")
    raw = raws[0]
    proposal = MapProposal([r.path for r in raws])
    if raw.logger:
        proposal.notes.append(f"logger: {raw.logger}")
    ctx = _Context(raw)
    table = known_names()
    for target in TARGETS:
        spec = table[target]
        refused: list[tuple[str, str]] = []
        chosen = None
        others: list[str] = []
        for _, key, entry, matched in _candidates(raw, target):
            if any(c.column == key for c in proposal.choices.values()):
                continue
            reason, found = _check(ctx, target, key, entry, spec)
            if reason is not None:
                refused.append((key, reason))
                continue
            if chosen is not None:  # fits too: said, so that the user can choose it
                others.append(key)
                continue
            unit = found["unit"] if found["unit"] and not found["file_unit"] else None
            chosen = Choice(target, key, _unique_name(raw, key, matched), unit,
                            entry.get("convention"), found.get("on"),
                            _evidence(target, key, matched, entry, found),
                            bool(entry.get("gauge")))
        if chosen is not None and others:
            proposal.alternatives[target] = others
        proposal.refused[target] = refused
        if chosen is None:
            if spec.get("loses") and target not in _OWN:
                proposal.missing[target] = spec["loses"]
            continue
        proposal.choices[target] = chosen
        if target == "engine_speed":
            ch = raw.channels[chosen.column]
            ctx.time = np.sort(ch.time[np.isfinite(ch.time)])
            speed = _on_grid(ch, ctx.time)
            if chosen.unit or ch.unit:
                speed = convert(speed, ch.unit or chosen.unit, "rpm")
            ctx.turning = np.nan_to_num(speed) > TURNING
        elif target == "lambda_sensor" and ctx.time is not None:
            ch = raw.channels[chosen.column]
            lam = convert(_on_grid(ch, ctx.time), ch.unit or chosen.unit or "", "-")
            ctx.lean = np.nan_to_num(lam) > LEAN_EXCURSION
    _finish(proposal, raws)
    return proposal


def _finish(proposal: MapProposal, raws: list[RawLog]) -> None:
    """Cut-off sources the monitor does not need, engine data, rate and the other logs."""
    ch = proposal.choices
    if "fuel_cut" in ch:  # a flag decides; the quantities stay for the record only
        for other in ("injector_pulse_width", "fuel_flow"):
            if other in ch:
                proposal.notes.append(f"{other} {ch[other].column!r} also shows the cut-offs; "
                                      "the flag decides")
    if not any(t in ch for t in _CUT_SOURCES) and "lambda_setpoint" not in ch:
        proposal.notes.append("no cut-off flag, fuel quantity or λ target found: the monitor "
                              "has no cut-off answers on this log (map one by hand if the "
                              "logger has it)")
    if "air_mass" not in ch and "maf" not in ch and "manifold_pressure" in ch:
        proposal.engine_hint = True
        proposal.notes.append("no air mass or MAF: fill in [engine] (below) to derive the "
                              "speed-density air charge from MAP and engine speed")
    raw = raws[0]
    if "engine_speed" in ch:
        t = raw.channels[ch["engine_speed"].column].time
        step = float(np.median(np.diff(t))) if t.size > 1 else math.nan
        if math.isfinite(step) and step > 0:
            proposal.notes.append(f"engine speed logged every {1000 * step:.0f} ms "
                                  f"({1 / step:.1f} Hz)")
    for log in raws[1:]:
        for target, choice in ch.items():
            try:
                log.find(choice.name, target)
            except O2DiagError as exc:
                proposal.notes.append(f"{log.path}: {target} {choice.name!r} not found "
                                      f"({exc}); that log needs its own map")
