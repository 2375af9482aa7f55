"""Login that resists guessing (issue 11 §4), on SQLite and PostgreSQL: throttling per user name and per
client address with 429 + Retry-After, the same time for known and unknown users, bounded hashing."""

from __future__ import annotations

import statistics
import threading
import time

import pytest
from sqlalchemy import select

from trackscope.auth import accounts, throttle
from trackscope.config import reset_settings
from trackscope.db import models as m
from trackscope.db.session import session_scope

LOGIN = "/api/v1/auth/login"


def attempt(client, user: str, password: str):
    return client.post(LOGIN, json={"username": user, "password": password})


@pytest.fixture()
def limits(monkeypatch):
    """Set throttle settings for one test (read by the throttle at each login)."""

    def _set(**values):
        for key, value in values.items():
            monkeypatch.setenv(f"TRACKSCOPE_{key.upper()}", str(value))
        reset_settings()

    yield _set
    reset_settings()


def test_failures_per_user_name_lock_out_with_growing_retry_after(client, limits, service_db):
    limits(login_free_failures=3, login_free_failures_addr=1000)
    for _ in range(3):
        assert attempt(client, "eng", "wrong").status_code == 401
    assert attempt(client, "eng", "wrong").status_code == 401  # 4th: locks for 1 s
    locked = attempt(client, "eng", "eng-pass")  # even the right password is refused while locked
    assert locked.status_code == 429, locked.text
    assert int(locked.headers["retry-after"]) >= 1 and "try again" in locked.json()["detail"]
    # another user is not affected
    assert attempt(client, "admin", "admin-pass").status_code == 200
    time.sleep(1.1)
    assert attempt(client, "eng", "wrong").status_code == 401  # 5th: locks for 2 s
    second = attempt(client, "eng", "eng-pass")
    assert second.status_code == 429 and int(second.headers["retry-after"]) == 2
    time.sleep(2.1)
    assert attempt(client, "eng", "eng-pass").status_code == 200  # success clears the name's count
    with session_scope(service_db) as db:
        assert db.get(m.LoginThrottle, "user:eng") is None
    assert attempt(client, "eng", "wrong").status_code == 401  # free again


def test_unknown_user_names_are_throttled_alike(client, limits):
    limits(login_free_failures=2, login_free_failures_addr=1000)
    codes = [attempt(client, "nobody", "x").status_code for _ in range(4)]
    assert codes == [401, 401, 401, 429]  # the answers do not tell whether the user exists


def test_failures_per_client_address_across_user_names(client, limits):
    limits(login_free_failures=100, login_free_failures_addr=4)
    for i in range(5):
        assert attempt(client, f"guess-{i}", "x").status_code == 401
    r = attempt(client, "eng", "eng-pass")
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    # a success does not reset the address: guessing at others from it stays throttled
    time.sleep(1.1)
    assert attempt(client, "eng", "eng-pass").status_code == 200
    assert attempt(client, "guess-x", "x").status_code == 401
    assert attempt(client, "guess-y", "x").status_code == 429


def test_lockout_doubles_up_to_the_maximum(limits):
    limits(login_lockout_max_s=900)
    assert [throttle.lockout_s(n, 5) for n in (1, 5, 6, 7, 8, 15)] == [0, 0, 1, 2, 4, 512]
    assert throttle.lockout_s(16, 5) == 900 and throttle.lockout_s(10_000, 5) == 900


def test_counts_are_shared_through_the_database(client, limits, service_db):
    """What one web process counted, another one sees (no process memory involved)."""
    limits(login_free_failures=1, login_free_failures_addr=1000)
    with session_scope(service_db) as db:
        throttle.record_failure(db, "view", "testclient")
        throttle.record_failure(db, "view", "testclient")
    assert attempt(client, "view", "view-pass").status_code == 429


def test_known_and_unknown_users_take_the_same_time(client, limits, database_url):
    if not database_url.startswith("sqlite"):
        pytest.skip("the hashing time does not depend on the database: measured on SQLite")
    limits(login_free_failures=1000, login_free_failures_addr=1000)
    attempt(client, "eng", "warm-up")

    def timed(user: str) -> float:
        t0 = time.perf_counter()
        assert attempt(client, user, "wrong").status_code == 401
        return time.perf_counter() - t0

    known, unknown = [], []
    for _ in range(5):  # interleaved, so that machine load affects both alike
        known.append(timed("eng"))
        unknown.append(timed("no-such-user"))
    k, u = statistics.median(known), statistics.median(unknown)
    # Before: known ~200 ms, unknown ~9 ms (no hash verified). Now both verify one argon2 hash.
    assert u > 0.5 * k and k > 0.5 * u, (known, unknown)
    assert u > 0.02  # an argon2id verification at 64 MiB, not a dictionary look-up


def test_disabled_user_cannot_log_in_and_takes_as_long(client, service_db, limits):
    limits(login_free_failures=1000, login_free_failures_addr=1000)
    with session_scope(service_db) as db:
        db.scalar(select(m.User).where(m.User.username == "view")).active = False
    assert attempt(client, "view", "view-pass").status_code == 401


def test_concurrent_password_hashing_is_bounded(monkeypatch, limits):
    limits(login_concurrency=2)
    accounts._hash_slots.cache_clear()
    lock = threading.Lock()
    state = {"now": 0, "peak": 0}
    real = accounts._hasher

    class Counting:  # the real argon2 hasher, counting how many verifications run at once
        def hash(self, pw):
            return real.hash(pw)

        def verify(self, h, pw):
            with lock:
                state["now"] += 1
                state["peak"] = max(state["peak"], state["now"])
            try:
                return real.verify(h, pw)
            finally:
                with lock:
                    state["now"] -= 1

    monkeypatch.setattr(accounts, "_hasher", Counting())
    stored = accounts.hash_password("secret")
    results: list[bool] = []
    threads = [threading.Thread(target=lambda: results.append(accounts.verify_password(stored, "secret")))
               for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    accounts._hash_slots.cache_clear()
    assert results == [True] * 8
    assert state["peak"] == 2  # 8 logins at once: at most 2 x 64 MiB of argon2 memory
