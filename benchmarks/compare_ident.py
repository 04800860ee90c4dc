"""o2diag's linear identification against independent Python implementations.

Run in a separate benchmark environment (these packages are never o2diag dependencies):

    python3 -m venv /tmp/bench && . /tmp/bench/bin/activate
    python3 -m pip install . nfoursid==1.0.2 sippy-unipi==1.0.1 control==0.10.2
    python3 benchmarks/compare_ident.py

Same data for all: a known 2-state, 2-input system (20,000 samples, high SNR) whose poles are
known. Printed per implementation: time, largest pole error, one-step prediction fit % and the
time ratio against o2diag (> 1: o2diag faster). A package that is missing is reported as such.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from o2diag.ident import ARX, N4SID, fit_percent


def _system(n: int = 20000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = np.array([[0.8, 0.3], [-0.3, 0.8]])
    b = np.array([[1.0, 0.2], [0.5, -0.4]])
    c = np.array([[1.0, 0.5]])
    u = rng.standard_normal((n, 2))
    x = np.zeros(2)
    y = np.zeros(n)
    for t in range(n):
        y[t] = (c @ x)[0] + 1e-3 * rng.standard_normal()
        x = a @ x + b @ u[t]
    return u, y, np.sort_complex(np.linalg.eigvals(a))


def _pole_error(poles: np.ndarray, true: np.ndarray) -> float:
    return float(np.max(np.abs(np.sort_complex(np.asarray(poles, complex)) - true)))


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    u, y, true = _system()
    rows = []
    ours, t_ours = _timed(lambda: N4SID(2).fit(u, y))
    rows.append(("o2diag N4SID (PO-MOESP)", t_ours, _pole_error(ours.poles_, true),
                 fit_percent(y, ours.predict(u, y, 1))))
    ssarx, t_ssarx = _timed(lambda: N4SID(2, method="ssarx").fit(u, y))
    rows.append(("o2diag N4SID (SSARX)", t_ssarx, _pole_error(ssarx.poles_, true),
                 fit_percent(y, ssarx.predict(u, y, 1))))
    try:
        import pandas as pd
        from nfoursid.nfoursid import NFourSID

        def run_nfoursid() -> Any:
            frame = pd.DataFrame({"u0": u[:, 0], "u1": u[:, 1], "y": y})
            model = NFourSID(frame, output_columns=["y"], input_columns=["u0", "u1"],
                             num_block_rows=10)
            model.subspace_identification()
            return model.system_identification(rank=2)[0]

        ss, t = _timed(run_nfoursid)
        rows.append(("nfoursid 1.0.2", t, _pole_error(np.linalg.eigvals(ss.a), true), np.nan))
    except ImportError:
        rows.append(("nfoursid (not installed)", np.nan, np.nan, np.nan))
    try:
        from sippy_unipi import system_identification

        sys_id, t = _timed(lambda: system_identification(y[None, :], u.T, "N4SID",
                                                         SS_fixed_order=2))
        rows.append(("sippy-unipi N4SID", t, _pole_error(np.linalg.eigvals(sys_id.A), true),
                     np.nan))
        arx_s, t_arx_s = _timed(lambda: system_identification(y, u.T, "ARX",
                                                              ARX_orders=[[2], [[2, 2]], [[1, 1]]]))
    except ImportError:
        rows.append(("sippy-unipi (not installed)", np.nan, np.nan, np.nan))
        arx_s = None
    try:
        import control

        def run_era() -> Any:
            markov = control.markov(y[None, :], u.T, 20)  # Markov parameters by least squares
            out = control.eigensys_realization(markov, 2, dt=True)
            return out[0] if isinstance(out, tuple) else out

        era, t = _timed(run_era)
        rows.append(("python-control markov + ERA", t, _pole_error(control.poles(era), true),
                     np.nan))
    except ImportError:
        rows.append(("python-control (not installed)", np.nan, np.nan, np.nan))
    except Exception as exc:  # API differences between versions
        rows.append((f"python-control ERA (failed: {type(exc).__name__})", np.nan, np.nan,
                     np.nan))
    print("command: python3 benchmarks/compare_ident.py")
    print(f"{'implementation':34s} {'time [s]':>9s} {'pole error':>11s} {'fit 1-step %':>13s}"
          f" {'time / o2diag':>14s}")
    for name, t, err, fit in rows:
        print(f"{name:34s} {t:9.3f} {err:11.2e} {fit:13.2f} {t / t_ours:14.1f}")
    arx, t_arx = _timed(lambda: ARX(2, 2, 1).fit(u, y))
    print(f"\nARX(2, 2, 1): o2diag {t_arx:.3f} s, poles error "
          f"{_pole_error(arx.poles_, true):.2e}")
    if arx_s is not None:
        theta_s = np.r_[np.asarray(arx_s.DENOMINATOR[0][0])[1:3]]
        print(f"ARX(2, 2, 1): sippy-unipi {t_arx_s:.3f} s (ratio {t_arx_s / t_arx:.1f}), "
              f"a1, a2 = {theta_s}, o2diag a1, a2 = {arx.a_[1:]}")


if __name__ == "__main__":
    main()
