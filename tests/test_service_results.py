"""Result storage and the result routes: float32 arrays, range slicing, downsampling envelope, CSV format,
atomic replacement, lost claims, section history and the nightly selection (SQLite + PostgreSQL)."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pandas as pd
import pytest
from conftest import make_log
from sqlalchemy import func, select

from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import session_scope
from trackscope.pipeline import AnalysisOptions, AnalysisResult
from trackscope.results import Exceedance, SectionResult
from trackscope.worker import jobs
from trackscope.worker.nightly import reanalyze, stale_runs

LINE = {"code": "T1", "name": "Test line",  # along the track of conftest.make_log (due north from 35N 139E)
        "stations": [{"code": "A", "name": "Alpha", "chainage_m": 1000.0, "lat_deg": 35.0, "lon_deg": 139.0},
                     {"code": "B", "name": "Beta", "chainage_m": 1600.0, "lat_deg": 35.0 + 600 / 111320,
                      "lon_deg": 139.0},
                     {"code": "C", "name": "Gamma", "chainage_m": 2000.0, "lat_deg": 35.0 + 1000 / 111320,
                      "lon_deg": 139.0}]}


def fake_result(spike_mm: float = 25.0, start_m: float = 1000.0, n: int = 4001) -> AnalysisResult:
    """An AnalysisResult with a known profile: sine + one spike at 1500 m, NaN over a stop at 1900-1950 m."""
    d = start_m + 0.25 * np.arange(n)
    vert = 2.0 * np.sin(2 * np.pi * d / 30.0)
    vert[np.argmin(np.abs(d - 1500.0))] = spike_mm
    lat = 1.0 * np.cos(2 * np.pi * d / 40.0)
    stop = (d >= 1900) & (d <= 1950)
    vert[stop] = np.nan
    lat[stop] = np.nan
    prof = pd.DataFrame({"distance_m": d, "speed_kmh": np.full(n, 54.0), "vertical_mm": vert, "lateral_mm": lat,
                         "vertical_versine_mm": vert * 0.5, "lateral_versine_mm": lat * 0.5})
    exc = Exceedance("vertical", "versine_10m", "maintenance", 10.0, 1499.75, 1500.25, 1500.0, spike_mm * 0.5)
    secs = [SectionResult("A-B", "A", "B", 1000.0, 1600.0, covered_m=600.0,
                          sd_200m=[{"start_m": 1000.0, "end_m": 1200.0, "vertical_sd_mm": 1.4, "lateral_sd_mm": 0.7}],
                          fra_class={"vertical": 5, "lateral": 6}, max_abs_versine_mm={"vertical": 12.5, "lateral": 0.5},
                          exceedances=[exc], worst_level="maintenance"),
            SectionResult("B-C", "B", "C", 1600.0, 2000.0, covered_m=350.0, fra_class={"vertical": 6, "lateral": 6})]
    return AnalysisResult(profile=prof, referenced=True, sections=secs, exceedances=[exc],
                          psd={"vertical": {"freq_cpm": [0.02, 0.1], "psd": [1.0, 0.1], "psd_unit": "mm^2/(cycle/m)",
                                            "fra_class": 5, "fra_convention": "fra-standard", "class_curves": {}}},
                          warnings=["test warning"], summary={"direction": "up"}, timings_s={"parse": 0.1})


def stored_run(url, tmp_path, seed: int = 0, started_at: str = "2026-12-01T08:00:00+00:00") -> int:
    data = make_log(12, seed=seed)
    tmp = tmp_path / f"up-{seed}"
    tmp.write_bytes(data)
    import hashlib

    with session_scope(url) as db:
        if db.scalar(select(m.Line).where(m.Line.code == "T1")) is None:
            repo.upsert_line(db, LINE)
    with session_scope(url) as db:
        run, dup = repo.add_run(db, tmp_path=tmp, sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
                                filename=f"r{seed}.csv", metadata={"line": "T1", "started_at": started_at},
                                uploaded_by="test")
        assert not dup
        return run.id


def write(url, run_id, result, allow=("queued",)) -> int:
    token = jobs.claim(run_id, allow_from=allow, url=url)
    assert token
    return jobs.write_results(run_id, token, result, inputs_hash="h", options=AnalysisOptions(), reference_id=None,
                              started_at=m.utcnow(), trigger="test", url=url)


@pytest.fixture()
def result_run(client, service_db, tmp_path):
    run_id = stored_run(service_db, tmp_path)
    write(service_db, run_id, fake_result())
    return run_id


def test_profile_range_slicing_and_envelope(client, result_run):
    h = {"X-API-Key": client.view_key}
    full = client.get(f"/api/v1/runs/{result_run}/profile?max_points=100000", headers=h).json()
    assert full["downsampled"] is False and full["n_points"] == 4001
    assert full["distance_m"][0] == 1000.0 and full["distance_m"][-1] == 2000.0
    r = client.get(f"/api/v1/runs/{result_run}/profile?from_m=1400.1&to_m=1410&channel=vertical&max_points=5000",
                   headers=h).json()
    assert r["distance_m"][0] == 1400.25 and r["distance_m"][-1] == 1410.0
    assert set(r["channels"]) == {"vertical"} and r["channels"]["vertical"]["min"] is None
    expect = 2.0 * math.sin(2 * math.pi * 1400.25 / 30.0)
    assert abs(r["channels"]["vertical"]["value"][0] - expect) < 1e-3
    # downsampled: the 25 mm spike survives in the max envelope, the stop stays empty (null)
    ds = client.get(f"/api/v1/runs/{result_run}/profile?max_points=200", headers=h).json()
    assert ds["downsampled"] is True and len(ds["distance_m"]) <= 201
    v = ds["channels"]["vertical"]
    assert max(x for x in v["max"] if x is not None) == pytest.approx(25.0, abs=1e-3)
    assert max(x for x in v["value"] if x is not None) < 25.0
    i_stop = [i for i, d in enumerate(ds["distance_m"]) if 1905 <= d <= 1935]
    assert i_stop and all(v["value"][i] is None for i in i_stop)
    vers = client.get(f"/api/v1/runs/{result_run}/profile?kind=versine&channel=lateral&from_m=1000&to_m=1000",
                      headers=h).json()
    assert vers["channels"]["lateral"]["value"] == [pytest.approx(0.5, abs=1e-4)]
    empty = client.get(f"/api/v1/runs/{result_run}/profile?from_m=5000&to_m=6000", headers=h).json()
    assert empty["distance_m"] == []
    assert client.get(f"/api/v1/runs/{result_run}/profile?from_m=10&to_m=5", headers=h).status_code == 422
    assert client.get(f"/api/v1/runs/{result_run}/profile?channel=gauge", headers=h).status_code == 422


def test_profile_csv_is_the_spec_format(client, result_run):
    r = client.get(f"/api/v1/runs/{result_run}/profile.csv", headers={"X-API-Key": client.view_key})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0] == ["distance_m", "speed_kmh", "vertical_mm", "lateral_mm", "vertical_versine_mm",
                       "lateral_versine_mm"]
    assert len(rows) == 4002
    stop_row = rows[1 + int((1925 - 1000) / 0.25)]
    assert float(stop_row[0]) == 1925.0 and stop_row[2:] == ["", "", "", ""]  # empty, never zero
    spike_row = rows[1 + 2000]
    assert float(spike_row[0]) == 1500.0 and float(spike_row[2]) == pytest.approx(25.0, abs=1e-3)
    # a chainage range (e.g. one section) in the same format
    part = client.get(f"/api/v1/runs/{result_run}/profile.csv?from_m=1400&to_m=1600",
                      headers={"X-API-Key": client.view_key}).text
    prow = list(csv.reader(io.StringIO(part)))
    assert prow[0] == rows[0] and len(prow) == 1 + 801
    assert float(prow[1][0]) == 1400.0 and float(prow[-1][0]) == 1600.0
    for bad in ("from_m=10&to_m=5", "from_m=nan", "to_m=inf", "from_m=abc"):
        r = client.get(f"/api/v1/runs/{result_run}/profile.csv?{bad}", headers={"X-API-Key": client.view_key})
        assert r.status_code == 422, bad


def test_sections_lines_and_exceedances(client, result_run, service_db, tmp_path):
    h = {"X-API-Key": client.view_key}
    secs = client.get(f"/api/v1/runs/{result_run}/sections", headers=h).json()
    assert [s["code"] for s in secs] == ["A-B", "B-C"] and secs[0]["run_id"] == result_run
    exc = client.get(f"/api/v1/runs/{result_run}/exceedances", headers=h).json()
    assert exc == [{"channel": "vertical", "kind": "versine_10m", "level": "maintenance", "threshold_mm": 10.0,
                    "start_m": 1499.75, "end_m": 1500.25, "peak_m": 1500.0, "peak_mm": 12.5, "length_m": 0.5,
                    "section": "A-B"}]
    text = client.get(f"/api/v1/runs/{result_run}/exceedances.csv", headers=h).text
    assert text.splitlines()[0] == "channel,kind,level,threshold_mm,start_m,end_m,peak_m,peak_mm,length_m,section"
    assert len(text.splitlines()) == 2
    only_ab = client.get(f"/api/v1/runs/{result_run}/exceedances.csv?section=A-B", headers=h).text
    only_bc = client.get(f"/api/v1/runs/{result_run}/exceedances.csv?section=B-C", headers=h).text
    assert only_ab == text and only_bc.splitlines() == text.splitlines()[:1]
    psd = client.get(f"/api/v1/runs/{result_run}/psd", headers=h).json()
    assert psd["vertical"]["unit"] == "mm^2/(cycle/m)" and psd["vertical"]["fra_class"] == 5
    lines = client.get("/api/v1/lines", headers=h).json()
    ab = lines[0]["sections"][0]
    assert ab["code"] == "A-B" and ab["latest"]["run_id"] == result_run and ab["latest"]["worst_level"] == "maintenance"
    assert ab["latest"]["sd_max_vertical_mm"] == 1.4 and ab["latest"]["n_exceedances"] == 1
    # a newer run of the same line becomes "latest"; the older one stays in the history
    newer = stored_run(service_db, tmp_path, seed=9, started_at="2026-12-05T08:00:00+00:00")
    write(service_db, newer, fake_result(spike_mm=5.0))
    detail = client.get("/api/v1/lines/T1/sections/A-B", headers=h).json()
    assert detail["latest"]["run_id"] == newer
    assert [x["run_id"] for x in detail["history"]] == [newer, result_run]
    assert detail["reference"]["available"] is False
    assert client.get("/api/v1/lines/T1/sections/X-Y", headers=h).status_code == 404
    strip = client.get("/api/v1/lines/T1/exceedances", headers=h).json()
    assert {e["run_id"] for e in strip} == {newer}
    full = client.get("/api/v1/lines/T1", headers=h).json()
    assert [s["code"] for s in full["stations"]] == ["A", "B", "C"] and "tolerances" in full


def test_reanalysis_replaces_results_atomically(service_db, tmp_path):
    run_id = stored_run(service_db, tmp_path, seed=3)
    first = write(service_db, run_id, fake_result())
    with session_scope(service_db) as db:
        assert jobs.request_reanalysis(db, run_id)
    second = write(service_db, run_id, fake_result(spike_mm=7.0))
    with session_scope(service_db) as db:
        run = db.get(m.Run, run_id)
        assert run.current_analysis_id == second and run.status == "done"
        assert db.get(m.Analysis, first).status == "superseded"
        for model in (m.SectionResultRow, m.ExceedanceRow, m.ProfileArray):
            assert db.scalar(select(func.count()).select_from(model).where(model.analysis_id == first)) == 0
        assert db.scalar(select(func.count()).select_from(m.SectionResultRow)
                         .where(m.SectionResultRow.run_id == run_id)) == 2


def test_lost_claim_writes_nothing(service_db, tmp_path):
    run_id = stored_run(service_db, tmp_path, seed=4)
    token = jobs.claim(run_id, url=service_db)
    assert jobs.claim(run_id, url=service_db) is None  # no second claim while the heartbeat is fresh
    with session_scope(service_db) as db:  # the sweep handed the run to someone else meanwhile
        db.get(m.Run, run_id).claim_token = "someone-else"
    with pytest.raises(jobs.LostClaim):
        jobs.write_results(run_id, token, fake_result(), inputs_hash="h", options=AnalysisOptions(),
                           reference_id=None, started_at=m.utcnow(), trigger="test", url=service_db)
    with session_scope(service_db) as db:
        assert db.scalar(select(func.count()).select_from(m.Analysis).where(m.Analysis.run_id == run_id)) == 0
        assert db.get(m.Run, run_id).claim_token == "someone-else"


def test_sweep_requeues_stale_and_fails_after_max_attempts(service_db, tmp_path, monkeypatch):
    import datetime as dt

    from trackscope.config import reset_settings

    monkeypatch.setenv("TRACKSCOPE_STALE_AFTER_S", "5")
    monkeypatch.setenv("TRACKSCOPE_MAX_ATTEMPTS", "2")
    reset_settings()
    run_id = stored_run(service_db, tmp_path, seed=5)
    assert jobs.claim(run_id, url=service_db)
    old = m.utcnow() - dt.timedelta(seconds=60)
    with session_scope(service_db) as db:
        db.get(m.Run, run_id).heartbeat_at = old
    queued: list[int] = []
    out = jobs.sweep(queued.append, url=service_db)
    assert out["requeued"] == [run_id] and queued == [run_id]
    with session_scope(service_db) as db:
        assert db.get(m.Run, run_id).status == "queued"
    assert jobs.claim(run_id, url=service_db)  # attempt 2, killed again
    with session_scope(service_db) as db:
        db.get(m.Run, run_id).heartbeat_at = old
    out = jobs.sweep(queued.append, url=service_db)
    assert out["failed"] == [run_id]
    with session_scope(service_db) as db:
        run = db.get(m.Run, run_id)
        assert run.status == "failed" and "interrupted 2 times" in run.error


def test_nightly_selects_changed_inputs_and_runs_once_per_slot(service_db, tmp_path):
    run_id = stored_run(service_db, tmp_path, seed=6)
    token = jobs.claim(run_id, url=service_db)
    with session_scope(service_db) as db:
        inputs_hash = jobs.analysis_inputs(db, db.get(m.Run, run_id))["inputs_hash"]
    jobs.write_results(run_id, token, fake_result(), inputs_hash=inputs_hash, options=AnalysisOptions(),
                       reference_id=None, started_at=m.utcnow(), trigger="test", url=service_db)
    assert stale_runs(service_db) == []
    with session_scope(service_db) as db:  # the line definition changes -> the run's inputs changed
        repo.upsert_line(db, {**LINE, "name": "Test line (re-surveyed)"})
    assert stale_runs(service_db) == [run_id]
    assert stale_runs(service_db, include_all=True) == [run_id]
    # the scheduled task itself (Huey periodic task, run here in-process): real analysis in a child process
    from trackscope.worker import queue

    first = queue.get_queue().nightly_task.call_local()
    assert first is not None and first["n_selected"] == 1 and first["n_done"] == 1, first
    assert queue.get_queue().nightly_task.call_local() is None  # same night: the slot is taken, nothing runs twice
    after = stale_runs(service_db)
    with session_scope(service_db) as db:
        others = [(r.id, r.filename, r.uploaded_by) for r in db.scalars(select(m.Run).where(m.Run.id != run_id))]
    assert run_id not in after, (after, others)
    with session_scope(service_db) as db:
        job = db.scalar(select(m.JobRecord).where(m.JobRecord.kind == "nightly"))
        assert job.slot.startswith("nightly-") and job.status == "done" and job.n_done == 1
        statuses = list(db.scalars(select(m.Analysis.status).where(m.Analysis.run_id == run_id)
                                   .order_by(m.Analysis.id)))
        assert statuses == ["superseded", "done"]
        assert db.get(m.Run, run_id).current_analysis.trigger == "nightly"
    assert reanalyze([], parallelism=1, kind="manual", url=service_db)["n_selected"] == 0


def test_long_range_uses_stored_envelope_level_and_matches_raw_extremes(client, result_run):
    """max_points small enough that the 4 m level is read: min/max still equal the raw extremes."""
    h = {"X-API-Key": client.view_key}
    r = client.get(f"/api/v1/runs/{result_run}/profile?max_points=50&channel=vertical", headers=h).json()
    assert r["downsampled"] is True and len(r["distance_m"]) <= 51 and r["n_points"] == 4001
    v = r["channels"]["vertical"]
    assert max(x for x in v["max"] if x is not None) == pytest.approx(25.0, abs=1e-3)
    raw = fake_result().profile
    assert min(x for x in v["min"] if x is not None) == pytest.approx(float(np.nanmin(raw["vertical_mm"])), abs=1e-4)
    d = np.asarray(r["distance_m"])
    assert d[0] == 1000.0 and np.all(np.diff(d) > 0)
    # bucket means stay inside their envelope
    for val, lo, hi in zip(v["value"], v["min"], v["max"]):
        if val is not None:
            assert lo - 1e-6 <= val <= hi + 1e-6


def test_progress_and_heartbeat_are_written_while_the_claim_holds(service_db, tmp_path, monkeypatch):
    import time

    from trackscope.config import reset_settings

    monkeypatch.setenv("TRACKSCOPE_HEARTBEAT_S", "0.2")
    reset_settings()
    run_id = stored_run(service_db, tmp_path, seed=7)
    token = jobs.claim(run_id, url=service_db)
    with session_scope(service_db) as db:
        beat0 = db.get(m.Run, run_id).heartbeat_at
    with jobs._Reporter(run_id, token, service_db) as rep:
        rep.progress("filter", 0.5)
        with session_scope(service_db) as db:
            run = db.get(m.Run, run_id)
            assert (run.stage, run.progress) == ("filter", pytest.approx(0.7))  # (3 + 0.5) / 5
        time.sleep(0.6)
        with session_scope(service_db) as db:
            assert db.get(m.Run, run_id).heartbeat_at > beat0
        with session_scope(service_db) as db:
            db.get(m.Run, run_id).claim_token = "taken-over"
        with pytest.raises(jobs.LostClaim):
            rep.progress("sections", 1.0)


def test_stored_vehicle_is_used_and_its_change_makes_runs_stale(client, service_db, tmp_path):
    h = {"X-API-Key": client.eng_key}
    params = {"base": "narrow-gauge-local", "car_body_mass_kg": 30000.0}
    r = client.post("/api/v1/vehicles", json={"name": "emu-1200", "params": params}, headers=h)
    assert r.status_code == 201, r.text
    assert r.json()["resolved"]["car_body_mass_kg"] == 30000.0
    assert client.post("/api/v1/vehicles", json={"name": "narrow-gauge-local", "params": params},
                       headers=h).status_code == 409
    assert client.post("/api/v1/vehicles", json={"name": "bad", "params": {"base": "narrow-gauge-local", "car_body_mass_kg": -1}}, headers=h).status_code == 422
    names = [v["name"] for v in client.get("/api/v1/vehicles", headers=h).json()]
    assert "emu-1200" in names and "narrow-gauge-local" in names
    run_id = stored_run(service_db, tmp_path, seed=8)
    with session_scope(service_db) as db:
        run = db.get(m.Run, run_id)
        run.metadata_json = {**run.metadata_json, "vehicle": "emu-1200"}
    with session_scope(service_db) as db:
        inputs = jobs.analysis_inputs(db, db.get(m.Run, run_id))
    assert inputs["options"].vehicle == params  # the stored parameters go to the pipeline, not the name
    token = jobs.claim(run_id, url=service_db)
    jobs.write_results(run_id, token, fake_result(), inputs_hash=inputs["inputs_hash"], options=inputs["options"],
                       reference_id=None, started_at=m.utcnow(), trigger="test", url=service_db)
    assert run_id not in stale_runs(service_db)
    client.post("/api/v1/vehicles", json={"name": "emu-1200", "params": {**params, "car_body_mass_kg": 32000.0}}, headers=h)
    assert run_id in stale_runs(service_db)


def test_vehicle_names_are_never_read_as_files(service_db, tmp_path):
    run_id = stored_run(service_db, tmp_path, seed=10)
    with session_scope(service_db) as db:
        run = db.get(m.Run, run_id)
        run.metadata_json = {**run.metadata_json, "vehicle": "/etc/passwd.json"}
    assert jobs.execute(run_id, url=service_db) == "failed"
    with session_scope(service_db) as db:
        assert db.get(m.Run, run_id).error.startswith("unknown vehicle '/etc/passwd.json'")
