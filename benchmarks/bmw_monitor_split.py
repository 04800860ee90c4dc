"""Issue 17's production-ECU check on the shared BMW log (MHD, 12.7 Hz): the drive cut into
pieces, the monitor calibrated on every other piece (with injected threshold parts), judged on
the others as logged and with each of the six patterns injected at the must-detect severity.

    python benchmarks/bmw_monitor_split.py [--piece 150] [--decision sequential] [--no-inject]
        [--timing crossings] [--carry-over] [-v]

Trains the healthy-sensor model on the whole log with ``examples/bmw_mhd.toml`` (as the user
guide's walk-through), writes the pieces as MF4, calibrates on the odd ones, judges the even
ones. Prints the thresholds, each verdict and the counts.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT.parent / "shared" / "data" / "logs" / "bmw_n55_mhd_2020-02-25_drive_13hz.csv"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--piece", type=float, default=150.0, help="piece length [s]")
    parser.add_argument("--decision", default="sequential", choices=("m_of_n", "sequential"))
    parser.add_argument("--no-inject", action="store_true")
    parser.add_argument("--timing", default="least_squares", choices=("least_squares",
                                                                      "crossings"))
    parser.add_argument("--carry-over", action="store_true",
                        help="diagnose the pieces in driving order with carry-over")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="every verdict's reason and rise share")
    args = parser.parse_args()
    if not LOG.exists():
        raise SystemExit(f"{LOG} is missing (the shared logs sit beside the repository)")

    from o2diag.io import write_recording
    from o2diag.io.channelmap import as_channel_map
    from o2diag.jobs import calibrate_model, diagnose_files, train_model
    from o2diag.jobs.injection import inject_files, must_detect_faults
    from o2diag.jobs.reading import load_trips
    from o2diag.monitor import MonitorConfig
    from o2diag.prep.trips import TripRule

    cmap = as_channel_map(ROOT / "examples" / "bmw_mhd.toml")
    config = MonitorConfig(decision=args.decision, answer_timing=args.timing)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        train_model([LOG], out / "model.o2m", channel_map=cmap)
        parts = load_trips(LOG, cmap, (1 / 12.7,), TripRule(length=args.piece))
        files = [write_recording(rec, out / f"piece{trip.index:02d}.mf4")
                 for trip, (rec,) in parts]
        cal_files, test_files = files[0::2], files[1::2]
        res = calibrate_model(out / "model.o2m", cal_files, output=out / "cal.o2m",
                              config=config, inject=not args.no_inject)
        print(f"{len(files)} pieces of ≤ {args.piece:g} s; calibrated on {len(cal_files)}, "
              f"rule {res['rule']}, decision {args.decision}, "
              f"{'no injection' if args.no_inject else 'with injected parts'}")
        for rule in ("transitions", "model"):
            print(f"  {rule}: {json.dumps(res['thresholds'][rule]['values'])}")
        for note in res["notes"]:
            print("  note:", note)
        for rule in ("transitions", "model", "combined"):
            for note in res["thresholds"][rule].get("notes", []):
                print(f"  {rule}: {note}")
        print("  reference answers:", res["data"].get("transitions"))
        healthy = diagnose_files(out / "cal.o2m", test_files, carry_over=args.carry_over)
        for d in healthy:
            print(f"  {d['name']}: {d['verdict']} — {d['reason']}")
        inj = inject_files(test_files, must_detect_faults(config), out / "inj")
        injected = [out / "inj" / f["file"] for f in inj["files"]]
        if args.carry_over:  # each pattern's pieces in driving order, as one car's trips
            by_index: dict[int, dict[str, Any]] = {}
            for p in sorted({f["pattern"] for f in inj["files"]}):
                mine = [i for i, f in enumerate(inj["files"]) if f["pattern"] == p]
                ds = diagnose_files(out / "cal.o2m", [injected[i] for i in mine],
                                    carry_over=True)
                by_index.update(zip(mine, ds, strict=True))
            faulty = [by_index[i] for i in range(len(injected))]
        else:
            faulty = diagnose_files(out / "cal.o2m", injected)
        by: dict[str, list[tuple[str, str | None]]] = {}
        for d, f in zip(faulty, inj["files"], strict=True):
            by.setdefault(f["pattern"], []).append((d["verdict"], d["pattern"]))
        found = sum(d["verdict"] == "fault" for d in faulty)
        right = sum(d["verdict"] == "fault" and d["pattern"] == f["pattern"]
                    for d, f in zip(faulty, inj["files"], strict=True))
        ok = sum(d["verdict"] == "ok" for d in healthy)
        alarms = sum(d["verdict"] == "fault" for d in healthy)
        print(f"healthy: {ok} ok, {alarms} false alarms of {len(healthy)}; injected: {found} "
              f"of {len(faulty)} found, {right} with the right pattern")
        for p, v in by.items():
            print(f"  {p:20s} {v}")
        if args.verbose:
            for d in (*healthy, *faulty):
                print(f"  {d['name']}: {d['verdict']} {d['pattern']} — {d['reason']}; "
                      f"rise share {json.dumps(d['rise_share'])}")
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
