"""Reports, alerts, channels, measure sets and the map geometry through the service (issue 12 phase B).

One simulated run with a 20 mm dip (an urgent 10 m versine) on a three-station line is uploaded over the
HTTP API, analysed by the real worker function (``jobs.execute``: pipeline, result write, report hook), and
read back: the stored PDF with pypdf, the CSV, the alerts at a local webhook receiver and a local SMTP
server, the records, the measure-set channels, a line report, the geometry. On SQLite and PostgreSQL.
"""

from __future__ import annotations

import csv
import io
import json
import time

import numpy as np
import pytest
from alert_receivers import WebhookReceiver, local_smtp
from conftest import multipart_log, password_hash, wipe
from pypdf import PdfReader

DIP_AT_M = 1200.0
LINE = "RPT2"


def _line_definition() -> dict:
    from trackscope.track.tolerances import ILLUSTRATIVE

    return {"format": "trackscope-line-v1", "code": LINE, "name": "Report service line", "max_speed_kmh": 80.0,
            "stations": [{"code": "A", "name": "Alpha", "chainage_m": 0.0, "lat_deg": 35.0, "lon_deg": 135.0},
                         {"code": "B", "name": "Bravo", "chainage_m": 1000.0, "lat_deg": 35.006, "lon_deg": 135.0075},
                         {"code": "C", "name": "Charlie", "chainage_m": 2200.0, "lat_deg": 35.0135,
                          "lon_deg": 135.0165}],
            "tolerances": ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict()}


def _pdf(data: bytes) -> tuple[int, str]:
    reader = PdfReader(io.BytesIO(data))
    return len(reader.pages), "\n".join(p.extract_text() for p in reader.pages)


def _csv_rows(text: str) -> list[dict]:
    return list(csv.DictReader(x for x in text.splitlines() if not x.startswith("#")))


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    from trackscope.track.line import Line
    from trackscope.simulate.line_run import Defect, simulate_line_run

    tmp = tmp_path_factory.mktemp("svc_report")
    log = tmp / "dip_run.csv.gz"
    out = simulate_line_run(log, Line.from_dict(_line_definition()), stops=False, seed=5, fra_class=6,
                            defects=[Defect("dip", DIP_AT_M - 4.0, DIP_AT_M + 4.0, amplitude_mm=-20.0)],
                            metadata={"started_at": "2026-12-01T09:00:00+09:00", "device": "phone-9"})
    return log.read_bytes(), json.loads(out["metadata"].read_text())


@pytest.fixture(scope="module")
def scenario(database_url, log_file):
    """Users and keys, the line with an alert configuration, the uploaded and analysed run."""
    from fastapi.testclient import TestClient

    from trackscope.api.app import create_app
    from trackscope.auth.accounts import create_api_key
    from trackscope.config import reset_settings
    from trackscope.db import models as m
    from trackscope.db.session import session_scope
    from trackscope.worker import jobs

    wipe(database_url)
    hook = WebhookReceiver()
    with local_smtp() as (mailbox, smtp_port), pytest.MonkeyPatch.context() as mp:
        mp.setenv("TRACKSCOPE_DATABASE_URL", database_url)
        mp.setenv("TRACKSCOPE_SMTP_HOST", "127.0.0.1")
        mp.setenv("TRACKSCOPE_SMTP_PORT", str(smtp_port))
        mp.setenv("TRACKSCOPE_PUBLIC_URL", "http://trackscope.example")
        reset_settings()
        with session_scope(database_url) as db:
            db.add(m.User(username="view", password_hash=password_hash("view-pass"), role="viewer"))
            _, admin = create_api_key(db, "admin-key", "admin")
            _, eng = create_api_key(db, "logger", "engineer", device="phone-9")
            _, view = create_api_key(db, "viewer-key", "viewer")
        with TestClient(create_app(database_url)) as client:
            keys = {"admin": {"X-API-Key": admin}, "eng": {"X-API-Key": eng}, "view": {"X-API-Key": view}}
            r = client.post("/api/v1/lines", json=_line_definition(), headers=keys["eng"])
            assert r.status_code == 201, r.text
            r = client.put(f"/api/v1/lines/{LINE}/alerts/config", headers=keys["admin"],
                           json={"webhook_urls": [hook.url], "email_to": ["pway@example.org"],
                                 "section_levels": ["urgent"], "backoff_s": 0.2})
            assert r.status_code == 200, r.text
            data, meta = log_file
            files, form = multipart_log(data, "dip_run.csv.gz", meta)
            r = client.post("/api/v1/runs", files=files, data=form, headers=keys["eng"])
            assert r.status_code == 201, r.text
            run_id = r.json()["id"]
            t0 = time.time()
            assert jobs.execute(run_id, url=database_url) == "done"
            t_done = time.time()
            yield {"client": client, "keys": keys, "run_id": run_id, "hook": hook, "mailbox": mailbox,
                   "url": database_url, "t_analysed": (t0, t_done)}
        reset_settings()
    hook.close()


