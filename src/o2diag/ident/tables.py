"""The thesis's linear-model tables (Tables 4.2–4.7): for several input combinations × model
classes (impulse response, N4SID with its order, ARX with its structure) × engine-speed
ranges, the fit % on validation data.

Each range's stretches (DESIGN.md §2.4: many short steady stretches, kept as segments) are split
per segment into estimation (first 70 %) and validation (last 30 %) blocks; inputs and output
are z-scored (thesis eq. 4.4) with scalers fitted on the estimation blocks. Fit % is MATLAB's
``compare`` on the validation blocks: free-run simulation with estimated initial conditions,
and one-step prediction. Samples in fuel cut-off or with the sensor not ready are left out
(their λ is the sensor's clamp, not a response the linear models can follow).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from o2diag._files import write_text
from o2diag._parallel import map_tasks
from o2diag.exceptions import O2DiagError, ParameterError
from o2diag.ident._data import FloatArray, fit_percent
from o2diag.ident.arx import ARX
from o2diag.ident.impulse import ImpulseResponse
from o2diag.ident.structure import StructureSearch, arx_structure_search
from o2diag.ident.subspace import N4SID
from o2diag.prep.scaling import ZScoreScaler
from o2diag.prep.segments import (
    SPEED_BIN_EDGES,
    block_split,
    split_by_speed,
    valid_output_stretches,
)
from o2diag.recording import Recording, Segment

__all__ = ["DEFAULT_INPUT_SETS", "MODEL_CLASSES", "FitRow", "FitTable", "linear_fit_table"]

MODEL_CLASSES = ("impulse", "n4sid", "arx")
#: Input combinations tried by default (those present are used), after the thesis.
DEFAULT_INPUT_SETS: tuple[tuple[str, ...], ...] = (
    ("air_mass", "fuel_mass"),
    ("air_mass", "fuel_mass", "maf", "rail_pressure"),
    ("air_mass", "fuel_mass", "maf", "rail_pressure", "lambda_controller"),
)


@dataclass(frozen=True)
class FitRow:
    """One cell group of the table.

    Attributes
    ----------
    inputs : the input channels
    model_class : ``"impulse"``, ``"n4sid"`` or ``"arx"``
    model : the estimated structure, e.g. ``"ARX(2, 3, 1)"``, ``"N4SID(4)"``
    range : engine-speed range label, or ``"all"``
    fit_simulation : fit % of the free-run simulation on validation data
    fit_prediction : fit % of the one-step prediction on validation data
    n_estimation, n_validation : samples used
    note : why a cell is empty, if it is
    """

    inputs: tuple[str, ...]
    model_class: str
    model: str
    range: str
    fit_simulation: float
    fit_prediction: float
    n_estimation: int
    n_validation: int
    note: str = ""


@dataclass
class FitTable:
    """The fit-% table and what the figures need.

    Attributes
    ----------
    output : the modelled channel
    raster : T_s [s]
    rows : every (inputs, model class, range) cell
    searches : ARX structure search of the whole range per input set (thesis Fig 4.14)
    validation : per input set, (time, measured, {model: simulated}) of the whole range's
        validation blocks, for the best-fit plots (Figs 4.8–4.13)
    """

    output: str
    raster: float
    rows: list[FitRow] = field(default_factory=list)
    searches: dict[tuple[str, ...], StructureSearch] = field(default_factory=dict)
    validation: dict[tuple[str, ...], tuple[FloatArray, FloatArray, dict[str, FloatArray]]] = \
        field(default_factory=dict)

    @property
    def ranges(self) -> list[str]:
        """Range labels in table order."""
        return list(dict.fromkeys(r.range for r in self.rows))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN as None)."""
        def clean(v: Any) -> Any:
            return None if isinstance(v, float) and not np.isfinite(v) else v

        return {"output": self.output, "raster": self.raster,
                "rows": [{k: clean(list(v) if isinstance(v, tuple) else v)
                          for k, v in asdict(r).items()} for r in self.rows]}

    def to_csv(self) -> str:
        """The rows as CSV text."""
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["inputs", "model_class", "model", "range", "fit_simulation",
                         "fit_prediction", "n_estimation", "n_validation", "note"])
        for r in self.rows:
            writer.writerow(["+".join(r.inputs), r.model_class, r.model, r.range,
                             f"{r.fit_simulation:.2f}", f"{r.fit_prediction:.2f}",
                             r.n_estimation, r.n_validation, r.note])
        return buf.getvalue()

    def write_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_csv` atomically.

        Parameters
        ----------
        path : path-like
            Target file.
        """
        return write_text(path, self.to_csv())


def _arrays(rec: Recording | None, inputs: Sequence[str], output: str
            ) -> tuple[list[FloatArray], list[FloatArray]]:
    if rec is None:
        return [], []
    us = [np.column_stack([s.data[c] for c in inputs]) for s in rec.segments]
    ys = [s.data[output] for s in rec.segments]
    return us, ys


def _merge(recordings: Sequence[Recording]) -> Recording:
    """Several recordings as one multi-experiment recording (segments shifted apart in time)."""
    segments, offset = [], 0.0
    first = recordings[0]
    for rec in recordings:
        if rec.raster != first.raster:
            raise ParameterError(f"recordings on different rasters ({rec.raster} and "
                                 f"{first.raster} s): load them with one raster")
        shift = offset - rec.segments[0].start
        for seg in rec.segments:
            segments.append(Segment(seg.time + shift, {c: seg.data[c] for c in first.channels}))
        offset = segments[-1].stop + 10 * first.raster
    return Recording(segments, first.units, first.metadata, first.raster, first.origin)


def _fit_models(models: Sequence[str], u_e: list[FloatArray], y_e: list[FloatArray],
                u_v: list[FloatArray], y_v: list[FloatArray], settings: dict[str, Any]
                ) -> list[tuple[str, str, float, float, str, dict[str, Any]]]:
    out = []
    for cls in models:
        try:
            if cls == "impulse":
                model: Any = ImpulseResponse(length=settings["impulse_length"]).fit(u_e, y_e)
                name = f"impulse({settings['impulse_length']})"
                search = None
            elif cls == "n4sid":
                model = N4SID("auto", max_order=settings["n4sid_max_order"],
                              method="ssarx").fit(u_e, y_e)
                name = f"N4SID({model.order_})"
                search = None
            elif cls == "arx":
                search = arx_structure_search(u_e, y_e, u_v, y_v, na=settings["arx_orders"],
                                              nb=settings["arx_orders"],
                                              nk=settings["arx_delays"])
                na, nb, nk = search.best_fit
                model = ARX(na, nb, list(nk)).fit(u_e, y_e)
                name = f"ARX({na}, {nb}, {nk[0] if len(set(nk)) == 1 else list(nk)})"
            else:
                raise ParameterError(f"unknown model class {cls!r}; expected one of "
                                     f"{', '.join(MODEL_CLASSES)}")
            sims = model.simulate(u_v, y_v, initial="estimate")
            preds = model.predict(u_v, y_v, 1)
            y_all = np.concatenate(y_v)
            fs = fit_percent(y_all, np.concatenate(sims))
            fp = fit_percent(y_all, np.concatenate(preds))
            out.append((cls, name, fs, fp, "", {"search": search, "sims": sims}))
        except O2DiagError as exc:
            if isinstance(exc, ParameterError) and "unknown model class" in str(exc):
                raise
            out.append((cls, cls, float("nan"), float("nan"), " ".join(str(exc).split()), {}))
        except np.linalg.LinAlgError as exc:
            out.append((cls, cls, float("nan"), float("nan"), f"numerical failure: {exc}", {}))
    return out


def linear_fit_table(
    recordings: Recording | Sequence[Recording],
    input_sets: Sequence[Sequence[str]] | None = None,
    output: str = "lambda_sensor",
    by: str | None = "engine_speed",
    edges: tuple[float, ...] = SPEED_BIN_EDGES,
    models: Sequence[str] = MODEL_CLASSES,
    min_duration: float = 5.0,
    arx_orders: Sequence[int] = range(1, 6),
    arx_delays: Sequence[int] = range(0, 6),
    n4sid_max_order: int = 8,
    impulse_length: int = 20,
    workers: int | None = None,
) -> FitTable:
    """Fit % of the linear model classes per input set and engine-speed range.

    Parameters
    ----------
    recordings : Recording or sequence of Recording
        Mapping data (one raster); several recordings count as several experiments.
    input_sets : sequence of sequences of str, optional
        Input combinations; default :data:`DEFAULT_INPUT_SETS` (the channels present).
    output : str
        The modelled channel.
    by : str or None
        Operating-point channel for the ranges (None: only the whole range). [rpm]
    edges : tuple of float
        Range edges; default the midpoints of the thesis's operating points. [rpm]
    models : sequence of str
        Model classes among :data:`MODEL_CLASSES`.
    min_duration : float
        Shortest usable stretch. [s]
    arx_orders, arx_delays : sequences of int
        ARX structure grid (na = nb from ``arx_orders``, common nk from ``arx_delays``).
    n4sid_max_order : int
        Largest N4SID order (picked from the singular values; SSARX weighting, since λ data
        are closed-loop).
    impulse_length : int
        Coefficients of the impulse response. [samples]
    workers : int, optional
        Local worker processes, one input set and range per task (None or 1: in this
        process); the table does not depend on it.
    """
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
    if not recs:
        raise ParameterError("no recording given")
    rec = _merge(recs) if len(recs) > 1 else recs[0]
    if output not in rec.channels:
        raise ParameterError(f"{rec.origin or 'recording'}: no output channel {output!r}")
    sets = [tuple(s) for s in (input_sets or DEFAULT_INPUT_SETS)]
    if input_sets is None:
        sets = [tuple(c for c in s if c in rec.channels) for s in sets]
        sets = list(dict.fromkeys(s for s in sets if s))
    for s in sets:
        missing = [c for c in s if c not in rec.channels]
        if missing:
            raise ParameterError(f"{rec.origin or 'recording'}: input(s) {missing} not in the "
                                 "recording")
    usable = valid_output_stretches(rec, output, min_duration)
    if usable is None:
        raise ParameterError(f"{rec.origin or 'recording'}: no stretch of {min_duration} s "
                             "with a valid output")
    ranges: dict[str, Recording | None] = {"all": usable}
    if by is not None and by in usable.channels:
        ranges.update(split_by_speed(usable, edges, min_duration, channel=by))
    settings = {"arx_orders": list(arx_orders), "arx_delays": list(arx_delays),
                "n4sid_max_order": n4sid_max_order, "impulse_length": impulse_length}
    table = FitTable(output, rec.raster)
    blocks = [(inputs, label, part) for inputs in sets for label, part in ranges.items()]
    done = map_tasks(_fit_block, blocks, (tuple(models), settings, output), workers)
    for (inputs, _, _), (rows, search, validation) in zip(blocks, done, strict=True):
        table.rows.extend(rows)
        if search is not None:
            table.searches[inputs] = search
        if validation is not None:
            table.validation[inputs] = validation
    return table


def _fit_block(block: tuple[tuple[str, ...], str, Recording | None], models: tuple[str, ...],
               settings: dict[str, Any], output: str
               ) -> tuple[list[FitRow], Any, tuple[FloatArray, FloatArray,
                                                   dict[str, FloatArray]] | None]:
    """The rows of one input set and range, and on the whole range the ARX search and the
    validation block's simulations (for the figures)."""
    inputs, label, part = block
    est, val, _ = block_split(part, (0.7, 0.3, 0.0)) if part is not None else (None, None,
                                                                               None)
    u_e, y_e = _arrays(est, inputs, output)
    u_v, y_v = _arrays(val, inputs, output)
    if not u_e or not u_v:
        return [FitRow(inputs, cls, cls, label, float("nan"), float("nan"), 0, 0,
                       "no usable data") for cls in models], None, None
    sx = ZScoreScaler().fit(np.vstack(u_e))
    sy = ZScoreScaler().fit(np.concatenate(y_e)[:, None])
    ue = [sx.transform(u) for u in u_e]
    uv = [sx.transform(u) for u in u_v]
    ye = [sy.transform(y[:, None])[:, 0] for y in y_e]
    yv = [sy.transform(y[:, None])[:, 0] for y in y_v]
    n_e, n_v = sum(y.size for y in ye), sum(y.size for y in yv)
    rows, search = [], None
    sims: dict[str, FloatArray] = {}
    for cls, name, fs, fp, note, extra in _fit_models(models, ue, ye, uv, yv, settings):
        rows.append(FitRow(inputs, cls, name, label, fs, fp, n_e, n_v, note))
        if label == "all" and extra.get("search") is not None:
            search = extra["search"]
        if label == "all" and "sims" in extra:
            sims[name] = np.concatenate(extra["sims"])
    validation = None
    if label == "all" and val is not None:
        time = np.concatenate([s.time for s in val.segments])
        validation = (time, np.concatenate(yv), sims)
    return rows, search, validation
