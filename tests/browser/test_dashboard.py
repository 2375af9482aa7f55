"""End-to-end tests of the dashboard in headless Chromium against the real server.

A 1.5 km test line (three stations, one curve, the illustrative 10 m versine tolerances) gets a
simulated track-recording-car reference and two simulated runs over the same true track with a
vertical dip built in at chainage 450 m: an older one (day 0, uploaded through the API) and a newer
one (day 40, the dip has grown) uploaded through the upload page. The tests then read the pages the
way an engineer would: run list, run detail, lines overview, section view with reference and
history, exports, a rejected file, the viewer role and the tablet layout.
"""

from __future__ import annotations

import csv
import io
import json
import re

import httpx
import pytest

from .conftest import ENGINEER, LINE_CODE, VIEWER, login, plot_traces, screenshot

pytestmark = pytest.mark.browser

DEFECT_AT_M = 450.0           # centre of the built-in dip, line chainage
DEFECT_DEPTH_MM = 25.0        # on day 0; grows 1 %/day
TRACK_SEED = 21               # the line's fixed true track (same for every run)
PROFILE_COLUMNS = ["distance_m", "speed_kmh", "vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm"]
EXCEEDANCE_COLUMNS = ["channel", "kind", "level", "threshold_mm", "start_m", "end_m", "peak_m", "peak_mm", "length_m",
                      "section"]
CHAINAGE_RE = re.compile(r"^\d+\+\d{3}\.\d$")
HOSTILE_TRAIN = '<img src=x onerror="window.__xss=1">EMU-1'


# ------------------------------------------------------------------------------------------ fixtures
def _line_definition() -> dict:
    from trackscope.track.tolerances import ILLUSTRATIVE

    lat0, lon0 = 35.0, 139.0
    deg_per_m = 1.0 / 111_195.0  # degrees of latitude per metre on the mean sphere (a short line)
    return {
        "format": "trackscope-line-v1", "code": LINE_CODE, "name": "Browser test line", "max_speed_kmh": 90,
        "stations": [{"code": c, "name": n, "chainage_m": ch, "lat_deg": lat0 + ch * deg_per_m, "lon_deg": lon0}
                     for c, n, ch in (("S1", "Alpha", 0.0), ("S2", "Bravo", 750.0), ("S3", "Charlie", 1500.0))],
        "curves": [{"start_m": 950.0, "end_m": 1250.0, "radius_m": 600.0, "transition_in_m": 40.0,
                    "transition_out_m": 40.0, "cant_mm": 50.0}],
        "speed_limits": [],
        "tolerances": ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict(),
    }


def _defects():
    from trackscope.simulate.line_run import Defect

    return [Defect(kind="dip", start_m=DEFECT_AT_M - 5.0, end_m=DEFECT_AT_M + 5.0, amplitude_mm=DEFECT_DEPTH_MM,
                   growth_per_day=0.01)]


@pytest.fixture(scope="module")
def line(server, tmp_path_factory):
    """The test line, its recording-car reference, and an older run (day 0) uploaded with the API key."""
    from trackscope.track.line import Line
    from trackscope.simulate.line_run import recording_car_reference, simulate_line_run, true_track

    definition = _line_definition()
    status, body = server.request("POST", "/api/v1/lines", definition)
    assert status == 201, body
    ln = Line.from_dict(definition)
    work = tmp_path_factory.mktemp("line")
    ref = recording_car_reference(work / "reference.csv", ln,
                                  true_track(ln, day=0, seed=TRACK_SEED, fra_class=5, defects=_defects()))
    headers = {"X-API-Key": server.api_key}
    r = httpx.post(f"{server.base_url}/api/v1/lines/{LINE_CODE}/references", headers=headers, timeout=60,
                   files={"file": ("reference.csv", ref.read_bytes(), "text/csv")})
    assert r.status_code == 201, r.text
    old = simulate_line_run(work / "day0.csv", ln, direction="up", seed=4, track_seed=TRACK_SEED, fra_class=5,
                            defects=_defects(), day=0.0, stops=False, cruise_kmh=85.0,
                            metadata={"started_at": "2026-11-01T08:00:00+09:00", "device": "phone-03"})
    meta = json.loads(old["metadata"].read_text())
    r = httpx.post(f"{server.base_url}/api/v1/runs", headers=headers, timeout=60,
                   files={"file": ("day0.csv", old["log"].read_bytes(), "text/csv")},
                   data={"metadata": json.dumps(meta)})
    assert r.status_code == 201, r.text
    return {"definition": definition, "line": ln, "old_run_id": r.json()["id"]}


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory, line):
    """The newer run (day 40: the dip has grown by 40 %), about two minutes of 100 Hz data."""
    from trackscope.simulate.line_run import simulate_line_run

    out = tmp_path_factory.mktemp("sim") / "bt1_day40.csv"
    return simulate_line_run(out, line["line"], direction="up", seed=5, track_seed=TRACK_SEED, fra_class=5,
                             defects=_defects(), day=40.0, stops=False, cruise_kmh=85.0)


