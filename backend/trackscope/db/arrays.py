"""Compact float arrays in the database: little-endian float32 blobs on a regular distance grid.

A profile of an 80 km line on the 0.25 m grid has 320 000 points: 1.25 MB per column as float32,
decoded with :func:`numpy.frombuffer` without copying, sliced by index arithmetic.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

DTYPE = "<f4"


def encode(values: np.ndarray, dtype: str = DTYPE) -> bytes:
    """Array -> bytes (NaN kept)."""
    return np.ascontiguousarray(np.asarray(values, dtype=dtype)).tobytes()


def decode(data: bytes, dtype: str = DTYPE) -> np.ndarray:
    """Bytes -> read-only array (no copy)."""
    return np.frombuffer(data, dtype=dtype)


def regular_grid(distance_m: np.ndarray, grid_m: float = 0.25) -> tuple[float, float] | None:
    """``(start_m, step_m)`` when ``distance_m`` is ``start + i * step`` to 1 mm, else None."""
    d = np.asarray(distance_m, dtype=float)
    if d.size == 0:
        return (0.0, grid_m)
    if d.size == 1:
        return (float(d[0]), grid_m)
    step = float(np.median(np.diff(d)))
    if not math.isfinite(step) or step <= 0:
        return None
    ideal = d[0] + step * np.arange(d.size)
    if np.max(np.abs(ideal - d)) > 1e-3:
        return None
    return float(d[0]), step


def index_range(start_m: float, step_m: float, n: int, from_m: float | None, to_m: float | None) -> tuple[int, int]:
    """Half-open index range ``[i0, i1)`` of grid points within ``[from_m, to_m]``."""
    i0 = 0 if from_m is None else max(0, int(math.ceil((from_m - start_m) / step_m - 1e-9)))
    i1 = n if to_m is None else min(n, int(math.floor((to_m - start_m) / step_m + 1e-9)) + 1)
    return i0, max(i0, i1)


def _nan_to_none(a: np.ndarray, decimals: int) -> list[Any]:
    out = np.round(a.astype(float), decimals)
    return [None if not math.isfinite(v) else v for v in out.tolist()]


def downsample(
    distance_m: np.ndarray, columns: dict[str, np.ndarray], max_points: int
) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]], bool]:
    """Bucket downsampling that keeps spikes: each bucket gives its first distance, the mean value and
    the min / max envelope (NaN-aware; an all-NaN bucket stays NaN).

    Parameters
    ----------
    distance_m : ndarray, shape (n,)
    columns : dict of name -> ndarray, shape (n,)
    max_points : int
        Maximum number of output points (>= 2).

    Returns
    -------
    distance_m : ndarray, shape (m,)
    columns : dict of name -> (value, min or None, max or None)
    downsampled : bool
    """
    n = distance_m.size
    if n <= max_points:
        return distance_m, {k: (v, None, None) for k, v in columns.items()}, False
    bucket = int(math.ceil(n / max_points))
    m = n // bucket
    usable = m * bucket
    tail = n - usable
    out_d = distance_m[:usable:bucket]
    if tail:
        out_d = np.append(out_d, distance_m[usable])
    out: dict[str, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]] = {}
    with np.errstate(all="ignore"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for name, v in columns.items():
                v = np.asarray(v, dtype=np.float32)
                blocks = v[:usable].reshape(m, bucket)
                mean = np.nanmean(blocks, axis=1)
                lo = np.nanmin(blocks, axis=1)
                hi = np.nanmax(blocks, axis=1)
                if tail:
                    rest = v[usable:]
                    mean = np.append(mean, np.nanmean(rest))
                    lo = np.append(lo, np.nanmin(rest))
                    hi = np.append(hi, np.nanmax(rest))
                out[name] = (mean, lo, hi)
    return out_d, out, True


def to_json_list(a: np.ndarray | None, decimals: int = 3) -> list[Any] | None:
    """ndarray -> JSON list with NaN as None."""
    if a is None:
        return None
    return _nan_to_none(np.asarray(a), decimals)


#: Points per bucket of the stored envelope level (4 m on the 0.25 m grid).
LEVEL = 16


def envelope_level(values: np.ndarray, level: int = LEVEL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-bucket (mean, min, max) of ``level`` consecutive points (NaN-aware; last bucket may be short)."""
    v = np.asarray(values, dtype=np.float32)
    m = -(-v.size // level)
    padded = np.full(m * level, np.nan, np.float32)
    padded[: v.size] = v
    blocks = padded.reshape(m, level)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(blocks, axis=1), np.nanmin(blocks, axis=1), np.nanmax(blocks, axis=1)


def downsample_envelope(
    distance_m: np.ndarray, columns: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], max_points: int
) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Like :func:`downsample` but from already bucketed (mean, min, max) arrays (the stored level)."""
    n = distance_m.size
    bucket = max(1, int(math.ceil(n / max_points)))
    starts = np.arange(0, n, bucket)
    out: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for name, (mean, lo, hi) in columns.items():
            finite = np.isfinite(mean)
            sums = np.add.reduceat(np.where(finite, mean, 0.0), starts) if n else mean
            counts = np.add.reduceat(finite.astype(np.int32), starts) if n else mean
            out[name] = (
                np.where(counts > 0, sums / np.maximum(counts, 1), np.nan) if n else mean,
                np.fmin.reduceat(lo, starts) if n else lo,
                np.fmax.reduceat(hi, starts) if n else hi,
            )
    return distance_m[starts], out
