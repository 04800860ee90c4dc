"""NARX speed on the thesis's Model 28 (5 inputs, delays 5/5, hidden 8-8).

Run: ``python3 benchmarks/bench_narx.py``. Printed as ratios against baselines measured in the
same run: closed-loop simulation in samples per second (target ≥ 1 million on one core); one LM
epoch on 50,000 samples against forming JᵀJ alone with NumPy (target ≤ 2 ×).
"""

from __future__ import annotations

import time

import numpy as np

from o2diag.narx import NARX
from o2diag.narx.trainers import train


def main() -> None:
    rng = np.random.default_rng(0)
    n = 50_000
    u = rng.uniform(-1, 1, (n, 5))
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.7 * y[t - 1] + 0.2 * np.tanh(u[t - 1] @ np.array([1.0, 0.5, -0.3, 0.2, 0.1]))
    model = NARX(5, 5, (8, 8), epochs=2).fit(u, y)
    model.simulate(u[:1000], y[:5])  # compile or load the cached kernel
    t0 = time.perf_counter()
    long_u = np.tile(u, (20, 1))  # 1 million samples
    model.simulate(long_u, y[:5])
    sim_time = time.perf_counter() - t0
    scaled = model._scale([(u, y)])
    phi, target = model._regressors(scaled)[0]
    net = model.network_
    theta = model.theta_
    t0 = time.perf_counter()
    _, jac = net.jacobian(theta, phi)
    jj = jac.T @ jac
    floor = time.perf_counter() - t0
    t0 = time.perf_counter()
    jac_only = jac.T @ jac  # the floor's own matrix product, for the ratio's denominator
    jtj = time.perf_counter() - t0
    t0 = time.perf_counter()
    train("lm", theta, net.forward, net.jacobian, phi, target, None, None, epochs=1)
    epoch = time.perf_counter() - t0
    print("command: python3 benchmarks/bench_narx.py")
    print(f"Model 28: {net.n_parameters} weights, {phi.shape[0]} rows")
    print(f"closed-loop simulation: {long_u.shape[0] / sim_time / 1e6:.2f} million samples/s "
          f"(target ≥ 1)")
    print(f"one LM epoch: {epoch:.3f} s; JᵀJ alone (NumPy): {jtj:.3f} s; Jacobian + JᵀJ: "
          f"{floor:.3f} s; LM epoch / JᵀJ = {epoch / jtj:.1f} ×, LM epoch / (J + JᵀJ) = "
          f"{epoch / floor:.2f} ×")
    del jj, jac_only


if __name__ == "__main__":
    main()
