"""Robustness benchmark (``trackscope bench robustness``): accuracy across conditions the analyser
was not tuned on.

Every case simulates a run (:func:`trackscope.simulate.run.simulate_run`, 6DOF response model, or
:func:`trackscope.simulate.line_run.simulate_line_run` for the curved-line cases), analyses it with
:func:`trackscope.pipeline.analyze_run` exactly as a user would (log file + sidecar metadata,
default :class:`~trackscope.pipeline.AnalysisOptions`) and scores the ``vertical_mm`` /
``lateral_mm`` result against the truth **below the sensor**, band-limited with the spec filter
(:func:`trackscope.track.filters.bandpass_distance`), over the run less 50 m at each end, without
any phase / lag correction:

* RMSD % (eq. 3.17), CC (eq. 3.18-3.19), RMSE mm (eq. 3.16) from :mod:`trackscope.track.stats`;
* the "absolute IMU noise" rows replace the eq. 3.33 noise (a share of each signal's SD, so it
  shrinks with the signal at low speed) by a fixed phone-grade level;
* ``lag`` (diagnostic only, not used for the scores): the shift of the truth, m, that maximises the
  correlation (+ = the estimate lies further along than the truth), to 0.05 m.

Parameter-error cases estimate with a vehicle that differs from the simulated one (metadata
``"vehicle": {"base": <preset>, field: value}``); the simulation always uses the preset.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
import json
import math
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trackscope.estimation.params import load_vehicle
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import analyze_run
from trackscope.simulate.line_run import simulate_line_run
from trackscope.simulate.run import simulate_run
from trackscope.track.filters import bandpass_distance
from trackscope.track.line import load_line
from trackscope.track.stats import cc, regression_gain, rmse, rmsd_pct

__all__ = ["Case", "CASES", "aggregate", "format_table", "run_case", "score_profile", "main"]

EDGE_M = 50.0
#: A phone-grade MEMS IMU at 100 Hz: accelerometer ~300 ug/sqrt(Hz) -> 2 mg RMS over 50 Hz; gyro
#: ~0.01 deg/s/sqrt(Hz) -> 0.07 deg/s RMS.  (g, rad/s)
PHONE_NOISE = (2e-3, math.radians(0.07))
GRID_M = 0.25
PRESET = "narrow-gauge-local"
STIFFNESS = ("primary_vertical_stiffness_n_per_m", "secondary_vertical_stiffness_n_per_m",
             "primary_lateral_stiffness_n_per_m", "secondary_lateral_stiffness_n_per_m")
DAMPING = ("primary_vertical_damping_n_s_per_m", "secondary_vertical_damping_n_s_per_m",
           "primary_lateral_damping_n_s_per_m", "secondary_lateral_damping_n_s_per_m")
MASS = ("car_body_mass_kg", "car_body_pitch_inertia_kg_m2", "car_body_yaw_inertia_kg_m2")
BOGIE_MASS = ("bogie_mass_kg", "bogie_pitch_inertia_kg_m2", "bogie_yaw_inertia_kg_m2")


@dataclass
class Case:
    """One row of the benchmark.

    Attributes
    ----------
    name : str
        Row label.
    group : str
        Section of the table (speed, sample rate, ...).
    sim : dict
        Keyword arguments for ``simulate_run`` (or ``simulate_line_run`` when ``line`` is set).
    estimate_vehicle : dict, optional
        ``{"scale": {field: factor}}``: the metadata vehicle handed to the analyser, built from the
        simulated preset with these fields scaled.
    line : str, optional
        ``"up"`` / ``"down"``: a DEMO-line run S1 <-> S2 (two curves, 60 km/h limit).
    """

    name: str
    group: str
    sim: dict = field(default_factory=dict)
    estimate_vehicle: dict | None = None
    line: str | None = None


def _stop_profile_kmh(fs_hz: float = 100.0) -> np.ndarray:
    """90 km/h, braking at 0.7 m/s^2 to a 20 s stop, away at 0.6 m/s^2 to 80 km/h (speeds at fs)."""
    dt = 1.0 / fs_hz
    v1, v2 = 90 / 3.6, 80 / 3.6
    parts = [np.full(int(12 / dt), v1), np.arange(v1, 0, -0.7 * dt), np.zeros(int(20 / dt)),
             np.arange(0, v2, 0.6 * dt), np.full(int(15 / dt), v2)]
    return np.concatenate(parts) * 3.6


def _curve_at_start_extras(length_m: float = 1000.0, speed_kmh: float = 90.0, fs_hz: float = 100.0):
    """Quasi-static curving signals (m/s^2, rad/s at fs) of a run that starts in an R 600 m right-hand
    curve: 200 m of circular curve, a 60 m linear exit ramp, then straight (nominal speed only)."""
    v = speed_kmh / 3.6
    n = int(math.ceil(length_m / v * fs_hz - 1e-9)) + 1
    s = np.arange(n) / fs_hz * v
    kappa = np.where(s < 200.0, 1 / 600, np.clip(1 - (s - 200.0) / 60.0, 0.0, 1.0) / 600)
    return {"extra_yaw_rate_rps": v * kappa, "extra_lateral_acc_mps2": v * v * kappa}


def _curve_mid_run_extras(length_m: float = 1000.0, speed_kmh: float = 90.0, fs_hz: float = 100.0,
                          radius_m: float = 600.0, roll_deg: float = 4.0):
    """Quasi-static curving signals of an R ``radius_m`` right-hand curve from 350 to 720 m (70 m
    linear ramps), the body rolled right side down by ``roll_deg`` in the circular part (cant)."""
    v = speed_kmh / 3.6
    n = int(math.ceil(length_m / v * fs_hz - 1e-9)) + 1
    s = np.arange(n) / fs_hz * v
    w = np.clip(np.minimum((s - 350.0) / 70.0, (720.0 - s) / 70.0), 0.0, 1.0)
    kappa = w / radius_m
    roll = math.radians(roll_deg) * w
    return {"extra_yaw_rate_rps": v * kappa, "extra_lateral_acc_mps2": v * v * kappa,
            "roll_rad": roll, "roll_rate_rps": np.gradient(roll, 1.0 / fs_hz)}


def _scaled(fields, factor):
    return {"scale": {f: factor for f in fields}}


def _cases() -> list[Case]:
    c: list[Case] = [Case("nominal 90 km/h, 100 Hz, 5 %", "nominal")]
    for v in (40, 60, 120):
        c.append(Case(f"{v} km/h", "speed", {"speed_kmh": float(v)}))
    for v in (20, 40, 90):
        c.append(Case(f"{v} km/h, phone IMU noise (2 mg, 0.07 deg/s RMS)", "absolute IMU noise",
                      {"speed_kmh": float(v), "noise_pct": 0.0, "abs_noise": PHONE_NOISE}))
    for fs in (50, 200):
        c.append(Case(f"{fs} Hz", "sample rate", {"fs_hz": float(fs)}))
    for n in (0, 10):
        c.append(Case(f"noise {n} %", "noise", {"noise_pct": float(n)}))
    for label, fields in (("stiffness", STIFFNESS), ("damping", DAMPING), ("car-body mass+inertia", MASS)):
        for f in (1.2, 0.8):
            c.append(Case(f"{label} x{f:g}", "parameter error (estimate)", estimate_vehicle=_scaled(fields, f)))
    c.append(Case("all k, c and every mass x1.2 (= nominal)", "parameter error (estimate)",
                  estimate_vehicle=_scaled(STIFFNESS + DAMPING + MASS + BOGIE_MASS, 1.2)))
    for preset in ("narrow-gauge-set1", "standard-gauge-set2"):
        c.append(Case(preset, "vehicle preset", {"vehicle": preset}))
    c.append(Case("front bogie (x = l_c)", "sensor", {"sensor_on": "front_bogie"}))
    c.append(Case("car body x = 0 m", "sensor", {"sensor_x_m": 0.0}))
    c.append(Case("car body x = 3 m", "sensor", {"sensor_x_m": 3.0}))
    c.append(Case("tilt (3, -2) deg, android", "sensor", {"tilt_deg": (3.0, -2.0), "acc_convention": "android"}))
    c.append(Case("90 -> stop 20 s -> 80 km/h", "speed profile", {"speed_kmh": _stop_profile_kmh()}))
    c.append(Case("60 -> 110 km/h ramp", "speed profile", {"speed_kmh": [(0.0, 60.0), (1000.0, 110.0)]}))
    c.append(Case("R 600 m curve mid-run, cant 4 deg, no line", "curve without line",
                  {"extras": _curve_mid_run_extras()}))
    c.append(Case("starts in R 600 m curve, no line", "curve without line", {"extras": _curve_at_start_extras()}))
    c.append(Case("nominal, exact GNSS speed", "distance (diagnostic)", {"gnss_speed_noise_mps": 0.0}))
    c.append(Case("noise 0 %, exact GNSS speed", "distance (diagnostic)",
                  {"noise_pct": 0.0, "gnss_speed_noise_mps": 0.0}))
    c.append(Case("DEMO S1 -> S2 (up, curves)", "curved line", line="up"))
    c.append(Case("DEMO S2 -> S1 (down, curves)", "curved line", line="down"))
    return c


CASES = _cases()


def _lag_m(truth_mm, est_mm, max_lag_m=5.0):
    """Shift (m) of the truth that maximises the correlation with the estimate (+ = estimate later)."""
    ok = np.isfinite(truth_mm) & np.isfinite(est_mm)
    if ok.sum() < 400:
        return math.nan
    x = np.arange(truth_mm.size) * GRID_M
    t_fill = np.interp(x, x[np.isfinite(truth_mm)], truth_mm[np.isfinite(truth_mm)])
    best, best_c = math.nan, -np.inf
    for lag in np.arange(-max_lag_m, max_lag_m + 1e-9, 0.05):
        shifted = np.interp(x - lag, x, t_fill, left=np.nan, right=np.nan)
        m = ok & np.isfinite(shifted)
        cval = np.corrcoef(shifted[m], est_mm[m])[0, 1]
        if cval > best_c:
            best, best_c = float(lag), cval
    return best


def score_profile(distance_m, est_mm, truth_mm, lo_m, hi_m):
    """Scores of one channel over ``lo_m <= distance_m <= hi_m``.

    Parameters
    ----------
    distance_m, est_mm, truth_mm : ndarray, shape (n,)
        Result grid, estimate and band-limited truth at the same distances.
    lo_m, hi_m : float
        Scored window, m.

    Returns
    -------
    dict
        ``rmsd_pct``, ``cc``, ``gain`` (regression slope of the estimate on the truth), ``rmse_mm``,
        ``lag_m``, ``covered_m``.
    """
    m = (distance_m >= lo_m) & (distance_m <= hi_m)
    r, e = truth_mm[m], est_mm[m]
    return {"rmsd_pct": rmsd_pct(r, e), "cc": cc(r, e), "gain": regression_gain(r, e), "rmse_mm": rmse(r, e),
            "lag_m": _lag_m(r, e), "covered_m": float(np.sum(np.isfinite(r) & np.isfinite(e)) * GRID_M)}


def _estimate_vehicle(spec, preset):
    base = load_vehicle(preset)
    out: dict[str, Any] = {"base": preset}
    for f, factor in spec["scale"].items():
        out[f] = getattr(base, f) * factor
    return out


def _add_absolute_noise(log_path, acc_g_rms: float, gyro_rps_rms: float, seed: int) -> None:
    """Add white noise of a fixed level (not a share of the signal, unlike eq. 3.33) to a plain-CSV
    log in place: what a real MEMS IMU adds whatever the speed."""
    path = Path(log_path)
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    n_comment = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    frame = pd.read_csv(io.StringIO("".join(lines[n_comment:])))
    rng = np.random.default_rng([seed, 7777])
    for col in ("acc_x_g", "acc_y_g", "acc_z_g"):
        frame[col] = frame[col] + rng.normal(0.0, acc_g_rms, len(frame))
    for col in ("gyro_x_rps", "gyro_y_rps", "gyro_z_rps"):
        frame[col] = frame[col] + rng.normal(0.0, gyro_rps_rms, len(frame))
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.9g", na_rep="", lineterminator="\n")
    path.write_text("".join(lines[:n_comment]) + buf.getvalue(), encoding="utf-8")


def _run_straight(case: Case, workdir: Path, seed: int, length_m: float):
    kw = {"length_m": length_m, "speed_kmh": 90.0, "fs_hz": 100.0, "noise_pct": 5.0, "seed": seed}
    kw.update(case.sim)
    abs_noise = kw.pop("abs_noise", None)
    if np.ndim(kw["speed_kmh"]) == 1 and kw["fs_hz"] != 100.0:
        raise ValueError("time-based speed profiles are built at 100 Hz")
    run = simulate_run(workdir / "run.csv", **kw)
    if abs_noise is not None:
        _add_absolute_noise(run["log"], *abs_noise, seed=seed)
    meta = read_sidecar(run["log"])
    if case.estimate_vehicle is not None:
        meta["vehicle"] = _estimate_vehicle(case.estimate_vehicle, kw.get("vehicle", PRESET))
    t0 = time.perf_counter()
    res = analyze_run(run["log"], meta)
    t_an = time.perf_counter() - t0
    truth = pd.read_csv(run["truth"], comment="#")
    prof = res.profile
    d = prof["distance_m"].to_numpy()
    out = {}
    hi = float(truth["distance_m"].iloc[-1]) - EDGE_M
    for ch in ("vertical", "lateral"):
        tr = np.interp(d, truth["distance_m"], truth[f"{ch}_bandpassed_mm"], left=np.nan, right=np.nan)
        out[ch] = score_profile(d, prof[f"{ch}_mm"].to_numpy(), tr, EDGE_M, hi)
    return out, t_an, res.warnings


def _run_line(case: Case, workdir: Path, seed: int):
    line_path = Path(__file__).resolve().parents[3] / "sample_runs" / "DEMO_line.json"
    line = load_line(line_path)
    a, b = ("S1", "S2") if case.line == "up" else ("S2", "S1")
    run = simulate_line_run(workdir / "line.csv.gz", line, direction=case.line, from_station=a, to_station=b,
                            seed=seed, **case.sim)
    meta = read_sidecar(run["log"])
    t0 = time.perf_counter()
    res = analyze_run(run["log"], meta, line=line)
    t_an = time.perf_counter() - t0
    true = pd.read_csv(run["profile"])  # true track, up frame, chainage grid
    grid = np.arange(true["chainage_m"].iloc[0], true["chainage_m"].iloc[-1] + 1e-9, GRID_M)
    prof = res.profile
    d = prof["distance_m"].to_numpy()
    out = {}
    lo, hi = float(grid[0]) + EDGE_M, float(grid[-1]) - EDGE_M
    for ch in ("vertical", "lateral"):
        bp = bandpass_distance(np.interp(grid, true["chainage_m"], true[f"{ch}_mm"]), GRID_M)
        tr = np.interp(d, grid, bp, left=np.nan, right=np.nan)
        out[ch] = score_profile(d, prof[f"{ch}_mm"].to_numpy(), tr, lo, hi)
    return out, t_an, res.warnings


def run_case(case: Case, seed: int = 1, length_m: float = 1000.0) -> dict[str, Any]:
    """Simulate, analyse and score one case.

    Returns
    -------
    dict
        ``case``, ``group``, ``vertical`` / ``lateral`` score dicts (:func:`score_profile`),
        ``analyse_s`` (analysis wall time, s), ``total_s``, ``warnings``, ``error`` (str or None).
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"case": case.name, "group": case.group, "error": None, "seed": seed}
    with tempfile.TemporaryDirectory(prefix="trackscope-robust-") as tmp:
        try:
            if case.line:
                scores, t_an, warns = _run_line(case, Path(tmp), seed)
            else:
                scores, t_an, warns = _run_straight(case, Path(tmp), seed, length_m)
            row.update(scores)
            row["analyse_s"] = t_an
            row["warnings"] = list(warns)
        except Exception as exc:  # a broken case is a result of the benchmark, not its end
            row["error"] = f"{type(exc).__name__}: {exc}"
    row["total_s"] = time.perf_counter() - t0
    return row


