"""Runs: upload, list, detail, re-analysis (``/api/v1/runs``)."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response
from sqlalchemy import func, select
from sqlalchemy.orm import selectinload

from trackscope.api import views
from trackscope.api.deps import AdminKey, DbSession, EngineerKey, Offset, RunId, ViewerKey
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
from trackscope.api.upload import (
    client_gone,
    inspect,
    read_small_body,
    receive_multipart,
    validate_log_file,
    validation_slot,
)
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import blobstore, repo
from trackscope.ingest.metadata import MAX_BYTES, parse_metadata_text
from trackscope.ingest.reader import LogError
from trackscope.worker import jobs, queue

router = APIRouter(prefix="/runs", tags=["runs"])
#: Status logged for an upload whose client disconnected (nginx's "client closed request"; never received).
CLIENT_CLOSED = 499
log = logging.getLogger("trackscope.api")


def _duplicate_body(run: m.Run, sent: dict[str, Any] | None) -> dict[str, Any]:
    differs = sent is not None and repo.jsonable(sent) != (run.metadata_json or {})
    message = f"this file (or the same recording) was uploaded before as run {run.id}; nothing was stored"
    if differs:
        message += (" and its metadata was NOT changed (it differs from what you sent): "
                    f"PATCH /api/v1/runs/{run.id} to correct it")
    return {"id": run.id, "status": run.status, "status_url": f"/api/v1/runs/{run.id}", "duplicate": True,
            "metadata_differs": differs, "message": message, "sha256": run.sha256}


@router.post("", status_code=201, response_model=RunCreated, openapi_extra=multipart_body(RunUploadForm),
             responses={200: {"model": RunCreated, "description": "the same file was uploaded before (nothing "
                                                                  "changed; metadata_differs tells whether the "
                                                                  "sent metadata differs from the stored run's)"},
                        413: err("upload larger than TRACKSCOPE_MAX_UPLOAD_MB"), **ERRORS})
async def upload_run(request: Request, p: EngineerKey, db: DbSession):
    """Upload a log (multipart ``file`` + optional ``metadata`` JSON).

    Metadata and log are validated before anything is stored: 422 with one message otherwise (unknown line,
    vehicle or station, bad direction or ``started_at``, ... or the log validator's verdict); 413 when the
    file passes the upload, inflated-size or line caps. The same file, or the same recording in another
    compression or line-end convention, answers 200 with the run stored before. Nothing is stored when
    the client has disconnected before validation finished.
    """
    s = get_settings()
    rec = await receive_multipart(request, s.tmp_dir, s.max_upload_bytes)
    try:
        text = rec.fields.get("metadata")
        sent = parse_metadata_text(text) if text is not None and text.strip() else None
        metadata = dict(sent or {})
        if p.device_code and not metadata.get("device"):
            metadata["device"] = p.device_code
        async with validation_slot(request):
            if await client_gone(request, rec):
                return Response(status_code=CLIENT_CLOSED)
            content = await run_in_threadpool(inspect, rec, s.log_limits())
            existing = await run_in_threadpool(_check_and_find, db, metadata, rec.sha256, content.sha256)
            if existing is not None:
                return JSONResponse(RunCreated(**_duplicate_body(existing, None if sent is None else metadata))
                                    .model_dump(), status_code=200)
            await run_in_threadpool(validate_log_file, rec.path, metadata, rec.filename, s.log_limits())
        if await client_gone(request, rec):
            return Response(status_code=CLIENT_CLOSED)
        run, duplicate = await run_in_threadpool(
            repo.add_run, db, tmp_path=rec.path, sha256=rec.sha256, size_bytes=rec.size_bytes,
            filename=rec.filename, metadata=metadata, uploaded_by=p.name, content_sha256=content.sha256)
    except LogError as exc:  # MetadataError included
        raise HTTPException(422, str(exc)) from None
    finally:
        rec.cleanup()
    if duplicate:  # stored by a concurrent upload of the same file a moment ago
        return JSONResponse(RunCreated(**_duplicate_body(run, metadata)).model_dump(), status_code=200)
    await run_in_threadpool(queue.enqueue, run.id)
    body = RunCreated(id=run.id, status=run.status, status_url=f"/api/v1/runs/{run.id}", duplicate=False,
                      sha256=run.sha256)
    return JSONResponse(body.model_dump(), status_code=201)


def _check_and_find(db, metadata: dict[str, Any], sha256: str, content_sha256: str | None) -> m.Run | None:
    """Check the metadata against the database and find a run with the same bytes or content; ends the
    transaction, so no connection is held during the validation that follows."""
    try:
        repo.check_run_metadata(db, metadata)
        return repo.find_run_by_content(db, sha256, content_sha256)
    finally:
        db.rollback()


@router.get("", response_model=RunList, responses=ERRORS)
def list_runs(p: ViewerKey, db: DbSession, line: str | None = None, status: RunStatus | None = None,
              limit: int = Query(50, ge=1, le=1000), offset: Offset = 0):
    """Runs, newest (started_at, else uploaded_at) first; filter by line code and status."""
    q = select(m.Run)
    if line:
        q = q.where(m.Run.line_code == line)
    if status:
        q = q.where(m.Run.status == status)
    total = db.scalar(select(func.count()).select_from(q.subquery()))
    order = func.coalesce(m.Run.started_at, m.Run.uploaded_at).desc()
    rows = db.scalars(q.order_by(order, m.Run.id.desc()).limit(limit).offset(offset)
                      .options(selectinload(m.Run.current_analysis), selectinload(m.Run.device)))
    return {"items": [views.run_summary(r) for r in rows], "total": int(total or 0)}


@router.get("/{run_id}", response_model=RunDetail, responses={404: err("unknown run"), **ERRORS})
def get_run(run_id: RunId, p: ViewerKey, db: DbSession):
    """One run: status, progress, metadata, the current analysis and its section codes."""
    return views.run_detail(views.get_run(db, run_id))


@router.post("/{run_id}/reanalyze", status_code=202, response_model=RunQueued,
             responses={404: err("unknown run"), 409: err("already queued or running"), **ERRORS})
def reanalyze_run(run_id: RunId, p: EngineerKey, db: DbSession):
    """Queue the run for analysis again (the current results stay served until the new ones are written)."""
    views.get_run(db, run_id)
    if not jobs.request_reanalysis(db, run_id):
        raise HTTPException(409, f"run {run_id} is already queued or being analysed")
    db.commit()
    queue.enqueue(run_id, "manual")
    return JSONResponse({"id": run_id, "status": m.QUEUED, "status_url": f"/api/v1/runs/{run_id}"}, status_code=202)


@router.patch("/{run_id}", response_model=RunDetail,
              openapi_extra={"requestBody": {"required": True, "content": {"application/json": {"schema": {
                  "type": "object", "additionalProperties": True,
                  "description": "metadata keys to set (log format v1 section 2); a key set to null is removed "
                                 "(JSON merge patch of the top level)"}}}}},
              responses={404: err("unknown run"), 409: err("the run is being analysed"),
                         413: err("body too large"), **ERRORS})
async def patch_run(run_id: RunId, request: Request, p: EngineerKey, db: DbSession):
    """Correct a run's metadata: the merged metadata is validated like an upload's (and the stored log with
    it), stored, and the run is queued for analysis again. The previous results stay served until then."""
    body = await read_small_body(request, MAX_BYTES)
    try:
        patch = parse_metadata_text(body, "request body")
        path, filename, metadata, meta = await run_in_threadpool(_merged_metadata, db, run_id, patch)
        async with validation_slot(request):
            await run_in_threadpool(validate_log_file, path, metadata, filename, get_settings().log_limits())
    except LogError as exc:
        raise HTTPException(422, str(exc)) from None
    detail = await run_in_threadpool(_apply_patch, db, run_id, meta)
    await run_in_threadpool(queue.enqueue, run_id, "edit")
    return detail


def _refuse_running(run: m.Run) -> None:
    if run.status == m.RUNNING:
        raise HTTPException(409, f"run {run.id} is being analysed; correct it when the analysis has finished")


def _merged_metadata(db, run_id: int, patch: dict[str, Any]):
    """The run's metadata with the patch applied, checked against the database (ends the transaction)."""
    try:
        run = views.get_run(db, run_id)
        _refuse_running(run)
        metadata = {k: v for k, v in {**(run.metadata_json or {}), **patch}.items() if v is not None}
        return blobstore.path_for(run.sha256), run.filename, metadata, repo.check_run_metadata(db, metadata)
    finally:
        db.rollback()


def _apply_patch(db, run_id: int, meta) -> dict[str, Any]:
    run = views.get_run(db, run_id)
    _refuse_running(run)
    repo.apply_metadata(db, run, meta)
    db.flush()
    if run.status != m.QUEUED and not jobs.request_reanalysis(db, run_id):
        db.rollback()
        raise HTTPException(409, f"run {run_id} is being analysed; correct it when the analysis has finished")
    db.commit()
    db.refresh(run)
    return views.run_detail(run)


@router.delete("/{run_id}", status_code=204, response_class=Response,
               responses={404: err("unknown run"), **ERRORS})
def delete_run(run_id: RunId, p: AdminKey, db: DbSession):
    """Delete a run with its stored raw file, analyses and results (admin). An analysis still running for it
    is discarded (its claim is gone)."""
    views.get_run(db, run_id)
    sha = repo.delete_run(db, run_id)
    db.commit()
    if sha is not None:
        blobstore.discard(sha)
    log.info("run %s deleted by %s", run_id, p.name)
    return Response(status_code=204)
