"""Time to first render of a section page of an 80 km line, measured in headless Chromium (a benchmark
command, not a test; issue 13 target: < 1 s).

    nice -n 10 .venv/bin/python -m tests.browser.bench_first_render [--repeat 5] [--runs 5]

Set-up: the real ``trackscope serve`` (SQLite, embedded worker) with an 80 km line (17 stations, 5 km
sections, the illustrative versine table), its recording-car reference (uploaded over HTTP) and
``--runs`` stored results over the whole line (0.25 m grid, 320 001 points each; band-limited FRA
class 5 profiles, their versines, 200 m SDs, PSDs and a few exceedances per section), written through
the worker's own result writer. Then a section page in the middle of the line and the whole-line run
page are opened ``--repeat`` times each, the first time with an empty browser cache.

Printed per page: "first render" = navigation start to the versine and profile charts drawn with
data (the page's ``trackscope:*-first-render`` performance mark); "complete" = to every chart drawn
(``trackscope:*-complete``). Times depend on the machine's load (it is shared): say so with them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import pandas as pd

from .conftest import CHROMIUM, CHROMIUM_ARGS, ENGINEER, login, running_server
from .scenario import line_definition

LENGTH_M = 80_000.0
STATION_STEP_M = 5_000.0
GRID_M = 0.25
CODE = "L80"


def line_80km() -> dict:
    """The 80 km bench line: stations every 5 km due north, the test line's tolerance table."""
    deg_per_m = 1.0 / 111_195.0
    stations = [{"code": f"S{i:02d}", "name": f"Station {i:02d}", "chainage_m": i * STATION_STEP_M,
                 "lat_deg": 35.0 + i * STATION_STEP_M * deg_per_m, "lon_deg": 139.0}
                for i in range(int(LENGTH_M / STATION_STEP_M) + 1)]
    return {"format": "trackscope-line-v1", "code": CODE, "name": "80 km bench line", "max_speed_kmh": 120,
            "stations": stations, "curves": [], "speed_limits": [], "tolerances": line_definition()["tolerances"]}


def synthetic_result(seed: int, definition: dict):
    """An AnalysisResult over the whole line with realistic sizes (see the module docstring)."""
    from trackscope.pipeline import AnalysisResult
    from trackscope.results import Exceedance, SectionResult
    from trackscope.track.filters import bandpass_distance
    from trackscope.track.generator import generate_profile
    from trackscope.track.psd import profile_psd
    from trackscope.track.stats import segment_sd
    from trackscope.track.versine import versine

    n = int(LENGTH_M / GRID_M) + 1
    d = GRID_M * np.arange(n)
    chans = {}
    for k, kind in enumerate(("vertical", "lateral")):
        _, prof_m = generate_profile(LENGTH_M + GRID_M, grid_m=GRID_M, fra_class=5, kind=kind, seed=seed * 10 + k)
        mm = bandpass_distance(1e3 * np.asarray(prof_m[:n]), GRID_M)
        chans[kind] = (mm, versine(mm, GRID_M))
    prof = pd.DataFrame({"distance_m": d, "speed_kmh": np.full(n, 100.0),
                         "vertical_mm": chans["vertical"][0], "lateral_mm": chans["lateral"][0],
                         "vertical_versine_mm": chans["vertical"][1], "lateral_versine_mm": chans["lateral"][1]})
    stations = definition["stations"]
    sections, all_exc = [], []
    for a, b in zip(stations[:-1], stations[1:]):
        lo, hi = a["chainage_m"], b["chainage_m"]
        sel = (d >= lo) & (d <= hi)
        sec_exc = []
        for ch in ("vertical", "lateral"):
            v = chans[ch][1][sel]
            for i in np.argsort(-np.abs(v))[:3]:  # three largest peaks as "target" exceedances
                x = float(d[sel][i])
                sec_exc.append(Exceedance(ch, "versine_10m", "target", 6.0, x - 1.0, x + 1.0, x, float(v[i])))
        sv, sl = (segment_sd(d[sel], chans[ch][0][sel], 200.0) for ch in ("vertical", "lateral"))
        sd_rows = [{"start_m": a_["start_m"], "end_m": a_["end_m"], "vertical_sd_mm": a_["sd"], "lateral_sd_mm": b_["sd"]}
                   for a_, b_ in zip(sv, sl)]
        psd = {ch: profile_psd(chans[ch][0][sel], GRID_M, kind=ch) for ch in ("vertical", "lateral")}
        sections.append(SectionResult(
            f"{a['code']}-{b['code']}", a["code"], b["code"], lo, hi, covered_m=hi - lo, sd_200m=sd_rows,
            fra_class={ch: psd[ch].get("fra_class") for ch in psd},
            max_abs_versine_mm={ch: float(np.nanmax(np.abs(chans[ch][1][sel]))) for ch in chans},
            exceedances=sec_exc, worst_level="target", psd=psd))
        all_exc.extend(sec_exc)
    run_psd = {ch: profile_psd(chans[ch][0], GRID_M, kind=ch) for ch in ("vertical", "lateral")}
    return AnalysisResult(profile=prof, referenced=True, sections=sections, exceedances=all_exc, psd=run_psd,
                          summary={"direction": "up", "length_m": LENGTH_M, "referenced": True},
                          timings_s={"parse": 0.0})


