"""Per-vehicle calibration memory and its API (issue 14), on SQLite and PostgreSQL: runs of a worn car
analysed by the real worker code, the nightly re-calibration, re-analysis with the stored calibration
(the stored result changes and the input hash accounts for it), pin / reject / settings, a run of
another car flagged, and the routes' refusals."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from sqlalchemy import select, text

from trackscope.db import calibration as cdb
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import get_engine, session_scope
from trackscope.estimation import calibration as cal
from trackscope.estimation.params import load_vehicle
from trackscope.simulate.run import simulate_run
from trackscope.worker import jobs
from trackscope.worker.nightly import stale_runs

PRESET = "narrow-gauge-local"
TRAIN = "T-worn"
KEY = f"train:{TRAIN}"


def worn():
    v = load_vehicle(PRESET)
    for ch in ("vertical", "lateral"):
        v = cal.apply_multipliers(v, {"k_s": 0.8, "c_s": 0.5, "c_p": 0.6}, ch)
    return v


@pytest.fixture(scope="session")
def sim_logs(tmp_path_factory):
    """Three simulated 1.2 km runs: two of the worn car, one of a car that matches the preset."""
    d = tmp_path_factory.mktemp("calib-logs")
    out = []
    for i, veh in enumerate((worn(), worn(), load_vehicle(PRESET))):
        r = simulate_run(d / f"run{i}.csv", vehicle=veh.to_dict(), length_m=1200.0, speed_kmh=90.0, seed=20 + i)
        out.append(r["log"].read_bytes())
    return out


def _wipe_calibration(url):
    with get_engine(url).begin() as c:
        for t in ("run_calibrations", "vehicle_calibrations", "calibration_settings"):
            c.execute(text(f"DELETE FROM {t}"))


def _store(url, tmp_path, data: bytes, name: str) -> int:
    tmp = tmp_path / name
    tmp.write_bytes(data)
    with session_scope(url) as db:
        run, dup = repo.add_run(db, tmp_path=tmp, sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
                                filename=name, metadata={"vehicle": PRESET, "train": TRAIN, "device": "phone-1"},
                                uploaded_by="test")
        assert not dup
        return run.id


def _current(url, run_id):
    with session_scope(url) as db:
        run = db.get(m.Run, run_id)
        an = db.get(m.Analysis, run.current_analysis_id)
        vert = [a for a in an.arrays if a.name == "vertical_mm"][0]
        return {"hash": an.inputs_hash, "calibration": an.summary.get("calibration"),
                "parameters": an.parameters, "vertical": np.frombuffer(vert.data, dtype="<f4").copy(),
                "warnings": list(an.warnings)}


@pytest.fixture()
def analysed(service_db, sim_logs, tmp_path):
    """Two worn-car runs stored and analysed by the worker code (calibration on by default)."""
    _wipe_calibration(service_db)
    ids = [_store(service_db, tmp_path, sim_logs[i], f"run{i}.csv") for i in (0, 1)]
    for rid in ids:
        assert jobs.execute(rid, url=service_db) == m.DONE
    return ids


def test_reanalysis_with_a_stored_calibration_changes_the_result_and_the_hash(service_db, analysed):
    url = service_db
    first = {rid: _current(url, rid) for rid in analysed}
    for rid in analysed:
        c = first[rid]["calibration"]
        assert c["mode"] == "preset" and set(c["used_channels"]) == {"vertical", "lateral"}
        assert any(w.startswith("calibration:") for w in first[rid]["warnings"])
    with session_scope(url) as db:
        rows = list(db.scalars(select(cdb.RunCalibration).order_by(cdb.RunCalibration.run_id)))
        assert [r.run_id for r in rows] == analysed and all(r.vehicle_key == KEY for r in rows)
        assert all(set(r.estimates) == {"vertical", "lateral"} for r in rows)
    assert stale_runs(url) == []  # nothing changed yet
    # the nightly step: new runs of the vehicle -> version 1, pooled over both
    assert cdb.recalibrate_all(url) == [(KEY, 1)]
    assert cdb.recalibrate_all(url) == []  # no new runs: no new version
    with session_scope(url) as db:
        v1 = cdb.current_version(db, KEY)
        assert v1.status == "auto" and v1.n_runs == 2 and v1.record["run_ids"] == analysed
        assert set(v1.record["used_channels"]) == {"vertical", "lateral"}
    # the stored calibration is an input of the analyses: both runs are stale now
    assert stale_runs(url) == analysed
    with session_scope(url) as db:
        inputs = jobs.analysis_inputs(db, db.get(m.Run, analysed[0]))
    assert inputs["options"].calibration["mode"] == "prior" and inputs["options"].calibration["version"] == 1
    assert inputs["inputs_hash"] != first[analysed[0]]["hash"]
    # re-analysis with the stored calibration as the prior changes the stored result
    for rid in analysed:
        assert jobs.execute(rid, allow_from=(m.DONE,), trigger="nightly", url=url) == m.DONE
    second = {rid: _current(url, rid) for rid in analysed}
    for rid in analysed:
        assert second[rid]["calibration"]["mode"] == "prior"
        assert second[rid]["parameters"]["calibration"]["version"] == 1
        a, b = first[rid]["vertical"], second[rid]["vertical"]
        ok = np.isfinite(a) & np.isfinite(b)
        assert ok.sum() > 1000 and np.max(np.abs(a[ok] - b[ok])) > 1e-3  # mm
    assert stale_runs(url) == []  # re-analysed runs are not "new runs": the job settles
    assert cdb.recalibrate_all(url) == []

    # pinning: analyses use the pinned vehicle as it is -> inputs change again
    with session_scope(url) as db:
        cdb.decide(db, KEY, "pin", "eng")
    assert stale_runs(url) == analysed
    jobs.execute(analysed[0], allow_from=(m.DONE,), url=url)
    pinned = _current(url, analysed[0])
    assert pinned["calibration"]["mode"] == "pinned" and pinned["hash"] != second[analysed[0]]["hash"]
    # calibration switched off for the vehicle: another input change
    with session_scope(url) as db:
        cdb.set_enabled(db, "vehicle", KEY, False, "eng")
        opts = jobs.analysis_inputs(db, db.get(m.Run, analysed[0]))["options"]
    assert opts.calibrate is False and opts.calibration is None
    assert analysed[0] in stale_runs(url)


def test_a_run_of_another_car_is_flagged_and_left_out(service_db, analysed, sim_logs, tmp_path):
    url = service_db
    cdb.recalibrate_all(url)
    other = _store(url, tmp_path, sim_logs[2], "other.csv")  # the preset car, same train metadata
    assert jobs.execute(other, url=url) == m.DONE
    with session_scope(url) as db:
        rc = db.scalar(select(cdb.RunCalibration).where(cdb.RunCalibration.run_id == other))
        assert rc.contradicts, rc.consistency
        assert any(v["contradicts"] for v in rc.consistency.values())
        mine = db.scalar(select(cdb.RunCalibration).where(cdb.RunCalibration.run_id == analysed[0]))
        assert not mine.contradicts
    # the next version pools only the consistent runs
    assert cdb.recalibrate_all(url) == []  # the flagged run is not pooled: no new runs for a new version
    with session_scope(url) as db:
        v = cdb.current_version(db, KEY)
        assert other not in v.record["run_ids"]


def test_calibration_routes(client, service_db, analysed):
    url = service_db
    cdb.recalibrate_all(url)
    eng = {"X-API-Key": client.eng_key}
    view = {"X-API-Key": client.view_key}
    r = client.get(f"/api/v1/vehicles/{KEY}/calibration", headers=view)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["vehicle_id"] == KEY and body["enabled"] is True
    cur = body["current"]
    assert cur["version"] == 1 and cur["status"] == "auto" and cur["run_ids"] == analysed
    vert = cur["calibration"]["channels"]["vertical"]
    labels = {p["key"]: p for p in vert["parameters"]}
    assert labels["c_s"]["fitted"] < labels["c_s"]["preset"]  # worn secondary dampers
    assert {m_["mode"] for m_ in vert["modes"]} == {"bounce", "pitch"}
    assert all(len(m_["frequency_interval95_hz"]) == 2 for m_ in vert["modes"])
    assert [x["run_id"] for x in body["runs"]] == analysed
    # the run page's view
    r = client.get(f"/api/v1/runs/{analysed[0]}/calibration", headers=view)
    assert r.status_code == 200 and r.json()["vehicle_id"] == KEY and r.json()["analysis"]["used"] is True
    # decisions: viewers may not, engineers may
    assert client.post(f"/api/v1/vehicles/{KEY}/calibration/pin", headers=view).status_code == 403
    r = client.post(f"/api/v1/vehicles/{KEY}/calibration/accept", headers=eng, json={"note": "checked"})
    assert r.status_code == 200 and r.json()["status"] == "accepted" and r.json()["decided_by"]
    r = client.post(f"/api/v1/vehicles/{KEY}/calibration/reject", headers=eng, json={"version": 7})
    assert r.status_code == 404
    assert client.post(f"/api/v1/vehicles/{KEY}/calibration/explode", headers=eng).status_code == 422
    r = client.put(f"/api/v1/vehicles/{KEY}/calibration/setting", headers=eng, json={"enabled": False})
    assert r.status_code == 200 and r.json()["enabled"] is False
    assert client.get(f"/api/v1/vehicles/{KEY}/calibration", headers=view).json()["enabled"] is False
    # refusals: bad id, unknown vehicle, unknown line, bad body; nothing stored
    assert client.get("/api/v1/vehicles/bad%20id/calibration", headers=view).status_code == 422
    assert client.get("/api/v1/vehicles/train:nobody/calibration", headers=view).status_code == 404
    assert client.put("/api/v1/lines/NOPE/calibration/setting", headers=eng, json={"enabled": False}).status_code == 404
    assert client.put(f"/api/v1/vehicles/{KEY}/calibration/setting", headers=eng,
                      json={"enabled": "maybe", "x": 1}).status_code == 422
    assert client.get("/api/v1/runs/999999/calibration", headers=view).status_code == 404
    with session_scope(url) as db:
        assert db.scalar(select(cdb.CalibrationSetting).where(cdb.CalibrationSetting.scope == "line")) is None


def test_vehicle_key_from_metadata():
    run = m.Run(metadata_json={"train": "EMU 12/3"})
    assert cdb.vehicle_key(run) == "train:EMU_12_3"
    run = m.Run(metadata_json={"device": "phone-7", "vehicle": "standard-gauge-set2"})
    assert cdb.vehicle_key(run) == "device:phone-7+vehicle:standard-gauge-set2"
    assert cdb.vehicle_key(m.Run(metadata_json={})) is None
    json.dumps(cdb.vehicle_key(run))


def test_a_reference_based_calibration_is_the_vehicles_prior(client, service_db, analysed):
    """A `trackscope calibrate --reference` record stored for the vehicle becomes an accepted version; the
    analyses and the next pooled version use it as their prior (counted once)."""
    url = service_db
    keys = list(cal.DEFAULT_KEYS)
    worn_mult = {"k_s": 0.8, "c_s": 0.5, "I_c": 1.0, "k_p": 1.0, "c_p": 0.6}
    prior = {ch: cal.Prior(tuple(keys), np.log([worn_mult[k] for k in keys]), np.eye(5) * 0.02 ** 2,
                           "reference").to_dict() for ch in ("vertical", "lateral")}
    record = {"kind": "trackscope-calibration", "source": "reference", "preset": PRESET,
              "calibration": {"source": "reference", "n_runs": 1, "used_channels": ["vertical", "lateral"]},
              "priors": prior}
    eng = {"X-API-Key": client.eng_key}
    r = client.post(f"/api/v1/vehicles/{KEY}/calibration/reference", headers=eng, json=record)
    assert r.status_code == 201, r.text
    assert r.json()["status"] == "accepted" and r.json()["source"] == "reference" and r.json()["version"] == 1
    with session_scope(url) as db:
        opts = jobs.analysis_inputs(db, db.get(m.Run, analysed[0]))["options"]
    assert opts.calibration["mode"] == "prior" and opts.calibration["version"] == 1
    # the run's own data are not in it; the reference is (no runs pooled yet)
    pv = cal.Prior.from_dict(opts.calibration["priors"]["vertical"])
    assert np.allclose(pv.mean, np.log([worn_mult[k] for k in keys]))
    # the next version pools the runs with the reference as the prior: tighter than the reference alone
    assert cdb.recalibrate_all(url) == [(KEY, 2)]
    with session_scope(url) as db:
        opts2 = jobs.analysis_inputs(db, db.get(m.Run, analysed[0]))["options"]
    p2 = cal.Prior.from_dict(opts2.calibration["priors"]["vertical"])
    i = keys.index("c_s")
    assert p2.cov[i, i] < pv.cov[i, i] and abs(p2.mean[i] - math.log(0.5)) < 0.03
    bad = dict(record, source="pooled")
    assert client.post(f"/api/v1/vehicles/{KEY}/calibration/reference", headers=eng, json=bad).status_code == 422
    bad = dict(record, priors={"vertical": {"keys": ["k_s"], "mean": [0.0], "cov": [[-1.0]]}})
    assert client.post(f"/api/v1/vehicles/{KEY}/calibration/reference", headers=eng, json=bad).status_code == 422
