"""Issue 16, item 3: can a model-free check tell a reading that "never moves on tip-ins"?

    python benchmarks/tip_in_response.py [--rise 0.25] [--window 3.0] [--draws 200]

A tip-in is a rise of the load channel (throttle, else air mass, else manifold pressure) by
``--rise`` of its 5–95 % range within 1 s, while the engine runs and no cut-off is on, at least
5 s after the one before. The reading's evoked response is the mean over a segment's tip-ins
of λ(t_i + s) − λ(t_i), s in 0 … ``--window``; its size is the largest |mean|. The z-score
compares it with the same statistic at as many random running instants (``--draws`` draws):
a reading that answers the engine's tip-ins has a large z, one that does not has z ≈ 0. The
same is printed for the reading shifted by a third of the segment (a real sensor's reading
that has nothing to do with this moment's engine). The shared production and Speeduino logs
are read from ``../shared/data/logs`` with the example channel maps; three simulated trips
with and without fuel cut-off follow.

Result: the healthy BMW drive's 51 tip-ins give z −0.5 (its shifted reading −1.3); the
Speeduino MX-5's eight segments with ≥ 5 tip-ins give z −1.3 to 4.7, four of them below 0.5
with a healthy sensor, against −0.6 to 1.3 for the shifted readings; the scudderfish logs
−1.1, 5.1 and 1.8; a simulated WLTC with cut-offs −2.2. The ECUs' transient fuelling keeps
λ's excursion at a tip-in within its usual motion, so with these logs a model-free "does not
move on tip-ins" rule would call healthy sensors implausible. That form of item 3 is left
out; a reading that does not follow λ̂ is judged with a model (``analysis._does_not_follow``),
and one far from its set point with the controller neutral without one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT.parent / "shared" / "data" / "logs"
MAPS = ROOT / "examples"
FILES = (("bmw_n55_mhd_2020-02-25_drive_13hz.csv", "bmw_mhd.toml"),
         ("audi_rs3_med17_ds1_2023-05-19_90hz.csv", "audi_med17_ds1.toml"),
         ("speeduino_mx5_2020-08-16_long.mlg", "speeduino_mx5.toml"))


def tip_ins(time: NDArray[np.float64], load: NDArray[np.float64],
            running: NDArray[np.bool_], rise: float, within: float = 1.0,
            gap: float = 5.0) -> list[int]:
    """Indices where ``load`` has risen by ``rise`` of its 5–95 % range within ``within``
    seconds, at least ``gap`` seconds after the last one."""
    if running.sum() < 50:
        return []
    low, high = np.nanquantile(load[running], [0.05, 0.95])
    need = rise * (high - low)
    width = max(1, round(within / float(np.median(np.diff(time)))))
    out: list[int] = []
    last = -np.inf
    for i in range(width, time.size):
        if (running[i] and running[i - width] and time[i] - last >= gap
                and load[i] - np.nanmin(load[i - width:i]) >= need):
            out.append(i)
            last = time[i]
    return out


def evoked(lam: NDArray[np.float64], starts: NDArray[np.int64], n: int) -> float:
    """Largest |mean over starts of λ(t_i + s) − λ(t_i)| over the next n samples."""
    response = lam[starts[:, None] + np.arange(n)[None, :]] - lam[starts][:, None]
    return float(np.max(np.abs(np.nanmean(response, axis=0))))


def z_score(lam: NDArray[np.float64], starts: list[int], running: NDArray[np.bool_],
            n: int, draws: int, rng: np.random.Generator) -> tuple[int, float] | None:
    """(tip-ins used, z of their evoked response against random instants)."""
    usable = np.array([i for i in starts if i + n < lam.size and running[i:i + n].all()],
                      dtype=np.int64)
    if usable.size < 5:
        return None
    observed = evoked(lam, usable, n)
    candidates = np.flatnonzero(running[:lam.size - n])
    null = np.array([evoked(lam, rng.choice(candidates, usable.size), n)
                     for _ in range(draws)])
    return int(usable.size), float((observed - null.mean()) / null.std())


def report(name: str, recording: object, args: argparse.Namespace) -> None:
    rng = np.random.default_rng(0)
    for seg in recording.segments:  # type: ignore[attr-defined]
        data, time = seg.data, seg.time
        load = next((data[k] for k in ("throttle", "air_mass", "manifold_pressure")
                     if k in data), None)
        if load is None or time.size < 100:
            continue
        lam = np.asarray(data["lambda_sensor"], dtype=np.float64)
        running = np.isfinite(lam) & np.isfinite(load)
        if "engine_speed" in data:
            running &= data["engine_speed"] > 400
        if "fuel_cut" in data:
            running &= data["fuel_cut"] < 0.5
        n = round(args.window / float(np.median(np.diff(time))))
        starts = tip_ins(time, load, running, args.rise)
        own = z_score(lam, starts, running, n, args.draws, rng)
        if own is None:
            continue
        third = lam.size // 3
        shifted = z_score(np.roll(lam, third), starts, running & np.roll(running, third), n,
                          args.draws, rng)
        print(f"{name[:34]:34s} {time[0]:7.0f}–{time[-1]:5.0f} s  tip-ins {own[0]:3d}  "
              f"z {own[1]:5.1f}  shifted reading z "
              f"{shifted[1] if shifted else float('nan'):5.1f}")


def main() -> None:
    from o2diag.io import load_measurement
    from o2diag.io.channelmap import as_channel_map
    from o2diag.jobs.fleet import simulate_spec, simulated_specs
    from o2diag.prep import derive_from_map

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rise", type=float, default=0.25)
    parser.add_argument("--window", type=float, default=3.0, help="[s]")
    parser.add_argument("--draws", type=int, default=200)
    args = parser.parse_args()
    files = list(FILES) + [(p.name, "speeduino_scudderfish.toml")
                           for p in sorted(LOGS.glob("*.msl"))]
    for name, cmap in files:
        path = LOGS / name
        if not path.exists():
            print(f"{name}: not found under {LOGS}, skipped")
            continue
        read = as_channel_map(MAPS / cmap)
        report(name, derive_from_map(load_measurement(str(path), read), read), args)
    for fuel_cut in (True, False):
        for spec in simulated_specs(3, 5, n_aged=0, per_pattern=0, non_sensor=0,
                                    fuel_cut=fuel_cut):
            rec, _ = simulate_spec(spec, raster=0.02)
            report(f"simulated, cut-off {'on' if fuel_cut else 'off'}, {spec['name']}", rec,
                   args)


if __name__ == "__main__":
    main()
