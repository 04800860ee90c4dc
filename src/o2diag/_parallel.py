"""One way to run independent tasks: serially, on a local dask cluster, or on an existing
scheduler (DESIGN.md §4, "Parallel work").

Each task pins its BLAS threads to one (threadpoolctl), so results do not depend on the
number of workers; results come back in the order of the items.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

from o2diag.exceptions import ParameterError

__all__ = ["map_tasks"]


def _pinned(fn: Callable[..., Any], item: Any, *shared: Any) -> Any:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return fn(item, *shared)


#: How long a client waits for a dask scheduler before giving up [s].
SCHEDULER_TIMEOUT = 10.0


def map_tasks(fn: Callable[..., Any], items: Sequence[Any], shared: tuple[Any, ...] = (),
              workers: int | None = None, scheduler: str | None = None,
              progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None) -> list[Any]:
    """``[fn(item, *shared) for item in items]``, serially or on dask.distributed.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the workers).
    items : sequence
        One task per item.
    shared : tuple
        Arguments every task receives (broadcast once to every worker).
    workers : int, optional
        Start a local cluster with this many single-threaded worker processes.
    scheduler : str, optional
        Address of an existing dask scheduler (instead of ``workers``).
    progress : callable, optional
        Wraps the iteration over finished tasks (a progress bar).
    """
    wrap = progress or (lambda it: it)
    if workers is None and scheduler is None:
        return list(wrap(_pinned(fn, item, *shared) for item in items))
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        if workers is None or workers < 1:
            raise ParameterError(f"workers = {workers} must be ≥ 1")
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0")  # any free port, no clash
    try:
        client = Client(cluster if cluster is not None else scheduler,
                        timeout=SCHEDULER_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:  # unreachable or malformed address
        if cluster is not None:
            cluster.close()
        raise ParameterError(f"cannot reach the dask scheduler {scheduler or 'started here'} "
                             f"within {SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}: "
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
        if cluster is not None:
            cluster.close()
