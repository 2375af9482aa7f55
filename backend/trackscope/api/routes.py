"""REST routes under /api/v1 (contract: docs/api.md)."""

from __future__ import annotations

import io
import json
import math
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, Body, Depends, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse
from sqlalchemy import func, select
from sqlalchemy.orm import Session as DbSession

from trackscope.api import security as sec
from trackscope.api.security import Principal, current_principal, get_db, require
from trackscope.api.upload import receive_multipart
from trackscope.config import get_settings
from trackscope.db import arrays, repo
from trackscope.db import models as m

router = APIRouter()
viewer = require("viewer")
engineer = require("engineer")
admin = require("admin")


# ---------------------------------------------------------------------------------------------- health / auth
@router.get("/health", tags=["service"])
def health(db: DbSession = Depends(get_db)) -> dict[str, Any]:
    """Liveness + database check (anonymous)."""
    from trackscope import ALGORITHM_VERSION, __version__

    try:
        db.execute(select(1))
        db_ok = True
    except Exception:
        db_ok = False
    body = {"status": "ok" if db_ok else "degraded", "database": db_ok, "version": __version__,
            "algorithm_version": ALGORITHM_VERSION}
    return JSONResponse(body, status_code=200 if db_ok else 503)


@router.post("/auth/login", tags=["auth"])
def login(response: Response, payload: dict[str, Any] = Body(...), db: DbSession = Depends(get_db)):
    """Log in with ``{"username", "password"}``; sets the ``ts_session`` and ``ts_csrf`` cookies."""
    username = str(payload.get("username") or "")
    password = str(payload.get("password") or "")
    user = db.scalar(select(m.User).where(m.User.username == username))
    if user is None or not user.active or not sec.verify_password(user.password_hash, password):
        raise HTTPException(401, "wrong username or password")
    token, csrf = sec.create_session(db, user)
    db.commit()
    s = get_settings()
    max_age = int(s.session_hours * 3600)
    response.set_cookie(sec.SESSION_COOKIE, token, max_age=max_age, httponly=True, samesite="lax",
                        secure=s.cookie_secure, path="/")
    response.set_cookie(sec.CSRF_COOKIE, csrf, max_age=max_age, httponly=False, samesite="lax",
                        secure=s.cookie_secure, path="/")
    return {"username": user.username, "role": user.role}


@router.post("/auth/logout", status_code=204, tags=["auth"])
def logout(request: Request, p: Principal = Depends(current_principal), db: DbSession = Depends(get_db)):
    token = request.cookies.get(sec.SESSION_COOKIE)
    if token:
        row = db.scalar(select(m.Session).where(m.Session.token_hash == sec.sha256_hex(token)))
        if row is not None:
            db.delete(row)
            db.commit()
    resp = Response(status_code=204)
    resp.delete_cookie(sec.SESSION_COOKIE, path="/")
    resp.delete_cookie(sec.CSRF_COOKIE, path="/")
    return resp


@router.get("/auth/me", tags=["auth"])
def me(p: Principal = Depends(current_principal)):
    return {"username": p.name, "role": p.role, "csrf_token": p.csrf_token}


# ---------------------------------------------------------------------------------------------- runs
def _iso(t) -> str | None:
    if t is None:
        return None
    if t.tzinfo is None:
        import datetime as dt

        t = t.replace(tzinfo=dt.timezone.utc)
    return t.isoformat()


def _recorded_offset(run: m.Run) -> str | None:
    """UTC offset the recording's start time was given in (metadata started_at), None if unknown."""
    return repo.utc_offset_text((run.metadata_json or {}).get("started_at")) if run.started_at else None


def run_summary(run: m.Run) -> dict[str, Any]:
    an = run.current_analysis
    length_km = None
    if an is not None and an.n_points:
        length_km = round(an.n_points * (an.grid_m or 0.25) / 1000.0, 3)
    return {
        "id": run.id, "filename": run.filename, "status": run.status, "stage": run.stage,
        "progress": 1.0 if run.status == m.DONE else float(run.progress or 0.0),
        "line": run.line_code, "direction": (an.direction if an is not None and an.direction else run.direction),
        "from_station": run.from_station, "to_station": run.to_station,
        "device": run.device.code if run.device else None, "train": run.train, "vehicle": run.vehicle,
        "started_at": _iso(run.started_at), "started_at_utc_offset": _recorded_offset(run),
        "uploaded_at": _iso(run.uploaded_at), "length_km": length_km,
        "warnings": list(an.warnings or []) if an is not None else [], "error": run.error,
    }


