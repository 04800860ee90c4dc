"""Issue 17's transfer check: the monitor judged outside the simulator's own car and logger.

    python benchmarks/monitor_transfer.py [--rasters 0.02,0.05,0.08] [--cars 2]
        [--calibration 8] [--healthy 10] [--aged 5] [--timing least_squares|crossings]
        [--workers 2] [--seed 5] [--train-trips N] [--active-test 0.03:1.6:10]
        [--out result.json] [-v]

For each logging raster, ``--cars`` cars are drawn (:func:`o2diag.jobs.fleet.varied_car`:
exhaust and mixing volumes, combustion delay, the sensor's nominal τ 0.05–0.15 s, the lean
clamp λ 1.38–16; λ refreshed every frame or every second one, quantized or not, the cut-off
flag 0–0.3 s late with jitter). Per car the monitor is calibrated from that car's healthy trips
alone plus injected must-detect and worst-acceptable copies of them (``calibrate --inject``),
with the profile's τ_nom set to the car's sensor, and judged on new healthy,
aged-within-specification and faulty trips of the same car (the six patterns at
ΔT 0.1/0.2/0.3/0.45 s, k 2/3/4.5). By default one healthy-sensor model (trained on the
default car's map and sweep, as ``o2diag demo``) serves every car, and the fuel cut-off
answers decide. ``--train-trips N``: each car gets its own
model, trained on N more healthy trips of that car as its logger recorded them (as a user
trains on their own car's logs), so the model-based estimates take part where that model
follows λ. ``--active-test``: every car's ECU also runs an active A/F test once per trip
(``o2diag simulate --active-test``), in the calibration and the test trips.

Prints per raster: false alarms on healthy and aged trips, detection of must-detect trips
(ΔT ≥ 0.3 s, k ≥ 3) among those with ≥ 2 evaluable answers per direction, the right
pattern, decisions on IUMPR-denominator trips, and per severity the share found (the smallest
ΔT and k found with 90 % probability). ``-v``: every must-detect trip missed or named wrong
and every false alarm, with its car's sensor and the verdict's reason. Per car, the answers a
trip needs before a must-detect part fails on each direction and statistic (the calibration's
note). With ``--seed 7 --cars 4 --healthy 25 --aged 13``, 42 of 45 must-detect trips are
found at 50 and at 80 ms, one short of 95 %:
- the 50 ms car with a lag on λ and a λ 2 clamp needs 20 / 55 rich-to-lean answers for k.
  Its element lags λ, which the overrun drives from 1 toward 30, and the clamp comes within
  the first few per cent of that step: over 41 answers a rich-to-lean k 4.5 reads 0.03 s of
  ΔT and 0.30 of f above the healthy trips' medians (an aged part in specification 0.03 s
  and 0.03), while the injected k 3 copies, a lag on φ, read f 1.52 against its 1.22;
- the 80 ms car, λ refreshed every 160 ms, never closes lean-to-rich ΔT or rich-to-lean k:
  its worst-acceptable copies read as much as its must-detect ones.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

DELAYS = (0.1, 0.2, 0.3, 0.45)
FACTORS = (2.0, 3.0, 4.5)


def _calibration_task(spec: dict[str, Any], model: Any, meta: dict[str, Any],
                      config: Any) -> tuple[Any, list[Any]]:
    from o2diag.jobs import simulate_spec
    from o2diag.jobs.injection import injected_copy, threshold_parts
    from o2diag.jobs.reading import analyse_recording

    rec, _ = simulate_spec(spec)
    healthy = analyse_recording(spec["name"], rec, model, meta, config)
    injected = [analyse_recording(f"{spec['name']} + {label}", copy, model, meta, config)
                for copy, label in (injected_copy(rec, f, config)
                                    for f in threshold_parts(config))]
    return healthy, injected


def _answers(analysis: Any) -> dict[str, int]:
    """Evaluable answers per direction: to fuel cut-offs and to an active test's steps."""
    out = {"rich_to_lean": 0, "lean_to_rich": 0}
    for t in [*analysis.transitions, *analysis.active]:
        if t.evaluable:
            out[t.direction] += 1
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rasters", default="0.02,0.05,0.08")
    parser.add_argument("--cars", type=int, default=2, help="cars per raster")
    parser.add_argument("--calibration", type=int, default=8, help="healthy trips per car")
    parser.add_argument("--healthy", type=int, default=10, help="healthy test trips per car")
    parser.add_argument("--aged", type=int, default=5, help="aged test trips per car")
    parser.add_argument("--timing", default="least_squares",
                        choices=("least_squares", "crossings"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--train-trips", type=int, default=0,
                        help="train a model per car on this many of its healthy trips")
    parser.add_argument("--active-test", default=None,
                        help="AMPLITUDE[:PERIOD[:SWITCHES[:AFTER]]] of an active test")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="every miss, wrong pattern and false alarm with its reason")
    args = parser.parse_args()

    from o2diag._parallel import map_tasks
    from o2diag.conventions import DELAY_PATTERNS
    from o2diag.io import write_recording
    from o2diag.jobs import simulate_spec, simulated_specs, train_model
    from o2diag.jobs.fleet import analyse_spec, varied_car
    from o2diag.monitor import MonitorConfig
    from o2diag.monitor.calibration import calibrate
    from o2diag.monitor.diagnose import diagnose
    from o2diag.narx import load
    from o2diag.sim import parse_active_test, simulate

    test = None if args.active_test is None else parse_active_test(args.active_test)

    def trained(car: dict[str, Any] | None, seed: int) -> tuple[Any, dict[str, Any]]:
        with tempfile.TemporaryDirectory() as tmp:
            files = []
            if car is None:
                for i, cycle in enumerate(("steady_map", "sweep")):
                    path = Path(tmp) / f"{cycle}.mf4"
                    write_recording(simulate(cycle, raster=0.01, random_state=seed + i), path)
                    files.append(path)
            else:
                for spec in simulated_specs(args.train_trips, seed, n_aged=0, per_pattern=0,
                                            non_sensor=0, car=car, active_test=test):
                    rec, _ = simulate_spec(spec)
                    files.append(write_recording(rec, Path(tmp) / f"{spec['name']}.mf4"))
            train_model(files, Path(tmp) / "model.o2m", epochs=200, training="closed")
            return load(Path(tmp) / "model.o2m")

    t_start = time.perf_counter()
    if not args.train_trips:
        model, meta = trained(None, args.seed)
        print(f"model trained in {time.perf_counter() - t_start:.0f} s; answer timing "
              f"{args.timing}")
    summary: dict[str, Any] = {}
    for raster in (float(r) for r in args.rasters.split(",")):
        rows: list[dict[str, Any]] = []
        cars: dict[int, dict[str, Any]] = {}
        for c in range(args.cars):
            car = varied_car(args.seed * 1000 + round(raster * 1000) * 10 + c, raster)
            cars[c] = car
            config = MonitorConfig(tau_nominal=car["car"]["tau_nominal"],
                                   answer_timing=args.timing)
            if args.train_trips:
                t_car = time.perf_counter()
                model, meta = trained(car, args.seed + 300 + c)
                print(f"  raster {raster:g} car {c}: model trained on {args.train_trips} "
                      f"trips in {time.perf_counter() - t_car:.0f} s, held-out fit "
                      f"{meta['closed_loop_fit_percent_test']:.1f} %")
            cal_specs = simulated_specs(args.calibration, args.seed + 100 + c, n_aged=0,
                                        per_pattern=0, non_sensor=0, car=car,
                                        active_test=test)
            done = map_tasks(_calibration_task, cal_specs, (model, meta, config), args.workers)
            healthy = [h for h, _ in done]
            injected = [a for _, inj in done for a in inj]
            try:
                cal = calibrate(healthy, config, faulty=injected,
                                model_fit=meta.get("closed_loop_fit_percent_test"))
            except Exception as exc:  # a car the monitor cannot calibrate is a result too
                print(f"  raster {raster:g} car {c}: calibration failed: {exc}")
                continue
            specs = simulated_specs(args.healthy, args.seed + 200 + c, n_aged=args.aged,
                                    per_pattern=1, non_sensor=0,
                                    severities={"delay": DELAYS, "slow": FACTORS}, car=car,
                                    active_test=test)
            for analysis, label in map_tasks(analyse_spec, specs, (model, meta, config),
                                             args.workers):
                d = diagnose(analysis, cal)
                by_share = any(v.get("source") == "asymmetry"
                               for v in d["directions"].values())
                rows.append({"car": c, "fault": label.fault, "severity": label.severity,
                             "lag_shape": int(car["car"].get("lag_shape", 0)),
                             "aged": label.aged, "verdict": d["verdict"],
                             "pattern": d["pattern"], "answers": _answers(analysis),
                             "denominator": bool(analysis.iumpr.get("denominator")),
                             "rise_share": ("decided" if by_share else "named"
                                            if "by the rise share" in d["reason"] else None),
                             "reason": d["reason"]})
            print(f"  raster {raster:g} car {c}: {json.dumps(car)}")
            share_note = [n for n in cal.thresholds["combined"]["notes"] if "rise-share" in n]
            mine = [r for r in rows if r["car"] == c]
            print(f"    {share_note[0] if share_note else 'no rise-share test'}; it decided "
                  f"{sum(r['rise_share'] == 'decided' for r in mine)} and named "
                  f"{sum(r['rise_share'] == 'named' for r in mine)} of {len(mine)} trips")
            needed = [n for n in cal.thresholds["transitions"]["notes"]
                      if n.startswith("answers a trip needs")]
            if needed:  # why a trip with few answers stays undecided on this car
                print(f"    {needed[0]}")
        healthy_rows = [r for r in rows if r["fault"] is None and not r["aged"]]
        aged_rows = [r for r in rows if r["fault"] is None and r["aged"]]

        def must_detect(r: dict[str, Any]) -> bool:
            if r["fault"] is None:
                return False
            return r["severity"] >= (0.3 if r["fault"] in DELAY_PATTERNS else 3.0) - 1e-9

        md = [r for r in rows if must_detect(r) and min(r["answers"].values()) >= 2]
        found = [r for r in md if r["verdict"] == "fault"]
        right = [r for r in found if r["pattern"] == r["fault"]]
        denom = [r for r in rows if r["denominator"]]
        decided = [r for r in denom if r["verdict"] in ("ok", "fault")]
        curve: dict[str, dict[str, str]] = {}
        for kind, sevs in (("delay", DELAYS), ("slow", FACTORS)):
            for s in sevs:
                sel = [r for r in rows if r["fault"] and abs(r["severity"] - s) < 1e-9
                       and (r["fault"] in DELAY_PATTERNS) == (kind == "delay")]
                hit = sum(r["verdict"] == "fault" for r in sel)
                curve.setdefault(kind, {})[f"{s:g}"] = f"{hit}/{len(sel)}"
        fa_h = sum(r["verdict"] == "fault" for r in healthy_rows)
        fa_a = sum(r["verdict"] == "fault" for r in aged_rows)
        print(f"raster {raster:g} s: false alarms {fa_h}/{len(healthy_rows)} healthy, "
              f"{fa_a}/{len(aged_rows)} aged; must-detect with ≥ 2 answers per direction "
              f"found {len(found)}/{len(md)}, right pattern {len(right)}/{len(found)}; "
              f"decided {len(decided)}/{len(denom)} denominator trips")
        print(f"  found per severity: {json.dumps(curve)}")
        lagging = [r for r in md if r["fault"] == "rich_to_lean_slow" and r["lag_shape"] == 1]
        if lagging:  # a sensor lagging λ, whose rich-to-lean answer the lean clamp cuts short
            print(f"  rich-to-lean slow on sensors lagging λ: found "
                  f"{sum(r['verdict'] == 'fault' for r in lagging)}/{len(lagging)}")
        if args.verbose:
            wrong = [r for r in md if r["verdict"] != "fault" or r["pattern"] != r["fault"]]
            alarms = [r for r in healthy_rows + aged_rows if r["verdict"] == "fault"]
            for r in wrong + alarms:
                sensor = cars[r["car"]]["car"]
                what = r["fault"] or ("aged" if r["aged"] else "healthy")
                print(f"    car {r['car']} (τ_nom {sensor['tau_nominal']:g} s, lag shape "
                      f"{sensor['lag_shape']}, clamp λ {sensor['lean_limit']:g}, ramp "
                      f"{sensor['fuel_cut_ramp']:g} s) {what} {r['severity'] or ''}: "
                      f"{r['verdict']} {r['pattern']} — {str(r['reason'])[:160]}")
        summary[f"{raster:g}"] = {"rows": rows, "curve": curve}
    print(f"{time.perf_counter() - t_start:.0f} s")
    if args.out:
        args.out.write_text(json.dumps(summary, indent=1, default=str))


if __name__ == "__main__":
    main()
