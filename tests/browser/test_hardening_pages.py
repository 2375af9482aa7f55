"""Security headers the pages satisfy, and a login that only follows same-origin paths (issue 11 §4, §5), in
headless Chromium against the real server: no Content-Security-Policy violation on any dashboard page
(plots drawn), nor on the API docs; ``next=`` that would leave the site leads to the home page instead."""

from __future__ import annotations

import subprocess
import time

import httpx
import pytest

from .conftest import ENGINEER, _trackscope, login

CSP_PROBE = """document.addEventListener('securitypolicyviolation', (e) => {
  (window.__csp = window.__csp || []).push(`${e.violatedDirective} ${e.blockedURI} ${e.sourceFile}:${e.lineNumber}`);
});"""


@pytest.fixture(scope="module")
def analysed_run(server, tmp_path_factory):
    """A line with two stations and a simulated run (no line placement), analysed by the embedded worker."""
    line = {"code": "CSP1", "name": "CSP test", "stations": [{"code": "A", "chainage_m": 0.0},
                                                              {"code": "B", "chainage_m": 800.0}]}
    status, body = server.request("POST", "/api/v1/lines", line)
    assert status == 201, body
    log = tmp_path_factory.mktemp("csp") / "csp.csv.gz"
    subprocess.run([*_trackscope(), "simulate", "--out", str(log), "--length-m", "800", "--seed", "21"], check=True,
                   capture_output=True, timeout=300)
    r = httpx.post(f"{server.base_url}/api/v1/runs", headers={"X-API-Key": server.api_key}, timeout=120,
                   files={"file": ("csp.csv.gz", log.read_bytes())})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        status, body = server.request("GET", f"/api/v1/runs/{run_id}")
        if body["status"] in ("done", "failed"):
            break
        time.sleep(1)
    assert body["status"] == "done", body
    return run_id


def _violations(page) -> list[str]:
    return page.evaluate("window.__csp || []")


def test_no_csp_violations_on_the_dashboard_pages(browser_context, server, analysed_run):
    page = browser_context.new_page()
    page.add_init_script(CSP_PROBE)
    console: list[str] = []
    page.on("console", lambda msg: console.append(msg.text) if "Content Security Policy" in msg.text else None)
    try:
        page.goto(server.base_url + "/login")
        assert _violations(page) == []
        login(page, server.base_url, ENGINEER)
        for path in ("/", "/runs", f"/runs/{analysed_run}", "/upload", "/lines/CSP1/sections/A-B",
                     "/api/docs", "/api/redoc"):
            resp = page.goto(server.base_url + path)
            assert resp.status == 200, path
            assert "frame-ancestors 'none'" in resp.headers["content-security-policy"]
            page.wait_for_load_state("networkidle")
            if path == f"/runs/{analysed_run}":
                page.wait_for_selector(".js-plotly-plot", timeout=30_000)  # the plots are drawn under the CSP
            if path == "/api/docs":
                page.wait_for_selector(".swagger-ui .info", timeout=30_000)
            found = _violations(page)
            if path == "/api/redoc":
                # ReDoc always shows its maker's logo from their CDN; the policy blocks it on purpose (the
                # service loads nothing from other sites). Nothing else may be refused.
                found = [v for v in found if not v.startswith("img-src https://cdn.redoc.ly/")]
            assert found == [], (path, found)
        assert [c for c in console if "cdn.redoc.ly" not in c] == [], console
    finally:
        page.close()


def _login_with_next(browser_context, server, next_query: str) -> str:
    """Log in on ``/login?next=<next_query>``; returns the URL the page went to."""
    page = browser_context.new_page()
    try:
        page.context.clear_cookies()
        page.goto(f"{server.base_url}/login?next={next_query}")
        page.fill("#username", ENGINEER[0])
        page.fill("#password", ENGINEER[1])
        page.click("#login-submit")
        page.wait_for_url(lambda u: "/login" not in u)
        return page.url
    finally:
        page.close()


@pytest.mark.parametrize("target", ["/%09/example.invalid/x", "//example.invalid/x", "/%5Cexample.invalid",
                                    "https://example.invalid/", "javascript:alert(1)", "/%0a/example.invalid"])
def test_login_next_never_leaves_the_site(browser_context, server, target):
    url = _login_with_next(browser_context, server, target)
    assert url.startswith(server.base_url + "/") and "example.invalid" not in url, url


def test_login_next_follows_a_same_origin_path(browser_context, server):
    url = _login_with_next(browser_context, server, "%2Fruns%3Fstatus%3Ddone%23top")
    assert url == f"{server.base_url}/runs?status=done#top"