def test_report_is_stored_after_the_analysis_and_reads_back(scenario):
    c, keys, run_id = scenario["client"], scenario["keys"], scenario["run_id"]
    info = c.get(f"/api/v1/runs/{run_id}/report", headers=keys["view"]).json()
    assert info["trigger"] == "upload" and info["kind"] == "run"  # made by the worker hook, not this request
    assert info["illustrative"] is True and info["measure_set"] == "jp-versine" and info["n_urgent"] >= 1
    exc = c.get(f"/api/v1/runs/{run_id}/exceedances", headers=keys["view"]).json()
    r = c.get(info["pdf_url"], headers=keys["view"])
    assert r.status_code == 200 and r.headers["content-type"] == "application/pdf"
    pages, text = _pdf(r.content)
    assert pages == info["n_pages"] >= 2 and len(r.content) == info["pdf_bytes"]
    assert "ILLUSTRATIVE" in text and "demo-illustrative-10m-versine" in text and f"run {run_id}" in text
    rows = _csv_rows(c.get(info["csv_url"], headers=keys["view"]).text)
    assert len(rows) == info["n_exceptions"]
    # every stored exceedance is a report row (same peak), plus the ride-quality rows
    track_rows = [r for r in rows if r["unit"] == "mm"]
    assert sorted(round(float(r["peak_m"]), 1) for r in track_rows) == sorted(round(e["peak_m"], 1) for e in exc)
    for r in track_rows:
        assert r["location_kmm"] in text
    dip = min(track_rows, key=lambda r: abs(float(r["peak_m"]) - DIP_AT_M))
    assert abs(float(dip["peak_m"]) - DIP_AT_M) < 3.0 and float(dip["peak_value"]) < -15.0
    assert dip["level"] == "urgent" and dip["section"] == "B-C" and dip["nearest_station"].startswith("B Bravo")
    assert float(dip["lat_deg"]) == pytest.approx(35.006 + 0.2 / 1.2 * 0.0075, abs=2e-4)


def test_urgent_exceedance_alerted_by_webhook_and_email_within_10_s(scenario):
    hook, box = scenario["hook"], scenario["mailbox"]
    t0, t_done = scenario["t_analysed"]
    urgent = [b for b in hook.bodies if b["trackscope"]["kind"] == "exceedance"]
    assert urgent, hook.bodies
    fields = urgent[0]["trackscope"]["fields"]
    assert urgent[0]["trackscope"]["level"] == "urgent" and fields["section"] == "B-C"
    assert abs(fields["chainage_m"] - DIP_AT_M) < 3.0 and fields["url"].startswith("http://trackscope.example/runs/")
    assert "URGENT" in urgent[0]["text"] and "ILLUSTRATIVE" in urgent[0]["text"]
    # the section's condition rose from nothing to urgent: one section-condition alert too
    assert [b["trackscope"]["fields"]["section"] for b in hook.bodies
            if b["trackscope"]["kind"] == "section_condition"] == ["B-C"]
    assert any(rcpt == ["pway@example.org"] and "URGENT" in msg for rcpt, msg in box.messages)
    # received between the start of the analysis and the end of the whole job; latency from the records
    assert all(t0 <= t <= t_done for t in hook.wall_times)
    c, keys = scenario["client"], scenario["keys"]
    recs = c.get("/api/v1/alerts", params={"line": LINE}, headers=keys["view"]).json()
    assert recs["total"] == len(hook.bodies) + len(box.messages)
    assert {r["status"] for r in recs["items"]} == {"sent"}
    assert all(r["latency_s"] is not None and r["latency_s"] < 10.0 for r in recs["items"])
    assert all(r["target"].endswith("/...") or r["target"] == "mailto:pway@example.org" for r in recs["items"])