def aggregate(rows_by_seed):
    """Combine the rows of one case over several seeds: mean scores, worst RMSD/CC, largest |lag|.

    Parameters
    ----------
    rows_by_seed : list of dict
        :func:`run_case` rows of the same case.

    Returns
    -------
    dict
        Same layout as a row; each channel also gets ``rmsd_pct_worst``, ``cc_worst``.
    """
    first = rows_by_seed[0]
    errors = [f"seed {r.get('seed')}: {r['error']}" for r in rows_by_seed if r.get("error")]
    good = [r for r in rows_by_seed if not r.get("error")]
    out = {"case": first["case"], "group": first["group"], "error": "; ".join(errors) or None,
           "n_seeds": len(rows_by_seed), "seeds": [r.get("seed") for r in good]}
    if not good:
        return out
    rows_by_seed = good
    for ch in ("vertical", "lateral"):
        vals = [r[ch] for r in rows_by_seed]
        agg = {k: float(np.mean([v[k] for v in vals])) for k in ("rmsd_pct", "cc", "rmse_mm", "covered_m")}
        agg["rmsd_pct_worst"] = float(max(v["rmsd_pct"] for v in vals))
        agg["cc_worst"] = float(min(v["cc"] for v in vals))
        agg["lag_m"] = float(max((v["lag_m"] for v in vals), key=abs))
        out[ch] = agg
    out["analyse_s"] = float(np.mean([r["analyse_s"] for r in rows_by_seed]))
    out["warnings"] = sorted({w for r in rows_by_seed for w in r.get("warnings", [])})
    return out


