"""A Duffing oscillator at the Silverbox benchmark's rates, and the NARX of issue 15 on it.

Run: ``python3 benchmarks/silverbox_like_narx.py [--margins 0.1,none] [--modes open,closed]``.

The Silverbox (Wigren and Schoukens, ECC 2013) is an electronic circuit built as a Duffing
oscillator, y'' + a y' + b y + c y³ = g u, sampled at 610.35 Hz with its resonance near 70 Hz
(8.7 samples a period); its test record (an "arrow" of band-limited noise whose amplitude
grows linearly) ends beyond the training record's amplitude. The real records are not shipped;
this stand-in takes the published facts (ω₀ = 440 rad/s, damping a few tens per second, output
RMS ≈ 0.055 V, the cubic force a visible fraction of the linear one at 0.2 V) and simulates:

- training: 10 realisations of an odd random-phase multisine up to 200 Hz (8192 samples each,
  two periods, the first a transient), input RMS 22 mV;
- test: 40,000 samples of the arrow, its input RMS reaching 1.1 × √3 × the training's;
- output noise 0.5 mV.

Each model is the issue's case: a 5/5-lag 8-8 tanh NARX trained with LM (300 epochs,
``random_state=0``), open loop and open loop then closed loop, for each ``regressor_margin``
asked; an ARX(4, 4, 1) beside it. Printed: the test RMS in mV and by tenths of the arrow (the
last tenths are beyond the training amplitude), and whether any run overflowed or diverged.

A single network's test RMS rests on its initial weights: trained closed loop without a margin,
random_state 0 … 4 give 17.4, 8.8, 9.3, 3.5 and 4.7 mV (ARX 39.6 mV), all of the gap in the
arrow's last two tenths. Each one's free run of the training record ranks them nearly as the
test does (2.07, 2.00, 1.84, 1.78, 1.76 mV on its validation block), so ``--restarts 4
--margins none --modes closed`` (random_state 0 … 3, each trained the whole way, the best free
run of the training and validation blocks kept) gives 3.5 mV, about 4 min. Every one of them is
marginally stable along the training data (spectral radius above 1 on 3–5 % of the steps, p99
1.01–1.03: the circuit's resonance is lightly damped), so none is passed over for it.
"""

from __future__ import annotations

import argparse
import itertools
import time
import warnings

import numpy as np
from numba import njit
from scipy.signal import butter, sosfilt

from o2diag.ident import ARX
from o2diag.narx import NARX

FS = 610.35  # Hz


@njit(cache=True)
def _oscillate(u, dt, zeta, omega, beta, substeps):  # type: ignore[no-untyped-def]
    """y'' + 2ζω y' + ω² (y + β y³) = ω² u, classical Runge–Kutta, input held per sample."""
    x = v = 0.0
    out = np.empty(u.size)
    h = dt / substeps
    for i in range(u.size):
        f = omega * omega * u[i]
        for _ in range(substeps):
            k1x, k1v = v, f - 2 * zeta * omega * v - omega * omega * (x + beta * x ** 3)
            x2, v2 = x + 0.5 * h * k1x, v + 0.5 * h * k1v
            k2x, k2v = v2, f - 2 * zeta * omega * v2 - omega * omega * (x2 + beta * x2 ** 3)
            x3, v3 = x + 0.5 * h * k2x, v + 0.5 * h * k2v
            k3x, k3v = v3, f - 2 * zeta * omega * v3 - omega * omega * (x3 + beta * x3 ** 3)
            x4, v4 = x + h * k3x, v + h * k3v
            k4x, k4v = v4, f - 2 * zeta * omega * v4 - omega * omega * (x4 + beta * x4 ** 3)
            x += h * (k1x + 2 * k2x + 2 * k3x + k4x) / 6
            v += h * (k1v + 2 * k2v + 2 * k3v + k4v) / 6
        out[i] = x
    return out


def silverbox_like(u: np.ndarray, seed: int, beta: float = 7.5, noise: float = 5e-4
                   ) -> np.ndarray:
    """The oscillator's output to ``u`` [V], with output noise."""
    y = _oscillate(u, 1.0 / FS, 0.035, 2 * np.pi * 70.0, beta, 8)
    return y + noise * np.random.default_rng(seed).standard_normal(u.size)


