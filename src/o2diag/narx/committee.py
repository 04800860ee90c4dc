"""A cross-validation committee of NARX networks: one member per (structure, held-out fold,
seed), each trained on the data without its fold and stopped early by its closed-loop error
on that fold; the committee simulates as the median of its members' simulations.

Closed-loop NARX networks trained on a short record vary strongly with their initial weights
and structure; a single one chosen by a held-out score is a gamble on that score. The median
of many members trained on overlapping data is robust to the few that drift, needs no choice
among them, and uses every sample for training (each one is held out by one fold only). The
members' held-out scores are kept (``fold_rms_``, and ``fold_fit_`` as MATLAB's ``compare``
fit % on each member's own fold): together, the committee's cross-validated estimate of its
members' simulation error.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from o2diag._estimator import ParamsMixin
from o2diag.exceptions import NotFittedError, ParameterError
from o2diag.ident._data import FloatArray, as_segments
from o2diag.narx.model import NARX, paired_windows

__all__ = ["NARXCommittee"]


def _fit_member(task: tuple[dict[str, Any], list[FloatArray], list[FloatArray],
                            list[FloatArray], list[FloatArray]]) -> tuple[NARX, float, float]:
    """One member, its closed-loop RMS and fit % on its held-out fold."""
    from o2diag.ident import fit_percent
    from o2diag.narx.closed_training import squared_error

    params, us, ys, uv, yv = task
    member = NARX(**params).fit(us, ys, U_val=uv, y_val=yv)
    k = member.max_lag_
    meas, sims = [], []
    for u, y in zip(uv, yv, strict=True):
        if y.size > k:
            meas.append(y[k:])
            sims.append(np.asarray(member.simulate(u, y[:k]))[k:])
    if not meas:
        return member, float("nan"), float("nan")
    y_all, s_all = np.concatenate(meas), np.concatenate(sims)
    sse = squared_error(s_all, y_all)
    if not np.isfinite(sse):  # a member that runs away on its fold scores the worst
        return member, float("inf"), float("-inf")
    return member, float(np.sqrt(sse / y_all.size)), float(fit_percent(y_all, s_all))


class NARXCommittee(ParamsMixin):
    """Median of cross-validated NARX members.

    Parameters
    ----------
    structures : sequence of NARX, optional
        Unfitted prototypes (delays, layers, trainer, training mode…; default one, ``NARX()``,
        the thesis's Model 28); each gives ``folds × seeds`` members. Their ``division`` is
        ignored: every member validates on its held-out fold.
    folds : int
        Contiguous folds of every segment; member f trains on the rest (≥ 2).
    seeds : int
        Members per structure and fold, with ``random_state`` = the prototype's + 0 … seeds−1
        (times its ``restarts``, so that members with restarts share no initial weights:
        restart i of a NARX starts from its ``random_state + i``).
    workers : int, optional
        Train on a local dask cluster with this many single-threaded workers
        (:func:`o2diag._parallel.map_tasks`); the members are the same either way.
    """

    def __init__(self, structures: Sequence[NARX] | None = None, folds: int = 4,
                 seeds: int = 8, workers: int | None = None):
        self.structures = structures
        self.folds = folds
        self.seeds = seeds
        self.workers = workers

    def fit(self, U: ArrayLike | Sequence[ArrayLike], y: ArrayLike | Sequence[ArrayLike]
            ) -> NARXCommittee:
        """Train every member.

        Parameters
        ----------
        U : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y : array or a list of segments
            Output.
        """
        from o2diag._parallel import map_tasks

        structures = list(self.structures) if self.structures is not None else [NARX()]
        self.prototypes_ = structures
        if self.folds < 2 or self.seeds < 1 or not structures:
            raise ParameterError(f"folds = {self.folds} must be ≥ 2, seeds = {self.seeds} ≥ 1, "
                                 "and at least one structure given")
        segs = as_segments(U, y)
        tasks = []
        self.members_info_: list[dict[str, Any]] = []
        for s, proto in enumerate(structures):
            base = proto.get_params()
            for f in range(self.folds):
                us, ys, uv, yv = [], [], [], []
                for u, t in segs:
                    edges = np.linspace(0, t.size, self.folds + 1).astype(int)
                    a, b = edges[f], edges[f + 1]
                    uv.append(u[a:b])
                    yv.append(t[a:b])
                    for lo, hi in ((0, a), (b, t.size)):
                        if hi - lo > 0:
                            us.append(u[lo:hi])
                            ys.append(t[lo:hi])
                for seed in range(self.seeds):
                    params = {**base, "division": "none",
                              "random_state": int(base["random_state"])
                              + seed * int(base["restarts"])}
                    tasks.append((params, us, ys, uv, yv))
                    self.members_info_.append({"structure": s, "fold": f,
                                               "random_state": params["random_state"]})
        results = map_tasks(_fit_member, tasks, workers=self.workers)
        self.members_ = [m for m, _, _ in results]
        self.fold_rms_ = np.array([r for _, r, _ in results])
        self.fold_fit_ = np.array([f for _, _, f in results])
        self.n_features_in_ = segs[0][0].shape[1]
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "members_"):
            raise NotFittedError("this NARXCommittee is not fitted yet; call fit(U, y) first")

    def spread(self, U: ArrayLike, y_init: ArrayLike) -> tuple[FloatArray, FloatArray,
                                                              FloatArray]:
        """The committee's simulation of one segment with its members' spread: the median
        and the 25 % and 75 % quantiles over the members (an uncertainty band of λ̂).

        Parameters
        ----------
        U : array (n_samples, n_inputs)
            Inputs.
        y_init : array (≥ max_lag_,)
            The first measured outputs.
        """
        sims = self.member_simulations(U, y_init)
        q25, median, q75 = np.percentile(sims, [25, 50, 75], axis=0)
        return median, q25, q75

    @property
    def max_lag_(self) -> int:
        """The longest initial window among the members. [samples]"""
        if not hasattr(self, "members_"):
            raise NotFittedError("this NARXCommittee is not fitted yet; call fit(U, y) first")
        return max(m.max_lag_ for m in self.members_)

    def member_simulations(self, U: ArrayLike, y_init: ArrayLike) -> FloatArray:
        """Every member's closed-loop simulation of one segment, shape (n_members, n_samples).

        Parameters
        ----------
        U : array (n_samples, n_inputs)
            Inputs.
        y_init : array (≥ max_lag_,)
            The first measured outputs.
        """
        y0 = np.asarray(y_init, dtype=np.float64).ravel()
        k = self.max_lag_
        if y0.size < k:
            raise ParameterError(f"y_init has {y0.size} samples; the committee needs "
                                 f"max_lag_ = {k}")
        sims = np.array([m.simulate(U, y0) for m in self.members_])
        sims[:, :k] = y0[:k]
        return sims

    def simulate(self, U: ArrayLike | Sequence[ArrayLike],
                 y_init: ArrayLike | Sequence[ArrayLike]) -> FloatArray | list[FloatArray]:
        """Closed-loop simulation: the median over the members (each on its own past outputs).

        Parameters
        ----------
        U : array (n_samples, n_inputs) or a list of segments
            Inputs.
        y_init : array (≥ max_lag_,) or a list of them
            The first measured outputs of each segment; the result's first ``max_lag_``
            samples equal them.
        """
        multi, us, inits = paired_windows(U, y_init)
        outs = [np.median(self.member_simulations(u, yi), axis=0)
                for u, yi in zip(us, inits, strict=True)]
        return outs if multi else outs[0]
