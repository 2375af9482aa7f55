"""Rows -> response dicts (the shapes of :mod:`trackscope.api.schemas`) and the 404/409 look-ups the routes share."""

from __future__ import annotations

import datetime as dt
import re
from typing import Any
from urllib.parse import quote

from fastapi import HTTPException
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from trackscope.db import models as m


def iso(t: dt.datetime | None) -> str | None:
    """ISO-8601 with offset (SQLite returns naive datetimes, stored as UTC)."""
    if t is None:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return t.isoformat()


def utc_offset_text(value: Any) -> str | None:
    """UTC offset an ISO-8601 time was written in ("+09:00", "-05:30", "+00:00" for Z), None if it has none.

    Start times are stored in UTC; this keeps the zone the recording gave, so that pages can show the
    time as it was recorded.
    """
    if not isinstance(value, str) or not value.strip():
        return None
    try:
        t = dt.datetime.fromisoformat(value.strip().replace("z", "Z").replace("Z", "+00:00"))
    except ValueError:
        return None
    off = t.utcoffset()
    if off is None:
        return None
    minutes = int(off.total_seconds() // 60)
    sign = "-" if minutes < 0 else "+"
    return f"{sign}{abs(minutes) // 60:02d}:{abs(minutes) % 60:02d}"


def recorded_offset(run: m.Run) -> str | None:
    """UTC offset the run's start time was given in (metadata started_at), None without a start time."""
    return utc_offset_text((run.metadata_json or {}).get("started_at")) if run.started_at else None


def worst_peak(r: m.SectionResultRow, channel: str) -> float | None:
    """Largest |10 m versine| of the section (also for rows whose column held exceedance peaks only)."""
    v = (r.max_abs_versine_mm or {}).get(channel)
    return v if v is not None else getattr(r, f"worst_peak_{channel}_mm")


def attachment(filename: str) -> dict[str, str]:
    """``Content-Disposition`` header of a download named ``filename`` (any script): an ASCII fallback
    plus the exact name as RFC 5987 ``filename*`` (a header must be Latin-1; non-Latin-1 names used to
    make the response fail)."""
    fallback = re.sub(r"[^A-Za-z0-9._-]+", "_", filename).strip("_") or "download"
    return {"Content-Disposition": f"attachment; filename=\"{fallback}\"; filename*=UTF-8''{quote(filename, safe='')}"}


# ---------------------------------------------------------------------------------------------- runs
def get_run(db: Session, run_id: int) -> m.Run:
    """The run, or 404."""
    run = db.get(m.Run, run_id)
    if run is None:
        raise HTTPException(404, f"run {run_id} not found")
    return run


def current_analysis(db: Session, run_id: int) -> tuple[m.Run, m.Analysis]:
    """The run and its current analysis; 404 for an unknown run, 409 while it has no results."""
    run = get_run(db, run_id)
    if run.current_analysis is None:
        detail = f"run {run_id} has no results yet (status {run.status})"
        if run.status == m.FAILED and run.error:
            detail = f"run {run_id} failed: {run.error}"
        raise HTTPException(409, detail)
    return run, run.current_analysis


def run_summary(run: m.Run) -> dict[str, Any]:
    """:class:`~trackscope.api.schemas.RunSummary` of a run."""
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
        "started_at": iso(run.started_at), "started_at_utc_offset": recorded_offset(run),
        "uploaded_at": iso(run.uploaded_at), "length_km": length_km,
        "warnings": [str(w) for w in an.warnings or []] if an is not None else [], "error": run.error,
    }


def run_detail(run: m.Run) -> dict[str, Any]:
    """:class:`~trackscope.api.schemas.RunDetail` of a run."""
    out = run_summary(run)
    an = run.current_analysis
    out.update({
        "metadata": run.metadata_json or {}, "sha256": run.sha256, "size_bytes": run.size_bytes,
        "attempts": run.attempts,
        "summary": an.summary if an is not None else {},
        "analysis": None if an is None else {
            "id": an.id, "algorithm_version": an.algorithm_version, "started_at": iso(an.started_at),
            "finished_at": iso(an.finished_at), "timings_s": an.timings_s or {}, "referenced": an.referenced,
            "trigger": an.trigger, "parameters": an.parameters or {}},
        "sections": [s.section_code for s in an.sections] if an is not None else [],
    })
    return out


def exceedance_dict(e: m.ExceedanceRow, **extra: Any) -> dict[str, Any]:
    """:class:`~trackscope.api.schemas.ExceedanceOut` of a stored exceedance."""
    return {"channel": e.channel, "kind": e.kind, "level": e.level, "threshold_mm": e.threshold_mm,
            "start_m": e.start_m, "end_m": e.end_m, "peak_m": e.peak_m, "peak_mm": e.peak_mm,
            "length_m": e.length_m, "section": e.section_code, **extra}


def section_result_dict(row: m.SectionResultRow) -> dict[str, Any]:
    """The stored ``SectionResult.to_dict()`` plus the run id."""
    return {**row.data, "run_id": row.run_id}


