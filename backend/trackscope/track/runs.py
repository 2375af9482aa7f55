"""Runs of a boolean mask: the one helper behind every "contiguous stretch" in the code.

Moving stretches of a run, finite stretches of a profile, exceedances of a limit, curves in a
curvature record and long stops are all runs of ``True`` in a mask, as ``(start, stop)`` index
pairs in Python's slice convention.
"""

from __future__ import annotations

import numpy as np

__all__ = ["mask_runs", "finite_runs"]


def mask_runs(mask, *, min_length: int = 1, split_before=None) -> list[tuple[int, int]]:
    """Index ranges of the contiguous ``True`` stretches of a 1-D mask.

    Parameters
    ----------
    mask : array_like of bool, shape (n,)
    min_length : int, optional
        Shortest run returned, samples (shorter runs are left out).
    split_before : array_like of bool, shape (n,), optional
        ``True`` at ``i`` starts a new run at ``i`` even when ``mask[i - 1]`` is True (e.g. where
        the distance jumps).

    Returns
    -------
    list of (int, int)
        ``(start, stop)`` of each run, ``mask[start:stop]`` all True, in order.
    """
    m = np.asarray(mask, dtype=bool)
    if m.size == 0:
        return []
    starts = m & ~np.concatenate(([False], m[:-1]))
    ends = m & ~np.concatenate((m[1:], [False]))
    if split_before is not None:
        cut = np.asarray(split_before, dtype=bool) & m
        starts |= cut
        ends |= m & np.concatenate((cut[1:], [False]))
    start_idx = np.flatnonzero(starts)
    stop_idx = np.flatnonzero(ends) + 1
    return [(int(a), int(b)) for a, b in zip(start_idx, stop_idx) if b - a >= min_length]


def finite_runs(values) -> list[tuple[int, int]]:
    """Index ranges of the contiguous finite stretches of a 1-D array.

    Parameters
    ----------
    values : array_like, shape (n,)

    Returns
    -------
    list of (int, int)
        ``(start, stop)`` pairs (Python slice convention) of each run of finite values, in order.
    """
    return mask_runs(np.isfinite(np.asarray(values, dtype=float)))
