"""Each stage of `diagnose` timed, with its real-time factor, on real logs and simulated trips.

    python benchmarks/bench_pipeline.py [--demo o2diag-demo] [--workers 1] [--epochs 60]

For the shared BMW MHD and Audi MED17 DS1 logs (../shared/data/logs, skipped where absent) it
trains a model on the log (`--epochs`, closed loop), calibrates it on the log cut into 300 s
pieces, then diagnoses the log; for a demo workdir (`o2diag demo`, its calibrated model and
its WLTC trips at 10 ms) it diagnoses the trips. Per stage it prints the wall time summed over
the trips and the real-time factor (logged seconds / wall seconds of that stage): reading and
resampling, the fuel cut-off answers, the model's closed-loop residuals, the model-based
estimates, the decision; then the whole diagnosis (imports excluded, warm) and the report of
the demo workdir. Training and calibration are not timed: they are set-up.

The figures are this machine's; compare stages with each other, or runs in one session.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT.parent / "shared" / "data" / "logs"
STAGES = ("reading", "answers", "residuals", "estimation", "decision")
REAL_LOGS = {
    "BMW N55 MHD 12.7 Hz": ("bmw_n55_mhd_2020-02-25_drive_13hz.csv", "bmw_mhd.toml"),
    "Audi MED17 DS1 90 Hz": ("audi_rs3_med17_ds1_2023-05-19_90hz.csv", "audi_med17_ds1.toml"),
}


def _duration(result: dict) -> float:
    """The trip's logged seconds."""
    if result.get("trip_start_s") is not None and result.get("trip_end_s") is not None:
        return float(result["trip_end_s"]) - float(result["trip_start_s"])
    return float(((result.get("iumpr") or {}).get("conditions") or {}).get("duration_s", 0.0))


def _table(name: str, results: list[dict], wall: float) -> None:
    logged = sum(_duration(r) for r in results)
    print(f"\n{name}: {len(results)} trips, {logged:.0f} s logged, diagnosis {wall:.2f} s "
          f"wall ({logged / wall:,.0f} x real time)")
    for stage in STAGES:
        seconds = sum(r["timings"].get(stage, 0.0) for r in results)
        factor = f"{logged / seconds:>12,.0f} x" if seconds > 0 else "            -"
        print(f"  {stage:<11} {seconds:8.3f} s  {factor}")


def _real_log(name: str, log: Path, cmap: Path, epochs: int, workers: int | None,
              work: Path) -> None:
    from o2diag.exceptions import ParameterError
    from o2diag.jobs import calibrate_model, diagnose_files, train_model

    model = work / f"{log.stem}.o2m"
    train_model([log], model, channel_map=cmap, epochs=epochs)
    for piece in (300.0, 120.0, 60.0):  # a short log: shorter pieces to calibrate on
        try:
            calibrate_model(model, [log], trip_length=piece)
            break
        except ParameterError:
            continue
    else:
        _analysis_only(name, log, model)
        return
    diagnose_files(model, [log], workers=workers)  # warm: compiled code and caches
    start = time.perf_counter()
    results = diagnose_files(model, [log], workers=workers)
    _table(name, results, time.perf_counter() - start)


def _analysis_only(name: str, log: Path, model_path: Path) -> None:
    """The analysis stages of a log on which the monitor cannot be calibrated (no decision)."""
    from o2diag.jobs import resolve_channel_map
    from o2diag.jobs.reading import analyse_file
    from o2diag.monitor import MonitorConfig
    from o2diag.narx import load

    model, meta = load(model_path)
    cmap, _ = resolve_channel_map(meta, None, model_path)
    analyse_file(log, model, meta, MonitorConfig(), cmap)  # warm
    start = time.perf_counter()
    analyses = analyse_file(log, model, meta, MonitorConfig(), cmap)
    wall = time.perf_counter() - start
    results = [{"trip_start_s": 0.0, "trip_end_s": a.duration, "timings": a.timings}
               for a in analyses]
    _table(f"{name} (not calibratable on itself: analysis only)", results, wall)


def _demo(workdir: Path, workers: int | None) -> None:
    from o2diag.jobs import diagnose_files
    from o2diag.jobs.report import write_report

    trips = sorted(workdir.glob("wltc_*.mf4"))
    diagnose_files(workdir / "model.o2m", trips[:1], workers=1)  # warm
    start = time.perf_counter()
    results = diagnose_files(workdir / "model.o2m", trips, workers=workers)
    _table(f"demo WLTC trips ({workdir})", results, time.perf_counter() - start)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_report(workdir, Path(tmp) / "report.html")
        print(f"  report      {time.perf_counter() - start:8.3f} s  (the demo workdir)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo", type=Path, default=Path("o2diag-demo"),
                        help="a demo workdir (skipped where it has no calibrated model)")
    parser.add_argument("--workers", type=int, default=1,
                        help="local worker processes for the analyses (1: this process)")
    parser.add_argument("--epochs", type=int, default=60, help="training epochs per log")
    args = parser.parse_args()
    workers = None if args.workers == 1 else args.workers
    with tempfile.TemporaryDirectory() as tmp:
        for name, (log, cmap) in REAL_LOGS.items():
            if (LOGS / log).exists():
                _real_log(name, LOGS / log, ROOT / "examples" / cmap, args.epochs, workers,
                          Path(tmp))
            else:
                print(f"\n{name}: {LOGS / log} absent, skipped")
    if (args.demo / "model.o2m").exists():
        _demo(args.demo, workers)
    else:
        print(f"\nno demo workdir at {args.demo} (run `o2diag demo`), skipped")


if __name__ == "__main__":
    main()
