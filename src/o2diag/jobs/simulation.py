"""One simulated trip written to a file (``o2diag simulate``): the simulator's chain
(:func:`o2diag.sim.simulate`) with the sensor, engine, ECU and environment it is given, the
file written atomically, and the trip's summary."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from o2diag._files import write_json
from o2diag.faults import Fault
from o2diag.io import write_recording
from o2diag.sim import EcuParams, EngineParams, Environment, SensorParams, simulate
from o2diag.sim.summary import summarize_trip

__all__ = ["simulate_trip"]


def simulate_trip(output: Path, cycle: str = "wltc", fault: Fault | None = None,
                  seed: int = 0, raster: float = 0.01, dt: float = 0.005,
                  environment: Environment | None = None, part_variation: bool = False,
                  tau0: float | None = None, aged: tuple[float, float] = (1.0, 0.0),
                  lean_limit: float = 2.0, disturbance: float = 0.0,
                  disturbance_frequency: float = 2.45, fuel_cut: bool = True,
                  active_test: dict[str, float] | None = None,
                  workdir: Path | None = None) -> dict[str, Any]:
    """Simulate one trip and write it to ``output``.

    Parameters
    ----------
    output : Path
        The file (.mf4, .csv or .parquet).
    cycle : str
        A drive programme's name or a CSV speed trace (:func:`o2diag.sim.get_cycle`).
    fault : Fault, optional
        The sensor's fault; None for a healthy sensor.
    seed : int
        Seed of every random choice; the part variation draws from ``seed + 7919`` (sensor)
        and ``seed + 104729`` (engine).
    raster, dt : float
        Logging raster and internal step [s].
    environment : Environment, optional
        Ambient conditions and start; default :class:`~o2diag.sim.Environment`'s.
    part_variation : bool
        Draw a healthy production sensor and injector bias from the seed.
    tau0 : float, optional
        This sensor's time constant [s].
    aged : (float, float)
        Aged within specification: factor on τ_nom [-] and extra dead time [s].
    lean_limit : float
        Lean clamp of the λ reading [-].
    disturbance, disturbance_frequency : float
        Amplitude [-] and frequency [Hz] of a narrow-band disturbance on λ.
    fuel_cut : bool
        Overrun fuel cut-off enabled.
    active_test : dict, optional
        Keywords of :meth:`EcuParams.with_active_test`.
    workdir : Path, optional
        Also write ``simulation.json`` (the result) here.

    Returns
    -------
    dict
        ``file``, ``cycle``, ``seed``, ``fault``, ``raster``, ``samples``, ``channels`` and the
        trip's ``summary`` (:func:`o2diag.sim.summary.summarize_trip`).
    """
    sensor = SensorParams()
    engine = EngineParams()
    if part_variation:
        sensor = sensor.sample(seed + 7919)
        engine = engine.sample(seed + 104729)
    sensor = replace(sensor, lean_limit=lean_limit, disturbance_amplitude=disturbance,
                     disturbance_frequency=disturbance_frequency, aged_tau_factor=aged[0],
                     aged_extra_delay=aged[1])
    if tau0 is not None:
        sensor = replace(sensor, tau0=tau0)
    ecu = EcuParams() if fuel_cut else EcuParams().without_fuel_cut()
    if active_test is not None:
        ecu = ecu.with_active_test(**active_test)
    recording = simulate(cycle, fault=fault, sensor=sensor, engine=engine, ecu=ecu,
                         environment=environment or Environment(), raster=raster, dt=dt,
                         random_state=seed)
    write_recording(recording, output)
    summary = summarize_trip(recording, lean_limit=lean_limit).to_dict()
    result = {"file": str(output), "cycle": recording.metadata["cycle"], "seed": seed,
              "fault": recording.metadata["fault"], "raster": raster,
              "samples": recording.n_samples, "channels": len(recording.channels),
              "summary": summary}
    if workdir is not None:
        write_json(workdir / "simulation.json", {"kind": "simulation", "version": 1,
                                                 **result, "file": output.name})
    return result
