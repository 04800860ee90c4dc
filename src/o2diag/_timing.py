"""Wall time per pipeline stage, added up where the work is done.

A stage's caller passes the dict that collects the times; nothing is kept between calls, and
the numbers a stage computes do not depend on whether it is timed.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from time import perf_counter

__all__ = ["timed"]


@contextmanager
def timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    """Add the wall time of the ``with`` block to ``timings[stage]``.

    Parameters
    ----------
    timings : dict
        Wall time per stage, added to. [s]
    stage : str
        The stage's name.
    """
    start = perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + perf_counter() - start

