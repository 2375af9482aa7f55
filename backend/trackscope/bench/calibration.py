"""Calibration benchmark (``trackscope bench calibration``): the targets of issue 14, measured.

Every trial simulates a run of a car that differs from its preset (:func:`trackscope.simulate.run.simulate_run`,
6DOF responses, FRA class 4, 5 % noise, GNSS speed noise as in the field), writes it as a log whose
metadata names **only the preset**, and analyses it three ways with :func:`trackscope.pipeline.analyze_run`:

* ``preset``: ``calibrate=False`` (what the analysis gave before this issue);
* ``true``: the true parameters given (``calibrate=False``): the reference the calibration must reach;
* ``calibrated``: the default analysis (calibration on, from the run alone).

Scores: RMSD % (eq. 3.17) against the band-limited truth below the sensor, over the run less 50 m
at each end, uncorrected (as ``bench robustness``).  Cases: crush-loaded (car body +35 %, secondary
springs +20 %), worn dampers (secondary damping -50 %, primary damping -40 %, secondary springs
-20 %), springs and dampers half the preset's, and the preset itself (a car that matches it).
Parameter recovery: whether the true multiplier (in units of the preset's car-body mass: only
ratios are identifiable) lies in the stated 95 % interval, per parameter over every trial.
Cost: calibration and whole analysis of an hour-long 100 Hz log.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.linalg

from trackscope.bench.robustness import score_profile
from trackscope.estimation import calibration as cal
from trackscope.estimation.params import VehicleParams, load_vehicle
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import AnalysisOptions, analyze_run
from trackscope.simulate.run import simulate_run

__all__ = ["CASES", "true_vehicle", "true_multipliers", "run_trial", "main"]

EDGE_M = 50.0
_SEC_K = ("secondary_vertical_stiffness_n_per_m", "secondary_lateral_stiffness_n_per_m")
_SEC_C = ("secondary_vertical_damping_n_s_per_m", "secondary_lateral_damping_n_s_per_m")
_PRI_K = ("primary_vertical_stiffness_n_per_m", "primary_lateral_stiffness_n_per_m")
_PRI_C = ("primary_vertical_damping_n_s_per_m", "primary_lateral_damping_n_s_per_m")
_BODY = ("car_body_mass_kg", "car_body_pitch_inertia_kg_m2", "car_body_yaw_inertia_kg_m2",
         "car_body_roll_inertia_kg_m2")

#: case -> list of (fields, factor)
CASES: dict[str, list[tuple[tuple[str, ...], float]]] = {
    "crush-loaded (body +35 %, secondary springs +20 %)": [(_BODY, 1.35), (_SEC_K, 1.2)],
    "worn dampers (sec. c -50 %, prim. c -40 %, sec. k -20 %)": [(_SEC_C, 0.5), (_PRI_C, 0.6), (_SEC_K, 0.8)],
    "springs and dampers half the preset's": [(_SEC_K + _SEC_C + _PRI_K + _PRI_C, 0.5)],
    "matches its preset": [],
}


def true_vehicle(preset: str, case: str) -> VehicleParams:
    """The simulated car of a case."""
    p = load_vehicle(preset)
    changes = {}
    for fields, factor in CASES[case]:
        for f in fields:
            if getattr(p, f) is not None:
                changes[f] = getattr(p, f) * factor
    return p.replace(name=f"{preset}-true", **changes)


def true_multipliers(preset: VehicleParams, true: VehicleParams, channel: str) -> dict[str, float]:
    """The multipliers a perfect calibration finds: the true ratios in the preset's car-body mass."""
    scale = preset.car_body_mass_kg / true.car_body_mass_kg
    return {s.key: getattr(true, s.fields[0]) * scale / getattr(preset, s.fields[0])
            for s in cal.CHANNEL_PARAMETERS[channel]}


def _scores(result, truth) -> dict[str, float]:
    d = result.profile["distance_m"].to_numpy()
    hi = float(truth["distance_m"].iloc[-1]) - EDGE_M
    out = {}
    for ch in ("vertical", "lateral"):
        tr = np.interp(d, truth["distance_m"], truth[f"{ch}_bandpassed_mm"], left=np.nan, right=np.nan)
        out[ch] = score_profile(d, result.profile[f"{ch}_mm"].to_numpy(), tr, EDGE_M, hi)["rmsd_pct"]
    return out


