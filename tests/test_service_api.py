"""Route tests of the REST API (in-process TestClient on SQLite and, with TEST_DATABASE_URL, PostgreSQL)."""

from __future__ import annotations

import json

import pytest
from conftest import login, make_log, multipart_log
from sqlalchemy import func, select

from trackscope.db import models as m
from trackscope.db.session import session_scope


def count(url, model) -> int:
    with session_scope(url) as db:
        return int(db.scalar(select(func.count()).select_from(model)))


def test_health_is_anonymous_and_everything_else_needs_credentials(client):
    r = client.get("/api/v1/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"
    for path in ("/api/v1/runs", "/api/v1/lines", "/api/v1/runs/1", "/api/v1/auth/me", "/api/v1/admin/users"):
        r = client.get(path)
        assert r.status_code == 401, path
        assert isinstance(r.json()["detail"], str)
    assert client.get("/api/v1/runs", headers={"X-API-Key": "ts_nope_nope"}).status_code == 401


def test_health_answers_from_the_last_check_without_waiting_for_the_next(client, monkeypatch):
    """Health waits for no database check while the last one is fresh enough: a slow check runs in the
    background; only a result older than STALE_AFTER_S makes the request wait, and then reports it."""
    import threading
    import time

    from trackscope.api.routes import health

    assert client.get("/api/v1/health").status_code == 200  # the first check (waited for)
    monkeypatch.setattr(health, "CHECK_EVERY_S", 0.05)
    monkeypatch.setattr(health, "STALE_AFTER_S", 0.6)
    release, answer = threading.Event(), {"ok": True}

    def slow_check(self):
        release.wait(10)
        return answer["ok"]

    monkeypatch.setattr(health.DbProbe, "_check", slow_check)
    time.sleep(0.1)
    threading.Timer(2.0, release.set).start()  # (a version that waits would answer after 2 s)
    t0 = time.monotonic()
    r = client.get("/api/v1/health")
    assert r.status_code == 200 and time.monotonic() - t0 < 1.0  # the last result, the check still running
    time.sleep(0.7)  # now older than STALE_AFTER_S: the next request waits for the running check
    release.clear()
    answer["ok"] = False
    threading.Timer(0.3, release.set).start()
    t0 = time.monotonic()
    r = client.get("/api/v1/health")
    assert time.monotonic() - t0 >= 0.2
    assert r.status_code == 503 and r.json()["database"] is False


def test_pages_redirect_to_login_without_session(client):
    r = client.get("/runs/5", follow_redirects=False)
    assert r.status_code == 302
    assert r.headers["location"] == "/login?next=%2Fruns%2F5"
    page = client.get("/login")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")


def test_login_session_csrf_and_roles(client, service_db):
    assert client.post("/api/v1/auth/login", json={"username": "eng", "password": "wrong"}).status_code == 401
    csrf = login(client, "eng", "eng-pass")
    me = client.get("/api/v1/auth/me").json()
    assert me["username"] == "eng" and me["role"] == "engineer" and me["csrf_token"] == csrf
    # state-changing request with the session cookie but no CSRF header -> 403
    line = {"code": "T1", "name": "Test", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 800}]}
    assert client.post("/api/v1/lines", json=line).status_code == 403
    assert client.post("/api/v1/lines", json=line, headers={"X-CSRF-Token": "forged"}).status_code == 403
    r = client.post("/api/v1/lines", json=line, headers={"X-CSRF-Token": csrf})
    assert r.status_code == 201, r.text
    assert [s["code"] for s in r.json()["sections"]] == ["A-B"]
    # engineers are not admins
    assert client.get("/api/v1/admin/users").status_code == 403
    assert client.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    assert client.get("/api/v1/auth/me").status_code == 401


