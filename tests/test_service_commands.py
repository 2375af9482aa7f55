"""The service's commands: first `serve` (admin + demo data, idempotent), `user`, `apikey`, `reanalyze`."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess

import httpx
import pytest
from conftest import TRACKSCOPE, free_port, make_log, wait_for, wait_http
from sqlalchemy import func, select

from trackscope.db import models as m
from trackscope.db.session import session_scope

DEMO_LINE = {"code": "DEMO", "name": "Demo line",
             "stations": [{"code": "S1", "chainage_m": 0.0}, {"code": "S2", "chainage_m": 300.0}]}


def run_cli(env, *args, check=True) -> subprocess.CompletedProcess:
    out = subprocess.run([TRACKSCOPE, *args], env=env, capture_output=True, text=True, timeout=180)
    if check:
        assert out.returncode == 0, out.stderr
    return out


def test_first_serve_creates_admin_and_loads_demo_once(service_env, service_db, spawn, tmp_path):
    demo = tmp_path / "sample_runs"
    (demo / "runs").mkdir(parents=True)
    (demo / "line_DEMO.json").write_text(json.dumps(DEMO_LINE))
    (demo / "runs" / "r1.csv.gz").write_bytes(make_log(12, seed=31, gz=True))
    (demo / "runs" / "r1.json").write_text(json.dumps({"train": "DEMO-1"}))
    (demo / "manifest.json").write_text(json.dumps({"lines": ["line_DEMO.json"], "references": [],
                                                     "runs": [{"path": "runs/r1.csv.gz", "metadata": "runs/r1.json"}]}))
    env = {**service_env, "TRACKSCOPE_SAMPLE_RUNS_DIR": str(demo)}
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    srv = spawn(["serve", "--port", str(port)], env, "serve")
    wait_http(base, srv)
    out = srv.output()
    password = re.search(r"password: (\S+)", out).group(1)
    key = re.search(r"API key:\s+(\S+)", out).group(1)
    with httpx.Client(base_url=base) as c:
        r = c.post("/api/v1/auth/login", json={"username": "admin", "password": password})
        assert r.status_code == 200 and r.json()["role"] == "admin"
        page = c.get("/")  # logged in: the page itself
        assert page.status_code == 200 and 'type="module"' in page.text
    h = {"X-API-Key": key}
    wait_for(lambda: httpx.get(f"{base}/api/v1/runs", headers=h).json()["total"] == 1, 60, 0.3,
             "the demo run to be stored")
    assert [ln["code"] for ln in httpx.get(f"{base}/api/v1/lines", headers=h).json()] == ["DEMO"]
    runs = httpx.get(f"{base}/api/v1/runs", headers=h).json()
    assert runs["total"] == 1 and runs["items"][0]["train"] == "DEMO-1"
    wait_for(lambda: httpx.get(f"{base}/api/v1/runs", headers=h).json()["items"][0]["status"] in ("done", "failed"),
             120, 0.5, "the demo run to be analysed")
    with session_scope(service_db) as db:  # nothing secret in plain text
        admin = db.scalar(select(m.User).where(m.User.username == "admin"))
        assert password not in admin.password_hash
        assert all(key not in k.key_hash for k in db.scalars(select(m.ApiKey)))
    srv.stop()
    srv2 = spawn(["serve", "--port", str(port)], env, "serve2")
    wait_http(base, srv2)
    wait_for(lambda: "Demo data" in srv2.output(), 60, 0.3, "the demo loader to finish")
    assert "password:" not in srv2.output()
    assert "Demo data: nothing new to load" in srv2.output()
    assert httpx.get(f"{base}/api/v1/runs", headers=h).json()["total"] == 1
    with session_scope(service_db) as db:
        assert db.scalar(select(func.count()).select_from(m.User)) == 1
        assert db.scalar(select(func.count()).select_from(m.Line)) == 1


def test_user_and_apikey_commands(service_env, service_db):
    """Command-line account management (the storage underneath is covered on both databases by the API tests)."""
    from trackscope.auth.accounts import verify_password

    if not service_db.startswith("sqlite"):
        pytest.skip("CLI behaviour does not depend on the database: run once")

    run_cli(service_env, "user", "create", "bob", "--role", "viewer", "--password", "bob-secret-1")
    dup = run_cli(service_env, "user", "create", "bob", "--password", "x", check=False)
    assert dup.returncode == 1 and "exists" in dup.stderr
    generated = run_cli(service_env, "user", "create", "carol", "--role", "engineer").stdout.strip()
    with session_scope(service_db) as db:
        bob = db.scalar(select(m.User).where(m.User.username == "bob"))
        carol = db.scalar(select(m.User).where(m.User.username == "carol"))
        assert bob.role == "viewer" and verify_password(bob.password_hash, "bob-secret-1")
        assert verify_password(carol.password_hash, generated)
    key = run_cli(service_env, "apikey", "create", "--name", "logger-9", "--device", "phone-9").stdout
    assert re.fullmatch(r"ts_[0-9a-f]{8}_\S+\n", key)
    listed = run_cli(service_env, "apikey", "list").stdout
    assert "logger-9" in listed and key.strip() not in listed
    key_id = listed.split("\t")[0]
    run_cli(service_env, "apikey", "revoke", key_id)
    assert "revoked" in run_cli(service_env, "apikey", "list").stdout


def test_reanalyze_command_spreads_over_processes(service_env, service_db, monkeypatch, tmp_path):
    from trackscope.config import reset_settings
    from trackscope.db import repo

    monkeypatch.setenv("TRACKSCOPE_DATA_DIR", service_env["TRACKSCOPE_DATA_DIR"])
    reset_settings()
    ids = []
    for seed in (41, 42, 43):
        data = make_log(12, seed=seed)
        tmp = tmp_path / f"u{seed}"
        tmp.write_bytes(data)
        with session_scope(service_db) as db:
            run, _ = repo.add_run(db, tmp_path=tmp, sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
                                  filename=f"{seed}.csv", metadata={}, uploaded_by="test")
            ids.append(run.id)
    args = ["reanalyze", "--workers", "2"]
    for i in ids:
        args += ["--run", str(i)]
    human = run_cli(service_env, *args).stdout
    assert "re-analysed 3 run(s) with 2 process(es)" in human and "3 done, 0 failed" in human
    rate = float(re.search(r"([0-9.]+) runs/min", human).group(1))
    elapsed_s = float(re.search(r"in ([0-9.]+) s", human).group(1))
    with session_scope(service_db) as db:
        job = db.scalar(select(m.JobRecord).order_by(m.JobRecord.id.desc()))
        assert job.kind == "manual" and job.status == "done" and job.n_done == 3 and job.parallelism == 2
        # the printed rate is the job's: 3 analysed runs over the job's measured wall time
        assert job.runs_per_min == pytest.approx(3 / (job.details["elapsed_s"] / 60.0), rel=1e-4)  # elapsed_s kept to 1 ms
        assert rate == pytest.approx(job.runs_per_min, abs=0.05)
        assert elapsed_s == pytest.approx(job.details["elapsed_s"], abs=0.051)
        for i in ids:
            assert db.get(m.Run, i).status == "done"
            assert list(db.scalars(select(m.Analysis.status).where(m.Analysis.run_id == i))) == ["done"]
    # nothing changed since: the stale selection is empty
    assert json.loads(run_cli(service_env, "reanalyze", "--json").stdout)["n_selected"] == 0


def _children(pid: int) -> list[int]:
    out = []
    for d in __import__("pathlib").Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, ValueError, IndexError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = __import__("pathlib").Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_analysis_processes_do_not_outlive_a_killed_server(service_env, spawn):
    import os
    import signal

    port = free_port()
    srv = spawn(["serve", "--port", str(port), "--no-demo"], service_env, "serve")
    wait_http(f"http://127.0.0.1:{port}", srv)
    kids = wait_for(lambda: _children(srv.p.pid), 30, 0.2, "the analysis process pool")
    os.kill(srv.p.pid, signal.SIGKILL)  # the server alone, not its process group
    srv.p.wait(timeout=10)
    wait_for(lambda: not any(_alive(k) for k in kids), 15, 0.2, "the analysis processes to exit")
