"""Hostile input answers a clear 4xx on SQLite and PostgreSQL alike (issue 11 §3), never a 500, and nothing
is stored: integers beyond 64 bits, non-finite or absurd ranges, NUL in paths, queries, JSON and metadata,
deep nesting, year-1 timestamps, non-Latin-1 file names (RFC 5987), and the headers on every response."""

from __future__ import annotations

import io
import json
import re
from urllib.parse import quote

import pytest
from conftest import login, make_log, multipart_log
from sqlalchemy import func, select
from test_service_results import LINE, fake_result, stored_run, write

from trackscope.db import models as m
from trackscope.db.session import session_scope

BIG = "99999999999999999999"  # > 2**64
DEEP = "[" * 200_000 + "]" * 200_000


def n_rows(url, model) -> int:
    with session_scope(url) as db:
        return int(db.scalar(select(func.count()).select_from(model)))


def client_error(r, *, status: int | None = None) -> str:
    """Assert a 4xx with a one-line JSON message; returns the message."""
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
    if status is not None:
        assert r.status_code == status, (r.status_code, r.text[:300])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail and "\n" not in detail
    return detail


@pytest.fixture()
def result_run(client, service_db, tmp_path):
    run_id = stored_run(service_db, tmp_path)
    write(service_db, run_id, fake_result())
    return run_id


@pytest.fixture()
def admin_key(service_db):
    from trackscope.auth.accounts import create_api_key

    with session_scope(service_db) as db:
        return create_api_key(db, "admin-key", "admin")[1]


def _routes_with_id_params(app) -> list[tuple[str, str]]:
    """(method, path) of every documented API operation with an integer in its path (BIG there, the stored
    line T1 for the other path parameters, so that they do not answer 404 first)."""
    out = []
    for path, ops in app.openapi()["paths"].items():
        for method, op in ops.items():
            params = {p["name"]: p.get("schema", {}) for p in op.get("parameters", []) if p.get("in") == "path"}
            ints = [name for name, schema in params.items() if schema.get("type") == "integer"]
            if not ints:
                continue
            url = path
            for name in params:
                url = url.replace("{" + name + "}", BIG if name in ints else "T1")
            out.append((method.upper(), url))
    return out


def test_integers_beyond_64_bits_in_every_id_route_and_offset(client, admin_key, result_run):
    h = {"X-API-Key": admin_key}
    routes = _routes_with_id_params(client.app)
    paths = {p for _, p in routes}
    for must in (f"/api/v1/runs/{BIG}", f"/api/v1/runs/{BIG}/profile", f"/api/v1/runs/{BIG}/profile.csv",
                 f"/api/v1/runs/{BIG}/sections", f"/api/v1/admin/apikeys/{BIG}"):
        assert must in paths, must
    for method, path in routes:
        kwargs = {"json": {}} if method in ("POST", "PATCH", "PUT") else {}
        r = client.request(method, path, headers=h, **kwargs)
        detail = client_error(r)
        # a typed id says its range; a route that types it loosely still answers 4xx (404, or 422 from the
        # database's own refusal)
        assert r.status_code == 404 or "2147483647" in detail or "out of range" in detail, (method, path, detail)
        if path.startswith(("/api/v1/runs/", "/api/v1/admin/apikeys/")):
            assert r.status_code == 422, (method, path, detail)
    msg = client_error(client.get("/api/v1/runs?offset=9223372036854775808", headers=h), status=422)
    assert "offset" in msg
    assert client.get("/api/v1/runs?offset=9223372036854775807", headers=h).json()["items"] == []
    client_error(client.get("/api/v1/admin/jobs?limit=9223372036854775808", headers=h), status=422)
    # the largest id the columns hold is a plain 404
    client_error(client.get("/api/v1/runs/2147483647", headers=h), status=404)


@pytest.mark.parametrize("query", ["from_m=nan", "to_m=inf", "from_m=-inf", "from_m=-1e308", "to_m=1e308",
                                   "from_m=1e308&to_m=inf", "from_m=NaN&to_m=NaN"])
def test_non_finite_and_absurd_ranges(client, result_run, query):
    h = {"X-API-Key": client.view_key}
    for route in ("profile", "profile.csv"):
        msg = client_error(client.get(f"/api/v1/runs/{result_run}/{route}?{query}", headers=h), status=422)
        assert "from_m" in msg or "to_m" in msg
    # the same on a line's reference profile (the line need not even exist: refused before the look-up)
    client_error(client.get(f"/api/v1/lines/DEMO/reference/profile?{query}", headers=h), status=422)
    ok = client.get(f"/api/v1/runs/{result_run}/profile?from_m=-1e9&to_m=1e9", headers=h)
    assert ok.status_code == 200 and ok.json()["n_points"] == 4001


