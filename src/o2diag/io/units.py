"""Units as measurement tools write them, converted with pint (DESIGN.md §3).

Spellings are normalised first (``-``, ``1`` or empty for dimensionless; ``degC``, ``°C``,
``grad C``; ``F``, ``° F``, ``degF`` for Fahrenheit, never farad; ``1/min``, ``U/min``;
``mg/Hub``, ``mg/stroke``; ``kpa`` as MegaLogViewer writes it; ``DK`` and ``%DK`` for throttle),
then pint converts. Two conversions are not units but conventions, named in the channel map:
air/fuel ratio → λ with a stoichiometric ratio, and the λ controller's output as a factor
(``factor``, ``percent_neutral_100`` as Speeduino's ``Gego``, ``fuel_trim_percent`` as OBD's
short-term fuel trim: factor = 1 + trim/100).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.conventions import STOICHIOMETRIC_AFR
from o2diag.exceptions import UnitError

__all__ = ["CONTROLLER_CONVENTIONS", "GAUGE_UNITS", "STANDARD_ATMOSPHERE", "convert",
           "gauge_unit", "is_unit", "normalize_unit"]

#: λ controller conventions: how a logged value becomes a factor (1 = no correction).
CONTROLLER_CONVENTIONS = ("factor", "percent_neutral_100", "fuel_trim_percent")

# lower-case spelling → pint expression ("" = dimensionless, "afr" = air/fuel ratio)
_SPELLINGS = {
    "": "", "-": "", "1": "", "()": "", "factor": "", "lambda": "", "λ": "", "ratio": "",
    "degc": "degC", "°c": "degC", "grad c": "degC", "deg c": "degC", "c": "degC",
    "celsius": "degC", "k": "kelvin", "degf": "degF", "°f": "degF",
    "rpm": "rpm", "1/min": "rpm", "u/min": "rpm", "min-1": "rpm", "min^-1": "rpm",
    "r/min": "rpm", "rev/min": "rpm",
    "kg/h": "kg/hour", "g/s": "g/s", "mg/s": "mg/s", "kg/s": "kg/s", "lb/min": "lb/minute",
    "mg/hub": "mg", "mg/stroke": "mg", "mg/str": "mg", "mg/cyc": "mg", "mg/cycle": "mg",
    "mg": "mg", "g/hub": "g", "g/stroke": "g",
    "pa": "Pa", "hpa": "hPa", "kpa": "kPa", "mpa": "MPa", "mbar": "mbar", "bar": "bar",
    "psi": "psi", "inhg": "inHg",
    "%": "percent", "percent": "percent",
    "s": "s", "sec": "s", "ms": "ms", "us": "us", "µs": "us", "min": "minute", "h": "hour",
    "km/h": "km/hour", "kph": "km/hour", "kmh": "km/hour", "mph": "mile/hour", "m/s": "m/s",
    "nm": "N*m", "n*m": "N*m", "n·m": "N*m", "n m": "N*m", "lbft": "lbf*ft", "lb*ft": "lbf*ft",
    "ft*lbf": "lbf*ft", "v": "V", "mv": "mV", "deg": "degree", "°": "degree",
    "afr": "afr", "o2": "afr", ":1": "afr", "a/f": "afr",
    # as loggers write them in headers: MHD "(*C)", "(*)" for degrees, DS1 "(Grad KW)",
    # "(% PED)", "(%DK)", "(raw)", ME7Logger "sec.ms" and "°KW"
    "*c": "degC", "*f": "degF", "*": "degree", "grad": "degree", "grad kw": "degree",
    "°kw": "degree", "deg kw": "degree", "°crk": "degree",
    # temperatures as tuners' loggers write them (COBB "(F)", "(° F)"; "ºF" with the ordinal
    # sign): on an engine log an "F" is a Fahrenheit temperature, never a farad
    "f": "degF", "° f": "degF", "º f": "degF", "ºf": "degF", "deg f": "degF", "deg. f": "degF",
    "degrees f": "degF", "fahrenheit": "degF", "° c": "degC", "º c": "degC", "ºc": "degC",
    "degrees c": "degC", "deg. c": "degC",
    # throttle angle in % of its travel (ME7Logger "DK", Drosselklappe)
    "dk": "percent",
    "% ped": "percent", "%ped": "percent", "%dk": "percent", "% dk": "percent",
    "raw": "", "dez": "", "bit": "", "sec.ms": "s", "secs": "s", "upm": "rpm",
    "/min": "rpm", "l/h": "l/hour", "g/min": "g/minute", "kg/min": "kg/minute",
    # counts that loggers write in a header's parentheses (COBB "Fuel Cut (cylinders)")
    "cylinders": "", "cyl": "", "count": "", "#": "", "bits": "", "on/off": "",
    # HP Tuners, RomRaider, EvoScan and OBD scan tools
    "msec": "ms", "millisec": "ms", "seconds": "s", "eq": "", "eq ratio": "",
    "lb/hr": "lb/hour", "lbs/hr": "lb/hour", "lb/h": "lb/hour", "g/sec": "g/s", "kpa abs": "kPa",
    "psia": "psi", "°k": "kelvin",
}
#: Gauge pressures (against the ambient) as loggers write them: made absolute on loading,
#: with the logged ambient pressure or the standard atmosphere (:func:`gauge_unit`).
GAUGE_UNITS = {"psig": "psi", "psi g": "psi", "psi (g)": "psi", "kpag": "kPa", "kpa g": "kPa",
               "barg": "bar", "bar g": "bar", "kpa (g)": "kPa"}
#: The standard atmosphere [hPa], for a gauge pressure where no ambient pressure is logged.
STANDARD_ATMOSPHERE = 1013.25


def gauge_unit(unit: str | None) -> str | None:
    """The absolute unit of a gauge pressure unit (``psig`` → ``psi``), None for any other.

    Parameters
    ----------
    unit : str or None
        The unit as written.
    """
    return GAUGE_UNITS.get((unit or "").strip().lower())


@lru_cache(maxsize=1)
def _registry() -> Any:
    import pint

    return pint.UnitRegistry()


def normalize_unit(unit: str | None) -> str:
    """The pint expression for a unit as written in a file (``""`` for dimensionless).

    Parameters
    ----------
    unit : str or None
        The unit as the file or the channel map spells it.

    Examples
    --------
    >>> normalize_unit("U/min"), normalize_unit("grad C"), normalize_unit("mg/Hub")
    ('rpm', 'degC', 'mg')
    """
    text = (unit or "").strip()
    return _SPELLINGS.get(text.lower(), text)


def is_unit(text: str) -> bool:
    """True when ``text`` reads as a unit (a known spelling, or one pint parses): how a
    header such as ``MAF (g/s)`` is told from ``Lambda (bank 2)``.

    Parameters
    ----------
    text : str
        The text in a header's last parentheses.
    """
    unit = text.strip()
    if unit.lower() in _SPELLINGS or unit.lower() in GAUGE_UNITS:
        return True
    if not unit or len(unit) > 16 or " " in unit.strip():
        return False
    try:
        _registry().Unit(unit)
    except Exception:  # pint raises several kinds for text that is not a unit
        return False
    return True


def convert(
    values: NDArray[np.float64],
    from_unit: str | None,
    to_unit: str,
    *,
    where: str = "",
    stoichiometric_afr: float = STOICHIOMETRIC_AFR,
    convention: str | None = None,
) -> NDArray[np.float64]:
    """Convert ``values`` from ``from_unit`` to ``to_unit``.

    Parameters
    ----------
    values : array
        The samples.
    from_unit : str or None
        Unit in the file (any spelling of :func:`normalize_unit`).
    to_unit : str
        Unit wanted (a canonical unit of :mod:`o2diag.conventions`).
    where : str
        ``"file: channel"`` for error messages.
    stoichiometric_afr : float
        Stoichiometric air/fuel ratio for AFR → λ. [-]
    convention : str, optional
        For the λ controller, one of :data:`CONTROLLER_CONVENTIONS`.
    """
    x = np.asarray(values, dtype=np.float64)
    src, dst = normalize_unit(from_unit), normalize_unit(to_unit)
    if convention is not None:
        return _controller(x, src, convention, where)
    if src == "afr" and dst == "":
        if not stoichiometric_afr > 0:
            raise UnitError(f"{where}: stoichiometric ratio {stoichiometric_afr} must be > 0")
        return x / stoichiometric_afr
    if src == dst:
        return x.copy()
    if "afr" in (src, dst):
        raise UnitError(f"{where}: cannot convert {from_unit!r} to {to_unit!r} "
                        "(an air/fuel ratio converts to λ only)")
    ureg = _registry()
    try:
        quantity = ureg.Quantity(x, src or "dimensionless")
        out = quantity.to(dst or "dimensionless").magnitude
    except Exception as exc:  # pint raises UndefinedUnitError, DimensionalityError, ...
        name = type(exc).__name__
        if "Undefined" in name:
            raise UnitError(f"{where}: unknown unit {from_unit!r}") from None
        raise UnitError(f"{where}: cannot convert {from_unit!r} to {to_unit!r}") from None
    return np.asarray(out, dtype=np.float64)


def _controller(x: NDArray[np.float64], src: str, convention: str,
                where: str) -> NDArray[np.float64]:
    if convention not in CONTROLLER_CONVENTIONS:
        raise UnitError(f"{where}: unknown controller convention {convention!r}; expected one "
                        f"of {', '.join(CONTROLLER_CONVENTIONS)}")
    if convention == "factor":
        if src not in ("", "percent"):
            raise UnitError(f"{where}: a controller factor must be dimensionless, got {src!r}")
        return x / 100.0 if src == "percent" else x.copy()
    if src not in ("", "percent"):
        raise UnitError(f"{where}: convention {convention} needs a value in %, got {src!r}")
    return x / 100.0 if convention == "percent_neutral_100" else 1.0 + x / 100.0
