"""Issue 16: what the model-based estimates can tell apart with a perfect model, on trips
without fuel cut-off.

    python benchmarks/model_estimates_separability.py [--trips 8] [--seed 311] [--noise 0.002]

λ̂ is a healthy simulated trip's own reading (the fuel cut-off disabled, 20 ms raster), so
the model is perfect; the "measured" λ is the fault-simulation box's transform of it
(:func:`o2diag.faults.box.faulted_phi`: a worst-acceptable part, ΔT 0.05 s and k 1.5 at
once; the aged part that false-alarms on the DFCO-off fleet, ΔT 0.037 s and k 1.43; the
must-detect k 3 and ΔT 0.3 s) with fresh white noise. Each 120 s stretch gives one estimate
per direction, as the model rule takes them
(:func:`o2diag.monitor.estimation.estimate_fault_parameters`, each direction alone, and
:func:`~o2diag.monitor.estimation.estimate_fault_parameters_jointly`, both together).
Prints, per case and direction, the median and the 10–90 % range of ΔT̂, k̂ and the ratio of
the delay form's loss to the slow form's.

Result (defaults, 64 stretches, rich-to-lean, each direction fitted alone; lean-to-rich reads
alike):

=================================  =================  =================  ===============
case                               ΔT̂ [s]            k̂                  loss delay/slow
=================================  =================  =================  ===============
healthy                            0 [0, 0]           1 [1, 1]           1.00
worst-acceptable, ΔT 0.05 + k 1.5  0.06 [0.06, 0.08]  3.25 [2.8, 3.93]   1.35
aged, ΔT 0.037 + k 1.43            0.04 [0.04, 0.06]  2.7 [2.4, 3.43]    1.31
must-detect k 3 (both directions)  0.16 [0.14, 0.18]  4.5 [3.75, 5.68]   1.63
must-detect ΔT 0.3 s               0.3 [0.3, 0.3]     8 [7.83, 8]        0.80
=================================  =================  =================  ===============

On a trip without cut-offs the moves are the limit cycle's and the tip-ins', small and near
λ 1, where a dead time and a lag shift the answer alike, so each one-form fit reads the other
form's share as its own. Even with a perfect model:
- a part in specification that is a little late *and* a little slow reads k̂ 2.7–3.25. A
  threshold learned from healthy trips (k̂ 1) with the specification's k 1.5 above it fails
  it: the DFCO-off fleet's one aged false alarm (ΔT 0.037 s, k 1.43, read k̂ 3);
- a threshold learned from worst-acceptable copies (k̂ 3.25) leaves a k 3 fault 1.25 above
  it, and their 10–90 % ranges meet; on the fleet, with the model's own error added, that
  cost 54 → 38 of 60 must-detect trips (commit e8da5d5);
- both directions fitted together (one form at a time, as the product names directions)
  separate them: k̂ 2.3 [2.3, 2.4] against 3.0 [2.9, 3.25]. On the fleet the model's error
  fills that gap. A fit of ΔT and k together per direction, tried on the fleet's own traces,
  took the aged trip's k̂ from 3.5 to 2.3 and removed the false alarm, but found 48 of 60
  must-detect trips; choosing per trip between it and the one-form fit found 53 (90 % is 54).
"""

from __future__ import annotations

import argparse

import numpy as np

CASES: dict[str, list[tuple[str, float]]] = {
    "healthy": [],
    "worst-acceptable, ΔT 0.05 + k 1.5": [("symmetric_delay", 0.05), ("symmetric_slow", 1.5)],
    "aged, ΔT 0.037 + k 1.43": [("symmetric_delay", 0.037), ("symmetric_slow", 1.43)],
    "must-detect k 3 (both directions)": [("symmetric_slow", 3.0)],
    "must-detect k 3 lean-to-rich": [("lean_to_rich_slow", 3.0)],
    "must-detect ΔT 0.3 s": [("symmetric_delay", 0.3)],
}


def main() -> None:
    from o2diag.faults.box import faulted_phi
    from o2diag.jobs.fleet import simulate_spec, simulated_specs
    from o2diag.monitor.estimation import (
        estimate_fault_parameters,
        estimate_fault_parameters_jointly,
    )

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trips", type=int, default=8)
    parser.add_argument("--seed", type=int, default=311)
    parser.add_argument("--noise", type=float, default=0.002, help="white noise on λ [-]")
    parser.add_argument("--stretch", type=float, default=120.0, help="[s]")
    args = parser.parse_args()
    raster, tau_nominal = 0.02, 0.075
    rng = np.random.default_rng(args.seed)
    keys = ("extra_delay_s", "tau_factor", "ratio")
    found: dict[tuple[str, str, str], dict[str, list[float]]] = {}
    specs = simulated_specs(args.trips, args.seed, n_aged=0, per_pattern=0, non_sensor=0,
                            fuel_cut=False)
    for spec in specs:
        rec, _ = simulate_spec(spec, raster=raster)
        seg = max(rec.segments, key=lambda s: s.time.size)
        warm = seg.time > seg.time[0] + 60.0  # past light-off and the first closed loop
        lam = np.asarray(seg.data["lambda_sensor"], dtype=np.float64)[warm]
        time = seg.time[warm]
        size = round(args.stretch / raster)
        for case, transforms in CASES.items():
            phi = 1.0 / lam
            for pattern, severity in transforms:
                phi = faulted_phi(phi, time, raster, pattern, severity, tau_nominal)
            measured = 1.0 / phi + args.noise * rng.standard_normal(phi.size)
            for a in range(0, lam.size - size + 1, size):
                part = slice(a, a + size)
                for how, fit in (("alone", estimate_fault_parameters),
                                 ("jointly", estimate_fault_parameters_jointly)):
                    est = fit(measured[part], lam[part], raster, None, tau_nominal,
                              detrend=5.0, mismatch_limit=0.05)
                    for direction, e in est.items():
                        row = found.setdefault((case, direction, how),
                                               {k: [] for k in keys})
                        row["extra_delay_s"].append(e["extra_delay_s"])
                        row["tau_factor"].append(e["tau_factor"])
                        row["ratio"].append(e["loss_delay"] / e["loss_slow"])

    def q(values: list[float]) -> str:
        v = np.asarray(values, dtype=np.float64)
        return (f"{np.nanmedian(v):.3g} [{np.nanquantile(v, 0.1):.3g}, "
                f"{np.nanquantile(v, 0.9):.3g}]")

    for (case, direction, how), row in found.items():
        print(f"{case:36s} {direction:13s} {how:7s} n {len(row['tau_factor']):3d}  "
              f"ΔT̂ {q(row['extra_delay_s']):22s} k̂ {q(row['tau_factor']):22s} "
              f"loss delay/slow {q(row['ratio'])}")


if __name__ == "__main__":
    main()
