"""Benchmark of the service path of issue 12: a simulated run with urgent dips is stored and analysed by the
worker function (:func:`trackscope.worker.jobs.execute`: pipeline, result write, report hook), with the line's
alerts pointed at a local webhook receiver. Measured: the analysis, the time from its end (results committed)
to the webhook bodies, and the report the hook stored (build, PDF, size, pages).

Runs in a temporary data directory with its own SQLite database; nothing outside 127.0.0.1 is contacted.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from trackscope.alerts import AlertConfig
from trackscope.bench.report import LocalWebhook
from trackscope.config import reset_settings
from trackscope.db import models as m
from trackscope.db import repo, reporting
from trackscope.db.session import dispose_engines, migrate, session_scope
from trackscope.track.line import Line, Station
from trackscope.simulate.line_run import Defect, simulate_line_run
from trackscope.track.tolerances import ILLUSTRATIVE
from trackscope.worker import jobs


def _line(length_km: float) -> Line:
    n_st = max(2, int(round(length_km)) + 1)
    length_m = 1000.0 * length_km
    return Line(code="BSVC", name=f"service benchmark {length_km:g} km",
                stations=[Station(f"S{i + 1}", f"Station {i + 1}", length_m * i / (n_st - 1), 35.0 + 0.009 * i,
                                  135.0 + 0.0004 * i) for i in range(n_st)],
                tolerances=ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict(), max_speed_kmh=80.0)


def run_service_alert_bench(length_km: float = 3.0, n_dips: int = 3, seed: int = 5) -> dict[str, Any]:
    """Simulate, store and analyse one run; time its alerts and its stored report.

    Parameters
    ----------
    length_km : float
        Line (and run) length, km.
    n_dips : int
        20 mm x 8 m dips spread along the line (urgent on the illustrative 10 m versine table).
    seed : int

    Returns
    -------
    dict
        ``analysis_s`` (execute until the results are committed), ``first_s`` / ``last_s`` (webhook bodies after
        that), ``n_received``, ``hook_s`` (report and alerts after the commit), ``report`` (the stored row's
        counts and timings).
    """
    saved = {k: os.environ.get(k) for k in ("TRACKSCOPE_DATA_DIR", "TRACKSCOPE_DATABASE_URL", "TRACKSCOPE_CONFIG")}
    with tempfile.TemporaryDirectory(prefix="trackscope-bench-") as tmp, LocalWebhook() as hook:
        os.environ.update({"TRACKSCOPE_DATA_DIR": str(Path(tmp) / "data"), "TRACKSCOPE_CONFIG": "",
                           "TRACKSCOPE_DATABASE_URL": f"sqlite:///{Path(tmp) / 'bench.db'}"})
        reset_settings()
        try:
            return _run(Path(tmp), length_km, n_dips, seed, hook)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            reset_settings()


def _run(tmp: Path, length_km, n_dips, seed, hook: LocalWebhook) -> dict[str, Any]:
    line = _line(length_km)
    spacing = 1000.0 * length_km / (n_dips + 1)
    dips = [Defect("dip", spacing * (i + 1) - 4.0, spacing * (i + 1) + 4.0, amplitude_mm=-20.0) for i in range(n_dips)]
    log = tmp / "run.csv.gz"
    sim = simulate_line_run(log, line, stops=False, seed=seed, fra_class=6, defects=dips,
                            metadata={"started_at": "2026-12-01T09:00:00+09:00"})
    meta = json.loads(Path(sim["metadata"]).read_text())
    migrate()
    data = log.read_bytes()
    with session_scope() as db:
        row, _ = repo.upsert_line(db, line.to_dict())
        reporting.set_alert_config(db, row, AlertConfig(
            webhook_urls=[hook.url]), "bench")
    tmp_copy = tmp / "upload.tmp"
    tmp_copy.write_bytes(data)
    with session_scope() as db:
        run, _ = repo.add_run(db, tmp_path=tmp_copy, sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
                              filename="run.csv.gz", metadata=meta, uploaded_by="bench")
        run_id = run.id
    t0 = time.time()
    outcome = jobs.execute(run_id)
    t_end = time.time()
    with session_scope() as db:
        run = db.get(m.Run, run_id)
        an = run.current_analysis
        finished = an.finished_at.replace(tzinfo=an.finished_at.tzinfo or dt.timezone.utc).timestamp()
        rep = reporting.get_report(db, reporting.run_report_key(run_id))
        report = None if rep is None else {"n_exceptions": rep.n_exceptions, "n_urgent": rep.n_urgent,
                                           "n_pages": rep.n_pages, "pdf_bytes": rep.pdf_bytes,
                                           "timings_s": dict(rep.timings_s or {})}
        n_points = an.n_points
    dispose_engines()
    received = [(wall, body) for _mono, wall, body in hook.received]
    times = [t for t, _ in received]
    return {"outcome": outcome, "length_km": length_km, "n_dips": n_dips, "analysis_s": finished - t0,
            "hook_s": t_end - finished, "n_received": len(received),
            "kinds": sorted({b["trackscope"]["kind"] for _, b in received}),
            "first_s": (min(times) - finished) if times else None, "last_s": (max(times) - finished) if times else None,
            "report": report, "n_points": n_points}
