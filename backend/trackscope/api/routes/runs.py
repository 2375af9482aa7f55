"""Runs: upload, list, detail, re-analysis (``/api/v1/runs``)."""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import func, select

from trackscope.api import views
from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.schemas import (
    ERRORS,
    RunCreated,
    RunDetail,
    RunList,
    RunQueued,
    RunStatus,
    RunUploadForm,
    err,
    multipart_body,
)
from trackscope.api.upload import receive_multipart
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.ingest.reader import LogError, load_and_validate
from trackscope.worker import jobs, queue

router = APIRouter(prefix="/runs", tags=["runs"])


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


@router.post("", status_code=201, response_model=RunCreated, openapi_extra=multipart_body(RunUploadForm),
             responses={200: {"model": RunCreated, "description": "the same file was uploaded before"},
                        413: err("upload larger than TRACKSCOPE_MAX_UPLOAD_MB"), **ERRORS})
async def upload_run(request: Request, p: EngineerKey, db: DbSession):
    """Upload a log (multipart ``file`` + optional ``metadata`` JSON). Validated before anything is stored."""
    s = get_settings()
    rec = await receive_multipart(request, s.tmp_dir, s.max_upload_bytes)
    try:
        metadata = _parse_metadata(rec.fields.get("metadata"))
        if p.device_code and not metadata.get("device"):
            metadata["device"] = p.device_code
        existing = db.scalar(select(m.Run).where(m.Run.sha256 == rec.sha256))
        if existing is None:
            try:
                await run_in_threadpool(load_and_validate, rec.path, metadata, name=rec.filename)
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
    return JSONResponse(RunCreated(**body).model_dump(), status_code=200 if duplicate else 201)


@router.get("", response_model=RunList, responses=ERRORS)
def list_runs(p: ViewerKey, db: DbSession, line: str | None = None, status: RunStatus | None = None,
              limit: int = Query(50, ge=1, le=1000), offset: int = Query(0, ge=0)):
    """Runs, newest (started_at, else uploaded_at) first; filter by line code and status."""
    q = select(m.Run)
    if line:
        q = q.where(m.Run.line_code == line)
    if status:
        q = q.where(m.Run.status == status)
    total = db.scalar(select(func.count()).select_from(q.subquery()))
    order = func.coalesce(m.Run.started_at, m.Run.uploaded_at).desc()
    rows = db.scalars(q.order_by(order, m.Run.id.desc()).limit(limit).offset(offset))
    return {"items": [views.run_summary(r) for r in rows], "total": int(total or 0)}


@router.get("/{run_id}", response_model=RunDetail, responses={404: err("unknown run"), **ERRORS})
def get_run(run_id: int, p: ViewerKey, db: DbSession):
    """One run: status, progress, metadata, the current analysis and its section codes."""
    return views.run_detail(views.get_run(db, run_id))


@router.post("/{run_id}/reanalyze", status_code=202, response_model=RunQueued,
             responses={404: err("unknown run"), 409: err("already queued or running"), **ERRORS})
def reanalyze_run(run_id: int, p: EngineerKey, db: DbSession):
    """Queue the run for analysis again (the current results stay served until the new ones are written)."""
    views.get_run(db, run_id)
    if not jobs.request_reanalysis(db, run_id):
        raise HTTPException(409, f"run {run_id} is already queued or being analysed")
    db.commit()
    queue.enqueue(run_id, "manual")
    return JSONResponse({"id": run_id, "status": m.QUEUED, "status_url": f"/api/v1/runs/{run_id}"}, status_code=202)
