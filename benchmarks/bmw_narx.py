"""The NARX on a production-ECU log: the shared BMW N55 MHD drive, trained on its first 70 %,
simulating the rest (issue 15's benchmark).

Run: ``python3 benchmarks/bmw_narx.py [--delays 5|auto] [--seeds N]``. Needs ``../shared``.

Every model simulates each valid stretch of the last 30 % (no fuel cut-off, sensor ready)
freely from its first measured samples: persistence (the initial λ held), an ARX with its
structure chosen on the training part's last 30 %, a 2 s impulse response (initial state
estimated, as MATLAB compare does by default), and the NARX trained as ``o2diag train``
trains it by default, open loop then closed loop, with ``restarts=--seeds`` (random_state 0 …
N−1, the best free run of the training part's estimation blocks among the locally stable
ones). Printed: fit % and RMS of each, and the kept restart.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _baselines import linear_simulations  # benchmarks/_baselines.py

from o2diag.ident import fit_percent
from o2diag.jobs import training_data
from o2diag.narx import NARX
from o2diag.prep.trips import slice_recording

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT.parent / "shared/data/logs/bmw_n55_mhd_2020-02-25_drive_13hz.csv"
INPUTS = ["maf", "rail_pressure", "lambda_controller"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delays", default="5")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=200)
    parser.add_argument("--linear-term", action="store_true",
                        help="a linear neuron in each hidden layer (NARX linear_term)")
    args = parser.parse_args()
    delays: int | str = args.delays if args.delays == "auto" else int(args.delays)
    t0 = time.perf_counter()
    from o2diag.io import load_measurement
    from o2diag.io.channelmap import as_channel_map
    from o2diag.prep import derive_from_map

    cmap = as_channel_map(ROOT / "examples/bmw_mhd.toml")
    rec = derive_from_map(load_measurement(LOG, cmap, raster=0.1), cmap)
    split = rec.time[0] + 0.7 * (rec.time[-1] - rec.time[0])
    train = slice_recording(rec, rec.time[0], split)
    test = slice_recording(rec, split, rec.time[-1])
    u_tr, y_tr, _ = training_data([train], INPUTS, "lambda_sensor", 5.0)
    u_te, y_te, _ = training_data([test], INPUTS, "lambda_sensor", 5.0)
    model = NARX(delays, delays, (8, 8), epochs=args.epochs, restarts=args.seeds,
                 training="closed", linear_term=args.linear_term).fit(u_tr, y_tr)
    k = model.max_lag_
    scores = {"persistence (initial λ held)": [np.full(y.size, y[k - 1]) for y in y_te]}
    scores.update(linear_simulations(u_tr, y_tr, u_te, y_te, n4sid=False))
    scores[f"NARX {args.delays} 8-8 closed-loop"] = model.simulate(u_te, [y[:k] for y in y_te])
    y_all = np.concatenate([y[k:] for y in y_te])
    print(f"command: python3 benchmarks/bmw_narx.py --delays {args.delays} --seeds "
          f"{args.seeds} --epochs {args.epochs}" + (" --linear-term" if args.linear_term
                                                    else ""))
    print(f"training: first 70 % ({sum(y.size for y in y_tr)} samples at 0.1 s); test: "
          f"{y_all.size} samples in {len(y_te)} stretches; inputs {INPUTS}; lags "
          f"{model.input_lags_[0]} / {model.output_lags_}; spectral radius p99 "
          f"{model.closed_loop_stability_['p99']:.2f}; restart {model.chosen_restart_ + 1} of "
          f"{args.seeds} kept")
    for name, sims in scores.items():
        s = np.concatenate([x[k:] for x in sims])
        print(f"  {name:34s} fit {fit_percent(y_all, s):7.1f} %   RMS "
              f"{float(np.sqrt(np.mean((s - y_all) ** 2))):.4f} λ")
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
