"""The fused condition on the pages (issue 9), in headless Chromium against the real server.

A 2.5 km line gets three simulated runs and one bad run (a car far from its preset with a loose,
knocking device). The lines page shows the fused condition by default; the section page draws the
fused profile with its 1-sigma band and the runs contributing, lists the runs with the bad one
flagged (excluded, or down-weighted to a few per cent when its calibration corrected the car) and its
reason, the trend panel, and lets an engineer record and delete a maintenance
event; the run page shows a run's part in the fusion. The single-run view stays below.
"""

from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest

from .conftest import ENGINEER, VIEWER, charts, login, plot_traces, screenshot
from trackscope.bench.fusion import CAR_FIELDS, RunSpec, bench_line, default_specs, simulate_run

LINE = "BENCH"


@pytest.fixture(scope="module")
def fused_line(server, tmp_path_factory):
    """The line with 3 good runs and 1 bad run uploaded and analysed; their run ids."""
    base = tmp_path_factory.mktemp("condition-runs")
    line = bench_line(2500.0)
    status, body = server.request("POST", "/api/v1/lines", line.to_dict())
    assert status == 201, body
    rng = np.random.default_rng(8)
    specs = [RunSpec(f"b{i}", d, v, c, seed=800 + i, car_scale={f: float(1 + rng.uniform(-0.05, 0.05)) for f in CAR_FIELDS})
             for i, (d, v, c) in enumerate((("up", 75.0, "ios"), ("down", 90.0, "android"), ("up", 65.0, "android")))]
    bad = default_specs(1, bad=True)[-1]
    ids = {}
    for k, sp in enumerate(specs + [bad]):
        run = simulate_run(sp, line, base, started_at=f"2026-11-0{k + 1}T08:00:00+09:00")
        meta = json.loads(run["metadata"].read_text())
        r = httpx.post(f"{server.base_url}/api/v1/runs", headers={"X-API-Key": server.api_key}, timeout=60,
                       files={"file": (run["log"].name, run["log"].read_bytes(), "application/octet-stream")},
                       data={"metadata": json.dumps(meta)})
        assert r.status_code == 201, r.text
        ids[sp.name] = r.json()["id"]
    deadline = time.monotonic() + 400
    while True:
        st, cond = server.request("GET", f"/api/v1/lines/{LINE}/condition")
        if st == 200 and cond["available"] and cond["n_runs"] == 4:
            break
        assert time.monotonic() < deadline, f"the fused condition did not appear: {cond}\n{server.log()[-3000:]}"
        time.sleep(1.0)
    return {"ids": ids, "bad": bad.name, "condition": cond}


def test_lines_page_shows_the_fused_condition(page, server, fused_line):
    login(page, server.base_url, VIEWER)
    page.goto(server.base_url + "/")
    block = page.wait_for_selector(f"#condition-sections-{LINE} tbody tr[data-section='A-B']")
    cells = block.query_selector_all("td")
    section = next(x for x in fused_line["condition"]["sections"] if x["code"] == "A-B")
    assert cells[1].inner_text() == str(section["n_runs"])  # median runs per point, as the API says
    assert page.query_selector(f"#condition-csv-{LINE}").get_attribute("href").endswith("/condition/profile.csv")
    flagged = page.wait_for_selector(f"#condition-flagged-{LINE}")
    bad_id = str(fused_line["ids"][fused_line["bad"]])
    bad_row = flagged.query_selector(f"tbody tr[data-run='{bad_id}']")
    assert bad_row.get_attribute("data-status") in ("excluded", "down-weighted")
    assert "stated uncertainty" in bad_row.inner_text() or "gain" in bad_row.inner_text()
    # only the bad run is flagged
    assert len(flagged.query_selector_all("tbody tr")) == 1
    screenshot(page, "condition-lines")


def test_section_page_draws_sigma_band_runs_and_forecast(page, server, fused_line):
    login(page, server.base_url, VIEWER)
    page.goto(f"{server.base_url}/lines/{LINE}/sections/A-B")
    page.wait_for_function("document.getElementById('condition-profile-plot') && "
                           "(document.getElementById('condition-profile-plot').data || []).length > 0")
    names = {t["name"]: t["n"] for t in plot_traces(page, "condition-profile-plot")}
    assert names.get("vertical ±1σ", 0) > 1000 and names.get("lateral ±1σ", 0) > 1000
    assert names.get("vertical fused (mm)", 0) > 1000 and names.get("runs contributing", 0) > 1000
    rows = page.query_selector_all("#condition-runs tbody tr")
    status = {r.get_attribute("data-run"): r.get_attribute("data-status") for r in rows}
    assert len(status) == 4
    bad_id = str(fused_line["ids"][fused_line["bad"]])
    assert status[bad_id] in ("excluded", "down-weighted")
    bad_row = page.query_selector(f"#condition-runs tbody tr[data-run='{bad_id}']").inner_text()
    assert "uncertainty" in bad_row or "gain" in bad_row
    assert sum(1 for v in status.values() if v.startswith("included")) == 3
    assert page.query_selector("#condition-forecast-plot") is not None
    assert page.query_selector("#forecast-text").inner_text().startswith("vertical")
    assert page.query_selector("#condition-repeatability tbody tr") is not None
    # a viewer cannot record maintenance; the single-run view is still on the page below
    assert page.query_selector("#maintenance-form") is None
    page.wait_for_selector("#versine-plot")
    page.wait_for_function("document.getElementById('condition-forecast-plot').classList.contains('js-plotly-plot')")
    fused = {c["id"]: c for c in charts(page) if c["id"].startswith("condition-")}
    assert fused["condition-forecast-plot"]["points"] > 0  # markers with error bars, trend band
    assert not any(c["substituted"] for c in fused.values()), fused  # drawn by the served plotly bundle as asked
    screenshot(page, "condition-section")


def test_engineer_records_and_deletes_a_maintenance_event(page, server, fused_line):
    n_runs = next(x for x in fused_line["condition"]["sections"] if x["code"] == "A-B")["n_runs"]
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/lines/{LINE}/sections/A-B")
    page.wait_for_selector("#maintenance-form")
    page.fill("#mev-date", "2026-12-10")
    page.fill("#mev-kind", "tamping")
    page.click("#mev-add")
    # after the event no run counts in the section: the page re-renders with 0 runs per point
    page.wait_for_function("document.getElementById('condition-facts') && "
                           "document.getElementById('condition-facts').textContent.includes('median 0 runs')")
    page.wait_for_selector("#maintenance-table tbody tr button")
    page.click("#maintenance-table tbody tr button")
    page.wait_for_function("document.getElementById('condition-facts') && "
                           f"document.getElementById('condition-facts').textContent.includes('median {n_runs} runs')")
    st, events = server.request("GET", f"/api/v1/lines/{LINE}/maintenance-events")
    assert st == 200 and events == []


def test_run_page_shows_its_part_in_the_fusion(page, server, fused_line):
    login(page, server.base_url, VIEWER)
    bad_id = fused_line["ids"][fused_line["bad"]]
    page.goto(f"{server.base_url}/runs/{bad_id}")
    row = page.wait_for_selector("#run-condition-decision tbody tr")
    assert row.get_attribute("data-status") in ("excluded", "down-weighted")
    assert "uncertainty" in row.inner_text() or "gain" in row.inner_text()
    good = fused_line["ids"]["b0"]
    page.goto(f"{server.base_url}/runs/{good}")
    row = page.wait_for_selector("#run-condition-decision tbody tr")
    assert row.get_attribute("data-status") in ("included", "included (not checked)", "down-weighted")
