"""Fused line condition through the real service (issue 9): `trackscope serve` with its worker, HTTP, SQLite and
PostgreSQL (TEST_DATABASE_URL).

Simulated runs over a 2.5 km line are uploaded: three on day 0, the fused condition appears (CSV with the spec's
section-4 columns, per-section JSON, each run's decision); a run on day 30 over a new 6 mm dip is flagged at the
dip with its size and significance, on the run and on the line; a maintenance event splits the series.
"""

from __future__ import annotations

import csv
import io
import json

import httpx
import numpy as np
import pytest
from conftest import multipart_log, wait_for
from sqlalchemy import select
from test_service_flow import cli, start_server, wait_status

from trackscope.bench.fusion import CAR_FIELDS, RunSpec, bench_line, simulate_run
from trackscope.db.fusion_models import ConditionRun, ConditionState
from trackscope.db.session import session_scope
from trackscope.fusion.condition import FUSED_COLUMNS
from trackscope.simulate.line_run import Defect

DIP_AT_M = 1651.0


@pytest.fixture(scope="module")
def sim_runs(tmp_path_factory):
    """Four simulated logs (bytes + metadata): three on 2026-11-01, one with a new dip on 2026-12-01."""
    base = tmp_path_factory.mktemp("cond")
    line = bench_line(2500.0)
    out = []
    rng = np.random.default_rng(5)
    plan = (("up", 70.0, "ios", "2026-11-01T08:00:00+09:00", ()),
            ("down", 90.0, "android", "2026-11-01T12:00:00+09:00", ()),
            ("up", 80.0, "android", "2026-11-01T17:00:00+09:00", ()),
            ("down", 85.0, "ios", "2026-12-01T09:00:00+09:00",
             (Defect("dip", DIP_AT_M - 3.0, DIP_AT_M + 3.0, amplitude_mm=6.0),)))
    for i, (d, v, c, when, defects) in enumerate(plan):
        sp = RunSpec(f"c{i}", d, v, c, seed=600 + i, car_scale={f: float(1 + rng.uniform(-0.05, 0.05))
                                                                  for f in CAR_FIELDS})
        run = simulate_run(sp, line, base, defects=defects, started_at=when)
        meta = json.loads(run["metadata"].read_text())
        out.append((run["log"].read_bytes(), meta, run["log"].name))
    return line, out


