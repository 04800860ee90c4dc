"""``o2diag train``: the NARX model of the healthy sensor from the user's logs, written as a
model file that remembers its channel map."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from o2diag.exceptions import ParameterError as O2DiagErrorAlias

__all__ = ["MODEL28_INPUTS", "WEAK_FIT_PERCENT", "train_model", "training_data"]

_log = logging.getLogger(__name__)


#: Held-out folds of a committee (each member trains on the other folds).
COMMITTEE_FOLDS = 4

#: A closed-loop fit on the training data below this is reported as weak [%].
WEAK_FIT_PERCENT = 50.0


#: The thesis's NARX inputs (DESIGN.md §2.2).
MODEL28_INPUTS = ("air_mass", "fuel_mass", "maf", "rail_pressure", "lambda_controller")


def training_data(recordings: Sequence[Any], inputs: Sequence[str], output: str,
                  min_duration: float) -> tuple[list[Any], list[Any], dict[str, Any]]:
    """Input and output segments where the output is a valid sensor response (no fuel
    cut-off, sensor ready), with the ranges the model file records.

    Parameters
    ----------
    recordings : sequence of Recording
        On one raster.
    inputs : sequence of str
        Input channels.
    output : str
        Output channel.
    min_duration : float
        Shortest stretch used. [s]
    """
    from o2diag.prep.segments import valid_output_stretches

    us, ys = [], []
    for rec in recordings:
        part = valid_output_stretches(rec, output, min_duration)
        if part is None:
            continue
        for seg in part.segments:
            us.append(np.column_stack([seg.data[c] for c in inputs]))
            ys.append(seg.data[output])
    if not us:
        raise O2DiagErrorAlias(f"no stretch of {min_duration} s with a valid {output} in the "
                               "training data")
    raster = recordings[0].raster
    allu, ally = np.vstack(us), np.concatenate(ys)
    slope = np.concatenate([np.abs(np.diff(y)) / raster for y in ys])
    ranges = {c: [float(np.min(allu[:, j])), float(np.max(allu[:, j]))]
              for j, c in enumerate(inputs)}
    ranges[output] = [float(ally.min()), float(ally.max())]
    ranges[f"|d{output}/dt|"] = [0.0, float(slope.max())]
    return us, ys, ranges


#: Conditions that are no model input but shape the mixture the model learned (a cold wall
#: film lags the fuel): the model-based estimates are made only where they were covered.
OPERATING_CHANNELS = ("coolant_temperature",)


def operating_ranges(recordings: Sequence[Any]) -> dict[str, list[float]]:
    """[min, max] of :data:`OPERATING_CHANNELS` over the training recordings, where logged.

    Parameters
    ----------
    recordings : sequence of Recording
        The training data.
    """
    out = {}
    for c in OPERATING_CHANNELS:
        values = [seg.data[c] for r in recordings if c in r.channels for seg in r.segments]
        finite = np.concatenate(values) if values else np.zeros(0)
        finite = finite[np.isfinite(finite)]
        if finite.size:
            out[c] = [float(finite.min()), float(finite.max())]
    return out


def _longest_lag(delays: int | str | Sequence[int]) -> int:
    """The longest lag ``delays`` can name (``"auto"``: up to 40) [samples]."""
    if isinstance(delays, str):
        return 40
    if isinstance(delays, int):
        return delays
    return max(delays, default=0)


def train_model(files: Sequence[str | Path], output_path: Path, channel_map: Any = None,
                raster: float = 0.1, inputs: Sequence[str] | None = None,
                output: str = "lambda_sensor", delays: int | str = 5,
                hidden: tuple[int, ...] = (8, 8), trainer: str = "lm", restarts: int = 1,
                epochs: int = 1000, random_state: int = 0, training: str = "closed",
                committee: int = 0, linear_term: bool = False,
                plots: Path | None = None,
                input_delays: int | str | Sequence[int] | None = None,
                output_delays: int | str | Sequence[int] | None = None) -> dict[str, Any]:
    """Train a NARX of the healthy sensor on measurements and write the model file.

    Parameters
    ----------
    files : sequence of path-like
        Training measurements (the thesis: steady-state map and sweeps).
    output_path : Path
        The ``.o2m`` file to write.
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float
        Model raster T_s. [s]
    inputs : sequence of str, optional
        Input channels; default the thesis's (air, fuel, MAF, rail pressure, λ controller),
        falling back to those the files have.
    output : str
        Modelled channel.
    delays : int or "auto"
        Input and feedback delays (lags 1 … delays) [samples]; ``"auto"``: chosen from the
        data's impulse responses so that they span the delay plus about 3 τ, input lags
        sparse (:mod:`o2diag.narx.lags`).
    hidden : tuple of int
        Neurons per hidden layer.
    trainer : str
        ``lm``, ``br``, ``scg`` or ``gdx``.
    restarts : int
        Initialisations (``random_state + i``), each trained the whole way (open, then
        closed loop); the best closed-loop simulation of the training and validation blocks
        among the locally stable ones is kept.
    epochs : int
        Largest number of epochs.
    random_state : int
        Seed of the initial weights.
    training : str
        ``"closed"`` (default: closed-loop fine-tuning after the open-loop training) or
        ``"open"`` (the open-loop training alone, as MATLAB's train).
    committee : int
        0: one network (the best of ``restarts``); N ≥ 1: a
        :class:`~o2diag.narx.committee.NARXCommittee` of :data:`COMMITTEE_FOLDS` held-out
        folds × N seeds, saved in the model file and used like one network; its test fit is
        the members' cross-validated one.
    linear_term : bool
        A linear neuron in each hidden layer beside the nonlinear ones
        (:class:`~o2diag.narx.NARX`'s ``linear_term``, MATLAB idSigmoidNetwork's linear
        term): off the training data's range the model extrapolates along it.
    plots : Path, optional
        Folder for Figs 4.18–4.20.
    input_delays : int, "auto" or list of int, optional
        The inputs' lags instead of ``delays`` (0: the present sample, as MATLAB's
        ``inputDelays = 0:19``) [samples].
    output_delays : int, "auto" or list of int, optional
        The fed-back λ's lags instead of ``delays``; 0: none, a nonlinear FIR (MATLAB's
        ``timedelaynet``), which sees the inputs' history only [samples].
    """
    from o2diag.ident import fit_percent
    from o2diag.io.channelmap import as_channel_map, store_channel_map
    from o2diag.jobs.reading import load_trips
    from o2diag.narx import NARX, save
    from o2diag.narx.closed_training import locally_unstable
    from o2diag.narx.sweep import test_block_fit

    cmap = as_channel_map(channel_map)
    # the trips of every file: engine-off stretches between drives are no training data
    recs = [recs_[0] for f in files for _, recs_ in load_trips(f, cmap, (raster,))]
    notes = []
    wanted = list(inputs) if inputs else list(MODEL28_INPUTS)
    present = [c for c in wanted if all(c in r.channels for r in recs)]
    if inputs and present != wanted:
        missing = sorted(set(wanted) - set(present))
        raise O2DiagErrorAlias(f"input(s) {missing} not in every training file")
    if not present:
        raise O2DiagErrorAlias(f"none of the inputs {wanted} is in the training files")
    if present != wanted:
        notes.append(f"inputs {sorted(set(wanted) - set(present))} are not logged; "
                     f"training on {present}")
    if delays != "auto" and not (isinstance(delays, int) and delays >= 1):
        raise O2DiagErrorAlias(f"delays {delays!r} must be a number of samples ≥ 1 or 'auto'")
    in_delays = delays if input_delays is None else input_delays
    out_delays = delays if output_delays is None else output_delays
    longest = max(_longest_lag(in_delays), _longest_lag(out_delays))
    us, ys, ranges = training_data(recs, present, output, max(3.0, 3 * longest * raster))
    _log.info("training a NARX %s on %d samples in %d stretches of %d file(s), inputs %s",
              "-".join(map(str, hidden)), sum(y.size for y in ys), len(ys), len(recs), present)
    base = NARX(in_delays, out_delays, hidden, trainer=trainer, epochs=epochs, restarts=restarts,
                random_state=random_state, training=training, linear_term=linear_term)
    if committee:
        from o2diag.narx import NARXCommittee

        model: Any = NARXCommittee([base], folds=COMMITTEE_FOLDS, seeds=committee).fit(us, ys)
        ref = model.members_[int(np.argmin(model.fold_rms_))]  # its best-scored member
        notes.append(f"a committee of {len(model.members_)} members ({COMMITTEE_FOLDS} "
                     f"held-out folds × {committee} seeds), simulating as their median; "
                     "metrics and lags below are its best-scored member's")
    else:
        model = ref = base.fit(us, ys)
        if restarts > 1:
            notes.append(f"restart {ref.chosen_restart_ + 1} of {restarts} kept: the best "
                         "closed-loop simulation of the training and validation blocks "
                         "(RMS on the scaled output: "
                         + ", ".join(f"{np.sqrt(v):.4f}" for v in ref.restart_scores_) + ")")
    if plots is not None:
        from o2diag.prep.segments import block_split_indices
        from o2diag.report.figures import plot_narx_splits, plot_regression

        k = model.max_lag_
        blocks: dict[str, tuple[list[Any], list[Any]]] = {"train": ([], []), "val": ([], []),
                                                          "test": ([], [])}
        for y, p in zip(ys, ref.predict(us, ys), strict=True):
            for name, sl in zip(blocks, block_split_indices(y.size - k), strict=True):
                blocks[name][0].append(y[k:][sl])
                blocks[name][1].append(p[k:][sl])
        splits = {n: (np.concatenate(a), np.concatenate(b)) for n, (a, b) in blocks.items()
                  if sum(x.size for x in a) > 2}
        plot_narx_splits(splits, plots / "narx_blocks.png")
        plot_regression(splits, plots / "narx_regression.png")
    sims = model.simulate(us, [y[: model.max_lag_] for y in ys])
    fit_sim = fit_percent(np.concatenate(ys), np.concatenate(sims))
    if committee:  # every sample was trained on by some member: the folds are the test
        # the members' median fit % on their own held-out folds, as MATLAB's compare scores
        # one record (the RMS over the whole data's spread would flatter a fold that holds
        # little of it)
        fit_test = float(np.nanmedian(model.fold_fit_))
        stability = max((m.closed_loop_stability_ for m in model.members_),
                        key=lambda r: r["share_above_1"])
    else:
        fit_test = test_block_fit(model, us, ys)
        stability = model.closed_loop_stability_
    span = model.max_lag_ * raster
    if ref.lag_selection_ is not None:
        sel = ref.lag_selection_
        notes.append("lags chosen from the data: input lags "
                     + "; ".join(f"{c} {lags}" for c, lags in zip(present, ref.input_lags_,
                                                                    strict=True))
                     + f"; output lags {ref.output_lags_ or 'none'} (per-input delay "
                     f"{sel['delay']} and span {sel['span']} samples, {100 * sel['energy']:g} "
                     "% of the impulse response's energy)")
    notes.append(f"tapped delays span {span:.2f} s; they must cover the largest transport "
                 "delay plus about 3 τ of the training data (idle: ≈ 0.35 + 3 × 0.15 s)")
    metadata = {
        "raster": raster, "resampling": "zero-phase anti-aliased, linear interpolation",
        "channel_map": store_channel_map(cmap),
        "loggers": sorted({str(r.metadata["logger"]) for r in recs
                           if r.metadata.get("logger")}),
        "inputs": present, "output": output, "training_files": [Path(f).name for f in files],
        "training_ranges": ranges, "operating_ranges": operating_ranges(recs),
        "closed_loop_fit_percent_train": fit_sim,
        "closed_loop_fit_percent_test": fit_test,
        "closed_loop_stability": stability,
        "preprocessing": {"scaling": "min-max (eq. 4.5) on the training blocks",
                          "excluded": "fuel cut-off, sensor not ready"},
        "enable": None, "thresholds": None, "notes": notes,
        "warnings": ([f"the closed-loop fit on the held-out test blocks is {fit_test:.0f} % "
                      f"(training data {fit_sim:.0f} %; below {WEAK_FIT_PERCENT:g} %): λ̂ "
                      "hardly follows λ in free run, so the residual rules (thesis, "
                      "residual_events) will judge weakly"]
                     if not min(fit_test, fit_sim) >= WEAK_FIT_PERCENT else [])
        + ([f"the closed loop is locally unstable (spectral radius of its linearized "
            f"recursion above 1) on {100 * stability['share_above_1']:.1f} % of the training "
            f"steps (99th percentile {stability['p99']:.2f}): its simulation can run away "
            "where the trips go"] if locally_unstable(stability) else [])
        + (["the λ controller's present sample is an input (input lag 0): the controller's "
            "correction integrates the measured λ, so the model reads the sensor through it "
            "and the residual hardly grows with a slow sensor (benchmarks/"
            "controller_input.py); use its lags from 1"]
           if "lambda_controller" in present
           and 0 in ref.input_lags_[present.index("lambda_controller")] else []),
    }
    save(model, output_path, metadata)
    return {"kind": "training", "version": 1,
            "model": str(output_path), "inputs": present, "output": output,
            "channel_map": cmap.name if cmap is not None else None,
            "trips": len(recs),
            "delays": delays, "input_lags": ref.input_lags_,
            "output_lags": ref.output_lags_, "hidden": list(hidden), "trainer": trainer,
            "linear_term": bool(linear_term),
            "committee": len(model.members_) if committee else None,
            "restart_scores": None if committee else list(ref.restart_scores_),
            "metrics": ref.metrics_, "closed_loop_fit_percent_train": fit_sim,
            "closed_loop_fit_percent_test": fit_test, "closed_loop_stability": stability,
            "stop": ref.history_.stop, "epochs": len(ref.history_.train),
            "notes": notes, "warnings": metadata["warnings"]}
