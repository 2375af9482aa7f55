"""Run page: the vehicle-calibration panel (issue 14) in headless Chromium against the real server.

A worn car (secondary dampers -50 %, primary -40 %, secondary springs -20 %) is uploaded with only its
preset named; the page must warn that the data contradict the preset, show fitted against preset
parameters with intervals and the car-body modes with intervals, and let an engineer accept the
vehicle's calibration once it has been pooled.
"""

from __future__ import annotations

import json
import time

import httpx
import pytest

from .conftest import ENGINEER, VIEWER, login, screenshot

pytestmark = pytest.mark.browser

TRAIN = "T-browser-worn"


@pytest.fixture(scope="module")
def worn_run(server, tmp_path_factory):
    from trackscope.estimation import calibration as cal
    from trackscope.estimation.params import load_vehicle
    from trackscope.simulate.run import simulate_run

    v = load_vehicle("narrow-gauge-local")
    for ch in ("vertical", "lateral"):
        v = cal.apply_multipliers(v, {"k_s": 0.8, "c_s": 0.5, "c_p": 0.6}, ch)
    out = tmp_path_factory.mktemp("calib") / "worn.csv"
    r = simulate_run(out, vehicle=v.to_dict(), length_m=1500.0, speed_kmh=90.0, seed=31)
    meta = json.loads(r["metadata"].read_text())
    meta.update({"vehicle": "narrow-gauge-local", "train": TRAIN})
    meta.pop("simulation", None)
    headers = {"X-API-Key": server.api_key}
    resp = httpx.post(f"{server.base_url}/api/v1/runs", headers=headers, timeout=60,
                      files={"file": ("worn.csv", r["log"].read_bytes(), "text/csv")},
                      data={"metadata": json.dumps(meta)})
    assert resp.status_code == 201, resp.text
    run_id = resp.json()["id"]
    deadline = time.monotonic() + 240
    while True:
        st, body = server.request("GET", f"/api/v1/runs/{run_id}")
        if body.get("status") in ("done", "failed"):
            break
        assert time.monotonic() < deadline, f"run not analysed in time:\n{server.log()[-2000:]}"
        time.sleep(1.0)
    assert body["status"] == "done", body
    return run_id


def test_run_page_shows_calibration_against_preset_and_modes(page, server, worn_run):
    login(page, server.base_url, VIEWER)
    page.goto(f"{server.base_url}/runs/{worn_run}")
    page.wait_for_selector("#calibration-params-vertical")
    warning = page.inner_text("#calibration-warning")
    assert "contradict" in warning and "preset" in warning
    for ch in ("vertical", "lateral"):
        rows = page.query_selector_all(f"#calibration-params-{ch} tbody tr")
        keys = [r.get_attribute("data-key") for r in rows]
        assert keys == ["k_s", "c_s", "I_c", "k_p", "c_p"]
        cs = page.inner_text(f"#calibration-params-{ch} tbody tr[data-key='c_s']")
        factor = float(cs.rsplit("×", 1)[1])
        assert 0.35 < factor < 0.65, cs  # worn secondary dampers, found from the run alone
        assert "…" in cs  # an interval
        modes = page.query_selector_all(f"#calibration-modes-{ch} tbody tr")
        assert len(modes) == 2 and all("…" in m.inner_text() for m in modes)
    assert page.query_selector("#calibration-actions") is None  # a viewer cannot decide
    screenshot(page, "run_calibration_viewer")


def test_engineer_accepts_the_vehicle_calibration(page, server, worn_run):
    key = f"train:{TRAIN}"
    st, body = server.request("POST", f"/api/v1/vehicles/{key}/calibration/recalibrate")
    assert st == 200 and body["version"] == 1, body
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/runs/{worn_run}")
    page.wait_for_selector("#calibration-accept")
    assert "version 1 (auto)" in page.inner_text("#calibration-decision")
    page.click("#calibration-accept")
    page.wait_for_function("document.getElementById('calibration-decision') && "
                           "document.getElementById('calibration-decision').textContent.includes('accepted')")
    st, body = server.request("GET", f"/api/v1/vehicles/{key}/calibration")
    assert st == 200 and body["current"]["status"] == "accepted" and body["current"]["decided_by"] == ENGINEER[0]
