"""End to end for issue 12: upload -> analysis -> report -> alert -> map, on a real `trackscope serve`
(SQLite, and PostgreSQL when TEST_DATABASE_URL is set), read the way a maintenance engineer would.

* the run is uploaded over HTTP and analysed by the embedded worker;
* its PDF report is read back with pypdf (text, page count) and its CSV with csv;
* the line's alert configuration points at a local webhook receiver and an aiosmtpd server: the urgent
  dip must reach both within 10 s of the analysis finishing;
* the map page is drawn in headless Chromium with every request that leaves localhost aborted (and
  counted): sections coloured by condition, the dip as a marker linking to the section view, tiles from a
  local tile server when configured, and still a map when that server is down.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import os
import struct
import subprocess
import threading
import time
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
from pypdf import PdfReader

from trackscope.net import free_port

from .conftest import REPO, Server, _trackscope, login, screenshot, stop_process

pytestmark = pytest.mark.browser

LINE = "MAP1"
DIP_AT_M = 450.0
ENGINEER = ("mapeng", "map-engineer-pw-1")
ADMIN = ("mapadmin", "map-admin-pw-1")


def _png(size: int = 256) -> bytes:
    """A plain light-grey PNG tile."""
    raw = b"".join(b"\x00" + b"\xdd\xe4\xea" * size for _ in range(size))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


class TileServer:
    """Local {z}/{x}/{y}.png tile server (an operator's internal one); counts requests."""

    def __init__(self):
        self.paths: list[str] = []
        tile = _png()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 - http.server API
                owner.paths.append(self.path)
                self.send_response(200)
                self.send_header("Content-Type", "image/png")
                self.send_header("Content-Length", str(len(tile)))
                self.end_headers()
                self.wfile.write(tile)

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.base = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def _line_definition() -> dict:
    from trackscope.track.tolerances import ILLUSTRATIVE

    deg_per_m = 1.0 / 111_195.0
    return {"format": "trackscope-line-v1", "code": LINE, "name": "Map test line", "max_speed_kmh": 90,
            "stations": [{"code": c, "name": n, "chainage_m": ch, "lat_deg": 35.0 + ch * deg_per_m, "lon_deg": 139.0}
                         for c, n, ch in (("S1", "Alpha", 0.0), ("S2", "Bravo", 750.0), ("S3", "Charlie", 1500.0))],
            "curves": [{"start_m": 950.0, "end_m": 1250.0, "radius_m": 600.0, "transition_in_m": 40.0,
                        "transition_out_m": 40.0, "cant_mm": 50.0}],
            "tolerances": ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict()}


@pytest.fixture(scope="module")
def e2e(database_url, tmp_path_factory):
    """`trackscope serve` on the session database with a tile URL, SMTP and a webhook; a line with alerts;
    one simulated run (a 25 mm dip at 450 m) uploaded and analysed."""
    from alert_receivers import WebhookReceiver, local_smtp
    from conftest import wipe

    from trackscope.track.line import Line
    from trackscope.simulate.line_run import Defect, simulate_line_run

    if database_url.startswith("sqlite") and os.environ.get("TEST_DATABASE_URL"):
        # once, on the production database: the pages and the reports' storage are the same on both
        # (test_service_reports runs the stored reports and the alert routes on both databases)
        pytest.skip("the end-to-end map/report/alert scenario runs on PostgreSQL when it is available")
    wipe(database_url)
    work = tmp_path_factory.mktemp("map-e2e")
    tiles, hook = TileServer(), WebhookReceiver()
    with local_smtp() as (mailbox, smtp_port):
        env = dict(os.environ)
        env.update({"TRACKSCOPE_DATABASE_URL": database_url, "TRACKSCOPE_DATA_DIR": str(work / "data"),
                    "TRACKSCOPE_QUEUE_URL": f"sqlite:///{work / 'queue.db'}",
                    "TRACKSCOPE_MAP_TILE_URL": tiles.base + "/tiles/{z}/{x}/{y}.png",
                    "TRACKSCOPE_MAP_TILE_ATTRIBUTION": "local test tiles",
                    "TRACKSCOPE_SMTP_HOST": "127.0.0.1", "TRACKSCOPE_SMTP_PORT": str(smtp_port),
                    "PYTHONUNBUFFERED": "1"})
        port = free_port()
        log_path = work / "server.log"
        with open(log_path, "w") as log:
            proc = subprocess.Popen([*_trackscope(), "serve", "--host", "127.0.0.1", "--port", str(port),
                                     "--data-dir", str(work / "data"), "--no-demo", "--log-level", "warning"],
                                    env=env, stdout=log, stderr=subprocess.STDOUT, cwd=str(REPO))
            srv = Server(f"http://127.0.0.1:{port}", work / "data", proc, log_path)
            try:
                _wait_healthy(srv)
                cli_env = {"TRACKSCOPE_DATABASE_URL": database_url}
                _cli_env(["user", "create", ENGINEER[0], "--role", "engineer", "--password", ENGINEER[1]], srv, cli_env)
                _cli_env(["user", "create", ADMIN[0], "--role", "admin", "--password", ADMIN[1]], srv, cli_env)
                out = _cli_env(["apikey", "create", "--name", "map-tests", "--role", "admin"], srv, cli_env)
                srv.api_key = [t for t in out.split() if t.startswith("ts_")][-1]
                status, body = srv.request("POST", "/api/v1/lines", _line_definition())
                assert status == 201, body
                status, body = srv.request("PUT", f"/api/v1/lines/{LINE}/alerts/config",
                                           {"webhook_urls": [hook.url], "email_to": ["pway@example.org"]})
                assert status == 200, body
                line = Line.from_dict(_line_definition())
                sim = simulate_line_run(work / "run.csv", line, seed=5, fra_class=5, stops=False, cruise_kmh=85.0,
                                        defects=[Defect("dip", DIP_AT_M - 5, DIP_AT_M + 5, amplitude_mm=-25.0)],
                                        metadata={"started_at": "2026-12-10T08:15:00+09:00", "device": "phone-07"})
                r = httpx.post(f"{srv.base_url}/api/v1/runs", headers={"X-API-Key": srv.api_key}, timeout=60,
                               files={"file": ("run.csv", sim["log"].read_bytes(), "text/csv")},
                               data={"metadata": sim["metadata"].read_text()})
                assert r.status_code == 201, r.text
                run_id = r.json()["id"]
                deadline = time.monotonic() + 240
                while True:
                    status, run = srv.request("GET", f"/api/v1/runs/{run_id}")
                    if run["status"] in ("done", "failed") or time.monotonic() > deadline:
                        break
                    time.sleep(0.5)
                assert run["status"] == "done", f"{run}\n{srv.log()[-3000:]}"
                yield {"server": srv, "run": run, "hook": hook, "mailbox": mailbox, "tiles": tiles}
            finally:
                stop_process(proc)
    tiles.close()
    hook.close()


def _wait_healthy(srv: Server) -> None:
    deadline = time.monotonic() + 90
    while True:
        if srv.proc.poll() is not None:
            raise RuntimeError(f"trackscope serve exited ({srv.proc.returncode}):\n{srv.log()}")
        try:
            if httpx.get(srv.base_url + "/api/v1/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"trackscope serve did not become healthy:\n{srv.log()}")
        time.sleep(0.3)


def _cli_env(args: list[str], srv: Server, extra: dict[str, str]) -> str:
    env = {**os.environ, **extra}
    proc = subprocess.run([*_trackscope(), *args, "--data-dir", str(srv.data_dir)], env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _offline(page, allowed: list[str]) -> list[str]:
    """Abort every request that does not go to one of the ``allowed`` localhost bases; returns the list of
    the aborted URLs."""
    blocked: list[str] = []

    def handle(route):
        url = route.request.url
        if any(url.startswith(a) for a in allowed) or url.startswith(("data:", "blob:")):
            route.continue_()
        else:
            blocked.append(url)
            route.abort()

    page.route("**/*", handle)
    return blocked


def _get(srv: Server, path: str) -> httpx.Response:
    r = httpx.get(srv.base_url + path, headers={"X-API-Key": srv.api_key}, timeout=60)
    assert r.status_code == 200, r.text
    return r


# ------------------------------------------------------------------------------------------ tests
def test_report_of_the_analysed_run_reads_back(e2e):
    srv, run = e2e["server"], e2e["run"]
    deadline = time.monotonic() + 60
    while True:  # the worker stores it right after the run is done (a request meanwhile builds it itself)
        info = _get(srv, f"/api/v1/runs/{run['id']}/report").json()
        if info["trigger"] == "upload" or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert info["trigger"] == "upload", srv.log()[-3000:]
    reader = PdfReader(io.BytesIO(_get(srv, info["pdf_url"]).content))
    text = "\n".join(p.extract_text() for p in reader.pages)
    assert len(reader.pages) == info["n_pages"] >= 2
    assert "ILLUSTRATIVE" in text and f"run {run['id']}" in text and "Continuous distance plot" in text
    rows = list(csv.DictReader(x for x in _get(srv, info["csv_url"]).text.splitlines() if not x.startswith("#")))
    assert len(rows) == info["n_exceptions"]
    dip = min(rows, key=lambda r: abs(float(r["peak_m"]) - DIP_AT_M))
    assert abs(float(dip["peak_m"]) - DIP_AT_M) < 15.0 and dip["level"] == "urgent" and dip["section"] == "S1-S2"
    assert dip["location_kmm"] in text


def test_alert_reaches_webhook_and_mailbox_within_10_s_of_the_analysis(e2e):
    hook, box, run = e2e["hook"], e2e["mailbox"], e2e["run"]
    finished = dt.datetime.fromisoformat(run["analysis"]["finished_at"]).timestamp()
    exceedance = [(t, b) for t, b in zip(hook.wall_times, hook.bodies) if b["trackscope"]["kind"] == "exceedance"]
    assert exceedance, hook.bodies
    t, body = exceedance[0]
    assert body["trackscope"]["level"] == "urgent" and abs(body["trackscope"]["location_m"] - DIP_AT_M) < 15.0
    assert 0.0 <= t - finished < 10.0, f"webhook {t - finished:.2f} s after the analysis finished"
    mails = [(tm, msg) for tm, (rcpt, msg) in zip(box.wall_times, box.messages) if "URGENT" in msg]
    assert mails and 0.0 <= mails[0][0] - finished < 10.0
    recs = _get(e2e["server"], f"/api/v1/alerts?line={LINE}").json()["items"]
    assert recs and all(r["status"] == "sent" and r["run_id"] == run["id"] for r in recs)


def test_map_draws_offline_with_local_tiles_and_links_markers(page, e2e):
    srv, tiles = e2e["server"], e2e["tiles"]
    blocked = _offline(page, [srv.base_url, tiles.base])
    login(page, srv.base_url, ENGINEER)
    page.goto(f"{srv.base_url}/lines/{LINE}/map")
    page.wait_for_selector("#map-svg .map-section", state="attached")  # a straight N-S line has a zero-width box
    exc = _get(srv, f"/api/v1/lines/{LINE}/exceedances").json()
    line = _get(srv, f"/api/v1/lines/{LINE}").json()
    sections = page.eval_on_selector_all("#map-svg .map-section", "ns => ns.map(n => [n.dataset.section, n.dataset.condition])")
    assert [s for s, _ in sections] == [s["code"] for s in line["sections"]]
    assert dict(sections)["S1-S2"] in ("target", "maintenance", "urgent")  # the dip's section is not ok
    peaks = page.eval_on_selector_all("#map-svg .map-marker", "ns => ns.map(n => Number(n.dataset.peak))")
    assert len(peaks) == len(exc) and min(abs(p - DIP_AT_M) for p in peaks) < 15.0
    names = page.eval_on_selector_all("#map-svg .map-station text", "ns => ns.map(n => n.textContent)")
    assert names == ["Alpha", "Bravo", "Charlie"]
    # markers sit on the drawn centreline: the urgent one lies between the stations S1 and S2 on screen
    xy = page.evaluate("""() => {
        const c = [...document.querySelectorAll('#map-svg .map-station circle')].map(n => [+n.getAttribute('cx'), +n.getAttribute('cy')]);
        const m = [...document.querySelectorAll('#map-svg .map-marker')].map(a => {
          const b = a.querySelector('path').getBBox(); return [b.x + b.width / 2, b.y + b.height, +a.dataset.peak]; });
        return {c, m}; }""")
    (x1, y1), (x2, y2) = xy["c"][0], xy["c"][1]
    mx, my, _ = min(xy["m"], key=lambda v: abs(v[2] - DIP_AT_M))
    f = DIP_AT_M / 750.0
    assert abs(mx - (x1 + f * (x2 - x1))) < 6 and abs(my - (y1 + f * (y2 - y1))) < 6
    page.wait_for_function("document.querySelectorAll('#map-svg image.map-tile').length > 0")
    assert tiles.paths and all(p.startswith("/tiles/") and p.endswith(".png") for p in tiles.paths)
    assert "local test tiles" in page.inner_text("#map-legend")
    screenshot(page, "map")
    # the urgent marker opens the section view at the dip, with the measure-set channels and the report links
    page.click(f"#map-svg .map-marker[data-peak='{min(peaks, key=lambda p: abs(p - DIP_AT_M))}']")
    page.wait_for_url(lambda u: f"/lines/{LINE}/sections/S1-S2#at=" in u)
    page.wait_for_selector("#channels-plot .main-svg")
    names = page.evaluate("(document.getElementById('channels-plot').data || []).filter(t => t.meta && t.meta.role === 'channel').map(t => t.meta.column)")
    assert set(names) == {"vertical_versine_mm", "lateral_versine_mm", "ride_vertical_mps2", "ride_lateral_mps2"}
    assert page.get_attribute("#report-pdf", "href") == f"/api/v1/runs/{e2e['run']['id']}/report.pdf"
    screenshot(page, "section_channels")
    assert blocked == [], f"requests left localhost: {blocked}"


def test_map_without_the_tile_server_still_draws(page, e2e):
    srv, tiles = e2e["server"], e2e["tiles"]
    blocked = _offline(page, [srv.base_url])  # the tile server is now unreachable too
    login(page, srv.base_url, ENGINEER)
    page.goto(f"{srv.base_url}/lines/{LINE}/map")
    page.wait_for_selector("#map-svg .map-marker", state="attached")
    assert page.eval_on_selector_all("#map-svg .map-section", "ns => ns.length") == 2
    page.click("#map-zoom-in")
    page.click("#map-reset")
    assert page.eval_on_selector_all("#map-svg .map-marker", "ns => ns.length") >= 1
    assert blocked and all(u.startswith(tiles.base) for u in blocked)


def test_line_and_run_pages_link_the_reports(page, e2e):
    srv, run = e2e["server"], e2e["run"]
    _offline(page, [srv.base_url])
    login(page, srv.base_url, ENGINEER)
    page.goto(srv.base_url + "/")
    page.wait_for_selector(f"#map-link-{LINE}")
    assert page.get_attribute(f"#line-report-{LINE}-pdf", "href") == f"/api/v1/lines/{LINE}/report.pdf"
    page.goto(f"{srv.base_url}/runs/{run['id']}")
    page.wait_for_selector("#report-pdf")
    page.wait_for_selector("#channels-plot .main-svg")
    with page.expect_download() as dl:
        page.click("#report-csv")
    rows = [x for x in Path(dl.value.path()).read_text().splitlines() if not x.startswith("#")]
    assert rows[0].startswith("location_kmm,") and len(rows) > 1
    page.goto(f"{srv.base_url}/lines/{LINE}/map")
    page.wait_for_selector("#line-report-pdf")
    page.fill("#report-from", "2026-12-01")
    page.dispatch_event("#report-from", "change")
    assert page.get_attribute("#line-report-pdf", "href") == f"/api/v1/lines/{LINE}/report.pdf?from=2026-12-01"
    r = httpx.get(srv.base_url + f"/api/v1/lines/{LINE}/report.pdf?from=2026-12-01",
                  headers={"X-API-Key": srv.api_key}, timeout=60)
    assert r.status_code == 200 and len(PdfReader(io.BytesIO(r.content)).pages) >= 2
    # the measure set is the engineer's to choose
    page.wait_for_selector("#measure-set-select")
    assert page.input_value("#measure-set-select") == "jp-versine"


def test_admin_sees_alert_records_and_configuration(page, e2e):
    srv = e2e["server"]
    _offline(page, [srv.base_url])
    login(page, srv.base_url, ADMIN)
    page.goto(f"{srv.base_url}/lines/{LINE}/map")
    page.wait_for_selector("#alert-records tbody tr[data-status='sent']")
    assert page.input_value("#alert-webhooks") == e2e["hook"].url
    page.fill("#alert-dedup", "-5")
    page.click("#alert-save")
    page.wait_for_selector("#alert-config-msg .message.error")
    assert "dedup_m" in page.inner_text("#alert-config-msg")
    screenshot(page, "map_alerts_admin")
    login(page, srv.base_url, ENGINEER)
    page.goto(f"{srv.base_url}/lines/{LINE}/map")
    page.wait_for_selector("#alert-records")
    assert page.query_selector("#alert-config") is None

