"""Multi-run fusion benchmark (``trackscope bench fusion``): issue 9's targets, measured.

Simulated station-to-station runs over one line (:func:`bench_line`: 6 km, two stations, three
curves, line speed 120 km/h) with :func:`trackscope.simulate.line_run.simulate_line_run`, each
analysed by :func:`trackscope.pipeline.analyze_run` exactly as ``trackscope analyze --line`` does,
then fused by :mod:`trackscope.fusion`.  Scored against the simulator's true track (up frame),
band-passed with the spec's filter, over the chainage every run covers less 100 m at each end.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trackscope.estimation.params import load_vehicle
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import analyze_run
from trackscope.simulate.line_run import simulate_line_run
from trackscope.track.earth import local_to_latlon
from trackscope.track.filters import bandpass_distance
from trackscope.track.line import Curve, Line, Station
from trackscope.track.stats import cc, rmsd_pct

__all__ = ["RunSpec", "bench_line", "default_specs", "simulate_run", "loose_device", "main"]

GRID_M = 0.25
PRESET = "narrow-gauge-local"
TRACK_SEED = 20261217
FRA_CLASS = 5
#: Vehicle fields perturbed per car (a car differs from its preset by up to +-5 % in each).
CAR_FIELDS = (
    "car_body_mass_kg", "car_body_pitch_inertia_kg_m2", "car_body_yaw_inertia_kg_m2",
    "bogie_mass_kg", "bogie_pitch_inertia_kg_m2", "bogie_yaw_inertia_kg_m2",
    "primary_vertical_stiffness_n_per_m", "primary_vertical_damping_n_s_per_m",
    "secondary_vertical_stiffness_n_per_m", "secondary_vertical_damping_n_s_per_m",
    "primary_lateral_stiffness_n_per_m", "primary_lateral_damping_n_s_per_m",
    "secondary_lateral_stiffness_n_per_m", "secondary_lateral_damping_n_s_per_m",
)


def bench_line(length_m: float = 6000.0) -> Line:
    """The benchmark line: two stations ``length_m`` apart, three curves, 120 km/h line speed.

    Station positions are computed from the line's own curvature (heading integrated over
    chainage), so the derived alignment has scale 1.
    """
    curves = [
        Curve(1200.0, 1900.0, 1800.0, 80.0, 80.0, 50.0),
        Curve(2900.0, 3500.0, -1500.0, 90.0, 90.0, 60.0),
        Curve(4400.0, 5000.0, 2000.0, 70.0, 70.0, 40.0),
    ]
    curves = [c for c in curves if c.end_m < length_m - 300.0]
    proto = Line("BENCH", "Fusion benchmark line", [Station("A", "Alpha", 0.0), Station("B", "Beta", length_m)],
                 curves=curves, max_speed_kmh=120.0)
    step = 1.0
    cg = np.arange(0.0, length_m + step / 2, step)
    heading = math.radians(40.0) + np.concatenate([[0.0], np.cumsum(0.5 * (proto.curvature_at(cg)[1:]
                                                                           + proto.curvature_at(cg)[:-1]) * step)])
    east = np.concatenate([[0.0], np.cumsum(step * np.sin(0.5 * (heading[1:] + heading[:-1])))])
    north = np.concatenate([[0.0], np.cumsum(step * np.cos(0.5 * (heading[1:] + heading[:-1])))])
    lat, lon = local_to_latlon(east, north, 35.10, 136.90)
    stations = [Station("A", "Alpha", 0.0, float(lat[0]), float(lon[0])),
                Station("B", "Beta", length_m, float(lat[-1]), float(lon[-1]))]
    al = np.column_stack([cg[::20], lat[::20], lon[::20]])
    return Line("BENCH", "Fusion benchmark line", stations, curves=curves, max_speed_kmh=120.0, alignment=al,
                description="Simulated line of `trackscope bench fusion`")


@dataclass
class RunSpec:
    """One simulated run of the benchmark.

    Attributes
    ----------
    name : str
    direction : {"up", "down"}
    cruise_kmh : float
        Driver's target speed, km/h.
    convention : {"ios", "android"}
    seed : int
        Noise / GNSS / car seed.
    car_scale : dict
        Factor per vehicle field of the simulated car (the analysis uses the preset).
    loose : bool
        A loose device knocking on the floor (:func:`loose_device`).
    tilt_deg : (float, float)
    """

    name: str
    direction: str
    cruise_kmh: float
    convention: str
    seed: int
    car_scale: dict = field(default_factory=dict)
    loose: bool = False
    tilt_deg: tuple = (0.0, 0.0)


def default_specs(n_good: int = 8, seed: int = 1, bad: bool = False) -> list[RunSpec]:
    """The benchmark's runs: ``n_good`` cars (+-5 %), 50-110 km/h, both directions and conventions.

    With ``bad`` a further run: a car far from its preset (every stiffness x1.15, every damping
    x0.8, body mass x0.9) carrying a loose, knocking device (:func:`loose_device`); alone it scores
    36-41 % RMSD as placed, 24-29 % after registration to the truth.
    """
    rng = np.random.default_rng([seed, 9])
    speeds = np.linspace(50.0, 110.0, n_good)
    rng.shuffle(speeds)
    specs = []
    for i in range(n_good):
        scale = {f: float(1.0 + rng.uniform(-0.05, 0.05)) for f in CAR_FIELDS}
        specs.append(RunSpec(
            name=f"run{i + 1:02d}", direction="up" if i % 2 == 0 else "down", cruise_kmh=float(speeds[i]),
            convention="ios" if (i // 2) % 2 == 0 else "android", seed=1000 * seed + i + 1, car_scale=scale,
            tilt_deg=(float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)))))
    if bad:
        scale = {f: 1.0 for f in CAR_FIELDS}
        for f in CAR_FIELDS:
            if "stiffness" in f:
                scale[f] = 1.15
            elif "damping" in f:
                scale[f] = 0.8
        scale["car_body_mass_kg"] = 0.9
        specs.append(RunSpec(name="bad", direction="up", cruise_kmh=85.0, convention="android",
                             seed=1000 * seed + 99, car_scale=scale, loose=True, tilt_deg=(1.0, -1.5)))
    return specs


def loose_device(log_path: Path, seed: int, *, knock_rate_hz: float = 3.0, knock_g: float = 0.01,
                 rattle_g: float = 0.003, rattle_rps: float = 0.001) -> None:
    """Make a simulated log look like a device lying loose on the floor (in place).

    Knocks: Poisson times (``knock_rate_hz``), each a decaying 15-35 Hz oscillation of random
    amplitude (exponential, mean ``knock_g``) on every accelerometer axis and a smaller one on the
    gyros; rattle: band-limited (0.5-8 Hz) noise of ``rattle_g`` / ``rattle_rps`` RMS, the device
    rocking on its loose support.  Plain or gzip CSV log v1.
    """
    from scipy import signal

    path = Path(log_path)
    raw = path.read_bytes()
    gz = raw[:2] == b"\x1f\x8b"
    if gz:
        import gzip

        raw = gzip.decompress(raw)
    lines = raw.decode("utf-8").splitlines(keepends=True)
    n_comment = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    frame = pd.read_csv(io.StringIO("".join(lines[n_comment:])))
    t = frame["time_s"].to_numpy()
    n = t.size
    fs = 1.0 / float(np.median(np.diff(t)))
    rng = np.random.default_rng([seed, 4242])
    n_knock = rng.poisson(knock_rate_hz * (t[-1] - t[0]))
    kt = rng.integers(0, n, n_knock)
    pulses = np.zeros((6, n))
    tk = np.arange(int(0.3 * fs)) / fs
    for k in kt:
        f0 = rng.uniform(15.0, 35.0)
        amp = rng.exponential(1.0)
        shape = np.exp(-tk / 0.04) * np.sin(2 * np.pi * f0 * tk + rng.uniform(0, 2 * np.pi))
        m = min(tk.size, n - k)
        pulses[:, k:k + m] += amp * rng.normal(0.0, 1.0, (6, 1)) * shape[:m]
    sos = signal.butter(2, [0.5, 8.0], btype="bandpass", fs=fs, output="sos")
    for j, col in enumerate(("acc_x_g", "acc_y_g", "acc_z_g")):
        rattle = signal.sosfilt(sos, rng.normal(0.0, 1.0, n))
        rattle *= rattle_g / max(float(np.std(rattle)), 1e-12)
        frame[col] = frame[col] + knock_g * pulses[j] + rattle
    for j, col in enumerate(("gyro_x_rps", "gyro_y_rps", "gyro_z_rps")):
        rattle = signal.sosfilt(sos, rng.normal(0.0, 1.0, n))
        rattle *= rattle_rps / max(float(np.std(rattle)), 1e-12)
        frame[col] = frame[col] + 0.2 * knock_g * pulses[3 + j] + rattle
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.7g", na_rep="", lineterminator="\n")
    text = ("".join(lines[:n_comment]) + buf.getvalue()).encode("utf-8")
    if gz:
        import gzip

        text = gzip.compress(text, mtime=0)
    path.write_bytes(text)


def simulate_run(spec: RunSpec, line: Line, workdir: Path, *, gnss_sigma_m: float = 1.5,
                 track_seed: int = TRACK_SEED, fra_class: int = FRA_CLASS, defects=(), day: float = 0.0,
                 started_at: str | None = None) -> dict[str, Any]:
    """Simulate one run (log + sidecar + truth) and return the paths (``simulate_line_run``'s dict)."""
    base = load_vehicle(PRESET)
    car = {"base": PRESET, "name": f"car-{spec.name}"}
    for f, factor in spec.car_scale.items():
        car[f] = getattr(base, f) * factor
    a, b = (line.stations[0].code, line.stations[-1].code)
    if spec.direction == "down":
        a, b = b, a
    meta = {"vehicle": PRESET, "started_at": started_at or "2026-12-01T08:00:00+09:00", "train": spec.name}
    run = simulate_line_run(
        workdir / f"{spec.name}.csv.gz", line, direction=spec.direction, from_station=a, to_station=b,
        vehicle=car, seed=spec.seed, acc_convention=spec.convention, tilt_deg=spec.tilt_deg,
        gnss_sigma_m=gnss_sigma_m, gnss_white_m=0.5, cruise_kmh=spec.cruise_kmh, track_seed=track_seed,
        fra_class=fra_class, defects=list(defects), day=day, metadata=meta, noise_pct=5.0)
    if spec.loose:
        loose_device(Path(run["log"]), spec.seed)
    return run


def truth_on_grid(profile_path, chainage_m: np.ndarray) -> dict[str, np.ndarray]:
    """The simulator's true track (up frame), band-passed with the spec filter, at ``chainage_m``."""
    true = pd.read_csv(profile_path)
    c = true["chainage_m"].to_numpy()
    grid = np.arange(c[0], c[-1] + 1e-9, GRID_M)
    out = {}
    for ch in ("vertical", "lateral"):
        bp = bandpass_distance(np.interp(grid, c, true[f"{ch}_mm"].to_numpy()), GRID_M)
        out[ch] = np.interp(chainage_m, grid, bp, left=np.nan, right=np.nan)
    return out


def score(est_mm: np.ndarray, truth_mm: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    """RMSD % (eq. 3.17) and CC of an estimate against the truth over ``mask``."""
    m = np.isfinite(est_mm) & np.isfinite(truth_mm)
    if mask is not None:
        m &= mask
    return {"rmsd_pct": rmsd_pct(truth_mm[m], est_mm[m]), "cc": cc(truth_mm[m], est_mm[m]),
            "n": int(m.sum())}


# ----------------------------------------------------------------------------------------------
# the benchmark
# ----------------------------------------------------------------------------------------------
@dataclass
class AnalysedRun:
    """A simulated run after the pipeline: its estimate for the fusion and its truth."""

    spec: RunSpec
    estimate: Any  # trackscope.fusion.core.RunEstimate
    truth: np.ndarray  # (2, n) on the line grid
    analyse_s: float
    placement_sigma_m: float | None


def analyse_runs(specs, line: Line, workdir: Path, grid, *, progress=print, defects=(), day: float = 0.0,
                 time_days: float = 0.0, reference=None) -> list[AnalysedRun]:
    """Simulate (or reuse from ``workdir``) and analyse every run; build its :class:`RunEstimate`."""
    from trackscope.fusion.condition import run_from_profile

    out = []
    for sp in specs:
        log = workdir / f"{sp.name}.csv.gz"
        if not log.is_file():
            run = simulate_run(sp, line, workdir, defects=defects, day=day)
        else:
            run = {"log": log, "profile": workdir / f"{sp.name}.profile.csv.gz"}
        t0 = time.perf_counter()
        res = analyze_run(run["log"], read_sidecar(run["log"]), line=line, reference=reference)
        t_an = time.perf_counter() - t0
        est = run_from_profile(sp.name, grid, res.profile, time_days=time_days, direction=res.summary.get("direction"),
                               summary=res.summary, info={"cruise_kmh": sp.cruise_kmh})
        sig = est.chainage_sd_m
        tr = truth_on_grid(run["profile"], grid.chainage_m)
        out.append(AnalysedRun(sp, est, np.vstack([tr["vertical"], tr["lateral"]]), t_an, sig))
        progress(f"  {sp.name}: {sp.direction:4} {sp.cruise_kmh:5.1f} km/h {sp.convention:7}"
                 f"{' LOOSE DEVICE, car far from preset' if sp.loose else ''} analysed in {t_an:.1f} s")
    return out


def _full(grid, est) -> np.ndarray:
    out = np.full((2, grid.n), np.nan)
    out[:, est.i0:est.i0 + est.m] = est.values_mm
    return out


def _shape_scores(grid, values, truth, mask) -> tuple[dict, dict, float]:
    """Scores as placed and after aligning the profile to the truth (its frame error removed)."""
    from trackscope.fusion.registration import apply_warp, register

    as_placed = {ch: score(values[k], truth[k], mask) for k, ch in enumerate(("vertical", "lateral"))}
    w = register(values, truth, grid.start_m, grid.grid_m)
    aligned = apply_warp(values, grid.start_m, grid.grid_m, w)
    shape = {ch: score(aligned[k], truth[k], mask) for k, ch in enumerate(("vertical", "lateral"))}
    knots_in = (w.knots_m > grid.start_m + 100) & (w.knots_m < grid.start_m + grid.n * grid.grid_m - 100)
    frame_rms = float(np.sqrt(np.mean(w.shift_m[knots_in] ** 2))) if knots_in.any() else float("nan")
    return as_placed, shape, frame_rms


def _coverage(est, sd, truth, mask) -> float:
    e = est - truth
    m = mask & np.isfinite(e) & np.isfinite(sd)
    return float(np.mean(np.abs(e[m]) <= sd[m])) if m.any() else float("nan")


def _fmt_s(d):
    return f"{d['rmsd_pct']:5.1f} % / {d['cc']:.4f}"


def accuracy_bench(runs: list[AnalysedRun], bad: AnalysedRun | None, grid, *, say=print) -> dict[str, Any]:
    """Section A-C of the benchmark: single runs, plain mean, fused; the bad run; coverage."""
    from trackscope.fusion.condition import fused_arrays
    from trackscope.fusion.core import fuse_runs, plain_mean
    from trackscope.fusion.registration import apply_warp, register

    truth = runs[0].truth
    cg = grid.chainage_m
    mask = (cg > grid.start_m + 100) & (cg < grid.start_m + (grid.n - 1) * grid.grid_m - 100)
    res: dict[str, Any] = {"runs": []}
    say("")
    say("A. Accuracy, 6-60 m band, scored over the line less 100 m at each end (RMSD % eq. 3.17 / CC)")
    say("   'as placed' = at the chainage the pipeline gives; 'shape' = after aligning the profile to the truth")
    say("   with the same window registration (its frame error removed; the RMS of that correction is shown).")
    say(f"   {'run':7} {'dir':4} {'km/h':>5} {'conv':7} | {'vertical as placed':>19} {'lateral as placed':>19} | "
        f"{'vertical shape':>19} {'lateral shape':>19} | frame m")
    singles = []
    for r in runs + ([bad] if bad else []):
        ap, sh, fr = _shape_scores(grid, _full(grid, r.estimate), truth, mask)
        row = {"run": r.spec.name, "direction": r.spec.direction, "cruise_kmh": r.spec.cruise_kmh,
               "convention": r.spec.convention, "loose": r.spec.loose, "as_placed": ap, "shape": sh,
               "frame_rms_m": fr}
        res["runs"].append(row)
        if r is not bad:
            singles.append(row)
        say(f"   {r.spec.name:7} {r.spec.direction:4} {r.spec.cruise_kmh:5.0f} {r.spec.convention:7} | "
            f"{_fmt_s(ap['vertical']):>19} {_fmt_s(ap['lateral']):>19} | {_fmt_s(sh['vertical']):>19} "
            f"{_fmt_s(sh['lateral']):>19} | {fr:.2f}")
    ests = [r.estimate for r in runs]
    t0 = time.perf_counter()
    state = fuse_runs(ests, grid)
    t_fuse = time.perf_counter() - t0
    arr = fused_arrays(state)
    fused = np.vstack([arr["vertical_mm"], arr["lateral_mm"]])
    pm, lags = plain_mean(ests, grid)
    f_ap, f_sh, f_fr = _shape_scores(grid, fused, truth, mask)
    p_ap, p_sh, p_fr = _shape_scores(grid, pm, truth, mask)
    best = {k: {ch: min(singles, key=lambda r: r[k][ch]["rmsd_pct"])[k][ch] for ch in ("vertical", "lateral")}
            for k in ("as_placed", "shape")}
    say("")
    say(f"   {'best single run':29} | {_fmt_s(best['as_placed']['vertical']):>19} "
        f"{_fmt_s(best['as_placed']['lateral']):>19} | {_fmt_s(best['shape']['vertical']):>19} "
        f"{_fmt_s(best['shape']['lateral']):>19} |")
    say(f"   {'plain mean (xcorr lag, equal)':29} | {_fmt_s(p_ap['vertical']):>19} {_fmt_s(p_ap['lateral']):>19} | "
        f"{_fmt_s(p_sh['vertical']):>19} {_fmt_s(p_sh['lateral']):>19} | {p_fr:.2f}")
    say(f"   {'FUSED (registered, weighted)':29} | {_fmt_s(f_ap['vertical']):>19} {_fmt_s(f_ap['lateral']):>19} | "
        f"{_fmt_s(f_sh['vertical']):>19} {_fmt_s(f_sh['lateral']):>19} | {f_fr:.2f}")
    say(f"   fusion of {len(ests)} runs x {grid.n * grid.grid_m / 1000:.0f} km: {t_fuse:.1f} s; plain-mean lags "
        + ", ".join(f"{x:+.2f}" for x in lags) + " m")
    res.update(fused={"as_placed": f_ap, "shape": f_sh, "frame_rms_m": f_fr}, plain_mean={
        "as_placed": p_ap, "shape": p_sh, "frame_rms_m": p_fr, "lags_m": lags}, best_single=best, fuse_s=t_fuse,
        records=[rec.to_dict() for rec in state.records.values()])
    for kind in ("as_placed", "shape"):
        for ch in ("vertical", "lateral"):
            f, p, b = f_sh if kind == "shape" else f_ap, p_sh if kind == "shape" else p_ap, best[kind][ch]
            ok = (f[ch]["rmsd_pct"] <= 4.0 and f[ch]["cc"] >= 0.999)
            say(f"   target {kind:9} {ch:8}: RMSD <= 4 % and CC >= 0.999: {'met' if ok else 'NOT met'} "
                f"({f[ch]['rmsd_pct']:.2f} % / {f[ch]['cc']:.4f}); better than best single "
                f"({b['rmsd_pct']:.2f} %): {'yes' if f[ch]['rmsd_pct'] < b['rmsd_pct'] else 'NO'}; not worse than "
                f"plain mean ({p[ch]['rmsd_pct']:.2f} %): {'yes' if f[ch]['rmsd_pct'] <= p[ch]['rmsd_pct'] else 'NO'}")
    # --- B: the bad run -------------------------------------------------------------------
    if bad is not None:
        say("")
        say("B. One bad run added (car far from its preset + loose, knocking device)")
        st_b = fuse_runs(ests + [bad.estimate], grid)
        arr_b = fused_arrays(st_b)
        fb = np.vstack([arr_b["vertical_mm"], arr_b["lateral_mm"]])
        pb, _ = plain_mean(ests + [bad.estimate], grid)
        fb_ap, fb_sh, _ = _shape_scores(grid, fb, truth, mask)
        pb_ap, pb_sh, _ = _shape_scores(grid, pb, truth, mask)
        rec = st_b.records[bad.spec.name]
        res["bad"] = {"fused": {"as_placed": fb_ap, "shape": fb_sh}, "plain_mean": {"as_placed": pb_ap, "shape": pb_sh},
                      "record": rec.to_dict()}
        for kind, f0, f1, p0, p1 in (("as placed", f_ap, fb_ap, p_ap, pb_ap), ("shape", f_sh, fb_sh, p_sh, pb_sh)):
            for ch in ("vertical", "lateral"):
                df = f1[ch]["rmsd_pct"] - f0[ch]["rmsd_pct"]
                dp = p1[ch]["rmsd_pct"] - p0[ch]["rmsd_pct"]
                say(f"   {kind:9} {ch:8}: fused {f0[ch]['rmsd_pct']:.2f} -> {f1[ch]['rmsd_pct']:.2f} % "
                    f"({df:+.2f} points, target within 0.5: {'met' if abs(df) <= 0.5 else 'NOT met'}); plain mean "
                    f"{p0[ch]['rmsd_pct']:.2f} -> {p1[ch]['rmsd_pct']:.2f} % ({dp:+.2f} points)")
        flagged = rec.excluded or any(v > 1.5 for v in rec.inflation.values())
        say(f"   bad run flagged: {'yes' if flagged else 'NO'}; included {rec.included}; reasons: "
            + ("; ".join(rec.reasons) or "none"))
        others = [r for r in st_b.records.values() if r.run_id != bad.spec.name and (r.excluded or r.reasons)]
        say(f"   good runs excluded or down-weighted beyond x1.5 with the bad run present: {len(others)}"
            + (" (" + ", ".join(f"{r.run_id}: {'; '.join(r.reasons)}" for r in others) + ")" if others else ""))
    # --- C: coverage --------------------------------------------------------------------------
    say("")
    say("C. Coverage of the 1-sigma band (share of points with |error| <= sigma; target 60-76 %)")
    cov = {}
    for k, ch in enumerate(("vertical", "lateral")):
        w = register(fused, truth, grid.start_m, grid.grid_m)
        aligned = apply_warp(fused[k], grid.start_m, grid.grid_m, w)
        c_total = _coverage(fused[k], arr[f"{ch}_sd_mm"], truth[k], mask)
        c_shape = _coverage(aligned, arr[f"{ch}_sd_shape_mm"], truth[k], mask)
        # single runs: error model sigma vs the error after registration to the truth
        zs, inside = [], []
        for r in runs:
            full = _full(grid, r.estimate)
            sdf = np.full((2, grid.n), np.nan)
            sdf[:, r.estimate.i0:r.estimate.i0 + r.estimate.m] = r.estimate.sd_mm
            wr = register(full, truth, grid.start_m, grid.grid_m)
            xr = apply_warp(full[k], grid.start_m, grid.grid_m, wr)
            e = xr - truth[k]
            mm = np.isfinite(e) & np.isfinite(sdf[k]) & mask
            inside.append(np.abs(e[mm]) <= sdf[k][mm])
            zs.append(e[mm] / sdf[k][mm])
        z = np.concatenate(zs)
        c_single = float(np.mean(np.concatenate(inside)))
        cov[ch] = {"fused_total": c_total, "fused_shape": c_shape, "single_runs_error_model": c_single,
                   "single_runs_z_rms": float(np.sqrt(np.mean(z**2))),
                   "median_sd_total_mm": float(np.nanmedian(arr[f"{ch}_sd_mm"][mask])),
                   "median_sd_shape_mm": float(np.nanmedian(arr[f"{ch}_sd_shape_mm"][mask]))}
        say(f"   {ch:8}: fused, sigma incl. frame term, truth as is: {100 * c_total:.1f} % "
            f"(median sigma {cov[ch]['median_sd_total_mm']:.3f} mm) | fused shape sigma, truth aligned: "
            f"{100 * c_shape:.1f} % (median {cov[ch]['median_sd_shape_mm']:.3f} mm) | single runs (error model, "
            f"registered to the truth): {100 * c_single:.1f} %, RMS z {cov[ch]['single_runs_z_rms']:.2f}")
    res["coverage"] = cov
    res["state"] = state
    return res


def reference_bench(specs, line: Line, workdir: Path, grid, *, say=print) -> dict[str, Any]:
    """Section A2: the same runs with a recording-car reference of the line (the pipeline then aligns
    every run's chainage to it), i.e. with the consensus frame fixed by the reference."""
    from trackscope.fusion.condition import fused_arrays
    from trackscope.fusion.core import fuse_runs, plain_mean
    from trackscope.ingest.reference import load_reference
    from trackscope.simulate.line_run import recording_car_reference, true_track

    track = true_track(line, day=0.0, seed=TRACK_SEED, fra_class=FRA_CLASS)
    ref_path = recording_car_reference(workdir / "reference.csv.gz", line, track, seed=7)
    reference = load_reference(ref_path, line=line)
    runs = analyse_runs(specs, line, workdir, grid, reference=reference, progress=lambda *_: None)
    truth = runs[0].truth
    cg = grid.chainage_m
    mask = (cg > grid.start_m + 100) & (cg < grid.start_m + (grid.n - 1) * grid.grid_m - 100)
    state = fuse_runs([r.estimate for r in runs], grid)
    arr = fused_arrays(state)
    fused = np.vstack([arr["vertical_mm"], arr["lateral_mm"]])
    pm, _ = plain_mean([r.estimate for r in runs], grid)
    singles = {ch: min(score(_full(grid, r.estimate)[k], truth[k], mask)["rmsd_pct"] for r in runs)
               for k, ch in enumerate(("vertical", "lateral"))}
    out = {}
    say("")
    say("A2. The same 8 runs with a recording-car reference of the line (each run's chainage aligned to it by the")
    say("    pipeline, as analyze --reference does): the consensus frame then comes from the reference")
    for k, ch in enumerate(("vertical", "lateral")):
        f = score(fused[k], truth[k], mask)
        p = score(pm[k], truth[k], mask)
        cov = _coverage(fused[k], arr[f"{ch}_sd_mm"], truth[k], mask)
        ok = f["rmsd_pct"] <= 4.0 and f["cc"] >= 0.999
        out[ch] = {"fused": f, "plain_mean": p, "best_single_rmsd_pct": singles[ch], "coverage": cov}
        say(f"   {ch:8} as placed: fused {_fmt_s(f)} (target RMSD <= 4 %, CC >= 0.999: {'met' if ok else 'NOT met'}), "
            f"plain mean {_fmt_s(p)}, best single {singles[ch]:.1f} %; coverage of the CSV sigma {100 * cov:.1f} %")
    return out


def change_bench(runs: list[AnalysedRun], state, line: Line, grid, workdir: Path, *, say=print) -> dict[str, Any]:
    """Section D: false change flags of the good runs, and a new defect in a later run."""
    from trackscope.fusion.changes import confirm_changes, detect_changes
    from trackscope.fusion.core import check_run
    from trackscope.simulate.line_run import Defect

    say("")
    say("D. Change detection: departures of a run from the fused state (alpha 0.01 per run from the measured tail")
    say("   of single-run departures; candidates p < 0.5; min 1 mm; 100 m at stretch ends not tested)")
    false_flags = []
    for r in runs:
        rec = state.records[r.estimate.run_id]
        false_flags.extend(detect_changes(state, r.estimate, rec))
    sig = [c for c in false_flags if c.significant]
    say(f"   each of the {len(runs)} runs against the consensus of the others: {len(sig)} significant, "
        f"{len(false_flags) - len(sig)} candidate(s)"
        + "".join(f"\n     {c.run_id} {c.channel} at {c.location}: {c.size_mm:+.2f} mm, z {c.z:+.1f}, p {c.p_value:.2f}"
                  for c in false_flags))
    dip = Defect("dip", 3298.0, 3304.0, amplitude_mm=-3.0)  # a 3 mm dip (vertical + = rail higher)
    specs = [RunSpec("later1", "up", 80.0, "ios", seed=4242, car_scale={f: 1.02 for f in CAR_FIELDS}),
             RunSpec("later2", "down", 95.0, "android", seed=4243, car_scale={f: 0.98 for f in CAR_FIELDS})]
    sub = workdir / "later"
    sub.mkdir(exist_ok=True)
    later = analyse_runs(specs, line, sub, grid, defects=[dip], time_days=30.0, progress=lambda *_: None)
    found1 = detect_changes(state, later[0].estimate, check_run(state, later[0].estimate))
    found2 = confirm_changes(detect_changes(state, later[1].estimate, check_run(state, later[1].estimate)), found1)
    found = found1 + found2
    for name, fl in (("first later run", found1), ("second later run", found2)):
        hit = [c for c in fl if c.channel == "vertical" and abs(c.peak_m - 3301.0) < 10.0]
        say(f"   {name} over a new 3 mm, 6 m dip at 3+301.00: "
            + (f"found at {hit[0].location}, size {hit[0].size_mm:+.2f} mm (versine {hit[0].versine_size_mm:+.2f}), "
               f"z {hit[0].z:+.1f}, p {hit[0].p_value:.1e} ({'significant' if hit[0].significant else 'candidate'}"
               f"{', confirmed by ' + ', '.join(hit[0].confirmed_by) if hit[0].confirmed_by else ''})" if hit else
               "NOT found"))
        for c in fl:
            if c not in hit:
                say(f"     other: {c.channel} at {c.location}: {c.size_mm:+.2f} mm, z {c.z:+.1f}, p {c.p_value:.2f}"
                    f" ({'significant' if c.significant else 'candidate'})")
    hit = [c for c in found2 if c.channel == "vertical" and abs(c.peak_m - 3301.0) < 10.0]
    return {"flags_good_runs": [c.to_dict() for c in false_flags], "later_run_flags": [c.to_dict() for c in found],
            "dip_confirmed": bool(hit and hit[0].significant)}


# ----------------------------------------------------------------------------------------------
# scale: many synthetic per-run estimates over a long line
# ----------------------------------------------------------------------------------------------
def _unit_noise(rng, n: int) -> np.ndarray:
    pad = 800  # 200 m each side: no filter start-up in the returned part
    x = bandpass_distance(rng.normal(0.0, 1.0, n + 2 * pad), GRID_M)[pad:pad + n]
    return x / max(float(np.nanstd(x)), 1e-12)


def synthetic_run(k: int, truth: np.ndarray, common: np.ndarray, grid, seed: int, *, min_km: float = 5.0):
    """A synthetic run estimate: the truth seen through a placement warp, plus errors of the calibrated
    size (independent part and the part common to all runs), on a random stretch of the line.

    Stands in for a simulated log in the scale test (simulating and analysing 1,000 logs of up to
    50 km would measure the pipeline, not the fusion).
    """
    from trackscope.fusion.core import RunEstimate
    from trackscope.fusion.error_model import COMMON_FRACTION, run_sd
    from trackscope.fusion.registration import Warp, apply_warp

    rng = np.random.default_rng([seed, k])
    n = grid.n
    length = rng.uniform(min_km * 1000.0, n * GRID_M)
    a = int(rng.uniform(0, n - length / GRID_M))
    b = min(n, a + int(length / GRID_M))
    m = b - a
    speed = np.full(m, rng.uniform(50.0, 110.0))
    ramp = min(int(400.0 / GRID_M), m // 4)
    speed[:ramp] *= np.linspace(0.3, 1.0, ramp)
    speed[-ramp:] *= np.linspace(1.0, 0.3, ramp)
    knots = grid.start_m + (a + np.linspace(0, m - 1, max(2, int(m * GRID_M / 500.0)))) * GRID_M
    shift = rng.normal(0.0, 0.5) + np.cumsum(rng.normal(0.0, 0.1, knots.size))
    place = Warp(knots, -shift, np.full(knots.size, np.nan))
    vals = np.empty((2, m))
    sds = np.empty((2, m))
    for ch_i, ch in enumerate(("vertical", "lateral")):
        seen = apply_warp(truth[ch_i, a:b], grid.start_m + a * GRID_M, GRID_M, place)
        sd = run_sd(seen, speed, GRID_M, ch)
        rho = COMMON_FRACTION[ch]
        err = sd * (math.sqrt(1.0 - rho) * _unit_noise(rng, m) + math.sqrt(rho) * common[ch_i, a:b])
        vals[ch_i] = seen + err
        sds[ch_i] = sd
    return RunEstimate(f"syn{k:05d}", a, vals, sds, speed, time_days=float(k) / 20.0, direction="up",
                       chainage_sd_m=1.0)


def scale_bench(n_runs: int = 1000, line_km: float = 50.0, seed: int = 1, *, say=print) -> dict[str, Any]:
    """Fuse ``n_runs`` synthetic runs over a ``line_km`` line one after the other (incremental path:
    each run registered to the state, checked, change-tested and accumulated), then time one more
    incremental update.  Memory: the state is O(line length); runs are streamed."""
    from trackscope.fusion.changes import detect_changes
    from trackscope.fusion.core import FusionState, LineGrid, check_run
    from trackscope.track.generator import generate_profile

    grid = LineGrid(0.0, int(line_km * 1000 / GRID_M) + 1, GRID_M)
    truth = np.empty((2, grid.n))
    for i, kind in enumerate(("vertical", "lateral")):
        _, prof = generate_profile(line_km * 1000.0 + 200.0, grid_m=GRID_M, fra_class=FRA_CLASS, kind=kind,
                                   seed=seed + i)
        truth[i] = bandpass_distance(prof[:grid.n] * 1e3, GRID_M)
    rng = np.random.default_rng([seed, 77])
    common = np.vstack([_unit_noise(rng, grid.n), _unit_noise(rng, grid.n)])
    state = FusionState(grid)
    t_syn = t_fuse = 0.0
    km_total = 0.0
    n_flags = 0
    worst_update = 0.0
    for k in range(n_runs):
        t0 = time.perf_counter()
        run = synthetic_run(k, truth, common, grid, seed)
        t1 = time.perf_counter()
        rec = check_run(state, run)
        n_flags += sum(c.significant for c in detect_changes(state, run, rec)) if state.records else 0
        state.add(run, rec)
        t2 = time.perf_counter()
        t_syn += t1 - t0
        t_fuse += t2 - t1
        worst_update = max(worst_update, t2 - t1)
        km_total += run.m * GRID_M / 1000.0
        if (k + 1) % max(1, n_runs // 10) == 0:
            say(f"  {k + 1} runs fused ({km_total:.0f} run-km), fusion {t_fuse:.0f} s so far")
    # one more, timed on its own: three times (added, then taken out again), the shared machine's
    # load makes single timings scatter
    run = synthetic_run(n_runs, truth, common, grid, seed, min_km=line_km * 0.999)
    t_incs = []
    for rep in range(3):
        t0 = time.perf_counter()
        rec = check_run(state, run)
        flags = detect_changes(state, run, rec)
        state.add(run, rec)
        t_incs.append(time.perf_counter() - t0)
        if rep < 2:
            state.remove(run)
    t_inc = min(t_incs)
    arr = state.to_arrays()
    state_mb = sum(v.nbytes for v in arr.values()) / 2**20
    excluded = sum(1 for r in state.records.values() if r.excluded)
    mean_v = state.consensus("vertical")[0]
    m = np.isfinite(mean_v)
    return {"n_runs": n_runs, "line_km": line_km, "run_km_total": km_total, "synthesis_s": t_syn, "fusion_s": t_fuse,
            "fusion_s_per_run": t_fuse / n_runs, "worst_update_s": worst_update, "incremental_full_line_s": t_inc,
            "incremental_full_line_all_s": t_incs,
            "incremental_flags": len(flags), "state_arrays_mb": state_mb, "excluded": excluded,
            "false_flags": n_flags,
            "fused_vs_truth_cc": float(np.corrcoef(mean_v[m], truth[0][m])[0, 1])}


_SCALE_CHILD = r"""
import json, sys, time
from trackscope.bench.fusion import scale_bench
from trackscope.bench.speed import _CHILD_PRELUDE
exec(_CHILD_PRELUDE)
base = peak_rss_mb()
t0 = time.perf_counter()
out = scale_bench(int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), say=lambda s: print(s, file=sys.stderr, flush=True))
out["wall_s"] = time.perf_counter() - t0
out["peak_rss_mb"] = peak_rss_mb()
out["baseline_rss_mb"] = base
print(json.dumps(out))
"""


# ----------------------------------------------------------------------------------------------
# calibration of the error model (reproduces the constants of trackscope.fusion.error_model)
# ----------------------------------------------------------------------------------------------
CALIBRATION_TRACKS = ((501, 4), (502, 5), (503, 6), (504, 5))


def calibration_specs(per_track: int = 6, seed: int = 77) -> list[tuple[RunSpec, int, int]]:
    """The calibration runs: (spec, track seed, FRA class); 4 tracks, none the benchmark's, 6 runs each."""
    rng = np.random.default_rng(seed)
    out = []
    i = 0
    for tseed, fra in CALIBRATION_TRACKS:
        for _ in range(per_track):
            sp = RunSpec(name=f"cal{i:02d}", direction="up" if i % 2 else "down",
                         cruise_kmh=float(rng.uniform(40, 120)),
                         convention="ios" if rng.random() < 0.5 else "android", seed=7000 + i,
                         car_scale={f: float(1 + rng.uniform(-0.05, 0.05)) for f in CAR_FIELDS},
                         tilt_deg=(float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2))))
            out.append((sp, tseed, fra))
            i += 1
    return out


Z_GRID = (3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0)


def calibrate_bench(workdir: Path, *, per_track: int = 6, say=print) -> dict[str, Any]:
    """Simulate the calibration runs and measure what :mod:`trackscope.fusion.error_model` holds:
    the variance model (ML fit), the share of the error common to runs over one track, the
    placement's error scale and common share, and the tail of the change statistic."""
    from trackscope.fusion.changes import change_statistic
    from trackscope.fusion.condition import run_from_profile
    from trackscope.fusion.core import FusionOptions, LineGrid, fuse_runs
    from trackscope.fusion.error_model import calibrate, run_features
    from trackscope.fusion.registration import apply_warp, register

    line = bench_line()
    grid = LineGrid.from_range(line.start_m, line.end_m)
    per_ch: dict[str, list] = {"vertical": [], "lateral": []}
    errs: dict[str, list] = {"vertical": [], "lateral": []}
    warps, sigmas, groups = [], [], {}
    g = np.arange(800.0, 5200.0, GRID_M)
    for sp, tseed, fra in calibration_specs(per_track):
        log = workdir / f"{sp.name}.csv.gz"
        if log.is_file():
            run = {"log": log, "profile": workdir / f"{sp.name}.profile.csv.gz"}
        else:
            run = simulate_run(sp, line, workdir, track_seed=tseed, fra_class=fra)
        res = analyze_run(run["log"], read_sidecar(run["log"]), line=line)
        prof = res.profile
        c = prof["distance_m"].to_numpy()
        x = np.vstack([prof["vertical_mm"].to_numpy(), prof["lateral_mm"].to_numpy()])
        tr = truth_on_grid(run["profile"], c)
        T = np.vstack([tr["vertical"], tr["lateral"]])
        w = register(x, T, c[0], GRID_M)
        xr = apply_warp(x, c[0], GRID_M, w)
        spd = apply_warp(prof["speed_kmh"].to_numpy(), c[0], GRID_M, w, linear=True)
        warps.append((tseed, w.at(np.arange(200.0, 5800.0, 100.0))))
        est = run_from_profile(sp.name, grid, prof, summary=res.summary)
        sigmas.append(est.chainage_sd_m)
        groups.setdefault(tseed, []).append(est)
        for k, ch in enumerate(("vertical", "lateral")):
            f = run_features(xr[k], spd, GRID_M)
            per_ch[ch].append({"error_mm": xr[k] - T[k], **f})
            rms = math.sqrt(float(np.nanmean(T[k] ** 2)))
            errs[ch].append((tseed, np.interp(g, c, (xr[k] - T[k]) / rms, left=np.nan, right=np.nan)))
        say(f"  {sp.name}: {sp.cruise_kmh:.0f} km/h {sp.direction}, track {tseed}, FRA class {fra}")
    out: dict[str, Any] = {}
    for ch in ("vertical", "lateral"):
        model = calibrate(per_ch[ch])
        same = []
        for i in range(len(errs[ch])):
            for j in range(i + 1, len(errs[ch])):
                (s1, a), (s2, b) = errs[ch][i], errs[ch][j]
                if s1 == s2:
                    m = np.isfinite(a) & np.isfinite(b)
                    same.append(float(np.corrcoef(a[m], b[m])[0, 1]))
        out[ch] = {"model": model.to_dict(), "common_fraction": float(np.mean(same))}
    same_w = []
    for i in range(len(warps)):
        for j in range(i + 1, len(warps)):
            if warps[i][0] == warps[j][0]:
                a, b = warps[i][1], warps[j][1]
                same_w.append(float(np.mean(a * b) / math.sqrt(np.mean(a * a) * np.mean(b * b))))
    allw = np.concatenate([w for _, w in warps])
    sig = [s for s in sigmas if s is not None]
    out["placement_common"] = float(np.mean(same_w))
    out["placement_scale"] = float(math.sqrt(np.mean(allw**2)) / np.median(sig)) if sig else None
    # tail of the change statistic: every run against the fusion of the others of its track (with the
    # calibrated common fractions), clusters of |z| beyond each threshold per km tested
    opts = FusionOptions(common_fraction={ch: out[ch]["common_fraction"] for ch in ("vertical", "lateral")})
    peaks: dict[str, list] = {"vertical": [], "lateral": []}
    km = 0.0
    for runs in groups.values():
        st = fuse_runs(runs, grid, opts)
        for r in runs:
            rec = st.records[r.run_id]
            stat = change_statistic(st, r, rec)
            for ch, (d, z) in stat.items():
                ok = np.isfinite(z)
                if ch == "vertical":
                    km += ok.sum() * GRID_M / 1000.0
                idx = np.flatnonzero(ok & (np.abs(z) > Z_GRID[0]))
                if idx.size:
                    for grp in np.split(idx, np.flatnonzero(np.diff(idx) > 20) + 1):
                        peaks[ch].append(float(np.max(np.abs(z[grp]))))
    out["change_tail_km"] = km
    out["change_tail_rate_per_km"] = {ch: [[t, float(np.sum(np.array(p) > t) / max(km, 1e-9))] for t in Z_GRID]
                                      for ch, p in peaks.items()}
    return out


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    """``trackscope bench fusion``: print the measured numbers of issue 9's targets."""
    ap = argparse.ArgumentParser(prog="trackscope bench fusion", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1, help="seed of the cars, speeds and noise (default 1)")
    ap.add_argument("--workdir", type=Path, help="keep (and reuse) the simulated logs here")
    ap.add_argument("--no-bad", action="store_true", help="skip the bad-run case")
    ap.add_argument("--no-changes", action="store_true", help="skip the change-detection section")
    ap.add_argument("--no-reference", action="store_true", help="skip the runs analysed with a recording-car reference")
    ap.add_argument("--scale-runs", type=int, default=1000, help="runs of the scale test (0 = skip; default 1000)")
    ap.add_argument("--scale-km", type=float, default=50.0, help="line length of the scale test, km (default 50)")
    ap.add_argument("--calibrate", action="store_true",
                    help="instead: simulate the calibration runs and refit the error model")
    ap.add_argument("--json", dest="json_path", type=Path, help="also write the results as JSON")
    args = ap.parse_args(argv)
    tmp = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="trackscope-fusion-bench-")
        workdir = Path(tmp.name)
    else:
        workdir = args.workdir
        workdir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    try:
        if args.calibrate:
            out = calibrate_bench(workdir)
            print(json.dumps(out, indent=1))
            return 0
        from trackscope.fusion.core import LineGrid

        line = bench_line()
        grid = LineGrid.from_range(line.start_m, line.end_m)
        specs = default_specs(8, args.seed, bad=not args.no_bad)
        print(f"Fusion benchmark: line {line.code} {line.length_m / 1000:.0f} km, {len(specs)} simulated "
              f"station-to-station runs (cars +-5 %, 50-110 km/h, up/down, ios/android, 1 Hz GNSS 1.5 m "
              f"correlated + 0.5 m white), FRA class {FRA_CLASS}, 5 % noise; each analysed by analyze_run --line.")
        analysed = analyse_runs(specs, line, workdir, grid)
        good = [r for r in analysed if not r.spec.loose]
        bad = next((r for r in analysed if r.spec.loose), None)
        res = accuracy_bench(good, bad, grid)
        state = res.pop("state")
        if not args.no_reference:
            sub = workdir / "with_reference"
            sub.mkdir(exist_ok=True)
            for r in good:  # the same logs, analysed again with the reference
                for suffix in (".csv.gz", ".json", ".profile.csv.gz", ".truth.csv.gz"):
                    src = workdir / f"{r.spec.name}{suffix}"
                    if src.is_file() and not (sub / src.name).is_file():
                        (sub / src.name).write_bytes(src.read_bytes())
            res["with_reference"] = reference_bench([r.spec for r in good], line, sub, grid)
        if not args.no_changes:
            res["changes"] = change_bench(good, state, line, grid, workdir)
        if args.scale_runs > 0:
            import subprocess

            print("")
            print(f"E. Scale: {args.scale_runs} synthetic run estimates over a {args.scale_km:g} km line "
                  f"(child process; runs streamed, not simulated logs)")
            proc = subprocess.run([sys.executable, "-c", _SCALE_CHILD, str(args.scale_runs), str(args.scale_km),
                                   str(args.seed)], capture_output=True, text=True, timeout=7200)
            for ln in proc.stderr.splitlines():
                if ln.startswith("  "):
                    print(ln)
            try:
                sc = json.loads(proc.stdout.strip().splitlines()[-1])
            except (IndexError, json.JSONDecodeError):
                print("   scale test failed:", proc.stderr[-2000:])
                sc = None
            if sc:
                res["scale"] = sc
                print(f"   {sc['n_runs']} runs ({sc['run_km_total']:.0f} run-km) fused incrementally in "
                      f"{sc['fusion_s']:.0f} s ({sc['fusion_s_per_run']:.2f} s per run, worst {sc['worst_update_s']:.2f} s; "
                      f"synthesising them took another {sc['synthesis_s']:.0f} s); peak RSS {sc['peak_rss_mb']:.0f} MB "
                      f"({sc['baseline_rss_mb']:.0f} MB after imports); state arrays {sc['state_arrays_mb']:.0f} MB")
                print(f"   incremental update with one new {args.scale_km:g} km run (register, check, change test, "
                      f"accumulate): best of 3 {sc['incremental_full_line_s']:.2f} s (all: "
                      f"{', '.join(f'{x:.2f}' for x in sc['incremental_full_line_all_s'])} s; target < 1 s: "
                      f"{'met' if sc['incremental_full_line_s'] < 1.0 else 'NOT met'}); runs excluded "
                      f"{sc['excluded']}, significant change flags {sc['false_flags']} (no change built in)")
        print("")
        print(f"total benchmark time {time.perf_counter() - t_all:.0f} s (shared 2-core machine: timings are "
              f"pessimistic under load)")
        if args.json_path:
            args.json_path.write_text(json.dumps(res, indent=1, default=_json_default), encoding="utf-8")
        return 0
    finally:
        if tmp is not None:
            tmp.cleanup()


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
