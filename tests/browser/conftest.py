"""Fixtures for the end-to-end dashboard tests: the real server, users, a line, a simulated run, Chromium.

The server is the real ``trackscope serve`` (SQLite in a temporary data directory, embedded worker),
started as a subprocess on a free localhost port. The browser is Debian's Chromium driven by
Playwright; nothing is downloaded at test time. Without /usr/bin/chromium the tests are skipped.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from trackscope.net import free_port

CHROMIUM = Path("/usr/bin/chromium")
BROWSER_ZONE = "Europe/Berlin"  # not the zone the test runs are recorded in (+09:00): both must show
AXE_VERSION = "4.14.1"          # axe-core from the npm registry (`npm pack`), cached in a gitignored folder
AXE_CACHE = Path(__file__).resolve().parent / ".cache"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
REPO = Path(__file__).resolve().parents[2]
SCREENSHOTS = Path(__file__).resolve().parent / "screenshots"  # gitignored (screenshots/, *.png)

ENGINEER = ("eng", "eng-password-1")
VIEWER = ("viewer", "viewer-password-1")
LINE_CODE = "BT1"

pytestmark = pytest.mark.browser


def pytest_collection_modifyitems(config, items):
    if CHROMIUM.exists():
        return
    skip = pytest.mark.skip(reason="Chromium not installed at /usr/bin/chromium (apt-get install chromium)")
    for item in items:
        if "tests/browser" in str(item.fspath).replace(os.sep, "/"):
            item.add_marker(skip)


def _trackscope() -> list[str]:
    exe = Path(sys.executable).with_name("trackscope")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "trackscope.cli"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("TRACKSCOPE_DATABASE_URL", None)  # SQLite in the data dir
    return env


def _cli(*args: str, data_dir: Path) -> str:
    proc = subprocess.run([*_trackscope(), *args, "--data-dir", str(data_dir)], env=_env(), capture_output=True,
                          text=True, timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"trackscope {' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()}")
    return proc.stdout


class Server:
    """The running service: base URL, data dir, an engineer API key, the log so far."""

    def __init__(self, base_url: str, data_dir: Path, proc: subprocess.Popen, log_path: Path):
        self.base_url = base_url
        self.data_dir = data_dir
        self.proc = proc
        self.log_path = log_path
        self.api_key: str | None = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def request(self, method: str, path: str, body: dict | None = None) -> tuple[int, object]:
        """JSON request authenticated with the engineer API key."""
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.base_url + path, data=data, method=method,
                                     headers={"X-API-Key": self.api_key or "", "Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                text = r.read().decode()
                return r.status, (json.loads(text) if text else None)
        except urllib.error.HTTPError as e:
            text = e.read().decode()
            try:
                return e.code, json.loads(text)
            except ValueError:
                return e.code, text


@contextlib.contextmanager
def running_server(data_dir: Path):
    """``trackscope serve`` on a free port with a fresh SQLite database, an engineer, a viewer and an API key.

    Shared by the ``server`` fixture and the review / benchmark scripts of this folder.
    """
    port = free_port()
    log_path = data_dir / "server.log"
    log = open(log_path, "w")
    proc = subprocess.Popen(
        [*_trackscope(), "serve", "--host", "127.0.0.1", "--port", str(port), "--data-dir", str(data_dir),
         "--no-demo", "--log-level", "warning"],
        env=_env(), stdout=log, stderr=subprocess.STDOUT, cwd=str(REPO))
    base = f"http://127.0.0.1:{port}"
    srv = Server(base, data_dir, proc, log_path)
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"trackscope serve exited ({proc.returncode}):\n{srv.log()}")
            try:
                with urllib.request.urlopen(base + "/api/v1/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"trackscope serve did not become healthy:\n{srv.log()}")
            time.sleep(0.3)
        _cli("user", "create", ENGINEER[0], "--role", "engineer", "--password", ENGINEER[1], data_dir=data_dir)
        _cli("user", "create", VIEWER[0], "--role", "viewer", "--password", VIEWER[1], data_dir=data_dir)
        out = _cli("apikey", "create", "--name", "browser-tests", data_dir=data_dir)
        keys = [tok for tok in out.split() if tok.startswith("ts_")]
        if not keys:
            raise RuntimeError(f"no API key in the output of `trackscope apikey create`: {out!r}")
        srv.api_key = keys[-1]
        yield srv
    finally:
        stop_process(proc)
        log.close()


def stop_process(proc: subprocess.Popen) -> None:
    """Terminate a server process, killing it when it has not exited after 15 s."""
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """The real service for the whole browser-test session (see :func:`running_server`)."""
    with running_server(tmp_path_factory.mktemp("trackscope-data")) as srv:
        yield srv


@pytest.fixture(scope="session")
def browser_context(tmp_path_factory):
    """Headless Debian Chromium with a fresh user-data directory (one context for the session)."""
    if not CHROMIUM.exists():
        pytest.skip("Chromium not installed at /usr/bin/chromium")
    from playwright.sync_api import sync_playwright

    user_data = tmp_path_factory.mktemp("chromium-profile")
    downloads = tmp_path_factory.mktemp("downloads")
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(user_data), executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
            viewport={"width": 1366, "height": 900}, accept_downloads=True, downloads_path=str(downloads),
            timezone_id=BROWSER_ZONE)
        ctx.set_default_timeout(20_000)
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture()
def page(browser_context):
    """A new tab; JavaScript errors on the page fail the test."""
    pg = browser_context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    yield pg
    pg.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def login(page, base_url: str, user: tuple[str, str]) -> None:
    """Log in through the login page (logs out first when another user is logged in)."""
    page.context.clear_cookies()
    page.goto(base_url + "/login")
    page.fill("#username", user[0])
    page.fill("#password", user[1])
    page.click("#login-submit")
    page.wait_for_url(lambda u: "/login" not in u)
    page.wait_for_selector("#current-user")


def screenshot(page, name: str) -> Path:
    """Full-page screenshot into tests/browser/screenshots/ (gitignored)."""
    SCREENSHOTS.mkdir(exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.evaluate("window.scrollTo(0, 0)")  # the sticky top bar would otherwise sit mid-page
    page.screenshot(path=str(path), full_page=True)
    return path


def plot_traces(page, element_id: str) -> list[dict]:
    """Names, roles and point counts of the traces plotly drew into #element_id."""
    return page.evaluate(
        """(id) => (document.getElementById(id).data || []).map((t) => ({
             name: t.name, role: t.meta && t.meta.role, channel: t.meta && t.meta.channel,
             n: (t.y || []).filter((v) => v !== null && v !== undefined).length }))""",
        element_id)


