"""The NARX estimator (thesis eq. 3.27): y(t) = f(y(t−1 … t−n_y), u(t−1 … t−n_u)).

Trained open loop (series-parallel: measured past outputs as regressors), run closed loop
(parallel: its own past outputs) by :meth:`NARX.simulate`. Delays count samples of the model
raster with MATLAB's convention (``5`` means lags 1 … 5, as ``narxnet(1:5, 1:5)``); a list
gives the lags of every input explicitly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from o2diag._estimator import ParamsMixin
from o2diag.exceptions import NotFittedError, ParameterError
from o2diag.ident._data import FloatArray, Segments, as_segments, tapped_delays
from o2diag.narx.closed_training import (
    closed_loop_stability,
    locally_unstable,
    squared_error,
    train_closed_loop,
)
from o2diag.narx.network import Network, nguyen_widrow
from o2diag.narx.trainers import TRAINERS, TrainingHistory, train
from o2diag.prep.segments import block_split_indices

__all__ = ["NARX", "paired_windows"]


def paired_windows(U: ArrayLike | Sequence[ArrayLike], y_init: ArrayLike | Sequence[ArrayLike]
                   ) -> tuple[bool, list[Any], list[Any]]:
    """Whether ``U`` is a list of segments, the segments, and one initial window for each
    (what a closed-loop ``simulate`` receives).

    Parameters
    ----------
    U : array (n_samples, n_inputs) or a list of segments
        Inputs.
    y_init : array or a list of them
        One initial window of measured outputs per segment.
    """
    multi = isinstance(U, list | tuple)
    us: list[Any] = list(U) if multi else [U]  # type: ignore[arg-type]
    inits: list[Any] = list(y_init) if isinstance(y_init, list | tuple) else [y_init]
    if len(us) != len(inits):
        raise ParameterError(f"{len(us)} input segment(s) but {len(inits)} initial windows")
    return multi, us, inits


def _lags(value: int | str | Sequence[int], what: str, least: int = 1,
          feedback: bool = False) -> list[int]:
    """The lags ``value`` names: a count n (lags 1 … n), or distinct lags ≥ ``least`` (0 for
    the inputs: the present sample, MATLAB's ``inputDelays = 0:n``); ``feedback``: the output's
    lags, where 0 or ``[]`` names none."""
    if isinstance(value, str):
        raise ParameterError(f"{what} {value!r} must be a number of lags, a list of lags or "
                             "'auto'")
    if isinstance(value, int | np.integer):
        if value < 1 and not (feedback and value == 0):
            raise ParameterError(f"{what} = {value} must be ≥ 1 (lags 1 … {what})"
                                 + ("; 0 for no output feedback" if feedback else ""))
        return list(range(1, int(value) + 1))
    lags = [int(v) for v in value]
    if (not lags and not feedback) or (lags and min(lags) < least) \
            or len(set(lags)) != len(lags):
        raise ParameterError(f"{what} {list(value)!r} must be distinct lags ≥ {least}")
    return sorted(lags)


class NARX(ParamsMixin):
    """NARX network with tapped delay lines, trained open loop, simulated closed loop.

    Parameters
    ----------
    input_delays : int, or a list of lags, or a list of those per input, or ``"auto"``
        (spans from the data's impulse responses, :mod:`o2diag.narx.lags`)
        Lags of the inputs in samples (``5`` = 1 … 5; in a list, 0 is the present sample,
        as MATLAB's ``inputDelays = 0:n``).
    output_delays : int or list of lags, or ``"auto"``
        Feedback lags of the output; ``0`` or ``[]``: none, a nonlinear FIR (MATLAB's
        ``timedelaynet``): it sees the inputs' history only, :meth:`simulate` equals
        :meth:`predict`, and it cannot run away.
    hidden : tuple of int
        Neurons per hidden layer (the thesis's Model 28: (8, 8)).
    activation : str
        Hidden-layer activation: ``"tanh"``, ``"sigmoid"``, ``"relu"`` or ``"linear"``.
    trainer : str
        ``"lm"``, ``"br"``, ``"scg"`` or ``"gdx"`` (MATLAB's trainlm, trainbr, trainscg,
        traingdx).
    epochs : int
        Largest number of epochs.
    max_fail : int
        Validation failures before stopping (``br`` ignores validation, as trainbr).
    learning_rate : float
        ``gdx`` only.
    division : str
        ``"block"``: per segment, contiguous 70 / 15 / 15 % train / validation / test (the
        thesis's divideblock); ``"none"``: everything trains (explicit validation data may
        be given to :meth:`fit`).
    scaling_range : tuple of float
        Min-max target range (thesis eq. 4.5: (0, 1); MATLAB's mapminmax: (−1, 1)).
    restarts : int
        Trainings from different initial weights, each the whole way (open loop, then
        closed loop with ``training="closed"``); the one with the smallest closed-loop
        simulation error on the estimation data (training and validation blocks, or the
        explicit validation data; never the test blocks) is kept, a locally stable one
        before any that is not (``restart_scores_``).
    random_state : int
        Seed of the initial weights; restart i starts from ``random_state + i``, so each
        restart is reproduced by one network with that seed.
    training : str
        ``"open"`` (series-parallel only) or ``"closed"``: after the open-loop training,
        Levenberg–Marquardt on the closed-loop simulation error with dynamic derivatives
        (:mod:`o2diag.narx.closed_training`).
    closed_loop_epochs : int
        Largest number of closed-loop epochs.
    regressor_margin : float or None
        With a number, the network sees its fed-back output taps bounded to the training
        blocks' range widened by this share of it on each side (the inputs' taps as they
        are); ``None`` (default): unbounded, as MATLAB's narxnet. Where the output is
        physically bounded near what training saw (an overflow, a clamp), a margin of about
        0.1 keeps a simulation that leaves the range from extrapolating on saturated neurons
        (Cascaded Tanks: 0.427 V instead of 0.445 V); where a test leaves the training range
        for long (an unseen WLTC's idle), it can hold the simulation at the edge, so it is
        not the default (``benchmarks/narx_wltc_quality.py``).
    linear_term : bool
        True: each hidden layer gets one linear neuron beside its nonlinear ones, so the
        network is a linear function of its regressors plus the nonlinear part (MATLAB's
        ``idSigmoidNetwork`` with its linear term): outside the training data's range it
        extrapolates along the linear part instead of on saturated neurons. False
        (default): MATLAB narxnet's plain network.

    Attributes
    ----------
    theta_ : array
        The network's weights.
    network_ : Network
    history_ : TrainingHistory
        Of the kept restart (its closed-loop fine-tuning: ``closed_loop_history_``).
    restart_scores_ : list of float
        Each restart's mean squared closed-loop simulation error on the estimation data
        (scaled output); ``restart_stability_`` each one's ``closed_loop_stability_``;
        ``chosen_restart_`` the index of the kept one: the smallest error among the restarts
        whose closed loop is locally stable (spectral radius above 1 on at most
        :data:`~o2diag.narx.closed_training.LOCALLY_UNSTABLE_SHARE` of the training steps),
        among all where none is.
    scale_min_, scale_max_ : arrays
        Min-max scaling of [inputs …, output], fitted on the training blocks.
    lag_selection_ : dict or None
        What ``"auto"`` lags were chosen from (:func:`~o2diag.narx.lags.data_lags`).
    closed_loop_stability_ : dict
        Spectral radius of the linearized closed loop along its simulation of the training
        blocks (:func:`~o2diag.narx.closed_training.closed_loop_stability`).
    metrics_ : dict
        Open-loop R and MSE (scaled) on train / validation / test.
    """

    def __init__(self, input_delays: int | str | Sequence[Any] = 5,
                 output_delays: int | str | Sequence[int] = 5, hidden: tuple[int, ...] = (8, 8),
                 activation: str = "tanh", trainer: str = "lm", epochs: int = 1000,
                 max_fail: int = 6, learning_rate: float = 0.01, division: str = "block",
                 scaling_range: tuple[float, float] = (0.0, 1.0), restarts: int = 1,
                 random_state: int = 0, training: str = "open", closed_loop_epochs: int = 50,
                 regressor_margin: float | None = None, linear_term: bool = False):
        self.input_delays = input_delays
        self.output_delays = output_delays
        self.hidden = hidden
        self.activation = activation
        self.trainer = trainer
        self.epochs = epochs
        self.max_fail = max_fail
        self.learning_rate = learning_rate
        self.division = division
        self.scaling_range = scaling_range
        self.restarts = restarts
        self.random_state = random_state
        self.training = training
        self.closed_loop_epochs = closed_loop_epochs
        self.regressor_margin = regressor_margin
        self.linear_term = linear_term

    # --- structure ---------------------------------------------------------------------
    def _input_lags(self, n_inputs: int) -> list[list[int]]:
        spec = self.input_delays
        if isinstance(spec, str | int | np.integer):
            return [_lags(spec, "input_delays")] * n_inputs
        items = list(spec)
        if items and all(isinstance(v, int | np.integer) for v in items):
            return [_lags([int(v) for v in items], "input_delays", 0)] * n_inputs
        if len(items) != n_inputs:
            raise ParameterError(f"input_delays has {len(items)} entries for {n_inputs} inputs")
        return [_lags(v, f"input_delays[{j}]", 0) for j, v in enumerate(items)]

    @property
    def max_lag_(self) -> int:
        """Largest lag: the length of the initial window of :meth:`simulate`. [samples]"""
        self._check_fitted()
        return int(max(self.output_lags_ + [lag for lj in self.input_lags_ for lag in lj]))

    def _check_fitted(self) -> None:
        if not hasattr(self, "theta_"):
            raise NotFittedError("this NARX is not fitted yet; call fit(U, y) first")

    def _scale(self, segs: Segments) -> Segments:
        lo, hi = self.scale_min_, self.scale_max_
        a, b = self.scaling_range
        span = np.where(hi > lo, hi - lo, 1.0)
        out = []
        for u, y in segs:
            us = a + (b - a) * (u - lo[:-1]) / span[:-1]
            ys = a + (b - a) * (y - lo[-1]) / span[-1]
            out.append((us, ys))
        return out

    def _unscale_y(self, y: FloatArray) -> FloatArray:
        a, b = self.scaling_range
        lo, hi = self.scale_min_[-1], self.scale_max_[-1]
        span = hi - lo if hi > lo else 1.0
        return lo + (y - a) * span / (b - a)

    def regressor_bounds(self) -> tuple[float, float]:
        """Bounds of the network's tapped delays on the scaled scale (±inf without a
        ``regressor_margin``)."""
        if self.regressor_margin is None:
            return -np.inf, np.inf
        if self.regressor_margin < 0:
            raise ParameterError(f"regressor_margin = {self.regressor_margin} must be ≥ 0 "
                                 "or None")
        a, b = self.scaling_range
        m = float(self.regressor_margin) * (b - a)
        return a - m, b + m

    def _bounded(self, x: FloatArray) -> FloatArray:
        """Scaled regressors as the network sees them: the fed-back output taps (the first
        columns) bounded (:meth:`regressor_bounds`), the inputs' taps as they are."""
        lo, hi = self.regressor_bounds()
        if not np.isfinite(lo):
            return x
        n = len(self.output_lags_)
        return np.column_stack([np.clip(x[:, :n], lo, hi), x[:, n:]])

    def _regressors(self, segs: Segments) -> list[tuple[FloatArray, FloatArray]]:
        out = []
        for u, y in segs:
            phi, t = tapped_delays(u, y, self.output_lags_, self.input_lags_)
            out.append((self._bounded(phi), t))
        return out

    # --- training ----------------------------------------------------------------------
    def fit(self, U: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike],
            U_val: ArrayLike | Sequence[ArrayLike] | None = None,
            y_val: ArrayLike | Sequence[ArrayLike] | None = None,
            mode: str | None = None) -> NARX:
        """Train open loop (series-parallel), then closed loop when asked.

        Parameters
        ----------
        U : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y : array (n_samples,) or a list of segments
            Measured output.
        U_val, y_val : arrays or lists, optional
            Explicit validation data (with ``division="none"``).
        mode : str, optional
            ``"open"`` or ``"closed"``; default the constructor's ``training``.
        """
        mode = mode or self.training
        if mode not in ("open", "closed"):
            raise ParameterError(f"training mode {mode!r} must be 'open' or 'closed'")
        if self.trainer not in TRAINERS:
            raise ParameterError(f"trainer {self.trainer!r} must be one of "
                                 f"{', '.join(TRAINERS)}")
        if self.division not in ("block", "none"):
            raise ParameterError(f"division {self.division!r} must be 'block' or 'none'")
        if self.restarts < 1:
            raise ParameterError(f"restarts = {self.restarts} must be ≥ 1")
        segs = as_segments(U, y)
        n_inputs = segs[0][0].shape[1]
        self.lag_selection_ = None
        if "auto" in (self.input_delays, self.output_delays):
            from o2diag.narx.lags import data_lags

            self.lag_selection_ = data_lags([u for u, _ in segs], [t for _, t in segs])
        self.output_lags_ = (self.lag_selection_["output_lags"]
                             if self.output_delays == "auto" and self.lag_selection_
                             else _lags(self.output_delays, "output_delays", feedback=True))
        self.input_lags_ = (self.lag_selection_["input_lags"]
                            if self.input_delays == "auto" and self.lag_selection_
                            else self._input_lags(n_inputs))
        self.n_features_in_ = n_inputs
        # per segment: contiguous train / validation / test blocks of the regression rows
        raw_rows = [tapped_delays(u, t, self.output_lags_, self.input_lags_)[0].shape[0]
                    for u, t in segs]
        fractions = (0.7, 0.15, 0.15) if self.division == "block" else (1.0, 0.0, 0.0)
        splits = [block_split_indices(n, fractions) for n in raw_rows]
        start = max(self.output_lags_ + [lag for lj in self.input_lags_ for lag in lj])
        train_samples = np.vstack([np.column_stack([u, t])[start: start + s[0].stop]
                                   for (u, t), s in zip(segs, splits, strict=True)
                                   if s[0].stop > 0])
        self.scale_min_ = np.nanmin(train_samples, axis=0)
        self.scale_max_ = np.nanmax(train_samples, axis=0)
        scaled = self._scale(segs)
        parts = self._regressors(scaled)
        pick = {name: [] for name in ("train", "val", "test")}  # type: dict[str, list[Any]]
        for (phi, tgt), sl in zip(parts, splits, strict=True):
            for name, s in zip(("train", "val", "test"), sl, strict=True):
                pick[name].append((phi[s], tgt[s]))
        data = {k: (np.vstack([p for p, _ in v]), np.concatenate([t for _, t in v]))
                for k, v in pick.items()}
        if U_val is not None and y_val is not None:
            val_segs = self._scale(as_segments(U_val, y_val))
            vparts = self._regressors(val_segs)
            data["val"] = (np.vstack([p for p, _ in vparts]),
                           np.concatenate([t for _, t in vparts]))
        x_tr, t_tr = data["train"]
        if x_tr.shape[0] < 10:
            raise ParameterError(f"only {x_tr.shape[0]} training rows; more data or shorter "
                                 "delays are needed")
        net = Network(x_tr.shape[1], tuple(int(h) for h in self.hidden), self.activation,
                      n_linear=int(bool(self.linear_term)))
        x_v, t_v = data["val"]
        train_scaled = [(u[: start + s[0].stop], t[: start + s[0].stop])
                        for (u, t), s in zip(scaled, splits, strict=True) if s[0].stop > 0]
        val_scaled = [(u[s[1].start: start + s[1].stop], t[s[1].start: start + s[1].stop])
                      for (u, t), s in zip(scaled, splits, strict=True)
                      if s[1].stop - s[1].start > start]
        if U_val is not None and y_val is not None:
            val_scaled = self._scale(as_segments(U_val, y_val))
        # every restart is trained the whole way (open loop, then closed loop where asked) and
        # scored by its free-run error on the estimation data (training and validation
        # blocks; never the test blocks): closed-loop fine-tuning reorders the restarts, so
        # choosing before it keeps one that the fine-tuning may not rescue
        judged = train_scaled + val_scaled
        self.restart_scores_: list[float] = []
        self.restart_stability_: list[dict[str, float]] = []
        best: tuple[tuple[bool, float, int], FloatArray, TrainingHistory,
                    TrainingHistory | None] | None = None
        for restart in range(self.restarts):
            # restart i is the network that random_state + i alone gives
            theta0 = nguyen_widrow(net, np.random.default_rng(int(self.random_state) + restart))
            theta, hist = train(self.trainer, theta0, net, x_tr, t_tr,
                                x_v if t_v.size else None, t_v if t_v.size else None,
                                self.epochs, self.max_fail, self.learning_rate)
            self.theta_, self.network_ = theta, net
            closed_hist = None
            if mode == "closed":
                self.theta_, closed_hist = train_closed_loop(self, train_scaled, val_scaled,
                                                             self.closed_loop_epochs,
                                                             self.max_fail)
            sim_err = self._simulation_error(judged)
            stability = closed_loop_stability(self, train_scaled)
            self.restart_scores_.append(sim_err)
            self.restart_stability_.append(stability)
            # a locally unstable closed loop is kept only where every restart is one
            key = (locally_unstable(stability), sim_err, restart)
            if best is None or key < best[0]:
                best = (key, self.theta_, hist, closed_hist)
        assert best is not None
        self.theta_, self.history_ = best[1], best[2]
        if best[3] is not None:
            self.closed_loop_history_ = best[3]
        else:  # an open-loop refit keeps no fine-tuning history of an earlier fit
            self.__dict__.pop("closed_loop_history_", None)
        self.chosen_restart_ = best[0][2]
        self.closed_loop_stability_ = self.restart_stability_[self.chosen_restart_]
        self.metrics_ = {}
        for name, (xs, ts) in data.items():
            if ts.size:
                pred = net.forward(self.theta_, xs)
                r = float(np.corrcoef(ts, pred)[0, 1]) if ts.size > 2 else float("nan")
                self.metrics_[name] = {"R": r, "mse": float(np.mean((ts - pred) ** 2)),
                                       "n": int(ts.size)}
        return self

    def _simulation_error(self, scaled: Segments) -> float:
        """Mean squared free-run error over the simulated samples (after each segment's
        initial window) of scaled segments; ``inf`` where a simulation runs away."""
        k = self.max_lag_
        err, n = 0.0, 0
        for u, t in scaled:
            sim = self._simulate_scaled(u, t[:k])
            err += squared_error(sim[k:], t[k:])
            n += max(t.size - k, 0)
        return err / max(n, 1) if np.isfinite(err) else float("inf")

    def _simulate_scaled(self, u: FloatArray, y_init: FloatArray) -> FloatArray:
        from o2diag.narx.closed_loop import ACTIVATION_CODES, simulate_closed_pre

        k = y_init.size
        if len(self.network_.sizes) > 2 and u.shape[0] > k:
            # the first layer's input part does not depend on the feedback: all steps at once
            (w1, b1) = self.network_.unpack(self.theta_)[0]
            n = u.shape[0]
            pre = np.tile(b1, (n - k, 1))
            col = len(self.output_lags_)
            by_lag: dict[int, tuple[list[int], list[int]]] = {}
            for j, lags in enumerate(self.input_lags_):  # regressor column of (input, lag)
                for lag in lags:
                    by_lag.setdefault(lag, ([], []))[0].append(j)
                    by_lag[lag][1].append(col)
                    col += 1
            every = list(range(u.shape[1]))
            for lag, (inputs, cols) in by_lag.items():  # one small product per lag
                block = u[k - lag: n - lag] if inputs == every else u[k - lag: n - lag, inputs]
                pre += block @ w1[:, cols].T
            return simulate_closed_pre(self.theta_, np.asarray(self.network_.sizes, np.int64),
                                       ACTIVATION_CODES[self.activation], pre,
                                       np.ascontiguousarray(y_init, dtype=np.float64),
                                       np.asarray(self.output_lags_, dtype=np.int64),
                                       *self.regressor_bounds(), self.network_.n_linear)
        from o2diag.narx.closed_loop import simulate_closed

        flat = np.asarray([lag for lj in self.input_lags_ for lag in lj], dtype=np.int64)
        offsets = np.cumsum([0] + [len(lj) for lj in self.input_lags_]).astype(np.int64)
        return simulate_closed(self.theta_, np.asarray(self.network_.sizes, dtype=np.int64),
                               ACTIVATION_CODES[self.activation], np.ascontiguousarray(u),
                               np.ascontiguousarray(y_init, dtype=np.float64),
                               np.asarray(self.output_lags_, dtype=np.int64), flat, offsets,
                               *self.regressor_bounds(), self.network_.n_linear)

    # --- use ---------------------------------------------------------------------------
    def predict(self, U: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike]
                ) -> FloatArray | list[FloatArray]:
        """One-step-ahead prediction (open loop) from measured past outputs.

        Parameters
        ----------
        U : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y : array or a list of segments
            Measured output; the first ``max_lag_`` samples of each segment are returned as
            measured.
        """
        self._check_fitted()
        segs = as_segments(U, y)
        outs = []
        for (_u, t), (us, ts) in zip(segs, self._scale(segs), strict=True):
            phi, _ = tapped_delays(us, ts, self.output_lags_, self.input_lags_)
            phi = self._bounded(phi)
            pred = t.copy()
            if phi.shape[0]:
                pred[t.size - phi.shape[0]:] = self._unscale_y(self.network_.forward(self.theta_,
                                                                                     phi))
            outs.append(pred)
        return outs if isinstance(U, list | tuple) else outs[0]

    def simulate(self, U: ArrayLike | Sequence[ArrayLike],
                 y_init: ArrayLike | Sequence[ArrayLike]) -> FloatArray | list[FloatArray]:
        """Closed-loop (parallel) simulation: the network feeds on its own past outputs.

        Parameters
        ----------
        U : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y_init : array (≥ max_lag_,) or a list of them
            The first measured outputs of each segment (longer arrays are cut to
            ``max_lag_``); the result's first ``max_lag_`` samples equal them.
        """
        self._check_fitted()
        multi, us, inits = paired_windows(U, y_init)
        outs = []
        k = self.max_lag_
        for u, yi in zip(us, inits, strict=True):
            ua = np.asarray(u, dtype=np.float64)
            ua = ua[:, None] if ua.ndim == 1 else ua
            y0 = np.asarray(yi, dtype=np.float64).ravel()
            if y0.size < k:
                raise ParameterError(f"y_init has {y0.size} samples; the model needs "
                                     f"max_lag_ = {k}")
            dummy = np.zeros(ua.shape[0])
            dummy[:k] = y0[:k]
            (us_, ys_), = self._scale([(ua, dummy)])
            sim = self._simulate_scaled(us_, ys_[:k])
            out = self._unscale_y(sim)
            out[:k] = y0[:k]
            outs.append(out)
        return outs if multi else outs[0]
