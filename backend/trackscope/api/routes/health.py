"""``GET /api/v1/health``: liveness and database check (anonymous).

The handler runs in the event loop and needs no worker thread, so it answers at once while the API is
saturated. The database check (``SELECT 1``) runs at most once per :data:`CHECK_EVERY_S` in a thread of
its own limiter (never queued behind API requests); concurrent health requests share it.
"""

from __future__ import annotations

import asyncio
import time

import anyio.to_thread
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from trackscope import ALGORITHM_VERSION, __version__
from trackscope.api.schemas import Health
from trackscope.db.session import get_engine

router = APIRouter(tags=["service"])
#: A database check is reused for this long, s.
CHECK_EVERY_S = 1.0


class DbProbe:
    """The latest database check of one app (see the module docstring)."""

    def __init__(self, db_url: str):
        self.db_url = db_url
        self.ok = False
        self.checked_at = -1e9
        self._running: asyncio.Future | None = None
        self._limiter = anyio.CapacityLimiter(1)

    def _check(self) -> bool:
        try:
            with get_engine(self.db_url).connect() as conn:
                conn.execute(text("SELECT 1"))
            return True
        except SQLAlchemyError:
            return False

    async def status(self) -> bool:
        if time.monotonic() - self.checked_at < CHECK_EVERY_S:
            return self.ok
        if self._running is None:
            self._running = asyncio.ensure_future(anyio.to_thread.run_sync(self._check, limiter=self._limiter))
            try:
                self.ok = await self._running
                self.checked_at = time.monotonic()
            finally:
                self._running = None
            return self.ok
        return await asyncio.shield(self._running)


@router.get("/health", response_model=Health, responses={503: {"model": Health, "description": "database down"}})
async def health(request: Request):
    """Liveness + database check (anonymous): 200 when the database answers, 503 otherwise."""
    probe = getattr(request.app.state, "db_probe", None)
    if probe is None:
        probe = request.app.state.db_probe = DbProbe(request.app.state.db_url)
    db_ok = await probe.status()
    body = Health(status="ok" if db_ok else "degraded", database=db_ok, version=__version__,
                  algorithm_version=ALGORITHM_VERSION)
    return JSONResponse(body.model_dump(), status_code=200 if db_ok else 503)