def _get_run(db: DbSession, run_id: int) -> m.Run:
    run = db.get(m.Run, run_id)
    if run is None:
        raise HTTPException(404, f"run {run_id} not found")
    return run


def _current(db: DbSession, run_id: int) -> tuple[m.Run, m.Analysis]:
    run = _get_run(db, run_id)
    if run.current_analysis is None:
        detail = f"run {run_id} has no results yet (status {run.status})"
        if run.status == m.FAILED and run.error:
            detail = f"run {run_id} failed: {run.error}"
        raise HTTPException(409, detail)
    return run, run.current_analysis


def _validate_log(path, metadata: dict[str, Any], name: str) -> None:
    """Upload-time format validation (raises LogError with the validator's one-line message)."""
    from trackscope.ingest import reader

    validate = getattr(reader, "load_and_validate", None)
    if validate is not None:
        validate(path, metadata, name=name)
    else:  # older reader without the combined validator
        reader.read_log(path, name=name)


def _parse_metadata(text: str | None) -> dict[str, Any]:
    if text is None or not text.strip():
        return {}
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise HTTPException(422, f"metadata is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")
    if not isinstance(meta, dict):
        raise HTTPException(422, "metadata must be a JSON object")
    return meta


@router.post("/runs", status_code=201, tags=["runs"])
async def upload_run(request: Request, p: Principal = Depends(engineer), db: DbSession = Depends(get_db)):
    """Upload a log (multipart ``file`` + optional ``metadata`` JSON). Validated before anything is stored."""
    from trackscope.ingest.reader import LogError
    from trackscope.worker import queue

    s = get_settings()
    rec = await receive_multipart(request, s.tmp_dir, s.max_upload_bytes)
    try:
        metadata = _parse_metadata(rec.fields.get("metadata"))
        if p.device_code and not metadata.get("device"):
            metadata["device"] = p.device_code
        existing = db.scalar(select(m.Run).where(m.Run.sha256 == rec.sha256))
        if existing is None:
            try:
                await run_in_threadpool(_validate_log, rec.path, metadata, rec.filename)
            except LogError as exc:
                raise HTTPException(422, str(exc)) from None
            run, duplicate = await run_in_threadpool(
                repo.add_run, db, tmp_path=rec.path, sha256=rec.sha256, size_bytes=rec.size_bytes,
                filename=rec.filename, metadata=metadata, uploaded_by=p.name)
        else:
            run, duplicate = existing, True
    finally:
        rec.cleanup()
    if not duplicate:
        queue.enqueue(run.id)
    body = {"id": run.id, "status": run.status, "status_url": f"/api/v1/runs/{run.id}", "duplicate": duplicate,
            "sha256": run.sha256}
    return JSONResponse(body, status_code=200 if duplicate else 201)


