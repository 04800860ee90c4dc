"""An active test's plan against simulation (issue 35): calibrate the ``active`` rule on
healthy DFCO-off trips that hold a test, plan the shortest test that finds every must-detect
pattern with 95 % probability (``o2diag plan``), then let the simulator's ECU run the planned
test on fresh trips and count what the monitor finds. Simulated throughout: a hypothesis.

    python benchmarks/active_plan.py [--calibration 20] [--per-pattern 10] [--healthy 40]
        [--test 0.03:1.6:10] [--seed 3] [--workers 2]

Prints the plan, then per pattern the predicted and measured detection with its 95 %
Clopper–Pearson interval, the false alarms on healthy and aged trips with the planned test,
and the right-pattern share, for the ``active`` rule alone and the default ``combined`` one.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", type=int, default=20)
    parser.add_argument("--per-pattern", type=int, default=10)
    parser.add_argument("--healthy", type=int, default=40)
    parser.add_argument("--test", default="0.03:1.6:10", help="the calibration trips' test")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fuel-cut", action="store_true", help="cars with DFCO on")
    args = parser.parse_args()

    from o2diag._parallel import map_tasks
    from o2diag.jobs import training_data
    from o2diag.jobs.fleet import analyse_spec, simulated_specs
    from o2diag.monitor import MonitorConfig, diagnose
    from o2diag.monitor.calibration import budget_line, calibrate
    from o2diag.monitor.plan import plan_active_test
    from o2diag.monitor.stats import rate
    from o2diag.narx import NARX
    from o2diag.sim import parse_active_test, simulate

    t0 = time.perf_counter()
    rec = simulate("nedc", raster=0.1, random_state=args.seed)
    inputs = ["air_mass", "fuel_mass", "lambda_controller"]
    us, ys, ranges = training_data([rec], inputs, "lambda_sensor", 3.0)
    model = NARX(3, 3, (4,), epochs=10, random_state=0).fit(us, ys)
    # the active rule needs no model; this one's fit is recorded low, so the model rule abstains
    meta = {"raster": 0.1, "inputs": inputs, "output": "lambda_sensor",
            "training_ranges": ranges, "closed_loop_fit_percent_test": 0.0}
    config = MonitorConfig()
    test = parse_active_test(args.test)
    cal_specs = simulated_specs(args.calibration, args.seed + 100, n_aged=0, per_pattern=0,
                                non_sensor=0, fuel_cut=args.fuel_cut, active_test=test)
    done = map_tasks(analyse_spec, cal_specs, (model, meta, config), args.workers)
    cal = calibrate([a for a, _ in done], config, model_fit=0.0)
    print(budget_line(cal.data["budget"]))
    plan = plan_active_test(cal, raster=0.01)
    print("plan:", json.dumps({k: v for k, v in plan.items() if k != "candidates"}))
    planned = {"amplitude": plan["amplitude"], "period": plan["period_s"],
               "switches": plan["switches"]}
    specs = simulated_specs(args.healthy, args.seed + 200, per_pattern=args.per_pattern,
                            severities={"delay": (0.3,), "slow": (3.0,)}, non_sensor=0,
                            fuel_cut=args.fuel_cut, active_test=planned)
    done = map_tasks(analyse_spec, specs, (model, meta, config), args.workers)
    for rule in ("active", "combined"):
        found: Counter[str] = Counter()
        right: Counter[str] = Counter()
        total: Counter[str] = Counter()
        undecided: Counter[str] = Counter()
        for (a, _), spec in zip(done, specs, strict=True):
            kind = spec.get("fault") or ("aged" if spec.get("aged") else "healthy")
            d = diagnose(a, cal, rule)
            total[kind] += 1
            found[kind] += d["verdict"] == "fault"
            right[kind] += d["pattern"] == kind
            undecided[kind] += d["verdict"] == "not_evaluated"
        print(f"\n== rule {rule}")
        for kind in total:
            r = rate(found[kind], total[kind])
            lo, hi = r["interval"]
            what = "false alarms" if kind in ("healthy", "aged") else \
                f"found (predicted {plan['detect_probability']:.2f})"
            print(f"  {kind:20s} {what:26s} {found[kind]:3d} / {total[kind]:3d} "
                  f"[{lo:.3f}, {hi:.3f}]  right pattern {right[kind]:3d}  "
                  f"not evaluated {undecided[kind]:3d}")
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
