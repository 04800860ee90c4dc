"""The NARX configuration search of thesis Table 4.8, serial or on dask.distributed.

Every row trains one configuration with a seed derived from the row alone, inside a task that
pins its BLAS threads to one (threadpoolctl), so the table does not depend on the number of
workers. Scores per row: open-loop R on train / validation / test and the MSE on the [0, 1]
scale (as the thesis reports them), plus the closed-loop simulation fit % on the test blocks,
which the thesis did not report but which decides the residuals' quality.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from o2diag._parallel import map_tasks
from o2diag.exceptions import ParameterError

__all__ = ["THESIS_GRID", "SweepConfig", "SweepRow", "run_sweep", "sweep_csv"]


@dataclass(frozen=True)
class SweepConfig:
    """One row of the grid.

    Attributes
    ----------
    number : row number (the thesis's model #)
    delay : input and feedback delays [samples]
    hidden : neurons per hidden layer
    learning_rate : recorded for every row, used by ``gdx`` only (DESIGN.md §6)
    trainer : ``lm``, ``br``, ``scg`` or ``gdx``
    """

    number: int
    delay: int
    hidden: tuple[int, ...]
    learning_rate: float
    trainer: str


def _grid() -> tuple[SweepConfig, ...]:
    rows = [(1, 3, (10,), .2, "lm"), (2, 3, (15,), .2, "lm"), (3, 3, (20,), .2, "lm"),
            (4, 3, (10, 10), .2, "lm"), (5, 3, (15, 15), .2, "lm"), (6, 3, (10,), .2, "gdx"),
            (8, 3, (20,), .2, "gdx"), (9, 3, (10, 10), .2, "gdx"), (10, 3, (15, 15), .2, "gdx"),
            (11, 3, (10,), .2, "br"), (12, 3, (20,), .2, "br"), (13, 4, (20,), .2, "lm"),
            (14, 5, (20,), .2, "lm"), (15, 5, (20,), .2, "scg"), (16, 5, (30,), .2, "lm"),
            (17, 5, (30,), .2, "scg"), (18, 5, (15, 15), .2, "lm"), (19, 5, (20, 20), .2, "lm"),
            (20, 5, (15, 15), .4, "lm"), (21, 5, (15, 15), .1, "lm"),
            (22, 5, (20, 20), .2, "br"), (23, 5, (20, 20), .2, "scg"),
            (24, 5, (30, 30), .2, "scg"), (25, 5, (20, 20), .2, "gdx"),
            (26, 5, (13, 13), .2, "lm"), (27, 5, (12, 12), .2, "lm"), (28, 5, (8, 8), .2, "lm"),
            (29, 5, (10, 10), .2, "lm"), (30, 8, (20,), .2, "lm")]
    return tuple(SweepConfig(*r) for r in rows)


#: The 29 configurations of thesis Table 4.8 (row 7 is missing in the thesis).
THESIS_GRID = _grid()


@dataclass(frozen=True)
class SweepRow:
    """Scores of one configuration.

    Attributes
    ----------
    number, delay, hidden, learning_rate, trainer : the configuration
    r_train, r_validation, r_test : open-loop Pearson R per block
    mse : open-loop MSE on the [0, 1] scale over all blocks
    closed_loop_fit_test : closed-loop simulation fit % on the test blocks
    epochs : epochs run; stop : why training stopped; seconds : training time
    """

    number: int
    delay: int
    hidden: tuple[int, ...]
    learning_rate: float
    trainer: str
    r_train: float
    r_validation: float
    r_test: float
    mse: float
    closed_loop_fit_test: float
    epochs: int
    stop: str
    seconds: float


def _run_one(task: tuple[SweepConfig, int, int], us: list[Any], ys: list[Any]) -> SweepRow:
    config, epochs, seed = task
    from o2diag.narx.model import NARX

    t0 = time.perf_counter()
    model = NARX(config.delay, config.delay, config.hidden, trainer=config.trainer,
                 epochs=epochs, learning_rate=config.learning_rate,
                 max_fail=0 if config.trainer == "br" else 6,
                 random_state=seed).fit(us, ys)
    seconds = time.perf_counter() - t0
    fit = test_block_fit(model, us, ys)
    m = model.metrics_
    n_all = sum(v["n"] for v in m.values())
    mse = sum(v["mse"] * v["n"] for v in m.values()) / max(n_all, 1)
    return SweepRow(config.number, config.delay, config.hidden, config.learning_rate,
                    config.trainer, m["train"]["R"], m.get("val", {}).get("R", float("nan")),
                    m.get("test", {}).get("R", float("nan")), mse, fit,
                    len(model.history_.train), model.history_.stop, seconds)


def test_block_fit(model: Any, us: Sequence[Any], ys: Sequence[Any]) -> float:
    """Closed-loop simulation fit % (MATLAB's ``compare``) on the test blocks: the last 15 % of
    every segment, which the training never fitted (``divideblock``), each simulated freely
    from its measured initial window.

    Parameters
    ----------
    model : NARX
        A trained model.
    us, ys : lists of arrays
        The training data's input and output segments.
    """
    from o2diag.ident import fit_percent
    from o2diag.prep.segments import block_split_indices

    k = model.max_lag_
    meas, sims = [], []
    for u, y in zip(us, ys, strict=True):
        test = block_split_indices(y.size - k, (0.7, 0.15, 0.15))[2]
        lo = k + test.start
        if test.stop - test.start < 2:
            continue
        seg_u, seg_y = u[lo - k:], y[lo - k:]
        sims.append(np.asarray(model.simulate(seg_u, seg_y[:k]))[k:])
        meas.append(seg_y[k:])
    return fit_percent(np.concatenate(meas), np.concatenate(sims)) if meas else float("nan")


def run_sweep(us: Sequence[Any], ys: Sequence[Any], configs: Sequence[SweepConfig] = THESIS_GRID,
              epochs: int = 200, random_state: int = 0, workers: int | None = None,
              scheduler: str | None = None,
              progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None
              ) -> list[SweepRow]:
    """Train every configuration and score it.

    Parameters
    ----------
    us, ys : lists of arrays
        Input segments (n, n_inputs) and output segments.
    configs : sequence of SweepConfig
        The grid; default the thesis's Table 4.8.
    epochs : int
        Epoch cap for every trainer (200 by default, see the issue's time budget).
    random_state : int
        Row i trains with seed ``random_state + number``.
    workers : int, optional
        Start a local dask cluster with this many single-threaded workers.
    scheduler : str, optional
        Address of an existing dask scheduler (instead of ``workers``).
    progress : callable, optional
        Wraps the iteration over finished rows (a progress bar).
    """
    if not configs:
        raise ParameterError("the sweep grid is empty")
    us_l, ys_l = [np.asarray(u, dtype=np.float64) for u in us], [np.asarray(y, np.float64)
                                                                  for y in ys]
    tasks = [(c, epochs, random_state + c.number) for c in configs]
    return list(map_tasks(_run_one, tasks, (us_l, ys_l), workers, scheduler, progress))


def sweep_csv(rows: Sequence[SweepRow]) -> str:
    """The rows in Table 4.8's layout as CSV text.

    Parameters
    ----------
    rows : sequence of SweepRow
        From :func:`run_sweep`.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["#", "R train", "R val", "R test", "MSE", "delay", "hidden", "LR",
                     "trainer", "closed-loop fit test %", "epochs", "stop", "seconds"])
    for r in rows:
        d = asdict(r)
        writer.writerow([r.number, f"{r.r_train:.3f}", f"{r.r_validation:.3f}",
                         f"{r.r_test:.3f}", f"{r.mse:.4f}", r.delay,
                         "-".join(str(h) for h in r.hidden), r.learning_rate, r.trainer,
                         f"{r.closed_loop_fit_test:.1f}", r.epochs, d["stop"],
                         f"{r.seconds:.1f}"])
    return buf.getvalue()
