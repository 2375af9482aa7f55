"""API fields the dashboard depends on (issue 13): the section history's worst versine per channel, and the
UTC offset a run's start time was recorded in (SQLite + PostgreSQL)."""

from __future__ import annotations

from test_service_results import fake_result, stored_run, write

from trackscope.api.views import utc_offset_text
from trackscope.results import SectionResult


def test_history_worst_versine_is_the_section_maximum_without_exceedances(client, service_db, tmp_path):
    """A section within tolerance has no exceedance, but its largest |versine| is still a number."""
    result = fake_result()
    clean = SectionResult("B-C", "B", "C", 1600.0, 2000.0, covered_m=350.0, fra_class={"vertical": 6, "lateral": 6},
                          max_abs_versine_mm={"vertical": 2.25, "lateral": 3.5}, exceedances=[], worst_level=None)
    result.sections = [result.sections[0], clean]
    run_id = stored_run(service_db, tmp_path, started_at="2026-12-01T08:05:00+09:00")
    write(service_db, run_id, result)
    h = {"X-API-Key": client.view_key}
    hist = client.get("/api/v1/lines/T1/sections/B-C", headers=h).json()["history"]
    assert len(hist) == 1
    assert hist[0]["worst_peak_vertical_mm"] == 2.25 and hist[0]["worst_peak_lateral_mm"] == 3.5
    # The section with an exceedance: the largest |versine| of the channel, and none for a channel
    # whose only "peak" would have come from another quantity.
    hist_ab = client.get("/api/v1/lines/T1/sections/A-B", headers=h).json()["history"]
    assert hist_ab[0]["worst_peak_vertical_mm"] == 12.5 and hist_ab[0]["worst_peak_lateral_mm"] == 0.5
    # The recording's own zone travels with the UTC time.
    assert hist[0]["run_started_at"].startswith("2026-11-30T23:05:00")
    assert hist[0]["run_started_at_utc_offset"] == "+09:00" and hist[0]["run_recorded_at"] == hist[0]["run_started_at"]
    run = client.get(f"/api/v1/runs/{run_id}", headers=h).json()
    assert run["started_at_utc_offset"] == "+09:00" and run["started_at"].startswith("2026-11-30T23:05:00")
    listed = client.get("/api/v1/runs", headers=h).json()["items"][0]
    assert listed["started_at_utc_offset"] == "+09:00"
    latest = client.get("/api/v1/lines", headers=h).json()[0]["sections"][1]["latest"]
    assert latest["run_started_at_utc_offset"] == "+09:00"


def test_utc_offset_text():
    assert utc_offset_text("2026-12-01T08:05:00+09:00") == "+09:00"
    assert utc_offset_text("2026-12-01T08:05:00-03:30") == "-03:30"
    assert utc_offset_text("2026-12-01T08:05:00Z") == "+00:00"
    assert utc_offset_text("2026-12-01T08:05:00") is None  # no zone given: unknown, not UTC
    assert utc_offset_text("yesterday") is None and utc_offset_text(None) is None


def test_run_without_start_time_says_so(client, service_db, tmp_path):
    """No started_at in the metadata: history and latest fall back to the upload time and say so."""
    run_id = stored_run(service_db, tmp_path, seed=5, started_at=None)
    write(service_db, run_id, fake_result())
    h = {"X-API-Key": client.view_key}
    hist = client.get("/api/v1/lines/T1/sections/A-B", headers=h).json()["history"][0]
    assert hist["run_recorded_at"] is None and hist["run_started_at_utc_offset"] is None
    assert hist["run_started_at"] is not None  # the upload time
    latest = client.get("/api/v1/lines", headers=h).json()[0]["sections"][0]["latest"]
    assert latest["run_recorded_at"] is None
