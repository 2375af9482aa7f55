"""The FastAPI application: REST API under /api/v1 (contract: docs/api.md), its interactive docs, the dashboard
pages and their static files.

Around every route (outermost first): security headers, admission control (lanes, fast 503, per-client
limit; :mod:`trackscope.api.admission`), the request guard (URL and JSON body checks), the retry of safe
requests whose database connection dropped (:mod:`trackscope.api.middleware`), and the exception handlers
(:mod:`trackscope.api.errors`)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from importlib import resources
from pathlib import Path
from urllib.parse import quote

import anyio.to_thread
from fastapi import FastAPI, HTTPException, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response

from trackscope import __version__
from trackscope.api import errors
from trackscope.api.admission import Admission, AdmissionControl
from trackscope.api.deps import CurrentUser, has_session
from trackscope.api.middleware import DbRetry, RequestGuard, SecurityHeaders, build_csp, inline_script_hashes
from trackscope.api.routes.geometry import tile_origins
from trackscope.api.routes import api_router
from trackscope.auth import accounts
from trackscope.config import get_settings, secure_data_dir

log = logging.getLogger("trackscope.api")

PAGES = {
    "/": "lines.html",
    "/runs": "runs.html",
    "/upload": "upload.html",
    "/runs/{run_id}": "run.html",
    "/lines/{code}/sections/{section}": "section.html",
    "/lines/{code}/map": "map.html",
}
OPENAPI_URL = "/api/v1/openapi.json"
#: Swagger UI / ReDoc files, served from the installed ``fastapi_offline`` package (no CDN).
DOCS_ASSETS_URL = "/api/docs/assets"
DOCS_ASSETS = {"swagger-ui-bundle.js": "application/javascript", "swagger-ui.css": "text/css",
               "redoc.standalone.js": "application/javascript", "favicon.png": "image/png"}
_CACHE = {"Cache-Control": "public, max-age=86400"}


def create_app(db_url: str | None = None) -> FastAPI:
    """Build the app for ``db_url`` (default: the configured database). Does not migrate."""
    settings = get_settings()

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        # One thread per request the lanes admit at once (the limiter belongs to the running event loop).
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.web_threads
        _app.state.validation_slots = asyncio.Semaphore(settings.upload_concurrency)
        yield

    app = FastAPI(
        lifespan=lifespan,
        title="TrackScope",
        version=__version__,
        description="Track geometry from in-service vehicle responses. Authenticate with the session cookie "
                    "(POST /api/v1/auth/login; state-changing requests then need the X-CSRF-Token header) or "
                    "the X-API-Key header.",
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.db_url = db_url or settings.db_url
    app.state.admission = Admission(settings)
    app.state.csp = build_csp(settings.csp_extra)
    # The dashboard pages also allow eval (still no inline script and no other origin); everything else, the
    # login page included, gets the strict policy. The pages' own scripts no longer need it (plotly.js's
    # "basic" bundle has no WebGL traces, whose regl compiled draw calls with Function()), but Playwright's
    # wait_for_function in the browser tests and the first-render benchmark does: docs/service.md.
    # The map page may draw tiles from the configured tile server (TRACKSCOPE_MAP_TILE_URL): its origin only.
    app.state.page_csp = build_csp(settings.csp_extra, script_src=["'unsafe-eval'"],
                                   img_src=tile_origins(settings.map_tile_url))
    secure_data_dir(settings)
    accounts.dummy_hash()  # now, so that the first login of an unknown user takes no longer than others
    app.include_router(api_router)
    errors.install(app)
    _add_docs(app)
    _add_pages(app, settings.frontend_dir)
    # add_middleware wraps: the last added is the outermost.
    app.add_middleware(DbRetry)
    app.add_middleware(RequestGuard, max_json_bytes=settings.max_json_kb * 1024)
    app.add_middleware(AdmissionControl, admission=app.state.admission)
    app.add_middleware(SecurityHeaders, csp=app.state.csp, hsts=settings.cookie_secure)
    return app


def _with_inline_scripts(page: HTMLResponse) -> HTMLResponse:
    """A library-built page whose inline scripts are allowed by their hashes (nothing else inline)."""
    page.headers["Content-Security-Policy"] = build_csp(get_settings().csp_extra,
                                                        script_src=inline_script_hashes(page.body.decode()))
    return page


def _add_docs(app: FastAPI) -> None:
    """The OpenAPI schema (logged-in users and API keys) and its Swagger UI / ReDoc pages (logged-in users),
    with their JavaScript and CSS served locally."""
    assets = resources.files("fastapi_offline") / "static"

    @app.get(OPENAPI_URL, include_in_schema=False)
    def openapi_schema(p: CurrentUser):
        return JSONResponse(app.openapi())

    @app.get("/api/docs", include_in_schema=False)
    def docs_page(request: Request):
        if not has_session(request):
            return RedirectResponse("/login?next=%2Fapi%2Fdocs", status_code=302)
        return _with_inline_scripts(get_swagger_ui_html(
            openapi_url=OPENAPI_URL, title="TrackScope API", swagger_js_url=f"{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS_URL}/swagger-ui.css", swagger_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png"))

    @app.get("/api/redoc", include_in_schema=False)
    def redoc_page(request: Request):
        if not has_session(request):
            return RedirectResponse("/login?next=%2Fapi%2Fredoc", status_code=302)
        return _with_inline_scripts(get_redoc_html(
            openapi_url=OPENAPI_URL, title="TrackScope API", redoc_js_url=f"{DOCS_ASSETS_URL}/redoc.standalone.js",
            redoc_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png", with_google_fonts=False))

    @app.get(DOCS_ASSETS_URL + "/{name}", include_in_schema=False)
    def docs_asset(name: str):
        if name not in DOCS_ASSETS:
            raise HTTPException(404, "not found")
        return Response((assets / name).read_bytes(), media_type=DOCS_ASSETS[name], headers=_CACHE)


def _page_file(frontend: Path, name: str) -> Path:
    path = frontend / name
    if not path.is_file():
        raise HTTPException(404, f"page {name} is not installed (frontend/ missing?)")
    return path


def vendor_files(frontend: Path) -> dict[str, dict]:
    """The JavaScript files listed in frontend/vendor/vendor.json, by name (none when it is missing)."""
    try:
        files = json.loads((frontend / "vendor" / "vendor.json").read_text(encoding="utf-8"))["files"]
    except (OSError, ValueError, KeyError):
        return {}
    return {name: spec for name, spec in files.items() if name.endswith(".js")}


def _add_pages(app: FastAPI, frontend: Path) -> None:
    """HTML pages from frontend/ (redirect to /login without a session) and /static."""

    @app.get("/login", include_in_schema=False)
    def login_page():
        return FileResponse(_page_file(frontend, "login.html"), media_type="text/html")

    def make_page(name: str):
        def page(request: Request):
            if not has_session(request):
                target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
                return RedirectResponse(f"/login?next={quote(target, safe='')}", status_code=302)
            return FileResponse(_page_file(frontend, name), media_type="text/html",
                                headers={"Cache-Control": "no-store", "Content-Security-Policy": app.state.page_csp})

        page.__name__ = f"page_{name.split('.')[0]}"
        return page

    for route, name in PAGES.items():
        app.get(route, include_in_schema=False)(make_page(name))

    # Third-party browser files (frontend/vendor/vendor.json: package, version, sha256, licence), the chart
    # library among them: plotly.js's "basic" partial bundle, 1.2 MB instead of the full 4.6 MB one.
    vendor = frontend / "vendor"
    vendor_js = set(vendor_files(frontend))

    @app.get("/static/vendor/{name}", include_in_schema=False)
    def vendor_file(name: str):
        if name not in vendor_js or not (vendor / name).is_file():
            raise HTTPException(404, "not found")
        return FileResponse(str(vendor / name), media_type="application/javascript", headers=_CACHE)

    @app.get("/static/{path:path}", include_in_schema=False)
    def static(path: str):
        root = frontend.resolve()
        try:
            target = (root / path).resolve()
            found = root in target.parents and target.is_file()
        except (ValueError, OSError):  # NUL byte, name too long, ...
            found = False
        if not found:
            raise HTTPException(404, "not found")
        return FileResponse(target)
