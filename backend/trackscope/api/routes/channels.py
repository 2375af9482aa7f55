"""The measure set of a line and a run's measure-set and ride-quality channels
(``/api/v1/lines/{code}/measures``, ``/api/v1/runs/{id}/channels``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import JSONResponse
from sqlalchemy import select

from trackscope.api import profiles, views
from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.report_schemas import Channels, LineMeasures, LineMeasuresIn
from trackscope.api.schemas import ERRORS, err
from trackscope.db import arrays, repo, reporting
from trackscope.db import models as m
from trackscope.reports.build import channel_meta
from trackscope.track.measures import MEASURE_SETS
from trackscope.track.ride import ride_thresholds
from trackscope.worker import jobs, queue

router = APIRouter(tags=["measures"], responses=ERRORS)
A = m.ProfileArray


def _read_columns(db, an: m.Analysis, names: list[str], from_m: float | None, to_m: float | None,
                  max_points: int) -> tuple[np.ndarray, dict[str, tuple], bool, int]:
    """Stored columns of an analysis over a chainage range, bucket-downsampled (from the stored 4 m envelope
    level when the range is long, like the profile route)."""
    owner = A.analysis_id == an.id
    stored = set(db.scalars(select(A.name).where(owner)))
    grid, start = an.grid_m or 0.25, an.grid_start_m or 0.0
    if "distance_m" in stored:  # irregular grid (rare): read whole columns
        frame = reporting.analysis_frame(db, an, names)
        dist = frame["distance_m"].to_numpy(float)
        keep = (dist >= (from_m if from_m is not None else -np.inf)) & (dist <= (to_m if to_m is not None else np.inf))
        d, ds, down = arrays.downsample(dist[keep], {n: frame[n].to_numpy(float)[keep] for n in names}, max_points)
        return d, ds, down, int(keep.sum())
    i0, i1 = arrays.index_range(start, grid, an.n_points, from_m, to_m)
    L = arrays.LEVEL
    level_names = [f"{n}:{s}{L}" for n in names for s in ("mean", "min", "max")]
    if (i1 - i0) >= 2 * L * max_points and set(level_names) <= stored:
        j0, j1 = i0 // L, -(-i1 // L)
        lv = profiles.slice_arrays(db, owner, level_names, j0, j1)
        dist = start + grid * L * np.arange(j0, j1, dtype=float)
        d, ds = arrays.downsample_envelope(dist, {n: (lv[f"{n}:mean{L}"], lv[f"{n}:min{L}"], lv[f"{n}:max{L}"])
                                                  for n in names}, max_points)
        return d, ds, True, i1 - i0
    cols = profiles.slice_arrays(db, owner, names, i0, i1)
    d, ds, down = arrays.downsample(start + grid * np.arange(i0, i1, dtype=float), cols, max_points)
    return d, ds, down, i1 - i0


@router.get("/runs/{run_id}/channels", response_model=Channels,
            responses={404: err("unknown run"), 409: err("the run has no results (yet)")})
def run_channels(run_id: int, p: ViewerKey, db: DbSession, from_m: float | None = None, to_m: float | None = None,
                 max_points: int = Query(2000, ge=2, le=200000)):
    """The run's channels of its measure set (JP 10 m versines, EN 13848 D1/D2, or FRA 31/62 ft mid-chord
    offsets, mm) and the ride-quality accelerations 0.4-10 Hz (m/s^2), with the line's limits and what the
    sensor resolves of each measure. Downsampled like the profile (bucket mean with a min/max envelope)."""
    profiles.check_range(from_m, to_m)
    run, an = views.current_analysis(db, run_id)
    measures = reporting.analysis_measures(db, an)
    line_row = db.scalar(select(m.Line).where(m.Line.code == run.line_code)) if run.line_code else None
    line_obj = repo.line_object(line_row) if line_row is not None else None
    measure_set = measures.get("measure_set") or (line_obj.measure_set() if line_obj is not None else "jp-versine")
    table = line_obj.tolerance_table() if line_obj is not None else None
    ride = ride_thresholds((line_obj.measures if line_obj is not None else {}).get("ride_thresholds"))
    stored = set(measures.get("columns") or []) | set(reporting.measure_set_columns(measure_set))
    meta = [c for c in channel_meta(measure_set, table, ride, measures.get("resolution") or []) if c["column"] in stored]
    d, ds, down, n = _read_columns(db, an, [c["column"] for c in meta], from_m, to_m, max_points)
    decimals = {"mm": 3, "m/s^2": 4}
    notes = list(measures.get("notes") or [])
    if not measures:
        notes.append("this analysis predates the measure-set channels: re-analyse the run to get them")
    body: dict[str, Any] = {
        "measure_set": measure_set, "from_m": float(d[0]) if d.size else None, "to_m": float(d[-1]) if d.size else None,
        "grid_m": an.grid_m or 0.25, "downsampled": down, "n_points": int(n), "distance_m": arrays.to_json_list(d, 3),
        "columns": [{**{k: c[k] for k in ("column", "label", "unit", "channel", "kind", "note")},
                     "limits": [{"level": lv["level"], "value": lv["value"], "rank": lv["rank"]} for lv in c["limits"]],
                     "value": arrays.to_json_list(ds[c["column"]][0], decimals.get(c["unit"], 3)),
                     "min": arrays.to_json_list(ds[c["column"]][1], decimals.get(c["unit"], 3)),
                     "max": arrays.to_json_list(ds[c["column"]][2], decimals.get(c["unit"], 3))} for c in meta],
        "resolution": measures.get("resolution") or [], "ride_thresholds": measures.get("ride_thresholds"),
        "notes": notes,
    }
    return JSONResponse(body)  # plain lists already (skips FastAPI's per-element encoder)


# ---------------------------------------------------------------------------------------------- measure set
def _measures_body(line_row: m.Line, requeued: list[int] | None = None) -> dict[str, Any]:
    line_obj = repo.line_object(line_row)
    spec = line_obj.measures or {}
    return {"line": line_row.code, "set": line_obj.measure_set(), "inferred": "set" not in spec,
            "ride_thresholds": spec.get("ride_thresholds"), "fra_class_spectrum": spec.get("fra_class_spectrum"),
            "sets": [{"name": name, "channels": [{"column": s.column, "label": s.label, "kind": s.kind, "unit": s.unit}
                                                 for s in specs]} for name, specs in MEASURE_SETS.items()],
            "requeued": requeued or []}


@router.get("/lines/{code}/measures", response_model=LineMeasures, responses={404: err("unknown line")})
def line_measures(code: str, p: ViewerKey, db: DbSession):
    """The measure set the line is judged by (JP 10 m versine / EN 13848 / FRA 49 CFR 213) and its ride
    thresholds; the channels of every set."""
    return _measures_body(views.get_line(db, code))


@router.put("/lines/{code}/measures", response_model=LineMeasures, responses={404: err("unknown line")})
def set_line_measures(code: str, body: LineMeasuresIn, p: EngineerKey, db: DbSession):
    """Choose the line's measure set (and ride thresholds). The line definition changes, so its runs are
    re-analysed: now (``reanalyze``, default) or by the nightly job. 422 for thresholds the loader refuses."""
    line_row = views.get_line(db, code)
    spec = {k: v for k, v in (("set", body.set), ("ride_thresholds", body.ride_thresholds),
                              ("fra_class_spectrum", body.fra_class_spectrum)) if v is not None}
    try:
        line_row, changed = reporting.set_line_measures(db, line_row, spec)
        db.flush()
    except ValueError as exc:
        db.rollback()
        raise HTTPException(422, f"invalid measures: {exc}") from None
    requeued = ([rid for rid in reporting.done_runs_of_line(db, code) if jobs.request_reanalysis(db, rid)]
                if changed and body.reanalyze else [])
    db.commit()
    for run_id in requeued:
        queue.enqueue(run_id, "manual")
    return _measures_body(line_row, requeued)