def test_nul_and_control_characters_in_urls(client):
    h = {"X-API-Key": client.view_key}
    assert client_error(client.get("/static/%00"), status=400)  # no login needed
    client_error(client.get("/static/a%00b.js"), status=400)
    client_error(client.get("/static/" + "a" * 5000), status=404)  # name too long for the file system
    for path in ("/api/v1/lines/%00", "/api/v1/lines/a%00b/sections/x", "/api/v1/lines/T1/sections/%00",
                 "/runs/1%0a", "/api/v1/runs?line=%00", "/api/v1/runs?status=queued%00"):
        client_error(client.get(path, headers=h), status=400)


def test_nul_in_json_bodies_of_every_kind(client, admin_key, service_db):
    h = {"X-API-Key": admin_key}
    before = {model: n_rows(service_db, model) for model in (m.User, m.Line, m.Vehicle, m.ApiKey)}
    cases = [
        ("/api/v1/auth/login", {"username": "eng\u0000", "password": "x"}),
        ("/api/v1/lines", {**LINE, "code": "T\u00001"}),
        ("/api/v1/lines", {**LINE, "stations": [{**LINE["stations"][0], "name": "A\u0000"}, *LINE["stations"][1:]]}),
        ("/api/v1/vehicles", {"name": "v\u0000", "params": {"base": "narrow-gauge-local"}}),
        ("/api/v1/admin/users", {"username": "u\u0000", "password": "pw-123456", "role": "viewer"}),
        ("/api/v1/admin/apikeys", {"name": "k\u0000", "role": "viewer"}),
        ("/api/v1/admin/apikeys", {"name": "k", "role": "viewer", "device": "d\u0000"}),
    ]
    for path, body in cases:
        assert "NUL" in client_error(client.post(path, json=body, headers=h), status=422), path
    # an escaped backslash followed by "u0000" is ordinary text, not NUL
    r = client.post("/api/v1/vehicles", json={"name": "v\\u0000", "params": {"base": "narrow-gauge-local"}},
                    headers=h)
    assert r.status_code == 201, r.text
    after = {model: n_rows(service_db, model) for model in before}
    assert after[m.Vehicle] == before[m.Vehicle] + 1
    assert {k: v for k, v in after.items() if k is not m.Vehicle} == {k: v for k, v in before.items()
                                                                       if k is not m.Vehicle}


def test_deep_nesting_and_oversized_json(client, result_run, monkeypatch, service_db):
    h = {"X-API-Key": client.eng_key}
    msg = client_error(client.post("/api/v1/lines", content=DEEP, headers={**h, "content-type": "application/json"}),
                       status=422)
    assert "nested" in msg
    client_error(client.patch(f"/api/v1/runs/{result_run}", content=DEEP,
                              headers={**h, "content-type": "application/json"}), status=422)
    files, form = multipart_log(make_log(12, seed=70))
    form["metadata"] = DEEP
    assert "nested" in client_error(client.post("/api/v1/runs", files=files, data=form, headers=h), status=422)
    assert n_rows(service_db, m.Run) == 1


def test_metadata_nul_year_one_and_nothing_stored(client, service_db):
    h = {"X-API-Key": client.eng_key}
    log = make_log(12, seed=71)
    for meta, word in (({"train": "EMU\u00009"}, "NUL"), ({"line\u0000": "x"}, "NUL"),
                       ({"started_at": "0001-01-01T00:00:00+00:00"}, "1970"),
                       ({"started_at": "9999-12-31T23:59:59+00:00"}, "1970")):
        files, form = multipart_log(log, "a.csv", meta)
        assert word in client_error(client.post("/api/v1/runs", files=files, data=form, headers=h), status=422)
    assert n_rows(service_db, m.Run) == 0


def _multipart(data: bytes, disposition: str) -> tuple[bytes, str]:
    boundary = "tsboundary7"
    body = (f"--{boundary}\r\nContent-Disposition: {disposition}\r\nContent-Type: application/octet-stream\r\n\r\n"
            ).encode() + data + f"\r\n--{boundary}--\r\n".encode()
    return body, f"multipart/form-data; boundary={boundary}"


def test_non_latin1_file_names_plain_and_rfc5987(client, service_db, tmp_path):
    h = {"X-API-Key": client.eng_key}
    name = "試験走行.csv"
    files, form = multipart_log(make_log(12, seed=72), name)
    r = client.post("/api/v1/runs", files=files, data=form, headers=h)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    body, ctype = _multipart(make_log(12, seed=73), f"form-data; name=\"file\"; filename*=UTF-8''{quote('走行2.csv')}")
    r2 = client.post("/api/v1/runs", content=body, headers={**h, "content-type": ctype})
    assert r2.status_code == 201, r2.text
    body, ctype = _multipart(make_log(12, seed=74), 'form-data; name="file"; filename="a\x01b\x7fc.csv"')
    r3 = client.post("/api/v1/runs", content=body, headers={**h, "content-type": ctype})
    assert r3.status_code == 201, r3.text
    with session_scope(service_db) as db:
        names = {run.id: run.filename for run in db.scalars(select(m.Run))}
    assert names == {run_id: name, r2.json()["id"]: "走行2.csv", r3.json()["id"]: "abc.csv"}
    # the profile CSV of a run with such a name downloads, with an ASCII fallback and the exact name
    write(service_db, run_id, fake_result())
    csv = client.get(f"/api/v1/runs/{run_id}/profile.csv", headers={"X-API-Key": client.view_key})
    assert csv.status_code == 200, csv.text
    disposition = csv.headers["content-disposition"]
    assert disposition.startswith('attachment; filename="')
    assert f"filename*=UTF-8''{quote('試験走行_profile.csv')}" in disposition
    disposition.encode("latin-1")
    assert csv.text.splitlines()[0].startswith("distance_m")


