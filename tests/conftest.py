"""Shared fixtures of the service tests: databases (SQLite always, PostgreSQL when TEST_DATABASE_URL is set),
an in-process app client, tiny valid logs, and a real `trackscope serve` / `trackscope worker` in a subprocess.

Each test session gets its own PostgreSQL schema (dropped at the end) and its own data directories.
"""

from __future__ import annotations

import gzip
import io
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from trackscope.net import free_port  # noqa: F401  (re-exported for the test modules)

# The in-process service (TestClient tests) uses a private data dir; set before trackscope.worker.queue
# is imported, because the Huey instance reads the settings at import time.
_SESSION_DIR = Path(tempfile.mkdtemp(prefix="trackscope-tests-"))
os.environ["TRACKSCOPE_DATA_DIR"] = str(_SESSION_DIR / "inproc")
os.environ.pop("TRACKSCOPE_DATABASE_URL", None)
os.environ.pop("TRACKSCOPE_QUEUE_URL", None)
os.environ.setdefault("TRACKSCOPE_SAMPLE_RUNS_DIR", str(_SESSION_DIR / "no-demo"))
os.environ["TRACKSCOPE_CONFIG"] = ""  # no configuration file of the machine's user leaks into the tests

REPO = Path(__file__).resolve().parents[1]
TRACKSCOPE = str(Path(sys.executable).with_name("trackscope"))


def pytest_sessionfinish(session, exitstatus):
    _drop_databases()
    shutil.rmtree(_SESSION_DIR, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- databases
def _pg_schema_url(base: str, schema: str) -> str:
    sep = "&" if "?" in base else "?"
    return f"{base}{sep}options=-csearch_path%3D{schema}"


def _pg_worker_base(base: str) -> str:
    """Under pytest-xdist, a database of the worker's own (``test_gw0``, ...): some tests terminate every
    connection of the service in their database, which must not hit another worker's service."""
    from sqlalchemy import create_engine, make_url, text

    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if not worker:
        return base
    url = make_url(base)
    name = f"{url.database}_{worker}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as c:
            if not c.scalar(text("SELECT 1 FROM pg_database WHERE datname = :n"), {"n": name}):
                c.execute(text(f'CREATE DATABASE "{name}"'))
    finally:
        admin.dispose()
    return url.set(database=name).render_as_string(hide_password=False)


@pytest.fixture(scope="session")
def pg_base_url():
    url = os.environ.get("TEST_DATABASE_URL")
    if not url:
        pytest.skip("TEST_DATABASE_URL not set")
    return url


def _backends():
    out = [pytest.param("sqlite", id="sqlite")]
    if os.environ.get("TEST_DATABASE_URL"):
        out.append(pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres))
    return out


#: The process' migrated databases by backend, made at first use and kept until the session ends:
#: pytest tears a parametrised session fixture down whenever the next test has the other parameter
#: (with tests ordered by file that is at every file), and migrating anew each time costs seconds.
_DATABASES: dict[str, str] = {}
_PG_SCHEMAS: list[tuple[str, str]] = []


def _database(kind: str) -> str:
    from sqlalchemy import create_engine, text

    from trackscope.db.session import migrate

    if kind in _DATABASES:
        return _DATABASES[kind]
    if kind == "sqlite":
        url = f"sqlite:///{_SESSION_DIR / f'db-{secrets.token_hex(4)}.sqlite'}"
    else:
        base = _pg_worker_base(os.environ["TEST_DATABASE_URL"])
        schema = f"ts_test_{os.getpid()}_{secrets.token_hex(3)}"
        admin = create_engine(base, isolation_level="AUTOCOMMIT")
        with admin.connect() as c:
            c.execute(text(f'CREATE SCHEMA "{schema}"'))
        admin.dispose()
        _PG_SCHEMAS.append((base, schema))
        url = _pg_schema_url(base, schema)
    migrate(url)
    _DATABASES[kind] = url
    return url


def _drop_databases() -> None:
    from sqlalchemy import create_engine, text

    from trackscope.db.session import dispose_engines

    dispose_engines()
    for base, schema in _PG_SCHEMAS:
        admin = create_engine(base, isolation_level="AUTOCOMMIT")
        try:
            with admin.connect() as c:
                c.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        finally:
            admin.dispose()
    _PG_SCHEMAS.clear()
    _DATABASES.clear()


