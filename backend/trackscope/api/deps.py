"""FastAPI dependencies of the routes, as ``Annotated`` aliases.

``DbSession`` is a request-scoped database session; ``CurrentUser`` authenticates the request (API key
first, then the session cookie; state-changing requests with the cookie need the CSRF header);
``ViewerKey`` / ``EngineerKey`` / ``AdminKey`` additionally require that role.

Authentication ends its database transaction, so the request holds no pooled connection between the
look-up of its credentials and the route's own first query (nor while an upload is being received).

Typed parameters refuse what the database could not take, at the door with a 422: ``RunId`` / ``RowId``
(ids within the ``INTEGER`` columns), ``Offset`` (within 64 bits), ``Metres`` (finite, within
:data:`MAX_ABS_M`).
"""

from __future__ import annotations

import hmac
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session

from trackscope.auth.accounts import Principal, apikey_principal, session_principal
from trackscope.db.session import get_sessionmaker

SESSION_COOKIE = "ts_session"
CSRF_COOKIE = "ts_csrf"
CSRF_HEADER = "X-CSRF-Token"
API_KEY_HEADER = "X-API-Key"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: Largest id of the ``INTEGER`` primary keys (32-bit on PostgreSQL).
MAX_ID = 2**31 - 1
#: Largest offset of a listing (64-bit on both databases).
MAX_OFFSET = 2**63 - 1
#: Largest distance accepted as a range bound, m (a million km; beyond it index arithmetic overflows).
MAX_ABS_M = 1e9

RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id")]
RowId = Annotated[int, Path(ge=1, le=MAX_ID, description="row id")]
Offset = Annotated[int, Query(ge=0, le=MAX_OFFSET, description="rows to skip")]
Metres = Annotated[float | None, Query(ge=-MAX_ABS_M, le=MAX_ABS_M, allow_inf_nan=False,
                                       description="chainage / distance bound, m (finite)")]


async def get_db(request: Request) -> AsyncIterator[Session]:
    """Request-scoped database session on the app's database.

    Created in the event loop (a session connects only at its first query, so this does no I/O: one worker
    thread hop fewer per request); closed in a worker thread (closing may roll back over the network)."""
    db = get_sessionmaker(request.app.state.db_url)()
    try:
        yield db
    finally:
        await run_in_threadpool(db.close)


DbSession = Annotated[Session, Depends(get_db)]


def current_principal(request: Request, db: DbSession) -> Principal:
    """Authenticate the request (API key first, then session cookie); 401 / 403 otherwise."""
    try:
        return _authenticate(request, db)
    finally:
        db.rollback()  # end the look-up's transaction: the connection goes back to the pool


def _authenticate(request: Request, db: Session) -> Principal:
    key = request.headers.get(API_KEY_HEADER)
    if key:
        p = apikey_principal(db, key.strip())
        if p is None:
            raise HTTPException(401, "invalid or revoked API key")
        return p
    p = session_principal(db, request.cookies.get(SESSION_COOKIE))
    if p is None:
        raise HTTPException(401, "not logged in")
    if request.method not in SAFE_METHODS:
        header = request.headers.get(CSRF_HEADER) or ""
        cookie = request.cookies.get(CSRF_COOKIE) or ""
        if not header or not hmac.compare_digest(header, cookie) or not hmac.compare_digest(header, p.csrf_token or ""):
            raise HTTPException(403, "missing or wrong CSRF token (send header X-CSRF-Token = ts_csrf cookie)")
    return p


CurrentUser = Annotated[Principal, Depends(current_principal)]


def require(role: str):
    """Dependency: the authenticated caller must have at least ``role`` (403 otherwise)."""

    async def _dep(p: CurrentUser) -> Principal:  # async: a pure check needs no worker thread hop
        if not p.has(role):
            raise HTTPException(403, f"requires role {role}")
        return p

    _dep.__name__ = f"require_{role}"
    return _dep


ViewerKey = Annotated[Principal, Depends(require("viewer"))]
EngineerKey = Annotated[Principal, Depends(require("engineer"))]
AdminKey = Annotated[Principal, Depends(require("admin"))]


def has_session(request: Request) -> bool:
    """True when the request carries a valid session cookie (for the HTML pages, which redirect otherwise)."""
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        return False
    with get_sessionmaker(request.app.state.db_url)() as db:
        return session_principal(db, token) is not None
