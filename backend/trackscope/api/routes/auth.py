"""Login sessions: ``/api/v1/auth/login``, ``logout``, ``me``."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response

from trackscope.api.deps import CSRF_COOKIE, SESSION_COOKIE, CurrentUser, DbSession
from trackscope.api.schemas import ERRORS, LoginIn, LoginOut, Me, err
from trackscope.auth import accounts, throttle
from trackscope.config import get_settings

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post("/login", response_model=LoginOut,
             responses={401: ERRORS[401], 422: ERRORS[422],
                        429: err("too many failed logins for this user name or address (see Retry-After)"),
                        503: err("too many logins in progress (see Retry-After)")})
def login(payload: LoginIn, request: Request, response: Response, db: DbSession):
    """Log in; sets the ``ts_session`` (HttpOnly) and ``ts_csrf`` (readable by JS) cookies.

    Failed logins are throttled per user name and per client address (429 with ``Retry-After``)."""
    address = request.client.host if request.client else "unknown"
    wait_s = throttle.retry_after_s(db, payload.username, address)
    if wait_s:
        raise HTTPException(429, f"too many failed logins for this user name or from this address; try again in "
                                 f"{wait_s} s", headers={"Retry-After": str(wait_s)})
    try:
        user = accounts.authenticate(db, payload.username, payload.password)
    except accounts.HashingBusy as exc:
        raise HTTPException(503, str(exc), headers={"Retry-After": "2"}) from None
    if user is None:
        throttle.record_failure(db, payload.username, address)
        db.commit()
        raise HTTPException(401, "wrong username or password")
    throttle.record_success(db, payload.username)
    token, csrf = accounts.create_session(db, user)
    db.commit()
    s = get_settings()
    max_age = int(s.session_hours * 3600)
    response.set_cookie(SESSION_COOKIE, token, max_age=max_age, httponly=True, samesite="lax",
                        secure=s.cookie_secure, path="/")
    response.set_cookie(CSRF_COOKIE, csrf, max_age=max_age, httponly=False, samesite="lax",
                        secure=s.cookie_secure, path="/")
    return {"username": user.username, "role": user.role}


@router.post("/logout", status_code=204, response_class=Response, responses=ERRORS)
def logout(request: Request, p: CurrentUser, db: DbSession):
    """End the session (the cookie's row is deleted server-side) and clear the cookies."""
    accounts.end_session(db, request.cookies.get(SESSION_COOKIE))
    db.commit()
    resp = Response(status_code=204)
    resp.delete_cookie(SESSION_COOKIE, path="/")
    resp.delete_cookie(CSRF_COOKIE, path="/")
    return resp


@router.get("/me", response_model=Me, responses=ERRORS)
def me(p: CurrentUser):
    """Who is calling (and the session's CSRF token)."""
    return {"username": p.name, "role": p.role, "csrf_token": p.csrf_token}
