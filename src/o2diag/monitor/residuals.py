"""Residual generation (thesis eq. 5.1): r(t) = λ(t) − λ̂(t), λ̂ from the closed-loop NARX.

The model runs on every stretch where the reading is a sensor response it can follow (no fuel
cut-off, sensor ready, finite inputs and output); after each gap or disabled stretch it is
re-initialized from the measured values (the first ``max_lag_`` samples, which carry no
residual). Samples whose inputs, output or |dλ/dt| lie outside the training data's ranges, and
samples at the reading's clamp, keep their λ̂ but carry no residual.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ChannelError
from o2diag.monitor.config import DEFAULT
from o2diag.recording import Recording, mask_runs

__all__ = ["ResidualTrace", "generate_residuals", "in_training_ranges"]


@dataclass
class ResidualTrace:
    """λ, λ̂ and r on the samples of a recording (all arrays over all its samples).

    Attributes
    ----------
    time : time stamps [s]
    segment : index of the recording's segment of each sample
    measured : the sensor's λ [-]
    predicted : the model's λ̂ (NaN where the model did not run) [-]
    residual : λ − λ̂ (NaN where not evaluable) [-]
    in_range : inputs and output inside the training ranges
    """

    time: NDArray[np.float64]
    segment: NDArray[np.int64]
    measured: NDArray[np.float64]
    predicted: NDArray[np.float64]
    residual: NDArray[np.float64]
    in_range: NDArray[np.bool_]

    @property
    def evaluable(self) -> NDArray[np.bool_]:
        """Samples with a residual."""
        return np.isfinite(self.residual)


def _at_clamp(y: NDArray[np.float64], lean_clamp: float) -> NDArray[np.bool_]:
    """Samples on the reading's upper clamp: a plateau (≥ 3 samples) at the maximum, lean
    of ``lean_clamp``."""
    finite = y[np.isfinite(y)]
    if finite.size == 0:
        return np.zeros(y.size, dtype=bool)
    top = float(finite.max())
    at = np.isfinite(y) & (y >= top - 1e-9)
    return at if (top > lean_clamp and at.sum() >= 3) else np.zeros(y.size, dtype=bool)


def in_training_ranges(data: Mapping[str, NDArray[np.float64]], output: str,
                       time: NDArray[np.float64],
                       training_ranges: Mapping[str, Sequence[float]] | None,
                       range_margin: float = DEFAULT.range_margin,
                       lean_clamp: float = DEFAULT.lean_clamp_min) -> NDArray[np.bool_]:
    """Samples a residual may be judged on: every channel of ``training_ranges`` that
    ``data`` has inside its range widened by ``range_margin`` of the span, the output's rate of
    change (the ``|d…/dt|`` entry) below its largest training value, and the output off its
    clamp.

    Parameters
    ----------
    data : mapping of str to array
        Channels of one segment (the output among them).
    output : str
        Modelled channel.
    time : array
        Time stamps of the samples. [s]
    training_ranges : mapping, optional
        [min, max] per channel, as the model file records them.
    range_margin : float
        Relative widening of the ranges. [-]
    lean_clamp : float
        A plateau at the reading's maximum above this λ is its clamp (``lean_clamp_min``). [-]
    """
    y = data[output]
    inside = np.ones(y.size, dtype=bool)
    for c, (lo, hi) in (training_ranges or {}).items():
        pad = range_margin * (hi - lo)
        if c.startswith("|d"):  # |dλ/dt|, the rate of change the training data saw
            rate = np.abs(np.gradient(y, time)) if y.size > 1 else np.zeros(y.size)
            inside &= rate <= hi + pad
            continue
        if c not in data:
            continue
        x = data[c]
        inside &= (x >= lo - pad) & (x <= hi + pad)
    inside &= ~_at_clamp(y, lean_clamp)
    return inside


def generate_residuals(model: Any, recording: Recording, inputs: Sequence[str],
                       output: str = "lambda_sensor",
                       training_ranges: Mapping[str, Sequence[float]] | None = None,
                       range_margin: float = DEFAULT.range_margin,
                       lean_clamp: float = DEFAULT.lean_clamp_min) -> ResidualTrace:
    """Closed-loop residual of a trip, re-initialized after every gap or disabled stretch.

    Parameters
    ----------
    model : NARX
        Fitted on ``inputs`` → ``output`` at the recording's raster.
    recording : Recording
        The trip on the model raster T_s.
    inputs : sequence of str
        The model's input channels, in its order.
    output : str
        The sensor channel.
    training_ranges : mapping, optional
        ``{channel: [min, max]}`` of the training data (the model file's, with
        ``|dlambda_sensor/dt|``); samples outside (widened by ``range_margin`` of the span),
        and samples on the reading's clamp, are not evaluated.
    range_margin : float
        Relative widening of the ranges. [-]
    lean_clamp : float
        A plateau at the reading's maximum above this λ is its clamp (``lean_clamp_min``). [-]
    """
    missing = [c for c in [*inputs, output] if c not in recording.channels]
    if missing:
        raise ChannelError(f"{recording.origin or 'recording'}: channel(s) {missing} needed by "
                           f"the model are missing (has {sorted(recording.channels)})")
    k = int(model.max_lag_)
    parts: dict[str, list[NDArray[np.float64]]] = {n: [] for n in
                                                   ("time", "y", "yhat", "r", "seg")}
    ranges_ok = []
    for si, seg in enumerate(recording.segments):
        y = seg.data[output]
        u = np.column_stack([seg.data[c] for c in inputs])
        valid = np.isfinite(y) & np.all(np.isfinite(u), axis=1)
        if "fuel_cut" in seg.data:
            valid &= seg.data["fuel_cut"] < 0.5
        if "sensor_ready" in seg.data:
            valid &= seg.data["sensor_ready"] > 0.5
        yhat = np.full(y.size, np.nan)
        runs = [(a, b) for a, b in mask_runs(valid) if b - a > k + 1]
        if runs:
            sims = model.simulate([u[a:b] for a, b in runs], [y[a:a + k] for a, b in runs])
            for (a, b), s in zip(runs, sims, strict=True):
                yhat[a + k:b] = s[k:]
        inside = in_training_ranges(seg.data, output, seg.time, training_ranges, range_margin,
                                    lean_clamp)
        parts["time"].append(seg.time)
        parts["y"].append(y)
        parts["yhat"].append(yhat)
        parts["r"].append(np.where(inside, y - yhat, np.nan))
        parts["seg"].append(np.full(y.size, si, dtype=np.float64))
        ranges_ok.append(inside)
    return ResidualTrace(np.concatenate(parts["time"]),
                         np.concatenate(parts["seg"]).astype(np.int64),
                         np.concatenate(parts["y"]), np.concatenate(parts["yhat"]),
                         np.concatenate(parts["r"]), np.concatenate(ranges_ok))
