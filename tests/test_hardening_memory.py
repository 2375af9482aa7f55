"""Bounded memory for every upload (issue 11 §2, the server side): gzip bombs of 1000 MiB, as a run log and
as a reference, are refused with 413 and raise the peak resident memory of the real server process by
less than 300 MB, and the memory is given back. Measured from /proc (VmHWM reset before each upload)."""

from __future__ import annotations

import httpx
import pytest

from trackscope.api.bench_load import (
    REFERENCE_HEADER,
    REFERENCE_ROW,
    RUN_HEADER,
    RUN_ROW,
    Server,
    api_keys,
    gzip_bomb,
    upload_peak,
)
from trackscope.db import repo
from trackscope.db.session import session_scope

BOMB_BYTES = 1000 << 20
BOUND_MB = 300


@pytest.fixture(scope="module")
def bombs():
    return {"run": gzip_bomb(RUN_HEADER, RUN_ROW, BOMB_BYTES),
            "reference": gzip_bomb(REFERENCE_HEADER, REFERENCE_ROW, BOMB_BYTES)}


@pytest.fixture()
def server(database_url, service_db, tmp_path):
    if not database_url.startswith("sqlite"):
        pytest.skip("memory is a property of the web process, not of the database: measured on SQLite")
    with session_scope(service_db) as db:
        repo.upsert_line(db, {"code": "MEM", "name": "memory", "stations": [
            {"code": "A", "chainage_m": 0.0}, {"code": "B", "chainage_m": 10_000.0}]})
    key = api_keys(service_db, 1, "engineer")[0]
    srv = Server(tmp_path, service_db, args=("--no-worker",))
    try:
        srv.wait_healthy()
        yield srv, key
    finally:
        srv.stop()


def test_gzip_bombs_are_refused_with_bounded_memory_given_back(server, bombs):
    srv, key = server
    assert len(bombs["run"]) < 4e6 and len(bombs["reference"]) < 4e6  # ~3 MB that inflate to 1000 MiB
    for label, path, data in (("run", "/api/v1/runs", bombs["run"]),
                              ("reference", "/api/v1/lines/MEM/references", bombs["reference"])):
        r = upload_peak(srv, key, path, f"{label}-bomb.csv.gz", data)
        assert r["status"] == 413, (label, r)
        assert "TRACKSCOPE_MAX_" in r["detail"], r
        assert r["peak_growth_mb"] < BOUND_MB, (label, r)
        assert r["left_mb"] < 50, (label, r)  # given back (it used to stay at 6.9 GB)
    with httpx.Client(base_url=srv.base, headers={"X-API-Key": key}) as c:
        assert c.get("/api/v1/runs").json()["total"] == 0
        assert c.get("/api/v1/references").json() == []