@pytest.fixture(scope="session", params=_backends())
def database_url(request):
    """A migrated database of the session: SQLite file, or a private PostgreSQL schema (tests that need
    it empty use ``service_db`` or :func:`wipe`)."""
    return _database(request.param)


def wipe(url: str) -> None:
    """Delete every row (keeps the schema)."""
    from sqlalchemy import text

    from trackscope.db.session import get_engine

    with get_engine(url).begin() as c:
        c.execute(text("UPDATE runs SET current_analysis_id = NULL"))
        for t in ("alert_records", "alert_configs", "reports", "analysis_measures", "sessions", "api_keys", "users",
                  "exceedances", "section_results", "profile_arrays", "analyses",
                  "runs", "reference_recordings", "stations", "sections", "lines", "devices",
                  "vehicles", "jobs", "login_throttle"):
            c.execute(text(f"DELETE FROM {t}"))


@pytest.fixture()
def service_db(database_url, monkeypatch):
    """The session database, emptied, and made the process' configured database."""
    from trackscope.config import reset_settings

    wipe(database_url)
    monkeypatch.setenv("TRACKSCOPE_DATABASE_URL", database_url)
    reset_settings()
    yield database_url
    reset_settings()


# ---------------------------------------------------------------------------------------------- logs
def make_log(duration_s: float = 30.0, speed_mps: float = 15.0, fs_hz: float = 100.0, seed: int = 0,
             gz: bool = False, lat0: float = 35.0, lon0: float = 139.0) -> bytes:
    """A small valid log v1 (iOS convention, phone flat): noise + a bump train along a straight track.

    Different seeds give different files (different SHA-256).
    """
    rng = np.random.default_rng(seed)
    n = int(duration_s * fs_hz)
    t = np.arange(n) / fs_hz
    dist = speed_mps * t
    vert = 0.3 * np.sin(2 * np.pi * dist / 20.0) + 0.05 * rng.standard_normal(n)  # m/s^2
    lat_acc = 0.15 * np.sin(2 * np.pi * dist / 35.0) + 0.05 * rng.standard_normal(n)
    g = 9.80665
    acc_x = -(lat_acc / g) + 0.002 * rng.standard_normal(n)
    acc_y = 0.002 * rng.standard_normal(n)
    acc_z = -(1.0 + vert / g)
    gyro = 0.002 * rng.standard_normal((n, 3))
    rows = ["# device: test-phone", "time_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_rps,gyro_y_rps,gyro_z_rps,lat_deg,lon_deg,speed_mps"]
    m_per_deg = 111_320.0
    for i in range(n):
        fix = i % int(fs_hz) == 0
        gnss = (f"{lat0 + dist[i] / m_per_deg:.7f},{lon0:.7f},{speed_mps:.2f}" if fix else ",,")
        rows.append(f"{t[i]:.3f},{acc_x[i]:.5f},{acc_y[i]:.5f},{acc_z[i]:.5f},{gyro[i,0]:.5f},{gyro[i,1]:.5f},"
                    f"{gyro[i,2]:.5f},{gnss}")
    data = ("\n".join(rows) + "\n").encode()
    return gzip.compress(data) if gz else data


@pytest.fixture(scope="session")
def small_log() -> bytes:
    return make_log(30.0, seed=1)


# ---------------------------------------------------------------------------------------------- clients
_HASHES: dict[str, str] = {}


def password_hash(password: str) -> str:
    """argon2 hash of a test password, computed once per session (hashing is deliberately slow)."""
    from trackscope.auth.accounts import hash_password

    if password not in _HASHES:
        _HASHES[password] = hash_password(password)
    return _HASHES[password]


@pytest.fixture()
def client(service_db):
    """In-process TestClient of the app on the session database, with an admin user and an engineer key."""
    from fastapi.testclient import TestClient

    from trackscope.api.app import create_app
    from trackscope.auth.accounts import create_api_key
    from trackscope.db.session import session_scope

    from trackscope.db import models as m

    with session_scope(service_db) as db:
        for name, role in (("admin", "admin"), ("eng", "engineer"), ("view", "viewer")):
            db.add(m.User(username=name, password_hash=password_hash(f"{name}-pass"), role=role))
        _, eng_key = create_api_key(db, "logger-1", "engineer", device="phone-1")
        _, view_key = create_api_key(db, "viewer-key", "viewer")
    with TestClient(create_app(service_db)) as c:
        c.eng_key = eng_key
        c.view_key = view_key
        yield c


