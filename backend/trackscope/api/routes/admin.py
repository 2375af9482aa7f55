"""Administration: users, API keys, re-analysis jobs (``/api/v1/admin``, admin role)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, Request, Response
from sqlalchemy import select

from trackscope.api import views
from trackscope.api.deps import AdminKey, DbSession, RowId
from trackscope.api.schemas import ERRORS, ApiKeyCreated, ApiKeyIn, ApiKeyOut, JobOut, ServerLoad, UserCreated, UserIn, \
    UserOut, err
from trackscope.auth import accounts
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db.session import get_engine

router = APIRouter(prefix="/admin", tags=["admin"], responses=ERRORS)


@router.get("/users", response_model=list[UserOut])
def list_users(p: AdminKey, db: DbSession):
    """Every user account."""
    return [views.user_dict(u) for u in db.scalars(select(m.User).order_by(m.User.username))]


@router.post("/users", status_code=201, response_model=UserCreated, responses={409: err("the name is taken")})
def add_user(payload: UserIn, p: AdminKey, db: DbSession):
    """Create a user (argon2id password hash)."""
    try:
        u = accounts.create_user(db, payload.username, payload.password, payload.role)
        db.commit()
    except ValueError as exc:
        db.rollback()
        raise HTTPException(409 if "exists" in str(exc) else 422, str(exc)) from None
    return {"id": u.id, "username": u.username, "role": u.role}


@router.get("/apikeys", response_model=list[ApiKeyOut])
def list_keys(p: AdminKey, db: DbSession):
    """Every API key (never the key itself: ``prefix`` identifies it)."""
    return [views.key_dict(k) for k in db.scalars(select(m.ApiKey).order_by(m.ApiKey.id))]


@router.post("/apikeys", status_code=201, response_model=ApiKeyCreated)
def add_key(payload: ApiKeyIn, p: AdminKey, db: DbSession):
    """Create an API key; the key is in this response only."""
    try:
        row, key = accounts.create_api_key(db, payload.name, payload.role, payload.device)
        db.commit()
    except ValueError as exc:
        db.rollback()
        raise HTTPException(422, str(exc)) from None
    return {**views.key_dict(row), "key": key}


@router.delete("/apikeys/{key_id}", status_code=204, response_class=Response, responses={404: err("unknown key")})
def revoke_key(key_id: RowId, p: AdminKey, db: DbSession):
    """Revoke an API key (it stays listed with ``revoked_at``)."""
    row = db.get(m.ApiKey, key_id)
    if row is None:
        raise HTTPException(404, f"API key {key_id} not found")
    if row.revoked_at is None:
        row.revoked_at = m.utcnow()
        db.commit()
    return Response(status_code=204)


@router.get("/jobs", response_model=list[JobOut])
def list_jobs(p: AdminKey, db: DbSession, limit: int = Query(20, ge=1, le=200)):
    """Recent re-analysis jobs (nightly / manual) with their counts and runs per minute."""
    return [views.job_dict(j) for j in db.scalars(select(m.JobRecord).order_by(m.JobRecord.id.desc()).limit(limit))]


@router.get("/load", response_model=ServerLoad)
def server_load(request: Request, p: AdminKey, window_s: float = Query(60.0, gt=0, le=3600)):
    """What this web process is doing now: its admission lanes (served, waiting, shed, and their server-side
    latencies over the last ``window_s``), the clients' 429s, uploads being validated and database
    connections in use."""
    stats = request.app.state.admission.stats(window_s)
    clients = stats.pop("clients")
    pool = get_engine(request.app.state.db_url).pool
    checked_out = pool.checkedout() if hasattr(pool, "checkedout") else None
    return {"lanes": stats, "clients_in_flight": clients["in_flight"], "refused_429": clients["refused_429"],
            "validating": getattr(request.app.state, "validating", 0), "db_pool_checked_out": checked_out,
            "db_pool_size": get_settings().db_pool_size}