def test_password_is_hashed_with_argon2(client, service_db):
    with session_scope(service_db) as db:
        u = db.scalar(select(m.User).where(m.User.username == "eng"))
        assert u.password_hash.startswith("$argon2") and "eng-pass" not in u.password_hash
        keys = list(db.scalars(select(m.ApiKey)))
        assert all(len(k.key_hash) == 64 and client.eng_key not in k.key_hash for k in keys)


def test_viewer_key_cannot_upload(client, small_log):
    files, form = multipart_log(small_log)
    r = client.post("/api/v1/runs", files=files, data=form, headers={"X-API-Key": client.view_key})
    assert r.status_code == 403


def test_upload_duplicate_and_run_listing(client, service_db):
    log = make_log(20, seed=11)
    meta = {"train": "EMU-9", "started_at": "2026-12-01T08:15:00+09:00", "vehicle": "narrow-gauge-local"}
    files, form = multipart_log(log, "a.csv", meta)
    r = client.post("/api/v1/runs", files=files, data=form, headers={"X-API-Key": client.eng_key})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["duplicate"] is False and body["status"] == "queued"
    run_id = body["id"]
    files, form = multipart_log(log, "a-again.csv", meta)
    r2 = client.post("/api/v1/runs", files=files, data=form, headers={"X-API-Key": client.eng_key})
    dup = r2.json()
    assert r2.status_code == 200 and dup["id"] == run_id and dup["duplicate"] is True
    assert dup["metadata_differs"] is False and f"run {run_id}" in dup["message"]
    assert count(service_db, m.Run) == 1
    run = client.get(f"/api/v1/runs/{run_id}", headers={"X-API-Key": client.view_key}).json()
    assert run["status"] == "queued" and run["train"] == "EMU-9" and run["device"] == "phone-1"
    assert run["metadata"]["train"] == "EMU-9" and len(run["sha256"]) == 64
    # 08:15 at +09:00 is 23:15 UTC the day before, on SQLite (which keeps no offset) as on PostgreSQL
    assert run["started_at"].startswith("2026-11-30T23:15:00"), run["started_at"]
    lst = client.get("/api/v1/runs?status=queued", headers={"X-API-Key": client.view_key}).json()
    assert lst["total"] == 1 and lst["items"][0]["id"] == run_id
    assert client.get("/api/v1/runs?status=done", headers={"X-API-Key": client.view_key}).json()["total"] == 0
    # no results yet
    assert client.get(f"/api/v1/runs/{run_id}/profile", headers={"X-API-Key": client.view_key}).status_code == 409


@pytest.mark.parametrize("payload,expect", [
    (b"time_s,acc_x_g\n0,1\n", "missing"),
    (b"\x1f\x8b\x08garbage", "gzip"),
    (b"", ""),
])
def test_invalid_log_gets_422_and_nothing_is_stored(client, service_db, payload, expect):
    from trackscope.config import get_settings

    files, form = multipart_log(payload, "bad.csv")
    r = client.post("/api/v1/runs", files=files, data=form, headers={"X-API-Key": client.eng_key})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and expect in detail.lower()
    assert count(service_db, m.Run) == 0
    import hashlib

    from trackscope.db.blobstore import path_for

    assert not path_for(hashlib.sha256(payload).hexdigest()).exists()
    assert not any(get_settings().tmp_dir.iterdir())


def test_bad_metadata_and_bad_requests_are_4xx(client):
    files, _ = multipart_log(make_log(15, seed=5))
    h = {"X-API-Key": client.eng_key}
    r = client.post("/api/v1/runs", files=files, data={"metadata": "{not json"}, headers=h)
    assert r.status_code == 422 and "metadata" in r.json()["detail"]
    r = client.post("/api/v1/runs", content=b"plain body", headers={**h, "Content-Type": "text/csv"})
    assert r.status_code == 422
    r = client.post("/api/v1/runs", data={"metadata": "{}"}, headers=h)
    assert r.status_code == 422
    assert client.get("/api/v1/runs/99999", headers=h).status_code == 404
    assert client.get("/api/v1/runs/abc", headers=h).status_code == 422
    assert client.get("/api/v1/runs?limit=-1", headers=h).status_code == 422
    assert client.get("/api/v1/lines/NOPE", headers=h).status_code == 404
    assert client.post("/api/v1/lines", json={"code": "X"}, headers=h).status_code == 422
    assert client.post("/api/v1/lines", content=b"[1,2", headers={**h, "Content-Type": "application/json"}).status_code == 422


