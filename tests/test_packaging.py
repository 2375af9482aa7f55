"""A non-editable install works: the wheel carries the pages, migrations and demo data, and `trackscope serve`
run from it (outside the repository) migrates a fresh data directory and serves the pages and the API docs."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import httpx
import pytest
from conftest import REPO, free_port, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(REPO)], check=True, capture_output=True, timeout=300)
    (path,) = out.glob("trackscope-*.whl")
    return path


def test_wheel_carries_the_data_packages(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in ("trackscope/frontend/lines.html", "trackscope/frontend/js/api.js", "trackscope/frontend/css/app.css",
                   "trackscope/frontend/vendor/plotly-basic-4.1.1.min.js", "trackscope/frontend/vendor/vendor.json",
                   "trackscope/frontend/vendor/LICENSE-plotly.js.txt",
                   "trackscope/migrations/env.py", "trackscope/migrations/alembic.ini",
                   "trackscope/migrations/versions/0001_initial_schema.py",
                   "trackscope/migrations/versions/0002_service_profile_arrays.py",
                   "trackscope/sample_runs/manifest.json", "trackscope/sample_runs/DEMO_line.json",
                   "trackscope/sample_runs/runs/2026-12-01_am_up.csv.gz", "trackscope/api/routes/runs.py"):
        assert needed in names, needed
    assert not any("__pycache__" in n or n.startswith("tests/") for n in names)


def test_installed_wheel_serves_from_any_folder(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    env = {**os.environ, "PYTHONPATH": str(site), "TRACKSCOPE_CONFIG": ""}
    for var in ("TRACKSCOPE_DATABASE_URL", "TRACKSCOPE_QUEUE_URL", "TRACKSCOPE_SAMPLE_RUNS_DIR",
                "TRACKSCOPE_FRONTEND_DIR"):
        env.pop(var, None)
    env["TRACKSCOPE_DATA_DIR"] = str(tmp_path / "data")
    where = subprocess.run([sys.executable, "-c", "import trackscope.resources as r, trackscope; "
                            "print(trackscope.__file__); print(r.sample_runs_dir()); print(r.migrations_dir())"],
                           env=env, cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert all(p.startswith(str(site)) for p in where), where  # the installed copy, not the checkout
    port = free_port()
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "trackscope.cli", "serve", "--port", str(port), "--no-demo",
                             "--no-worker"], env=env, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        def up():
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            try:
                return httpx.get(f"{base}/api/v1/health", timeout=2).json()["database"]
            except httpx.HTTPError:
                return False

        wait_for(up, 60, 0.3, "the installed server")
        assert httpx.get(f"{base}/login").status_code == 200
        assert httpx.get(f"{base}/static/js/api.js").status_code == 200
        assert httpx.get(f"{base}/static/vendor/plotly-basic-4.1.1.min.js").status_code == 200  # the chart library
        assert httpx.get(f"{base}/api/docs/assets/swagger-ui-bundle.js").status_code == 200
        assert (tmp_path / "data" / "trackscope.db").is_file()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        log.close()
