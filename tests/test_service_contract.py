"""Contract tests: every response of a realistic session is valid against the app's own OpenAPI schema (the
pydantic models), the upload bodies are documented, and the interactive docs load only local assets."""

from __future__ import annotations

import json
import re

import jsonschema
import pytest
from conftest import login, make_log, multipart_log
from test_service_results import LINE, fake_result, write

from trackscope.auth.accounts import create_api_key
from trackscope.db.session import session_scope


@pytest.fixture()
def spec(client):
    r = client.get("/api/v1/openapi.json", headers={"X-API-Key": client.view_key})
    assert r.status_code == 200
    return r.json()


def _operation(spec, method: str, template: str) -> dict:
    return spec["paths"][template][method.lower()]


def check(spec, response, method: str, template: str) -> None:
    """Validate ``response``'s JSON body against the schema the app documents for it."""
    op = _operation(spec, method, template)
    documented = op["responses"].get(str(response.status_code))
    assert documented is not None, f"{method} {template}: status {response.status_code} not documented"
    schema = documented["content"]["application/json"]["schema"]
    jsonschema.validate(response.json(), {**schema, "components": spec["components"]},
                        cls=jsonschema.Draft202012Validator)


def test_every_response_matches_the_documented_schema(client, spec, service_db):
    eng = {"X-API-Key": client.eng_key}
    with session_scope(service_db) as db:
        admin = {"X-API-Key": create_api_key(db, "admin-key", "admin")[1]}
    calls = [("GET", "/api/v1/health", "/api/v1/health", None)]
    r = client.post("/api/v1/lines", json=LINE, headers=eng)
    check(spec, r, "POST", "/api/v1/lines")
    files, form = multipart_log(make_log(12, seed=71), "c.csv", {"line": "T1", "started_at": "2026-12-01T08:00:00Z"})
    up = client.post("/api/v1/runs", files=files, data=form, headers=eng)
    check(spec, up, "POST", "/api/v1/runs")
    run_id = up.json()["id"]
    check(spec, client.post("/api/v1/runs", files=files, data=form, headers=eng), "POST", "/api/v1/runs")  # 200
    write(service_db, run_id, fake_result())
    r = client.post("/api/v1/vehicles", json={"name": "emu-c", "params": {"base": "narrow-gauge-local"}}, headers=eng)
    check(spec, r, "POST", "/api/v1/vehicles")
    for path, template in [
        ("/api/v1/runs", "/api/v1/runs"),
        (f"/api/v1/runs/{run_id}", "/api/v1/runs/{run_id}"),
        (f"/api/v1/runs/{run_id}/profile?max_points=100", "/api/v1/runs/{run_id}/profile"),
        (f"/api/v1/runs/{run_id}/profile?max_points=100000&channel=lateral&kind=versine",
         "/api/v1/runs/{run_id}/profile"),
        (f"/api/v1/runs/{run_id}/profile?max_points=20", "/api/v1/runs/{run_id}/profile"),  # envelope level
        (f"/api/v1/runs/{run_id}/exceedances", "/api/v1/runs/{run_id}/exceedances"),
        (f"/api/v1/runs/{run_id}/psd", "/api/v1/runs/{run_id}/psd"),
        (f"/api/v1/runs/{run_id}/sections", "/api/v1/runs/{run_id}/sections"),
        ("/api/v1/lines", "/api/v1/lines"),
        ("/api/v1/lines/T1", "/api/v1/lines/{code}"),
        ("/api/v1/lines/T1/exceedances", "/api/v1/lines/{code}/exceedances"),
        ("/api/v1/lines/T1/sections/A-B", "/api/v1/lines/{code}/sections/{section}"),
        ("/api/v1/references", "/api/v1/references"),
        ("/api/v1/vehicles", "/api/v1/vehicles"),
        ("/api/v1/auth/me", "/api/v1/auth/me"),
        ("/api/v1/runs/424242", "/api/v1/runs/{run_id}"),  # 404 {"detail"}
        ("/api/v1/lines/NOPE", "/api/v1/lines/{code}"),
        (f"/api/v1/runs/{run_id}/profile?from_m=9&to_m=1", "/api/v1/runs/{run_id}/profile"),  # 422
    ]:
        calls.append(("GET", path, template, eng))
    for path, template in [("/api/v1/admin/users", "/api/v1/admin/users"),
                           ("/api/v1/admin/apikeys", "/api/v1/admin/apikeys"),
                           ("/api/v1/admin/jobs", "/api/v1/admin/jobs")]:
        calls.append(("GET", path, template, admin))
    for method, path, template, headers in calls:
        r = client.request(method, path, headers=headers)
        check(spec, r, method, template)
    r = client.post("/api/v1/admin/apikeys", json={"name": "k2", "role": "viewer"}, headers=admin)
    check(spec, r, "POST", "/api/v1/admin/apikeys")
    r = client.post("/api/v1/admin/users", json={"username": "u2", "password": "pw-123456"}, headers=admin)
    check(spec, r, "POST", "/api/v1/admin/users")
    r = client.patch(f"/api/v1/runs/{run_id}", content=json.dumps({"train": "EMU-9"}),
                     headers={**eng, "Content-Type": "application/json"})
    check(spec, r, "PATCH", "/api/v1/runs/{run_id}")
    client.cookies.clear()
    r = client.post("/api/v1/auth/login", json={"username": "eng", "password": "eng-pass"})
    check(spec, r, "POST", "/api/v1/auth/login")
    check(spec, client.post("/api/v1/auth/login", json={"username": "eng", "password": "no"}),
          "POST", "/api/v1/auth/login")