def test_security_headers_on_pages_api_errors_and_static(client):
    csrf = login(client, "view", "view-pass")
    assert csrf
    for path in ("/", "/runs", "/login", "/api/v1/health", "/api/v1/runs", "/static/css/app.css", "/api/v1/runs/0",
                 "/static/%00", "/api/docs"):
        r = client.get(path, follow_redirects=False)
        assert r.headers["x-content-type-options"] == "nosniff", path
        assert r.headers["x-frame-options"] == "DENY", path
        csp = r.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and "script-src 'self'" in csp and "'unsafe-inline'" not in \
            csp.split("script-src", 1)[1].split(";")[0], path
        # eval only where plotly's WebGL traces need it: the dashboard pages
        assert ("'unsafe-eval'" in csp) == (path in ("/", "/runs")), path
        assert r.headers["referrer-policy"] == "same-origin"
    # the library-built docs page allows exactly its own inline script by hash
    docs = client.get("/api/docs")
    assert docs.status_code == 200 and re.search(r"script-src 'self' 'sha256-[A-Za-z0-9+/=]+'",
                                                 docs.headers["content-security-policy"])
    assert "'unsafe-inline'" not in docs.headers["content-security-policy"].split("script-src", 1)[1].split(";")[0]


def test_wrong_content_length_and_bad_multipart_are_4xx(client):
    h = {"X-API-Key": client.eng_key}
    client_error(client.post("/api/v1/runs", content=b"x", headers={**h, "content-type": "text/plain"}), status=422)
    body, ctype = _multipart(b"\x1f\x8b" + bytes(200), 'form-data; name="file"; filename="z.csv.gz"')
    assert "gzip" in client_error(client.post("/api/v1/runs", content=body, headers={**h, "content-type": ctype}),
                                  status=422)
    r = client.post("/api/v1/runs", content=io.BytesIO(b"--x\r\n").read(),
                    headers={**h, "content-type": "multipart/form-data; boundary=x"})
    client_error(r, status=422)
    body = json.dumps({"username": "a" * 101, "password": "x"})
    client_error(client.post("/api/v1/auth/login", content=body, headers={"content-type": "application/json"}),
                 status=422)


def test_the_same_recording_recompressed_or_plain_is_the_same_run(client, service_db):
    import gzip

    h = {"X-API-Key": client.eng_key}
    plain = make_log(12, seed=75)
    first = client.post("/api/v1/runs", files={"file": ("a.csv.gz", gzip.compress(plain, 9))}, headers=h)
    assert first.status_code == 201, first.text
    crlf = b"\xef\xbb\xbf" + plain.replace(b"\n", b"\r\n") + b"\r\n\r\n"
    for name, data in (("a.csv", plain), ("b.csv.gz", gzip.compress(plain, 1)), ("c.csv", crlf),
                       ("d.csv.gz", gzip.compress(plain[:5000]) + gzip.compress(plain[5000:]))):
        r = client.post("/api/v1/runs", files={"file": (name, data)}, headers=h)
        assert r.status_code == 200 and r.json()["duplicate"] is True and r.json()["id"] == first.json()["id"], name
        assert "same recording" in r.json()["message"]
    other = client.post("/api/v1/runs", files={"file": ("e.csv", plain.replace(b"test-phone", b"test-phone-2"))},
                        headers=h)
    assert other.status_code == 201  # another content is another run
    assert n_rows(service_db, m.Run) == 2


def test_every_range_route_refuses_non_finite_and_absurd_bounds(client, result_run):
    """Routes with from_m/to_m that other modules add (channels, condition, ...) answer 4xx too."""
    h = {"X-API-Key": client.view_key}
    routes = []
    for path, ops in client.app.openapi()["paths"].items():
        op = ops.get("get")
        if op and any(p["name"] == "from_m" for p in op.get("parameters", [])):
            routes.append(path.replace("{run_id}", str(result_run)).replace("{code}", "T1"))
    assert f"/api/v1/runs/{result_run}/profile" in routes and len(routes) >= 4, routes
    for path in routes:
        for query in ("from_m=nan", "to_m=inf", "from_m=-1e308", "from_m=1e308&to_m=1e308"):
            r = client.get(f"{path}?{query}", headers=h)
            client_error(r)
            assert r.status_code in (404, 409, 422), (path, query, r.status_code, r.text[:200])