def test_reanalysis_does_not_alert_again_and_rebuilds_the_report(scenario):
    from trackscope.worker import jobs

    c, keys, run_id, hook = scenario["client"], scenario["keys"], scenario["run_id"], scenario["hook"]
    before = len(hook.bodies)
    old = c.get(f"/api/v1/runs/{run_id}/report", headers=keys["view"]).json()
    assert c.post(f"/api/v1/runs/{run_id}/reanalyze", headers=keys["eng"]).status_code == 202
    assert jobs.execute(run_id, trigger="manual", url=scenario["url"]) == "done"
    assert len(hook.bodies) == before  # deduplicated per location and level
    new = c.get(f"/api/v1/runs/{run_id}/report", headers=keys["view"]).json()
    assert new["trigger"] == "manual" and new["created_at"] > old["created_at"]
    assert new["n_exceptions"] == old["n_exceptions"]


def test_channels_of_the_measure_set_and_ride_quality(scenario):
    c, keys, run_id = scenario["client"], scenario["keys"], scenario["run_id"]
    r = c.get(f"/api/v1/runs/{run_id}/channels", params={"from_m": 1100, "to_m": 1300, "max_points": 5000},
              headers=keys["view"])
    assert r.status_code == 200, r.text
    body = r.json()
    cols = {col["column"]: col for col in body["columns"]}
    assert body["measure_set"] == "jp-versine" and not body["downsampled"] and body["n_points"] == 801
    assert set(cols) == {"vertical_versine_mm", "lateral_versine_mm", "ride_vertical_mps2", "ride_lateral_mps2"}
    d = np.array(body["distance_m"])
    v = np.array([np.nan if x is None else x for x in cols["vertical_versine_mm"]["value"]])
    assert abs(d[np.nanargmax(np.abs(v))] - DIP_AT_M) < 3.0 and np.nanmin(v) < -15.0
    assert [lv["value"] for lv in cols["vertical_versine_mm"]["limits"]] == [6.0, 10.0, 15.0]
    ride = np.array([np.nan if x is None else x for x in cols["ride_vertical_mps2"]["value"]])
    assert cols["ride_vertical_mps2"]["unit"] == "m/s^2" and np.isfinite(ride).mean() > 0.9
    assert "UNCONFIRMED" in cols["ride_vertical_mps2"]["note"]
    whole = c.get(f"/api/v1/runs/{run_id}/channels", params={"max_points": 100}, headers=keys["view"]).json()
    assert whole["downsampled"] and len(whole["distance_m"]) <= 100
    # the envelope keeps the dip's peak on the downsampled whole run
    vmin = min(x for x in whole["columns"][0]["min"] if x is not None)
    assert vmin == pytest.approx(np.nanmin(v), abs=0.01)
    assert c.get(f"/api/v1/runs/{run_id}/channels", params={"from_m": 5, "to_m": 1},
                 headers=keys["view"]).status_code == 422
    assert c.get("/api/v1/runs/999999/channels", headers=keys["view"]).status_code == 404


def test_line_report_over_a_period(scenario):
    c, keys, run_id = scenario["client"], scenario["keys"], scenario["run_id"]
    r = c.get(f"/api/v1/lines/{LINE}/report", params={"from": "2026-11-01", "to": "2026-12-31"},
              headers=keys["view"])
    assert r.status_code == 200, r.text
    info = r.json()
    assert info["kind"] == "line" and info["period_from"] == "2026-11-01" and "from=2026-11-01" in info["pdf_url"]
    pages, text = _pdf(c.get(info["pdf_url"], headers=keys["view"]).content)
    assert pages == info["n_pages"] and "2026-11-01 .. 2026-12-31" in text
    assert f"section B-C: run {run_id} 2026-12-01" in text
    rows = _csv_rows(c.get(info["csv_url"], headers=keys["view"]).text)
    run_rows = _csv_rows(c.get(f"/api/v1/runs/{run_id}/report.csv", headers=keys["view"]).text)
    inside = [r for r in run_rows if 0.0 <= float(r["peak_m"]) <= 2200.0]
    assert len(rows) == len(inside) and all(r["source"] == f"run {run_id} 2026-12-01" for r in rows)
    assert c.get(f"/api/v1/lines/{LINE}/report.pdf", params={"from": "2025-01-01", "to": "2025-02-01"},
                 headers=keys["view"]).status_code == 409
    assert c.get(f"/api/v1/lines/{LINE}/report", params={"from": "2026-12-02", "to": "2026-12-01"},
                 headers=keys["view"]).status_code == 422
    assert c.get(f"/api/v1/lines/{LINE}/report", params={"from": "yesterday"}, headers=keys["view"]).status_code == 422
    assert c.get("/api/v1/lines/NOPE/report.csv", headers=keys["view"]).status_code == 404


