"""Benchmark of exception-report generation: a synthetic line of N km with M exceptions.

The condition profile is a band-limited FRA class-5 track (the generator, 6-60 m, scaled to 0.8 mm SD) on a straight line
with evenly spaced isolated defects sized to exceed the illustrative 10 m versine levels, so the
exception count is what the benchmark asks for; the report goes through the same builder and
renderer as a run's report (measures, exceptions, PDF, CSV).
"""

from __future__ import annotations

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
import pandas as pd

from trackscope.alerts import AlertConfig, MemoryStore, dispatch, events_from_report
from trackscope.channels import RIDE_COLUMNS
from trackscope.track.line import Line, Station
from trackscope.reports import render_csv, render_pdf, report_from_profile
from trackscope.track.filters import bandpass_distance
from trackscope.track.generator import generate_profile
from trackscope.track.ride import ride_filter
from trackscope.track.tolerances import ILLUSTRATIVE

GRID_M = 0.25


def synthetic_condition(length_km: float = 20.0, n_exceptions: int = 50, seed: int = 1):
    """A line and a condition profile on it with ``n_exceptions`` isolated 10 m versine exceedances.

    Returns
    -------
    line : Line
    profile : pandas.DataFrame
        ``distance_m``, ``speed_kmh``, ``vertical_mm``, ``lateral_mm``.
    """
    length_m = length_km * 1000.0
    n_st = max(2, int(round(length_km / 3.0)) + 1)
    stations = [Station(f"S{i + 1}", f"Station {i + 1}", length_m * i / (n_st - 1), 35.0 + 0.01 * i * length_km / n_st,
                        135.0 + 0.012 * i * length_km / n_st) for i in range(n_st)]
    line = Line(code="BENCH", name=f"Benchmark {length_km:g} km", stations=stations,
                tolerances=ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict(), max_speed_kmh=100.0)
    x = np.arange(0.0, length_m + GRID_M / 2, GRID_M)
    rng = np.random.default_rng(seed)
    # background: FRA class 5 irregularity scaled to 0.8 mm SD in the band, well below the lowest level
    vert = _background(length_m, x.size, seed, "vertical")
    lat = _background(length_m, x.size, seed + 1, "lateral")
    # isolated defects: 8 m cosine dips / kinks of 7-10 mm (a single stretch over the lowest level each; side lobes stay below it), alternating channels
    centres = np.linspace(200.0, length_m - 200.0, n_exceptions)
    for k, c in enumerate(centres):
        u = (x - c) / 8.0
        bump = np.where(np.abs(u) <= 0.5, 0.5 * (1 + np.cos(2 * math.pi * u)), 0.0)
        depth = rng.uniform(7.0, 10.0)
        if k % 2 == 0:
            vert = vert - depth * bump
        else:
            lat = lat + depth * bump
    vert = bandpass_distance(vert - vert.mean(), GRID_M)
    lat = bandpass_distance(lat - lat.mean(), GRID_M)
    profile = pd.DataFrame({"distance_m": x, "speed_kmh": np.full(x.size, 95.0), "vertical_mm": vert,
                            "lateral_mm": lat})
    return line, profile


def _background(length_m, n, seed, kind, sd_mm=0.8):
    q = np.asarray(generate_profile(length_m + GRID_M, GRID_M, fra_class=5, kind=kind, seed=seed)[1][:n], float)
    q = bandpass_distance(q - q.mean(), GRID_M)
    return q * (sd_mm / np.nanstd(q))


def _ride_frame(profile, seed):
    """Car-body accelerations as if sampled at 100 Hz at the profile's speed: 0.4-10 Hz noise, 0.25 m/s^2 RMS."""
    rng = np.random.default_rng(seed + 7)
    x = profile["distance_m"].to_numpy()
    v_mps = float(np.nanmedian(profile["speed_kmh"])) / 3.6
    t = np.arange(0.0, x[-1] / v_mps, 0.01)
    out = {"distance_m": x}
    for col in RIDE_COLUMNS.values():
        a = ride_filter(rng.normal(size=t.size), 100.0)
        out[col] = np.interp(x, t * v_mps, 0.25 * a / np.nanstd(a))
    return pd.DataFrame(out)


def run_report_bench(length_km: float = 20.0, n_exceptions: int = 50, repeats: int = 3, seed: int = 1,
                     km_per_page: float = 2.0, measure_set: str | None = None) -> dict[str, Any]:
    """Time building and rendering the report; returns the measured figures.

    Returns
    -------
    dict
        ``n_exceptions`` (found), ``build_s``, ``pdf_s``, ``csv_s``, ``total_s`` (best of ``repeats``),
        ``pdf_bytes``, ``pages``.
    """
    line, profile = synthetic_condition(length_km, n_exceptions, seed)
    if measure_set:
        line.measures = {"set": measure_set}
    ride = _ride_frame(profile, seed)
    best: dict[str, float] = {}
    pdf = b""
    data = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        data = report_from_profile(profile, line=line, period="benchmark", source_note="synthetic condition",
                                   ride_frame=ride)
        t1 = time.perf_counter()
        pdf = render_pdf(data, km_per_page=km_per_page)
        t2 = time.perf_counter()
        render_csv(data)
        t3 = time.perf_counter()
        for k, v in (("build_s", t1 - t0), ("pdf_s", t2 - t1), ("csv_s", t3 - t2), ("total_s", t3 - t0)):
            best[k] = min(best.get(k, math.inf), v)
    pages = pdf.count(b"/Type /Page") - pdf.count(b"/Type /Pages")
    return {"length_km": length_km, "n_exceptions_requested": n_exceptions,
            "n_exceptions": len(data.exceptions), "channels": len(data.channels), **best,
            "pdf_bytes": len(pdf), "pages": pages, "km_per_page": km_per_page}


class LocalWebhook:
    """A webhook receiver on 127.0.0.1 for the alert benchmarks (context manager).

    Attributes
    ----------
    url : str
    received : list of (float, float, dict)
        ``time.monotonic()``, ``time.time()`` and the JSON body of every POST.
    """

    def __init__(self) -> None:
        self.received: list[tuple[float, float, dict]] = []
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server API
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])) or b"{}")
                owner.received.append((time.monotonic(), time.time(), body))
                self.send_response(200)
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"

    def __enter__(self) -> LocalWebhook:
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()


def run_alert_bench(length_km: float = 20.0, n_exceptions: int = 50, seed: int = 1) -> dict[str, Any]:
    """Time from 'analysis finished' to the alert's arrival at a local webhook receiver.

    The clock starts when the condition profile exists (what the analysis returns); the report data
    and its PDF are built (as the worker does before alerting), urgent events are taken from it and
    sent to a receiver on 127.0.0.1; the clock stops when the receiver has the first and the last body.

    Returns
    -------
    dict
        ``n_events``, ``first_s``, ``last_s``, ``report_s``.
    """
    line, profile = synthetic_condition(length_km, n_exceptions, seed)
    with LocalWebhook() as hook:
        cfg = AlertConfig(webhook_urls=[hook.url], urgent_levels=["maintenance", "urgent"])
        t0 = time.monotonic()
        data = report_from_profile(profile, line=line, period="benchmark")
        render_pdf(data)
        t_report = time.monotonic() - t0
        records = dispatch(events_from_report(data, cfg), cfg, MemoryStore(), t_ready=t0)
    received = [t for t, _wall, _body in hook.received]
    ok = [r for r in records if r.status == "sent"]
    return {"n_events": len(records), "n_sent": len(ok), "report_s": t_report,
            "first_s": (min(received) - t0) if received else None, "last_s": (max(received) - t0) if received else None}