def test_contract_check_fails_for_an_undocumented_field(client, spec):
    """The check above can fail: a body with a field the schema does not have is refused."""
    r = client.get("/api/v1/health")
    body = {**r.json(), "surprise": 1}
    schema = _operation(spec, "GET", "/api/v1/health")["responses"]["200"]["content"]["application/json"]["schema"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(body, {**schema, "components": spec["components"]}, cls=jsonschema.Draft202012Validator)


def test_upload_bodies_are_documented_as_multipart(spec):
    for template, fields in (("/api/v1/runs", {"file", "metadata"}), ("/api/v1/lines/{code}/references", {"file"})):
        body = _operation(spec, "POST", template)["requestBody"]
        schema = body["content"]["multipart/form-data"]["schema"]
        assert body["required"] is True and set(schema["properties"]) == fields
        assert schema["properties"]["file"]["format"] == "binary" and "file" in schema["required"]
    patch = _operation(spec, "PATCH", "/api/v1/runs/{run_id}")["requestBody"]["content"]["application/json"]
    assert patch["schema"]["type"] == "object"
    # every JSON request body is a documented model
    login_body = _operation(spec, "POST", "/api/v1/auth/login")["requestBody"]["content"]["application/json"]
    assert login_body["schema"]["$ref"].endswith("/LoginIn")


@pytest.mark.parametrize("page", ["/api/docs", "/api/redoc"])
def test_docs_pages_use_only_local_assets(client, page):
    assert client.get(page, follow_redirects=False).status_code == 302
    login(client, "view", "view-pass")
    html = client.get(page).text
    urls = re.findall(r"""(?:src|href|url)\s*[=:]\s*['"]([^'"]+)['"]""", html)
    assert urls, html[:500]
    for url in urls:
        assert url.startswith("/"), f"{page} references {url}"  # no CDN, no other host
        if url.startswith("/api/docs/assets/"):
            r = client.get(url)
            assert r.status_code == 200 and len(r.content) > 1000, url
    assert "http://" not in html and "https://" not in html
    assert client.get("/api/docs/assets/../../../etc/passwd").status_code == 404
    assert client.get("/api/docs/assets/not-there.js").status_code == 404