def test_geometry_for_the_map(scenario):
    c, keys = scenario["client"], scenario["keys"]
    g = c.get(f"/api/v1/lines/{LINE}/geometry", params={"max_points": 200}, headers=keys["view"]).json()
    assert g["source"] == "stations" and g["georeferenced"] and g["tile_url"] is None
    assert g["chainage_m"][0] == 0.0 and g["chainage_m"][-1] == pytest.approx(2200.0)
    assert len(g["chainage_m"]) <= 202
    b = next(s for s in g["stations"] if s["code"] == "B")
    assert (b["lat_deg"], b["lon_deg"]) == (pytest.approx(35.006, abs=1e-6), pytest.approx(135.0075, abs=1e-6))
    # plane coordinates agree with the lat/lon (local east/north of station A, m)
    assert b["y_m"] == pytest.approx(0.006 * 111_000, rel=0.01) and b["x_m"] > 0
    assert c.get("/api/v1/lines/NOPE/geometry", headers=keys["view"]).status_code == 404


def test_schematic_geometry_without_coordinates(scenario):
    c, keys = scenario["client"], scenario["keys"]
    d = {"format": "trackscope-line-v1", "code": "NOCOORD", "name": "no coordinates",
         "stations": [{"code": "X", "chainage_m": 0.0}, {"code": "Y", "chainage_m": 1000.0}],
         "curves": [{"start_m": 300.0, "end_m": 700.0, "radius_m": 400.0}]}
    assert c.post("/api/v1/lines", json=d, headers=keys["eng"]).status_code == 201
    g = c.get("/api/v1/lines/NOCOORD/geometry", headers=keys["view"]).json()
    assert g["source"] == "schematic" and not g["georeferenced"] and g["lat_deg"] is None
    x, y = np.array(g["x_m"]), np.array(g["y_m"])
    heading = np.degrees(np.arctan2(np.diff(x), np.diff(y)))
    # east at the start, turned by the curve's angle (400 m of 1/400 m = 1 rad) at the end
    assert heading[0] == pytest.approx(90.0, abs=0.5)
    assert abs(heading[-1] - heading[0]) == pytest.approx(np.degrees(1.0), abs=1.5)


def test_alert_configuration_is_for_admins_and_validated(scenario):
    c, keys = scenario["client"], scenario["keys"]
    path = f"/api/v1/lines/{LINE}/alerts/config"
    assert c.get(path, headers=keys["view"]).status_code == 403
    assert c.put(path, json={"webhook_urls": []}, headers=keys["eng"]).status_code == 403
    cfg = c.get(path, headers=keys["admin"]).json()
    assert cfg["configured"] and cfg["smtp_configured"] and cfg["config"]["webhook_urls"] == [scenario["hook"].url]
    for bad, word in (({"webhook_urls": ["ftp://x"]}, "http"), ({"email_to": ["a@b, c@d"]}, "one address"),
                      ({"max_attempts": 0}, "max_attempts"), ({"dedup_m": -1}, "dedup_m"),
                      ({"nonsense": 1}, "nonsense"), ({"webhook_urls": "http://x"}, "webhook_urls"),
                      ({"webhook_urls": ["http://x/" + "a" * 600]}, "webhook_urls"),
                      ({"section_levels": [""]}, "section_levels")):
        r = c.put(path, json=bad, headers=keys["admin"])
        assert r.status_code == 422 and word in r.json()["detail"], (bad, r.text)
    assert c.get(path, headers=keys["admin"]).json()["config"] == cfg["config"]  # nothing stored
    assert c.get("/api/v1/lines/NOPE/alerts/config", headers=keys["admin"]).status_code == 404
    assert c.get("/api/v1/alerts", params={"status": "bogus"}, headers=keys["view"]).status_code == 422


