"""The data the browser tests and the review / benchmark scripts of this folder put into a real server.

A 1.5 km test line ``BT1`` (stations Alpha 0 m, Bravo 750 m, Charlie 1500 m; one 600 m curve at
950-1250 m; the illustrative 10 m versine tolerance table) with a simulated recording-car reference
and runs over its fixed true track (FRA class 6, smooth) with a vertical dip built in at 450 m that
grows 1 %/day: the dip makes section S1-S2 exceed the levels while S2-S3 stays within them. Plus a
run that is not placed on any line and a run whose analysis fails (unknown vehicle).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import httpx

LINE_CODE = "BT1"
DEFECT_AT_M = 450.0           # centre of the built-in dip, line chainage
DEFECT_DEPTH_MM = 25.0        # on day 0; grows 1 %/day
TRACK_SEED = 21               # the line's fixed true track (same for every run)
TRACK_FRA_CLASS = 6           # smooth track: only the dip exceeds the illustrative levels
OLD_RUN_STARTED = "2026-11-01T08:00:00+09:00"
UNPLACED_STARTED = "2026-12-15T21:04:00+09:00"
HOSTILE_TRAIN = '<img src=x onerror="window.__xss=1">EMU-1'
FAILURE_TEXT = "the log covers only"  # what the analyser says about the failing run


def line_definition() -> dict:
    """The test line's JSON definition (docs/lines-references-curves.md)."""
    from trackscope.track.tolerances import ILLUSTRATIVE

    lat0, lon0 = 35.0, 139.0
    deg_per_m = 1.0 / 111_195.0  # degrees of latitude per metre on the mean sphere (a short line)
    return {
        "format": "trackscope-line-v1", "code": LINE_CODE, "name": "Browser test line", "max_speed_kmh": 90,
        "stations": [{"code": c, "name": n, "chainage_m": ch, "lat_deg": lat0 + ch * deg_per_m, "lon_deg": lon0}
                     for c, n, ch in (("S1", "Alpha", 0.0), ("S2", "Bravo", 750.0), ("S3", "Charlie", 1500.0))],
        "curves": [{"start_m": 950.0, "end_m": 1250.0, "radius_m": 600.0, "transition_in_m": 40.0,
                    "transition_out_m": 40.0, "cant_mm": 50.0}],
        "speed_limits": [],
        "tolerances": ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict(),
    }


def defects():
    from trackscope.simulate.defects import Defect

    return [Defect(kind="dip", start_m=DEFECT_AT_M - 5.0, end_m=DEFECT_AT_M + 5.0, amplitude_mm=-DEFECT_DEPTH_MM,
                   growth_per_day=0.01)]


def upload(server, path: Path, metadata: dict | None) -> int:
    """POST a log with the engineer API key; returns the run id."""
    r = httpx.post(f"{server.base_url}/api/v1/runs", headers={"X-API-Key": server.api_key}, timeout=120,
                   files={"file": (path.name, path.read_bytes(), "text/csv")},
                   data={"metadata": json.dumps(metadata)} if metadata is not None else None)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def wait_for(server, run_id: int, timeout_s: float = 240.0) -> dict:
    """Poll the run until it is done or failed; returns its summary."""
    deadline = time.monotonic() + timeout_s
    while True:
        status, run = server.request("GET", f"/api/v1/runs/{run_id}")
        assert status == 200, run
        if run["status"] in ("done", "failed"):
            return run
        if time.monotonic() > deadline:
            raise TimeoutError(f"run {run_id} still {run['status']} after {timeout_s} s\n{server.log()[-3000:]}")
        time.sleep(0.5)


def setup_line(server, work: Path) -> dict:
    """Create the line and its recording-car reference; upload the older run (day 0) with the API key."""
    from trackscope.track.line import Line
    from trackscope.simulate.line_run import recording_car_reference, simulate_line_run, true_track

    definition = line_definition()
    status, body = server.request("POST", "/api/v1/lines", definition)
    assert status == 201, body
    ln = Line.from_dict(definition)
    ref = recording_car_reference(work / "reference.csv", ln,
                                  true_track(ln, day=0, seed=TRACK_SEED, fra_class=TRACK_FRA_CLASS,
                                             defects=defects()))
    r = httpx.post(f"{server.base_url}/api/v1/lines/{LINE_CODE}/references", headers={"X-API-Key": server.api_key},
                   timeout=60, files={"file": ("reference.csv", ref.read_bytes(), "text/csv")})
    assert r.status_code == 201, r.text
    old = simulate_line_run(work / "day0.csv", ln, direction="up", seed=4, track_seed=TRACK_SEED,
                            fra_class=TRACK_FRA_CLASS, defects=defects(), day=0.0, stops=False, cruise_kmh=85.0,
                            metadata={"started_at": OLD_RUN_STARTED, "device": "phone-03"})
    old_id = upload(server, old["log"], json.loads(old["metadata"].read_text()))
    return {"definition": definition, "line": ln, "old_run_id": old_id}


def simulate_new_run(work: Path, ln) -> dict:
    """The newer run (day 40: the dip has grown by 40 %), about two minutes of 100 Hz data."""
    from trackscope.simulate.line_run import simulate_line_run

    return simulate_line_run(work / "bt1_day40.csv", ln, direction="up", seed=5, track_seed=TRACK_SEED,
                             fra_class=TRACK_FRA_CLASS, defects=defects(), day=40.0, stops=False, cruise_kmh=85.0)


def upload_unplaced_run(server, work: Path) -> int:
    """A short run with no line in its metadata (results on travelled distance, no sections)."""
    from trackscope.simulate.run import simulate_run

    sim = simulate_run(work / "no_line_2026-12-15.csv", length_m=500.0, speed_kmh=70.0, fra_class=5, seed=8,
                       metadata={"started_at": UNPLACED_STARTED, "device": "phone-11"})
    meta = json.loads(sim["metadata"].read_text())
    meta.pop("line", None)
    return upload(server, sim["log"], meta)


def upload_failing_run(server, work: Path) -> int:
    """A run whose re-analysis fails: its stored log was damaged after a first, good analysis.

    (Everything a log or its metadata can get wrong is refused at upload; what is left to fail in the
    worker is what changed on the service afterwards.) The results of the first analysis stay served.
    """
    from trackscope.simulate.run import simulate_run

    sim = simulate_run(work / "damaged_later.csv", length_m=300.0, speed_kmh=60.0, seed=9)
    meta = json.loads(sim["metadata"].read_text())
    meta["started_at"] = "2026-12-16T07:30:00+09:00"
    run_id = upload(server, sim["log"], meta)
    run = wait_for(server, run_id)
    assert run["status"] == "done", run
    stored = server.data_dir / "raw" / run["sha256"][:2] / run["sha256"]
    assert stored.is_file(), stored
    stored.write_text("\n".join(sim["log"].read_text().splitlines()[:40]) + "\n")  # the first 0.3 s only
    status, body = server.request("POST", f"/api/v1/runs/{run_id}/reanalyze")
    assert status == 202, body
    return run_id
