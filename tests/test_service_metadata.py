"""Metadata at the door (the one validator + what only the database knows), metadata correction (PATCH),
run deletion, and duplicates with other metadata; on SQLite and PostgreSQL."""

from __future__ import annotations

import hashlib
import json

import pytest
from conftest import make_log, multipart_log
from sqlalchemy import func, select

from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.blobstore import path_for
from trackscope.db.session import session_scope
from trackscope.worker import jobs

LINE = {"code": "M1", "name": "Metadata line",
        "stations": [{"code": "A", "chainage_m": 0.0}, {"code": "B", "chainage_m": 800.0},
                     {"code": "C", "chainage_m": 2000.0}]}


def count(url, model) -> int:
    with session_scope(url) as db:
        return int(db.scalar(select(func.count()).select_from(model)))


@pytest.fixture()
def eng(client):
    """Headers of the engineer API key, with line M1 and a stored vehicle in the database."""
    h = {"X-API-Key": client.eng_key}
    assert client.post("/api/v1/lines", json=LINE, headers=h).status_code == 201
    r = client.post("/api/v1/vehicles", json={"name": "emu-7", "params": {"base": "narrow-gauge-local"}}, headers=h)
    assert r.status_code == 201
    return h


def upload(client, h, metadata, seed, raw_metadata: str | None = None):
    files, form = multipart_log(make_log(12, seed=seed), f"r{seed}.csv", metadata)
    if raw_metadata is not None:
        form = {"metadata": raw_metadata}
    return client.post("/api/v1/runs", files=files, data=form, headers=h)


@pytest.mark.parametrize("meta,expect", [
    ({"line": "NOPE"}, "metadata line 'NOPE' is unknown (lines: M1)"),
    ({"vehicle": "no-such-vehicle"}, "metadata vehicle 'no-such-vehicle' is unknown"),
    ({"vehicle": "/etc/passwd.json"}, "is unknown"),  # never read as a file
    ({"vehicle": {"base": "narrow-gauge-local", "car_body_mass_kg": -1}}, "car_body_mass_kg"),
    ({"vehicle": ["not", "a", "preset"]}, "vehicle must be a name or a parameter object"),
    ({"line": "M1", "from_station": "A", "to_station": "Z"}, "to_station 'Z' is not a station of line 'M1'"),
    ({"from_station": "A"}, "need the line"),
    ({"line": "M1", "direction": "sideways"}, 'direction \'sideways\' must be "up"'),
    ({"line": "M1", "direction": "down", "from_station": "A", "to_station": "C"}, "contradicts A -> C"),
    ({"direction": 5}, "direction 5"),
    ({"started_at": "yesterday"}, "is not an ISO-8601 time"),
    ({"started_at": "2026-12-01T08:15:00"}, "has no UTC offset"),
    ({"started_at": "0001-01-01T00:00:00+09:00"}, "outside the years"),
    ({"started_at": 12345}, "expected ISO-8601 text"),
    ({"train": "x" * 500}, "train is longer than 100"),
    ({"device": {"id": 3}}, "device: expected text"),
    ({"sensor": "phone"}, "sensor must be an object"),
    ({"sensor": {"on": "roof"}}, "sensor.on"),
])
def test_bad_metadata_is_422_with_one_message_and_nothing_stored(client, service_db, eng, meta, expect):
    seed = int(hashlib.sha256(json.dumps(meta).encode()).hexdigest()[:6], 16)
    r = upload(client, eng, meta, seed)
    assert r.status_code == 422, r.text
    assert expect in r.json()["detail"]
    assert count(service_db, m.Run) == 0
    assert not path_for(hashlib.sha256(make_log(12, seed=seed)).hexdigest()).exists()
    assert not any(get_settings().tmp_dir.iterdir())


@pytest.mark.parametrize("raw,expect", [
    ("[" * 200_000 + "]" * 200_000, "nested deeper than 16 levels"),  # would be a RecursionError in json
    ('{"a": ' + "[" * 200_000 + "]" * 200_000 + "}", "nested deeper than"),
    ('{"x": [1, 2', "not valid JSON"),
    ('"just text"', "must be a JSON object"),
])
def test_hostile_metadata_text_is_a_clear_422(client, service_db, eng, raw, expect):
    r = upload(client, eng, None, 901, raw_metadata=raw)
    assert r.status_code == 422, r.text[:300]
    assert expect in r.json()["detail"]
    assert count(service_db, m.Run) == 0


def test_good_metadata_is_stored_with_its_indexed_fields(client, eng):
    meta = {"line": "M1", "direction": "down", "from_station": "C", "to_station": "A", "vehicle": "emu-7",
            "started_at": "2026-12-01T08:15:00Z", "train": "EMU-1", "logger_note": "own key kept"}
    r = upload(client, eng, meta, 902)
    assert r.status_code == 201, r.text
    run = client.get(f"/api/v1/runs/{r.json()['id']}", headers=eng).json()
    assert (run["line"], run["direction"], run["from_station"], run["to_station"]) == ("M1", "down", "C", "A")
    assert run["vehicle"] == "emu-7" and run["device"] == "phone-1"  # the key's device
    assert run["started_at"] == "2026-12-01T08:15:00+00:00"
    assert run["metadata"] == {**meta, "device": "phone-1"}


