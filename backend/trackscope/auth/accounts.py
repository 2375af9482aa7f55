"""User accounts, login sessions and API keys (callers own the transaction unless a function says otherwise).

- Passwords: argon2id (argon2-cffi ``PasswordHasher``, its RFC 9106 "low memory" defaults: 64 MiB, 3
  passes, 4 lanes). At most ``TRACKSCOPE_LOGIN_CONCURRENCY`` hashes are computed at once per process (a
  semaphore), so parallel logins cost at most that many x 64 MiB; a login for an unknown or disabled
  user verifies against a dummy hash, so it takes as long as one for a known user (no enumeration by
  timing). Throttling of guesses: :mod:`trackscope.auth.throttle`.
- Browser sessions: a random token (the ``ts_session`` cookie); the ``sessions`` table keeps its SHA-256,
  the CSRF token of the session and the expiry (``TRACKSCOPE_SESSION_HOURS``).
- API keys ``ts_<prefix>_<secret>``: only the SHA-256 is stored (the key has 256 bits of entropy, so a fast
  hash is the standard choice); revocable, per device, with a role.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import secrets
import threading
from dataclasses import dataclass
from functools import lru_cache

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
#: Longest wait for a hashing slot before giving up (the caller answers 503), s.
HASH_WAIT_S = 30.0


class HashingBusy(RuntimeError):
    """No password-hashing slot became free in time."""


@lru_cache(maxsize=1)
def _hash_slots() -> threading.BoundedSemaphore:
    return threading.BoundedSemaphore(max(1, get_settings().login_concurrency))


class _HashSlot:
    def __enter__(self):
        if not _hash_slots().acquire(timeout=HASH_WAIT_S):
            raise HashingBusy("too many password checks in progress; retry in a moment")

    def __exit__(self, *exc):
        _hash_slots().release()


def hash_password(password: str) -> str:
    """argon2id hash of a password (waits for a hashing slot; :class:`HashingBusy` after ``HASH_WAIT_S``)."""
    with _HashSlot():
        return _hasher.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """True when ``password`` matches the stored argon2 hash (waits for a hashing slot like
    :func:`hash_password`)."""
    with _HashSlot():
        try:
            return _hasher.verify(password_hash, password)
        except (VerificationError, InvalidHashError):
            return False


@lru_cache(maxsize=1)
def dummy_hash() -> str:
    """A hash of a random password with the current parameters: verified for unknown users."""
    return hash_password(secrets.token_urlsafe(16))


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
    """The active user with this name and password, or None.

    The password is verified in every case (against :func:`dummy_hash` for an unknown user), so the
    time taken does not tell whether the user exists; no database connection is held meanwhile.

    Raises
    ------
    HashingBusy
        No hashing slot became free in time.
    """
    user = db.scalar(select(m.User).where(m.User.username == username))
    found = user is not None and user.active
    stored, user_id = (user.password_hash, user.id) if found else (dummy_hash(), None)
    db.rollback()  # the connection goes back to the pool during the (slow) verification
    if not verify_password(stored, password) or not found:
        return None
    return db.get(m.User, user_id)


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