def run_trial(preset: str, case: str, seed: int, length_m: float, speed_kmh) -> dict[str, Any]:
    """Simulate one run of a case and analyse it with the preset, the truth and the calibration."""
    pv = load_vehicle(preset)
    true = true_vehicle(preset, case)
    row: dict[str, Any] = {"preset": preset, "case": case, "seed": seed}
    with tempfile.TemporaryDirectory(prefix="trackscope-calib-") as tmp:
        run = simulate_run(Path(tmp) / "run.csv", vehicle=true.to_dict(), length_m=length_m, speed_kmh=speed_kmh,
                           seed=seed, metadata={"vehicle": preset})
        meta = read_sidecar(run["log"])
        truth = pd.read_csv(run["truth"], comment="#")
        row["preset_rmsd"] = _scores(analyze_run(run["log"], meta, options=AnalysisOptions(calibrate=False)), truth)
        row["true_rmsd"] = _scores(analyze_run(run["log"], meta, options=AnalysisOptions(
            vehicle=true.to_dict(), calibrate=False)), truth)
        t0 = time.perf_counter()
        res = analyze_run(run["log"], meta)
        row["analysis_s"] = time.perf_counter() - t0
        row["calibrated_rmsd"] = _scores(res, truth)
    c = res.summary["calibration"]
    row["used_channels"] = list(c.get("used_channels") or [])
    row["calibration_s"] = float(c.get("step_s") or 0.0)
    row["lr"] = {ch: d["lr_statistic"] for ch, d in (c.get("channels") or {}).items()}
    cover = []
    for ch, d in (c.get("channels") or {}).items():
        tm = true_multipliers(pv, true, ch)
        for p in d["parameters"]:
            iv = p["multiplier_interval95"]
            if iv is None:
                continue
            cover.append({"channel": ch, "key": p["key"], "identified": p["identified"],
                          "inside": bool(iv[0] <= tm[p["key"]] <= iv[1]), "fitted": p["multiplier"],
                          "true": tm[p["key"]]})
    row["coverage"] = cover
    return row


def hour_cost(seed: int = 1, minutes: float = 60.0) -> dict[str, Any]:
    """Calibration and analysis time of an hour-long 100 Hz log of a worn car (one process)."""
    preset = "narrow-gauge-local"
    true = true_vehicle(preset, "worn dampers (sec. c -50 %, prim. c -40 %, sec. k -20 %)")
    with tempfile.TemporaryDirectory(prefix="trackscope-calib-hour-") as tmp:
        t0 = time.perf_counter()
        speed_kmh = 90.0
        run = simulate_run(Path(tmp) / "hour.csv.gz", vehicle=true.to_dict(), length_m=minutes * 60 * speed_kmh / 3.6,
                           speed_kmh=speed_kmh, seed=seed, metadata={"vehicle": preset})
        t_sim = time.perf_counter() - t0
        meta = read_sidecar(run["log"])
        out = {"simulate_s": t_sim, "minutes": minutes}
        for label, opts in (("without calibration", AnalysisOptions(calibrate=False)), ("with calibration", AnalysisOptions())):
            t0 = time.perf_counter()
            res = analyze_run(run["log"], meta, options=opts)
            out[label] = {"wall_s": time.perf_counter() - t0,
                          "calibration_s": float((res.summary.get("calibration") or {}).get("step_s") or 0.0),
                          "used": (res.summary.get("calibration") or {}).get("used_channels")}
    return out


