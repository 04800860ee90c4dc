"""Cascaded Tanks with NARX networks trained closed loop (quality check of issue 5).

Run: ``python3 benchmarks/cascaded_tanks_narx.py [--workers 2]`` (needs
../shared/data/sysid). The test record is used for the final scores alone: nothing is chosen
by it. The estimation record trains a :class:`o2diag.narx.NARXCommittee` over a grid fixed
in advance (delays 3, 5, 8 × one hidden layer of 6, 8 or 10 tanh neurons; LM, then LM on the
closed-loop error): 4 contiguous folds × 8 seeds per structure, each member trained on three
folds and stopped early by its closed-loop error on the fourth. The committee simulates as
the median of its members, started from the test record's first samples (as the benchmark
allows). Printed beside it: its members' own test RMS (median and quartiles), the
cross-validated RMS of the members on their held-out folds, and the single member a
held-out score would pick. Published RMS (SOURCES.md): linear state space 0.588 V,
polynomial NARX 0.413 V, MLP NARX 2.04 V, GRU 0.396 V.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from o2diag.ident import rms_error
from o2diag.narx import NARX, NARXCommittee

DATA = Path(__file__).resolve().parents[1].parent / "shared/data/sysid/cascaded_tanks"
DELAYS = (3, 5, 8)
HIDDEN = ((6,), (8,), (10,))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=8)
    args = parser.parse_args()
    d = np.genfromtxt(DATA / "dataBenchmark.csv", delimiter=",", names=True)
    ue, ye, uv, yv = d["uEst"], d["yEst"], d["uVal"], d["yVal"]
    t0 = time.perf_counter()
    structures = [NARX(delays, delays, hidden, epochs=300, training="closed",
                       closed_loop_epochs=150, max_fail=6)
                  for delays, hidden in itertools.product(DELAYS, HIDDEN)]
    committee = NARXCommittee(structures, folds=4, seeds=args.seeds,
                              workers=args.workers).fit(ue[:, None], ye)
    fit_time = time.perf_counter() - t0
    k = committee.max_lag_
    members = committee.member_simulations(uv[:, None], yv[:k])
    test = rms_error(yv, np.median(members, axis=0))
    member_rms = np.array([rms_error(yv, s) for s in members])
    picked = int(np.argmin(committee.fold_rms_))
    print("command: python3 benchmarks/cascaded_tanks_narx.py" +
          (f" --workers {args.workers}" if args.workers else "") +
          (f" --seeds {args.seeds}" if args.seeds != 8 else ""))
    print(f"{len(committee.members_)} members ({len(structures)} structures × 4 folds × "
          f"{args.seeds} seeds), trained in {fit_time:.0f} s; cross-validated member RMS "
          f"{np.mean(committee.fold_rms_):.3f} V (median {np.median(committee.fold_rms_):.3f})")
    print(f"test RMS of the committee (median of the members' simulations): {test:.3f} V "
          f"(published: polynomial NARX 0.413, GRU 0.396, linear state space 0.588, MLP NARX "
          f"2.04)")
    q1, q2, q3 = np.percentile(member_rms, [25, 50, 75])
    print(f"the members alone: test RMS median {q2:.3f} V (quartiles {q1:.3f}–{q3:.3f}); the "
          f"member with the best held-out fold scores {member_rms[picked]:.3f} V")
    for s, (delays, hidden) in enumerate(itertools.product(DELAYS, HIDDEN)):
        mine = [i for i, info in enumerate(committee.members_info_) if info["structure"] == s]
        sub = rms_error(yv, np.median(members[mine], axis=0))
        held_out = np.mean(committee.fold_rms_[mine])
        print(f"  delays {delays}, hidden {hidden}: held-out {held_out:.3f} V, this "
              f"structure's own committee on the test {sub:.3f} V")


if __name__ == "__main__":
    main()
