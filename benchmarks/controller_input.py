"""The controller-input question (DESIGN.md §2.2): does the residual still react to sensor
faults when the λ controller output (a function of the measured λ) is a model input?

Run: ``python3 benchmarks/controller_input.py [--input-delays 5] [--output-delays 5]
[--hidden 8,8] [--committee N] [--impulse]``. Trains three NARX models (by default delays
5/5, hidden 8-8, LM, open loop then closed loop; ``--input-delays 0-19 --output-delays 0
--hidden 4``: the nonlinear FIR of the WLTC quality benchmark; ``--committee N``: a committee
of N seeds × 4 folds of that network, as the WLTC quality benchmark's) on simulated healthy
mapping data (3 steady-state maps + 3 sweeps), then simulates WLTC trips with a healthy
sensor and with symmetric delay (ΔT = 0.1, 0.2, 0.3 s) and slow (k = 2, 3) faults, and prints
the residual r = λ − λ̂ (closed-loop, on valid stretches) per model:

- A: air, fuel (after the λ correction), MAF, rail pressure, λ controller (the thesis's set);
- B: A without the λ controller;
- C: B with the fuel mass before the correction (fuel_mass / lambda_controller).

Sensitivity = rise of the residual's RMS over the healthy trip's, per 0.1 s of ΔT and per
unit of k, relative to the healthy RMS (dimensionless). Set A: the default NARX +1.32 / +0.98;
``--impulse`` +0.84 / +0.00; ``--input-delays 1-19 --output-delays 0 --hidden 4
--committee 4`` +2.09 / +0.35; one such network on taps 0-19 +0.94 / −0.08 (the present
tap leaves k unseen).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from _baselines import linear_simulations  # benchmarks/_baselines.py

from o2diag.io import load_measurement, write_recording
from o2diag.jobs import training_data
from o2diag.narx import NARX, NARXCommittee
from o2diag.narx.lags import parse_lags
from o2diag.recording import Recording, Segment
from o2diag.sim import Fault, simulate

SETS = {
    "A (thesis: with λ controller)": ["air_mass", "fuel_mass", "maf", "rail_pressure",
                                      "lambda_controller"],
    "B (without λ controller)": ["air_mass", "fuel_mass", "maf", "rail_pressure"],
    "C (fuel before correction, no controller)": ["air_mass", "fuel_base", "maf",
                                                  "rail_pressure"],
}
FAULTS = [None, Fault("symmetric_delay", 0.1), Fault("symmetric_delay", 0.2),
          Fault("symmetric_delay", 0.3), Fault("symmetric_slow", 2.0),
          Fault("symmetric_slow", 3.0)]


def _with_base_fuel(rec: Recording) -> Recording:
    segs = [Segment(s.time, {**s.data, "fuel_base": s.data["fuel_mass"]
                             / np.maximum(s.data["lambda_controller"], 1e-6)})
            for s in rec.segments]
    return Recording(segs, {**rec.units, "fuel_base": "mg/stroke"}, rec.metadata, rec.raster)


def _load(folder: Path, name: str, rec: Recording) -> Recording:
    path = folder / f"{name}.mf4"
    write_recording(rec, path)
    return _with_base_fuel(load_measurement(path, raster=0.1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input-delays", default="5", help="5, auto or lags as 0-19")
    parser.add_argument("--output-delays", default="5", help="5, auto, or 0: no feedback")
    parser.add_argument("--hidden", default="8,8")
    parser.add_argument("--committee", type=int, default=0,
                        help="a NARXCommittee of this many seeds × 4 folds instead of one network")
    parser.add_argument("--impulse", action="store_true",
                        help="the 20-tap impulse response instead of the NARX (the WLTC quality "
                             "benchmark's, benchmarks/_baselines.py)")
    args = parser.parse_args()
    hidden = tuple(int(h) for h in args.hidden.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        train = [_load(folder, f"map{i}", simulate("steady_map", random_state=i))
                 for i in range(3)]
        train += [_load(folder, f"sweep{i}", simulate("sweep", random_state=10 + i))
                  for i in range(3)]
        trips = {None if f is None else (f.pattern, f.severity):
                 _load(folder, f"t{i}", simulate("wltc", fault=f, random_state=99))
                 for i, f in enumerate(FAULTS)}
    changed = {a: v for a, v in vars(args).items() if v != parser.get_default(a)}
    print("command: python3 benchmarks/controller_input.py" + "".join(
        f" --{a.replace('_', '-')}" + ("" if v is True else f" {v}")
        for a, v in changed.items()))
    for label, inputs in SETS.items():
        us, ys, _ = training_data(train, inputs, "lambda_sensor", 3.0)
        tests = {key: training_data([rec], inputs, "lambda_sensor", 3.0)[:2]
                 for key, rec in trips.items()}
        if args.impulse:  # fitted once, every trip's stretches simulated in one call
            k = 20
            flat = linear_simulations(us, ys, [u for tu, _ in tests.values() for u in tu],
                                      [y for _, ty in tests.values() for y in ty],
                                      n4sid=False, arx=False)["impulse(20)"]
            bounds = np.cumsum([0] + [len(ty) for _, ty in tests.values()])
            sims = {key: flat[a:b] for key, a, b in zip(tests, bounds[:-1], bounds[1:],
                                                        strict=True)}
        else:
            model: NARX | NARXCommittee = NARX(
                parse_lags(args.input_delays), parse_lags(args.output_delays), hidden,
                epochs=150, training="closed", closed_loop_epochs=20, random_state=0)
            if args.committee:
                model = NARXCommittee([model], folds=4, seeds=args.committee)
            model.fit(us, ys)
            k = model.max_lag_
            sims = {key: model.simulate(tu, [y[:k] for y in ty])
                    for key, (tu, ty) in tests.items()}
        rms = {}
        for key, (_, ty) in tests.items():
            r = np.concatenate([(y - s)[k:] for y, s in zip(ty, sims[key], strict=True)])
            rms[key] = float(np.sqrt(np.mean(r ** 2)))
        base = rms[None]
        d = [(rms[("symmetric_delay", dt)] - base) / base / (dt / 0.1) for dt in (0.1, 0.2, 0.3)]
        slow = [(rms[("symmetric_slow", kk)] - base) / base / (kk - 1) for kk in (2.0, 3.0)]
        print(f"{label}: healthy residual RMS {base:.4f}; RMS with ΔT 0.1/0.2/0.3 s "
              f"{rms[('symmetric_delay', 0.1)]:.4f}/{rms[('symmetric_delay', 0.2)]:.4f}/"
              f"{rms[('symmetric_delay', 0.3)]:.4f}, with k 2/3 "
              f"{rms[('symmetric_slow', 2.0)]:.4f}/{rms[('symmetric_slow', 3.0)]:.4f}; "
              f"sensitivity per 0.1 s ΔT {np.mean(d):+.2f}, per unit k {np.mean(slow):+.2f}")


if __name__ == "__main__":
    main()
