"""Track-recording-car references of the lines (``/api/v1/lines/{code}/references``, ``/api/v1/references``)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import select

from trackscope.api import profiles, views
from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.schemas import (
    ERRORS,
    ChannelChoice,
    Profile,
    ProfileKind,
    ReferenceOut,
    ReferenceUploadForm,
    err,
    multipart_body,
)
from trackscope.api.upload import receive_multipart
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import repo

router = APIRouter(tags=["references"], responses=ERRORS)


@router.post("/lines/{code}/references", status_code=201, response_model=ReferenceOut,
             openapi_extra=multipart_body(ReferenceUploadForm),
             responses={200: {"model": ReferenceOut, "description": "the same file was uploaded before"},
                        404: err("unknown line"), 413: err("upload too large")})
async def upload_reference(code: str, request: Request, p: EngineerKey, db: DbSession):
    """Upload a reference CSV (multipart ``file``); it becomes the line's current reference."""
    s = get_settings()
    line = views.get_line(db, code)
    rec = await receive_multipart(request, s.tmp_dir, s.max_upload_bytes)
    try:
        data = rec.path.read_bytes()
    finally:
        rec.cleanup()
    try:
        ref, created = await run_in_threadpool(repo.store_reference, db, line, data, rec.filename)
        db.commit()
    except ValueError as exc:
        db.rollback()
        raise HTTPException(422, f"invalid reference file: {exc}") from None
    return JSONResponse(views.reference_dict(ref, line.code), status_code=201 if created else 200)


@router.get("/references", response_model=list[ReferenceOut])
def list_references(p: ViewerKey, db: DbSession):
    """Every stored reference recording, newest first per line."""
    rows = db.execute(select(m.ReferenceRecording, m.Line.code).join(m.Line)
                      .order_by(m.Line.code, m.ReferenceRecording.id.desc())).all()
    return [views.reference_dict(r, code) for r, code in rows]


@router.get("/lines/{code}/reference/profile", response_model=Profile,
            responses={404: err("unknown line or no reference")})
def reference_profile(code: str, p: ViewerKey, db: DbSession, from_m: float | None = None,
                      to_m: float | None = None, channel: ChannelChoice = "both", kind: ProfileKind = "profile",
                      max_points: int = Query(2000, ge=2, le=200000)):
    """A range of the line's current reference profile (same shape as a run's profile, no speed)."""
    line = views.get_line(db, code)
    ref = repo.current_reference(db, line.id)
    if ref is None:
        raise HTTPException(404, f"line {code!r} has no reference recording")
    return JSONResponse(profiles.reference_profile(db, ref, from_m, to_m, channel, kind, max_points))
