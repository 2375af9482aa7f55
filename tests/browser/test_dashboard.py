"""End-to-end tests of the dashboard in headless Chromium against the real server.

The scenario (tests/browser/scenario.py): a 1.5 km test line with a recording-car reference and two
simulated runs over its smooth track with a vertical dip at 450 m (section S1-S2 exceeds the levels,
S2-S3 stays within them): an older one uploaded through the API and a newer one uploaded through the
upload page; a run on no line and a run whose analysis fails. The browser's zone is Europe/Berlin,
the runs are recorded at +09:00. The tests read the pages the way an engineer would and check what
is shown: texts, units, zones, visibility, and that labels do not overlap (bounding boxes).
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

import pytest

from . import scenario
from .conftest import (BROWSER_ZONE, ENGINEER, VIEWER, axe_violations, charts, login, overlap, plot_traces, rects,
                       screenshot)
from .scenario import DEFECT_AT_M, HOSTILE_TRAIN, LINE_CODE

pytestmark = pytest.mark.browser

PROFILE_COLUMNS = ["distance_m", "speed_kmh", "vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm"]
EXCEEDANCE_COLUMNS = ["channel", "kind", "level", "threshold_mm", "start_m", "end_m", "peak_m", "peak_mm", "length_m",
                      "section"]
CHAINAGE_RE = re.compile(r"^−?\d+\+\d{3}\.\d$")
STAGES = ["parse", "orient", "distance", "filter", "sections"]


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def line(server, tmp_path_factory):
    """The test line, its recording-car reference, and an older run (day 0) uploaded with the API key."""
    return scenario.setup_line(server, tmp_path_factory.mktemp("line"))


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory, line):
    return scenario.simulate_new_run(tmp_path_factory.mktemp("sim"), line["line"])


@pytest.fixture(scope="module")
def other_runs(server, tmp_path_factory, line):
    """A run on no line and a run whose analysis fails, both finished."""
    work = tmp_path_factory.mktemp("other")
    unplaced = scenario.upload_unplaced_run(server, work)
    failed = scenario.upload_failing_run(server, work)
    assert scenario.wait_for(server, unplaced)["status"] == "done"
    assert scenario.wait_for(server, failed)["status"] == "failed"
    scenario.wait_for(server, line["old_run_id"])
    return {"unplaced": unplaced, "failed": failed, "unplaced_log": sorted(work.glob("no_line_*.csv"))[0]}


@pytest.fixture(scope="module")
def bad_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad") / "time_goes_back.csv"
    path.write_text("time_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_rps,gyro_y_rps,gyro_z_rps\n"
                    + "".join(f"{t:.2f},0,0,-1,0,0,0\n" for t in (0.0, 0.01, 0.02, 0.015, 0.03)))
    return path


RECORD_LABELS = """() => {
    window.__seen = {transfer: [], analysis: [], stages: []};
    for (const k of ['transfer', 'analysis']) {
      const node = document.getElementById(k + '-label');
      new MutationObserver(() => window.__seen[k].push(node.textContent))
        .observe(node, {childList: true, characterData: true, subtree: true});
    }
    const box = document.getElementById('analysis-stages');
    new MutationObserver(() => window.__seen.stages.push(
        [...box.querySelectorAll('li')].map((li) => li.dataset.stage + ':' + li.dataset.state).join(' ')))
      .observe(box, {childList: true, subtree: true});
}"""


@pytest.fixture(scope="module")
def uploaded_run(browser_context, server, sim_run, other_runs):
    """Upload the newer simulated run through the upload page and watch it to the end.

    The start time is typed as the local time of the recording with its zone (+09:00), which is not
    the browser's. Returns the run id and what the page showed on the way.
    """
    page = browser_context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        login(page, server.base_url, ENGINEER)
        page.goto(server.base_url + "/upload")
        page.wait_for_selector("#upload-form")
        page.set_input_files("#file-input", str(sim_run["log"]))
        page.select_option("#meta-vehicle", "narrow-gauge-local")
        page.select_option("#meta-acc-convention", "ios")
        page.select_option("#meta-line", LINE_CODE)
        page.select_option("#meta-direction", "up")
        page.select_option("#meta-from", "S1")
        page.select_option("#meta-to", "S3")
        page.fill("#meta-started", "2026-12-10T08:15:00")
        page.select_option("#meta-utc-offset", "540")
        page.fill("#meta-device", "phone-07")
        page.fill("#meta-train", HOSTILE_TRAIN)
        page.evaluate(RECORD_LABELS)
        page.click("#upload-submit")
        page.wait_for_selector("#upload-done, #upload-error, #analysis-failed, #watch-error", timeout=150_000)
        seen = page.evaluate("window.__seen")
        done_text = page.inner_text("#upload-result")
        assert page.query_selector("#upload-done"), f"upload did not finish: {done_text}\n{server.log()[-3000:]}"
        run_id = int(page.get_attribute("#open-run", "href").rsplit("/", 1)[1])
        bars = page.evaluate("""() => ['transfer-bar', 'analysis-bar'].map((id) => { const b = document.getElementById(id);
            return {role: b.getAttribute('role'), now: b.getAttribute('aria-valuenow'), label: b.getAttribute('aria-label'),
                    text: b.getAttribute('aria-valuetext'), width: b.firstChild.style.width}; })""")
        final_stages = page.evaluate("""() => [...document.querySelectorAll('#analysis-stages li')]
            .map((li) => ({stage: li.dataset.stage, state: li.dataset.state, text: li.innerText}))""")
        screenshot(page, "upload_done")
    finally:
        page.close()
    assert not errors, errors
    return {"id": run_id, "seen": seen, "bars": bars, "stages": final_stages, "done_text": done_text}


def ready(page, path: str, base: str) -> None:
    page.goto(base + path)
    page.wait_for_function("document.body.dataset.ready === '1'", timeout=60_000)


def annotations(page, plot_id: str) -> list[dict]:
    """Boxes of the annotation texts of a chart (without their leader lines)."""
    return rects(page, f"#{plot_id} g.annotation text")


def subplot_areas(page, plot_id: str) -> list[dict]:
    return rects(page, f"#{plot_id} .nsewdrag")


# ------------------------------------------------------------------------------------------ login, upload
def test_login_redirect_and_wrong_password(page, server):
    page.context.clear_cookies()
    page.goto(server.base_url + "/runs")
    assert "/login?next=" in page.url
    page.fill("#username", ENGINEER[0])
    page.fill("#password", "not-the-password")
    page.click("#login-submit")
    page.wait_for_selector("#login-error .message")
    text = page.inner_text("#login-error")
    assert "Wrong user name or password" in text and "try again" in text  # what happened, what to do
    screenshot(page, "login_failed")
    page.fill("#password", ENGINEER[1])
    page.click("#login-submit")
    page.wait_for_url(server.base_url + "/runs")  # back to where the user wanted to go
    assert page.inner_text("#current-role") == "engineer"


def test_upload_shows_transfer_and_every_analysis_stage(uploaded_run):
    seen = uploaded_run["seen"]
    transfer, analysis = uploaded_run["bars"]
    # Both bars are progress bars for assistive technology, named, at 100 % with a value text.
    for bar, name in ((transfer, "file transfer"), (analysis, "analysis")):
        assert bar["role"] == "progressbar" and bar["label"] == name and bar["now"] == "100" and bar["width"] == "100%"
    assert transfer["text"] == "transferred" and analysis["text"] == "done"
    assert any("transferred" in s for s in seen["transfer"]), seen["transfer"]
    assert seen["analysis"][-1].startswith("done"), seen["analysis"]
    # Every stage is shown as passed at the end, with its time, even when the analysis passed stages
    # between two polls; the list was drawn while the run waited or ran.
    states = {s["stage"]: s["state"] for s in uploaded_run["stages"]}
    assert [s["stage"] for s in uploaded_run["stages"]] == ["queued", *STAGES, "done"]
    assert set(states.values()) == {"passed"}, states
    for s in uploaded_run["stages"]:
        if s["stage"] in STAGES:
            assert re.search(r"\d+(\.\d)?\s+s", s["text"]), s  # the stage's own time
    assert any("queued:current" in s or "current" in s for s in seen["stages"]), seen["stages"][:3]
    assert re.match(r"Analysis finished in \d+(\.\d)?\s+s\. Open run #\d+", uploaded_run["done_text"]), uploaded_run["done_text"]


def test_error_after_the_upload_is_not_an_upload_failure(page, server, other_runs, tmp_path):
    """Polling the analysis retries transient errors with a notice; a lasting error says the file is stored."""
    login(page, server.base_url, ENGINEER)
    copy = tmp_path / "watch_errors.csv"
    copy.write_text("# copy for the polling test\n" + other_runs["unplaced_log"].read_text())
    calls = {"n": 0}

    def flaky(route, request):
        if request.method != "GET" or not re.search(r"/api/v1/runs/\d+$", request.url):
            return route.continue_()
        calls["n"] += 1
        if calls["n"] <= 2:
            return route.fulfill(status=503, content_type="application/json", body='{"detail": "service restarting"}')
        return route.fulfill(status=404, content_type="application/json", body='{"detail": "run not found"}')

    page.route(re.compile(r"/api/v1/runs/\d+$"), flaky)
    page.goto(server.base_url + "/upload")
    page.wait_for_selector("#upload-form")
    page.set_input_files("#file-input", str(copy))
    page.evaluate("""() => { window.__notices = [];
        new MutationObserver(() => window.__notices.push(document.querySelector('.notices').innerText))
          .observe(document.querySelector('.notices'), {childList: true, subtree: true, characterData: true}); }""")
    page.click("#upload-submit")
    page.wait_for_selector("#watch-error", timeout=60_000)
    notices = page.evaluate("window.__notices")
    assert any("Lost contact with the analysis of run" in n and "Trying again in" in n for n in notices), notices
    # The retries waited longer each time (backoff): "attempt 2" then "attempt 3".
    assert any("attempt 2" in n for n in notices) and any("attempt 3" in n for n in notices), notices
    result = page.inner_text("#upload-result")
    assert "Upload failed" not in result and page.query_selector("#upload-error") is None
    assert "uploaded as run #" in result and "goes on" in result, result
    assert page.inner_text("#transfer-label") == "transferred"
    assert calls["n"] == 3


def test_upload_page_says_when_vehicles_or_lines_cannot_be_loaded(page, server):
    login(page, server.base_url, ENGINEER)
    page.route(re.compile(r"/api/v1/vehicles$"),
               lambda r: r.fulfill(status=500, content_type="application/json", body='{"detail": "boom"}'))
    page.route(re.compile(r"/api/v1/lines$"),
               lambda r: r.fulfill(status=503, content_type="application/json", body='{"detail": "db down"}'))
    page.goto(server.base_url + "/upload")
    page.wait_for_selector("#upload-form")
    text = page.inner_text(".notices")
    assert "vehicle presets could not be loaded" in text and "boom" in text and "default vehicle" in text
    assert "list of lines could not be loaded" in text and "db down" in text and "without a line" in text
    # Plotly is not loaded on a page that draws no chart.
    assert page.evaluate("typeof window.Plotly") == "undefined"


def test_rejected_file_shows_the_validator_message(page, server, bad_log):
    login(page, server.base_url, ENGINEER)
    status, before = server.request("GET", "/api/v1/runs?limit=1")
    page.goto(server.base_url + "/upload")
    page.wait_for_selector("#upload-form")
    # Drag and drop this time (the good run used the file picker).
    dt = page.evaluate_handle("""(text) => { const dt = new DataTransfer();
        dt.items.add(new File([text], 'time_goes_back.csv', {type: 'text/csv'})); return dt; }""", bad_log.read_text())
    page.dispatch_event("#dropzone", "drop", {"dataTransfer": dt})
    assert "time_goes_back.csv" in page.inner_text("#file-name")
    page.click("#upload-submit")
    page.wait_for_selector("#upload-error")
    text = page.inner_text("#upload-error")
    assert "rejected" in text and "time_s decreases" in text and "upload it again" in text, text
    status, after = server.request("GET", "/api/v1/runs?limit=1")
    assert after["total"] == before["total"]  # nothing stored
    screenshot(page, "upload_rejected")


# ------------------------------------------------------------------------------------------ runs list
def test_runs_list_times_errors_filters_and_pager(page, server, uploaded_run, other_runs):
    login(page, server.base_url, ENGINEER)
    requests: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    ready(page, "/runs", server.base_url)
    row = page.wait_for_selector(f"#runs-table tr[data-run='{uploaded_run['id']}']")
    assert row.get_attribute("data-status") == "done" and "done" in row.inner_text()
    # The train name was sent as HTML: it must appear as text, not as markup.
    assert HOSTILE_TRAIN in row.inner_text()
    assert row.query_selector("img") is None and page.evaluate("window.__xss") is None
    # Recorded in the recording's zone, uploaded in the browser's; neither breaks inside date or time.
    text = row.inner_text()
    assert "2026-12-10 08:15" in text and "UTC+09:00" in text and "UTC+01:00" in text, text
    for r in rects(page, f"#runs-table tr[data-run='{uploaded_run['id']}'] .ts-dt, #runs-table .filename"):
        assert r["h"] < 24, r  # one line
    # A failed run: the analyser's message under the row, across the table.
    err = page.wait_for_selector(f"#runs-table tr[data-error-of='{other_runs['failed']}']")
    assert "Analysis failed" in err.inner_text() and scenario.FAILURE_TEXT in err.inner_text()
    # The pager: text and buttons side by side, not overlapping.
    assert re.match(r"runs 1–\d+ of \d+", page.inner_text("#pager-text"))
    b = {k: rects(page, f"#{k}")[0] for k in ("page-newer", "pager-text", "page-older")}
    assert not overlap(b["page-newer"], b["pager-text"]) and not overlap(b["pager-text"], b["page-older"])
    assert b["pager-text"]["x"] - b["page-newer"]["right"] >= 6 and b["page-older"]["x"] - b["pager-text"]["right"] >= 6
    assert not any("plotly" in u for u in requests)  # no chart on this page: no plotly.js
    screenshot(page, "runs")
    # Filters: line and status, the address keeps them, an empty result says so and offers a way out.
    page.select_option("#filter-line", LINE_CODE)
    page.wait_for_function("location.search.includes('line=BT1')")
    page.wait_for_function(f"""() => [...document.querySelectorAll('#runs-table tr[data-run]')].every(
        (tr) => tr.innerText.includes('{LINE_CODE}'))""")
    assert f"on line {LINE_CODE}" in page.inner_text("#runs-total")
    page.select_option("#filter-status", "failed")
    page.wait_for_selector("#clear-filters")
    assert f"No runs on line {LINE_CODE} with status failed" in page.inner_text("#runs-table")
    page.click("#clear-filters")
    page.wait_for_selector(f"#runs-table tr[data-run='{other_runs['failed']}']")


def test_runs_list_polling_survives_transient_errors(page, server, uploaded_run):
    """While a run is running the list polls; a 503 shows a notice and a later try clears it."""
    login(page, server.base_url, ENGINEER)
    calls = {"n": 0}

    def handler(route, request):
        if "/api/v1/runs?" not in request.url:
            return route.continue_()
        calls["n"] += 1
        if calls["n"] in (2, 3):
            return route.fulfill(status=503, content_type="application/json", body='{"detail": "busy"}')
        resp = route.fetch()
        body = resp.json()
        if calls["n"] == 1:  # pretend the newest run is still running, so that the page polls
            body["items"][0].update(status="running", stage="filter", progress=0.5)
        return route.fulfill(response=resp, json=body)

    page.route(re.compile(r"/api/v1/runs\?"), handler)
    ready(page, "/runs", server.base_url)
    assert "filtering" in page.inner_text("#runs-table")
    page.wait_for_selector(".notices .message.warn")
    notice = page.inner_text(".notices")
    assert "Lost contact with the list of runs" in notice and "busy" in notice and "Trying again" in notice
    page.wait_for_function("!document.querySelector('.notices .message')", timeout=20_000)
    assert calls["n"] >= 4
    assert "filtering" not in page.inner_text("#runs-table")


def test_runs_page_says_when_lines_cannot_be_loaded(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    page.route(re.compile(r"/api/v1/lines$"),
               lambda r: r.fulfill(status=500, content_type="application/json", body='{"detail": "x"}'))
    ready(page, f"/runs?line={LINE_CODE}", server.base_url)
    assert "list of lines could not be loaded" in page.inner_text(".notices")
    assert page.eval_on_selector("#filter-line", "s => s.value") == LINE_CODE  # the filter in the address still works


# ------------------------------------------------------------------------------------------ run pages
def test_run_page_on_a_line(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    ready(page, f"/runs/{uploaded_run['id']}", server.base_url)
    page.wait_for_selector("#versine-plot .main-svg")
    page.wait_for_selector("#psd-plot .main-svg")
    page.wait_for_selector("#profile-plot .main-svg")
    versine = plot_traces(page, "versine-plot")
    runs = {t["channel"]: t["n"] for t in versine if t["role"] == "run"}
    assert set(runs) == {"vertical", "lateral"} and min(runs.values()) > 500, runs
    assert any(t["role"] == "speed" and t["n"] > 500 for t in plot_traces(page, "profile-plot"))
    assert {t["channel"] for t in versine if t["role"] == "reference"} == {"vertical", "lateral"}
    # Times: recorded in the recording's zone, uploaded in the browser's.
    facts = page.inner_text("#run-facts")
    assert re.search(r"RECORDED\s+2026-12-10 08:15 UTC\+09:00", facts, re.I), facts
    assert re.search(r"UPLOADED\s+\d{4}-\d\d-\d\d \d\d:\d\d UTC\+01:00", facts, re.I), facts
    assert BROWSER_ZONE in page.inner_text("#time-zones")
    # The analysis summary is labelled, with units; the header's length is the summary's.
    summary = page.inner_text("#run-summary")
    assert not re.search(r"\b[a-z]+_[a-z_]+\b", summary.split("All analysis details")[0]), summary  # no raw keys
    m_head = re.search(r"(\d+\.\d\d)\s+km first to last result · (\d+\.\d\d)\s+km analysed", facts)
    m_sum = re.search(r"Analysed length\s+(\d+\.\d\d)\s+km of (\d+\.\d\d)\s+km", summary)
    assert m_head and m_sum and m_head.groups() == (m_sum.group(2), m_sum.group(1)), (facts, summary)
    for label in ("Duration", "GNSS fixes", "Distance travelled", "Stations matched", "Chainage offset", "Band"):
        assert label in summary, label
    assert "Alpha, Bravo, Charlie" in summary and re.search(r"6–60\s+m wavelength", summary)
    # The window is written in km+m without a stray sign.
    status = page.inner_text("#window-status")
    assert re.match(r"Window \d+\+\d{3}\.\d – \d+\+\d{3}\.\d · \d+ points", status), status
    # Level labels sit in the right margin, beside the plot area, none covering another or the data.
    areas = subplot_areas(page, "versine-plot")
    labels = [a for a in annotations(page, "versine-plot") if "±" in a["text"]]
    assert {a["text"] for a in labels} >= {"target ±6 mm", "maintenance ±10 mm", "urgent ±15 mm"}, labels
    right = max(a["right"] for a in areas)
    assert all(a["x"] >= right - 1 for a in labels), (labels, right)
    assert all(a["right"] <= rects(page, "#versine-plot")[0]["right"] + 1 for a in labels)  # not cut off
    assert not any(overlap(a, b) for i, a in enumerate(labels) for b in labels[i + 1:]), labels
    # PSD: typeset unit, assigned class, class labels that do not overlap.
    psd_text = page.inner_text("#psd-plot")
    assert "mm²/(cycle/m)" in psd_text and "mm^2" not in psd_text and "assigned FRA class" in psd_text
    psd = plot_traces(page, "psd-plot")
    assert sum(1 for t in psd if t["role"] == "fra") == 12
    cls_labels = [a for a in annotations(page, "psd-plot") if re.fullmatch(r"[1-6]", a["text"].strip())]
    assert len(cls_labels) == 12, cls_labels
    assert not any(overlap(a, b) for i, a in enumerate(cls_labels) for b in cls_labels[i + 1:]), cls_labels
    # Charts have text alternatives that say what they show, with numbers and units.
    cap = page.inner_text("#versine-plot-caption")
    assert "10 m chord versine" in cap and re.search(r"largest vertical \d+\.\d\s+mm at \d\+\d{3}\.\d", cap), cap
    assert "FRA class" in page.inner_text("#psd-plot-caption")
    # Exceedances in words: "10 m versine", not the key.
    assert "10 m versine" in page.inner_text("#exceedance-table") and "versine_10m" not in page.inner_text("#exceedance-table")
    # A box zoom with the mouse on the versine chart moves the profile chart too and fetches detail.
    assert page.get_attribute("#window-status", "data-downsampled") == "true"
    page.locator("#versine-plot").scroll_into_view_if_needed()
    box = page.locator("#versine-plot .nsewdrag").first.bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 0.40 * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + 0.43 * box["width"], y, steps=5)
    page.mouse.move(box["x"] + 0.45 * box["width"], y, steps=5)
    page.mouse.up()
    page.wait_for_function("document.getElementById('window-status').dataset.downsampled === 'false'")
    rng = page.evaluate("document.getElementById('versine-plot').layout.xaxis.range")
    assert 0 < rng[1] - rng[0] < 200
    assert page.evaluate("document.getElementById('profile-plot').layout.xaxis.range") == pytest.approx(rng, abs=0.5)
    links = page.eval_on_selector_all("#run-sections-table a", "els => els.map(e => e.getAttribute('href'))")
    assert f"/lines/{LINE_CODE}/sections/S1-S2" in links and f"/lines/{LINE_CODE}/sections/S2-S3" in links
    screenshot(page, "run")


def test_run_on_no_line_says_nothing_was_checked(page, server, other_runs):
    login(page, server.base_url, ENGINEER)
    ready(page, f"/runs/{other_runs['unplaced']}", server.base_url)
    page.wait_for_selector("#versine-plot .main-svg")
    assert page.inner_text("#exceedance-count") == "not checked"
    text = page.inner_text("#exceedance-table")
    assert "Not checked: this run is not on a line" in text and "No exceedance" not in text
    assert "0 in this run" not in page.inner_text("main")
    assert "distance travelled (km+m)" in page.inner_text("#versine-plot")
    assert "chainage (km+m)" not in page.inner_text("#versine-plot")
    assert "Not on a line" in page.inner_text("#no-sections")
    assert re.search(r"RECORDED\s+2026-12-15 21:04 UTC\+09:00", page.inner_text("#run-facts"), re.I)
    screenshot(page, "run_no_line")


def test_failed_run_says_what_happened_and_what_to_do(page, server, other_runs):
    login(page, server.base_url, ENGINEER)
    ready(page, f"/runs/{other_runs['failed']}", server.base_url)
    box = page.inner_text(".message.error")
    assert "The analysis failed." in box and scenario.FAILURE_TEXT in box
    assert "Re-analyse" in page.inner_text(".message.error .advice")  # what to do
    assert page.query_selector("#reanalyze") is not None
    # The results of the analysis before the failing one are still served: shown, and said so.
    assert "results below are from the previous analysis" in page.inner_text("#previous-results")
    page.wait_for_selector("#versine-plot .main-svg")
    assert "2026-12-16 07:30 UTC+09:00" in page.inner_text("#run-facts")


def test_run_page_polling_retries_with_a_notice(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    calls = {"n": 0}
    path = f"/api/v1/runs/{uploaded_run['id']}"

    def handler(route, request):
        if not request.url.endswith(path):
            return route.continue_()
        calls["n"] += 1
        if calls["n"] == 1:
            resp = route.fetch()
            body = resp.json()
            body.update(status="running", stage="sections", progress=0.9)
            return route.fulfill(response=resp, json=body)
        if calls["n"] in (2, 3):
            return route.fulfill(status=502, content_type="application/json", body='{"detail": "bad gateway"}')
        return route.continue_()

    page.route(re.compile(re.escape(path) + "$"), handler)
    ready(page, f"/runs/{uploaded_run['id']}", server.base_url)
    assert page.query_selector("#progress-panel") is not None
    stage = page.get_attribute("#stage-list li[data-stage='sections']", "data-state")
    assert stage == "current"
    assert page.get_attribute("#progress-panel [role=progressbar]", "aria-valuenow") == "90"
    page.wait_for_selector(".notices .message.warn")
    assert "Lost contact with the analysis of run" in page.inner_text(".notices")
    page.wait_for_selector("#versine-plot .main-svg", timeout=30_000)
    page.wait_for_function("!document.querySelector('.notices .message.warn')")
    assert page.query_selector("#progress-panel") is None


# ------------------------------------------------------------------------------------------ lines, sections
def test_lines_overview_strip_marks_the_defect(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    ready(page, "/", server.base_url)
    page.wait_for_selector(f"#strip-{LINE_CODE} .main-svg")
    markers = page.evaluate(f"""() => document.getElementById('strip-{LINE_CODE}').data
        .filter(t => t.meta && t.meta.role === 'exceedance')[0].x""")
    assert any(abs(x - DEFECT_AT_M) < 20 for x in markers), markers
    row = page.wait_for_selector(f"#sections-{LINE_CODE} tr[data-section='S1-S2']")
    chip = row.query_selector(".chip")
    assert chip.inner_text() != "no data" and "ok" not in (chip.get_attribute("class") or "").split()
    clean = page.wait_for_selector(f"#sections-{LINE_CODE} tr[data-section='S2-S3']")
    assert clean.query_selector(".chip").inner_text() == "ok"
    assert f"#{uploaded_run['id']}" in row.inner_text() and "2026-12-10 08:15 UTC+09:00" in row.inner_text()
    assert "chainage (km+m)" in page.inner_text(f"#strip-{LINE_CODE}")
    assert "2 sections" in page.inner_text(f"#strip-{LINE_CODE}-caption")
    screenshot(page, "lines")


def test_line_without_tolerance_table_says_not_checked(page, server, uploaded_run):
    """A line whose definition has no tolerance table: nothing is shown as "ok", everything as not checked."""
    login(page, server.base_url, ENGINEER)

    def no_table(route, request):
        resp = route.fetch()
        body = resp.json()
        body["tolerances"] = None
        return route.fulfill(response=resp, json=body)

    page.route(re.compile(rf"/api/v1/lines/{LINE_CODE}$"), no_table)
    ready(page, "/", server.base_url)
    page.wait_for_selector(f"#strip-{LINE_CODE} .main-svg")
    card = page.inner_text(f"section[data-line='{LINE_CODE}']")
    assert "No tolerance table for this line" in card and "analysed, not checked" in card
    # S2-S3 has no exceedance: without a table it is "not checked", not "ok". S1-S2's exceedances were
    # judged against the levels the line had when the run was analysed: they stay shown.
    chips = page.eval_on_selector_all(f"#sections-{LINE_CODE} .chip", "cs => cs.map((c) => c.textContent)")
    assert chips == ["urgent", "not checked"], chips
    fills = page.evaluate(f"document.getElementById('strip-{LINE_CODE}').layout.shapes.map((s) => s.fillcolor)")
    assert fills[1] == "#7f95b3" and fills[0] != "#7f95b3", fills  # S2-S3 neither green nor red
    ready(page, f"/lines/{LINE_CODE}/sections/S2-S3", server.base_url)
    assert page.inner_text("#exceedance-count") == "not checked"
    assert f"line {LINE_CODE} has no tolerance table" in page.inner_text("#exceedance-table")
    assert "No exceedance" not in page.inner_text("main")


def test_section_with_exceedances(page, server, line, uploaded_run):
    login(page, server.base_url, ENGINEER)
    ready(page, f"/lines/{LINE_CODE}/sections/S1-S2", server.base_url)
    page.wait_for_selector("#history-plot .main-svg")
    assert page.inner_text("#section-title") == "Alpha → Bravo"
    assert "2026-12-10 08:15 UTC+09:00" in page.inner_text("#run-shown")
    options = page.eval_on_selector_all("#run-select option", "os => os.map((o) => o.textContent)")
    assert any("2026-11-01 08:00 UTC+09:00" in o for o in options), options
    assert page.get_attribute("#window-status", "data-downsampled") == "true"
    for chart in ("versine-plot", "profile-plot"):
        refs = {t["channel"]: t["n"] for t in plot_traces(page, chart) if t["role"] == "reference"}
        assert set(refs) == {"vertical", "lateral"} and min(refs.values()) > 100, (chart, refs)
    score_rows = page.eval_on_selector_all("#scores-table tbody tr", "rs => rs.map(r => r.innerText)")
    assert any(r.startswith("vertical") for r in score_rows) and any(r.startswith("lateral") for r in score_rows)
    for r in score_rows:  # RMSD %, CC, RMSE mm and the sample count are all numbers
        assert all(re.match(r"^-?\d+(\.\d+)?$", c.strip()) for c in r.split("\t")[1:]), r
    # The reference panel: what the reference is, and no large empty area below its content.
    assert "reference.csv" in page.inner_text("#reference-about")
    panel = rects(page, "#reference-panel")[0]
    last = rects(page, "#reference-panel > :last-child")[0]
    assert panel["bottom"] - last["bottom"] < 30, (panel, last)
    # History: both runs, the newer with the deeper dip, the lateral series filled, a legend for the squares.
    hist = {t["name"]: t for t in page.evaluate("document.getElementById('history-plot').data")}
    vert = hist["largest |10 m versine| vertical"]
    lat = hist["largest |10 m versine| lateral"]
    assert len(vert["x"]) == 2 and all(v is not None and v > 0 for v in lat["y"]), lat
    older, newer = (vert["y"][i] for i in sorted(range(2), key=lambda i: vert["x"][i]))
    assert newer > older
    legend = page.text_content("#history-plot .legend")
    assert "worst level: urgent" in legend, legend
    assert "run recorded (UTC+09:00)" in page.inner_text("#history-plot")
    rows = page.query_selector_all("#exceedance-table tbody tr.clickable")
    near = [r for r in rows if r.get_attribute("data-channel") == "vertical"
            and abs(float(r.get_attribute("data-peak")) - DEFECT_AT_M) < 15]
    assert near, [(r.get_attribute("data-channel"), r.get_attribute("data-peak")) for r in rows]
    cells = near[0].query_selector_all("td")
    assert CHAINAGE_RE.match(cells[3].inner_text()), cells[3].inner_text()
    assert float(cells[4].inner_text()) < 0  # the largest exceedance is negative: a dip
    peak = float(near[0].get_attribute("data-peak"))
    near[0].click()
    page.wait_for_function("""(peak) => {
        const s = document.getElementById('window-status');
        return s.dataset.downsampled === 'false' && +s.dataset.from <= peak && +s.dataset.to >= peak
               && (+s.dataset.to - +s.dataset.from) <= 200; }""", arg=peak)
    rng = page.evaluate("document.getElementById('versine-plot').layout.xaxis.range")
    assert rng[0] <= peak <= rng[1] and rng[1] - rng[0] <= 200
    assert page.evaluate("document.getElementById('profile-plot').layout.xaxis.range") == pytest.approx(rng, abs=0.5)
    markers = [t for t in plot_traces(page, "versine-plot") if t["role"] == "exceedance" and t["channel"] == "vertical"]
    assert markers and markers[0]["n"] >= 1
    screenshot(page, "section")
    page.select_option("#run-select", str(line["old_run_id"]))
    page.wait_for_function("""(id) => [...document.querySelectorAll('#section-body a')]
        .some(a => a.getAttribute('href') === '/runs/' + id)""", arg=line["old_run_id"])
    page.wait_for_selector("#versine-plot .main-svg")
    old_rows = page.query_selector_all("#exceedance-table tbody tr.clickable")
    assert [r for r in old_rows if r.get_attribute("data-channel") == "vertical"
            and abs(float(r.get_attribute("data-peak")) - DEFECT_AT_M) < 15], "the older run does not list the dip"


def test_section_without_exceedances(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    ready(page, f"/lines/{LINE_CODE}/sections/S2-S3", server.base_url)
    page.wait_for_selector("#history-plot .main-svg")
    assert "No exceedance of any tolerance level." in page.inner_text("#exceedance-table")
    assert page.inner_text("#exceedance-count") == "0 in this section"
    # The history's versine row is filled although nothing exceeded: the section's largest |versine|.
    hist = {t["name"]: t for t in page.evaluate("document.getElementById('history-plot').data")}
    for ch in ("vertical", "lateral"):
        ys = hist[f"largest |10 m versine| {ch}"]["y"]
        assert len(ys) == 2 and all(v is not None and 0.5 < v < 6 for v in ys), (ch, ys)
    assert "no versine values" not in page.inner_text("#history-plot")
    assert "worst level: within all levels" in page.text_content("#history-plot .legend")
    screenshot(page, "section_clean")


def test_section_address_with_chainage_opens_zoomed_there(page, server, uploaded_run):
    """Links from the lines strip carry #at=<chainage>: the section opens zoomed to that point."""
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/lines/{LINE_CODE}/sections/S1-S2#at={DEFECT_AT_M}")
    page.wait_for_function("""(at) => { const s = document.getElementById('window-status');
        return s && s.dataset.downsampled === 'false' && +s.dataset.from < at && +s.dataset.to > at
               && (+s.dataset.to - +s.dataset.from) <= 200; }""", arg=DEFECT_AT_M)