def test_test_alert_reaches_the_targets(scenario):
    c, keys, hook = scenario["client"], scenario["keys"], scenario["hook"]
    n = len(hook.bodies)
    r = c.post(f"/api/v1/lines/{LINE}/alerts/test", headers=keys["admin"])
    assert r.status_code == 200, r.text
    assert {x["status"] for x in r.json()} == {"sent"} and len(r.json()) == 2
    assert len(hook.bodies) == n + 1 and hook.bodies[-1]["trackscope"]["kind"] == "test"
    assert c.post(f"/api/v1/lines/{LINE}/alerts/test", headers=keys["eng"]).status_code == 403


def test_measure_set_chosen_per_line(scenario):
    """Switching the line to EN 13848 re-queues its runs; the re-analysis has the EN channels."""
    from trackscope.worker import jobs

    c, keys, run_id = scenario["client"], scenario["keys"], scenario["run_id"]
    path = f"/api/v1/lines/{LINE}/measures"
    cur = c.get(path, headers=keys["view"]).json()
    assert cur["set"] == "jp-versine" and cur["inferred"] and {s["name"] for s in cur["sets"]} == {
        "jp-versine", "en13848", "fra"}
    assert c.put(path, json={"set": "en13848"}, headers=keys["view"]).status_code == 403
    assert c.put(path, json={"set": "uic"}, headers=keys["eng"]).status_code == 422
    r = c.put(path, json={"ride_thresholds": {"levels": "nope"}}, headers=keys["eng"])
    assert r.status_code == 422 and "measures" in r.json()["detail"]
    r = c.put(path, json={"set": "en13848"}, headers=keys["eng"])
    assert r.status_code == 200, r.text
    assert r.json()["set"] == "en13848" and not r.json()["inferred"] and r.json()["requeued"] == [run_id]
    assert c.get(f"/api/v1/lines/{LINE}", headers=keys["view"]).json()["definition"]["measures"] == {"set": "en13848"}
    assert jobs.execute(run_id, trigger="manual", url=scenario["url"]) == "done"
    body = c.get(f"/api/v1/runs/{run_id}/channels", headers=keys["view"]).json()
    assert body["measure_set"] == "en13848"
    assert [col["column"] for col in body["columns"]][:4] == ["vertical_d1_mm", "vertical_d2_mm", "lateral_d1_mm",
                                                               "lateral_d2_mm"]
    assert any("reduced" in (col["note"] or "") for col in body["columns"])
    info = c.get(f"/api/v1/runs/{run_id}/report", headers=keys["view"]).json()
    assert info["measure_set"] == "en13848"
    # back to the inferred set (no "measures" in the definition)
    r = c.put(path, json={"reanalyze": False}, headers=keys["eng"])
    assert r.json()["inferred"] and r.json()["requeued"] == []
    assert "measures" not in c.get(f"/api/v1/lines/{LINE}", headers=keys["view"]).json()["definition"]


def test_report_routes_refuse_unknown_and_unanalysed_runs(scenario, small_log):
    c, keys = scenario["client"], scenario["keys"]
    assert c.get("/api/v1/runs/999999/report.pdf", headers=keys["view"]).status_code == 404
    files, form = multipart_log(small_log, "queued.csv")
    rid = c.post("/api/v1/runs", files=files, data=form, headers=keys["eng"]).json()["id"]
    r = c.get(f"/api/v1/runs/{rid}/report.pdf", headers=keys["view"])
    assert r.status_code == 409 and "no results" in r.json()["detail"]
    assert c.get(f"/api/v1/runs/{scenario['run_id']}/report.pdf").status_code == 401


