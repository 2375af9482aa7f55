"""Running the two channels of an analysis side by side.

The vertical and lateral channels are independent from the filter model to the fitted vehicle,
and most of their time is spent in numpy, scipy and numba code that releases the GIL, so two
threads use both cores of a small machine (an hour's analysis: see docs/estimation-filter.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: Environment variable: the most threads one analysis uses (``1``: everything in the caller's thread).
THREADS_ENV = "TRACKSCOPE_ANALYSIS_THREADS"


def analysis_threads() -> int:
    """Threads one analysis may use: ``TRACKSCOPE_ANALYSIS_THREADS``, else 2 where the machine has 2+ cores."""
    raw = os.environ.get(THREADS_ENV, "").strip()
    if raw:
        try:
            return max(1, int(raw))
        except ValueError:
            pass
    return 2 if (os.cpu_count() or 1) > 1 else 1


def map_threads(fn: Callable[[T], R], items: Iterable[T],
                on_done: Callable[[int], None] | None = None) -> list[R]:
    """``[fn(x) for x in items]``, in up to :func:`analysis_threads` threads; results in order.

    Parameters
    ----------
    fn : callable
    items : iterable
    on_done : callable(n_done), optional
        Called in the caller's thread each time a call has finished, with the number finished
        (progress reports reach databases and queues, which expect their own thread).

    Returns
    -------
    list
        ``fn(x)`` per item.  An exception in any call is raised here, as the plain loop would.
    """
    items = list(items)
    n = min(len(items), analysis_threads())
    if n <= 1:
        out = []
        for x in items:
            out.append(fn(x))
            if on_done is not None:
                on_done(len(out))
        return out
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="trackscope-analysis") as pool:
        futures = [pool.submit(fn, x) for x in items]
        for k, _ in enumerate(as_completed(futures), start=1):
            if on_done is not None:
                on_done(k)
        return [f.result() for f in futures]