def store_runs(data_dir: Path, n_runs: int, definition: dict) -> list[int]:
    """Store `n_runs` results through repo.add_run + the worker's write_results (no analysis)."""
    from trackscope.config import reset_settings
    from trackscope.db import models as m
    from trackscope.db import repo
    from trackscope.db.session import session_scope
    from trackscope.pipeline import AnalysisOptions
    from trackscope.worker import jobs

    os.environ["TRACKSCOPE_DATA_DIR"] = str(data_dir)
    os.environ.pop("TRACKSCOPE_DATABASE_URL", None)
    reset_settings()
    url = f"sqlite:///{data_dir / 'trackscope.db'}"
    ids = []
    for k in range(n_runs):
        result = synthetic_result(k + 1, definition)
        data = f"bench run {k} {time.time()}".encode()
        tmp = Path(tempfile.mkstemp()[1])
        tmp.write_bytes(data)
        with session_scope(url) as db:
            run, _ = repo.add_run(db, tmp_path=tmp, sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
                                  filename=f"bench_{k}.csv", uploaded_by="bench",
                                  metadata={"line": CODE, "started_at": f"2026-{11 + k // 28:02d}-{1 + k % 28:02d}T08:00:00+09:00"})
            run_id = run.id
        token = jobs.claim(run_id, url=url)  # at once: the embedded worker must not analyse the stand-in file
        jobs.write_results(run_id, token, result, inputs_hash="bench", options=AnalysisOptions(), reference_id=None,
                           started_at=m.utcnow(), trigger="bench", url=url)
        ids.append(run_id)
    return ids


def measure(base: str, path: str, mark: str, repeat: int) -> list[dict]:
    from playwright.sync_api import sync_playwright

    out = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        ctx = browser.new_context(viewport={"width": 1400, "height": 900})
        page = ctx.new_page()
        login(page, base, ENGINEER)
        for i in range(repeat):
            page.goto(base + path)
            page.wait_for_function(f"performance.getEntriesByName('trackscope:{mark}-complete').length > 0", timeout=120_000)
            t = page.evaluate(f"""() => ({{
                first: performance.getEntriesByName('trackscope:{mark}-first-render')[0].startTime,
                complete: performance.getEntriesByName('trackscope:{mark}-complete')[0].startTime,
                plotly_kb: performance.getEntriesByType('resource').filter((r) => r.name.includes('plotly'))
                    .reduce((a, r) => a + (r.transferSize || 0), 0) / 1024,
                api_ms: performance.getEntriesByType('resource').filter((r) => r.name.includes('/api/v1/'))
                    .reduce((a, r) => Math.max(a, r.responseEnd), 0) }})""")
            t["cache"] = "cold" if i == 0 else "warm"
            out.append(t)
        browser.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--runs", type=int, default=5, help="stored runs over the line (the section history)")
    a = ap.parse_args()
    from trackscope.simulate.line_run import recording_car_reference, true_track
    from trackscope.track.line import Line

    definition = line_80km()
    with tempfile.TemporaryDirectory(prefix="ts-bench-render-") as tmp:
        data_dir = Path(tmp)
        with running_server(data_dir) as srv:
            t0 = time.perf_counter()
            status, body = srv.request("POST", "/api/v1/lines", definition)
            assert status == 201, body
            ln = Line.from_dict(definition)
            ref = recording_car_reference(data_dir / "reference.csv.gz", ln, true_track(ln, seed=3, fra_class=5))
            r = httpx.post(f"{srv.base_url}/api/v1/lines/{CODE}/references", headers={"X-API-Key": srv.api_key},
                           timeout=300, files={"file": ("reference.csv.gz", ref.read_bytes(), "application/gzip")})
            assert r.status_code == 201, r.text
            ids = store_runs(data_dir, a.runs, definition)
            setup_s = time.perf_counter() - t0
            middle = len(definition["stations"]) // 2
            sec = f"S{middle - 1:02d}-S{middle:02d}"
            pages = {f"section {sec} (5 km of the 80 km line, {a.runs} runs in its history)":
                     (f"/lines/{CODE}/sections/{sec}", "section"),
                     "run page (whole 80 km run)": (f"/runs/{ids[-1]}", "run")}
            results = {name: measure(srv.base_url, path, mark, a.repeat) for name, (path, mark) in pages.items()}
    load = os.getloadavg()
    print(f"set-up {setup_s:.0f} s (line, reference, {a.runs} stored 80 km results); 1400 px wide, headless Chromium; "
          f"load average {load[0]:.1f} on {os.cpu_count()} cores")
    for name, rows in results.items():
        warm = [r for r in rows if r["cache"] == "warm"]
        cold = rows[0]
        print(f"\n{name}")
        print(f"  cold cache : first render {cold['first']:.0f} ms, complete {cold['complete']:.0f} ms "
              f"(plotly.js {cold['plotly_kb']:.0f} kB transferred)")
        if warm:
            f = [r["first"] for r in warm]
            c = [r["complete"] for r in warm]
            print(f"  warm cache : first render median {statistics.median(f):.0f} ms (min {min(f):.0f}, max {max(f):.0f}), "
                  f"complete median {statistics.median(c):.0f} ms over {len(warm)} loads")
    print("\ntarget: first render < 1000 ms" + "\n" + json.dumps(results))


if __name__ == "__main__":
    main()
