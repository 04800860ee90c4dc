"""The monitor's quality targets (issue 6) on a simulated evaluation fleet the model and the
calibration never saw: at least 100 healthy and aged-within-specification trips, 10 trips per
pattern at must-detect severity, non-sensor faults, over a mix of trip types.

    python benchmarks/monitor_evaluation.py [--healthy 70] [--workers 2] [--out result.json]
        [--no-fuel-cut] [--active-test 0.03[:1.6[:10]]] [--decision m_of_n|sequential]
        [--train-trips 7] [--lag-shape 0|1|2] [--flow-exponent 0.15]

Trains Model 28 on a simulated steady-state map and sweep (as ``o2diag demo``; with
``--train-trips N`` on N healthy trips of the fleet's kind instead, as a user trains on their
own car's logs), calibrates on a healthy simulated fleet (from healthy trips alone), then
evaluates every rule; prints each rate with its count and 95 % Clopper–Pearson interval.
``--no-fuel-cut``: every car of the calibration and evaluation fleets has its overrun fuel
cut-off disabled (issue 16's fleet); ``--active-test``: every car's ECU runs an active A/F
test once per trip (``o2diag simulate --active-test``), in the calibration and evaluation
fleets; ``--decision``: how the fuel cut-off rule decides; ``--lag-shape`` and
``--flow-exponent``: every car's sensor is physically another than the fault box's transform
(a lag on λ, two cascaded lags, a lag that depends on the exhaust flow), while the model-based
estimates fit the box's transform (a lag on φ) and the thresholds' must-detect levels assume
it: detection judged on sensors the injector does not make.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--healthy", type=int, default=70, help="healthy trips (aged: half)")
    parser.add_argument("--per-pattern", type=int, default=5,
                        help="trips per pattern and severity (two severities)")
    parser.add_argument("--calibration", type=int, default=20, help="healthy calibration trips")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--no-fuel-cut", action="store_true")
    parser.add_argument("--active-test", default=None,
                        help="AMPLITUDE[:PERIOD[:SWITCHES[:AFTER]]] of an active test")
    parser.add_argument("--decision", default="sequential", choices=("m_of_n", "sequential"))
    parser.add_argument("--lag-shape", type=int, default=None, choices=(0, 1, 2),
                        help="every car's sensor element: 0 a lag on φ (as the fault box "
                             "makes its copies), 1 a lag on λ, 2 two cascaded lags on φ")
    parser.add_argument("--flow-exponent", type=float, default=None,
                        help="every sensor's τ scales with (reference flow / exhaust "
                             "flow)^this (default the simulator's 0.15)")
    parser.add_argument("--train-trips", type=int, default=0,
                        help="train on this many healthy fleet trips instead of map + sweep")
    parser.add_argument("--committee", type=int, default=0,
                        help="train a committee of 4 folds × this many seeds (o2diag train "
                             "--committee)")
    args = parser.parse_args()
    fuel_cut = not args.no_fuel_cut
    car = {k: v for k, v in (("lag_shape", args.lag_shape),
                             ("flow_exponent", args.flow_exponent)) if v is not None}

    def on_car(specs: list[dict]) -> list[dict]:
        """The specs on this benchmark's sensor (the same car for training, calibration and
        the fleet: a user's car has one sensor type)."""
        return [dict(s, car={**(s.get("car") or {}), **car}) for s in specs]
    from o2diag.sim import parse_active_test

    test = None if args.active_test is None else parse_active_test(args.active_test)

    from o2diag.io import write_recording
    from o2diag.jobs import (
        calibrate_fleet,
        evaluate_fleet,
        simulate_spec,
        simulated_specs,
        train_model,
    )
    from o2diag.monitor import MonitorConfig
    from o2diag.sim import simulate

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        if args.train_trips:
            for spec in on_car(simulated_specs(args.train_trips, args.seed + 50, n_aged=0,
                                               per_pattern=0, non_sensor=0, fuel_cut=fuel_cut,
                                               active_test=test)):
                rec, _ = simulate_spec(spec, raster=0.02)
                files.append(write_recording(rec, Path(tmp) / f"{spec['name']}.mf4"))
        for i, cycle in enumerate(() if args.train_trips else ("steady_map", "sweep")):
            path = Path(tmp) / f"{cycle}.mf4"
            write_recording(simulate(cycle, raster=0.01, random_state=args.seed + i), path)
            files.append(path)
        train_model(files, Path(tmp) / "model.o2m", epochs=200, training="closed",
                    committee=args.committee)
        from o2diag.narx import load

        model, meta = load(Path(tmp) / "model.o2m")
    t_train = time.perf_counter() - t0
    cal_specs = on_car(simulated_specs(args.calibration, args.seed + 100, n_aged=0,
                                       per_pattern=0, non_sensor=0, fuel_cut=fuel_cut,
                                       active_test=test))
    t0 = time.perf_counter()
    cal = calibrate_fleet(model, meta, cal_specs, MonitorConfig(decision=args.decision),
                          workers=args.workers)
    t_cal = time.perf_counter() - t0
    specs = on_car(simulated_specs(args.healthy, args.seed + 200, per_pattern=args.per_pattern,
                                   non_sensor=max(2, args.healthy // 14), fuel_cut=fuel_cut,
                                   active_test=test))
    t0 = time.perf_counter()
    result = evaluate_fleet(model, meta, cal, specs, workers=args.workers)
    t_eval = time.perf_counter() - t0
    print(f"train {t_train:.0f} s, calibrate on {len(cal_specs)} trips {t_cal:.0f} s, "
          f"evaluate {len(specs)} trips {t_eval:.0f} s ({t_eval / len(specs):.2f} s per trip); "
          f"the model's held-out closed-loop fit {meta['closed_loop_fit_percent_test']:.1f} %")
    from o2diag.monitor.calibration import budget_line

    print("thresholds:", json.dumps({r: cal.thresholds[r]["values"]
                                     for r in ("active", "transitions", "model")}))
    print(budget_line(cal.data.get("budget")))
    print("held-out healthy calibration trips:", json.dumps(cal.held_out))
    for rule, r in result["rules"].items():
        print(f"\n== rule {rule}{' (default)' if rule == result['default_rule'] else ''}")
        print("trips", r["trips"])
        for name, v in (("false alarms healthy", r["false_alarms"]["healthy"]),
                        ("false alarms aged", r["false_alarms"]["aged"]),
                        ("detected must-detect", r["detection"]["must_detect"]),
                        ("detected must-detect, matured trips",
                         r["detection"]["must_detect_matured"]),
                        ("right pattern, detected must-detect",
                         r["isolation"]["accuracy_must_detect"]),
                        ("right pattern, all detected", r["isolation"]["accuracy"]),
                        ("sensor blamed on non-sensor faults", r["false_isolation_non_sensor"]),
                        ("not evaluated", r["not_evaluated"]),
                        ("matured on denominator trips",
                         r["iumpr"]["matured_among_denominator_trips"])):
            lo, hi = v["interval"]
            print(f"  {name:38s} {v['count']:4d} / {v['n']:4d}  [{lo:.3f}, {hi:.3f}]")
        print("  IUMPR", r["iumpr"]["numerator"], "/", r["iumpr"]["denominator"],
              r["iumpr"]["by_trip_type"])
        print("  per pattern", {p: f"{v['count']}/{v['n']}"
                                for p, v in r["detection"]["per_pattern"].items()})
        print("  confusion", r["isolation"]["confusion"])
        print("  reliability", r["isolation"]["reliability"])
        print("  time to detection", r["time_to_detection_s"])
    if args.out:
        args.out.write_text(json.dumps({"thresholds": cal.thresholds, "held_out": cal.held_out,
                                        "result": result}, indent=1, default=str))


if __name__ == "__main__":
    main()
