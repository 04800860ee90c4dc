"""``o2diag plan``: the shortest active test that finds each must-detect pattern on the car a
model was calibrated on (:func:`o2diag.monitor.plan.plan_active_test`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from o2diag.jobs._shared import load_calibrated
from o2diag.monitor.plan import plan_active_test

__all__ = ["plan_test"]


def plan_test(model_path: str | Path, raster: float | None = None,
              output: str | Path | None = None) -> dict[str, Any]:
    """Plan an active test from a calibrated model file, and write it as JSON (atomically).

    Parameters
    ----------
    model_path : path-like
        A model calibrated on healthy trips that held an active test.
    raster : float, optional
        The logger's raster: each level holds a whole number of frames. [s]
    output : path-like, optional
        Where to write the plan (JSON).
    """
    from o2diag._files import write_json

    _, _, cal = load_calibrated(model_path)
    plan = {**plan_active_test(cal, raster), "model": str(model_path)}
    if output is not None:
        write_json(Path(output), plan)
    return plan
