"""The fused condition of a line (issue 9): profile with uncertainty, per-section figures, change flags,
trend and forecast, maintenance events, and each run's part in it.

The state is kept current by the worker (:mod:`trackscope.worker.condition`); these routes read it.
A maintenance event changes which runs count in its stretch, so creating, changing or deleting one
recomputes the line's condition before the response.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
from typing import Any

import numpy as np
from fastapi import APIRouter, HTTPException, Request, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from trackscope.api import views
from trackscope.api.condition_schemas import (
    ConditionProfile,
    LineCondition,
    MaintenanceEventIn,
    MaintenanceEventOut,
    MaintenanceEventPatch,
    RecomputeOut,
    RunCondition,
    SectionConditionDetail,
)
from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.profiles import check_range
from trackscope.api.schemas import ERRORS, err
from trackscope.db import arrays, repo
from trackscope.db import models as m
from trackscope.db.fusion_models import ChangeFlag, ConditionRun, ConditionSnapshot, ConditionState, MaintenanceEvent
from trackscope.fusion.condition import SPEED_NOTE, fused_arrays, fused_csv, section_condition
from trackscope.fusion.trend import Trend, fit_trend, forecast_crossing
from trackscope.worker import condition as cond

router = APIRouter(tags=["condition"], responses=ERRORS)
CSV = {200: {"content": {"text/csv": {}}, "description": "CSV file"}}


# ---------------------------------------------------------------------------------------------- helpers
def _version_unchanged(db: Session, row: ConditionState) -> bool:
    """True when the state's version is still the one ``row`` was read at.

    A worker may commit a new version between the statements of one request (on PostgreSQL each
    statement of a READ COMMITTED transaction, on SQLite each read outside a write transaction, sees
    the latest commit), which would mix two versions: the row's run count with the next version's runs.
    """
    return db.scalar(select(ConditionState.version).where(ConditionState.id == row.id)) == row.version


def _consistent(db: Session, line: m.Line, read=None):
    """``(row, state, read(row, state))`` all of one version of the line's state (re-read when a worker
    committed meanwhile); ``(None, None, None)`` without a state. 503 if it keeps changing."""
    for _attempt in range(5):
        row = db.scalar(select(ConditionState).where(ConditionState.line_id == line.id))
        if row is None:
            return None, None, None
        state = cond.load_state(db, row)
        out = read(row, state) if read is not None else None
        if _version_unchanged(db, row):
            return row, state, out
        db.rollback()  # expires the objects read: read the new version
    raise HTTPException(503, "the fused condition is being updated; try again", headers={"Retry-After": "1"})


def _state(db: Session, line: m.Line) -> tuple[ConditionState | None, Any]:
    row, state, _ = _consistent(db, line)
    return row, state


def _require_state(db: Session, line: m.Line):
    row, state = _state(db, line)
    if row is None:
        raise _no_state(line)
    return row, state


def _no_state(line: m.Line) -> HTTPException:
    return HTTPException(404, f"line {line.code!r} has no fused condition yet (no analysed run on it)")


def _flag_out(f: ChangeFlag) -> dict[str, Any]:
    return {"id": f.id, "kind": f.kind, "run_id": f.run_id, "section_code": f.section_code, "channel": f.channel,
            "start_m": f.start_m, "end_m": f.end_m, "peak_m": f.peak_m, "location": f.location, "size_mm": f.size_mm,
            "versine_size_mm": f.versine_size_mm, "z": f.z, "p_value": f.p_value, "significant": bool(f.significant),
            "confirmed_by": [int(x) for x in (f.confirmed_by or [])], "detected_at": views.iso(f.detected_at),
            "details": repo.jsonable(f.data or {})}


def _run_out(r: ConditionRun, grid_start_m: float, grid_m: float, started: dict[int, Any]) -> dict[str, Any]:
    warp = {k: v for k, v in (r.warp or {}).items() if not k.endswith("_full_m")}
    return {"run_id": r.run_id, "analysis_id": r.analysis_id, "started_at": views.iso(started.get(r.run_id)),
            "included": {k: bool(v) for k, v in (r.included or {}).items()}, "excluded": bool(r.excluded),
            "checked": bool(r.checked), "reasons": list(r.reasons or []),
            "inflation": {k: float(v) for k, v in (r.inflation or {}).items()},
            "weight_share": {k: float(v) for k, v in (r.weight_share or {}).items()}, "warp": warp,
            "stats": r.stats or {}, "start_m": grid_start_m + r.i0 * grid_m, "end_m": grid_start_m + (r.i1 - 1) * grid_m}


def _runs(db: Session, row: ConditionState) -> list[ConditionRun]:
    return list(db.scalars(select(ConditionRun).where(ConditionRun.state_id == row.id).order_by(ConditionRun.time_days)))


def _started(db: Session, run_ids: list[int]) -> dict[int, Any]:
    if not run_ids:
        return {}
    return {r.id: (r.started_at or r.uploaded_at) for r in db.scalars(select(m.Run).where(m.Run.id.in_(run_ids)))}


def _flags(db: Session, line_id: int, section: str | None = None) -> list[ChangeFlag]:
    q = select(ChangeFlag).where(ChangeFlag.line_id == line_id)
    if section is not None:
        q = q.where(ChangeFlag.section_code == section)
    return list(db.scalars(q.order_by(ChangeFlag.peak_m, ChangeFlag.id)))


def _in_curve(line_obj):
    return lambda c: np.abs(np.asarray(line_obj.curvature_at(c), dtype=float)) > 0.0


def _section_item(sec, state, line_obj, flags: list[ChangeFlag]) -> dict[str, Any]:
    c = section_condition(state, sec.start_m, sec.end_m, table=line_obj.tolerance_table(), code=sec.code,
                          in_curve=_in_curve(line_obj))
    step = next((f for f in flags if f.kind == "step_change" and f.section_code == sec.code), None)
    n_runs = max(int(round(c[ch]["median_runs"])) for ch in ("vertical", "lateral"))
    return {"code": sec.code, "from_station": sec.from_code, "to_station": sec.to_code, "start_m": sec.start_m,
            "end_m": sec.end_m, "n_runs": n_runs,
            "vertical": repo.jsonable(c["vertical"]) if c["vertical"]["covered_m"] else None,
            "lateral": repo.jsonable(c["lateral"]) if c["lateral"]["covered_m"] else None,
            "n_flags": sum(1 for f in flags if f.kind == "departure" and f.significant and f.section_code == sec.code),
            "step_change": _flag_out(step) if step else None}


def _stale(db: Session, row: ConditionState) -> bool:
    n = len(list(db.scalars(select(ConditionRun.id).where(ConditionRun.state_id == row.id))))
    return bool(row.stale or row.fusion_version != cond.FUSION_VERSION or n != row.n_runs)


def _epoch_start(db: Session, line_id: int, start_m: float, end_m: float) -> dt.datetime | None:
    evs = [e for e in db.scalars(select(MaintenanceEvent).where(MaintenanceEvent.line_id == line_id))
           if e.start_m < end_m and e.end_m > start_m]
    return max((e.performed_at for e in evs), default=None)


def _level(line_obj, channel: str) -> tuple[str, float] | None:
    table = line_obj.tolerance_table()
    if table is None:
        return None
    rows = table.levels_for(channel, "sd_200m")
    if not rows:
        return None
    first = sorted({r.name for r in rows}, key=table.rank)[0]
    return first, float(min(r.limit_mm for r in rows if r.name == first))


def _forecast(snaps: list[ConditionSnapshot], line_obj) -> dict[str, Any]:
    out = {}
    for ch in ("vertical", "lateral"):
        pts = [(s.time_days, getattr(s, f"{ch}_sd_mm"), getattr(s, f"{ch}_sd_sigma_mm")) for s in snaps
               if getattr(s, f"{ch}_sd_mm") is not None and getattr(s, f"{ch}_sd_sigma_mm")]
        lvl = _level(line_obj, ch)
        item: dict[str, Any] = {"level": {"name": lvl[0], "kind": "sd_200m", "limit_mm": lvl[1]} if lvl else None,
                                "trend": None, "forecast": None, "reason": None}
        if len({round(p[0], 2) for p in pts}) < 3:
            item["reason"] = "fewer than 3 distinct times of fused snapshots in the current epoch"
            out[ch] = item
            continue
        t, y, s = (np.array(v, dtype=float) for v in zip(*pts))
        tr = fit_trend(t, y, s)
        item["trend"] = repo.jsonable(tr.to_dict() | {"t0": cond.date_of(tr.t0_days)})
        if lvl is None:
            item["reason"] = "the line's tolerance table has no 200 m SD level for this channel"
        else:
            fc = forecast_crossing(tr, lvl[1])
            item["forecast"] = repo.jsonable(fc | {k.replace("_days", "_date"): cond.date_of(fc[k])
                                                   for k in ("crossing_days", "lower_days", "upper_days")})
        out[ch] = item
    return out


def _snapshot_out(s: ConditionSnapshot) -> dict[str, Any]:
    return {"time": cond.date_of(s.time_days), "time_days": s.time_days, "run_id": s.run_id, "n_runs": s.n_runs,
            **{k: getattr(s, k) for k in ("vertical_sd_mm", "lateral_sd_mm", "vertical_sd_sigma_mm",
                                          "lateral_sd_sigma_mm", "vertical_peak_versine_mm", "lateral_peak_versine_mm")}}


def _section_snapshots(db: Session, line: m.Line, sec) -> tuple[list[ConditionSnapshot], dt.datetime | None]:
    epoch = _epoch_start(db, line.id, sec.start_m, sec.end_m)
    q = select(ConditionSnapshot).where(ConditionSnapshot.line_id == line.id, ConditionSnapshot.section_code == sec.code)
    snaps = list(db.scalars(q.order_by(ConditionSnapshot.time_days)))
    if epoch is not None:
        e = cond.days_of(epoch)
        snaps = [s for s in snaps if s.time_days >= e]
    return snaps, epoch


def _get_section(line_obj, code: str):
    for s in line_obj.sections():
        if s.code == code:
            return s
    raise HTTPException(404, f"section {code!r} not found on line {line_obj.code!r}")


# ---------------------------------------------------------------------------------------------- condition
@router.get("/lines/{code}/condition", response_model=LineCondition, responses={404: err("unknown line")})
def line_condition(code: str, p: ViewerKey, db: DbSession):
    """The line's fused condition per section (fused 200 m SD, peaks, exceedances, change flags), every run's
    part in it (weights, warps, exclusions with the reason) and the change flags."""
    line = views.get_line(db, code)
    line_obj = repo.line_object(line)

    def read(row, state):
        flags = _flags(db, line.id)
        runs = _runs(db, row)
        started = _started(db, [r.run_id for r in runs])
        return {"line_code": line.code, "available": True, "fusion_version": row.fusion_version,
                "stale": _stale(db, row), "updated_at": views.iso(row.updated_at), "n_runs": len(runs),
                "n_excluded": sum(1 for r in runs if r.excluded), "speed_note": SPEED_NOTE,
                "sections": [_section_item(s, state, line_obj, flags) for s in line_obj.sections()],
                "runs": [_run_out(r, row.grid_start_m, row.grid_m, started) for r in runs],
                "flags": [_flag_out(f) for f in flags]}

    row, _state_, body = _consistent(db, line, read)
    if row is None:
        return {"line_code": line.code, "available": False, "fusion_version": None, "stale": False, "updated_at": None,
                "n_runs": 0, "n_excluded": 0, "speed_note": SPEED_NOTE, "sections": [], "runs": [], "flags": []}
    return body


@router.get("/lines/{code}/condition/profile.csv", response_class=Response, responses={**CSV, 404: err("unknown line"),
                                                                                       422: err("bad range")})
def line_condition_csv(code: str, p: ViewerKey, db: DbSession, from_m: float | None = None, to_m: float | None = None):
    """The fused condition as CSV (spec section 4, the columns of ``trackscope fuse``): distance_m, speed_kmh
    (weighted mean speed), vertical_mm, lateral_mm, their versines, vertical_sd_mm, lateral_sd_mm, n_runs;
    every value but distance_m empty where no run contributed."""
    check_range(from_m, to_m)
    line = views.get_line(db, code)
    _row, state = _require_state(db, line)
    text = fused_csv(state, from_m, to_m)
    return Response(text, media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{line.code}_condition.csv"'})


@router.get("/lines/{code}/condition/profile", response_model=ConditionProfile,
            responses={404: err("unknown line"), 422: err("bad range")})
def line_condition_profile(code: str, p: ViewerKey, db: DbSession, from_m: float | None = None,
                           to_m: float | None = None, max_points: int = 4000):
    """The fused profile over a range for plotting: value, 1σ and runs per point per channel (bucket-averaged
    down to ``max_points`` for long ranges)."""
    check_range(from_m, to_m)
    if not 10 <= max_points <= 100_000:
        raise HTTPException(422, "max_points must be between 10 and 100000")
    line = views.get_line(db, code)
    _row, state = _require_state(db, line)
    a = fused_arrays(state, from_m, to_m)
    d = a["distance_m"]
    series = {"speed_kmh": a["speed_kmh"]}
    for ch in ("vertical", "lateral"):
        series |= {f"{ch}_mm": a[f"{ch}_mm"], f"{ch}_sd_mm": a[f"{ch}_sd_mm"],
                   f"{ch}_n": a[f"{ch}_n_runs"].astype(float), f"{ch}_versine_mm": a[f"{ch}_versine_mm"]}
    dd, ds, down = arrays.downsample(d, series, max_points)
    return {"line_code": line.code, "from_m": float(dd[0]) if dd.size else None,
            "to_m": float(dd[-1]) if dd.size else None, "grid_m": state.grid.grid_m, "downsampled": down,
            "n_points": int(d.size), "distance_m": arrays.to_json_list(dd, 3),
            "speed_kmh": arrays.to_json_list(ds["speed_kmh"][0], 2),
            "channels": {ch: {"channel": ch, "value": arrays.to_json_list(ds[f"{ch}_mm"][0]),
                              "sd": arrays.to_json_list(ds[f"{ch}_sd_mm"][0]),
                              "n_runs": [None if v is None else int(round(v)) for v in
                                         arrays.to_json_list(ds[f"{ch}_n"][0], 1)],
                              "versine": arrays.to_json_list(ds[f"{ch}_versine_mm"][0])}
                         for ch in ("vertical", "lateral")}}


@router.get("/lines/{code}/condition/sections/{section}", response_model=SectionConditionDetail,
            responses={404: err("unknown line or section")})
def section_condition_detail(code: str, section: str, p: ViewerKey, db: DbSession):
    """A section's fused condition with its repeatability, change flags, the series of snapshots of its fused
    200 m SD since the latest maintenance event, the trend and the forecast of the date it reaches the
    maintenance level, and the runs that contribute or were excluded."""
    line = views.get_line(db, code)
    line_obj = repo.line_object(line)
    sec = _get_section(line_obj, section)
    row, state, body = _consistent(db, line, lambda row, state: _section_detail(db, line, line_obj, sec, row, state))
    if row is None:
        raise _no_state(line)
    return body


def _section_detail(db: Session, line: m.Line, line_obj, sec, row: ConditionState, state) -> dict[str, Any]:
    flags = _flags(db, line.id, sec.code)
    runs = [r for r in _runs(db, row)
            if row.grid_start_m + r.i0 * row.grid_m < sec.end_m and row.grid_start_m + r.i1 * row.grid_m > sec.start_m]
    started = _started(db, [r.run_id for r in runs])
    rep: dict[str, Any] = {}
    for ch in ("vertical", "lateral"):
        rows = []
        for r in runs:
            st = ((r.stats or {}).get("sections") or {}).get(sec.code, {}).get(ch)
            if st and not r.excluded and (r.included or {}).get(ch, True):
                rows.append({"run_id": r.run_id, **st})
        if rows:
            n = np.array([x["n"] for x in rows], dtype=float)
            rms = np.array([x["rms_diff_mm"] for x in rows])
            within = np.array([x["within_eighth_inch"] for x in rows])
            rep[ch] = {"runs": rows, "pooled_rms_diff_mm": float(np.sqrt(np.sum(n * rms**2) / np.sum(n))),
                       "p95_abs_diff_mm": float(np.max([x["p95_abs_diff_mm"] for x in rows])),
                       "within_eighth_inch": float(np.sum(n * within) / np.sum(n))}
        else:
            rep[ch] = {"runs": [], "pooled_rms_diff_mm": None, "p95_abs_diff_mm": None, "within_eighth_inch": None}
    snaps, epoch = _section_snapshots(db, line, sec)
    return {"line_code": line.code, "section": _section_item(sec, state, line_obj, flags), "repeatability": rep,
            "flags": [_flag_out(f) for f in flags], "series": [_snapshot_out(s) for s in snaps],
            "forecast": _forecast(snaps, line_obj), "epoch_start": views.iso(epoch),
            "runs": [_run_out(r, row.grid_start_m, row.grid_m, started) for r in runs]}


@router.get("/lines/{code}/condition/forecast.csv", response_class=Response,
            responses={**CSV, 404: err("unknown line")})
def forecast_csv(code: str, p: ViewerKey, db: DbSession):
    """Per section and channel: the fused 200 m SD snapshots (``observed``, ±1σ), the trend line with its 90 %
    band at the snapshot times and ahead (``trend``), and the forecast crossing of the maintenance level
    (``crossing``: date of the mean trend, lower/upper = the interval's dates in ``note``)."""
    line = views.get_line(db, code)
    line_obj = repo.line_object(line)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["section_code", "channel", "date", "kind", "sd_mm", "lower_mm", "upper_mm", "level_mm", "note"])
    for sec in line_obj.sections():
        snaps, _epoch = _section_snapshots(db, line, sec)
        fc = _forecast(snaps, line_obj)
        for ch in ("vertical", "lateral"):
            lvl = fc[ch]["level"]["limit_mm"] if fc[ch]["level"] else None
            for s in snaps:
                v, sg = getattr(s, f"{ch}_sd_mm"), getattr(s, f"{ch}_sd_sigma_mm")
                if v is None:
                    continue
                w.writerow([sec.code, ch, cond.date_of(s.time_days), "observed", _f(v), _f(v - (sg or 0)),
                            _f(v + (sg or 0)), _f(lvl), ""])
            tr = fc[ch]["trend"]
            if tr is None:
                continue
            trend = Trend.from_dict(tr)
            t0, t1 = snaps[0].time_days, snaps[-1].time_days
            end = t1 + 365.0
            f = fc[ch]["forecast"]
            if f and f.get("upper_days"):
                end = max(end, f["upper_days"])
            for t in np.linspace(t0, end, 25):
                mean, lo, hi = trend.band(np.array([t]))
                w.writerow([sec.code, ch, cond.date_of(t), "trend", _f(mean[0]), _f(lo[0]), _f(hi[0]), _f(lvl), ""])
            if f and f.get("crossing_days") is not None:
                w.writerow([sec.code, ch, cond.date_of(f["crossing_days"]), "crossing", _f(lvl), "", "", _f(lvl),
                            f"90 % interval {cond.date_of(f.get('lower_days')) or '-'} .. "
                            f"{cond.date_of(f.get('upper_days')) or 'not bounded'}"])
    return Response(buf.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{line.code}_forecast.csv"'})


def _f(x) -> str:
    return "" if x is None or not math.isfinite(float(x)) else f"{float(x):.4f}"


@router.post("/lines/{code}/condition/recompute", response_model=RecomputeOut, responses={404: err("unknown line")})
def recompute(code: str, request: Request, p: EngineerKey, db: DbSession):
    """Rebuild the line's fused condition from all its analysed runs (batch), e.g. after re-analyses."""
    line = views.get_line(db, code)
    return cond.recompute_line(line.code, _url(request))


@router.get("/runs/{run_id}/condition", response_model=RunCondition, responses={404: err("unknown run")})
def run_condition(run_id: int, p: ViewerKey, db: DbSession):
    """The run's part in its line's fused condition: included or excluded (with the reasons), weight, warp,
    and the change flags it raised."""
    run = views.get_run(db, run_id)
    line = db.scalar(select(m.Line).where(m.Line.code == run.line_code)) if run.line_code else None
    row = db.scalar(select(ConditionState).where(ConditionState.line_id == line.id)) if line else None
    cr = db.scalar(select(ConditionRun).where(ConditionRun.state_id == row.id, ConditionRun.run_id == run_id)) \
        if row is not None else None
    flags = list(db.scalars(select(ChangeFlag).where(ChangeFlag.run_id == run_id).order_by(ChangeFlag.peak_m)))
    return {"run_id": run_id, "line_code": run.line_code, "fused": cr is not None,
            "decision": _run_out(cr, row.grid_start_m, row.grid_m, _started(db, [run_id])) if cr else None,
            "flags": [_flag_out(f) for f in flags]}


# ---------------------------------------------------------------------------------------------- maintenance
def _event_out(e: MaintenanceEvent, line_code: str) -> dict[str, Any]:
    return {"id": e.id, "line_code": line_code, "section_code": e.section_code, "start_m": e.start_m,
            "end_m": e.end_m, "performed_at": views.iso(e.performed_at), "kind": e.kind, "note": e.note,
            "created_by": e.created_by, "created_at": views.iso(e.created_at)}


def _parse_when(text: str) -> dt.datetime:
    try:
        when = dt.datetime.fromisoformat(text.strip())
    except ValueError:
        raise HTTPException(422, f"performed_at {text!r:.40} is not an ISO-8601 date or date-time") from None
    if when.tzinfo is None:
        if len(text.strip()) > 10:
            raise HTTPException(422, "performed_at needs a UTC offset (Z or +09:00) when it has a time")
        when = when.replace(tzinfo=dt.timezone.utc)
    if not 1990 <= when.year <= 2100:
        raise HTTPException(422, "performed_at is outside the years 1990..2100")
    return when


def _url(request: Request) -> str:
    """The app's database URL (the recompute opens its own sessions)."""
    return request.app.state.db_url


@router.get("/lines/{code}/maintenance-events", response_model=list[MaintenanceEventOut],
            responses={404: err("unknown line")})
def list_events(code: str, p: ViewerKey, db: DbSession):
    """The line's maintenance events, newest first."""
    line = views.get_line(db, code)
    rows = db.scalars(select(MaintenanceEvent).where(MaintenanceEvent.line_id == line.id)
                      .order_by(MaintenanceEvent.performed_at.desc(), MaintenanceEvent.id.desc()))
    return [_event_out(e, line.code) for e in rows]


@router.post("/lines/{code}/maintenance-events", status_code=201, response_model=MaintenanceEventOut,
             responses={404: err("unknown line"), 422: err("invalid event")})
def create_event(code: str, body: MaintenanceEventIn, request: Request, p: EngineerKey, db: DbSession):
    """Record an intervention (a section, or a chainage range): runs recorded before it no longer count in its
    stretch; the line's condition is recomputed."""
    line = views.get_line(db, code)
    line_obj = repo.line_object(line)
    if body.section_code is not None:
        sec = next((s for s in line_obj.sections() if s.code == body.section_code), None)
        if sec is None:
            raise HTTPException(422, f"section {body.section_code!r} is not on line {line.code!r}")
        a, b = sec.start_m, sec.end_m
        if body.start_m is not None or body.end_m is not None:
            a = max(a, body.start_m if body.start_m is not None else a)
            b = min(b, body.end_m if body.end_m is not None else b)
    else:
        if body.start_m is None or body.end_m is None:
            raise HTTPException(422, "give section_code or both start_m and end_m")
        a, b = body.start_m, body.end_m
    if not (math.isfinite(a) and math.isfinite(b)) or not b > a:
        raise HTTPException(422, "end_m must be after start_m")
    if a < line_obj.start_m - 1.0 or b > line_obj.end_m + 1.0:
        raise HTTPException(422, f"the range {a:g}-{b:g} m is outside line {line.code!r} "
                                 f"({line_obj.start_m:g}-{line_obj.end_m:g} m)")
    ev = MaintenanceEvent(line_id=line.id, section_code=body.section_code, start_m=float(a), end_m=float(b),
                          performed_at=_parse_when(body.performed_at), kind=body.kind, note=body.note,
                          created_by=p.name)
    db.add(ev)
    db.commit()
    out = _event_out(ev, line.code)
    cond.recompute_line(line.code, _url(request))
    return out


@router.patch("/lines/{code}/maintenance-events/{event_id}", response_model=MaintenanceEventOut,
              responses={404: err("unknown line or event"), 422: err("invalid event")})
def patch_event(code: str, event_id: int, body: MaintenanceEventPatch, request: Request, p: EngineerKey,
                db: DbSession):
    """Change an event's date, kind or note (a new date recomputes the condition)."""
    line = views.get_line(db, code)
    ev = db.get(MaintenanceEvent, event_id)
    if ev is None or ev.line_id != line.id:
        raise HTTPException(404, f"maintenance event {event_id} not found on line {line.code!r}")
    moved = body.performed_at is not None
    if moved:
        ev.performed_at = _parse_when(body.performed_at)
    if body.kind is not None:
        ev.kind = body.kind
    if body.note is not None:
        ev.note = body.note
    db.commit()
    out = _event_out(ev, line.code)
    if moved:
        cond.recompute_line(line.code, _url(request))
    return out


@router.delete("/lines/{code}/maintenance-events/{event_id}", status_code=204, response_class=Response,
               responses={404: err("unknown line or event")})
def delete_event(code: str, event_id: int, request: Request, p: EngineerKey, db: DbSession):
    """Remove an event (entered by mistake); the condition is recomputed."""
    line = views.get_line(db, code)
    ev = db.get(MaintenanceEvent, event_id)
    if ev is None or ev.line_id != line.id:
        raise HTTPException(404, f"maintenance event {event_id} not found on line {line.code!r}")
    db.delete(ev)
    db.commit()
    cond.recompute_line(line.code, _url(request))
    return Response(status_code=204)