CHARTS = """() => [...document.querySelectorAll('.plot')].map((node) => {
  const full = node._fullData || [];
  return {
    id: node.id, drawn: node.classList.contains('js-plotly-plot'), said: !!node.querySelector(':scope > p'),
    traces: full.length,
    points: full.reduce((a, t) => a + (t.visible !== false && Array.isArray(t.y) ? t.y.length : 0), 0),
    // plotly draws a trace of a type its bundle lacks as a plain scatter, silently: compare with the request
    substituted: full.filter((t) => (t._input.type || 'scatter') !== t.type).map((t) => `${t._input.type} drawn as ${t.type}`),
  };
})"""


def charts(page) -> list[dict]:
    """Every chart placeholder of the page (``.plot``): drawn by plotly or replaced by a message, its traces and
    points, and any trace drawn as another type than it asked for (one the served plotly bundle lacks)."""
    return page.evaluate(CHARTS)


@pytest.fixture(scope="session")
def axe_source() -> str:
    """axe-core's axe.min.js: ``npm pack axe-core@AXE_VERSION`` once into tests/browser/.cache/ (gitignored)."""
    target = AXE_CACHE / f"axe-core-{AXE_VERSION}" / "axe.min.js"
    if not target.exists():
        npm = shutil.which("npm")
        if npm is None:
            pytest.skip("npm not installed: the accessibility check needs axe-core from the npm registry")
        AXE_CACHE.mkdir(exist_ok=True)
        proc = subprocess.run([npm, "pack", f"axe-core@{AXE_VERSION}", "--silent", "--pack-destination", str(AXE_CACHE)],
                              capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, f"npm pack axe-core@{AXE_VERSION} failed: {proc.stderr.strip()}"
        tgz = AXE_CACHE / f"axe-core-{AXE_VERSION}.tgz"
        with tarfile.open(tgz) as tar:
            member = tar.extractfile("package/axe.min.js")
            assert member is not None, "axe.min.js missing from the axe-core package"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(member.read())
        tgz.unlink()
    return target.read_text(encoding="utf-8")


def axe_violations(page, axe_js: str, impacts=("serious", "critical")) -> list[dict]:
    """Run axe-core on the page as it is now; the violations of the given impacts (id, impact, help, targets)."""
    if not page.evaluate("!!window.axe"):
        # Served from the page's own origin by the test (an inline script would break the pages'
        # Content-Security-Policy, which stays in force).
        if not getattr(page, "_axe_routed", False):
            page.route("**/__tests__/axe.min.js",
                       lambda route: route.fulfill(body=axe_js, content_type="application/javascript"))
            page._axe_routed = True
        origin = page.evaluate("location.origin")
        page.add_script_tag(url=f"{origin}/__tests__/axe.min.js")
    result = page.evaluate("""async () => { const r = await axe.run(document, {resultTypes: ['violations']});
        return r.violations.map((v) => ({id: v.id, impact: v.impact, help: v.help,
          targets: v.nodes.slice(0, 5).map((n) => n.target.join(' '))})); }""")
    return [v for v in result if v["impact"] in impacts]


def rects(page, selector: str) -> list[dict]:
    """Bounding client rects (x, y, w, h) and texts of the elements matching `selector`."""
    return page.evaluate("""(sel) => [...document.querySelectorAll(sel)].map((e) => { const r = e.getBoundingClientRect();
        return {x: r.left, y: r.top, w: r.width, h: r.height, right: r.right, bottom: r.bottom, text: e.textContent}; })""",
                         selector)


def overlap(a: dict, b: dict, tol: float = 0.5) -> bool:
    """True when two rects (from :func:`rects`) overlap by more than `tol` px in both directions."""
    return (min(a["right"], b["right"]) - max(a["x"], b["x"]) > tol
            and min(a["bottom"], b["bottom"]) - max(a["y"], b["y"]) > tol)


__all__ = ["ENGINEER", "VIEWER", "LINE_CODE", "BROWSER_ZONE", "login", "screenshot", "plot_traces", "axe_violations",
           "rects", "overlap"]