def test_responses_match_the_documented_schema(scenario):
    """Every JSON body of the issue-12 routes validates against the app's own OpenAPI schema."""
    from test_service_contract import check

    c, keys, run_id = scenario["client"], scenario["keys"], scenario["run_id"]
    spec = c.get("/api/v1/openapi.json", headers=keys["view"]).json()
    for method, path, template, who in [
        ("GET", f"/api/v1/runs/{run_id}/report", "/api/v1/runs/{run_id}/report", "view"),
        ("GET", f"/api/v1/runs/{run_id}/channels?max_points=50", "/api/v1/runs/{run_id}/channels", "view"),
        ("GET", f"/api/v1/runs/{run_id}/channels?from_m=1190&to_m=1210", "/api/v1/runs/{run_id}/channels", "view"),
        ("GET", f"/api/v1/lines/{LINE}/report", "/api/v1/lines/{code}/report", "view"),
        ("GET", f"/api/v1/lines/{LINE}/report?from=2030-01-01", "/api/v1/lines/{code}/report", "view"),  # 409
        ("GET", f"/api/v1/lines/{LINE}/measures", "/api/v1/lines/{code}/measures", "view"),
        ("GET", f"/api/v1/lines/{LINE}/geometry", "/api/v1/lines/{code}/geometry", "view"),
        ("GET", f"/api/v1/lines/{LINE}/alerts/config", "/api/v1/lines/{code}/alerts/config", "admin"),
        ("GET", f"/api/v1/lines/{LINE}/alerts/config", "/api/v1/lines/{code}/alerts/config", "view"),  # 403
        ("GET", f"/api/v1/alerts?line={LINE}", "/api/v1/alerts", "view"),
        ("GET", "/api/v1/runs/424242/report", "/api/v1/runs/{run_id}/report", "view"),  # 404
    ]:
        check(spec, c.request(method, path, headers=keys[who]), method, template)
    cfg = c.get(f"/api/v1/lines/{LINE}/alerts/config", headers=keys["admin"]).json()["config"]
    check(spec, c.put(f"/api/v1/lines/{LINE}/alerts/config", json=cfg, headers=keys["admin"]), "PUT",
          "/api/v1/lines/{code}/alerts/config")
    check(spec, c.put(f"/api/v1/lines/{LINE}/measures", json={"reanalyze": False}, headers=keys["eng"]), "PUT",
          "/api/v1/lines/{code}/measures")


def test_cli_faces(scenario, tmp_path, capsys):
    """`trackscope report stored|measures` and `trackscope alert config|records` on the service database."""
    from trackscope.cli import main as cli_main

    url, run_id = ["--database-url", scenario["url"]], scenario["run_id"]
    assert cli_main(["report", "stored", "run", str(run_id), "--pdf", str(tmp_path / "r.pdf"),
                     "--csv", str(tmp_path / "r.csv"), *url]) == 0
    info = scenario["client"].get(f"/api/v1/runs/{run_id}/report", headers=scenario["keys"]["view"]).json()
    assert _pdf((tmp_path / "r.pdf").read_bytes())[0] == info["n_pages"]
    assert len(_csv_rows((tmp_path / "r.csv").read_text())) == info["n_exceptions"]
    assert cli_main(["report", "stored", "line", LINE, "--from", "2026-12-01", "--csv", str(tmp_path / "l.csv"), *url]) == 0
    assert cli_main(["report", "stored", "line", LINE, "--from", "2031-01-01", "--csv", str(tmp_path / "x.csv"), *url]) == 1
    assert cli_main(["report", "stored", "run", "999999", "--pdf", str(tmp_path / "x.pdf"), *url]) == 1
    capsys.readouterr()
    assert cli_main(["report", "measures", LINE, *url]) == 0
    assert "measure set" in capsys.readouterr().out
    assert cli_main(["alert", "records", "--line", LINE, "--json", *url]) == 0
    recs = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert recs and {r["status"] for r in recs} <= {"sent", "failed"}
    (tmp_path / "bad.json").write_text(json.dumps({"webhook_urls": ["gopher://x"]}))
    assert cli_main(["alert", "config", LINE, "--set", str(tmp_path / "bad.json"), *url]) == 2
    assert "http" in capsys.readouterr().err
    assert cli_main(["alert", "config", LINE, *url]) == 0
    assert json.loads(capsys.readouterr().out)["webhook_urls"] == [scenario["hook"].url]


def test_nightly_refresh_builds_missing_and_stale_reports_only(scenario):
    from trackscope.db import models as m
    from trackscope.db import reporting as db_reporting
    from trackscope.db.session import session_scope
    from trackscope.worker import reporting

    url, run_id = scenario["url"], scenario["run_id"]
    reporting.refresh_reports(url)
    assert reporting.refresh_reports(url) == {"runs": 0, "lines": 0, "failed": 0}  # everything is up to date
    with session_scope(url) as db:
        db.delete(db_reporting.get_report(db, db_reporting.run_report_key(run_id)))
    counts = reporting.refresh_reports(url)
    assert counts["runs"] == 1 and counts["failed"] == 0
    with session_scope(url) as db:
        row = db_reporting.get_report(db, db_reporting.run_report_key(run_id))
        assert row.trigger == "nightly" and row.analysis_id == db.get(m.Run, run_id).current_analysis_id


