"""Login throttling per user name and per client address, kept in the database (``login_throttle``) so
that every web process of a deployment sees the same counts.

Each failed login counts against two keys: ``user:<name>`` (whether or not the user exists, so the
answers do not tell) and ``addr:<client address>``. The first ``TRACKSCOPE_LOGIN_FREE_FAILURES`` (per name)
or ``TRACKSCOPE_LOGIN_FREE_FAILURES_ADDR`` (per address) failures cost nothing; each further one locks the
key for twice as long as the one before — 1 s, 2 s, 4 s, ... up to ``TRACKSCOPE_LOGIN_LOCKOUT_MAX_S``.
While a key is locked, logins with it answer 429 with ``Retry-After`` without checking the password.
A successful login clears its user name's count (not the address's: one's own account must not reset an
address that guesses at others). Counts are forgotten :data:`FORGET_AFTER_S` after the last failure.

Parallel guesses are bounded too: at most ``TRACKSCOPE_LOGIN_CONCURRENCY`` passwords are checked at once
per process, so a count lags behind the guesses by at most that many per process.
"""

from __future__ import annotations

import math
import time

from sqlalchemy import case, delete, select, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session as DbSession

from trackscope.config import get_settings
from trackscope.db import models as m

#: A key's failures are forgotten this long after its last failure, s.
FORGET_AFTER_S = 3600.0
#: Lockout after the first failure beyond the free ones, s (doubles with each further failure).
BASE_LOCKOUT_S = 1.0

T = m.LoginThrottle


def _keys(username: str, address: str) -> list[tuple[str, int]]:
    s = get_settings()
    return [(f"user:{username[:150]}", s.login_free_failures), (f"addr:{address[:150]}", s.login_free_failures_addr)]


def lockout_s(failures: int, free: int) -> float:
    """How long a key is locked after its ``failures``-th failure when ``free`` are free, s."""
    excess = failures - free
    if excess <= 0:
        return 0.0
    return min(get_settings().login_lockout_max_s, BASE_LOCKOUT_S * 2.0 ** min(excess - 1, 60))


def retry_after_s(db: DbSession, username: str, address: str, now_s: float | None = None) -> int:
    """Seconds until a login with this name from this address may be tried (0: now)."""
    now_s = time.time() if now_s is None else now_s
    keys = [k for k, _ in _keys(username, address)]
    locked = db.scalars(select(T.locked_until_epoch_s).where(T.key.in_(keys))).all()
    wait = max([u - now_s for u in locked], default=0.0)
    return math.ceil(wait) if wait > 0 else 0


def record_failure(db: DbSession, username: str, address: str, now_s: float | None = None) -> int:
    """Count a failed login against the name and the address (caller commits); returns the lockout it
    caused, s (rounded up; 0 while failures are still free)."""
    now_s = time.time() if now_s is None else now_s
    insert = pg_insert if db.get_bind().dialect.name == "postgresql" else sqlite_insert
    longest = 0.0
    for key, free in _keys(username, address):
        # One upsert statement: takes the write lock at once (no read-then-write race on either database).
        stmt = insert(T).values(key=key, failures=1, last_failure_epoch_s=now_s, locked_until_epoch_s=0.0)
        stmt = stmt.on_conflict_do_update(index_elements=[T.key], set_={
            "failures": case((T.last_failure_epoch_s < now_s - FORGET_AFTER_S, 1), else_=T.failures + 1),
            "last_failure_epoch_s": now_s})
        db.execute(stmt)
        failures = db.scalar(select(T.failures).where(T.key == key)) or 0
        lock = lockout_s(failures, free)
        if lock > 0:
            db.execute(update(T).where(T.key == key).values(locked_until_epoch_s=now_s + lock))
            longest = max(longest, lock)
    return math.ceil(longest)


def record_success(db: DbSession, username: str) -> None:
    """A successful login clears the user name's count (caller commits)."""
    db.execute(delete(T).where(T.key == f"user:{username[:150]}"))
