"""Whole-line run simulator: a train running a line's timetable over a fixed "true track".

Builds on :mod:`trackscope.simulate` (the irregularity responses of the vehicle models and the
log writer) and adds what a real line has and a straight test track has not:

* a speed profile with speed limits, acceleration / braking and station stops
  (:func:`speed_profile`);
* the quasi-static curving response (:func:`trackscope.track.curving.quasi_static_curving`, the
  forward model ingest subtracts): centripetal acceleration against the cant's share of gravity,
  the curving yaw rate, the car body's roll with the cant and the suspension, the roll rate in
  transitions, and the gravity and yaw-rate components the rolled body's sensor sees;
* GNSS fixes along the line's polyline with noise and outages;
* one fixed true track per line (:func:`true_track`) so that runs on different days see the same
  irregularity, with a per-day degradation of chosen stretches and built-in defects.

The line is a :class:`trackscope.track.line.Line` (the physics layer's line model).
"""

from __future__ import annotations

import gzip
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.estimation.models import build_model
from trackscope.estimation.params import load_vehicle
from trackscope.simulate.defects import Defect, apply_defects
from trackscope.simulate.device import write_run_log
from trackscope.simulate.responses import simulate_responses
from trackscope.track.curving import CurvingVehicle, curve_versine_mm, quasi_static_curving
from trackscope.track.earth import EARTH_RADIUS_M
from trackscope.track.generator import generate_profile
from trackscope.track.line import load_line
from trackscope.track.versine import versine

__all__ = [
    "speed_profile",
    "true_track",
    "simulate_line_run",
    "recording_car_reference",
]


