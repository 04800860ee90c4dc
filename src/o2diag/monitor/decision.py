"""From failing windows to a trip's decision and to trouble codes.

- :func:`mature`: per direction, a fault when ``m`` of the last ``n`` evaluated windows
  failed; a pass when ``n`` windows were evaluated without that.
- :func:`trip_false_alarm`: the probability that the rule fires on a trip of ``W`` windows,
  each failing with probability ``p`` (exact, by dynamic programming over the last ``n``
  outcomes): window quantiles are not trip rates (DESIGN.md §2.7).
- :func:`sequential`: per direction, repeated tests on the running medians of a trip's window
  statistics (:class:`SequentialTest`): a trip with a few clear windows decides, one with many
  ambiguous ones does not (the ``model`` rule).
- :func:`trouble_codes`: a pending code after one failing trip, confirmed after two
  consecutive ones (DESIGN.md §1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from o2diag.monitor.config import BASEL_SCALE, BEYOND_SHARE

__all__ = ["BEYOND_SHARE", "DTC", "Maturity", "SequentialTest", "empirical_margins",
           "look_share", "mature", "sequential", "trip_false_alarm", "trouble_codes"]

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


@dataclass(frozen=True)
class SequentialTest:
    """A repeated test on the running median of one statistic over a trip's windows, against
    a must-pass level μ0 and a must-detect level μ1, with the healthy windows' spread split
    into a within-trip part σ_w (shrinks as windows accumulate) and a trip-to-trip part σ_b
    (does not): after k windows the median's standard deviation is √(π/2 · σ_w²/k + σ_b²).
    The median, not the mean: a stretch where the model itself is poor gives a wild estimate,
    and a few of them must not decide a trip. Over an even number of windows the fail test
    takes the lower of the two middle values and the pass test the upper one, so that no
    single window decides either way (over two windows the plain median is their mean).

    Attributes
    ----------
    mu0, mu1 : must-pass and must-detect levels of the statistic
    sigma_within, sigma_between : σ_w and σ_b
    z_fail : the median fails when (median − μ0)/sd ≥ z_fail (the false-alarm probability,
        shared out over the statistics, directions and looks)
    z_pass : the median passes when (μ1 − median)/sd ≥ z_pass (the miss probability) and it
        lies below the middle of μ0 and μ1
    tail : per look, the margin above μ0 that the healthy windows' own distribution gives at
        the look's false-alarm share (:func:`empirical_margins`); the boundary is the larger
        of it and the normal one, so a heavy tail of healthy answers cannot fail a trip

    The fault boundary never lies below the middle of μ0 and μ1: the apparent statistic of
    an answer is not exactly the sensor's, and a part at the must-pass limit keeps a margin
    however tight the healthy spread. Nor does the pass level lie above it: μ1 is what the
    injected must-detect copies read, and a real slow sensor whose lag has another shape (a
    second-order element behind a cut-off ramped over cylinders) can read less than they do
    while lying clearly beyond the must-pass part. Its running median between the middle and
    μ1 would pass once enough windows shrank sd, although it fails as soon as the healthy
    tails allow; so the middle divides the two decisions and neither crosses it.
    """

    mu0: float
    mu1: float
    sigma_within: float
    sigma_between: float
    z_fail: float
    z_pass: float
    #: per look k = 1, 2, …, how far above μ0 the running median must lie for the healthy
    #: answers' own distribution to reach it no more often than the false-alarm share
    #: (:func:`empirical_margins`; empty: the normal approximation alone)
    tail: tuple[float, ...] = ()
    #: the test's false-alarm probability spent over every look, however many
    #: (:func:`look_share`: equal shares over the calibration trips' looks, a falling share
    #: of a tenth beyond them, so the per-trip rate holds for a trip of any length); 0:
    #: ``z_fail`` at every look (a test stored before looks were spent)
    alpha: float = 0.0
    #: the first look that can decide (the decision's fewest windows)
    first_look: int = 1
    #: the looks the calibration trips held (the longest one's windows)
    looks: int = 0

    @property
    def middle(self) -> float:
        """The middle of μ0 and μ1: the fault boundary never lies below it, the pass level
        never above it."""
        return 0.5 * (self.mu0 + self.mu1)

    def z_at(self, k: int) -> float:
        """The fault boundary's z at look k: spent over the looks (``alpha``), else
        ``z_fail``.

        Parameters
        ----------
        k : int
            Windows so far (≥ 1).
        """
        if self.alpha > 0:
            return float(_norm_isf(look_share(self.alpha, k, self.looks, self.first_look)))
        return self.z_fail

    def boundary(self, k: int) -> float:
        """The running median at or above which the k-th look fails.

        Parameters
        ----------
        k : int
            Windows so far (≥ 1).
        """
        normal = max(self.mu0 + self.z_at(k) * self._sd(k), self.middle)
        if 1 <= k <= len(self.tail):
            return max(normal, self.mu0 + self.tail[k - 1])
        return normal

    def pass_level(self, k: int) -> float:
        """The running median at or below which the k-th look passes: μ1 − z_pass·sd(k), at
        most the middle of μ0 and μ1.

        Parameters
        ----------
        k : int
            Windows so far (≥ 1).
        """
        return min(self.mu1 - self.z_pass * self._sd(k), self.middle)

    @property
    def closes(self) -> bool:
        """Whether enough windows can pass a part in specification: μ1 lies at least z_pass·σ_b
        above μ0. Where it does not (a must-detect part reads little more than a
        worst-acceptable one against the scatter between trips), the pass level stays below
        what most worst-acceptable trips read however many windows come: the statistic
        then still fails what crosses its boundary, but passes nothing, and a direction it
        has not failed stays undecided (:func:`sequential`)."""
        return self.mu1 - self.mu0 >= self.z_pass * self.sigma_between

    def beyond_must_pass(self, values: Sequence[float]) -> bool:
        """Whether the median of ``values`` lies z_pass standard deviations above μ0: more
        than a part in specification reads on that many windows.

        Parameters
        ----------
        values : sequence of float
            The statistic of a trip's windows.
        """
        v = np.asarray(values, dtype=np.float64)
        return bool(v.size) and float(np.median(v)) - self.mu0 >= self.z_pass * self._sd(v.size)

    def windows_to_fail(self, level: float, z: float = 0.0, most: int = 1000) -> int | None:
        """The fewest windows after which a trip whose windows centre on ``level`` fails with
        its running median lying ``z`` standard deviations below ``level``: z = 0 for a trip
        found half the time, z = ``z_pass`` for one found with probability 1 − miss. None
        where no number up to ``most`` does (``level`` lies within z_fail·σ_b of μ0 or below
        the middle of μ0 and μ1, or the healthy tails bind). What a calibration review reads:
        how many answers a trip needs before a part at ``level`` can be found at the stated
        false-alarm probability.

        Examples
        --------
        >>> t = SequentialTest(1.5, 3.0, 0.5, 0.0, 3.0, 1.64)
        >>> t.windows_to_fail(3.0), t.windows_to_fail(3.0, z=1.64), t.windows_to_fail(1.6)
        (2, 4, None)

        Parameters
        ----------
        level : float
            Where the trip's windows centre (μ1: a must-detect part).
        z : float
            How far below ``level`` the running median may lie [standard deviations].
        most : int
            Largest number of windows tried.
        """
        for k in range(1, most + 1):
            if level - z * self._sd(k) >= self.boundary(k):
                return k
        return None

    def _sd(self, k: int) -> float:
        return float(np.sqrt(0.5 * np.pi * self.sigma_within ** 2 / max(k, 1)
                             + self.sigma_between ** 2))

    def run(self, values: Sequence[float], first: int = 1) -> tuple[str, int | None]:
        """``("fault", i)``, ``("pass", i)`` at the first look that decides (i: the index of
        its last window), or ``("pending", None)``.

        Examples
        --------
        One wild window of two does not fail a trip; two clear ones do:

        >>> t = SequentialTest(1.5, 3.0, 0.5, 0.0, 3.0, 1.64)
        >>> t.run([1.4, 8.0], first=2), t.run([3.9, 4.1], first=2)
        (('pending', None), ('fault', 1))

        Parameters
        ----------
        values : sequence of float
            The statistic of each window, in time order.
        first : int
            The first look comes after this many windows.
        """
        seq = np.asarray(values, dtype=np.float64)
        for k in range(max(first, 1), seq.size + 1):
            ordered = np.sort(seq[:k])
            lower, upper = float(ordered[(k - 1) // 2]), float(ordered[k // 2])
            if lower >= self.boundary(k):
                return "fault", k - 1
            if upper <= self.pass_level(k):
                return "pass", k - 1
        return "pending", None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"mu0": self.mu0, "mu1": self.mu1, "sigma_within": self.sigma_within,
                "sigma_between": self.sigma_between, "z_fail": self.z_fail,
                "z_pass": self.z_pass, "tail": list(self.tail), "alpha": self.alpha,
                "first_look": self.first_look, "looks": self.looks}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SequentialTest:
        """Inverse of :meth:`to_dict` (a test stored before ``tail`` existed has none).

        Parameters
        ----------
        data : mapping
            The stored test.
        """
        return cls(float(data["mu0"]), float(data["mu1"]), float(data["sigma_within"]),
                   float(data["sigma_between"]), float(data["z_fail"]), float(data["z_pass"]),
                   tuple(float(x) for x in data.get("tail", ())),
                   float(data.get("alpha", 0.0)), int(data.get("first_look", 1)),
                   int(data.get("looks", 0)))


def look_share(alpha: float, k: int, looks: int = 0, first: int = 1) -> float:
    """What look k spends of a false-alarm probability ``alpha`` spent over every look, so
    that a trip's rate holds whatever its length: the first ``looks`` deciding looks (the
    longest calibration trip's windows, from look ``first``) share 1 −
    :data:`~o2diag.monitor.config.BEYOND_SHARE`
    of it equally, each later one j beyond them 6/(π² j²) of the rest (summing to it);
    without ``looks``, look j spends 6/(π² j²) of all of it.

    Parameters
    ----------
    alpha : float
        The probability spent over all looks. [-]
    k : int
        The look (windows so far, ≥ 1).
    looks : int
        The looks the calibration trips held (0: none given).
    first : int
        The first look that can decide.

    Examples
    --------
    >>> total = sum(look_share(1e-3, k, looks=9, first=2) for k in range(2, 100_000))
    >>> round(total / 1e-3, 4), look_share(1e-3, 2, 9, 2) == look_share(1e-3, 9, 9, 2)
    (1.0, True)
    """
    j = max(int(k) - int(first) + 1, 1)
    span = max(int(looks) - int(first) + 1, 0)
    if span == 0:
        return BASEL_SCALE * alpha / (math.pi ** 2 * j ** 2)
    if j <= span:
        return alpha * (1.0 - BEYOND_SHARE) / span
    return alpha * BEYOND_SHARE * BASEL_SCALE / (math.pi ** 2 * (j - span) ** 2)


def _norm_isf(p: float) -> float:
    from scipy.stats import norm

    return float(norm.isf(p))


def empirical_margins(deviations: Sequence[float] | np.ndarray, alpha: float, looks: int,
                      spend: bool = False, first_look: int = 1) -> tuple[float, ...]:
    """Per look k = 1 … ``looks``, the margin q above the must-pass level that the lower
    running median of k healthy windows exceeds with probability at most ``alpha``, from
    the healthy windows' own deviations (not their normal approximation: answers whose
    shape the fit splits differently between dead time and time constant give a heavy
    tail). The lower median of k windows reaches q when at least k − ⌊(k − 1)/2⌋ of them do,
    a binomial tail in the share p of deviations above q. Where the data cannot resolve
    that share (p below one deviation in the sample), the margin is the largest deviation.

    Parameters
    ----------
    deviations : sequence of float
        Healthy windows' deviations from their trip's median, pooled.
    alpha : float
        Probability per look; with ``spend``, spent over every look (:func:`look_share`).
    looks : int
        Looks to cover.
    spend : bool
        Look k gets :func:`look_share` of ``alpha`` (over ``looks`` looks from
        ``first_look``) instead of all of it.
    first_look : int
        The first look that can decide.

    Examples
    --------
    >>> m = empirical_margins(np.linspace(-1.0, 1.0, 201), 1e-3, 9)
    >>> m[0] == 1.0, m[-1] < m[0]
    (True, True)
    """
    from scipy.optimize import brentq
    from scipy.stats import binom

    dev = np.sort(np.asarray(deviations, dtype=np.float64))
    if dev.size < 10:
        return ()
    out = []
    for k in range(1, looks + 1):
        need = k - (k - 1) // 2  # windows at or above q for the lower median to be

        share = look_share(alpha, k, looks, first_look) if spend else alpha

        def excess(p: float, need: int = need, k: int = k, share: float = share) -> float:
            return float(binom.sf(need - 1, k, p)) - share

        p = brentq(excess, 1e-12, 1.0 - 1e-12) if excess(1.0 - 1e-12) > 0 else 1.0
        if p * dev.size < 1.0:
            out.append(float(dev[-1]))
        else:
            out.append(float(np.quantile(dev, 1.0 - p)))
    return tuple(out)


def sequential(values: Mapping[str, Sequence[float]], tests: Mapping[str, SequentialTest],
               min_windows: int = 1) -> tuple[Maturity, list[bool]]:
    """One direction's decision by sequential tests on several statistics of the same
    windows: a fault as soon as one statistic fails, a pass once every statistic has passed
    (each after at least ``min_windows`` windows), pending otherwise. A statistic whose test
    cannot close (:attr:`SequentialTest.closes`) still fails what crosses its boundary, but
    never passes: a direction it has not failed stays pending (no pass without evidence).

    Parameters
    ----------
    values : mapping of str to sequence of float
        Per statistic, its value in each window (all the same length, time order).
    tests : mapping of str to SequentialTest
        Per statistic, its test.
    min_windows : int
        Fewest windows before any decision.

    Returns
    -------
    Maturity
        The decision.
    list of bool
        Per window, whether it lies beyond the middle of μ0 and μ1 in any statistic (what a
        report marks as a failing window).

    Examples
    --------
    >>> t = SequentialTest(0.05, 0.3, 0.05, 0.0, 3.0, 1.64)
    >>> sequential({"e": [0.3, 0.32, 0.29]}, {"e": t})[0].state
    'fault'
    >>> sequential({"e": [0.0, 0.02, 0.01]}, {"e": t})
    (Maturity(state='pass', decided_at=0, evaluated=3, failed=0), [False, False, False])

    A second statistic whose must-detect level lies within the trips' scatter of its
    must-pass one cannot pass a part in specification, so the direction stays undecided
    where that statistic did not fail:

    >>> narrow = SequentialTest(1.2, 1.33, 0.07, 0.11, 3.0, 1.64)
    >>> sequential({"e": [0.0, 0.02, 0.01], "f": [1.3, 1.25, 1.28]},
    ...            {"e": t, "f": narrow})[0]
    Maturity(state='pending', decided_at=None, evaluated=3, failed=2)
    """
    n = min(len(v) for v in values.values()) if values else 0
    failing = [False] * n
    for name, test in tests.items():
        failing = [f or v >= test.middle for f, v in zip(failing, values[name], strict=False)]
    failed = int(sum(failing))
    if n < min_windows:
        return Maturity("pending", None, n, failed), failing
    passed_at: list[int] = []
    first_fault: int | None = None
    for name, test in tests.items():
        state, at = test.run(list(values[name]), min_windows)
        if state == "fault" and at is not None:
            first_fault = at if first_fault is None else min(first_fault, at)
        elif state == "pass" and at is not None:
            passed_at.append(at)
    if first_fault is not None:
        return Maturity("fault", first_fault, n, failed), failing
    if len(passed_at) == len(tests):
        return Maturity("pass", max(passed_at), n, failed), failing
    return Maturity("pending", None, n, failed), failing
