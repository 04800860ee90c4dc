"""Cascaded Tanks with NARX networks trained closed loop (quality check of issue 5).

Run: ``python3 benchmarks/cascaded_tanks_narx.py [--workers 2] [--seeds 8]`` (needs
../shared/data/sysid). The test record is used for the final scores alone: nothing is chosen
by it. On the estimation record:

1. the lags come from the linear structure search, as MATLAB's arxstruc/selstruc would give
   them: ARX(na, nb, nk) with na, nb in 1…12, nk in 0…2, estimated on its first 75 %, best
   one-step fit on its last 25 %; the NARX takes output lags 1…na and input lags
   nk…nk+nb−1 (lag ≥ 1);
2. a :class:`o2diag.narx.NARXCommittee` over one hidden layer of 6, 8 or 10 tanh neurons
   and one linear neuron (``linear_term=True``, MATLAB idSigmoidNetwork's linear term;
   ``--linear-term no`` for the plain networks, ``both`` for the six structures)
   (LM, then LM on the closed-loop error): 4 contiguous folds × 8 seeds per structure, each
   member trained on three folds and stopped early by its closed-loop error on the fourth;
   each network sees the fed-back level bounded to the training range ± 10 %
   (``regressor_margin=0.1``; ``--margin none`` for unbounded): the lower tank's level is
   physically bounded by the overflow that training saw.

The committee simulates as the median of its members, started from the test record's first
samples (as the benchmark allows). Printed beside it: its members' own test RMS (median and
quartiles), their cross-validated RMS on the held-out folds, the single member a held-out
score would pick, and each structure's own committee. Published RMS (SOURCES.md): linear
state space 0.588 V, polynomial NARX 0.413 V, MLP NARX 2.04 V, GRU 0.396 V.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from o2diag.ident import rms_error
from o2diag.ident.structure import arx_structure_search
from o2diag.narx import NARX, NARXCommittee

DATA = Path(__file__).resolve().parents[1].parent / "shared/data/sysid/cascaded_tanks"
HIDDEN = ((6,), (8,), (10,))


def linear_lags(u: np.ndarray, y: np.ndarray) -> tuple[list[int], list[int], tuple[int, ...]]:
    """Output and input lags of the best ARX structure on the estimation record alone."""
    u_n, y_n = (u - u.mean()) / u.std(), (y - y.mean()) / y.std()
    cut = int(0.75 * y.size)
    search = arx_structure_search([u_n[:cut, None]], [y_n[:cut]], [u_n[cut:, None]],
                                  [y_n[cut:]], na=range(1, 13), nb=range(1, 13),
                                  nk=range(0, 3))
    na, nb, nk = search.best_fit
    first = max(int(nk[0]), 1)
    return list(range(1, na + 1)), list(range(first, int(nk[0]) + nb)) or [first], \
        (na, nb, int(nk[0]))


def _margin(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--margin", type=_margin, default=0.1,
                        help="regressor_margin of every member (none: unbounded)")
    parser.add_argument("--linear-term", default="yes", choices=("no", "yes", "both"),
                        help="a linear neuron in each member's hidden layer (NARX "
                             "linear_term); both: the structures with and without it")
    args = parser.parse_args()
    d = np.genfromtxt(DATA / "dataBenchmark.csv", delimiter=",", names=True)
    ue, ye, uv, yv = d["uEst"], d["yEst"], d["uVal"], d["yVal"]
    t0 = time.perf_counter()
    output_lags, input_lags, arx = linear_lags(ue, ye)
    linear = {"no": (False,), "yes": (True,), "both": (False, True)}[args.linear_term]
    shapes = [(hidden, flag) for flag in linear for hidden in HIDDEN]
    structures = [NARX(input_lags, output_lags, hidden, epochs=300, training="closed",
                       closed_loop_epochs=150, max_fail=6, regressor_margin=args.margin,
                       linear_term=flag)
                  for hidden, flag in shapes]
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
          (f" --seeds {args.seeds}" if args.seeds != 8 else "") +
          (f" --margin {args.margin}" if args.margin != 0.1 else "") +
          (f" --linear-term {args.linear_term}" if args.linear_term != "yes" else ""))
    print(f"lags from ARX{arx} (structure search on the estimation record): output "
          f"{output_lags}, input {input_lags}")
    print(f"{len(committee.members_)} members ({len(structures)} structures × 4 folds × "
          f"{args.seeds} seeds), trained in {fit_time:.0f} s; cross-validated member RMS "
          f"{np.mean(committee.fold_rms_):.3f} V (median {np.median(committee.fold_rms_):.3f})")
    print(f"test RMS of the committee (median of the members' simulations): {test:.3f} V "
          f"(published: polynomial NARX 0.413, GRU 0.396, linear state space 0.588, MLP NARX "
          f"2.04)")
    q1, q2, q3 = np.percentile(member_rms, [25, 50, 75])
    print(f"the members alone: test RMS median {q2:.3f} V (quartiles {q1:.3f}–{q3:.3f}); the "
          f"member with the best held-out fold scores {member_rms[picked]:.3f} V")
    for s, (hidden, flag) in enumerate(shapes):
        mine = [i for i, info in enumerate(committee.members_info_) if info["structure"] == s]
        sub = rms_error(yv, np.median(members[mine], axis=0))
        held_out = np.mean(committee.fold_rms_[mine])
        print(f"  hidden {hidden}{' + linear' if flag else ''}: held-out {held_out:.3f} V, this "
              f"structure's own committee on the test {sub:.3f} V")


if __name__ == "__main__":
    main()