def _f(x, spec):
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def format_table(rows) -> str:
    """Markdown table of :func:`aggregate` rows (mean over seeds, worst in brackets)."""
    head = ("| group | case | V RMSD % (worst) | V CC (worst) | V RMSE mm | V lag m | "
            "L RMSD % (worst) | L CC (worst) | L RMSE mm | L lag m | analyse s |\n"
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        if "vertical" not in r:
            lines.append(f"| {r['group']} | {r['case']} | ERROR: {r['error']} |||||||||")
            continue
        name = r["case"] + (f" — **{r['error']}** (scores: the other seeds)" if r.get("error") else "")
        cells = []
        for ch in ("vertical", "lateral"):
            c = r[ch]
            cells += [f"{_f(c['rmsd_pct'], '.1f')} ({_f(c.get('rmsd_pct_worst'), '.1f')})",
                      f"{_f(c['cc'], '.3f')} ({_f(c.get('cc_worst'), '.3f')})",
                      _f(c["rmse_mm"], ".2f"), _f(c["lag_m"], "+.2f")]
        lines.append(f"| {r['group']} | {name} | " + " | ".join(cells) + f" | {_f(r.get('analyse_s'), '.1f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run the benchmark and print (and optionally write) the table.

    Parameters
    ----------
    argv : list of str, optional
        ``--seeds N`` (default 3), ``--first-seed S`` (default 1), ``--length-m L`` (straight runs, default 1000), ``--only SUBSTR``
        (cases whose name or group contains it; repeatable), ``--markdown PATH`` (write the table
        with date and command line), ``--json PATH``.

    Returns
    -------
    int
        0, or 1 when any case raised.
    """
    p = argparse.ArgumentParser(prog="trackscope bench robustness", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="noise/profile draws per case (default 3)")
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--length-m", type=float, default=1000.0)
    p.add_argument("--only", action="append", default=[])
    p.add_argument("--markdown", help="write the table with the date and the command to this file")
    p.add_argument("--json", dest="json_path")
    if argv is None:
        argv = sys.argv[1:]
        if argv[:2] == ["bench", "robustness"]:  # called from the `trackscope` entry point
            argv = argv[2:]
    argv = list(argv)
    args = p.parse_args(argv)
    command = "trackscope bench robustness " + " ".join(shlex.quote(a) for a in argv)
    print(f"$ {command.strip()}", flush=True)
    cases = [c for c in CASES if not args.only or any(s.lower() in (c.name + " " + c.group).lower() for s in args.only)]
    rows = []
    t0 = time.perf_counter()
    seeds = list(range(args.first_seed, args.first_seed + max(1, args.seeds)))
    for c in cases:
        per_seed = [run_case(c, seed=s, length_m=args.length_m) for s in seeds]
        r = aggregate(per_seed)
        rows.append(r)
        status = (f"V {r['vertical']['rmsd_pct']:.1f} % / {r['vertical']['cc']:.3f}, "
                  f"L {r['lateral']['rmsd_pct']:.1f} % / {r['lateral']['cc']:.3f}") if "vertical" in r else ""
        print(f"  {c.group:>28} | {c.name:<32} {status} {r['error'] or ''}", file=sys.stderr, flush=True)
    total = time.perf_counter() - t0
    table = format_table(rows)
    print(table)
    print(f"\n{len(rows)} cases x {len(seeds)} seeds ({seeds[0]}..{seeds[-1]}) in {total:.0f} s; "
          "mean over the seeds, worst seed in brackets, lag = largest |lag| over the seeds")
    if args.markdown:
        now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        Path(args.markdown).write_text(
            f"<!-- generated by `{command.strip()}` on {now} -->\n\nMeasured {now} with `{command.strip()}` "
            f"({len(rows)} cases x {len(seeds)} seeds, {total:.0f} s; mean over the seeds, worst seed in brackets).\n\n{table}\n", encoding="utf-8")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(rows, indent=1, default=float), encoding="utf-8")
    return 1 if any(r["error"] for r in rows) else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
