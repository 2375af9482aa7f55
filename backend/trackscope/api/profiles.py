"""Profile ranges from the stored float32 arrays: byte-range reads in the database, bucket downsampling with a
min/max envelope, the stored 4 m envelope level for long ranges, and the spec section-3 frame for CSV."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
from fastapi import HTTPException
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from trackscope.api.deps import MAX_ABS_M
from trackscope.db import arrays
from trackscope.db import models as m
from trackscope.results import PROFILE_COLUMNS

#: (kind, channel) -> stored column.
CHANNEL_COLUMNS = {("profile", "vertical"): "vertical_mm", ("profile", "lateral"): "lateral_mm",
                   ("versine", "vertical"): "vertical_versine_mm", ("versine", "lateral"): "lateral_versine_mm"}


def channels_of(channel: str) -> list[str]:
    """``"both"`` -> both channels, else the one named."""
    return ["vertical", "lateral"] if channel == "both" else [channel]


def check_range(from_m: float | None, to_m: float | None) -> None:
    """422 for a non-finite bound, one beyond ``MAX_ABS_M`` or ``to_m < from_m``."""
    for name, v in (("from_m", from_m), ("to_m", to_m)):
        if v is not None and not (math.isfinite(v) and abs(v) <= MAX_ABS_M):
            raise HTTPException(422, f"{name} must be a finite number of metres within ±{MAX_ABS_M:.0e}")
    if from_m is not None and to_m is not None and to_m < from_m:
        raise HTTPException(422, "to_m must not be smaller than from_m")


A = m.ProfileArray


def slice_arrays(db: Session, owner: Any, names: list[str], i0: int, i1: int) -> dict[str, np.ndarray]:
    """Elements ``[i0, i1)`` of stored float32 blobs, read by a byte-range ``substr`` in the database.

    ``owner`` selects the arrays' owner, e.g. ``ProfileArray.analysis_id == 7``.
    """
    if i1 <= i0:
        return {n: np.zeros(0, np.float32) for n in names}
    start, length = i0 * 4 + 1, (i1 - i0) * 4
    rows = db.execute(select(A.name, func.substr(A.data, start, length)).where(owner, A.name.in_(names))).all()
    got = {name: arrays.decode(bytes(data)) for name, data in rows}
    return {n: got.get(n, np.full(i1 - i0, np.nan, np.float32)) for n in names}


def _series_payload(d: np.ndarray, ds: dict[str, tuple], channels: list[str], kind: str, grid_m: float,
                    downsampled: bool, n_points: int, speed_key: str | None) -> dict[str, Any]:
    return {
        "from_m": float(d[0]) if d.size else None, "to_m": float(d[-1]) if d.size else None,
        "kind": kind, "grid_m": grid_m, "downsampled": downsampled, "n_points": int(n_points),
        "distance_m": arrays.to_json_list(d, 3),
        "speed_kmh": arrays.to_json_list(ds[speed_key][0], 2) if speed_key else None,
        "channels": {ch: {"value": arrays.to_json_list(ds[CHANNEL_COLUMNS[(kind, ch)]][0]),
                          "min": arrays.to_json_list(ds[CHANNEL_COLUMNS[(kind, ch)]][1]),
                          "max": arrays.to_json_list(ds[CHANNEL_COLUMNS[(kind, ch)]][2])} for ch in channels},
    }


def profile_payload(distance_m: np.ndarray, cols: dict[str, np.ndarray], channels: list[str], kind: str,
                    grid_m: float, max_points: int, with_speed: bool) -> dict[str, Any]:
    """:class:`~trackscope.api.schemas.Profile` of full-resolution columns (downsampled to ``max_points``)."""
    series = {CHANNEL_COLUMNS[(kind, ch)]: cols[CHANNEL_COLUMNS[(kind, ch)]] for ch in channels}
    if with_speed:
        series["speed_kmh"] = cols["speed_kmh"]
    d, ds, downsampled = arrays.downsample(distance_m, series, max_points)
    return _series_payload(d, ds, channels, kind, grid_m, downsampled, distance_m.size,
                           "speed_kmh" if with_speed else None)


def analysis_profile(db: Session, an: m.Analysis, from_m: float | None, to_m: float | None, channel: str,
                     kind: str, max_points: int) -> dict[str, Any]:
    """A range of an analysis' profile (reads the 4 m envelope level when the range is long)."""
    check_range(from_m, to_m)
    channels = channels_of(channel)
    names = [CHANNEL_COLUMNS[(kind, ch)] for ch in channels] + ["speed_kmh"]
    owner = A.analysis_id == an.id
    stored = set(db.scalars(select(A.name).where(owner)))
    grid = an.grid_m or 0.25
    start = an.grid_start_m or 0.0
    if "distance_m" not in stored:
        i0, i1 = arrays.index_range(start, grid, an.n_points, from_m, to_m)
        L = arrays.LEVEL
        level_names = [f"{n}:{s}{L}" for n in names for s in ("mean", "min", "max")]
        if (i1 - i0) >= 2 * L * max_points and set(level_names) <= stored:
            # Long range: read the stored 4 m envelope level instead of the 0.25 m arrays.
            j0, j1 = i0 // L, -(-i1 // L)
            lv = slice_arrays(db, owner, level_names, j0, j1)
            dist = start + grid * L * np.arange(j0, j1, dtype=float)
            env = {n: (lv[f"{n}:mean{L}"], lv[f"{n}:min{L}"], lv[f"{n}:max{L}"]) for n in names}
            d, ds = arrays.downsample_envelope(dist, env, max_points)
            return _series_payload(d, ds, channels, kind, grid, True, i1 - i0, "speed_kmh")
        dist = start + grid * np.arange(i0, i1, dtype=float)
    else:
        full = arrays.decode(db.scalar(select(A.data).where(owner, A.name == "distance_m")), "<f8")
        i0 = int(np.searchsorted(full, from_m, "left")) if from_m is not None else 0
        i1 = int(np.searchsorted(full, to_m, "right")) if to_m is not None else full.size
        dist = full[i0:i1]
    cols = slice_arrays(db, owner, names, i0, i1)
    return profile_payload(dist, cols, channels, kind, grid, max_points, with_speed=True)


