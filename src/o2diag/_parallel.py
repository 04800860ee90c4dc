"""One way to run independent tasks: serially, on a pool of local worker processes, or on an
existing dask scheduler (DESIGN.md §4, "Parallel work").

Each task pins its BLAS threads to one (threadpoolctl), so results do not depend on the
number of workers; results come back in the order of the items.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from o2diag.exceptions import ParameterError

__all__ = ["available_cores", "map_tasks"]


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _pinned(fn: Callable[..., Any], item: Any, *shared: Any) -> Any:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return fn(item, *shared)


#: How long a client waits for a dask scheduler before giving up [s].
SCHEDULER_TIMEOUT = 10.0


def map_tasks(fn: Callable[..., Any], items: Sequence[Any], shared: tuple[Any, ...] = (),
              workers: int | None = None, scheduler: str | None = None,
              progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None) -> list[Any]:
    """``[fn(item, *shared) for item in items]``, serially, on local worker processes or on
    dask.distributed.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the workers).
    items : sequence
        One task per item.
    shared : tuple
        Arguments every task receives (sent with each task to local workers, broadcast once
        to every dask worker).
    workers : int, optional
        Run on a pool of this many single-threaded local worker processes (at most one per
        item); None or 1: serially, in this process.
    scheduler : str, optional
        Address of an existing dask scheduler (instead of ``workers``).
    progress : callable, optional
        Wraps the iteration over finished tasks (a progress bar).
    """
    wrap = progress or (lambda it: it)
    if workers is not None and workers < 1:
        raise ParameterError(f"workers = {workers} must be ≥ 1")
    if scheduler is not None:
        return _on_dask(fn, items, shared, scheduler, wrap)
    if workers is None or workers == 1 or len(items) < 2:
        return list(wrap(_pinned(fn, item, *shared) for item in items))
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # fork where the system has it: a worker starts at once with what this process imported
    # (and its environment); elsewhere a fresh interpreter
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    out: list[Any] = [None] * len(items)
    with ProcessPoolExecutor(max_workers=min(workers, len(items)),
                             mp_context=multiprocessing.get_context(method)) as pool:
        futures = {pool.submit(_pinned, fn, item, *shared): i for i, item in enumerate(items)}
        for fut in wrap(as_completed(futures)):
            out[futures[fut]] = fut.result()
    return out


def _on_dask(fn: Callable[..., Any], items: Sequence[Any], shared: tuple[Any, ...],
             scheduler: str, wrap: Callable[[Iterable[Any]], Iterable[Any]]) -> list[Any]:
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:  # unreachable or malformed address
        raise ParameterError(f"cannot reach the dask scheduler {scheduler} within "
                             f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:200]})") from None
    try:
        data = [client.scatter(s, broadcast=True) for s in shared]
        futures = [client.submit(_pinned, fn, item, *data, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list[Any] = [None] * len(futures)
        for fut in wrap(as_completed(futures)):
            out[index[fut.key]] = fut.result()
        return out
    finally:
        client.close()
