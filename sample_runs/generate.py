#!/usr/bin/env python
"""Regenerate the TrackScope demo data set (deterministic: fixed seeds, gzip without timestamps).

    .venv/bin/python sample_runs/generate.py            # everything into sample_runs/
    .venv/bin/python sample_runs/generate.py --out DIR  # elsewhere
    .venv/bin/python sample_runs/generate.py --only line,reference

Writes
------
DEMO_line.json             the demo line "DEMO": 6 stations over 20 km, 7 curves (R 400-1200 m) with
                           clothoid transitions and cant, speed limits, an ILLUSTRATIVE tolerance table
DEMO_line.csv              the same line in the CSV form (without the tolerance table's details)
DEMO_reference.csv.gz      a simulated track-recording-car reference of the line (day 0)
runs/<date>_<dir>.csv.gz   simulated in-service runs (log format v1) + .json sidecar
                           + .truth.csv.gz (10 Hz time/chainage/speed) + .profile.csv.gz (true track)

The true track is the same for every run (fixed track seed); built-in defects: a vertical dip in
S3-S4 that deepens with time, a lateral kink in S4-S5, and a degrading stretch in S5-S6 whose
irregularity grows by 1.5 % a day.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from trackscope.track.earth import local_to_latlon
from trackscope.track.line import Curve, Line, Station, integrate_shape
from trackscope.simulate.defects import Defect
from trackscope.simulate.line_run import recording_car_reference, simulate_line_run, true_track
from trackscope.track.tolerances import ILLUSTRATIVE

HERE = Path(__file__).resolve().parent
TRACK_SEED = 20261101
FRA_CLASS = 6
ORIGIN = (34.6900, 135.4950)  # a made-up place; heading 62 deg at S1
HEADING0_RAD = math.radians(62.0)

STATIONS = [("S1", "Minato", 0.0), ("S2", "Kawabata", 3250.0), ("S3", "Nakanoshima", 7400.0),
            ("S4", "Sakuragaoka", 11650.0), ("S5", "Higashiyama", 15900.0), ("S6", "Yamanobe", 20000.0)]
# start_m, end_m, radius_m (+ right looking up), transition in/out, cant_mm
CURVES = [
    (650.0, 1350.0, 800.0, 70.0, 70.0, 70.0),
    (2300.0, 2950.0, -400.0, 80.0, 80.0, 75.0),
    (5200.0, 6300.0, 1200.0, 50.0, 50.0, 45.0),
    (8600.0, 9150.0, -600.0, 70.0, 70.0, 90.0),
    (12400.0, 13050.0, 500.0, 80.0, 80.0, 80.0),
    (16700.0, 17500.0, -700.0, 70.0, 70.0, 70.0),
    (18900.0, 19500.0, 450.0, 80.0, 80.0, 80.0),
]
SPEED_LIMITS = [(2200.0, 3050.0, 60.0), (12300.0, 13150.0, 70.0), (18800.0, 19600.0, 65.0)]
DEFECTS = [
    Defect("dip", 9_348.0, 9_356.0, amplitude_mm=-9.0, growth_per_day=0.008),
    Defect("kink", 14_205.0, 14_217.0, amplitude_mm=10.0, growth_per_day=0.004),
    Defect("degradation", 17_800.0, 19_800.0, growth_per_day=0.015),
]
# date, day, direction, seed, device convention, tilt (deg), GNSS outages (s after start)
RUNS = [
    ("2026-09-02T08:05:00+09:00", 0, "up", 101, "ios", (1.5, -1.0), [(420.0, 500.0)]),
    ("2026-09-02T17:40:00+09:00", 0, "down", 102, "android", (-2.0, 1.2), []),
    ("2026-10-02T08:05:00+09:00", 30, "up", 103, "ios", (0.8, 2.0), [(900.0, 950.0)]),
    ("2026-11-01T17:40:00+09:00", 60, "down", 104, "ios", (2.5, 0.5), [(300.0, 360.0)]),
    ("2026-12-01T08:05:00+09:00", 90, "up", 105, "android", (-1.0, -1.5), []),
]


def demo_line() -> Line:
    """The demo line, with station positions computed from its own curves."""
    curves = [Curve(*c) for c in CURVES]
    proto = Line("DEMO", "Demo line", [Station(c, n, ch) for c, n, ch in STATIONS], curves=curves)
    step = 1.0
    cg = np.arange(0.0, STATIONS[-1][2] + step / 2, step)
    e, n, _ = integrate_shape(proto.curvature_at(cg), step, heading0_rad=HEADING0_RAD)
    lat, lon = local_to_latlon(e, n, *ORIGIN)
    stations = [Station(c, nm, ch, round(float(lat[int(ch)]), 7), round(float(lon[int(ch)]), 7)) for c, nm, ch in STATIONS]
    # alignment polyline every 25 m so that the geometry does not depend on how it is derived
    al = np.column_stack([cg[::25], np.round(lat[::25], 8), np.round(lon[::25], 8)])
    table = ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict()
    return Line(
        "DEMO", "Demo line (simulated)", stations, curves=curves, speed_limits=SPEED_LIMITS,
        tolerances=table, gauge_m=1.067, alignment=al, max_speed_kmh=85.0,
        description="Simulated demo line for TrackScope. The tolerance table is ILLUSTRATIVE ONLY.",
    )


def write_line(line: Line, out: Path) -> None:
    (out / "DEMO_line.json").write_text(json.dumps(line.to_dict(), indent=1) + "\n", encoding="utf-8")
    rows = [f"# code: {line.code}", f"# name: {line.name}", f"# gauge_m: {line.gauge_m}",
            f"# max_speed_kmh: {line.max_speed_kmh:g}",
            "record,code,name,chainage_m,lat_deg,lon_deg,start_m,end_m,radius_m,transition_in_m,transition_out_m,cant_mm,kmh"]
    for s in line.stations:
        rows.append(f"station,{s.code},{s.name},{s.chainage_m:g},{s.lat_deg},{s.lon_deg},,,,,,,")
    for c in line.curves:
        rows.append(f"curve,,,,,,{c.start_m:g},{c.end_m:g},{c.radius_m:g},{c.transition_in_m:g},"
                    f"{c.transition_out_m:g},{c.cant_mm:g},")
    for a, b, v in line.speed_limits:
        rows.append(f"speed,,,,,,{a:g},{b:g},,,,,{v:g}")
    (out / "DEMO_line.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--only", default="line,reference,runs", help="comma list of line, reference, runs")
    ap.add_argument("--runs", default="", help="comma list of run numbers (1-based) to write; default all")
    args = ap.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    parts = set(args.only.split(","))
    line = demo_line()
    if "line" in parts:
        write_line(line, out)
        print("wrote", out / "DEMO_line.json")
    if "reference" in parts:
        track0 = true_track(line, day=0, seed=TRACK_SEED, fra_class=FRA_CLASS, defects=DEFECTS)
        p = recording_car_reference(out / "DEMO_reference.csv.gz", line, track0, seed=7,
                                    source="simulated track recording car (TrackScope demo)",
                                    recorded_at="2026-08-29")
        print("wrote", p)
    if "runs" in parts:
        (out / "runs").mkdir(exist_ok=True)
        wanted = {int(x) for x in args.runs.split(",") if x} or set(range(1, len(RUNS) + 1))
        for i, (when, day, direction, seed, conv, tilt, outages) in enumerate(RUNS, start=1):
            if i not in wanted:
                continue
            name = f"{when[:10]}_{'am' if when[11:13] < '12' else 'pm'}_{direction}"
            res = simulate_line_run(
                out / "runs" / f"{name}.csv.gz", line, direction=direction, seed=seed, tilt_deg=tilt,
                acc_convention=conv, gnss_outages=outages, defects=DEFECTS, day=day, track_seed=TRACK_SEED,
                fra_class=FRA_CLASS, noise_pct=5.0,
                metadata={"started_at": when, "device": f"phone-{seed % 100:02d}", "train": "EMU-1203",
                          "day": day},
            )
            print("wrote", res["log"], f"{res['summary']['duration_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
