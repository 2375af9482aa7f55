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
from trackscope.ingest.line import Curve, Line, Station, local_to_latlon
from trackscope.pipeline import analyze_run, read_sidecar
from trackscope.simulate.line_run import simulate_line_run
from trackscope.track.filters import bandpass_distance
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

    With ``bad`` a further run: a car far from its preset (stiffness x1.6, damping x0.5, body mass
    x0.8) carrying a loose, knocking device.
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
                scale[f] = 1.6
            elif "damping" in f:
                scale[f] = 0.5
        scale["car_body_mass_kg"] = 0.8
        specs.append(RunSpec(name="bad", direction="up", cruise_kmh=85.0, convention="android",
                             seed=1000 * seed + 99, car_scale=scale, loose=True, tilt_deg=(1.0, -1.5)))
    return specs


def loose_device(log_path: Path, seed: int, *, knock_rate_hz: float = 3.0, knock_g: float = 0.25,
                 rattle_g: float = 0.03, rattle_rps: float = 0.01) -> None:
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


def main(argv=None) -> int:  # filled in below
    raise NotImplementedError