def _upload(base, key, data, name, meta):
    files, form = multipart_log(data, name, meta)
    r = httpx.post(f"{base}/api/v1/runs", files=files, data=form, headers={"X-API-Key": key}, timeout=60)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_condition_from_uploads(service_env, service_db, spawn, sim_runs):
    line, runs = sim_runs
    base, server = start_server(spawn, service_env)
    key = cli(service_env, "apikey", "create", "--name", "eng", "--role", "engineer").strip()
    h = {"X-API-Key": key}
    r = httpx.post(f"{base}/api/v1/lines", json=line.to_dict(), headers=h, timeout=30)
    assert r.status_code == 201, r.text
    # no run yet: the condition is not available (and the CSV says so)
    c = httpx.get(f"{base}/api/v1/lines/BENCH/condition", headers=h).json()
    assert c["available"] is False
    assert httpx.get(f"{base}/api/v1/lines/BENCH/condition/profile.csv", headers=h).status_code == 404
    ids = []
    for data, meta, name in runs[:3]:
        ids.append(_upload(base, key, data, name, meta))
        assert wait_status(base, key, ids[-1], timeout_s=240)["status"] == "done", server.output()[-3000:]

    def fused_all():
        body = httpx.get(f"{base}/api/v1/lines/BENCH/condition", headers=h).json()
        return body if body["available"] and body["n_runs"] == 3 else None

    cond = wait_for(fused_all, 60, 0.5, "three runs in the fused condition")
    assert cond["n_excluded"] == 0 and not cond["stale"]
    for run in cond["runs"]:
        assert run["included"] == {"vertical": True, "lateral": True} and abs(run["warp"]["offset_m"]) < 3
    sec = cond["sections"][0]
    assert sec["code"] == "A-B" and sec["n_runs"] == 3 and sec["vertical"]["mean_sd_mm"] > 0
    # the CSV: spec section 4 columns on the line's chainage, empty where no run
    text = httpx.get(f"{base}/api/v1/lines/BENCH/condition/profile.csv", headers=h).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert tuple(rows[0].keys()) == FUSED_COLUMNS and len(rows) == int(2500 / 0.25) + 1
    mid = [r for r in rows if 500 <= float(r["distance_m"]) <= 2000]
    assert all(r["n_runs"] == "3" and r["vertical_sd_mm"] and float(r["vertical_sd_mm"]) > 0 for r in mid)
    part = list(csv.DictReader(io.StringIO(httpx.get(
        f"{base}/api/v1/lines/BENCH/condition/profile.csv?from_m=1000&to_m=1010", headers=h).text)))
    assert [float(r["distance_m"]) for r in part] == [1000 + 0.25 * k for k in range(41)]
    assert httpx.get(f"{base}/api/v1/lines/BENCH/condition/profile.csv?from_m=10&to_m=5",
                     headers=h).status_code == 422
    prof = httpx.get(f"{base}/api/v1/lines/BENCH/condition/profile?from_m=1000&to_m=1100", headers=h).json()
    assert len(prof["channels"]["vertical"]["sd"]) == len(prof["distance_m"]) == 401
    # the later run over a new dip: flagged at the dip, on the run and on the line
    late = _upload(base, key, runs[3][0], runs[3][2], runs[3][1])
    assert wait_status(base, key, late, timeout_s=240)["status"] == "done"
    rc = wait_for(lambda: (lambda b: b if b["fused"] else None)(
        httpx.get(f"{base}/api/v1/runs/{late}/condition", headers=h).json()), 60, 0.5, "the later run fused")
    dip = [f for f in rc["flags"] if f["channel"] == "vertical" and abs(f["peak_m"] - DIP_AT_M) < 3.0]
    assert len(dip) == 1, rc["flags"]
    f = dip[0]
    # measured (SQLite and PostgreSQL alike): -4.17 mm (the band-limited 6 mm dip) at 1+650.25, z -31, p 0.0018
    assert f["significant"] and -5.0 < f["size_mm"] < -3.3 and f["p_value"] < 0.005 and f["location"].startswith("1+65")
    assert not [x for x in rc["flags"] if x["significant"] and x is not f]
    line_flags = httpx.get(f"{base}/api/v1/lines/BENCH/condition", headers=h).json()["flags"]
    assert any(x["id"] == f["id"] for x in line_flags)
    detail = httpx.get(f"{base}/api/v1/lines/BENCH/condition/sections/A-B", headers=h).json()
    assert detail["section"]["n_flags"] >= 1 and len(detail["runs"]) == 4
    rep = detail["repeatability"]["vertical"]
    assert rep["pooled_rms_diff_mm"] is not None and rep["pooled_rms_diff_mm"] < 1.0
    assert len(detail["series"]) >= 2 and detail["series"][-1]["vertical_sd_mm"] > 0
    assert set(detail["forecast"]) == {"vertical", "lateral"}
    fc = httpx.get(f"{base}/api/v1/lines/BENCH/condition/forecast.csv", headers=h)
    assert fc.status_code == 200 and fc.text.startswith("section_code,channel,date,kind")
    # a maintenance event after the first three runs: in its section only the later run counts
    ev = httpx.post(f"{base}/api/v1/lines/BENCH/maintenance-events", headers=h,
                    json={"section_code": "A-B", "performed_at": "2026-11-15", "kind": "tamping"})
    assert ev.status_code == 201, ev.text
    after = httpx.get(f"{base}/api/v1/lines/BENCH/condition", headers=h).json()
    assert after["sections"][0]["n_runs"] == 1
    bad = httpx.post(f"{base}/api/v1/lines/BENCH/maintenance-events", headers=h,
                     json={"section_code": "X-Y", "performed_at": "2026-11-15"})
    assert bad.status_code == 422
    assert httpx.delete(f"{base}/api/v1/lines/BENCH/maintenance-events/{ev.json()['id']}", headers=h).status_code == 204
    back = httpx.get(f"{base}/api/v1/lines/BENCH/condition", headers=h).json()
    assert back["sections"][0]["n_runs"] == 4
    with session_scope(service_db) as db:
        st = db.scalar(select(ConditionState))
        assert st.n_runs == 4 and not st.stale
        assert len(list(db.scalars(select(ConditionRun)))) == 4