# ---------------------------------------------------------------------------------------------- lines
def get_line(db: Session, code: str) -> m.Line:
    """The line, or 404."""
    line = db.scalar(select(m.Line).where(m.Line.code == code))
    if line is None:
        raise HTTPException(404, f"line {code!r} not found")
    return line


def latest_by_section(db: Session, line_code: str) -> dict[str, list[tuple[m.SectionResultRow, m.Run]]]:
    """Current section results of the line, newest run first, grouped by section code."""
    when = func.coalesce(m.Run.started_at, m.Run.uploaded_at)
    rows = db.execute(
        select(m.SectionResultRow, m.Run).join(m.Run, m.Run.current_analysis_id == m.SectionResultRow.analysis_id)
        .where(m.SectionResultRow.line_code == line_code).order_by(when.desc(), m.Run.id.desc())
    ).all()
    out: dict[str, list[tuple[m.SectionResultRow, m.Run]]] = {}
    for r, run in rows:
        out.setdefault(r.section_code, []).append((r, run))
    return out


def _latest_summary(r: m.SectionResultRow, run: m.Run) -> dict[str, Any]:
    return {"run_id": run.id, "run_started_at": iso(run.started_at or run.uploaded_at),
            "run_recorded_at": iso(run.started_at), "run_started_at_utc_offset": recorded_offset(run),
            "worst_level": r.worst_level, "sd_max_vertical_mm": r.sd_max_vertical_mm,
            "sd_max_lateral_mm": r.sd_max_lateral_mm, "fra_class": r.fra_class or {},
            "max_abs_versine_mm": r.max_abs_versine_mm or {}, "n_exceedances": r.n_exceedances}


def line_item(db: Session, line: m.Line, full: bool = False) -> dict[str, Any]:
    """:class:`~trackscope.api.schemas.LineItem` (``full``: :class:`~trackscope.api.schemas.LineDetail`)."""
    latest = latest_by_section(db, line.code)
    item: dict[str, Any] = {
        "code": line.code, "name": line.name, "length_m": line.length_m,
        "stations": [{"code": s.code, "name": s.name, "chainage_m": s.chainage_m, "lat_deg": s.lat_deg,
                      "lon_deg": s.lon_deg} for s in line.stations],
        "sections": [{"code": s.code, "from_station": s.from_station, "to_station": s.to_station,
                      "start_m": s.start_m, "end_m": s.end_m,
                      "latest": _latest_summary(*latest[s.code][0]) if s.code in latest else None}
                     for s in line.sections],
    }
    if full:
        d = line.definition or {}
        item.update({"curves": d.get("curves") or [], "speed_limits": d.get("speed_limits") or [],
                     "tolerances": line.tolerances, "definition": d})
    return item


def section_history_item(r: m.SectionResultRow, run: m.Run) -> dict[str, Any]:
    """One entry of a section's history (one run's headline figures)."""
    return {"run_id": run.id, "run_started_at": iso(run.started_at or run.uploaded_at),
            "run_recorded_at": iso(run.started_at), "run_started_at_utc_offset": recorded_offset(run),
            "sd_max_vertical_mm": r.sd_max_vertical_mm, "sd_max_lateral_mm": r.sd_max_lateral_mm,
            "worst_peak_vertical_mm": worst_peak(r, "vertical"), "worst_peak_lateral_mm": worst_peak(r, "lateral"),
            "worst_level": r.worst_level, "fra_class": r.fra_class or {}}


def reference_dict(r: m.ReferenceRecording, line_code: str) -> dict[str, Any]:
    """:class:`~trackscope.api.schemas.ReferenceOut` of a stored reference recording."""
    return {"id": r.id, "line": line_code, "filename": r.filename, "sha256": r.sha256, "size_bytes": r.size_bytes,
            "is_current": r.is_current, "uploaded_at": iso(r.uploaded_at), "n_points": r.n_points,
            "start_m": r.start_m, "end_m": r.end_m, "recorded_at": r.recorded_at}


# ---------------------------------------------------------------------------------------------- admin
def user_dict(u: m.User) -> dict[str, Any]:
    return {"id": u.id, "username": u.username, "role": u.role, "active": u.active, "created_at": iso(u.created_at)}


def key_dict(k: m.ApiKey) -> dict[str, Any]:
    return {"id": k.id, "name": k.name, "prefix": k.prefix, "role": k.role,
            "device": k.device.code if k.device else None, "created_at": iso(k.created_at),
            "revoked_at": iso(k.revoked_at), "last_used_at": iso(k.last_used_at)}


def job_dict(j: m.JobRecord) -> dict[str, Any]:
    return {"id": j.id, "kind": j.kind, "slot": j.slot, "status": j.status, "started_at": iso(j.started_at),
            "finished_at": iso(j.finished_at), "n_selected": j.n_selected, "n_done": j.n_done,
            "n_failed": j.n_failed, "n_skipped": j.n_skipped, "parallelism": j.parallelism,
            "runs_per_min": j.runs_per_min}