def _mean(values):
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def main(argv=None) -> int:
    """Run the benchmark and print the measured numbers.

    Parameters
    ----------
    argv : list of str, optional
        ``--seeds N`` (default 3), ``--first-seed S``, ``--length-m L`` (default 4000),
        ``--presets P,..`` (default narrow-gauge-local,standard-gauge-set2), ``--speed-kmh V`` or
        ``--speed-profile`` (60 -> 110 km/h over the run), ``--no-hour``, ``--hour-minutes M``,
        ``--compare-methods`` (innovation likelihood vs the chosen spectral likelihood).

    Returns
    -------
    int
        0 when every target is met, 1 otherwise.
    """
    p = argparse.ArgumentParser(prog="trackscope bench calibration", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--length-m", type=float, default=4000.0)
    p.add_argument("--presets", default="narrow-gauge-local,standard-gauge-set2")
    p.add_argument("--speed-kmh", type=float, default=90.0)
    p.add_argument("--speed-profile", action="store_true", help="60 -> 110 km/h linearly over the run")
    p.add_argument("--cases", default="all", help="comma list of case numbers 1-4 (default all)")
    p.add_argument("--no-hour", action="store_true", help="skip the hour-long log")
    p.add_argument("--hour-minutes", type=float, default=60.0)
    p.add_argument("--compare-methods", action="store_true")
    if argv is None:
        argv = sys.argv[1:]
        if argv[:2] == ["bench", "calibration"]:
            argv = argv[2:]
    args = p.parse_args(list(argv))
    print(f"$ trackscope bench calibration {' '.join(shlex.quote(a) for a in argv)}".rstrip(), flush=True)
    speed = [(0.0, 60.0), (args.length_m, 110.0)] if args.speed_profile else args.speed_kmh
    names = list(CASES)
    if args.cases != "all":
        names = [names[int(i) - 1] for i in args.cases.split(",")]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rows = []
    t_start = time.perf_counter()
    for preset in args.presets.split(","):
        for case in names:
            for seed in seeds:
                r = run_trial(preset, case, seed, args.length_m, speed)
                rows.append(r)
                print(f"  {preset:20} {case[:32]:32} seed {seed}: "
                      + " ".join(f"{k[:3]} V {r[k]['vertical']:.1f} L {r[k]['lateral']:.1f}"
                                 for k in ("preset_rmsd", "true_rmsd", "calibrated_rmsd"))
                      + f"  used {','.join(r['used_channels']) or '-'}", file=sys.stderr, flush=True)
    failed = []
    print()
    print(f"Runs: {args.length_m:g} m, {'60 -> 110 km/h' if args.speed_profile else f'{args.speed_kmh:g} km/h'}, "
          f"FRA class 4, 5 % noise, 100 Hz, 6DOF responses; metadata names only the preset; seeds {seeds[0]}..{seeds[-1]}.")
    print("RMSD % (mean over seeds [worst seed]); 'gap' = calibrated - true parameters (target <= 2 points for far cars,"
          " <= 0.5 points lost for a matching car).")
    hdr = (f"{'preset':20} {'case':55} {'ch':4} | {'preset':>14} {'true params':>14} {'calibrated':>14} | "
           f"{'gap':>6} {'worst gap':>9} | used | target")
    print(hdr)
    print("-" * len(hdr))
    for preset in args.presets.split(","):
        for case in names:
            sel = [r for r in rows if r["preset"] == preset and r["case"] == case]
            matching = not CASES[case]
            for ch in ("vertical", "lateral"):
                pr = [r["preset_rmsd"][ch] for r in sel]
                tr = [r["true_rmsd"][ch] for r in sel]
                ca = [r["calibrated_rmsd"][ch] for r in sel]
                gaps = [c - t for c, t in zip(ca, tr)]
                used = sum(ch in r["used_channels"] for r in sel)
                if matching:
                    gaps = [c - p_ for c, p_ in zip(ca, pr)]  # against the preset analysis (= truth here)
                    ok = max(gaps) <= 0.5
                else:
                    ok = max(gaps) <= 2.0
                if not ok:
                    failed.append(f"{preset} / {case} / {ch}")
                print(f"{preset:20} {case:55} {ch[:4]:4} | {_mean(pr):6.1f} [{max(pr):5.1f}] {_mean(tr):6.1f} [{max(tr):5.1f}]"
                      f" {_mean(ca):6.1f} [{max(ca):5.1f}] | {_mean(gaps):+6.2f} {max(gaps):+9.2f} | {used}/{len(sel)}  | "
                      f"{'met' if ok else 'NOT met'}")
    cov = [c for r in rows for c in r["coverage"]]
    print("\nParameters inside their stated 95 % intervals (all trials; target >= 90 %):")
    keys = sorted({(c["channel"], c["key"]) for c in cov})
    for ch, key in keys:
        sel = [c for c in cov if c["channel"] == ch and c["key"] == key]
        ident = [c for c in sel if c["identified"]]
        share = 100.0 * sum(c["inside"] for c in sel) / len(sel)
        errs = [abs(math.log(c["fitted"] / c["true"])) for c in sel]
        print(f"  {ch:8} {key:4}: {share:5.1f} % of {len(sel):3d} (identified in {len(ident):3d}), "
              f"median |error| {100 * float(np.median(errs)):.1f} %, worst {100 * max(errs):.1f} %")
    total = 100.0 * sum(c["inside"] for c in cov) / max(len(cov), 1)
    ident_all = [c for c in cov if c["identified"]]
    total_id = 100.0 * sum(c["inside"] for c in ident_all) / max(len(ident_all), 1)
    print(f"  all parameters: {total:.1f} % of {len(cov)}; identified ones: {total_id:.1f} % of {len(ident_all)}"
          f" -> {'met' if total >= 90.0 else 'NOT met'}")
    if total < 90.0:
        failed.append("interval coverage")
    cal_s = [r["calibration_s"] for r in rows]
    an_s = [r["analysis_s"] for r in rows]
    print(f"\nCost per {args.length_m:g} m run: calibration {np.median(cal_s):.2f} s median "
          f"[{min(cal_s):.2f}..{max(cal_s):.2f}], whole analysis with it {np.median(an_s):.2f} s median")
    if not args.no_hour:
        h = hour_cost(minutes=args.hour_minutes)
        w, wo = h["with calibration"], h["without calibration"]
        ok = w["wall_s"] < 10.0
        print(f"Hour-long log ({h['minutes']:g} min, 100 Hz, worn car): analysis without calibration "
              f"{wo['wall_s']:.2f} s, with calibration {w['wall_s']:.2f} s (calibration itself "
              f"{w['calibration_s']:.2f} s, used: {w['used']}) -> target < 10 s {'met' if ok else 'NOT met'}"
              f" (simulating the log took {h['simulate_s']:.0f} s, not counted)")
        if not ok:
            failed.append("hour-long log cost")
    if args.compare_methods:
        _compare_methods(seeds[0])
    print(f"\n{len(rows)} trials in {time.perf_counter() - t_start:.0f} s (the shared 2-core machine: timings "
          "are pessimistic under load)")
    if failed:
        print("targets not met: " + "; ".join(failed))
    return 1 if failed else 0


def _compare_methods(seed: int) -> None:
    """Innovation likelihood of the estimator's filter model vs the spectral likelihood (chosen)."""
    from trackscope.estimation import calibration_innovations as ci  # only for this comparison
    from trackscope.estimation.models import build_model
    from trackscope.simulate.responses import simulate_responses
    from trackscope.track.generator import generate_profile

    preset = load_vehicle("narrow-gauge-local")
    case = "worn dampers (sec. c -50 %, prim. c -40 %, sec. k -20 %)"
    true = true_vehicle("narrow-gauge-local", case)
    print("\nMethod comparison (worn dampers, narrow-gauge-local, 1500 m at 90 km/h, the same data):")
    for ch in ("vertical", "lateral"):
        x, prof = generate_profile(1700.0, 0.25, 4, ch, seed=seed)
        r = simulate_responses(build_model(true, f"6dof-{ch}"), x, prof, 25.0, 100.0, length_m=1500.0,
                               noise_pct=5.0, seed=seed + 1000, start_m=20.0, sensor_x_m=preset.half_car_body_base_m)
        tm = true_multipliers(preset, true, ch)
        with warnings.catch_warnings():
            # the smoother's ill-conditioning warnings of models far from the truth are expected here
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            inn = ci.fit_innovations(preset, ch, r["sensor_acc_mps2"], r["rate_car_body_rps"], 25.0, 100.0,
                                     sensor_x_m=preset.half_car_body_base_m)
        sp = cal.channel_spectra(ch, r["sensor_acc_mps2"], r["rate_car_body_rps"], r["speed_mps"], 100.0,
                                 sensor_x_m=preset.half_car_body_base_m)
        wh = cal.fit_channel(sp, preset)
        for label, mult, t in (("innovation ML (filter model)", inn["multipliers"], inn["elapsed_s"]),
                               ("spectral ML (chosen)", wh.multipliers(), wh.elapsed_s)):
            txt = ", ".join(f"{k} {mult[k]:.2f}/{tm[k]:.2f}" for k in cal.DEFAULT_KEYS)
            print(f"  {ch:8} {label:30} fitted/true: {txt}   {t:.1f} s")


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
