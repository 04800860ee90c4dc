"""Reading a 1-hour, 15-channel, 100 Hz MF4 and resampling it onto 0.1 s (target < 2 s).

Run: ``python3 benchmarks/bench_read_resample.py``. The file is generated in a temporary
folder (two rasters: 12 channels at 100 Hz, 3 at 10 Hz, as ECU measurements mix them). The
baseline measured in the same run is asammdf's own read of every channel (no resampling), so
the ratio shows what mapping, checks and anti-aliased resampling cost on top.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _make(path: Path) -> None:
    from asammdf import MDF, Signal

    rng = np.random.default_rng(0)
    fast = np.arange(0, 3600.0, 0.01)
    slow = np.arange(0, 3600.0, 0.1)
    with MDF(version="4.10") as mdf:
        mdf.append([Signal(np.cumsum(rng.standard_normal(fast.size)), fast, name=f"fast{i}",
                           unit="-") for i in range(12)])
        mdf.append([Signal(np.cumsum(rng.standard_normal(slow.size)), slow, name=f"slow{i}",
                           unit="-") for i in range(3)])
        mdf.save(path, overwrite=True)


def main() -> None:
    from asammdf import MDF

    from o2diag.io import load_measurement

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "hour.mf4"
        _make(path)
        load_measurement(path, raster=0.1)  # warm imports
        t0 = time.perf_counter()
        with MDF(str(path)) as mdf:
            for gi, group in enumerate(mdf.groups):
                master = mdf.masters_db.get(gi)
                mdf.select([(c.name, gi, ci) for ci, c in enumerate(group.channels)
                            if ci != master])
        base = time.perf_counter() - t0
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            rec = load_measurement(path, raster=0.1)
            runs.append(time.perf_counter() - t0)
    best = min(runs)
    print("command: python3 benchmarks/bench_read_resample.py")
    print(f"file: 1 h, 12 channels at 100 Hz + 3 at 10 Hz → {rec!r}")
    print(f"asammdf read only (baseline): {base:.3f} s")
    print(f"o2diag load_measurement (read, checks, anti-aliased resampling): best {best:.3f} s "
          f"(ratio {best / base:.1f} × baseline; target < 2 s)")


if __name__ == "__main__":
    main()
