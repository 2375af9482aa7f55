"""``GET /api/v1/health``: liveness and database check (anonymous).

The handler runs in the event loop and waits for no worker thread, so it answers at once while the API
is saturated. The database check (``SELECT 1``) runs in the background, at most once per
:data:`CHECK_EVERY_S`, in a thread of its own limiter (never queued behind API requests): a health request
starts the next check when the last is older than that and answers with the last result, waiting for the
running check only when no check has finished within :data:`STALE_AFTER_S` (the first request, or a check
that hangs on an unreachable database), so a database that is down turns the answer to 503 within about
:data:`CHECK_EVERY_S` plus the check's own time-out. Answering from the last result keeps the thread hop,
its wait for the GIL and the database round trip off the answer path of every tenth health request
(at one check per 0.1 s).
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
#: A database check is reused for this long, s (then the next one starts in the background).
CHECK_EVERY_S = 1.0
#: A result older than this is not used: the request waits for the running check, s.
STALE_AFTER_S = 3.0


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

    async def _refresh(self) -> bool:
        try:
            self.ok = await anyio.to_thread.run_sync(self._check, limiter=self._limiter)
            self.checked_at = time.monotonic()
            return self.ok
        finally:
            self._running = None

    async def status(self) -> bool:
        age = time.monotonic() - self.checked_at
        if age < CHECK_EVERY_S:
            return self.ok
        running = self._running
        if running is None:
            running = self._running = asyncio.ensure_future(self._refresh())
        if age < STALE_AFTER_S:
            return self.ok  # the last result; the next is on its way
        return await asyncio.shield(running)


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