def reference_profile(db: Session, ref: m.ReferenceRecording, from_m: float | None, to_m: float | None,
                      channel: str, kind: str, max_points: int) -> dict[str, Any]:
    """A range of a reference recording's profile (same shape as a run's, without speed)."""
    check_range(from_m, to_m)
    owner = A.reference_id == ref.id
    dist_blob = db.scalar(select(A.data).where(owner, A.name == "distance_m"))
    if dist_blob is None:
        raise HTTPException(404, "the reference recording has no profile arrays")
    full = arrays.decode(dist_blob, "<f8")
    i0 = int(np.searchsorted(full, from_m, "left")) if from_m is not None else 0
    i1 = int(np.searchsorted(full, to_m, "right")) if to_m is not None else full.size
    channels = channels_of(channel)
    names = [CHANNEL_COLUMNS[(kind, ch)] for ch in channels]
    cols = slice_arrays(db, owner, names, i0, i1)
    grid = float(np.median(np.diff(full))) if full.size > 1 else 0.25
    return profile_payload(full[i0:i1], cols, channels, kind, grid, max_points, with_speed=False)


def profile_frame(db: Session, an: m.Analysis, from_m: float | None = None, to_m: float | None = None
                  ) -> pd.DataFrame:
    """The analysis' profile as a frame with the spec section-3 columns (optionally a chainage range).

    On the regular grid only the range's bytes are read (``substr`` in the database), so a 1 km slice of
    an 80 km run costs the same as one of a 1 km run."""
    owner = A.analysis_id == an.id
    columns = [c for c in PROFILE_COLUMNS if c != "distance_m"]
    has_distance = db.scalar(select(func.count()).select_from(A).where(owner, A.name == "distance_m"))
    if not has_distance:
        start, grid = an.grid_start_m or 0.0, an.grid_m or 0.25
        i0, i1 = arrays.index_range(start, grid, an.n_points, from_m, to_m)
        cols = slice_arrays(db, owner, columns, i0, i1)
        data = {"distance_m": start + grid * np.arange(i0, i1, dtype=float)}
        data.update({c: cols[c].astype(float) for c in columns})
        return pd.DataFrame(data)
    rows = dict(db.execute(select(A.name, A.data).where(owner, A.name.in_(PROFILE_COLUMNS))).all())
    dist = arrays.decode(rows["distance_m"], "<f8")
    data = {"distance_m": dist}
    for c in columns:
        data[c] = arrays.decode(rows[c]).astype(float) if c in rows else np.full(dist.size, np.nan)
    frame = pd.DataFrame(data)
    if from_m is not None or to_m is not None:
        pos = frame["distance_m"]
        keep = (pos >= (-math.inf if from_m is None else from_m)) & (pos <= (math.inf if to_m is None else to_m))
        frame = frame[keep]
    return frame
