"""From failing windows to a trip's decision and to trouble codes.

- :func:`mature`: per direction, a fault when ``m`` of the last ``n`` evaluated windows
  failed; a pass when ``n`` windows were evaluated without that.
- :func:`trip_false_alarm`: the probability that the rule fires on a trip of ``W`` windows,
  each failing with probability ``p`` (exact, by dynamic programming over the last ``n``
  outcomes): window quantiles are not trip rates (DESIGN.md §2.7).
- :func:`trouble_codes`: a pending code after one failing trip, confirmed after two
  consecutive ones (DESIGN.md §1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DTC", "Maturity", "mature", "trip_false_alarm", "trouble_codes"]

#: SAE J2012 codes, bank 1 sensor 1 (DESIGN.md §1).
DTC = {"symmetric_slow": ("P0133",), "lean_to_rich_slow": ("P014D",),
       "rich_to_lean_slow": ("P014C",), "lean_to_rich_delay": ("P015B",),
       "rich_to_lean_delay": ("P015A",), "symmetric_delay": ("P015A", "P015B")}


@dataclass(frozen=True)
class Maturity:
    """The maturation of one direction.

    Attributes
    ----------
    state : ``"fault"``, ``"pass"`` or ``"pending"`` (too few windows)
    decided_at : index (into the direction's windows) of the window that decided, or None
    evaluated, failed : windows evaluated and failing
    """

    state: str
    decided_at: int | None
    evaluated: int
    failed: int


def mature(failing: Sequence[bool], m: int, n: int) -> Maturity:
    """Apply the m-of-last-n rule to one direction's windows, in time order.

    Parameters
    ----------
    failing : sequence of bool
        Whether each window failed.
    m, n : int
        Failing windows among the last ``n`` that make a fault.

    Examples
    --------
    >>> mature([False, True, True, False, True, True], 4, 6).state
    'fault'
    >>> mature([False] * 6, 4, 6)
    Maturity(state='pass', decided_at=5, evaluated=6, failed=0)
    """
    f = np.asarray(failing, dtype=bool)
    if f.size == 0:
        return Maturity("pending", None, 0, 0)
    counts = np.convolve(f.astype(int), np.ones(n, dtype=int))[: f.size]
    hit = np.flatnonzero(counts >= m)
    if hit.size:
        return Maturity("fault", int(hit[0]), int(f.size), int(f.sum()))
    if f.size >= n:
        return Maturity("pass", n - 1, int(f.size), int(f.sum()))
    return Maturity("pending", None, int(f.size), int(f.sum()))


def trip_false_alarm(p: float, windows: int, m: int, n: int) -> float:
    """Probability that m of the last n of ``windows`` independent windows fail at some point.

    Parameters
    ----------
    p : float
        Probability that one window fails.
    windows : int
        Windows in the trip.
    m, n : int
        The maturation rule.

    Examples
    --------
    >>> round(trip_false_alarm(0.5, 1, 1, 1), 3)
    0.5
    >>> trip_false_alarm(0.0, 100, 4, 6)
    0.0
    """
    if windows <= 0 or p <= 0:
        return 0.0
    if p >= 1:
        return 1.0 if windows >= m else 0.0
    k = n - 1  # the state: the last n-1 outcomes as bits (newest in bit 0)
    size = 1 << k
    states = np.arange(size)
    popcount = np.array([bin(s).count("1") for s in states])
    prob = np.zeros(size)
    prob[0] = 1.0
    fired = 0.0
    mask = size - 1
    for _ in range(windows):
        new = np.zeros(size)
        for outcome, w in ((0, 1.0 - p), (1, p)):
            total = popcount + outcome  # failures among the last n with this outcome
            fire = total >= m
            fired += float(np.sum(prob[fire]) * w)
            nxt = ((states << 1) | outcome) & mask
            np.add.at(new, nxt[~fire], prob[~fire] * w)
        prob = new
    return min(1.0, fired)


def trouble_codes(patterns: Sequence[str | None], verdicts: Sequence[str] | None = None,
                  healing_trips: int = 3) -> list[dict[str, Any]]:
    """Pending and confirmed codes over consecutive trips of one car.

    A code is pending after one failing trip and confirmed when the same code fails two
    consecutive trips; confirmed codes clear after ``healing_trips`` consecutive passing
    trips. Trips whose decision did not mature neither set, break nor heal anything.

    Parameters
    ----------
    patterns : sequence of str or None
        Per trip in driving order, the detected pattern, or None for a trip without a fault.
    verdicts : sequence of str, optional
        Per trip, the verdict (``ok``, ``fault``, ``implausible``, ``not_evaluated``);
        without them every trip without a pattern counts as passing.
    healing_trips : int
        Consecutive passing trips that clear a confirmed code.

    Examples
    --------
    >>> [c["status"] for c in trouble_codes(["symmetric_slow", "symmetric_slow", None])]
    ['pending', 'confirmed', 'confirmed']
    >>> [c["status"] for c in trouble_codes(["symmetric_slow", None, "symmetric_slow"],
    ...                                      ["fault", "not_evaluated", "fault"])]
    ['pending', 'pending', 'confirmed']
    """
    out: list[dict[str, Any]] = []
    passes = 0
    confirmed: set[str] = set()
    pending: set[str] = set()  # the codes of the last matured trip, when it failed
    for i, pattern in enumerate(patterns):
        verdict = verdicts[i] if verdicts is not None else ("fault" if pattern else "ok")
        if pattern:
            codes = set(DTC[pattern])
            confirmed |= codes & pending  # the same code in two consecutive matured trips
            pending, passes = codes, 0
        elif verdict == "ok":
            pending = set()
            passes += 1
            if passes >= healing_trips:
                confirmed = set()
        waiting = pending - confirmed
        status = "confirmed" if confirmed else "pending" if waiting else None
        out.append({"codes": sorted(confirmed | waiting), "confirmed": sorted(confirmed),
                    "pending": sorted(waiting), "status": status})
    return out
