"""Requests in flight when the database fails answer 503 with Retry-After, never 500, and safe ones are
retried once on a fresh connection (issue 11 §3): a PostgreSQL backend terminated mid-request, and a
SQLite write lock held longer than the busy timeout."""

from __future__ import annotations

import os
import sqlite3

import pytest
from sqlalchemy import create_engine, event, func, select, text

from trackscope.config import reset_settings
from trackscope.db import models as m
from trackscope.db.session import dispose_engines, get_engine, session_scope

LINE = {"code": "DROP1", "name": "drop", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 500}]}


def lines(url) -> int:
    with session_scope(url) as db:
        return int(db.scalar(select(func.count()).select_from(m.Line)))


@pytest.fixture()
def terminate_on(database_url, service_db):
    """``terminate_on("INSERT INTO lines")``: the next statement containing the text runs on a connection
    whose PostgreSQL backend was just terminated by another session (as by a database restart)."""
    if not database_url.startswith("postgresql"):
        pytest.skip("backend termination is a PostgreSQL test; SQLite's failure mode is the lock test below")
    admin = create_engine(os.environ["TEST_DATABASE_URL"], isolation_level="AUTOCOMMIT")
    engine = get_engine(service_db)
    armed: dict[str, int] = {}

    def kill(conn, cursor, statement, params, context, executemany):
        for needle in list(armed):
            if needle in statement and armed[needle] > 0:
                armed[needle] -= 1
                pid = conn.connection.dbapi_connection.info.backend_pid
                with admin.connect() as a:
                    a.execute(text("SELECT pg_terminate_backend(:p)"), {"p": pid})

    event.listen(engine, "before_cursor_execute", kill)
    yield lambda needle, times=1: armed.__setitem__(needle, times)
    event.remove(engine, "before_cursor_execute", kill)
    admin.dispose()


def test_safe_request_is_retried_on_a_fresh_connection(client, terminate_on):
    h = {"X-API-Key": client.view_key}
    terminate_on("FROM runs")
    r = client.get("/api/v1/runs", headers=h)
    assert r.status_code == 200, r.text
    assert "x-trackscope-retryable" not in r.headers
    terminate_on("FROM api_keys")  # during authentication
    assert client.get("/api/v1/runs", headers=h).status_code == 200


def test_a_second_drop_and_unsafe_requests_get_503_with_retry_after(client, terminate_on, service_db):
    h = {"X-API-Key": client.view_key}
    terminate_on("FROM runs", times=2)  # the retry fails too
    r = client.get("/api/v1/runs", headers=h)
    assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1
    assert "database" in r.json()["detail"] and "x-trackscope-retryable" not in r.headers
    terminate_on("INSERT INTO lines")
    r = client.post("/api/v1/lines", json=LINE, headers={"X-API-Key": client.eng_key})
    assert r.status_code == 503 and r.headers["retry-after"]
    assert lines(service_db) == 0  # nothing half-stored
    assert client.post("/api/v1/lines", json=LINE, headers={"X-API-Key": client.eng_key}).status_code == 201


def test_sqlite_lock_beyond_the_busy_timeout_is_503(client, database_url, service_db, monkeypatch):
    if not database_url.startswith("sqlite"):
        pytest.skip("SQLite locking")
    monkeypatch.setenv("TRACKSCOPE_SQLITE_BUSY_TIMEOUT_S", "0.3")
    reset_settings()
    dispose_engines()  # the next engine gets the short busy timeout
    for key in (client.eng_key, client.view_key):  # their last-use stamps written now, not under the lock
        assert client.get("/api/v1/lines", headers={"X-API-Key": key}).status_code == 200
    holder = sqlite3.connect(service_db.split("///", 1)[1], timeout=5)
    try:
        holder.execute("BEGIN IMMEDIATE")  # another writer holds the write lock
        r = client.post("/api/v1/lines", json=LINE, headers={"X-API-Key": client.eng_key})
        assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1, r.text
        assert client.get("/api/v1/lines", headers={"X-API-Key": client.view_key}).status_code == 200  # WAL: reads go on
    finally:
        holder.rollback()
        holder.close()
    assert client.post("/api/v1/lines", json=LINE, headers={"X-API-Key": client.eng_key}).status_code == 201
    monkeypatch.delenv("TRACKSCOPE_SQLITE_BUSY_TIMEOUT_S")
    reset_settings()
    dispose_engines()
