"""The FastAPI application: REST API under /api/v1 (contract: docs/api.md) and the dashboard pages."""

from __future__ import annotations

import logging
from pathlib import Path
from urllib.parse import quote

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from trackscope import __version__
from trackscope.config import get_settings

log = logging.getLogger("trackscope.api")

PAGES = {
    "/": "lines.html",
    "/runs": "runs.html",
    "/upload": "upload.html",
    "/runs/{run_id}": "run.html",
    "/lines/{code}/sections/{section}": "section.html",
}


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = [str(x) for x in err.get("loc", ()) if x not in ("body",)]
        where = " ".join(loc) if loc else "request"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def create_app(db_url: str | None = None) -> FastAPI:
    """Build the app for ``db_url`` (default: the configured database). Does not migrate."""
    from trackscope.api import routes

    settings = get_settings()
    app = FastAPI(
        title="TrackScope",
        version=__version__,
        description="Track geometry from in-service vehicle responses. Authenticate with the session cookie "
                    "(POST /api/v1/auth/login) or the X-API-Key header.",
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.db_url = db_url or settings.db_url
    app.include_router(routes.router, prefix="/api/v1")

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError):
        return JSONResponse({"detail": _validation_message(exc)}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_request: Request, exc: StarletteHTTPException):
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": "internal server error"}, status_code=500)

    _add_docs(app)
    _add_pages(app, settings.frontend_dir)
    return app


def _add_docs(app: FastAPI) -> None:
    """The OpenAPI page and schema, for logged-in users and API keys only."""
    from fastapi import Depends
    from fastapi.openapi.docs import get_swagger_ui_html

    from trackscope.api.security import Principal, current_principal

    @app.get("/api/v1/openapi.json", include_in_schema=False)
    def openapi_schema(p: Principal = Depends(current_principal)):
        return JSONResponse(app.openapi())

    @app.get("/api/docs", include_in_schema=False)
    def docs_page(request: Request):
        if not _has_session(request):
            return RedirectResponse("/login?next=%2Fapi%2Fdocs", status_code=302)
        return get_swagger_ui_html(openapi_url="/api/v1/openapi.json", title="TrackScope API")


def _has_session(request: Request) -> bool:
    from trackscope.api.security import SESSION_COOKIE, session_principal
    from trackscope.db.session import get_sessionmaker

    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        return False
    with get_sessionmaker(request.app.state.db_url)() as db:
        return session_principal(db, token) is not None


def _page_file(frontend: Path, name: str) -> Path:
    path = frontend / name
    if not path.is_file():
        raise HTTPException(404, f"page {name} is not installed (frontend/ missing?)")
    return path


def _add_pages(app: FastAPI, frontend: Path) -> None:
    """HTML pages from frontend/ (redirect to /login without a session) and /static."""

    @app.get("/login", include_in_schema=False)
    def login_page():
        return FileResponse(_page_file(frontend, "login.html"), media_type="text/html")

    def make_page(name: str):
        def page(request: Request):
            if not _has_session(request):
                target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
                return RedirectResponse(f"/login?next={quote(target, safe='')}", status_code=302)
            return FileResponse(_page_file(frontend, name), media_type="text/html",
                                headers={"Cache-Control": "no-store"})

        page.__name__ = f"page_{name.split('.')[0]}"
        return page

    for route, name in PAGES.items():
        app.get(route, include_in_schema=False)(make_page(name))

    @app.get("/static/vendor/plotly.min.js", include_in_schema=False)
    def plotly_js():
        import plotly

        path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
        if not path.is_file():
            raise HTTPException(404, "plotly.min.js not found in the installed plotly package")
        return FileResponse(path, media_type="application/javascript",
                            headers={"Cache-Control": "public, max-age=86400"})

    @app.get("/static/{path:path}", include_in_schema=False)
    def static(path: str):
        root = frontend.resolve()
        target = (root / path).resolve()
        if root not in target.parents or not target.is_file():
            raise HTTPException(404, "not found")
        return FileResponse(target)