def test_a_fused_condition_provider_is_used_for_the_line_report(scenario):
    """The hook the fusion feature plugs into: a registered provider's profile replaces the newest-run stitching."""
    from trackscope.api.profiles import profile_frame
    from trackscope.db import models as m
    from trackscope.db import reporting as db_reporting

    c, keys, run_id = scenario["client"], scenario["keys"], scenario["run_id"]

    def provider(db, line, since, until):
        an = db.get(m.Run, run_id).current_analysis
        prof = profile_frame(db, an)[["distance_m", "vertical_mm", "lateral_mm"]]
        return db_reporting.LineCondition(digest=f"fused-{an.id}-{since}", notes=["fused condition of 1 run"],
                                          profile=prof, source_note="fused condition (test provider)")

    db_reporting.LINE_CONDITION_PROVIDERS.append(provider)
    try:
        info = c.get(f"/api/v1/lines/{LINE}/report", params={"from": "2026-12-01"}, headers=keys["view"]).json()
        _pages, text = _pdf(c.get(info["pdf_url"], headers=keys["view"]).content)
        rows = _csv_rows(c.get(info["csv_url"], headers=keys["view"]).text)
    finally:
        db_reporting.LINE_CONDITION_PROVIDERS.remove(provider)
    assert "fused condition (test provider)" in text and "newest run per section" not in text
    # the measures were recomputed on the provided profile: the dip is there, without a run as source
    dip = min(rows, key=lambda r: abs(float(r["peak_m"]) - DIP_AT_M))
    assert abs(float(dip["peak_m"]) - DIP_AT_M) < 3.0 and dip["source"] == ""
    # without the provider the same period is the newest run per section again (rebuilt: another digest)
    again = c.get(f"/api/v1/lines/{LINE}/report.pdf", params={"from": "2026-12-01"}, headers=keys["view"])
    assert "newest run per section" in _pdf(again.content)[1]


def test_period_reports_of_a_line_are_bounded(scenario, monkeypatch):
    """Requests for ever new periods cannot fill the disk: only the newest few are kept, with their files."""
    from sqlalchemy import select

    from trackscope.db import blobstore
    from trackscope.db import models as m
    from trackscope.db.session import session_scope
    from trackscope.worker import reporting

    monkeypatch.setattr(reporting, "MAX_PERIOD_REPORTS", 2)
    c, keys = scenario["client"], scenario["keys"]
    shas = {}
    for day in ("2026-11-20", "2026-11-21", "2026-11-22"):
        assert c.get(f"/api/v1/lines/{LINE}/report", params={"from": day}, headers=keys["view"]).status_code == 200
        with session_scope(scenario["url"]) as db:
            shas[day] = db.scalar(select(m.ReportRow.pdf_sha256).where(m.ReportRow.key == f"line:{LINE}:{day}:"))
    with session_scope(scenario["url"]) as db:
        period_keys = set(db.scalars(select(m.ReportRow.key).where(m.ReportRow.kind == "line",
                                                                   m.ReportRow.key != f"line:{LINE}::")))
    assert period_keys == {f"line:{LINE}:2026-11-21:", f"line:{LINE}:2026-11-22:"}
    assert len(set(shas.values())) == 3  # the period is printed: three different files
    assert not blobstore.path_for(shas["2026-11-20"]).exists()
    assert blobstore.path_for(shas["2026-11-21"]).exists() and blobstore.path_for(shas["2026-11-22"]).exists()


def test_tile_origin_in_the_pages_csp():
    from trackscope.api.routes.geometry import tile_origins

    assert tile_origins(None) == [] and tile_origins("file:///x/{z}.png") == []
    assert tile_origins("http://127.0.0.1:8081/tiles/{z}/{x}/{y}.png") == ["http://127.0.0.1:8081"]
    assert tile_origins("https://{s}.tile.example.org/{z}/{x}/{y}.png") == ["https://*.tile.example.org"]
