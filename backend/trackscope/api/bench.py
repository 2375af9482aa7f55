"""Service benchmarks (commands, not tests): ``python -m trackscope.api.bench profile|upload``.

``profile``: stores an 80 km run (0.25 m grid, 320 001 points) through the worker's result writer,
serves the app with uvicorn on a free port and times ``GET /api/v1/runs/{id}/profile`` for a 2 km
section window and for the whole line (both channels, max_points=2000), over real HTTP.

``upload``: simulates a log of the given duration (``trackscope simulate``), starts ``trackscope serve``
and times upload -> results (status done) for it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
import uvicorn

from trackscope.api.app import create_app
from trackscope.auth.accounts import create_api_key
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import migrate, session_scope
from trackscope.net import free_port
from trackscope.pipeline import AnalysisOptions, AnalysisResult
from trackscope.worker import jobs


def bench_profile(db_url: str | None, n_requests: int = 50, length_km: float = 80.0) -> dict:
    """Time profile requests over real HTTP (see the module docstring); returns the figures."""
    migrate(db_url)
    n = int(length_km * 1000 / 0.25) + 1
    d = 0.25 * np.arange(n)
    rng = np.random.default_rng(0)
    prof = pd.DataFrame({"distance_m": d, "speed_kmh": np.full(n, 80.0),
                         "vertical_mm": rng.standard_normal(n), "lateral_mm": rng.standard_normal(n),
                         "vertical_versine_mm": rng.standard_normal(n), "lateral_versine_mm": rng.standard_normal(n)})
    result = AnalysisResult(profile=prof, referenced=False)
    data = os.urandom(64)
    tmp = Path(tempfile.mkstemp()[1])
    tmp.write_bytes(data)
    with session_scope(db_url) as db:
        run, _ = repo.add_run(db, tmp_path=tmp, sha256=hashlib.sha256(data).hexdigest(), size_bytes=64,
                              filename="bench.csv", metadata={}, uploaded_by="bench")
        run_id = run.id
        _, key = create_api_key(db, "bench", "viewer")
    token = jobs.claim(run_id, url=db_url)
    t0 = time.perf_counter()
    jobs.write_results(run_id, token, result, inputs_hash="bench", options=AnalysisOptions(), reference_id=None,
                       started_at=m.utcnow(), trigger="bench", url=db_url)
    write_s = time.perf_counter() - t0
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(db_url), host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    while not server.started:
        time.sleep(0.05)
    out = {"points": n, "write_results_s": round(write_s, 3)}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"X-API-Key": key}) as c:
        for label, q in (("section_2km", f"from_m={40000}&to_m={42000}"), ("whole_80km", "")):
            times = []
            for i in range(n_requests):
                t = time.perf_counter()
                r = c.get(f"/api/v1/runs/{run_id}/profile?channel=both&kind=profile&max_points=2000&{q}")
                times.append((time.perf_counter() - t) * 1000)
                assert r.status_code == 200, r.text
            times.sort()
            out[label] = {"median_ms": round(statistics.median(times), 1),
                          "p95_ms": round(times[int(0.95 * (len(times) - 1))], 1),
                          "points_returned": len(r.json()["distance_m"])}
    server.should_exit = True
    th.join(timeout=10)
    return out


def bench_upload(duration_min: float, speed_kmh: float = 72.0) -> dict:
    """Time upload -> results of a simulated log through ``trackscope serve``; returns the figures."""
    exe = str(Path(sys.executable).with_name("trackscope"))
    work = Path(tempfile.mkdtemp(prefix="ts-bench-"))
    length_m = speed_kmh / 3.6 * duration_min * 60
    log = work / "bench.csv.gz"
    t = time.perf_counter()
    subprocess.run([exe, "simulate", "--out", str(log), "--length-m", str(length_m), "--speed-kmh", str(speed_kmh),
                    "--seed", "7"], check=True, capture_output=True)
    sim_s = time.perf_counter() - t
    env = dict(os.environ, TRACKSCOPE_DATA_DIR=str(work / "data"))
    env.pop("TRACKSCOPE_DATABASE_URL", None)
    env.pop("TRACKSCOPE_QUEUE_URL", None)
    port = free_port()
    srv = subprocess.Popen([exe, "serve", "--port", str(port), "--no-demo"], env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        base = f"http://127.0.0.1:{port}"
        for _ in range(300):
            try:
                if httpx.get(f"{base}/api/v1/health").status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        key = subprocess.run([exe, "apikey", "create", "--name", "bench"], env=env, check=True, capture_output=True,
                             text=True).stdout.strip()
        meta = log.with_name("bench.json")
        t0 = time.perf_counter()
        with open(log, "rb") as fh:
            r = httpx.post(f"{base}/api/v1/runs", files={"file": ("bench.csv.gz", fh)},
                           data={"metadata": meta.read_text() if meta.exists() else "{}"},
                           headers={"X-API-Key": key}, timeout=600)
        upload_s = time.perf_counter() - t0
        r.raise_for_status()
        run_id = r.json()["id"]
        while True:
            body = httpx.get(f"{base}/api/v1/runs/{run_id}", headers={"X-API-Key": key}).json()
            if body["status"] in ("done", "failed"):
                break
            time.sleep(0.5)
        total_s = time.perf_counter() - t0
        return {"duration_min": duration_min, "log_bytes": log.stat().st_size, "simulate_s": round(sim_s, 1),
                "upload_and_validate_s": round(upload_s, 2), "upload_to_results_s": round(total_s, 1),
                "status": body["status"], "error": body["error"], "timings_s": (body.get("analysis") or {}).get("timings_s")}
    finally:
        os.killpg(srv.pid, 15)
        srv.wait(timeout=30)


def main(argv: list[str] | None = None) -> int:
    """``python -m trackscope.api.bench profile|upload``."""
    p = argparse.ArgumentParser(prog="python -m trackscope.api.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    pp = sub.add_parser("profile")
    pp.add_argument("--database-url", help="default: a temporary SQLite file")
    pp.add_argument("--requests", type=int, default=50)
    pu = sub.add_parser("upload")
    pu.add_argument("--minutes", type=float, default=60.0)
    args = p.parse_args(argv)
    if args.what == "profile":
        url = args.database_url or f"sqlite:///{tempfile.mkdtemp(prefix='ts-bench-')}/bench.db"
        os.environ.setdefault("TRACKSCOPE_DATA_DIR", tempfile.mkdtemp(prefix="ts-bench-data-"))
        print(json.dumps(bench_profile(url, args.requests), indent=2))
    else:
        print(json.dumps(bench_upload(args.minutes), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
