"""Closed-loop LM training against pyrenn's recurrent LM, like for like.

Run in a separate benchmark environment (pyrenn is never an o2diag dependency):

    python3 -m venv /tmp/bench && . /tmp/bench/bin/activate
    python3 -m pip install . pyrenn==0.1
    python3 benchmarks/compare_narx_pyrenn.py

Same network (2 inputs, delays 1..2 on inputs and output, hidden 6-6, tanh, linear output),
same training data (1,500 samples of a known nonlinear system, scaled to [0, 1]), same number
of closed-loop LM epochs. o2diag trains open loop first (a few epochs) and then closed loop;
pyrenn's train_LM trains the recurrent network directly. Printed: training time, the ratio,
and the closed-loop simulation RMS on a fresh test record.
"""

from __future__ import annotations

import time

import numpy as np

from o2diag.narx import NARX

EPOCHS = 30


def _system(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 1, (n, 2))
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = (0.6 * y[t - 1] + 0.3 * np.tanh(2 * u[t - 1, 0] - 1)
                + 0.2 * u[t - 2, 1] * u[t - 1, 0] + 0.1)
    return u, y


def main() -> None:
    u, y = _system(1500, 0)
    ut, yt = _system(1000, 1)
    t0 = time.perf_counter()
    ours = NARX(2, 2, (6, 6), epochs=10, training="closed", closed_loop_epochs=EPOCHS,
                division="none", max_fail=0, scaling_range=(0.0, 1.0)).fit(u, y)
    t_ours = time.perf_counter() - t0
    rms_ours = float(np.sqrt(np.mean((ours.simulate(ut, yt[:2]) - yt)[2:] ** 2)))
    try:
        import pyrenn
    except ImportError:
        print("pyrenn is not installed; see this file's docstring")
        return
    net = pyrenn.CreateNN([2, 6, 6, 1], dIn=[1, 2], dIntern=[], dOut=[1, 2])
    t0 = time.perf_counter()
    net = pyrenn.train_LM(u.T, y[None, :], net, k_max=EPOCHS + 10, E_stop=1e-12)
    t_pyrenn = time.perf_counter() - t0
    sim = pyrenn.NNOut(ut[2:].T, net, P0=ut[:2].T, Y0=yt[:2][None, :])  # history: 2 samples
    rms_pyrenn = float(np.sqrt(np.mean((np.ravel(sim) - yt[2:]) ** 2)))
    print("command: python3 benchmarks/compare_narx_pyrenn.py")
    print(f"o2diag  (10 open-loop + {EPOCHS} closed-loop LM epochs): {t_ours:7.2f} s, test "
          f"closed-loop RMS {rms_ours:.4f}")
    print(f"pyrenn  ({EPOCHS + 10} recurrent LM epochs):              {t_pyrenn:7.2f} s, test "
          f"closed-loop RMS {rms_pyrenn:.4f}")
    print(f"time ratio pyrenn / o2diag: {t_pyrenn / t_ours:.1f}")


if __name__ == "__main__":
    main()
