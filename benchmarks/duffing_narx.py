"""A simulated Duffing oscillator, ARX and NARX side by side (issue 15's benchmark).

Run: ``python3 benchmarks/duffing_narx.py [--seeds N]``.

x'' + 2ζω x' + ω² x + α x³ = u (ζ = 0.1, ω = 1 rad/s, α = 1), sampled at 0.05 s, output noise
0.002. Training: 3000 samples of a band-limited random input; tests: a band-limited random
and a multisine record whose amplitude is 20 % above the training's. Every model simulates the
test records freely from their first measured samples. Printed: the RMS of each, the NARX's
ratio to the best ARX (target ≤ 1/3), its closed loop's spectral radius along the training
data, and whether any run overflowed or diverged (RMS above the output's own spread).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from scipy.signal import butter, sosfilt

from o2diag.ident import ARX
from o2diag.ident.structure import arx_structure_search
from o2diag.narx import NARX


def duffing(u: np.ndarray, dt: float = 0.05, zeta: float = 0.1, omega: float = 1.0,
            alpha: float = 1.0, noise: float = 0.002, seed: int = 0) -> np.ndarray:
    """The oscillator's response to ``u`` (semi-implicit Euler, 4 substeps a sample)."""
    x = v = 0.0
    out = np.empty(u.size)
    for i, ui in enumerate(u):
        for _ in range(4):
            a = ui - 2 * zeta * omega * v - omega ** 2 * x - alpha * x ** 3
            v += a * dt / 4
            x += v * dt / 4
        out[i] = x
    return out + noise * np.random.default_rng(seed).standard_normal(u.size)


def random_input(n: int, amplitude: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return amplitude * sosfilt(butter(4, 0.15, output="sos"), rng.standard_normal(n))


def multisine(n: int, amplitude: float, seed: int, dt: float = 0.05) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = np.linspace(0.02, 0.6, 30)  # Hz, inside the random input's band
    t = dt * np.arange(n)
    x = np.sum(np.sin(2 * np.pi * f[:, None] * t + rng.uniform(0, 2 * np.pi, (f.size, 1))),
               axis=0)
    return amplitude * x / np.std(x) * 0.45


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3,
                        help="NARX restarts (random_state 0 … N−1), the best kept")
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--linear-term", action="store_true",
                        help="a linear neuron in the hidden layer (NARX linear_term)")
    args = parser.parse_args()
    t0 = time.perf_counter()
    u = random_input(3000, 1.0, 0)
    y = duffing(u, seed=1)
    tests = {"random, +20 %": random_input(2000, 1.2, 2), "multisine, +20 %":
             multisine(2000, 1.2 * float(np.std(u)) / 0.45, 3)}
    tests_y = {k: duffing(v, seed=4) for k, v in tests.items()}
    cut = int(0.75 * u.size)
    search = arx_structure_search([u[:cut, None]], [y[:cut]], [u[cut:, None]], [y[cut:]],
                                  na=range(1, 7), nb=range(1, 7), nk=range(0, 3))
    na, nb, nk = search.best_fit
    arx = ARX(na, nb, list(nk)).fit(u[:, None], y)
    diverged = []
    print(f"command: python3 benchmarks/duffing_narx.py --seeds {args.seeds} --epochs "
          f"{args.epochs}" + (" --linear-term" if args.linear_term else ""))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow anywhere fails the benchmark
        models = {}
        for mode in ("open", "closed"):
            # the best of --seeds restarts, chosen on the training record only
            models[f"NARX 4/4 8, {mode} loop"] = NARX(
                4, 4, (8,), epochs=args.epochs, restarts=args.seeds, training=mode,
                closed_loop_epochs=30, linear_term=args.linear_term).fit(u[:, None], y)
        for name, ut in tests.items():
            yt = tests_y[name]
            arx_sim = np.asarray(arx.simulate(ut[:, None], yt, initial="estimate"))
            arx_rms = float(np.sqrt(np.mean((arx_sim - yt) ** 2)))
            print(f"{name}: output std {np.std(yt):.4f}")
            print(f"  ARX({na}, {nb}, {nk[0]})              RMS {arx_rms:.4f}")
            for mname, m in models.items():
                sim = m.simulate(ut[:, None], yt[:m.max_lag_])
                rms = float(np.sqrt(np.mean((sim - yt) ** 2)))
                if not np.isfinite(rms) or rms > np.std(yt):
                    diverged.append(f"{mname} on {name}")
                rho = m.closed_loop_stability_
                print(f"  {mname:24s} RMS {rms:.4f} = {rms / arx_rms:.2f} × ARX "
                      f"(target ≤ 0.33); spectral radius p99 {rho['p99']:.3f}")
    print(f"diverged: {diverged or 'none'}; no overflow warning; "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
