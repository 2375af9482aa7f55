"""Exception handlers of the app: every client error is ``{"detail": "<one message>"}`` with a 4xx, and
the database's own refusals of client values never become a 500.

* validation errors -> 422 with one flattened message;
* ``sqlalchemy.exc.DataError`` (PostgreSQL: NUL in text, a number out of a column's range) and
  ``OverflowError`` (SQLite: an integer beyond 64 bits) -> 422 — the safety net behind the checks at the
  door (typed parameters, :class:`~trackscope.api.middleware.RequestGuard`), so that a new route that
  forgets one still answers 4xx;
* ``IntegrityError`` -> 409 (a concurrent request stored the same thing first);
* a lost or unusable database connection (``OperationalError``, ``InterfaceError``, an invalidated
  connection) and an exhausted pool (``sqlalchemy.exc.TimeoutError``) -> 503 with ``Retry-After``;
  safe requests are marked retryable, and :class:`~trackscope.api.middleware.DbRetry` runs them once
  more on a fresh connection first;
* anything else -> 500 "internal server error", logged with its traceback.
"""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException

from trackscope.api.middleware import RETRYABLE_HEADER

log = logging.getLogger("trackscope.api")


def validation_message(exc: RequestValidationError) -> str:
    """All validation errors of a request as one line (``query offset: Input should be ...``)."""
    parts = []
    for err in exc.errors():
        loc = [str(x) for x in err.get("loc", ()) if x not in ("body",)]
        where = " ".join(loc) if loc else "request"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def _first_line(exc: BaseException) -> str:
    orig = getattr(exc, "orig", None) or exc
    return (str(orig).strip().splitlines() or [type(orig).__name__])[0][:200]


async def _validation(_request: Request, exc: RequestValidationError):
    return JSONResponse({"detail": validation_message(exc)}, status_code=422)


async def _http(_request: Request, exc: StarletteHTTPException):
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=exc.headers)


async def _overflow(request: Request, exc: OverflowError):
    log.info("number out of range on %s %s: %s", request.method, request.url.path, exc)
    return JSONResponse({"detail": "a number in the request is out of the range the service can store or "
                                   "compare (integers: at most 2147483647 for ids)"}, status_code=422)


def _unavailable(request: Request, detail: str, retry_after_s: int = 1) -> JSONResponse:
    headers = {"Retry-After": str(retry_after_s)}
    if request.method in ("GET", "HEAD"):
        headers[RETRYABLE_HEADER.decode()] = "1"
    return JSONResponse({"detail": detail}, status_code=503, headers=headers)


async def _pool_timeout(request: Request, exc: sa_exc.TimeoutError):
    log.warning("database pool exhausted on %s %s", request.method, request.url.path)
    return JSONResponse({"detail": "the server is busy (no database connection free); retry later"},
                        status_code=503, headers={"Retry-After": "2"})


async def _dbapi(request: Request, exc: sa_exc.DBAPIError):
    where = f"{request.method} {request.url.path}"
    if isinstance(exc, sa_exc.DataError):
        log.info("database refused a value on %s: %s", where, _first_line(exc))
        return JSONResponse({"detail": f"the request contains a value the database cannot store or compare: "
                                       f"{_first_line(exc)}"}, status_code=422)
    if isinstance(exc, sa_exc.IntegrityError):
        log.info("integrity conflict on %s: %s", where, _first_line(exc))
        return JSONResponse({"detail": "the request conflicts with data stored meanwhile; reload and retry"},
                            status_code=409)
    if exc.connection_invalidated or isinstance(exc, (sa_exc.OperationalError, sa_exc.InterfaceError)):
        log.warning("database unavailable on %s: %s", where, _first_line(exc))
        return _unavailable(request, "the database is unavailable for a moment (connection lost or busy); "
                                     "retry later")
    log.exception("database error on %s", where)
    return JSONResponse({"detail": "internal server error"}, status_code=500)


async def _unexpected(request: Request, exc: Exception):
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return JSONResponse({"detail": "internal server error"}, status_code=500)


def install(app: FastAPI) -> None:
    """Register the handlers on ``app``."""
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(OverflowError, _overflow)
    app.add_exception_handler(sa_exc.TimeoutError, _pool_timeout)
    app.add_exception_handler(sa_exc.DBAPIError, _dbapi)
    app.add_exception_handler(Exception, _unexpected)
