"""Closed-loop quality of the NARX of the healthy sensor on an unseen WLTC (issue 5, Quality).

Run: ``python3 benchmarks/narx_wltc_quality.py [--inputs a,b,...] [--epochs N]``.
Training data: the simulator's steady-state map and sweep (healthy sensor, the demo's
seeds); test: a healthy WLTC with another seed, which no model sees before its score. Every
model simulates each valid stretch of the WLTC (no fuel cut-off, sensor ready) freely.

Scored on the samples a residual is evaluated on: inside the training ranges (inputs, λ,
|dλ/dt|), off the lean clamp, after each stretch's initial window. The models:

- persistence: the last λ of the stretch's initial window held;
- the linear classes of the thesis (impulse response, ARX with structure selection on the
  training data's last 30 %, N4SID), fitted on all training data, initial state estimated
  (MATLAB compare's default: generous to them);
- the NARX (Model 28 by default, trained open loop then fine-tuned closed loop), started from
  the first ``output_delays`` measured samples of each stretch.

Printed: fit % (MATLAB compare) and RMS in λ of each, and the NARX's margins over the best
of the others (target ≥ 15 points over persistence and over the best linear model).

The initial window sets which samples are scored, and the fit % moves with it (the first
seconds after a cut-off hold much of λ's spread): compare models in one run only.
``--input-delays 0-19 --output-delays 0 --hidden 4 --committee 4`` is the nonlinear FIR on
the impulse response's own window (taps 0 … 19, no λ fed back; 58 % against its 48 % on the
seed-11 WLTC); ``benchmarks/controller_input.py`` shows what the present tap of the λ
controller costs both of them: the controller's present correction reads the measured λ, and
the residual no longer grows with a slow sensor. Where the NARX has no present tap, the
impulse response on its taps (``impulse(1-19)``) is printed too: ``--input-delays 1-19
--output-delays 0 --hidden 4 --committee 4`` gives 47.0 % against 43.3 % for it and 47.7 % for
``impulse(20)`` on the seed-11 WLTC (seeds 12 and 13, scored from sample 20: 53.0 and 49.0 %
against 43.6 and 44.2 % for ``impulse(20)``).

``--seeds N`` trains the single network from N initial weights: the default structure's fit
on the seed-11 WLTC is 45.5, −41.7, 32.3, 2.1 and 30.9 % for random_state 0 … 4 (the second
runs away: RMS 0.0235 λ against the scored λ's own spread, 0.0166), while ``--committee 2``
holds 32.4 % (31.1 % from random_state 1): judge one network by several seeds. ``--restarts
N`` keeps the best of random_state 0 … N−1 by their free run of the training data: 32.3 % for
3 and 5, 16.6 % for 8. None runs away, but the training data's free run does not rank the
seeds for the unseen cycle (seed 1 scores in the middle), as a committee's median does not
reach seed 0's luck either.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _baselines import linear_simulations  # benchmarks/_baselines.py

from o2diag.ident import fit_percent, rms_error
from o2diag.io import load_measurement, write_recording
from o2diag.jobs import MODEL28_INPUTS, training_data
from o2diag.monitor.residuals import in_training_ranges
from o2diag.narx import NARX, NARXCommittee
from o2diag.narx.lags import parse_lags
from o2diag.sim import simulate


def _scored(u: np.ndarray, y: np.ndarray, inputs: list[str], ranges: dict[str, list[float]],
            k: int) -> np.ndarray:
    """The samples a residual is evaluated on (the monitor's own test,
    :func:`o2diag.monitor.residuals.in_training_ranges`), after each stretch's first k."""
    data = {c: u[:, j] for j, c in enumerate(inputs)} | {"lambda_sensor": y}
    inside = in_training_ranges(data, "lambda_sensor", 0.1 * np.arange(y.size), ranges)
    inside[:k] = False
    return inside


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", default=",".join(MODEL28_INPUTS))
    parser.add_argument("--epochs", type=int, default=200)
    parser.add_argument("--input-delays", default="5", help="5, auto or lags as 1-3,5,7")
    parser.add_argument("--output-delays", default="5")
    parser.add_argument("--hidden", default="8,8")
    parser.add_argument("--trainer", default="lm")
    parser.add_argument("--closed-loop-epochs", type=int, default=50)
    parser.add_argument("--activation", default="tanh")
    parser.add_argument("--linear-term", action="store_true",
                        help="a linear neuron in each hidden layer (NARX linear_term)")
    parser.add_argument("--test-seed", type=int, default=11)
    parser.add_argument("--seed", type=int, default=0, help="the NARX's random_state")
    parser.add_argument("--committee", type=int, default=0,
                        help="also a NARXCommittee of this many seeds × 4 folds")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=1,
                        help="also the single network from random_state seed+1 … seed+N-1")
    parser.add_argument("--restarts", type=int, default=1,
                        help="the NARX's restarts (random_state seed … seed+N-1, the best "
                             "free run of the training data's estimation blocks kept)")
    args = parser.parse_args()
    inputs = args.inputs.split(",")
    hidden = tuple(int(h) for h in args.hidden.split(","))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        files = []
        for seed, cycle in enumerate(("steady_map", "sweep")):  # the demo's training trips
            path = folder / f"train_{cycle}.mf4"
            write_recording(simulate(cycle, raster=0.01, random_state=seed), path)
            files.append(path)
        test_path = folder / "wltc_test.mf4"
        write_recording(simulate("wltc", raster=0.01, random_state=args.test_seed), test_path)
        train_recs = [load_measurement(f, raster=0.1) for f in files]
        test_rec = load_measurement(test_path, raster=0.1)
        u_tr, y_tr, ranges = training_data(train_recs, inputs, "lambda_sensor", 3.0)
        u_te, y_te, _ = training_data([test_rec], inputs, "lambda_sensor", 3.0)
    # as `o2diag train` trains it (open loop, then closed loop)
    input_delays, output_delays = parse_lags(args.input_delays), parse_lags(args.output_delays)
    model = NARX(input_delays, output_delays, hidden, epochs=args.epochs,
                 trainer=args.trainer, activation=args.activation, training="closed",
                 linear_term=args.linear_term,
                 random_state=args.seed, restarts=args.restarts,
                 closed_loop_epochs=args.closed_loop_epochs).fit(u_tr, y_tr)
    k = model.max_lag_
    mask = np.concatenate([_scored(u, y, inputs, ranges, k)
                           for u, y in zip(u_te, y_te, strict=True)])
    y_all = np.concatenate(y_te)[mask]
    scores: dict[str, np.ndarray] = {}
    scores["persistence (initial λ held)"] = np.concatenate([np.full(y.size, y[k - 1])
                                                              for y in y_te])
    # without a present tap the NARX meets also the impulse response without one (the present
    # λ controller correction reads the measured λ: benchmarks/controller_input.py)
    present = min(min(lags) for lags in model.input_lags_)
    linear = linear_simulations(u_tr, y_tr, u_te, y_te,
                                impulse_nk=(0,) if present == 0 else (0, present))
    scores.update({name: np.concatenate(sims) for name, sims in linear.items()})
    narx_name = "NARX closed-loop"
    scores[narx_name] = np.concatenate(model.simulate(u_te, [y[:k] for y in y_te]))
    for extra in range(1, args.seeds):  # the same network from other initial weights
        other = NARX(**{**model.get_params(), "random_state": args.seed + extra,
                        "restarts": 1}).fit(u_tr, y_tr)
        scores[f"NARX, random_state {args.seed + extra}"] = np.concatenate(
            other.simulate(u_te, [y[:k] for y in y_te]))
    if args.committee:
        # the single network's options; the members' seeds count up from its random_state
        proto = NARX(**model.get_params())
        committee = NARXCommittee([proto], folds=4, seeds=args.committee,
                                  workers=args.workers).fit(u_tr, y_tr)
        kc = committee.max_lag_
        scores[f"committee of {4 * args.committee}"] = np.concatenate(
            committee.simulate(u_te, [y[:kc] for y in y_te]))
    scores = {name: s[mask] for name, s in scores.items()}
    fits = {name: fit_percent(y_all, s) for name, s in scores.items()}
    changed = {a: v for a, v in vars(args).items() if v != parser.get_default(a)}
    print("command: python3 benchmarks/narx_wltc_quality.py" + "".join(
        f" --{a.replace('_', '-')}" + ("" if v is True else f" {v}")
        for a, v in changed.items()))
    print(f"training: steady map + sweep, {sum(y.size for y in y_tr)} samples at 0.1 s; "
          f"test: WLTC seed {args.test_seed}, {y_all.size} of {mask.size} samples scored in "
          f"{len(y_te)} stretches; "
          f"inputs {inputs}; NARX lags {model.input_lags_[0]} / {model.output_lags_}, "
          f"training stop: {model.history_.stop}")
    for name, s in scores.items():
        print(f"  {name:34s} fit {fits[name]:7.1f} %   RMS {rms_error(y_all, s):.4f} λ")
    persist = fits["persistence (initial λ held)"]
    best_linear = max(v for n, v in fits.items() if n in linear or n.startswith("ARX"))
    for name in [narx_name] + [n for n in fits if n.startswith(("NARX, ", "committee"))]:
        print(f"{name} margin over persistence: {fits[name] - persist:+.1f} points; over the "
              f"best linear model: {fits[name] - best_linear:+.1f} points (target ≥ +15 "
              "each)")
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