@router.get("/runs", tags=["runs"])
def list_runs(line: str | None = None, status: Literal["queued", "running", "done", "failed"] | None = None,
              limit: int = Query(50, ge=1, le=1000), offset: int = Query(0, ge=0),
              p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    q = select(m.Run)
    if line:
        q = q.where(m.Run.line_code == line)
    if status:
        q = q.where(m.Run.status == status)
    total = db.scalar(select(func.count()).select_from(q.subquery()))
    order = func.coalesce(m.Run.started_at, m.Run.uploaded_at).desc()
    rows = db.scalars(q.order_by(order, m.Run.id.desc()).limit(limit).offset(offset))
    return {"items": [run_summary(r) for r in rows], "total": int(total or 0)}


@router.get("/runs/{run_id}", tags=["runs"])
def get_run(run_id: int, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    run = _get_run(db, run_id)
    out = run_summary(run)
    an = run.current_analysis
    out.update({
        "metadata": run.metadata_json or {}, "sha256": run.sha256, "size_bytes": run.size_bytes,
        "attempts": run.attempts,
        "summary": an.summary if an is not None else {},
        "analysis": None if an is None else {
            "id": an.id, "algorithm_version": an.algorithm_version, "started_at": _iso(an.started_at),
            "finished_at": _iso(an.finished_at), "timings_s": an.timings_s or {}, "referenced": an.referenced,
            "trigger": an.trigger, "parameters": an.parameters or {}},
        "sections": [s.section_code for s in an.sections] if an is not None else [],
    })
    return out


CHANNEL_COLUMNS = {("profile", "vertical"): "vertical_mm", ("profile", "lateral"): "lateral_mm",
                   ("versine", "vertical"): "vertical_versine_mm", ("versine", "lateral"): "lateral_versine_mm"}


def _slice_arrays(db: DbSession, model, owner_col, owner_id: int, names: list[str], i0: int, i1: int
                  ) -> dict[str, np.ndarray]:
    """Read elements [i0, i1) of float32 blobs by a byte-range ``substr`` in the database."""
    if i1 <= i0:
        return {n: np.zeros(0, np.float32) for n in names}
    start, length = i0 * 4 + 1, (i1 - i0) * 4
    rows = db.execute(select(model.name, func.substr(model.data, start, length))
                      .where(owner_col == owner_id, model.name.in_(names))).all()
    got = {name: arrays.decode(bytes(data)) for name, data in rows}
    return {n: got.get(n, np.full(i1 - i0, np.nan, np.float32)) for n in names}


def _profile_payload(distance_m: np.ndarray, cols: dict[str, np.ndarray], channels: list[str], kind: str,
                     from_m: float | None, to_m: float | None, grid_m: float, max_points: int,
                     speed: np.ndarray | None) -> dict[str, Any]:
    series = {ch: cols[CHANNEL_COLUMNS[(kind, ch)]] for ch in channels}
    if speed is not None:
        series["_speed"] = speed
    d, ds, downsampled = arrays.downsample(distance_m, series, max_points)
    out = {
        "from_m": float(d[0]) if d.size else from_m, "to_m": float(distance_m[-1]) if distance_m.size else to_m,
        "kind": kind, "grid_m": grid_m, "downsampled": downsampled, "n_points": int(distance_m.size),
        "distance_m": arrays.to_json_list(d, 3),
        "speed_kmh": arrays.to_json_list(ds["_speed"][0], 2) if speed is not None else None,
        "channels": {ch: {"value": arrays.to_json_list(ds[ch][0]), "min": arrays.to_json_list(ds[ch][1]),
                          "max": arrays.to_json_list(ds[ch][2])} for ch in channels},
    }
    return out


def _channels(channel: str) -> list[str]:
    return ["vertical", "lateral"] if channel == "both" else [channel]


@router.get("/runs/{run_id}/profile", tags=["results"])
def run_profile(run_id: int, from_m: float | None = None, to_m: float | None = None,
                channel: Literal["vertical", "lateral", "both"] = "both",
                kind: Literal["profile", "versine"] = "profile",
                max_points: int = Query(2000, ge=2, le=200000),
                p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    """A range of the run's profile from the stored float32 arrays, bucket-downsampled with min/max envelope."""
    _, an = _current(db, run_id)
    if from_m is not None and to_m is not None and to_m < from_m:
        raise HTTPException(422, "to_m must not be smaller than from_m")
    channels = _channels(channel)
    names = [CHANNEL_COLUMNS[(kind, ch)] for ch in channels] + ["speed_kmh"]
    stored = set(db.scalars(select(m.AnalysisArray.name).where(m.AnalysisArray.analysis_id == an.id)))
    grid = an.grid_m or 0.25
    start = an.grid_start_m or 0.0
    if "distance_m" not in stored:
        i0, i1 = arrays.index_range(start, grid, an.n_points, from_m, to_m)
        L = arrays.LEVEL
        level_names = [f"{n}:{s}{L}" for n in names for s in ("mean", "min", "max")]
        if (i1 - i0) >= 2 * L * max_points and set(level_names) <= stored:
            # Long range: read the stored 4 m envelope level instead of the 0.25 m arrays.
            j0, j1 = i0 // L, -(-i1 // L)
            lv = _slice_arrays(db, m.AnalysisArray, m.AnalysisArray.analysis_id, an.id, level_names, j0, j1)
            dist = start + grid * L * np.arange(j0, j1, dtype=float)
            env = {n: (lv[f"{n}:mean{L}"], lv[f"{n}:min{L}"], lv[f"{n}:max{L}"]) for n in names}
            d, ds = arrays.downsample_envelope(dist, env, max_points)
            payload = _payload_from(d, ds, channels, kind, grid, True, i1 - i0, names)
            return JSONResponse(payload)
        dist = start + grid * np.arange(i0, i1, dtype=float)
    else:
        irregular = db.scalar(select(m.AnalysisArray.data).where(m.AnalysisArray.analysis_id == an.id,
                                                                  m.AnalysisArray.name == "distance_m"))
        full = arrays.decode(irregular, "<f8")
        i0 = int(np.searchsorted(full, from_m, "left")) if from_m is not None else 0
        i1 = int(np.searchsorted(full, to_m, "right")) if to_m is not None else full.size
        dist = full[i0:i1]
    cols = _slice_arrays(db, m.AnalysisArray, m.AnalysisArray.analysis_id, an.id, names, i0, i1)
    # JSONResponse directly: the payload is plain lists already (skips FastAPI's per-element encoder).
    return JSONResponse(_profile_payload(dist, cols, channels, kind, from_m, to_m, grid, max_points,
                                         cols["speed_kmh"]))


def _payload_from(d, ds, channels, kind, grid, downsampled, n_points, names) -> dict[str, Any]:
    return {
        "from_m": float(d[0]) if d.size else None, "to_m": float(d[-1]) if d.size else None,
        "kind": kind, "grid_m": grid, "downsampled": downsampled, "n_points": int(n_points),
        "distance_m": arrays.to_json_list(d, 3),
        "speed_kmh": arrays.to_json_list(ds["speed_kmh"][0], 2),
        "channels": {ch: {"value": arrays.to_json_list(ds[CHANNEL_COLUMNS[(kind, ch)]][0]),
                          "min": arrays.to_json_list(ds[CHANNEL_COLUMNS[(kind, ch)]][1]),
                          "max": arrays.to_json_list(ds[CHANNEL_COLUMNS[(kind, ch)]][2])} for ch in channels},
    }


def _profile_frame(db: DbSession, an: m.Analysis):
    import pandas as pd

    from trackscope.worker.jobs import PROFILE_COLUMNS

    rows = dict(db.execute(select(m.AnalysisArray.name, m.AnalysisArray.data)
                           .where(m.AnalysisArray.analysis_id == an.id)).all())
    if "distance_m" in rows:
        dist = arrays.decode(rows["distance_m"], "<f8")
    else:
        dist = (an.grid_start_m or 0.0) + (an.grid_m or 0.25) * np.arange(an.n_points, dtype=float)
    data = {"distance_m": dist}
    for c in PROFILE_COLUMNS:
        data[c] = arrays.decode(rows[c]).astype(float) if c in rows else np.full(dist.size, np.nan)
    return pd.DataFrame(data)


@router.get("/runs/{run_id}/profile.csv", tags=["results"])
def run_profile_csv(run_id: int, from_m: float | None = None, to_m: float | None = None,
                    p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    """The profile in the spec's section-3 CSV format: the whole run, or ``from_m``..``to_m`` (e.g. a section)."""
    from trackscope.pipeline import profile_to_csv

    _check_range(from_m, to_m)
    run, an = _current(db, run_id)
    frame = _profile_frame(db, an)
    if from_m is not None or to_m is not None:
        pos = frame["distance_m"]
        keep = (pos >= (from_m if from_m is not None else -math.inf)) & (pos <= (to_m if to_m is not None else math.inf))
        frame = frame[keep]
    text = profile_to_csv(frame)
    base = run.filename.split(".")[0] or f"run{run_id}"
    return Response(text, media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{base}_profile.csv"'})


def _check_range(from_m: float | None, to_m: float | None) -> None:
    for name, v in (("from_m", from_m), ("to_m", to_m)):
        if v is not None and not math.isfinite(v):
            raise HTTPException(422, f"{name} must be a finite number of metres")
    if from_m is not None and to_m is not None and to_m < from_m:
        raise HTTPException(422, "to_m must not be smaller than from_m")


def _exceedance_dicts(an: m.Analysis) -> list[dict[str, Any]]:
    return [{"channel": e.channel, "kind": e.kind, "level": e.level, "threshold_mm": e.threshold_mm,
             "start_m": e.start_m, "end_m": e.end_m, "peak_m": e.peak_m, "peak_mm": e.peak_mm,
             "length_m": e.length_m, "section": e.section_code}
            for e in sorted(an.exceedances, key=lambda e: e.start_m)]


EXC_FIELDS = ("channel", "kind", "level", "threshold_mm", "start_m", "end_m", "peak_m", "peak_mm", "length_m",
              "section")


@router.get("/runs/{run_id}/exceedances", tags=["results"])
def run_exceedances(run_id: int, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    _, an = _current(db, run_id)
    return _exceedance_dicts(an)


@router.get("/runs/{run_id}/exceedances.csv", tags=["results"])
def run_exceedances_csv(run_id: int, section: str | None = None,
                        p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    """Exceedances as CSV: all of the run, or those of one ``section`` (e.g. ``S1-S2``)."""
    import csv

    _, an = _current(db, run_id)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=EXC_FIELDS, lineterminator="\n")
    w.writeheader()
    for e in _exceedance_dicts(an):
        if section is not None and e["section"] != section:
            continue
        w.writerow({k: ("" if e[k] is None else e[k]) for k in EXC_FIELDS})
    return Response(buf.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="run{run_id}_exceedances.csv"'})


def _psd_out(psd: dict[str, Any] | None) -> dict[str, Any]:
    out = {}
    for ch, d in (psd or {}).items():
        if not isinstance(d, dict):
            continue
        item = dict(d)
        item.setdefault("unit", d.get("psd_unit", "mm^2/(cycle/m)"))
        item.setdefault("convention", d.get("fra_convention"))
        item.setdefault("class_curves", {})
        out[ch] = item
    return out


@router.get("/runs/{run_id}/psd", tags=["results"])
def run_psd(run_id: int, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    _, an = _current(db, run_id)
    return _psd_out(an.psd)


def _section_result_dict(row: m.SectionResultRow) -> dict[str, Any]:
    d = dict(row.data)
    d["run_id"] = row.run_id
    return d


@router.get("/runs/{run_id}/sections", tags=["results"])
def run_sections(run_id: int, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    _, an = _current(db, run_id)
    return [_section_result_dict(r) for r in an.sections]


@router.post("/runs/{run_id}/reanalyze", status_code=202, tags=["runs"])
def reanalyze_run(run_id: int, p: Principal = Depends(engineer), db: DbSession = Depends(get_db)):
    from trackscope.worker import jobs, queue

    _get_run(db, run_id)
    if not jobs.request_reanalysis(db, run_id):
        raise HTTPException(409, f"run {run_id} is already queued or being analysed")
    db.commit()
    queue.enqueue(run_id, "manual")
    return JSONResponse({"id": run_id, "status": m.QUEUED, "status_url": f"/api/v1/runs/{run_id}"}, status_code=202)


# ---------------------------------------------------------------------------------------------- lines
def _get_line(db: DbSession, code: str) -> m.Line:
    line = db.scalar(select(m.Line).where(m.Line.code == code))
    if line is None:
        raise HTTPException(404, f"line {code!r} not found")
    return line


def _station_dict(s: m.Station) -> dict[str, Any]:
    return {"code": s.code, "name": s.name, "chainage_m": s.chainage_m, "lat_deg": s.lat_deg, "lon_deg": s.lon_deg}


def _latest_by_section(db: DbSession, line_code: str) -> dict[str, list[tuple[m.SectionResultRow, m.Run]]]:
    """Current section results of the line, newest run first, grouped by section code."""
    when = func.coalesce(m.Run.started_at, m.Run.uploaded_at)
    rows = db.execute(
        select(m.SectionResultRow, m.Run).join(m.Run, m.Run.current_analysis_id == m.SectionResultRow.analysis_id)
        .where(m.SectionResultRow.line_code == line_code).order_by(when.desc(), m.Run.id.desc())
    ).all()
    out: dict[str, list] = {}
    for r, run in rows:
        out.setdefault(r.section_code, []).append((r, run))
    return out


def _latest_summary(r: m.SectionResultRow, run: m.Run) -> dict[str, Any]:
    return {"run_id": run.id, "run_started_at": _iso(run.started_at or run.uploaded_at),
            "run_recorded_at": _iso(run.started_at), "run_started_at_utc_offset": _recorded_offset(run), "worst_level": r.worst_level, "sd_max_vertical_mm": r.sd_max_vertical_mm,
            "sd_max_lateral_mm": r.sd_max_lateral_mm, "fra_class": r.fra_class,
            "max_abs_versine_mm": r.max_abs_versine_mm, "n_exceedances": r.n_exceedances}


def line_item(db: DbSession, line: m.Line, full: bool = False) -> dict[str, Any]:
    latest = _latest_by_section(db, line.code)
    item = {
        "code": line.code, "name": line.name, "length_m": line.length_m,
        "stations": [_station_dict(s) for s in line.stations],
        "sections": [{"code": s.code, "from_station": s.from_station, "to_station": s.to_station,
                      "start_m": s.start_m, "end_m": s.end_m,
                      "latest": _latest_summary(*latest[s.code][0]) if s.code in latest else None}
                     for s in line.sections],
    }
    if full:
        d = line.definition or {}
        item.update({"curves": d.get("curves", []), "speed_limits": d.get("speed_limits", []),
                     "tolerances": line.tolerances, "definition": d})
    return item


@router.get("/lines", tags=["lines"])
def list_lines(p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    return [line_item(db, line) for line in db.scalars(select(m.Line).order_by(m.Line.code))]


@router.get("/lines/{code}", tags=["lines"])
def get_line(code: str, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    return line_item(db, _get_line(db, code), full=True)


@router.post("/lines", status_code=201, tags=["lines"])
def create_line(definition: dict[str, Any] = Body(...), p: Principal = Depends(engineer),
                db: DbSession = Depends(get_db)):
    """Store (or replace) a line definition (JSON, the line helper's format)."""
    try:
        line, _changed = repo.upsert_line(db, definition)
        db.commit()
    except (ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
        db.rollback()
        raise HTTPException(422, f"invalid line definition: {exc}") from None
    return line_item(db, line, full=True)


@router.get("/lines/{code}/exceedances", tags=["lines"])
def line_exceedances(code: str, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    """Exceedances of the newest result of every section of the line (for the chainage strip)."""
    line = _get_line(db, code)
    latest = _latest_by_section(db, line.code)
    out = []
    for s in line.sections:
        if s.code not in latest:
            continue
        r, run = latest[s.code][0]
        for e in db.scalars(select(m.ExceedanceRow).where(m.ExceedanceRow.analysis_id == r.analysis_id,
                                                          m.ExceedanceRow.section_code == s.code)):
            out.append({"channel": e.channel, "kind": e.kind, "level": e.level, "threshold_mm": e.threshold_mm,
                        "start_m": e.start_m, "end_m": e.end_m, "peak_m": e.peak_m, "peak_mm": e.peak_mm,
                        "length_m": e.length_m, "section": s.code, "run_id": run.id})
    return sorted(out, key=lambda e: e["start_m"])


def _worst_peak(r: m.SectionResultRow, channel: str) -> float | None:
    """Largest |10 m versine| of the section (also for rows whose column held exceedance peaks only)."""
    v = (r.max_abs_versine_mm or {}).get(channel)
    return v if v is not None else getattr(r, f"worst_peak_{channel}_mm")


@router.get("/lines/{code}/sections/{section}", tags=["lines"])
def line_section(code: str, section: str, p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    line = _get_line(db, code)
    srow = next((s for s in line.sections if s.code == section), None)
    if srow is None:
        raise HTTPException(404, f"section {section!r} not found on line {code!r}")
    results = _latest_by_section(db, line.code).get(section, [])
    history = [{"run_id": run.id, "run_started_at": _iso(run.started_at or run.uploaded_at),
                "run_recorded_at": _iso(run.started_at), "run_started_at_utc_offset": _recorded_offset(run),
                "sd_max_vertical_mm": r.sd_max_vertical_mm, "sd_max_lateral_mm": r.sd_max_lateral_mm,
                "worst_peak_vertical_mm": _worst_peak(r, "vertical"), "worst_peak_lateral_mm": _worst_peak(r, "lateral"),
                "worst_level": r.worst_level, "fra_class": r.fra_class} for r, run in results]
    latest = _section_result_dict(results[0][0]) if results else None
    ref = repo.current_reference(db, line.id)
    return {
        "section": {"code": srow.code, "from_station": srow.from_station, "to_station": srow.to_station,
                    "start_m": srow.start_m, "end_m": srow.end_m, "line": line.code},
        "latest": latest, "history": history,
        "reference": {"available": ref is not None, "id": ref.id if ref else None,
                      "scores": results[0][0].scores if results else None},
    }


@router.get("/lines/{code}/reference/profile", tags=["lines"])
def reference_profile(code: str, from_m: float | None = None, to_m: float | None = None,
                      channel: Literal["vertical", "lateral", "both"] = "both",
                      kind: Literal["profile", "versine"] = "profile",
                      max_points: int = Query(2000, ge=2, le=200000),
                      p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    line = _get_line(db, code)
    ref = repo.current_reference(db, line.id)
    if ref is None:
        raise HTTPException(404, f"line {code!r} has no reference recording")
    dist_blob = db.scalar(select(m.ReferenceArray.data).where(m.ReferenceArray.reference_id == ref.id,
                                                              m.ReferenceArray.name == "distance_m"))
    if dist_blob is None:
        raise HTTPException(404, "the reference recording has no profile arrays")
    full = arrays.decode(dist_blob, "<f8")
    i0 = int(np.searchsorted(full, from_m, "left")) if from_m is not None else 0
    i1 = int(np.searchsorted(full, to_m, "right")) if to_m is not None else full.size
    channels = _channels(channel)
    names = [CHANNEL_COLUMNS[(kind, ch)] for ch in channels]
    cols = _slice_arrays(db, m.ReferenceArray, m.ReferenceArray.reference_id, ref.id, names, i0, i1)
    grid = float(np.median(np.diff(full))) if full.size > 1 else 0.25
    return JSONResponse(_profile_payload(full[i0:i1], cols, channels, kind, from_m, to_m, grid, max_points, None))


def _reference_dict(r: m.ReferenceRecording, line_code: str) -> dict[str, Any]:
    return {"id": r.id, "line": line_code, "filename": r.filename, "sha256": r.sha256, "size_bytes": r.size_bytes,
            "is_current": r.is_current, "uploaded_at": _iso(r.uploaded_at), "n_points": r.n_points,
            "start_m": r.start_m, "end_m": r.end_m, "recorded_at": r.recorded_at}


@router.post("/lines/{code}/references", status_code=201, tags=["lines"])
async def upload_reference(code: str, request: Request, p: Principal = Depends(engineer),
                           db: DbSession = Depends(get_db)):
    """Upload a track-recording-car reference CSV (multipart ``file``); it becomes the line's current one."""
    s = get_settings()
    line = _get_line(db, code)
    rec = await receive_multipart(request, s.tmp_dir, s.max_upload_bytes)
    try:
        data = rec.path.read_bytes()
    finally:
        rec.cleanup()
    try:
        ref, created = await run_in_threadpool(repo.store_reference, db, line, data, rec.filename)
        db.commit()
    except (ValueError, KeyError) as exc:
        db.rollback()
        raise HTTPException(422, f"invalid reference file: {exc}") from None
    return JSONResponse(_reference_dict(ref, line.code), status_code=201 if created else 200)


@router.get("/references", tags=["lines"])
def list_references(p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    rows = db.execute(select(m.ReferenceRecording, m.Line.code).join(m.Line)
                      .order_by(m.Line.code, m.ReferenceRecording.id.desc())).all()
    return [_reference_dict(r, code) for r, code in rows]


@router.get("/vehicles", tags=["lines"])
def list_vehicles(p: Principal = Depends(viewer), db: DbSession = Depends(get_db)):
    out = []
    try:
        from trackscope.estimation.params import PRESETS

        out += [{"name": n, "preset": True, "params": repo.jsonable(v.to_dict())} for n, v in sorted(PRESETS.items())]
    except ImportError:
        pass
    out += [{"name": v.name, "preset": False, "params": v.params} for v in db.scalars(select(m.Vehicle))]
    return out


@router.post("/vehicles", status_code=201, tags=["lines"])
def store_vehicle(payload: dict[str, Any] = Body(...), p: Principal = Depends(engineer),
                  db: DbSession = Depends(get_db)):
    """Store (or replace) a named vehicle: ``{"name", "params": {VehicleParams fields, optional "base"}}``.

    Runs whose metadata names it use these parameters; changing them makes the nightly job re-analyse them.
    """
    from trackscope.estimation.params import PRESETS, load_vehicle

    name = str(payload.get("name") or "").strip()
    params = payload.get("params")
    if not name or not isinstance(params, dict):
        raise HTTPException(422, 'expected {"name": "...", "params": {...}}')
    if name in PRESETS:
        raise HTTPException(409, f"{name!r} is a built-in preset")
    try:
        checked = load_vehicle(params)
    except (ValueError, TypeError) as exc:
        raise HTTPException(422, f"invalid vehicle parameters: {exc}") from None
    row = db.scalar(select(m.Vehicle).where(m.Vehicle.name == name))
    if row is None:
        row = m.Vehicle(name=name, params={})
        db.add(row)
    row.params = repo.jsonable(params)
    db.commit()
    return {"name": name, "preset": False, "params": row.params, "resolved": repo.jsonable(checked.to_dict())}


# ---------------------------------------------------------------------------------------------- admin
@router.get("/admin/users", tags=["admin"])
def list_users(p: Principal = Depends(admin), db: DbSession = Depends(get_db)):
    return [{"id": u.id, "username": u.username, "role": u.role, "active": u.active,
             "created_at": _iso(u.created_at)} for u in db.scalars(select(m.User).order_by(m.User.username))]


@router.post("/admin/users", status_code=201, tags=["admin"])
def add_user(payload: dict[str, Any] = Body(...), p: Principal = Depends(admin), db: DbSession = Depends(get_db)):
    try:
        u = sec.create_user(db, str(payload.get("username") or ""), str(payload.get("password") or ""),
                            str(payload.get("role") or "viewer"))
        db.commit()
    except ValueError as exc:
        db.rollback()
        status = 409 if "exists" in str(exc) else 422
        raise HTTPException(status, str(exc)) from None
    return {"id": u.id, "username": u.username, "role": u.role}


def _key_dict(k: m.ApiKey) -> dict[str, Any]:
    return {"id": k.id, "name": k.name, "prefix": k.prefix, "role": k.role,
            "device": k.device.code if k.device else None, "created_at": _iso(k.created_at),
            "revoked_at": _iso(k.revoked_at), "last_used_at": _iso(k.last_used_at)}


@router.get("/admin/apikeys", tags=["admin"])
def list_keys(p: Principal = Depends(admin), db: DbSession = Depends(get_db)):
    return [_key_dict(k) for k in db.scalars(select(m.ApiKey).order_by(m.ApiKey.id))]


@router.post("/admin/apikeys", status_code=201, tags=["admin"])
def add_key(payload: dict[str, Any] = Body(...), p: Principal = Depends(admin), db: DbSession = Depends(get_db)):
    try:
        row, key = sec.create_api_key(db, str(payload.get("name") or ""), str(payload.get("role") or "engineer"),
                                      payload.get("device"))
        db.commit()
    except ValueError as exc:
        db.rollback()
        raise HTTPException(422, str(exc)) from None
    return {**_key_dict(row), "key": key}


@router.delete("/admin/apikeys/{key_id}", status_code=204, tags=["admin"])
def revoke_key(key_id: int, p: Principal = Depends(admin), db: DbSession = Depends(get_db)):
    row = db.get(m.ApiKey, key_id)
    if row is None:
        raise HTTPException(404, f"API key {key_id} not found")
    if row.revoked_at is None:
        row.revoked_at = m.utcnow()
        db.commit()
    return Response(status_code=204)


@router.get("/admin/jobs", tags=["admin"])
def list_jobs(limit: int = Query(20, ge=1, le=200), p: Principal = Depends(admin), db: DbSession = Depends(get_db)):
    return [{"id": j.id, "kind": j.kind, "slot": j.slot, "status": j.status, "started_at": _iso(j.started_at),
             "finished_at": _iso(j.finished_at), "n_selected": j.n_selected, "n_done": j.n_done,
             "n_failed": j.n_failed, "n_skipped": j.n_skipped, "parallelism": j.parallelism,
             "runs_per_min": j.runs_per_min}
            for j in db.scalars(select(m.JobRecord).order_by(m.JobRecord.id.desc()).limit(limit))]
