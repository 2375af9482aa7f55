"""End-to-end service tests over the real HTTP stack: `trackscope serve` / `trackscope worker` subprocesses,
real Huey consumers, the real database (SQLite, and PostgreSQL with TEST_DATABASE_URL)."""

from __future__ import annotations

import csv
import io
import json
import subprocess

import httpx
import pytest
from conftest import TRACKSCOPE, free_port, make_log, multipart_log, wait_for, wait_http
from sqlalchemy import select, text

from trackscope.db import models as m
from trackscope.db.session import get_engine, session_scope

STAGES = ("parse", "orient", "distance", "filter", "sections")
PROFILE_HEADER = ["distance_m", "speed_kmh", "vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm"]


def cli(env, *args) -> str:
    out = subprocess.run([TRACKSCOPE, *args], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def start_server(spawn, env, *extra):
    port = free_port()
    proc = spawn(["serve", "--host", "127.0.0.1", "--port", str(port), "--no-demo", *extra], env, "serve")
    base = f"http://127.0.0.1:{port}"
    wait_http(base, proc)
    return base, proc


def upload(base, key, data, name="run.csv", metadata=None) -> httpx.Response:
    files, form = multipart_log(data, name, metadata)
    return httpx.post(f"{base}/api/v1/runs", files=files, data=form, headers={"X-API-Key": key}, timeout=60)


def wait_status(base, key, run_id, statuses=("done", "failed"), timeout_s=120.0) -> dict:
    def check():
        r = httpx.get(f"{base}/api/v1/runs/{run_id}", headers={"X-API-Key": key}, timeout=10)
        assert r.status_code == 200, r.text
        body = r.json()
        return body if body["status"] in statuses else None

    return wait_for(check, timeout_s, 0.25, f"run {run_id} to reach {statuses}")


def analyses_of(url, run_id) -> list[m.Analysis]:
    with session_scope(url) as db:
        return list(db.scalars(select(m.Analysis).where(m.Analysis.run_id == run_id).order_by(m.Analysis.id)))


def test_upload_to_results_over_http(service_env, service_db, spawn):
    base, server = start_server(spawn, service_env)
    key = cli(service_env, "apikey", "create", "--name", "logger", "--device", "phone-3").strip()
    assert key.startswith("ts_") and "\n" not in key
    log = make_log(40, seed=21)
    r = upload(base, key, log, "trip.csv", {"train": "EMU-1", "started_at": "2026-12-01T08:15:00+09:00"})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    seen_stages = set()

    def progressed():
        body = httpx.get(f"{base}/api/v1/runs/{run_id}", headers={"X-API-Key": key}).json()
        if body["stage"]:
            seen_stages.add(body["stage"])
        return body if body["status"] in ("done", "failed") else None

    run = wait_for(progressed, 120, 0.1, "the analysis to finish")
    assert run["status"] == "done", (run["error"], server.output()[-3000:])
    assert seen_stages and seen_stages <= set(STAGES), seen_stages  # polled: at least one stage seen
    assert run["device"] == "phone-3" and run["analysis"]["algorithm_version"]
    assert set(run["analysis"]["timings_s"]) == set(STAGES)
    assert all(t >= 0 for t in run["analysis"]["timings_s"].values())
    h = {"X-API-Key": key}
    prof = httpx.get(f"{base}/api/v1/runs/{run_id}/profile?channel=both&kind=profile&max_points=100", headers=h).json()
    assert prof["grid_m"] == 0.25 and len(prof["distance_m"]) <= 101
    assert set(prof["channels"]) == {"vertical", "lateral"}
    assert len(prof["channels"]["vertical"]["value"]) == len(prof["distance_m"])
    csv_text = httpx.get(f"{base}/api/v1/runs/{run_id}/profile.csv", headers=h).text
    rows = list(csv.reader(io.StringIO(csv_text)))
    assert rows[0] == PROFILE_HEADER
    assert len(rows) - 1 == prof["n_points"]
    d = [float(r[0]) for r in rows[1:]]
    assert all(abs((b - a) - 0.25) < 1e-6 for a, b in zip(d, d[1:]))
    assert httpx.get(f"{base}/api/v1/runs/{run_id}/exceedances", headers=h).status_code == 200
    assert httpx.get(f"{base}/api/v1/runs/{run_id}/psd", headers=h).status_code == 200
    # the same file again -> the same run
    r2 = upload(base, key, log, "trip-copy.csv")
    assert r2.status_code == 200 and r2.json()["id"] == run_id and r2.json()["duplicate"] is True
    # re-analysis replaces the results atomically: one current analysis, the old one superseded
    first = analyses_of(service_db, run_id)
    assert [a.status for a in first] == ["done"]
    login = httpx.post(f"{base}/api/v1/auth/login", json={"username": "nobody", "password": "x"})
    assert login.status_code == 401
    assert httpx.post(f"{base}/api/v1/runs/{run_id}/reanalyze", headers=h).status_code == 202
    run2 = wait_status(base, key, run_id)
    assert run2["status"] == "done"
    after = analyses_of(service_db, run_id)
    assert [a.status for a in after] == ["superseded", "done"]
    with session_scope(service_db) as db:
        run_row = db.get(m.Run, run_id)
        assert run_row.current_analysis_id == after[-1].id
        n_arrays_old = db.scalar(select(text("count(*)")).select_from(m.ProfileArray)
                                 .where(m.ProfileArray.analysis_id == after[0].id))
        assert n_arrays_old == 0
    csv2 = httpx.get(f"{base}/api/v1/runs/{run_id}/profile.csv", headers=h).text
    assert csv2 == csv_text  # same inputs, same algorithm: the same result
    # an unknown line is refused at the door
    r = upload(base, key, make_log(15, seed=22), metadata={"line": "NO-SUCH-LINE"})
    assert r.status_code == 422 and "NO-SUCH-LINE" in r.json()["detail"]
    # a problem found only during the analysis (here: the line vanished from the database after the upload):
    # the run fails with a clear message, shown by the API and written to the server's log
    r = upload(base, key, make_log(15, seed=22))
    assert r.status_code == 201
    run_id = wait_status(base, key, r.json()["id"], timeout_s=60)["id"]
    with session_scope(service_db) as db:
        db.get(m.Run, run_id).line_code = "GONE-LINE"
    assert httpx.post(f"{base}/api/v1/runs/{run_id}/reanalyze", headers=h).status_code == 202
    bad = wait_status(base, key, run_id, statuses=("failed",), timeout_s=60)
    assert "GONE-LINE" in bad["error"]
    wait_for(lambda: f"analysis of run {run_id} failed: " in server.output(), 10, 0.2, "the failure in the log")
    assert "GONE-LINE" in server.output().split(f"analysis of run {run_id} failed: ", 1)[1].splitlines()[0]


def test_worker_killed_mid_analysis_completes_once(service_env, service_db, spawn):
    """A stand-alone worker is SIGKILLed while analysing; a new worker's sweep takes the run over."""
    base, _ = start_server(spawn, service_env, "--no-worker")
    key = cli(service_env, "apikey", "create", "--name", "logger").strip()
    worker = spawn(["worker", "--workers", "2", "--worker-type", "process"], service_env, "worker")
    r = upload(base, key, make_log(300, seed=23))
    run_id = r.json()["id"]

    def running():
        with session_scope(service_db) as db:
            return db.get(m.Run, run_id).status == "running"

    wait_for(running, 60, 0.02, "the worker to start the analysis")
    worker.kill()
    with session_scope(service_db) as db:
        row = db.get(m.Run, run_id)
        assert row.status == "running" and row.attempts == 1  # interrupted mid-analysis
    spawn(["worker"], service_env, "worker2")
    run = wait_status(base, key, run_id, timeout_s=120)
    assert run["status"] == "done", run["error"]
    assert run["attempts"] == 2
    done = [a for a in analyses_of(service_db, run_id) if a.status == "done"]
    assert len(done) == 1
    with session_scope(service_db) as db:
        n_sections = db.scalar(select(text("count(*)")).select_from(m.SectionResultRow)
                               .where(m.SectionResultRow.run_id == run_id))
        n_current = len(db.get(m.Analysis, done[0].id).sections)
        assert n_sections == n_current


@pytest.mark.postgres
def test_database_restart_during_operation(service_env, service_db, spawn):
    """All of the app's PostgreSQL connections are terminated (as in a database restart); the service recovers."""
    if not service_db.startswith("postgresql"):
        pytest.skip("PostgreSQL only")
    base, _ = start_server(spawn, service_env)
    key = cli(service_env, "apikey", "create", "--name", "logger").strip()
    h = {"X-API-Key": key}
    assert httpx.get(f"{base}/api/v1/runs", headers=h).status_code == 200
    with get_engine(service_db).connect() as c:
        killed = c.execute(text("SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                                "WHERE application_name = 'trackscope' AND pid <> pg_backend_pid() "
                                "AND datname = current_database()")).scalar()
    assert killed >= 1
    assert httpx.get(f"{base}/api/v1/runs", headers=h).status_code == 200
    assert httpx.get(f"{base}/api/v1/health").json()["database"] is True
    r = upload(base, key, make_log(15, seed=24))
    assert r.status_code == 201
    assert wait_status(base, key, r.json()["id"], timeout_s=90)["status"] == "done"


def test_redis_queue_with_standalone_worker(service_env, service_db, spawn):
    """Scale-out set-up: web app without worker, a stand-alone worker, Huey on Redis (TEST_REDIS_URL)."""
    import os
    import secrets

    redis_url = os.environ.get("TEST_REDIS_URL")
    if not redis_url:
        pytest.skip("TEST_REDIS_URL not set")
    if not service_db.startswith("sqlite"):
        pytest.skip("the queue backend does not depend on the database: run once")
    env = {**service_env, "TRACKSCOPE_QUEUE_URL": redis_url, "TRACKSCOPE_QUEUE_NAME": f"ts-test-{secrets.token_hex(4)}"}
    base, _ = start_server(spawn, env, "--no-worker")
    key = cli(env, "apikey", "create", "--name", "logger").strip()
    spawn(["worker", "--no-periodic"], env, "worker")
    r = upload(base, key, make_log(15, seed=25))
    assert r.status_code == 201
    assert wait_status(base, key, r.json()["id"], timeout_s=90)["status"] == "done"


def test_embedded_analysis_process_killed_is_retried(service_env, service_db, spawn):
    """`serve`'s analysis child process is SIGKILLed mid-analysis: a fresh pool and the sweep finish the run once."""
    import os
    import signal

    if not service_db.startswith("sqlite") and os.environ.get("TEST_DATABASE_URL"):
        # the embedded worker is the SQLite set-up's; a killed worker on PostgreSQL (claims, heartbeat,
        # sweep) is test_worker_killed_mid_analysis_completes_once, on both databases
        pytest.skip("the embedded analysis pool is the SQLite deployment's: tested there")

    base, server = start_server(spawn, service_env)
    key = cli(service_env, "apikey", "create", "--name", "logger").strip()
    r = upload(base, key, make_log(300, seed=26))
    run_id = r.json()["id"]

    def analysing_pid():
        with session_scope(service_db) as db:
            row = db.get(m.Run, run_id)
            if row.status == "running" and row.claimed_by:
                return int(row.claimed_by.split(":")[1])  # host:pid:thread of the analysing process
        return None

    pid = wait_for(analysing_pid, 60, 0.02, "the analysis to start")
    assert pid != server.p.pid  # analyses run in a child process, not in the web server
    os.kill(pid, signal.SIGKILL)
    run = wait_status(base, key, run_id, timeout_s=120)
    assert run["status"] == "done", (run["error"], server.output()[-2000:])
    assert run["attempts"] == 2
    assert [a.status for a in analyses_of(service_db, run_id)] == ["done"]
    # the server kept serving, and a later upload is analysed by the fresh pool
    r2 = upload(base, key, make_log(15, seed=27))
    assert wait_status(base, key, r2.json()["id"], timeout_s=60)["status"] == "done"
