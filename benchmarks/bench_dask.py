"""`evaluate --simulate` on a local dask.distributed cluster of 1 worker against 2.

    python benchmarks/bench_dask.py [--model o2diag-demo/model.o2m] [--healthy 20]

The demo's calibrated model (run `o2diag demo` first) judges a simulated fleet of
``--healthy`` healthy trips and the aged, faulty and non-sensor trips in proportion, once on
a LocalCluster with one single-threaded worker process and once with two, each through
``--scheduler`` as a user's cluster would be used, each cluster warmed on a small fleet
first. It prints both wall times, their ratio (the scaling: 2.0 is perfect on two workers)
and whether the two evaluations are identical.

The figures are this machine's; compare the two runs of one session.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _run(model: Path, healthy: int, workers: int) -> tuple[float, dict]:
    from distributed import LocalCluster

    from o2diag.jobs import evaluate_simulated

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        # warm every worker (imports, compiled kernels) on a small fleet first: the timed
        # run compares analysis, not start-up
        evaluate_simulated(model, 2, random_state=99, scheduler=cluster.scheduler_address,
                           n_aged=0, per_pattern=0, non_sensor=0)
        start = time.perf_counter()
        result = evaluate_simulated(model, healthy, random_state=1,
                                    scheduler=cluster.scheduler_address)
        return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("o2diag-demo/model.o2m"))
    parser.add_argument("--healthy", type=int, default=20)
    args = parser.parse_args()
    if not args.model.is_file():
        raise SystemExit(f"{args.model}: no calibrated model; run `o2diag demo` first")
    one, r1 = _run(args.model, args.healthy, 1)
    two, r2 = _run(args.model, args.healthy, 2)
    same = json.dumps(r1, sort_keys=True, default=str) == json.dumps(r2, sort_keys=True,
                                                                      default=str)
    trips = sum(r1["rules"][r1["default_rule"]]["trips"].values())
    print(f"evaluate --simulate {args.healthy} ({trips} trips) on a local dask cluster")
    print(f"  1 worker   {one:7.1f} s")
    print(f"  2 workers  {two:7.1f} s   ratio {one / two:.2f} x")
    print(f"  results identical: {same}")


if __name__ == "__main__":
    main()
