"""Track-recording-car references of the lines (``/api/v1/lines/{code}/references``, ``/api/v1/references``)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response
from sqlalchemy import select

from trackscope.api import profiles, views
from trackscope.api.deps import DbSession, EngineerKey, Metres, ViewerKey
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
from trackscope.api.routes.runs import CLIENT_CLOSED
from trackscope.api.upload import client_gone, inspect, receive_multipart, validation_slot
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import repo

router = APIRouter(tags=["references"], responses=ERRORS)


@router.post("/lines/{code}/references", status_code=201, response_model=ReferenceOut,
             openapi_extra=multipart_body(ReferenceUploadForm),
             responses={200: {"model": ReferenceOut, "description": "the same file was uploaded before"},
                        404: err("unknown line"), 413: err("upload too large")})
async def upload_reference(code: str, request: Request, p: EngineerKey, db: DbSession):
    """Upload a reference CSV (multipart ``file``); it becomes the line's current reference.

    413 when the file passes the upload, inflated-size or line caps; 422 when the loader rejects it."""
    s = get_settings()
    rec = await receive_multipart(request, s.tmp_dir, s.max_upload_bytes)
    try:
        line = await run_in_threadpool(_line_released, db, code)
        async with validation_slot(request):
            await run_in_threadpool(inspect, rec, s.reference_limits())
            if await client_gone(request, rec):
                return Response(status_code=CLIENT_CLOSED)
            ref, created = await run_in_threadpool(_store, db, line, rec)
    except ValueError as exc:
        raise HTTPException(422, f"invalid reference file: {exc}") from None
    finally:
        rec.cleanup()
    return JSONResponse(views.reference_dict(ref, line.code), status_code=201 if created else 200)


def _line_released(db, code: str) -> m.Line:
    try:
        return views.get_line(db, code)
    finally:
        db.rollback()


def _store(db, line: m.Line, rec) -> tuple[m.ReferenceRecording, bool]:
    try:
        ref, created = repo.store_reference(db, line, rec.path, rec.filename, sha256=rec.sha256)
        db.commit()
    except Exception:
        db.rollback()
        raise
    return ref, created


@router.get("/references", response_model=list[ReferenceOut])
def list_references(p: ViewerKey, db: DbSession):
    """Every stored reference recording, newest first per line."""
    rows = db.execute(select(m.ReferenceRecording, m.Line.code).join(m.Line)
                      .order_by(m.Line.code, m.ReferenceRecording.id.desc())).all()
    return [views.reference_dict(r, code) for r, code in rows]


@router.get("/lines/{code}/reference/profile", response_model=Profile,
            responses={404: err("unknown line or no reference")})
def reference_profile(code: str, p: ViewerKey, db: DbSession, from_m: Metres = None, to_m: Metres = None,
                      channel: ChannelChoice = "both", kind: ProfileKind = "profile",
                      max_points: int = Query(2000, ge=2, le=200000)):
    """A range of the line's current reference profile (same shape as a run's profile, no speed)."""
    line = views.get_line(db, code)
    ref = repo.current_reference(db, line.id)
    if ref is None:
        raise HTTPException(404, f"line {code!r} has no reference recording")
    return JSONResponse(profiles.reference_profile(db, ref, from_m, to_m, channel, kind, max_points))