# ----------------------------------------------------------------------------------------------
# speed profile
# ----------------------------------------------------------------------------------------------
def speed_profile(
    line,
    direction: str = "up",
    from_station: str | None = None,
    to_station: str | None = None,
    *,
    fs_hz: float = 100.0,
    cruise_kmh: float | None = None,
    accel_mps2: float = 0.6,
    decel_mps2: float = 0.7,
    dwell_s: float = 30.0,
    stops: bool | Sequence[str] = True,
    start_dwell_s: float = 20.0,
    end_dwell_s: float = 10.0,
    speed_variation: float = 0.04,
    seed=None,
):
    """Time history of a run from one station to another obeying speed limits and stopping.

    Parameters
    ----------
    line : Line
        The line (``stations``, ``speed_limit_at``).
    direction : {"up", "down"}
        ``"up"`` runs towards increasing chainage.
    from_station, to_station : str, optional
        Default: the first and the last station in running order.
    fs_hz : float
        Sample rate of the returned history, Hz.
    cruise_kmh : float, optional
        Driver's target speed, km/h (default: the line's speed limits).
    accel_mps2, decel_mps2 : float
        Traction acceleration and service braking, m/s^2.
    dwell_s : float
        Standing time at intermediate stops, s.
    stops : bool or list of str
        Stop at every intermediate station (True), at none (False), or at the codes listed.
    start_dwell_s, end_dwell_s : float
        Standing time before departure / after arrival, s.
    speed_variation : float
        Relative amplitude of a slow random variation of the driver's speed below the limits.
    seed : int or numpy.random.Generator, optional

    Returns
    -------
    t_s : ndarray, shape (n,)
        Time, s, from 0 at ``fs_hz``.
    chainage_m : ndarray, shape (n,)
        True chainage of the sensor's track point, m.
    speed_mps : ndarray, shape (n,)
        True speed, m/s (>= 0).
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    st = list(line.stations) if direction == "up" else list(line.stations)[::-1]
    codes = [s.code for s in st]
    i0 = codes.index(from_station) if from_station else 0
    i1 = codes.index(to_station) if to_station else len(st) - 1
    if i1 <= i0:
        raise ValueError(f"{to_station} does not follow {from_station} in the {direction} direction")
    st = st[i0 : i1 + 1]
    sign = 1.0 if direction == "up" else -1.0
    c0 = st[0].chainage_m
    length = abs(st[-1].chainage_m - c0)
    ds = 0.25
    s = np.arange(0.0, length + ds / 2, ds)
    c = c0 + sign * s
    vlim = line.speed_limit_at(c) / 3.6
    if cruise_kmh is not None:
        vlim = np.minimum(vlim, cruise_kmh / 3.6)
    # slow random driver variation below the limit (wavelength ~ 1-3 km)
    if speed_variation > 0:
        n_w = 6
        k = rng.uniform(1 / 3000.0, 1 / 800.0, n_w)
        ph = rng.uniform(0, 2 * np.pi, n_w)
        wobble = np.sum(np.sin(2 * np.pi * np.outer(s, k) + ph), axis=1) / math.sqrt(n_w / 2)
        vlim = vlim * (1.0 - speed_variation * (1.0 + 0.5 * np.clip(wobble, -2, 2)) / 2.0)
    stop_codes = set()
    if stops is True:
        stop_codes = {x.code for x in st[1:-1]}
    elif stops:
        stop_codes = set(stops)
    stop_idx = sorted({int(round(abs(x.chainage_m - c0) / ds)) for x in st[1:-1] if x.code in stop_codes})
    v = vlim.copy()
    v[0] = v[-1] = 0.0
    for i in stop_idx:
        v[i] = 0.0
    # forward (traction) and backward (braking) passes
    for i in range(1, len(s)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * accel_mps2 * ds))
    for i in range(len(s) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * decel_mps2 * ds))
    vm = 0.5 * (v[1:] + v[:-1])
    dt = ds / np.maximum(vm, 1e-3)
    t_of_s = np.concatenate([[0.0], np.cumsum(dt)]) + start_dwell_s
    # insert dwell times: knots (t, s) with a pause at every stop
    tk = [0.0]
    sk = [0.0]
    shift = 0.0
    last = 0
    for i in stop_idx + [len(s) - 1]:
        tk.extend((t_of_s[last : i + 1] + shift).tolist())
        sk.extend(s[last : i + 1].tolist())
        if i != len(s) - 1:
            shift += dwell_s
            tk.append(t_of_s[i] + shift)
            sk.append(s[i])
        last = i + 1
    tk.append(tk[-1] + end_dwell_s)
    sk.append(s[-1])
    tk = np.asarray(tk)
    sk = np.asarray(sk)
    t = np.arange(0.0, tk[-1], 1.0 / fs_hz)
    # monotone interpolation of distance in time (piecewise linear between 0.25 m knots)
    keep = np.concatenate([[True], np.diff(tk) > 0])
    s_t = np.interp(t, tk[keep], sk[keep])
    # the planned speed at the position reached (zero while standing): consistent with s_t and
    # free of the spikes a numerical derivative of the piecewise-linear s_t would have
    speed = np.interp(s_t, s, v)
    standing = np.concatenate([[True], np.diff(s_t) == 0]) & np.concatenate([np.diff(s_t) == 0, [True]])
    speed[standing] = 0.0
    return t, c0 + sign * s_t, speed


# ----------------------------------------------------------------------------------------------
# the true track of a line
# ----------------------------------------------------------------------------------------------
def true_track(
    line,
    *,
    day: float = 0.0,
    seed: int = 20261201,
    fra_class: int = 5,
    defects: Sequence[Defect] = (),
    grid_m: float = 0.25,
    margin_m: float = 400.0,
) -> dict[str, np.ndarray]:
    """The line's fixed "true track" irregularity on a chainage grid, for a given day.

    The random part depends only on ``seed`` (not on the run), so every run over the line sees
    the same track; ``day`` only scales the degrading stretches and grows the defects.

    Returns
    -------
    dict
        ``chainage_m`` (k,), ``vertical_m`` (k,) (+ = rail higher) and ``lateral_m`` (k,)
        (+ = right looking towards increasing chainage), covering the line plus ``margin_m``
        on both sides (the vehicle's wheels are ahead of and behind the sensor).
    """
    c0 = line.stations[0].chainage_m - margin_m
    length = line.stations[-1].chainage_m - line.stations[0].chainage_m + 2 * margin_m
    _, vert = generate_profile(length, grid_m=grid_m, fra_class=fra_class, kind="vertical", seed=seed)
    _, lat = generate_profile(length, grid_m=grid_m, fra_class=fra_class, kind="lateral", seed=seed + 1)
    ch = c0 + grid_m * np.arange(len(vert))
    vert = apply_defects(ch, vert, defects, "vertical", day=day)
    lat = apply_defects(ch, lat, defects, "lateral", day=day)
    return {"chainage_m": ch, "vertical_m": vert, "lateral_m": lat}


def _gnss_errors_m(n_fix: int, sigma_m: float, correlation_s: float, fix_rate_hz: float, rng) -> np.ndarray:
    """Correlated (first-order Gauss-Markov) GNSS position error per fix, m."""
    if n_fix == 0 or sigma_m <= 0:
        return np.zeros(n_fix)
    a = math.exp(-1.0 / max(correlation_s * fix_rate_hz, 1e-9))
    x = scipy.signal.lfilter([math.sqrt(1 - a * a)], [1.0, -a], rng.normal(0.0, 1.0, n_fix))
    return sigma_m * x


def simulate_line_run(
    out_path,
    line,
    *,
    direction: str = "up",
    from_station: str | None = None,
    to_station: str | None = None,
    vehicle="narrow-gauge-local",
    fs_hz: float = 100.0,
    noise_pct: float = 5.0,
    seed: int = 0,
    tilt_deg=(0.0, 0.0),
    acc_convention: str = "ios",
    sensor_x_m: float | None = None,
    gnss_outages: Sequence[tuple[float, float]] = (),
    gnss_sigma_m: float = 3.0,
    gnss_correlation_s: float = 30.0,
    gnss_white_m: float = 1.0,
    gnss_speed_noise_mps: float = 0.05,
    defects: Sequence[Defect] = (),
    day: float = 0.0,
    track_seed: int = 20261201,
    fra_class: int = 5,
    curving: bool = True,
    roll_coefficient: float = 0.25,
    cruise_kmh: float | None = None,
    dwell_s: float = 30.0,
    stops: bool | Sequence[str] = True,
    speed_variation: float = 0.04,
    metadata: dict | None = None,
    truth_grid_m: float = 0.5,
    time_origin_s: float = 0.0,
) -> dict[str, Any]:
    """Simulate one run over a line and write its log, metadata sidecar and truth files.

    The train runs from ``from_station`` to ``to_station`` (default: end to end in ``direction``)
    with speed limits, traction/braking and stops (:func:`speed_profile`); the vertical and lateral
    4DOF models respond to the line's fixed true track (:func:`true_track`, same ``track_seed`` =
    same track for every run, ``day`` grows the defects); the quasi-static curving response
    (:func:`quasi_static_curving`, roll coefficient ``roll_coefficient``, dynamic suspension roll)
    is added; the device signals (tilt, iOS/Android convention, gravity projected with the body's
    pitch and roll) and the log are produced by :func:`trackscope.simulate.device.write_run_log`;
    GNSS fixes lie on the line's polyline with a correlated error (``gnss_sigma_m``,
    ``gnss_correlation_s``) plus white noise, and are absent (empty lat/lon/speed) during
    ``gnss_outages``.

    Parameters
    ----------
    out_path : str or Path
        Log path (``.csv.gz`` -> gzip). The sidecar is ``<base>.json``; the truth files are
        ``<base>.truth.csv.gz`` (10 Hz: time, chainage, speed) and ``<base>.profile.csv.gz``
        (true irregularity on a ``truth_grid_m`` chainage grid over the run, up frame).
    line : Line, dict or path
    direction : {"up", "down"}
    vehicle : str, dict or VehicleParams
        Vehicle preset or parameters (:func:`trackscope.estimation.params.load_vehicle`).
    fs_hz, noise_pct, seed : float, float, int
        Sample rate (Hz), measurement noise (eq. 3.33, % of each channel's std), noise seed.
    tilt_deg, acc_convention : see :func:`trackscope.simulate.device.device_signals`.
    sensor_x_m : float, optional
        Sensor position forward of the body centre, m (default: above the front bogie).
    gnss_outages : list of (t0_s, t1_s)
        Time windows without GNSS fixes (relative to the run's first sample).
    defects : list of Defect
    day : float
        Days since the reference state of the track (grows the defects / degradation).
    track_seed, fra_class : int
        The line's true track (keep fixed for all runs over the line).
    curving : bool
        Add the quasi-static curving response (False = as on straight track, for comparisons).
    metadata : dict, optional
        Extra sidecar keys (``started_at``, ``device``, ``train`` ...).

    Returns
    -------
    dict
        ``log``, ``metadata``, ``truth``, ``profile`` (paths) and ``summary`` (dict: duration_s,
        length_m, direction, stations, n_samples).
    """
    ln = load_line(line)
    if direction not in ("up", "down"):
        raise ValueError("direction must be 'up' or 'down'")
    params = load_vehicle(vehicle)
    x_m = float(params.half_car_body_base_m if sensor_x_m is None else sensor_x_m)
    rng = np.random.default_rng(seed)
    t, _c_plan, v = speed_profile(ln, direction, from_station, to_station, fs_hz=fs_hz, cruise_kmh=cruise_kmh,
                                  dwell_s=dwell_s, stops=stops, speed_variation=speed_variation, seed=rng)
    sign = 1.0 if direction == "up" else -1.0
    c_start = float(_c_plan[0])
    track = true_track(ln, day=day, seed=track_seed, fra_class=fra_class, defects=defects)
    ch = track["chainage_m"]
    # the profile in running coordinates: x = distance from the start point in running direction
    if direction == "up":
        x_run = ch - c_start
        vert_run, lat_run = track["vertical_m"], track["lateral_m"]
    else:
        x_run = c_start - ch[::-1]
        vert_run, lat_run = track["vertical_m"][::-1], -track["lateral_m"][::-1]  # right of running = left of up
    vs = v.copy()
    models = {k: build_model(params, f"4dof-{k}") for k in ("vertical", "lateral")}
    resp = {}
    for k, prof in (("vertical", vert_run), ("lateral", lat_run)):
        resp[k] = simulate_responses(models[k], x_run, prof, vs, fs_hz=fs_hz, noise_pct=noise_pct,
                                     seed=rng, start_m=-x_m, sensor_x_m=x_m)
    s_sensor = resp["vertical"]["distance_m"] + x_m
    c_true = c_start + sign * s_sensor
    extras: dict[str, Any] = {}
    qs = None
    if curving:
        cveh = CurvingVehicle(half_base_m=float(params.half_car_body_base_m), roll_coefficient=roll_coefficient)
        qs = quasi_static_curving(t, c_true, v, ln, direction, sensor_x_m=x_m, vehicle=cveh, dynamic_roll=True)
        extras = {
            "extra_lateral_acc_mps2": qs["lateral_specific_force_mps2"],
            "extra_vertical_acc_mps2": qs["acc_vertical_mps2"] - qs["gravity_vertical_mps2"],
            "extra_yaw_rate_rps": qs["yaw_rate_rps"],
            "roll_rad": qs["roll_rad"],
            "roll_rate_rps": qs["roll_rate_rps"],
        }
        # the rolled body's gyro sees part of the curving yaw rate about its pitch axis
        rv = dict(resp["vertical"])
        rv["rate_car_body_rps"] = rv["rate_car_body_rps"] + qs["pitch_rate_rps"]
        resp["vertical"] = rv
    # GNSS: positions on the line with a correlated error; outages blank lat/lon/speed
    lat, lon = ln.position_at(c_true)
    fix_rate = 1.0
    n = len(t)
    step = max(1, int(round(fs_hz / fix_rate)))
    fix_idx = np.arange(0, n, step)
    err_n = _gnss_errors_m(len(fix_idx), gnss_sigma_m, gnss_correlation_s, fix_rate, rng)
    err_e = _gnss_errors_m(len(fix_idx), gnss_sigma_m, gnss_correlation_s, fix_rate, rng)
    lat = lat.copy()
    lon = lon.copy()
    lat[fix_idx] += np.degrees(err_n / EARTH_RADIUS_M)
    lon[fix_idx] += np.degrees(err_e / (EARTH_RADIUS_M * np.cos(np.radians(lat[fix_idx]))))
    gap = np.zeros(n, dtype=bool)
    for t0, t1 in gnss_outages:
        gap |= (t >= t0) & (t <= t1)
    lat[gap] = np.nan
    lon[gap] = np.nan
    base = dict(resp["vertical"])
    base["speed_mps"] = np.where(gap, np.nan, v)  # only feeds the GNSS speed column
    resp["vertical"] = base
    out_path = Path(out_path)
    sensor = {"on": "car_body", "x_m": x_m, "axes": {"lateral": "+x", "longitudinal": "+y", "vertical": "+z"},
              "acc_convention": acc_convention}
    codes = [s.code for s in (ln.stations if direction == "up" else ln.stations[::-1])]
    f_code = from_station or codes[0]
    t_code = to_station or codes[-1]
    meta = {"vehicle": params.name, "line": ln.code, "direction": direction, "from_station": f_code,
            "to_station": t_code, "simulated": True}
    meta.update(metadata or {})
    log_path, meta_path = write_run_log(
        out_path, resp, sensor, gnss_rate_hz=fix_rate, tilt_deg=tuple(tilt_deg),
        lat_lon_deg=np.column_stack([lat, lon]), gnss_speed_noise_mps=gnss_speed_noise_mps,
        gnss_position_noise_m=gnss_white_m, seed=int(rng.integers(2**31)), metadata=meta,
        comments={"simulated": "trackscope.simulate.line_run", "line": ln.code, "direction": direction,
                  "day": f"{day:g}"},
        time_origin_s=time_origin_s, **extras)
    base_name = log_path.name
    for suffix in (".csv.gz", ".csv", ".gz"):
        if base_name.endswith(suffix):
            base_name = base_name[: -len(suffix)]
            break
    truth_path = log_path.with_name(base_name + ".truth.csv.gz")
    dec = max(1, int(round(fs_hz / 10.0)))
    tr = {"time_s": t[::dec] + time_origin_s, "chainage_m": c_true[::dec], "speed_mps": v[::dec]}
    if qs is not None:
        tr["curvature_1pm"] = qs["curvature_1pm"][::dec]
        tr["roll_rad"] = qs["roll_rad"][::dec]
        tr["acc_lateral_curving_mps2"] = qs["acc_lateral_mps2"][::dec]
    pd.DataFrame(tr).to_csv(truth_path, index=False, float_format="%.6g",
                            compression={"method": "gzip", "mtime": 0})
    prof_path = log_path.with_name(base_name + ".profile.csv.gz")
    lo_c, hi_c = float(np.min(c_true)), float(np.max(c_true))
    grid = np.arange(math.floor(lo_c), math.ceil(hi_c) + truth_grid_m / 2, truth_grid_m)
    pd.DataFrame({
        "chainage_m": grid,
        "vertical_mm": 1e3 * np.interp(grid, ch, track["vertical_m"]),
        "lateral_mm": 1e3 * np.interp(grid, ch, track["lateral_m"]),
    }).to_csv(prof_path, index=False, float_format="%.3f", compression={"method": "gzip", "mtime": 0})
    summary = {"duration_s": float(t[-1] - t[0]), "length_m": float(hi_c - lo_c), "direction": direction,
               "from_station": f_code, "to_station": t_code, "n_samples": int(n), "day": float(day),
               "sensor_x_m": x_m, "defects": [d.to_dict() for d in defects]}
    return {"log": log_path, "metadata": meta_path, "truth": truth_path, "profile": prof_path, "summary": summary}


def recording_car_reference(
    path,
    line,
    track: dict[str, np.ndarray],
    *,
    seed: int = 7,
    grid_m: float = 0.25,
    noise_mm: float = 0.1,
    cross_level_scale: float = 0.3,
    gauge_scale: float = 0.2,
    chord_m: float = 10.0,
    source: str = "simulated track recording car",
    recorded_at: str = "",
) -> "Path":
    """Write what a track recording car would record of a true track, in the reference CSV format.

    Per rail (looking towards increasing chainage): level = centreline vertical ± half a random
    cross-level irregularity; lateral = centreline lateral ∓ half a random gauge irregularity; the
    design curve's chord offset is in the alignment versines; alignment is written with the
    Japanese sign (+ outward from the gauge: + = left for the left rail); cross-level = design cant
    + the cross-level irregularity (+ = left rail higher); curvature = design curvature.

    Parameters
    ----------
    path : str or Path
        Output (``.gz`` -> gzip).
    line : Line
    track : dict
        :func:`true_track` output (``chainage_m``, ``vertical_m``, ``lateral_m``).
    seed : int
        Seed of the per-rail differences and the recording noise.
    noise_mm : float
        Recording noise added to every versine, mm (std).

    Returns
    -------
    Path
    """
    rng = np.random.default_rng(seed)
    c0, c1 = line.stations[0].chainage_m, line.stations[-1].chainage_m
    g = np.arange(c0, c1 + grid_m / 2, grid_m)
    vert = np.interp(g, track["chainage_m"], track["vertical_m"]) * 1e3
    lat = np.interp(g, track["chainage_m"], track["lateral_m"]) * 1e3
    L = float(g[-1] - g[0])
    _, xl = generate_profile(L, grid_m=grid_m, fra_class=5, kind="vertical", seed=seed + 11)
    _, dg = generate_profile(L, grid_m=grid_m, fra_class=5, kind="lateral", seed=seed + 12)
    xl = xl[: len(g)] * 1e3 * cross_level_scale
    dg = dg[: len(g)] * 1e3 * gauge_scale
    left_v, right_v = vert + xl / 2, vert - xl / 2
    left_l, right_l = lat - dg / 2, lat + dg / 2
    kap = line.curvature_at(g)
    cv = curve_versine_mm(kap, grid_m, chord_m)
    def vers(x):  # the versine is undefined within half a chord of the ends: 0 there
        p = versine(x, grid_m, chord_m)
        bad = ~np.isfinite(p)
        p[bad] = 0.0
        return p
    noise = lambda: rng.normal(0.0, noise_mm, len(g))  # noqa: E731
    df = pd.DataFrame({
        "chainage_m": g,
        "left_level_versine_mm": vers(left_v) + noise(),
        "right_level_versine_mm": vers(right_v) + noise(),
        "left_alignment_versine_mm": -(vers(left_l) + cv) + noise(),   # + outward = left
        "right_alignment_versine_mm": (vers(right_l) + cv) + noise(),  # + outward = right
        "gauge_mm": dg,
        "cross_level_mm": line.cant_at(g) * 1e3 + xl,
        "curvature_1pm": kap,
    })
    path = Path(path)
    header = (f"# line: {line.code}\n# source: {source}\n# recorded_at: {recorded_at}\n"
              f"# position_reference: chainage of the measuring point; all channels aligned\n"
              f"# chord_m: {chord_m:g}\n# alignment_sign: outward\n# cross_level_sign: left_high\n")
    out_lines = [header.rstrip("\n")]
    cols = list(df.columns)
    out_lines.append(",".join(cols))
    fm = {c: "%.3f" for c in cols}
    fm["curvature_1pm"] = "%.7f"
    fm["chainage_m"] = "%.2f"
    arrs = [np.char.mod(fm[c], df[c].to_numpy()) for c in cols]
    out_lines.extend(",".join(r) for r in zip(*arrs))
    text = "\n".join(out_lines) + "\n"
    if path.suffix == ".gz":
        with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
            gz.write(text.encode("utf-8"))
    else:
        path.write_text(text, encoding="utf-8")
    return path