def test_exports_are_the_services_csv_files(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    ready(page, f"/runs/{uploaded_run['id']}", server.base_url)
    with page.expect_download() as dl:
        page.click("#export-profile")
    rows = list(csv.reader(io.StringIO(Path(dl.value.path()).read_text(encoding="utf-8"))))
    assert rows[0] == PROFILE_COLUMNS and len(rows) > 4000  # 1.5 km at 0.25 m
    with page.expect_download() as dl:
        page.click("#export-exceedances")
    exc = list(csv.DictReader(io.StringIO(Path(dl.value.path()).read_text(encoding="utf-8"))))
    assert exc and list(exc[0].keys()) == EXCEEDANCE_COLUMNS
    assert any(r["channel"] == "vertical" and abs(float(r["peak_m"]) - DEFECT_AT_M) < 15 for r in exc)
    # Section exports: the same service endpoints with the section's range.
    ready(page, f"/lines/{LINE_CODE}/sections/S2-S3", server.base_url)
    href = page.get_attribute("#export-section-profile", "href")
    assert href == f"/api/v1/runs/{uploaded_run['id']}/profile.csv?from_m=750&to_m=1500"
    assert page.get_attribute("#export-section-exceedances", "href").endswith("/exceedances.csv?section=S2-S3")
    with page.expect_download() as dl:
        page.click("#export-section-profile")
    srows = list(csv.reader(io.StringIO(Path(dl.value.path()).read_text(encoding="utf-8"))))
    dist = [float(r[0]) for r in srows[1:]]
    assert srows[0] == PROFILE_COLUMNS and min(dist) >= 749.99 and max(dist) <= 1500.01 and len(dist) > 1000
    with page.expect_download() as dl:
        page.click("#export-section-exceedances")
    assert Path(dl.value.path()).read_text(encoding="utf-8").splitlines() == [",".join(EXCEEDANCE_COLUMNS)]


# ------------------------------------------------------------------------------------------ roles, layout, a11y
def test_viewer_sees_results_but_cannot_upload(page, server, uploaded_run):
    login(page, server.base_url, VIEWER)
    assert page.inner_text("#current-role") == "viewer"
    assert page.query_selector("#nav-upload") is None
    page.goto(server.base_url + "/upload")
    page.wait_for_selector("#upload-forbidden")
    assert page.query_selector("#upload-form") is None
    page.goto(f"{server.base_url}/runs/{uploaded_run['id']}")
    page.wait_for_selector("#versine-plot .main-svg")
    assert page.query_selector("#reanalyze") is None
    page.click("#logout")
    page.wait_for_url(re.compile(r".*/login$"))
    page.goto(server.base_url + "/")
    assert "/login" in page.url  # the session is gone


def _pages(uploaded_run, other_runs) -> dict[str, str]:
    return {"lines": "/", "section": f"/lines/{LINE_CODE}/sections/S1-S2", "section_clean": f"/lines/{LINE_CODE}/sections/S2-S3",
            "run": f"/runs/{uploaded_run['id']}", "run_no_line": f"/runs/{other_runs['unplaced']}",
            "run_failed": f"/runs/{other_runs['failed']}", "runs": "/runs", "runs_filtered": f"/runs?line={LINE_CODE}&status=done",
            "upload": "/upload"}


def test_every_chart_is_drawn_by_the_served_plotly_bundle(browser_context, server, uploaded_run, other_runs):
    """The pages load plotly.js's partial "basic" bundle (frontend/vendor/vendor.json): every chart of every
    page is drawn with data, with the trace types it asked for (a type outside the bundle would be drawn as
    a plain scatter or not at all), without a script error, and no page asks for another chart library."""
    page = browser_context.new_page()
    errors: list[str] = []
    vendor: set[str] = set()
    page.on("pageerror", lambda e: errors.append(f"{page.url}: {e}"))
    page.on("console", lambda m: errors.append(f"{page.url}: {m.text}") if m.type == "error" and "Failed to load resource" not in m.text else None)
    page.on("request", lambda r: vendor.add(r.url.split("/static/vendor/")[1]) if "/static/vendor/" in r.url else None)
    drawn = {}
    try:
        login(page, server.base_url, ENGINEER)
        for name, path in _pages(uploaded_run, other_runs).items():
            ready(page, path, server.base_url)
            page.wait_for_load_state("networkidle")
            for c in charts(page):
                assert c["drawn"] or c["said"], f"{path}: chart #{c['id']} neither drawn nor replaced by a message"
                if c["drawn"]:
                    assert c["traces"] > 0 and c["points"] > 0, f"{path}: chart #{c['id']} drew no data: {c}"
                    assert not c["substituted"], f"{path}: chart #{c['id']}: {c['substituted']}"
                    drawn[f"{name}:{c['id']}"] = c["traces"]
    finally:
        page.close()
    assert not errors, errors
    assert vendor == {"plotly-basic-4.1.1.min.js"}, vendor
    for chart in ("versine-plot", "profile-plot", "channels-plot", "psd-plot", "history-plot"):
        assert f"section:{chart}" in drawn, sorted(drawn)
    for chart in ("versine-plot", "profile-plot", "psd-plot"):
        assert f"run:{chart}" in drawn, sorted(drawn)
    assert any(k.startswith("lines:strip-") for k in drawn), sorted(drawn)


@pytest.mark.parametrize("width", [1024, 820])
def test_no_page_scrolls_sideways_and_tables_fit(browser_context, server, uploaded_run, other_runs, width):
    page = browser_context.new_page()
    try:
        page.set_viewport_size({"width": width, "height": 1000})
        login(page, server.base_url, ENGINEER)
        for name, path in _pages(uploaded_run, other_runs).items():
            ready(page, path, server.base_url)
            screenshot(page, f"{name}_{width}")
            overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 1, f"{path} scrolls sideways by {overflow}px at {width}px width"
            if width >= 1024:  # laptop widths: every table fits its panel without a sideways scroll bar
                wide = page.evaluate("""() => [...document.querySelectorAll('.table-wrap')]
                    .filter((w) => w.scrollWidth > w.clientWidth + 1).map((w) => w.firstChild.id)""")
                assert not wide, f"{path}: tables wider than their panel at {width}px: {wide}"
    finally:
        page.close()


def test_no_serious_accessibility_violations(page, server, uploaded_run, other_runs, axe_source):
    """axe-core in the real pages: no serious or critical violation on any page."""
    page.context.clear_cookies()
    page.goto(server.base_url + "/login")
    found = {"login": axe_violations(page, axe_source)}
    login(page, server.base_url, ENGINEER)
    for name, path in _pages(uploaded_run, other_runs).items():
        ready(page, path, server.base_url)
        if page.query_selector(".plot"):
            page.wait_for_selector(".plot .main-svg")
        found[name] = axe_violations(page, axe_source)
    bad = {k: v for k, v in found.items() if v}
    assert not bad, json.dumps(bad, indent=1)


def test_chainage_is_written_km_plus_m(page, server):
    """The one formatter every page uses for chainage (railway km+m, one decimal)."""
    page.goto(server.base_url + "/login")
    got = page.evaluate("""async () => { const f = await import('/static/js/format.js');
        return [12345.64, 999.96, 0, 7.25, -20, 80000, -0.3, -0.04, 0.3].map((m) => f.chainage(m)); }""")
    assert got == ["12+345.6", "1+000.0", "0+000.0", "0+007.3", "−0+020.0", "80+000.0", "−0+000.3", "0+000.0", "0+000.3"]


def test_times_carry_their_zone(page, server):
    page.goto(server.base_url + "/login")
    got = page.evaluate("""async () => { const t = await import('/static/js/times.js');
        return [t.timeText('2026-11-30T23:05:00+00:00', {kind: 'recorded', offset: '+09:00'}),
                t.timeText('2026-11-30T23:05:00+00:00', {kind: 'recorded', offset: null}),
                t.timeText('2026-11-30T23:05:00+00:00', {kind: 'recorded', offset: '-03:30'}),
                t.timeText('2026-07-01T12:00:00+00:00'),
                t.timeText(null)]; }""")
    assert got == ["2026-12-01 08:05 UTC+09:00", "2026-11-30 23:05 UTC", "2026-11-30 19:35 UTC−03:30",
                   "2026-07-01 14:00 UTC+02:00", "–"]  # Berlin is on summer time in July