@pytest.fixture(scope="module")
def bad_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad") / "time_goes_back.csv"
    path.write_text("time_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_rps,gyro_y_rps,gyro_z_rps\n"
                    + "".join(f"{t:.2f},0,0,-1,0,0,0\n" for t in (0.0, 0.01, 0.02, 0.015, 0.03)))
    return path


@pytest.fixture(scope="module")
def uploaded_run(browser_context, server, sim_run):
    """Upload the newer simulated run through the upload page and watch it to the end.

    Returns the run id and what the page showed on the way (transfer and analysis labels).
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
        page.fill("#meta-device", "phone-07")
        page.fill("#meta-train", HOSTILE_TRAIN)
        # Record every label the two progress bars show.
        page.evaluate("""() => {
            window.__seen = {transfer: [], analysis: []};
            for (const k of ['transfer', 'analysis']) {
              const node = document.getElementById(k + '-label');
              new MutationObserver(() => window.__seen[k].push(node.textContent))
                .observe(node, {childList: true, characterData: true, subtree: true});
            }
        }""")
        page.click("#upload-submit")
        page.wait_for_selector("#upload-done, #upload-error, #analysis .progress.failed", timeout=150_000)
        seen = page.evaluate("window.__seen")
        done_text = page.inner_text("#upload-result")
        assert page.query_selector("#upload-done"), f"upload did not finish: {done_text}\n{server.log()[-3000:]}"
        href = page.get_attribute("#open-run", "href")
        run_id = int(href.rsplit("/", 1)[1])
        transfer_width = page.evaluate("document.querySelector('#transfer-bar > div').style.width")
        screenshot(page, "upload_done")
    finally:
        page.close()
    assert not errors, errors
    return {"id": run_id, "seen": seen, "transfer_width": transfer_width}


# ------------------------------------------------------------------------------------------ tests
def test_login_redirect_and_wrong_password(page, server):
    page.context.clear_cookies()
    page.goto(server.base_url + "/runs")
    assert "/login?next=" in page.url
    page.fill("#username", ENGINEER[0])
    page.fill("#password", "not-the-password")
    page.click("#login-submit")
    page.wait_for_selector("#login-error .message")
    assert "Wrong user name or password" in page.inner_text("#login-error")
    screenshot(page, "login_failed")
    page.fill("#password", ENGINEER[1])
    page.click("#login-submit")
    page.wait_for_url(server.base_url + "/runs")  # back to where the user wanted to go
    assert page.inner_text("#current-role") == "engineer"


def test_upload_shows_transfer_and_analysis_progress(uploaded_run):
    seen = uploaded_run["seen"]
    assert uploaded_run["transfer_width"] == "100%"
    assert any("transferred" in s for s in seen["transfer"]), seen["transfer"]
    # The analysis went through named stages (polled from GET /api/v1/runs/{id}) and ended done.
    stages = {"queued", "parsing", "orienting", "distance", "filtering", "sections"}
    assert any(s.split(" ·")[0] in stages for s in seen["analysis"]), seen["analysis"]
    assert seen["analysis"][-1].startswith("done"), seen["analysis"]


def test_runs_list_shows_done_run_and_escapes_text(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    page.goto(server.base_url + "/runs")
    row = page.wait_for_selector(f"#runs-table tr[data-run='{uploaded_run['id']}']")
    assert row.get_attribute("data-status") == "done"
    assert "done" in row.inner_text()
    # The train name was sent as HTML: it must appear as text, not as markup.
    assert HOSTILE_TRAIN in row.inner_text()
    assert row.query_selector("img") is None
    assert page.evaluate("window.__xss") is None
    screenshot(page, "runs")


def test_run_page_draws_versine_profile_and_psd(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/runs/{uploaded_run['id']}")
    page.wait_for_selector("#versine-plot .main-svg")
    page.wait_for_selector("#psd-plot .main-svg")
    page.wait_for_selector("#profile-plot .main-svg")
    versine = plot_traces(page, "versine-plot")
    runs = {t["channel"]: t["n"] for t in versine if t["role"] == "run"}
    assert set(runs) == {"vertical", "lateral"}
    assert min(runs.values()) > 500, runs  # a 1.5 km run drawn with real data, not an empty frame
    profile = plot_traces(page, "profile-plot")
    assert any(t["role"] == "speed" and t["n"] > 500 for t in profile)
    # The line has a recording-car reference: it is overlaid over the whole run too.
    assert {t["channel"] for t in versine if t["role"] == "reference"} == {"vertical", "lateral"}
    psd = plot_traces(page, "psd-plot")
    for ch in ("vertical", "lateral"):
        assert any(t["role"] == "measured" and t["channel"] == ch and t["n"] > 3 for t in psd), psd
    assert sum(1 for t in psd if t["role"] == "fra") == 12  # FRA classes 1-6 for both channels
    assert "assigned FRA class" in page.inner_text("#psd-plot")
    # A box zoom with the mouse on the versine chart moves the profile chart too and fetches detail.
    status = page.locator("#window-status")
    assert status.get_attribute("data-downsampled") == "true"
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
    # Both sections of the line were analysed and link to their section pages.
    links = page.eval_on_selector_all("#run-sections-table a", "els => els.map(e => e.getAttribute('href'))")
    assert f"/lines/{LINE_CODE}/sections/S1-S2" in links and f"/lines/{LINE_CODE}/sections/S2-S3" in links
    screenshot(page, "run")


def test_lines_overview_strip_marks_the_defect(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    page.goto(server.base_url + "/")
    page.wait_for_selector(f"#strip-{LINE_CODE} .main-svg")
    markers = page.evaluate(f"""() => document.getElementById('strip-{LINE_CODE}').data
        .filter(t => t.meta && t.meta.role === 'exceedance')[0].x""")
    assert any(abs(x - DEFECT_AT_M) < 20 for x in markers), markers
    row = page.wait_for_selector(f"#sections-{LINE_CODE} tr[data-section='S1-S2']")
    chip = row.query_selector(".chip")
    assert chip.inner_text() != "no data"
    assert "ok" not in (chip.get_attribute("class") or "").split()  # the dip makes S1-S2 exceed a level
    screenshot(page, "lines")


def test_section_view_lists_the_defect_and_zooms_to_it(page, server, line, uploaded_run):
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/lines/{LINE_CODE}/sections/S1-S2")
    page.wait_for_selector("#versine-plot .main-svg")
    page.wait_for_selector("#psd-plot .main-svg")
    page.wait_for_selector("#history-plot .main-svg")
    assert page.inner_text("#section-title") == "Alpha → Bravo"
    status = page.locator("#window-status")
    assert status.get_attribute("data-downsampled") == "true"  # 750 m at 0.25 m is more than the chart needs
    # The recording-car reference is overlaid on both charts and scored.
    for chart in ("versine-plot", "profile-plot"):
        refs = {t["channel"]: t["n"] for t in plot_traces(page, chart) if t["role"] == "reference"}
        assert set(refs) == {"vertical", "lateral"} and min(refs.values()) > 100, (chart, refs)
    score_rows = page.eval_on_selector_all("#scores-table tbody tr", "rs => rs.map(r => r.innerText)")
    assert any(r.startswith("vertical") for r in score_rows) and any(r.startswith("lateral") for r in score_rows)
    for r in score_rows:  # RMSD %, CC, RMSE mm and the sample count are all numbers
        cells = r.split("\t")
        assert all(re.match(r"^-?\d+(\.\d+)?$", c.strip()) for c in cells[1:]), r
    # History: both runs, the newer one with the deeper dip.
    hist = page.evaluate("""() => document.getElementById('history-plot').data
        .filter(t => t.name === 'worst |versine| vertical')[0]""")
    assert len(hist["x"]) == 2
    older, newer = (hist["y"][i] for i in sorted(range(2), key=lambda i: hist["x"][i]))
    assert newer > older, hist
    rows = page.query_selector_all("#exceedance-table tbody tr.clickable")
    assert rows, "no exceedance listed for the section with the built-in dip"
    near = [r for r in rows if r.get_attribute("data-channel") == "vertical"
            and abs(float(r.get_attribute("data-peak")) - DEFECT_AT_M) < 15]
    assert near, [(r.get_attribute("data-channel"), r.get_attribute("data-peak")) for r in rows]
    cells = near[0].query_selector_all("td")
    assert CHAINAGE_RE.match(cells[3].inner_text()), cells[3].inner_text()  # km+m, e.g. 0+600.2
    peak = float(near[0].get_attribute("data-peak"))
    near[0].click()
    # The charts zoom to the exceedance and the window is fetched again at full resolution.
    page.wait_for_function("""(peak) => {
        const s = document.getElementById('window-status');
        return s.dataset.downsampled === 'false' && +s.dataset.from <= peak && +s.dataset.to >= peak
               && (+s.dataset.to - +s.dataset.from) <= 200; }""", arg=peak)
    rng = page.evaluate("document.getElementById('versine-plot').layout.xaxis.range")
    assert rng[0] <= peak <= rng[1] and rng[1] - rng[0] <= 200
    prng = page.evaluate("document.getElementById('profile-plot').layout.xaxis.range")
    assert prng == pytest.approx(rng, abs=0.5)  # linked zoom
    markers = [t for t in plot_traces(page, "versine-plot") if t["role"] == "exceedance" and t["channel"] == "vertical"]
    assert markers and markers[0]["n"] >= 1
    # The largest exceedance is negative: a dip.
    assert float(cells[4].inner_text()) < 0
    screenshot(page, "section")
    # The older run can be shown instead (its own exceedances, the same section).
    page.select_option("#run-select", str(line["old_run_id"]))
    page.wait_for_function("""(id) => [...document.querySelectorAll('#section-body a')]
        .some(a => a.getAttribute('href') === '/runs/' + id)""", arg=line["old_run_id"])
    page.wait_for_selector("#versine-plot .main-svg")
    old_rows = page.query_selector_all("#exceedance-table tbody tr.clickable")
    old_near = [r for r in old_rows if r.get_attribute("data-channel") == "vertical"
                and abs(float(r.get_attribute("data-peak")) - DEFECT_AT_M) < 15]
    assert old_near, "the older run does not list the dip"


def test_exports_have_the_spec_columns(page, server, uploaded_run):
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/runs/{uploaded_run['id']}")
    page.wait_for_selector("#versine-plot .main-svg")
    with page.expect_download() as dl:
        page.click("#export-profile")
    text = open(dl.value.path(), encoding="utf-8").read()
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == PROFILE_COLUMNS
    assert len(rows) > 4000  # 1.5 km at 0.25 m
    with page.expect_download() as dl:
        page.click("#export-exceedances")
    exc = list(csv.DictReader(io.StringIO(open(dl.value.path(), encoding="utf-8").read())))
    assert exc and list(exc[0].keys()) == EXCEEDANCE_COLUMNS
    assert any(r["channel"] == "vertical" and abs(float(r["peak_m"]) - DEFECT_AT_M) < 15 for r in exc)
    # Section export built in the browser: same columns, only the section's chainage.
    page.goto(f"{server.base_url}/lines/{LINE_CODE}/sections/S1-S2")
    page.wait_for_selector("#versine-plot .main-svg")
    with page.expect_download() as dl:
        page.click("#export-section-profile")
    srows = list(csv.reader(io.StringIO(open(dl.value.path(), encoding="utf-8").read())))
    assert srows[0] == PROFILE_COLUMNS
    dist = [float(r[0]) for r in srows[1:]]
    assert min(dist) >= -0.01 and max(dist) <= 750.01 and len(dist) > 1000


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
    assert "rejected" in text and "time_s decreases" in text, text
    status, after = server.request("GET", "/api/v1/runs?limit=1")
    assert after["total"] == before["total"]  # nothing stored
    screenshot(page, "upload_rejected")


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


def test_tablet_width_has_no_horizontal_page_scroll(browser_context, server, uploaded_run):
    page = browser_context.new_page()
    try:
        page.set_viewport_size({"width": 820, "height": 1180})
        login(page, server.base_url, ENGINEER)
        pages = {"lines": "/", "section": f"/lines/{LINE_CODE}/sections/S1-S2", "run": f"/runs/{uploaded_run['id']}",
                 "runs": "/runs"}
        for name, path in pages.items():
            page.goto(server.base_url + path)
            page.wait_for_function("document.body.dataset.ready === '1'", timeout=30_000)
            overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 1, f"{path} scrolls sideways by {overflow}px at 820px width"
            screenshot(page, f"tablet_{name}")
    finally:
        page.close()


def test_chainage_is_written_km_plus_m(page, server):
    """The one formatter every page uses for chainage (railway km+m, one decimal)."""
    page.goto(server.base_url + "/login")
    got = page.evaluate("""async () => { const f = await import('/static/js/format.js');
        return [12345.64, 999.96, 0, 7.25, -20, 80000].map((m) => f.chainage(m)); }""")
    assert got == ["12+345.6", "1+000.0", "0+000.0", "0+007.3", "-0+020.0", "80+000.0"]


def test_section_address_with_chainage_opens_zoomed_there(page, server, uploaded_run):
    """Links from the lines strip carry #at=<chainage>: the section opens zoomed to that point."""
    login(page, server.base_url, ENGINEER)
    page.goto(f"{server.base_url}/lines/{LINE_CODE}/sections/S1-S2#at={DEFECT_AT_M}")
    page.wait_for_function("""(at) => { const s = document.getElementById('window-status');
        return s && s.dataset.downsampled === 'false' && +s.dataset.from < at && +s.dataset.to > at
               && (+s.dataset.to - +s.dataset.from) <= 200; }""", arg=DEFECT_AT_M)
