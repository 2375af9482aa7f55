"""Several web processes on one database (issue 11 §1): what a client did on one process holds on the other
— its login session and CSRF token, its logout, the login throttle, its uploads — because that state is in
the database, not in process memory. And an upload whose client disconnected before it was stored is not
stored later (the documented upload semantics)."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import httpx
import pytest
from conftest import free_port, make_log, wait_for, wait_http

from trackscope.auth.accounts import create_api_key, create_user
from trackscope.api.bench_load import RUN_HEADER, RUN_ROW
from trackscope.db.session import session_scope


def _serve(spawn, env, name, *extra):
    port = free_port()
    proc = spawn(["serve", "--port", str(port), "--no-demo", "--no-worker", *extra], env, name)
    return f"http://127.0.0.1:{port}", proc


def test_two_web_processes_share_sessions_throttles_and_runs(service_db, service_env, spawn, small_log):
    if service_db.startswith("sqlite") and os.environ.get("TEST_DATABASE_URL"):
        pytest.skip("several web processes are a PostgreSQL deployment (docs/service.md): tested there")
    with session_scope(service_db) as db:
        create_user(db, "eng", "eng-pass-123", "engineer")
        key = create_api_key(db, "logger", "engineer")[1]
    a, proc_a = _serve(spawn, service_env, "web-a")
    b, proc_b = _serve(spawn, service_env, "web-b")
    spawn(["worker", "--workers", "1"], service_env, "worker")
    wait_http(a, proc_a)
    wait_http(b, proc_b)
    with httpx.Client(base_url=a) as on_a, httpx.Client(base_url=b) as on_b:
        r = on_a.post("/api/v1/auth/login", json={"username": "eng", "password": "eng-pass-123"})
        assert r.status_code == 200
        on_b.cookies.update(on_a.cookies)
        me = on_b.get("/api/v1/auth/me")
        assert me.status_code == 200 and me.json()["username"] == "eng"
        line = {"code": "MP1", "name": "two", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 900}]}
        assert on_b.post("/api/v1/lines", json=line, headers={"X-CSRF-Token": me.json()["csrf_token"]}).status_code == 201
        # the throttle counted by A refuses on B
        for _ in range(6):
            assert on_a.post("/api/v1/auth/login", json={"username": "eng", "password": "guess"}).status_code == 401
        locked = on_b.post("/api/v1/auth/login", json={"username": "eng", "password": "eng-pass-123"})
        assert locked.status_code == 429 and locked.headers["retry-after"]
        # an upload through B is seen by A and analysed by the stand-alone worker
        up = on_b.post("/api/v1/runs", files={"file": ("mp.csv", small_log)}, headers={"X-API-Key": key})
        assert up.status_code == 201, up.text
        run_id = up.json()["id"]
        assert on_a.get(f"/api/v1/runs/{run_id}", headers={"X-API-Key": key}).status_code == 200
        done = wait_for(lambda: on_a.get(f"/api/v1/runs/{run_id}", headers={"X-API-Key": key}).json()["status"]
                        in ("done", "failed") and on_a.get(f"/api/v1/runs/{run_id}", headers={"X-API-Key": key}).json(),
                        240, 1.0, "the run to be analysed")
        assert done["status"] == "done", done
        # the service's files are its user's only (umask 077 + modes fixed at start)
        data_dir = Path(service_env["TRACKSCOPE_DATA_DIR"])
        assert stat.S_IMODE(data_dir.stat().st_mode) == 0o700
        files = [p for p in data_dir.rglob("*")]
        assert any(p.parent.parent.name == "raw" for p in files if p.is_file())  # the upload's raw file
        loose = [(str(p), oct(stat.S_IMODE(p.stat().st_mode))) for p in files if stat.S_IMODE(p.stat().st_mode) & 0o077]
        assert loose == []
        # logging out on B ends the session on A too
        assert on_b.post("/api/v1/auth/logout", headers={"X-CSRF-Token": me.json()["csrf_token"]}).status_code == 204
        assert on_a.get("/api/v1/auth/me").status_code == 401


def test_an_upload_whose_client_left_is_not_stored(database_url, service_db, service_env, spawn):
    if not database_url.startswith("sqlite"):
        pytest.skip("upload semantics do not depend on the database: tested on SQLite")
    with session_scope(service_db) as db:
        key = create_api_key(db, "logger", "engineer")[1]
        admin_key = create_api_key(db, "admin", "admin")[1]
    # caps raised for this server so that the blocker holds the slot for seconds even on an idle machine
    env = dict(service_env, TRACKSCOPE_UPLOAD_CONCURRENCY="1", TRACKSCOPE_MAX_LOG_ROWS="3500000",
               TRACKSCOPE_MAX_LOG_TEXT_MB="512")
    base, proc = _serve(spawn, env, "web", "--log-level", "info")
    wait_http(base, proc)
    # 3 M rows of one time stamp: seconds of inspection and parsing before the validator refuses it
    blocker, left = RUN_HEADER + RUN_ROW * 3_000_000, make_log(12, seed=502)
    results = {}

    def upload_blocker():
        results["blocker"] = httpx.post(base + "/api/v1/runs", files={"file": ("big.csv", blocker)},
                                        headers={"X-API-Key": key}, timeout=300).status_code

    th = threading.Thread(target=upload_blocker)
    th.start()
    admin = {"X-API-Key": admin_key}
    wait_for(lambda: httpx.get(base + "/api/v1/admin/load", headers=admin).json()["validating"] == 1, 120, 0.1,
             "the blocker to hold the only validation slot")
    with pytest.raises(httpx.ReadTimeout):  # this client gives up while its upload waits for the slot
        httpx.post(base + "/api/v1/runs", files={"file": ("left.csv", left)}, headers={"X-API-Key": key}, timeout=1.0)
    th.join(timeout=300)
    assert results["blocker"] == 422
    wait_for(lambda: "discarded: the client disconnected" in proc.output(), 60, 0.5, "the discarded upload")
    runs = httpx.get(base + "/api/v1/runs", headers={"X-API-Key": key}).json()
    assert runs["total"] == 0  # neither the refused blocker nor the abandoned upload
