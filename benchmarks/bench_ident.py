"""Linear identification speed at the issue's sizes (targets: structure search < 10 s,
N4SID order 10 < 5 s on 2 cores).

Run: ``python3 benchmarks/bench_ident.py``. Data: a 5-input system with noise, 50,000 samples.
The baseline measured in the same run is one plain ARX(10, 10, 0) fit (NumPy least squares on
the full regression): the structure search's time is printed as a ratio to it, i.e. how many
single fits it costs for its 1,100 candidates. Comparisons with independent implementations
(nfoursid, sippy-unipi, python-control) belong in a separate benchmark environment and are not
installed here.
"""

from __future__ import annotations

import time

import numpy as np

from o2diag.ident import ARX, N4SID, arx_structure_search, fit_percent


def _data(n: int = 50_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 5))
    a = [1.0, -1.6, 0.8, -0.1]
    y = np.zeros(n)
    for j in range(5):
        b = np.r_[np.zeros(j % 3 + 1), 0.5 / (j + 1), 0.2]
        y += lfilter(b, a, u[:, j])
    return u, y + 0.05 * rng.standard_normal(n)


def main() -> None:
    u, y = _data()
    half = y.size // 2
    t0 = time.perf_counter()
    ARX(10, 10, 0).fit(u, y)
    base = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = arx_structure_search(u[:half], y[:half], u[half:], y[half:], na=range(1, 11),
                               nb=range(1, 11), nk=range(0, 11))
    search = time.perf_counter() - t0
    t0 = time.perf_counter()
    ss = N4SID(10).fit(u, y)
    n4 = time.perf_counter() - t0
    print("command: python3 benchmarks/bench_ident.py")
    print(f"one ARX(10,10,0) fit, 5 inputs, 50k samples (baseline): {base:.3f} s")
    print(f"structure search na, nb 1..10, nk 0..10 ({len(res.structures)} candidates): "
          f"{search:.2f} s = {search / base:.1f} × baseline (target < 10 s); "
          f"picks fit {res.best_fit}, AIC {res.best_aic}, MDL {res.best_mdl}")
    print(f"N4SID order 10, 50k samples: {n4:.2f} s (target < 5 s), simulation fit "
          f"{fit_percent(y, ss.simulate(u)):.1f} %")


if __name__ == "__main__":
    main()
