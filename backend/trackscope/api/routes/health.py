"""``GET /api/v1/health``: liveness and database check (anonymous)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError

from trackscope import ALGORITHM_VERSION, __version__
from trackscope.api.deps import DbSession
from trackscope.api.schemas import Health

router = APIRouter(tags=["service"])


@router.get("/health", response_model=Health, responses={503: {"model": Health, "description": "database down"}})
def health(db: DbSession):
    """Liveness + database check (anonymous): 200 when the database answers, 503 otherwise."""
    try:
        db.execute(select(1))
        db_ok = True
    except SQLAlchemyError:
        db_ok = False
    body = Health(status="ok" if db_ok else "degraded", database=db_ok, version=__version__,
                  algorithm_version=ALGORITHM_VERSION)
    return JSONResponse(body.model_dump(), status_code=200 if db_ok else 503)