def test_oversize_upload_is_413_without_storing(client, service_db, monkeypatch):
    from trackscope.config import get_settings, reset_settings

    monkeypatch.setenv("TRACKSCOPE_MAX_UPLOAD_MB", "0.05")  # 52 kB
    reset_settings()
    big = make_log(60, seed=3)
    assert len(big) > 60_000
    files, form = multipart_log(big, "big.csv")
    r = client.post("/api/v1/runs", files=files, data=form, headers={"X-API-Key": client.eng_key})
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    assert count(service_db, m.Run) == 0
    assert not any(get_settings().tmp_dir.iterdir())


def test_oversize_streamed_without_content_length(client, monkeypatch):
    """A chunked body gets 413 while streaming (the limit is checked as bytes arrive)."""
    from trackscope.config import get_settings, reset_settings

    monkeypatch.setenv("TRACKSCOPE_MAX_UPLOAD_MB", "0.05")
    reset_settings()
    boundary = "XyZ"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.csv\"\r\n"
            "Content-Type: text/csv\r\n\r\n").encode()

    def body():
        yield head
        for _ in range(200):
            yield b"x" * 1024
        yield f"\r\n--{boundary}--\r\n".encode()

    r = client.post("/api/v1/runs", content=body(), headers={"X-API-Key": client.eng_key,
                                                             "Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 413
    assert not any(get_settings().tmp_dir.iterdir())


def test_admin_users_and_api_key_lifecycle(client):
    csrf = login(client, "admin", "admin-pass")
    h = {"X-CSRF-Token": csrf}
    r = client.post("/api/v1/admin/users", json={"username": "new", "password": "pw-123456", "role": "viewer"}, headers=h)
    assert r.status_code == 201
    assert client.post("/api/v1/admin/users", json={"username": "new", "password": "x", "role": "viewer"},
                       headers=h).status_code == 409
    assert client.post("/api/v1/admin/users", json={"username": "n2", "password": "x", "role": "boss"},
                       headers=h).status_code == 422
    assert "new" in [u["username"] for u in client.get("/api/v1/admin/users").json()]
    r = client.post("/api/v1/admin/apikeys", json={"name": "logger-7", "role": "engineer", "device": "phone-7"}, headers=h)
    assert r.status_code == 201
    key, key_id = r.json()["key"], r.json()["id"]
    listed = client.get("/api/v1/admin/apikeys").json()
    assert any(k["id"] == key_id and k["device"] == "phone-7" for k in listed)
    assert all("key" not in k for k in listed)
    assert client.get("/api/v1/runs", headers={"X-API-Key": key}).status_code == 200
    assert client.delete(f"/api/v1/admin/apikeys/{key_id}", headers=h).status_code == 204
    assert client.get("/api/v1/runs", headers={"X-API-Key": key}).status_code == 401
    assert client.delete("/api/v1/admin/apikeys/424242", headers=h).status_code == 404


def test_openapi_documents_the_api_for_logged_in_users(client):
    assert client.get("/api/v1/openapi.json").status_code == 401
    assert client.get("/api/docs", follow_redirects=False).status_code == 302
    spec = client.get("/api/v1/openapi.json", headers={"X-API-Key": client.view_key}).json()
    for path in ("/api/v1/runs", "/api/v1/runs/{run_id}/profile", "/api/v1/lines/{code}/sections/{section}"):
        assert path in spec["paths"]
    login(client, "view", "view-pass")
    page = client.get("/api/docs")
    assert page.status_code == 200 and "swagger" in page.text.lower()


@pytest.mark.parametrize("line", [
    {"code": "Z", "stations": "nope"},
    {"code": "Z", "stations": [{"code": "A"}, {"code": "B", "chainage_m": "far"}]},
    {"code": "Z", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 10}],
     "curves": [{"start_m": 1}]},
    {"code": "", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 10}]},
    {"format": "other", "code": "Z"},
])
def test_bad_line_definitions_are_422(client, line):
    r = client.post("/api/v1/lines", json=line, headers={"X-API-Key": client.eng_key})
    assert r.status_code == 422, r.text