def test_duplicate_with_other_metadata_says_so_and_changes_nothing(client, service_db, eng):
    first = upload(client, eng, {"train": "EMU-1"}, 903)
    assert first.status_code == 201
    run_id = first.json()["id"]
    again = upload(client, eng, {"train": "EMU-2"}, 903)
    body = again.json()
    assert again.status_code == 200 and body["id"] == run_id and body["duplicate"] is True
    assert body["metadata_differs"] is True and f"PATCH /api/v1/runs/{run_id}" in body["message"]
    assert client.get(f"/api/v1/runs/{run_id}", headers=eng).json()["train"] == "EMU-1"
    same = upload(client, eng, {"train": "EMU-1"}, 903).json()
    assert same["duplicate"] is True and same["metadata_differs"] is False
    no_meta = upload(client, eng, None, 903).json()  # nothing sent: nothing to compare
    assert no_meta["duplicate"] is True and no_meta["metadata_differs"] is False
    assert count(service_db, m.Run) == 1


def _finish(url, run_id) -> None:
    """Stand-in for the worker: mark the run analysed (the result content does not matter here)."""
    with session_scope(url) as db:
        run = db.get(m.Run, run_id)
        run.status = m.DONE


def test_patch_corrects_metadata_revalidates_and_requeues(client, service_db, eng):
    run_id = upload(client, eng, {"train": "EMU-1"}, 904).json()["id"]
    h = {**eng, "Content-Type": "application/json"}
    r = client.patch(f"/api/v1/runs/{run_id}", content=json.dumps({"line": "NOPE"}), headers=h)
    assert r.status_code == 422 and "'NOPE' is unknown" in r.json()["detail"]
    _finish(service_db, run_id)
    patch = {"line": "M1", "direction": "up", "from_station": "A", "to_station": "B", "train": None}
    r = client.patch(f"/api/v1/runs/{run_id}", content=json.dumps(patch), headers=h)
    assert r.status_code == 200, r.text
    run = r.json()
    assert run["status"] == "queued" and run["line"] == "M1" and run["train"] is None
    assert run["metadata"] == {"line": "M1", "direction": "up", "from_station": "A", "to_station": "B",
                               "device": "phone-1"}
    with session_scope(service_db) as db:
        assert db.get(m.Run, run_id).status == m.QUEUED
    # being analysed: refused, nothing changed
    assert jobs.claim(run_id, url=service_db)
    r = client.patch(f"/api/v1/runs/{run_id}", content=json.dumps({"train": "X"}), headers=h)
    assert r.status_code == 409
    assert client.get(f"/api/v1/runs/{run_id}", headers=eng).json()["train"] is None
    for bad in ("[1, 2]", "{not json", "{" * 100 + "}" * 100):
        assert client.patch(f"/api/v1/runs/{run_id}", content=bad, headers=h).status_code == 422, bad
    assert client.patch("/api/v1/runs/424242", content="{}", headers=h).status_code == 404
    view = {"X-API-Key": client.view_key, "Content-Type": "application/json"}
    assert client.patch(f"/api/v1/runs/{run_id}", content="{}", headers=view).status_code == 403


def test_patch_revalidates_the_stored_log_against_the_new_sensor_block(client, service_db, eng):
    run_id = upload(client, eng, {}, 905).json()["id"]
    _finish(service_db, run_id)
    # the test log is an iOS phone lying flat: declaring it upside down contradicts its gravity
    patch = {"sensor": {"axes": {"lateral": "+x", "longitudinal": "+y", "vertical": "-z"}, "acc_convention": "ios"}}
    r = client.patch(f"/api/v1/runs/{run_id}", content=json.dumps(patch),
                     headers={**eng, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert client.get(f"/api/v1/runs/{run_id}", headers=eng).json()["metadata"] == {"device": "phone-1"}


def test_admin_deletes_a_run_with_its_blob_and_results(client, service_db, eng, tmp_path):
    from test_service_results import fake_result, write

    r = upload(client, eng, {"line": "M1"}, 906)
    run_id, sha = r.json()["id"], r.json()["sha256"]
    write(service_db, run_id, fake_result())
    assert path_for(sha).exists() and count(service_db, m.ProfileArray) > 0
    admin = {"X-API-Key": _admin_key(service_db)}
    assert client.delete(f"/api/v1/runs/{run_id}", headers=eng).status_code == 403  # engineers may not
    assert client.delete(f"/api/v1/runs/{run_id}", headers=admin).status_code == 204
    assert client.get(f"/api/v1/runs/{run_id}", headers=eng).status_code == 404
    assert not path_for(sha).exists()
    for model in (m.Run, m.Analysis, m.ProfileArray, m.SectionResultRow, m.ExceedanceRow):
        assert count(service_db, model) == 0, model.__name__
    assert client.delete(f"/api/v1/runs/{run_id}", headers=admin).status_code == 404
    # the same file can be uploaded again afterwards
    assert upload(client, eng, {"line": "M1"}, 906).status_code == 201


def _admin_key(url) -> str:
    from trackscope.auth.accounts import create_api_key

    with session_scope(url) as db:
        return create_api_key(db, "admin-key", "admin")[1]


def test_demo_style_add_run_refuses_bad_metadata_and_removes_the_temp_file(service_db, tmp_path):
    tmp = tmp_path / "up"
    tmp.write_bytes(b"x")
    with session_scope(service_db) as db, pytest.raises(ValueError, match="unknown"):
        repo.add_run(db, tmp_path=tmp, sha256="0" * 64, size_bytes=1, filename="x.csv",
                     metadata={"line": "NOWHERE"}, uploaded_by="test")
    assert not tmp.exists()
