"""Shared fixtures: simulated trips are made once per session (the kernel is compiled once)."""

from __future__ import annotations

from pathlib import Path

import pytest

from o2diag.recording import Recording
from o2diag.sim import simulate

#: ../shared beside the repository (DESIGN.md, reference data); tests skip where absent.
SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is absent")
    return SHARED


@pytest.fixture(scope="session")
def wltc_warm() -> Recording:
    """A healthy warm WLTC at the default 10 ms raster, seed 0."""
    return simulate("wltc", random_state=0)


@pytest.fixture(scope="session")
def steady_map() -> Recording:
    """The steady-state map programme, healthy, seed 1."""
    return simulate("steady_map", random_state=1)


@pytest.fixture(scope="session")
def small_model():
    """A small healthy-sensor NARX on a simulated NEDC at T_s 0.1 s, and its metadata."""
    from o2diag.jobs import training_data
    from o2diag.narx import NARX

    rec = simulate("nedc", raster=0.1, random_state=0)
    inputs = ["air_mass", "fuel_mass", "lambda_controller"]
    us, ys, ranges = training_data([rec], inputs, "lambda_sensor", 3.0)
    model = NARX(3, 3, (4,), epochs=15, random_state=0).fit(us, ys)
    meta = {"raster": 0.1, "inputs": inputs, "output": "lambda_sensor",
            "training_ranges": ranges}
    return model, meta