def test_bad_reference_upload_is_422(client):
    h = {"X-API-Key": client.eng_key}
    line = {"code": "R1", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 500}]}
    assert client.post("/api/v1/lines", json=line, headers=h).status_code == 201
    files = {"file": ("ref.csv", b"this,is\nnot,a reference\n", "text/csv")}
    r = client.post("/api/v1/lines/R1/references", files=files, headers=h)
    assert r.status_code == 422 and isinstance(r.json()["detail"], str)
    assert client.post("/api/v1/lines/NOPE/references", files=files, headers=h).status_code == 404
    assert client.get("/api/v1/lines/R1/reference/profile", headers=h).status_code == 404
    assert client.get("/api/v1/references", headers=h).json() == []


def test_line_and_reference_upload(client):
    """The demo line and its recording-car reference through the API; the reference profile is served."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "sample_runs"
    if not (root / "DEMO_line.json").is_file() or not (root / "DEMO_reference.csv.gz").is_file():
        pytest.skip("sample_runs/ demo data not generated")
    h = {"X-API-Key": client.eng_key}
    line = json.loads((root / "DEMO_line.json").read_text())
    r = client.post("/api/v1/lines", json=line, headers=h)
    assert r.status_code == 201 and r.json()["code"] == "DEMO"
    data = (root / "DEMO_reference.csv.gz").read_bytes()
    files = {"file": ("DEMO_reference.csv.gz", data, "application/gzip")}
    r = client.post("/api/v1/lines/DEMO/references", files=files, headers=h)
    assert r.status_code == 201, r.text
    ref = r.json()
    assert ref["is_current"] and ref["n_points"] > 1000 and ref["start_m"] < ref["end_m"]
    again = client.post("/api/v1/lines/DEMO/references", files=files, headers=h)
    assert again.status_code == 200 and again.json()["id"] == ref["id"]
    prof = client.get("/api/v1/lines/DEMO/reference/profile?from_m=1000&to_m=1100&channel=both&kind=versine",
                      headers=h).json()
    assert prof["distance_m"][0] >= 1000 and prof["distance_m"][-1] <= 1100
    assert len(prof["channels"]["vertical"]["value"]) == len(prof["distance_m"]) > 100
    assert any(v is not None for v in prof["channels"]["lateral"]["value"])
    assert [x["id"] for x in client.get("/api/v1/references", headers=h).json()] == [ref["id"]]
    detail = client.get("/api/v1/lines/DEMO", headers=h).json()
    assert detail["tolerances"] is not None and len(detail["sections"]) == len(detail["stations"]) - 1


def test_nightly_schedule_is_the_configured_local_crontab():
    import datetime as dt

    from trackscope.worker import queue

    cron = queue.parse_cron("0 3 * * *")
    assert cron(dt.datetime(2026, 12, 12, 3, 0)) and not cron(dt.datetime(2026, 12, 12, 3, 1))
    assert not cron(dt.datetime(2026, 12, 12, 4, 0))
    assert queue.get_queue().huey.utc is False  # crontabs are evaluated in local time
    with pytest.raises(ValueError):
        queue.parse_cron("0 3 * *")


def test_metadata_may_come_as_a_file_part(client):
    """curl -F file=@run.csv -F metadata=@run.json sends the metadata as a file part."""
    files = {"file": ("run.csv", make_log(12, seed=61), "text/csv"),
             "metadata": ("run.json", json.dumps({"train": "EMU-77"}).encode(), "application/json")}
    r = client.post("/api/v1/runs", files=files, headers={"X-API-Key": client.eng_key})
    assert r.status_code == 201, r.text
    run = client.get(f"/api/v1/runs/{r.json()['id']}", headers={"X-API-Key": client.eng_key}).json()
    assert run["train"] == "EMU-77"


def test_login_cookie_flags(client, monkeypatch):
    from trackscope.config import reset_settings

    r = client.post("/api/v1/auth/login", json={"username": "eng", "password": "eng-pass"})
    cookies = {c.split("=", 1)[0]: c.lower() for c in r.headers.get_list("set-cookie")}
    session, csrf = cookies["ts_session"], cookies["ts_csrf"]
    assert "httponly" in session and "samesite=lax" in session and "path=/" in session
    assert "httponly" not in csrf and "samesite=lax" in csrf  # the page's JS reads it for the CSRF header
    assert "max-age=43200" in session and "max-age=43200" in csrf  # TRACKSCOPE_SESSION_HOURS = 12
    assert "secure" not in session.replace("samesite", "")
    monkeypatch.setenv("TRACKSCOPE_COOKIE_SECURE", "true")
    reset_settings()
    r = client.post("/api/v1/auth/login", json={"username": "eng", "password": "eng-pass"})
    assert all("; secure" in c.lower() for c in r.headers.get_list("set-cookie"))


def test_session_expires(client, service_db):
    import datetime as dt

    login(client, "view", "view-pass")
    assert client.get("/api/v1/auth/me").status_code == 200
    assert client.get("/runs", follow_redirects=False).status_code == 200
    with session_scope(service_db) as db:
        for s in db.scalars(select(m.Session)):
            s.expires_at = m.utcnow() - dt.timedelta(seconds=1)
    assert client.get("/api/v1/auth/me").status_code == 401
    assert client.get("/runs", follow_redirects=False).status_code == 302
    # the sweep's housekeeping deletes expired sessions
    from trackscope.worker import jobs

    jobs.sweep(lambda run_id: None, url=service_db)
    assert count(service_db, m.Session) == 0


@pytest.mark.parametrize("path", ["/static/../pyproject.toml", "/static/%2e%2e/%2e%2e/etc/passwd",
                                  "/static/js/../../migrations/env.py", "/static//etc/passwd", "/static/js",
                                  "/static/nope.js"])
def test_static_files_cannot_leave_the_frontend(client, path):
    r = client.get(path)
    assert r.status_code == 404, (path, r.status_code, r.text[:200])


def test_static_files_are_served(client):
    r = client.get("/static/js/api.js")
    assert r.status_code == 200 and "export" in r.text
    r = client.get("/static/vendor/plotly-basic-4.1.1.min.js")  # the chart library (frontend/vendor/vendor.json)
    assert r.status_code == 200 and len(r.content) > 1_000_000
    assert client.get("/static/vendor/plotly.min.js").status_code == 404  # the full 4.6 MB bundle is not served


def test_web_process_settings_are_bounded(monkeypatch):
    # a switch interval of 0 would make `serve` die in sys.setswitchinterval; a niceness above 19
    # or a keep-alive of 0 is a typo: each is refused when the settings are read
    import pydantic

    from trackscope.config import Settings

    s = Settings()
    assert (s.switch_interval_ms, s.keep_alive_s, s.analysis_nice) == (1.0, 65.0, 10)
    for name, value in (("SWITCH_INTERVAL_MS", "0"), ("KEEP_ALIVE_S", "0"), ("ANALYSIS_NICE", "20"),
                        ("ANALYSIS_NICE", "-1")):
        monkeypatch.setenv(f"TRACKSCOPE_{name}", value)
        with pytest.raises(pydantic.ValidationError):
            Settings()
        monkeypatch.delenv(f"TRACKSCOPE_{name}")
