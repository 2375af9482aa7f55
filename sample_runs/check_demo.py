#!/usr/bin/env python
"""Measure how well the demo runs are placed on the line and profiled, against their truth files.

    .venv/bin/python sample_runs/check_demo.py [--runs 1,2] [--no-profile]

For every run in sample_runs/runs/: ingest (prepare_run), placement (place_run with the
vehicle's sensor position and the ingest's distance uncertainty), chainage error against the
truth (max and RMS while moving; "anchored" = between the first and the last transition curve
met), then curving removal + lateral/vertical estimation (estimate_channel) and the profile RMSE /
CC against the true track band-passed 6-60 m, in curves and on straight track, and the scores
against the recording-car reference. Prints one block per run; used for the figures in
docs/lines-references-curves.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from trackscope.estimation.estimator import estimate_channel
from trackscope.estimation.params import load_vehicle
from trackscope.ingest.curves import remove_curving
from trackscope.ingest.placement import place_run
from trackscope.track.line import lateral_sign, load_line
from trackscope.ingest.prepare import prepare_run
from trackscope.ingest.reference import load_reference, score_against_reference
from trackscope.track.filters import bandpass_distance
from trackscope.track.stats import compare

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", default="")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)
    line = load_line(HERE / "DEMO_line.json")
    ref = load_reference(HERE / "DEMO_reference.csv.gz", line=line)
    veh = load_vehicle("narrow-gauge-local")
    x_m = veh.half_car_body_base_m
    logs = sorted((HERE / "runs").glob("*.csv.gz"))
    logs = [p for p in logs if not p.name.endswith((".truth.csv.gz", ".profile.csv.gz"))]
    wanted = {int(x) for x in args.runs.split(",") if x}
    first_ts = min(c.start_m for c in line.curves)
    last_te = max(c.end_m for c in line.curves)
    for i, log in enumerate(logs, start=1):
        if wanted and i not in wanted:
            continue
        base = log.name[: -len(".csv.gz")]
        meta = json.loads((log.parent / f"{base}.json").read_text())
        truth = pd.read_csv(log.parent / f"{base}.truth.csv.gz")
        prof = pd.read_csv(log.parent / f"{base}.profile.csv.gz")
        prep = prepare_run(log, meta)
        print(f"== {base}: {len(prep.pieces)} piece(s); ingest warnings: {len(prep.warnings)}")
        for pc in prep.pieces:
            pl = place_run(pc.t_s, pc.distance_m, pc.lat_deg, pc.lon_deg, pc.gyro_rps[:, 2], pc.speed_mps, line,
                           meta.get("direction"), sensor_x_m=x_m, half_base_m=x_m, distance_sigma_m=pc.distance_sigma_m)
            c_true = np.interp(pc.t_s, truth["time_s"], truth["chainage_m"])
            err = pl.chainage_m - c_true
            mv = pc.speed_mps > 1.0
            anch = mv & (c_true > first_ts) & (c_true < last_te)
            print(f"  placement {pl.method} {pl.direction}: anchors {pl.details.get('n_anchors')}, residual "
                  f"{pl.residual_m:.2f} m; chainage error max {np.abs(err[anch]).max():.2f} m (anchored span), "
                  f"{np.abs(err[mv]).max():.2f} m (whole run), RMS {np.sqrt(np.mean(err[mv] ** 2)):.2f} m")
            worst = np.argsort(np.abs(np.where(mv, err, 0)))[-1]
            print(f"    worst at chainage {c_true[worst]:.0f} m, t = {pc.t_s[worst]:.0f} s")
            if args.no_profile:
                continue
            acc_l, yaw, info = remove_curving(pc.acc_mps2[:, 0], pc.gyro_rps[:, 2], pc.gyro_rps[:, 0], pc.speed_mps,
                                              chainage_m=pl.chainage_m, line=line, direction=pl.direction,
                                              vehicle=veh, fs_hz=pc.fs_hz, t_s=pc.t_s,
                                              acc_vertical_mps2=pc.acc_mps2[:, 2], pitch_rate_rps=pc.gyro_rps[:, 1])
            print(f"    curving removal: mode {info['mode']}, roll coefficient {info['roll_coefficient']:.2f}")
            sgn = lateral_sign(pl.direction)
            for ch, acc, rate in (("vertical", info["acc_vertical_mps2"], info["pitch_rate_rps"]),
                                  ("lateral", acc_l, yaw)):
                est = estimate_channel(ch, pc.t_s, acc, rate, pc.speed_mps, pc.distance_m, veh)
                d = np.asarray(est.distance_m)
                e = np.asarray(est.profile_mm) * (sgn if ch == "lateral" else 1.0)  # to the up frame
                c_est = np.interp(d, pc.distance_m, pl.chainage_m)
                c_tr = np.interp(d, pc.distance_m, c_true)
                order = np.argsort(prof["chainage_m"].to_numpy())
                tgrid = prof["chainage_m"].to_numpy()[order]
                tv = bandpass_distance(np.interp(np.arange(tgrid[0], tgrid[-1], 0.25), tgrid,
                                                 prof[f"{ch}_mm"].to_numpy()[order]), 0.25)
                tg = np.arange(tgrid[0], tgrid[-1], 0.25)
                t_at_true = np.interp(c_tr, tg, tv)
                in_c = np.abs(line.curvature_at(c_tr)) > 0
                ok = np.isfinite(e)
                s_c = compare(t_at_true[ok & in_c], e[ok & in_c])
                s_s = compare(t_at_true[ok & ~in_c], e[ok & ~in_c])
                print(f"    {ch:8s} vs truth: curves RMSE {s_c['rmse']:.2f} mm CC {s_c['cc']:.3f} | straight "
                      f"RMSE {s_s['rmse']:.2f} mm CC {s_s['cc']:.3f}")
                for sec in line.sections():
                    sc = score_against_reference(c_est, e, ref, ch, sec.start_m, sec.end_m)
                    if sc["n"]:
                        print(f"      {sec.code}: vs reference RMSD {sc['rmsd_pct']:.1f} % CC {sc['cc']:.3f} "
                              f"RMSE {sc['rmse_mm']:.2f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
