"""Simulator speed: simulated seconds per wall-clock second for a warm WLTC.

Run: ``python3 benchmarks/bench_simulate.py``. Compiled code is cached on disk after the first
call (numba ``cache=True``); the first call is timed separately. The ratio is against real time
(the trip's own duration), measured in this run.
"""

from __future__ import annotations

import statistics
import time

from o2diag.sim import simulate
from o2diag.sim.summary import summarize_trip


def main() -> None:
    t0 = time.perf_counter()
    simulate("steady_map")
    first = time.perf_counter() - t0
    runs = []
    for seed in range(5):
        t0 = time.perf_counter()
        rec = simulate("wltc", random_state=seed)
        runs.append(time.perf_counter() - t0)
    best, median = min(runs), statistics.median(runs)
    duration = summarize_trip(rec).duration
    print("command: python3 benchmarks/bench_simulate.py")
    print(f"first call (compile or load cache): {first:.2f} s")
    print(f"warm WLTC ({duration:.0f} s, dt 5 ms, raster 10 ms): best {best:.3f} s, "
          f"median {median:.3f} s")
    print(f"simulated seconds per wall-clock second: {duration / median:,.0f} (median), "
          f"{duration / best:,.0f} (best)")


if __name__ == "__main__":
    main()