def multisine(n: int, rms: float, seed: int, f_max: float = 200.0) -> np.ndarray:
    """One period of an odd random-phase multisine up to ``f_max`` [Hz]."""
    rng = np.random.default_rng(seed)
    lines = np.arange(1, int(f_max / FS * n) + 1, 2)
    t = np.arange(n)
    x = np.sum(np.cos(2 * np.pi * lines[:, None] * t / n
                      + rng.uniform(0, 2 * np.pi, (lines.size, 1))), axis=0)
    return rms * x / np.std(x)


def arrow(n: int, peak_rms: float, seed: int, f_max: float = 200.0) -> np.ndarray:
    """Band-limited Gaussian noise whose RMS grows linearly from 0 to ``peak_rms``."""
    rng = np.random.default_rng(seed)
    e = sosfilt(butter(6, f_max / (FS / 2), output="sos"), rng.standard_normal(n))
    return e / np.std(e) * peak_rms * np.linspace(0.0, 1.0, n)


def _margin(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--margins", default="0.1,none")
    parser.add_argument("--modes", default="open,closed")
    parser.add_argument("--epochs", type=int, default=300)
    parser.add_argument("--restarts", type=int, default=1,
                        help="initialisations, each trained the whole way; the best free run "
                             "of the training record's estimation blocks is kept")
    parser.add_argument("--linear-term", default="no",
                        help="no, yes or no,yes: NARX linear_term (a linear neuron a layer)")
    args = parser.parse_args()
    rms = 0.022
    u = np.concatenate([np.tile(multisine(8192, rms, s), 2) for s in range(10)])
    y = silverbox_like(u, 1)
    ut = arrow(40_000, rms * 1.1 * np.sqrt(3), 2)
    yt = silverbox_like(ut, 3)
    print(f"command: python3 benchmarks/silverbox_like_narx.py --margins {args.margins} "
          f"--modes {args.modes} --epochs {args.epochs} --linear-term {args.linear_term} "
          f"--restarts {args.restarts}")
    print(f"training: {u.size} samples, output RMS {np.std(y) * 1e3:.1f} mV, peak "
          f"{np.abs(y).max() * 1e3:.0f} mV; test: {ut.size} samples, output RMS "
          f"{np.std(yt) * 1e3:.1f} mV, peak {np.abs(yt).max() * 1e3:.0f} mV")
    arx = ARX(4, 4, 1).fit(u[:, None], y)
    arx_sim = np.asarray(arx.simulate(ut[:, None], yt, initial="estimate"))
    print(f"  ARX(4, 4, 1)                       test RMS "
          f"{np.sqrt(np.mean((arx_sim - yt) ** 2)) * 1e3:7.2f} mV")
    diverged = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow anywhere fails the benchmark
        for margin, mode, linear in itertools.product(
                [_margin(m) for m in args.margins.split(",")], args.modes.split(","),
                [v == "yes" for v in args.linear_term.split(",")]):
            t0 = time.perf_counter()
            model = NARX(5, 5, (8, 8), epochs=args.epochs, random_state=0,
                         regressor_margin=margin, linear_term=linear, restarts=args.restarts
                         ).fit(u[:, None], y, mode=mode)
            sim = model.simulate(ut[:, None], yt[: model.max_lag_])
            err = sim - yt
            rms_err = float(np.sqrt(np.mean(err ** 2)))
            if not np.isfinite(rms_err) or rms_err > np.std(yt):
                diverged.append(f"margin {margin}, {mode}, linear term {linear}")
            tenths = " ".join(f"{np.sqrt(np.mean(c ** 2)) * 1e3:.1f}"
                              for c in np.array_split(err, 10))
            print(f"  NARX 5/5 8-8{' + linear' if linear else ''}, margin {margin!s:4s}, "
                  f"restart {model.chosen_restart_ + 1}/{args.restarts}, "
                  f"{mode:6s} test RMS "
                  f"{rms_err * 1e3:7.2f} mV ({time.perf_counter() - t0:.0f} s); by "
                  f"tenths of the arrow: {tenths}")
    print(f"diverged: {diverged or 'none'}; no overflow warning")


if __name__ == "__main__":
    main()