def login(client, username: str, password: str) -> str:
    """Log the TestClient in; returns the CSRF token."""
    r = client.post("/api/v1/auth/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return r.cookies.get("ts_csrf") or client.cookies.get("ts_csrf")


# ---------------------------------------------------------------------------------------------- subprocesses
class Proc:
    """A `trackscope ...` subprocess in its own process group, with its output in a file."""

    def __init__(self, args: list[str], env: dict[str, str], log_path: Path):
        self.log_path = log_path
        self._fh = open(log_path, "wb")
        self.p = subprocess.Popen([TRACKSCOPE, *args], env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                  start_new_session=True, cwd=str(REPO))

    def output(self) -> str:
        self._fh.flush()
        return self.log_path.read_text(errors="replace")

    def kill(self, sig=signal.SIGKILL) -> None:
        try:
            os.killpg(self.p.pid, sig)
        except ProcessLookupError:
            pass
        try:
            self.p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(timeout=5)
        self._fh.close()

    def stop(self) -> None:
        if self.p.poll() is None:
            self.kill(signal.SIGTERM)
        else:
            self._fh.close()


@pytest.fixture()
def service_env(service_db, tmp_path):
    """Environment for `trackscope serve/worker` subprocesses on the test database (own data dir + queue)."""
    env = dict(os.environ)
    env.update({
        "TRACKSCOPE_DATA_DIR": str(tmp_path / "data"),
        "TRACKSCOPE_DATABASE_URL": service_db,
        "TRACKSCOPE_QUEUE_URL": f"sqlite:///{tmp_path / 'queue.db'}",
        "TRACKSCOPE_HEARTBEAT_S": "0.5",
        "TRACKSCOPE_STALE_AFTER_S": "3",
        "TRACKSCOPE_SWEEP_INTERVAL_S": "1",
        "PYTHONUNBUFFERED": "1",
    })
    return env


@pytest.fixture()
def spawn(tmp_path):
    """Start `trackscope` subprocesses; all are stopped at the end of the test."""
    procs: list[Proc] = []

    def _spawn(args: list[str], env: dict[str, str], name: str = "proc") -> Proc:
        p = Proc(args, env, tmp_path / f"{name}-{len(procs)}.log")
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        p.stop()


def wait_for(predicate, timeout_s: float, interval_s: float = 0.2, what: str = "condition"):
    """Poll ``predicate`` until it returns a truthy value (returned) or fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")


def wait_http(base: str, proc: Proc, timeout_s: float = 60.0) -> None:
    import httpx

    def ok():
        if proc.p.poll() is not None:
            raise AssertionError(f"server exited:\n{proc.output()[-3000:]}")
        try:
            return httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    wait_for(ok, timeout_s, 0.3, "the server to answer /api/v1/health")


def multipart_log(data: bytes, filename: str = "run.csv", metadata: dict | None = None):
    files = {"file": (filename, io.BytesIO(data), "application/octet-stream")}
    form = {"metadata": json.dumps(metadata)} if metadata is not None else {}
    return files, form


# ---------------------------------------------------------------------------------------------- order
#: Test files whose tests take longest (seconds of one process, measured 2026-12-17 with
#: ``--durations=0``), dispatched first: pytest-xdist hands out whole files (``--dist loadfile``) in
#: collection order, so the longest first lets both processes finish together (otherwise one long file
#: that starts last runs alone at the end). Files not listed keep their order after these.
LONGEST_FIRST = (
    "test_service_flow.py",          # 194
    "browser/test_dashboard.py",     # 158
    "test_service_commands.py",      # 149
    "browser/test_map.py",           # 150 (both databases; now one)
    "test_hardening_fuzz.py",        # 30 alone, more under load
    "test_calibration.py",           # 74
    "test_service_reports.py",       # 65
    "test_service_calibration.py",   # 64
    "test_hardening_multiprocess.py",  # 62
    "browser/test_hardening_pages.py",  # 60
    "test_conventions.py",           # 56
    "browser/test_condition_page.py",  # 56
    "test_service_condition.py",     # 53
    "test_hardening_login.py",       # 47
    "browser/test_calibration_page.py",  # 46
    "test_load.py",                  # 39
)


def pytest_collection_modifyitems(config, items):
    def rank(item) -> int:
        path = str(item.fspath).replace(os.sep, "/")
        for k, name in enumerate(LONGEST_FIRST):
            if path.endswith("/tests/" + name):
                return k
        return len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: the order within a file and among the rest is kept
