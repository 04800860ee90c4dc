"""Tapped delays chosen from the data (``input_delays="auto"``, ``output_delays="auto"``).

DESIGN.md §2.1: the tapped delays must span the largest transport delay plus about 3 τ. The
span is read off a regularized FIR impulse response of the standardized data
(:class:`o2diag.ident.ImpulseResponse`, TC prior): per input, the lag by which the response
has delivered :data:`ENERGY` of its energy (the delay plus the decay of its tail). Input lags
are dense up to 3, then every second one up to the span (few weights, the whole span seen);
output lags cover the slowest input's decay (its span less its delay), 2 … :data:`MAX_OUTPUT`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ENERGY", "MAX_OUTPUT", "data_lags", "parse_lags", "sparse_lags"]

#: Share of the impulse response's energy the input span must hold [-].
ENERGY = 0.95
#: Most output lags chosen [samples].
MAX_OUTPUT = 8


def parse_lags(text: str) -> int | str | list[int]:
    """Delays as a command line writes them: ``auto``, a count (``5`` = lags 1 … 5; ``0``
    for no feedback) or explicit lags, ranges and single ones joined by commas (``0-19``,
    ``1-3,5,7``; 0 is the present sample, for inputs).

    Parameters
    ----------
    text : str
        The option's value.

    Raises
    ------
    ParameterError
        Text that names no lags.

    Examples
    --------
    >>> parse_lags("5"), parse_lags("auto"), parse_lags("0-3,5,7")
    (5, 'auto', [0, 1, 2, 3, 5, 7])
    """
    from o2diag.exceptions import ParameterError

    text = text.strip()
    if text == "auto":
        return text
    try:
        if "," not in text and "-" not in text:
            return int(text)
        lags: list[int] = []
        for part in text.split(","):
            first, _, last = part.strip().partition("-")
            lags += list(range(int(first), int(last or first) + 1))
    except ValueError:
        raise ParameterError(f"delays {text!r} must read like 5, auto, 0-19 or 1-3,5,7"
                             ) from None
    return lags


def sparse_lags(span: int, dense: int = 3, step: int = 2) -> list[int]:
    """Lags 1 … ``dense``, then every ``step``-th up to ``span`` (which is always included).

    Parameters
    ----------
    span : int
        Largest lag. [samples]
    dense : int
        Lags taken one by one first.
    step : int
        Spacing after them.

    Examples
    --------
    >>> sparse_lags(10)
    [1, 2, 3, 5, 7, 9, 10]
    """
    span = max(1, int(span))
    lags = list(range(1, min(dense, span) + 1)) + list(range(dense + 2, span + 1, step))
    if lags[-1] != span:
        lags.append(span)
    return lags


def data_lags(us: Sequence[NDArray[np.float64]], ys: Sequence[NDArray[np.float64]],
              max_span: int = 40) -> dict[str, Any]:
    """Input and output lags from the data's impulse responses.

    Parameters
    ----------
    us, ys : sequences of arrays
        Input segments (n, n_inputs) and output segments.
    max_span : int
        Longest span considered (the FIR's length). [samples]

    Returns
    -------
    dict
        ``input_lags`` (one list per input), ``output_lags``, and per input its ``delay``
        (first lag above 10 % of the peak) and ``span`` [samples].
    """
    from o2diag.ident import ImpulseResponse

    u_all = np.vstack(us)
    y_all = np.concatenate(ys)
    mu_u, sd_u = np.nanmean(u_all, axis=0), np.nanstd(u_all, axis=0)
    sd_u = np.where(sd_u > 0, sd_u, 1.0)
    mu_y, sd_y = float(np.nanmean(y_all)), float(np.nanstd(y_all)) or 1.0
    zu = [(u - mu_u) / sd_u for u in us]
    zy = [(y - mu_y) / sd_y for y in ys]
    fir = ImpulseResponse(length=max_span, nk=1).fit(zu, zy)  # lag 1 … max_span
    g = np.asarray(fir.impulse_)
    delays, spans = [], []
    for row in g:
        energy = np.cumsum(row ** 2)
        total = float(energy[-1])
        if not total > 0:
            delays.append(1)
            spans.append(3)
            continue
        span = int(np.searchsorted(energy, ENERGY * total)) + 1
        peak = float(np.max(np.abs(row)))
        delay = int(np.flatnonzero(np.abs(row) > 0.1 * peak)[0]) + 1
        delays.append(delay)
        spans.append(max(3, span))
    decay = max(s - d for s, d in zip(spans, delays, strict=True))
    n_out = int(np.clip(decay, 2, MAX_OUTPUT))
    return {"input_lags": [sparse_lags(s) for s in spans],
            "output_lags": list(range(1, n_out + 1)), "delay": delays, "span": spans,
            "max_span": max_span, "energy": ENERGY}
