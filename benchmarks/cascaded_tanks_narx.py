"""Cascaded Tanks with a closed-loop-trained NARX (quality check of issue 5).

Run: ``python3 benchmarks/cascaded_tanks_narx.py`` (needs ../shared/data/sysid). Selection
uses the estimation record alone: candidates are trained on its first 75 % and ranked by their
closed-loop simulation RMS on its last 25 % (initialized from that part's first samples); the
winner is retrained on the whole estimation record and scored once on the official test record
(initialized from its first samples, as the benchmark allows). Published RMS (SOURCES.md):
linear state space 0.588 V, polynomial NARX 0.413 V, MLP NARX 2.04 V.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np

from o2diag.ident import rms_error
from o2diag.narx import NARX

DATA = Path(__file__).resolve().parents[1].parent / "shared/data/sysid/cascaded_tanks"


def _model(delays: int, hidden: tuple[int, ...], seed: int) -> NARX:
    return NARX(delays, delays, hidden, epochs=300, training="closed", closed_loop_epochs=150,
                restarts=3, random_state=seed, division="none", max_fail=0)


def main() -> None:
    d = np.genfromtxt(DATA / "dataBenchmark.csv", delimiter=",", names=True)
    ue, ye, uv, yv = d["uEst"], d["yEst"], d["uVal"], d["yVal"]
    cut = int(0.75 * ye.size)
    t0 = time.perf_counter()
    scores = []
    for delays, hidden, seed in itertools.product((2, 3, 4), ((6,), (8,), (10,)), (0, 1, 2)):
        m = _model(delays, hidden, seed).fit(ue[:cut, None], ye[:cut])
        k = m.max_lag_
        sim = m.simulate(ue[cut:, None], ye[cut:cut + k])
        scores.append((rms_error(ye[cut:], sim), delays, hidden, seed))
    scores.sort(key=lambda s: s[0])
    best = scores[0]
    final = _model(best[1], best[2], best[3]).fit(ue[:, None], ye)
    k = final.max_lag_
    test = rms_error(yv, final.simulate(uv[:, None], yv[:k]))
    print("command: python3 benchmarks/cascaded_tanks_narx.py")
    print(f"{len(scores)} candidates ranked on the estimation record's last 25 %: best delays "
          f"{best[1]}, hidden {best[2]}, seed {best[3]} (held-out RMS {best[0]:.3f} V)")
    print(f"test RMS of the retrained winner: {test:.3f} V (published: polynomial NARX 0.413, "
          f"linear state space 0.588, MLP NARX 2.04); {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
