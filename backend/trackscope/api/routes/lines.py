"""Lines and their sections (``/api/v1/lines``)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from sqlalchemy import select

from trackscope.api import views
from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.schemas import ERRORS, LineDefinition, LineDetail, LineExceedance, LineItem, SectionDetail, err
from trackscope.db import models as m
from trackscope.db import repo

router = APIRouter(prefix="/lines", tags=["lines"], responses=ERRORS)


@router.get("", response_model=list[LineItem])
def list_lines(p: ViewerKey, db: DbSession):
    """Every line with its stations and sections, each with the headline figures of its newest result."""
    return [views.line_item(db, line) for line in db.scalars(select(m.Line).order_by(m.Line.code))]


@router.get("/{code}", response_model=LineDetail, responses={404: err("unknown line")})
def get_line(code: str, p: ViewerKey, db: DbSession):
    """One line, with its curves, speed limits, tolerance tables and the stored definition."""
    return views.line_item(db, views.get_line(db, code), full=True)


@router.post("", status_code=201, response_model=LineDetail)
def create_line(definition: LineDefinition, p: EngineerKey, db: DbSession):
    """Store (or replace, by code) a line definition; 422 with the line loader's message when invalid."""
    try:
        line, _changed = repo.upsert_line(db, definition.model_dump(exclude_unset=True))
        db.commit()
    except ValueError as exc:
        db.rollback()
        raise HTTPException(422, f"invalid line definition: {exc}") from None
    return views.line_item(db, line, full=True)


@router.get("/{code}/exceedances", response_model=list[LineExceedance], responses={404: err("unknown line")})
def line_exceedances(code: str, p: ViewerKey, db: DbSession):
    """Exceedances of the newest result of every section of the line (for the chainage strip)."""
    line = views.get_line(db, code)
    latest = views.latest_by_section(db, line.code)
    out = []
    for s in line.sections:
        if s.code not in latest:
            continue
        r, run = latest[s.code][0]
        for e in db.scalars(select(m.ExceedanceRow).where(m.ExceedanceRow.analysis_id == r.analysis_id,
                                                          m.ExceedanceRow.section_code == s.code)):
            out.append(views.exceedance_dict(e, section=s.code, run_id=run.id))
    return sorted(out, key=lambda e: e["start_m"])


@router.get("/{code}/sections/{section}", response_model=SectionDetail,
            responses={404: err("unknown line or section")})
def line_section(code: str, section: str, p: ViewerKey, db: DbSession):
    """A section: its newest result, the history of every run that covers it, and the reference scores."""
    line = views.get_line(db, code)
    srow = next((s for s in line.sections if s.code == section), None)
    if srow is None:
        raise HTTPException(404, f"section {section!r} not found on line {code!r}")
    results = views.latest_by_section(db, line.code).get(section, [])
    ref = repo.current_reference(db, line.id)
    return {
        "section": {"code": srow.code, "from_station": srow.from_station, "to_station": srow.to_station,
                    "start_m": srow.start_m, "end_m": srow.end_m, "line": line.code},
        "latest": views.section_result_dict(results[0][0]) if results else None,
        "history": [views.section_history_item(r, run) for r, run in results],
        "reference": {"available": ref is not None, "id": ref.id if ref else None,
                      "scores": results[0][0].scores if results else None},
    }
