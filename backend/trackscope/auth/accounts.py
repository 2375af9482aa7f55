"""User accounts, login sessions and API keys (callers own the transaction unless a function says otherwise).

- Passwords: argon2id (argon2-cffi ``PasswordHasher``).
- Browser sessions: a random token (the ``ts_session`` cookie); the ``sessions`` table keeps its SHA-256,
  the CSRF token of the session and the expiry (``TRACKSCOPE_SESSION_HOURS``).
- API keys ``ts_<prefix>_<secret>``: only the SHA-256 is stored (the key has 256 bits of entropy, so a fast
  hash is the standard choice); revocable, per device, with a role.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import secrets
from dataclasses import dataclass

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session as DbSession

from trackscope.auth.roles import check_role, has_role
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import session_scope

_hasher = PasswordHasher()


def hash_password(password: str) -> str:
    """argon2id hash of a password."""
    return _hasher.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """True when ``password`` matches the stored argon2 hash."""
    try:
        return _hasher.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def sha256_hex(text: str) -> str:
    """Hex SHA-256 of a token or key (what the tables store instead of the secret)."""
    return hashlib.sha256(text.encode()).hexdigest()


def _aware(t: dt.datetime) -> dt.datetime:
    # SQLite returns naive datetimes (stored as UTC).
    return t if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)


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


def create_api_key(db: DbSession, name: str, role: str = "engineer", device: str | None = None
                   ) -> tuple[m.ApiKey, str]:
    """Add an API key (caller commits); returns the row and the key itself (shown once, never stored)."""
    if not name:
        raise ValueError("an API key needs a name")
    check_role(role)
    prefix = secrets.token_hex(4)
    key = f"ts_{prefix}_{secrets.token_urlsafe(32)}"
    row = m.ApiKey(name=name, prefix=prefix, key_hash=sha256_hex(key), role=role,
                   device=repo.get_or_create_device(db, device))
    db.add(row)
    db.flush()
    return row, key


def authenticate(db: DbSession, username: str, password: str) -> m.User | None:
    """The active user with this name and password, or None."""
    user = db.scalar(select(m.User).where(m.User.username == username))
    if user is None or not user.active or not verify_password(user.password_hash, password):
        return None
    return user


def create_session(db: DbSession, user: m.User) -> tuple[str, str]:
    """Start a login session (caller commits); returns ``(session_token, csrf_token)``."""
    token = secrets.token_urlsafe(32)
    csrf = secrets.token_urlsafe(24)
    hours = get_settings().session_hours
    db.add(m.Session(token_hash=sha256_hex(token), csrf_token=csrf, user_id=user.id,
                     expires_at=m.utcnow() + dt.timedelta(hours=hours)))
    db.flush()
    return token, csrf


def end_session(db: DbSession, token: str | None) -> None:
    """Delete the session of a cookie token (logout; caller commits)."""
    if token:
        db.execute(delete(m.Session).where(m.Session.token_hash == sha256_hex(token)))


def bootstrap_admin(url: str | None = None) -> dict[str, str] | None:
    """Create user ``admin`` (random password) and an admin API key when no user exists.

    Returns ``{"username", "password", "api_key"}`` (to be printed once) or None. Only hashes are stored.
    """
    with session_scope(url) as db:
        if db.scalar(select(func.count()).select_from(m.User)):
            return None
        password = secrets.token_urlsafe(12)
        create_user(db, "admin", password, "admin")
        _, key = create_api_key(db, "bootstrap-admin", "admin")
        return {"username": "admin", "password": password, "api_key": key}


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
        """True when the caller has at least ``role``."""
        return has_role(self.role, role)


def session_principal(db: DbSession, token: str | None) -> Principal | None:
    """The principal of a session cookie token, or None when absent / expired / unknown / user disabled."""
    if not token:
        return None
    row = db.scalar(select(m.Session).where(m.Session.token_hash == sha256_hex(token)))
    if row is None or _aware(row.expires_at) < m.utcnow() or not row.user.active:
        return None
    return Principal(name=row.user.username, role=row.user.role, kind="session", user_id=row.user_id,
                     csrf_token=row.csrf_token)


def apikey_principal(db: DbSession, key: str) -> Principal | None:
    """The principal of an API key, or None when unknown or revoked (records the last use, throttled)."""
    row = db.scalar(select(m.ApiKey).where(m.ApiKey.key_hash == sha256_hex(key)))
    if row is None or row.revoked_at is not None:
        return None
    now = m.utcnow()
    if row.last_used_at is None or _aware(row.last_used_at) < now - dt.timedelta(minutes=1):
        row.last_used_at = now  # throttled: no database write on every request
        db.commit()
    return Principal(name=f"apikey:{row.name}", role=row.role, kind="apikey", api_key_id=row.id,
                     device_code=row.device.code if row.device else None)
