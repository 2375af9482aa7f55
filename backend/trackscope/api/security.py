"""Accounts, sessions, API keys and the FastAPI dependencies that enforce them.

- Passwords: argon2id (argon2-cffi ``PasswordHasher``).
- Browser sessions: a random token in the HttpOnly ``ts_session`` cookie; the table keeps its SHA-256.
  State-changing requests authenticated by the cookie must send ``X-CSRF-Token`` equal to the
  ``ts_csrf`` cookie and to the session's token (double submit, checked server-side too).
- API keys (header ``X-API-Key``): ``ts_<prefix>_<secret>``; only the SHA-256 is stored (the key has
  256 bits of entropy, so a fast hash is the standard choice); revocable, per device, with a role.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
from dataclasses import dataclass

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from fastapi import Depends, HTTPException, Request
from sqlalchemy import select
from sqlalchemy.orm import Session as DbSession

from trackscope.config import get_settings
from trackscope.db import models as m

SESSION_COOKIE = "ts_session"
CSRF_COOKIE = "ts_csrf"
CSRF_HEADER = "X-CSRF-Token"
API_KEY_HEADER = "X-API-Key"
ROLE_RANK = {"viewer": 0, "engineer": 1, "admin": 2}
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}

_hasher = PasswordHasher()


def hash_password(password: str) -> str:
    """argon2id hash of a password."""
    return _hasher.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    try:
        return _hasher.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def sha256_hex(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def check_role(role: str) -> str:
    if role not in ROLE_RANK:
        raise ValueError(f"role must be one of {', '.join(ROLE_RANK)}, got {role!r}")
    return role


# ---------------------------------------------------------------------------------------------- creation
def create_user(db: DbSession, username: str, password: str, role: str = "engineer") -> m.User:
    """Add a user (caller commits). Raises ValueError for a bad role, empty name/password or a taken name."""
    username = (username or "").strip()
    if not username or not password:
        raise ValueError("username and password must not be empty")
    check_role(role)
    if db.scalar(select(m.User).where(m.User.username == username)) is not None:
        raise ValueError(f"user {username!r} exists")
    user = m.User(username=username, password_hash=hash_password(password), role=role)
    db.add(user)
    db.flush()
    return user


def get_or_create_device(db: DbSession, code: str | None) -> m.Device | None:
    if not code:
        return None
    code = str(code)[:100]
    dev = db.scalar(select(m.Device).where(m.Device.code == code))
    if dev is None:
        dev = m.Device(code=code)
        db.add(dev)
        db.flush()
    return dev


def create_api_key(db: DbSession, name: str, role: str = "engineer", device: str | None = None) -> tuple[m.ApiKey, str]:
    """Add an API key (caller commits); returns the row and the key itself (shown once, never stored)."""
    if not name:
        raise ValueError("an API key needs a name")
    check_role(role)
    prefix = secrets.token_hex(4)
    key = f"ts_{prefix}_{secrets.token_urlsafe(32)}"
    row = m.ApiKey(name=name, prefix=prefix, key_hash=sha256_hex(key), role=role,
                   device=get_or_create_device(db, device))
    db.add(row)
    db.flush()
    return row, key


def create_session(db: DbSession, user: m.User) -> tuple[str, str]:
    """Start a login session (caller commits); returns ``(session_token, csrf_token)``."""
    token = secrets.token_urlsafe(32)
    csrf = secrets.token_urlsafe(24)
    hours = get_settings().session_hours
    db.add(m.Session(token_hash=sha256_hex(token), csrf_token=csrf, user_id=user.id,
                     expires_at=m.utcnow() + dt.timedelta(hours=hours)))
    db.flush()
    return token, csrf


# ---------------------------------------------------------------------------------------------- principal
@dataclass
class Principal:
    """Who is calling: a logged-in user or an API key."""

    name: str
    role: str
    kind: str  # "session" | "apikey"
    user_id: int | None = None
    api_key_id: int | None = None
    device_code: str | None = None
    csrf_token: str | None = None

    def has(self, role: str) -> bool:
        return ROLE_RANK[self.role] >= ROLE_RANK[role]


def _aware(t: dt.datetime) -> dt.datetime:
    # SQLite returns naive datetimes (stored as UTC).
    return t if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)


def session_principal(db: DbSession, token: str | None) -> Principal | None:
    """The principal of a session cookie, or None when absent / expired / unknown."""
    if not token:
        return None
    row = db.scalar(select(m.Session).where(m.Session.token_hash == sha256_hex(token)))
    if row is None or _aware(row.expires_at) < m.utcnow() or not row.user.active:
        return None
    return Principal(name=row.user.username, role=row.user.role, kind="session", user_id=row.user_id,
                     csrf_token=row.csrf_token)


def apikey_principal(db: DbSession, key: str) -> Principal | None:
    row = db.scalar(select(m.ApiKey).where(m.ApiKey.key_hash == sha256_hex(key)))
    if row is None or row.revoked_at is not None:
        return None
    now = m.utcnow()
    if row.last_used_at is None or _aware(row.last_used_at) < now - dt.timedelta(minutes=1):
        row.last_used_at = now  # throttled: no database write on every request
        db.commit()
    return Principal(name=f"apikey:{row.name}", role=row.role, kind="apikey", api_key_id=row.id,
                     device_code=row.device.code if row.device else None)


def get_db(request: Request):
    """Request-scoped database session."""
    from trackscope.db.session import get_sessionmaker

    db = get_sessionmaker(request.app.state.db_url)()
    try:
        yield db
    finally:
        db.close()


def current_principal(request: Request, db: DbSession = Depends(get_db)) -> Principal:
    """Authenticate the request (API key first, then session cookie); 401 / 403 otherwise."""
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


def require(role: str):
    """Dependency factory: the caller must have at least ``role``."""

    def _dep(p: Principal = Depends(current_principal)) -> Principal:
        if not p.has(role):
            raise HTTPException(403, f"requires role {role}")
        return p

    return _dep
