"""Whole synthetic runs: profiles + defects -> vertical and lateral responses -> log v1 + sidecar + truth.

Geometry of a run (profile x axis, m)::

    0 ........ x_c0 - l_c - l_t  (rear axle at the start of the lead-in)
    x_c0 ...... car-body centre when the lead-in starts; the log starts lead_in_m later
    sensor at x_c(t) + sensor_x_m;  leading axle at x_c(t) + l_c + l_t

The lead-in (dropped from the log) lets the start-up transient of the filter-free simulation die
out; the vehicle starts it in static equilibrium.  The truth file describes the track **below the
sensor** as a function of the sensor's distance travelled since the first log sample (spec
section 3), plus the track under the leading wheel at the same moment.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from ..estimation.models import build_model
from ..estimation.params import load_vehicle
from ..track.filters import bandpass_distance
from ..track.generator import generate_profile
from ..track.versine import versine
from .defects import Defect, apply_defects
from .device import write_run_log, write_truth
from .responses import add_noise, simulate_responses

__all__ = ["simulate_run", "speed_from_distance_profile"]

GRID_M = 0.25


def speed_from_distance_profile(points, fs_hz, length_m):
    """Speeds at ``t = k / fs`` for a speed given at distances (linear in distance between points).

    Parameters
    ----------
    points : sequence of (distance_m, speed_kmh)
        Increasing distances; speed must stay > 0 (stops need a time-based speed array).
    fs_hz : float
    length_m : float

    Returns
    -------
    ndarray
        Speeds, m/s, until ``length_m`` is covered.
    """
    pts = sorted((float(d), float(v)) for d, v in points)
    dd = np.array([p[0] for p in pts])
    vv = np.array([p[1] for p in pts]) / 3.6
    if np.any(vv <= 0):
        raise ValueError("distance-based speed profiles must stay above 0 km/h")
    x = np.linspace(0.0, length_m, max(2, int(math.ceil(length_m / 0.05)) + 1))
    v = np.interp(x, dd, vv)
    t_of_x = np.concatenate(([0.0], np.cumsum(0.05 / (0.5 * (v[1:] + v[:-1])))))
    t = np.arange(int(math.ceil(t_of_x[-1] * fs_hz - 1e-9)) + 1) / fs_hz  # covers the whole length
    return np.interp(np.interp(t, t_of_x, x), x, v)


def _split_seed(seed, k):
    ss = np.random.SeedSequence(seed)
    return [np.random.default_rng(s) for s in ss.spawn(k)]


def simulate_run(out_path, *, vehicle="narrow-gauge-local", length_m=1000.0, speed_kmh=90.0, fra_class=4,
                 convention="dissertation", wavelength_range_m=(0.5, 300.0), fs_hz=100.0, noise_pct=5.0,
                 seed=None, tilt_deg=(0.0, 0.0), acc_convention="ios", gzip=None, defects=(), model="6dof",
                 sensor_x_m=None, start_lat_lon=(35.0, 135.0), heading_deg=0.0, lead_in_m=100.0,
                 gnss_rate_hz=1.0, gnss_speed_noise_mps=0.05, gnss_position_noise_m=1.5, sensor_on="car_body",
                 vertical_profile=None, lateral_profile=None, extras=None, metadata=None):
    """Simulate one run and write log + sidecar metadata + truth CSV.

    Parameters
    ----------
    out_path : str or Path
        Log path (``.csv`` or ``.csv.gz``); the sidecar is ``<base>.json``, the truth
        ``<base>.truth.csv``.
    vehicle : str or dict
        Vehicle preset or parameters (``trackscope.estimation.params.load_vehicle``).
    length_m : float
        Distance travelled by the sensor during the log, m.
    speed_kmh : float, sequence of (distance_m, speed_kmh), or ndarray
        Constant speed; a distance-based profile (linear between points); or speeds in km/h at
        ``fs_hz`` samples over the log (then the length follows from them).
    fra_class, convention, wavelength_range_m
        Profile generation (:func:`trackscope.track.generator.generate_profile`).  Vertical and
        lateral profiles are independent.
    fs_hz : float
        Log sample rate, Hz.
    noise_pct : float
        Eq. 3.33 noise on accelerations and rates, percent of each signal's SD.
    seed : int, optional
        One seed for profiles, noise and GNSS (independent streams).
    tilt_deg : (float, float)
        Device mounting tilt (see :mod:`trackscope.simulate.device`).
    acc_convention : {"ios", "android"}
    gzip : bool, optional
        Default: from the suffix.
    defects : iterable of Defect or dict
    model : {"6dof", "4dof"}
        Response model (both planes).  The dissertation simulates responses with the 6DOF model.
    sensor_x_m : float, optional
        Sensor position forward of the car-body centre; default ``l_c`` (above / at the front bogie).
    sensor_on : {"car_body", "front_bogie"}
        Body carrying the device (metadata ``sensor.on``); on the bogie, ``sensor_x_m - l_c`` is the
        offset from the bogie centre.
    start_lat_lon, heading_deg, gnss_rate_hz, gnss_speed_noise_mps, gnss_position_noise_m
        GNSS rows (straight line on a heading unless ``extras["lat_lon_deg"]``/``heading_deg`` array).
    lead_in_m : float
        Simulated distance before the log starts (dropped).
    vertical_profile, lateral_profile : (x_m, profile_m), optional
        Use these profiles (m, uniform grid; must cover the run) instead of generating them.
    extras : dict, optional
        Quasi-static series for curves etc., sampled at the **log** samples: keys accepted by
        :func:`trackscope.simulate.device.device_signals` plus ``lat_lon_deg`` and
        ``heading_deg`` for :func:`~trackscope.simulate.device.gnss_track`.
    metadata : dict, optional
        Extra metadata keys (``line``, ``direction``, ...).

    Returns
    -------
    dict
        ``log``, ``metadata``, ``truth`` (Paths), ``summary`` (JSON-able), ``responses``
        (``{"vertical", "lateral"}`` dicts cropped to the log).
    """
    out_path = Path(out_path)
    params = load_vehicle(vehicle)
    lc, lt = params.half_car_body_base_m, params.half_wheelbase_m
    xs = lc if sensor_x_m is None else float(sensor_x_m)
    model_v = build_model(params, f"{model}-vertical")
    model_l = build_model(params, f"{model}-lateral")
    rng_v, rng_l, rng_nv, rng_nl, rng_g = _split_seed(seed, 5)
    dt = 1.0 / fs_hz
    defects = [d if isinstance(d, Defect) else Defect.from_dict(d) for d in defects]

    # speeds over the log (m/s at fs)
    if np.ndim(speed_kmh) == 0:
        v_log = None
        v_const = float(speed_kmh) / 3.6
        if v_const <= 0:
            raise ValueError("speed_kmh must be > 0")
    elif np.ndim(speed_kmh) == 1:
        v_log = np.asarray(speed_kmh, dtype=float) / 3.6
    elif np.ndim(speed_kmh) == 2 and np.shape(speed_kmh)[1] == 2:
        v_log = speed_from_distance_profile(speed_kmh, fs_hz, length_m)
    else:
        raise ValueError("speed_kmh must be a number, speeds at fs_hz, or (distance_m, speed_kmh) pairs")
    v_start = v_const if v_log is None else float(v_log[0])
    n_lead = int(round(lead_in_m / v_start / dt)) if v_start > 0 else 0
    if v_log is None:
        n_log = int(math.ceil(length_m / v_const / dt - 1e-9)) + 1
        v_all = np.full(n_lead + n_log, v_const)
    else:
        v_all = np.concatenate([np.full(n_lead, v_start), v_log])
    travel = float(np.sum(0.5 * (v_all[1:] + v_all[:-1])) * dt) if v_all.size > 1 else 0.0

    lead_dist = float(np.sum(0.5 * (v_all[1:n_lead + 1] + v_all[:n_lead])) * dt) if n_lead else 0.0
    rear = lc + lt + 20.0
    # start so that the sensor sits on a profile grid point at the first log sample: the truth rows
    # are then the generated grid values themselves
    x_c0 = rear + (-(rear + lead_dist + xs)) % GRID_M
    total = x_c0 + travel + lc + lt + max(xs, 0.0) + 20.0
    if vertical_profile is None:
        xv, pv = generate_profile(total, GRID_M, fra_class, "vertical", seed=rng_v, convention=convention,
                                  wavelength_range_m=wavelength_range_m)
    else:
        xv, pv = (np.asarray(a, dtype=float) for a in vertical_profile)
    if lateral_profile is None:
        xl, pl = generate_profile(total, GRID_M, fra_class, "lateral", seed=rng_l, convention=convention,
                                  wavelength_range_m=wavelength_range_m)
    else:
        xl, pl = (np.asarray(a, dtype=float) for a in lateral_profile)

    # car-body centre at the first log sample (same for both planes: same speeds)
    x_c_log0 = x_c0 + lead_dist
    sensor0 = x_c_log0 + xs
    pv = apply_defects(xv, pv, defects, "vertical", sensor0)
    pl = apply_defects(xl, pl, defects, "lateral", sensor0)

    resp = {}
    for key, mdl, xp, pp, rng in (("vertical", model_v, xv, pv, rng_nv), ("lateral", model_l, xl, pl, rng_nl)):
        r = simulate_responses(mdl, xp, pp, v_all, fs_hz, noise_pct=0.0, seed=rng, start_m=x_c0, sensor_x_m=xs)
        resp[key] = _crop_and_noise(r, n_lead, noise_pct, rng)

    ex = dict(extras or {})
    gnss_kw = {k: ex.pop(k) for k in ("lat_lon_deg", "heading_deg") if k in ex}
    sensor = {"on": sensor_on, "x_m": xs, "axes": {"lateral": "+x", "longitudinal": "+y", "vertical": "+z"},
              "acc_convention": acc_convention}
    base = out_path.name
    for suffix in (".csv.gz", ".csv"):
        if base.endswith(suffix):
            base = base[: -len(suffix)]
    truth_path = out_path.with_name(base + ".truth.csv")
    summary = {
        "simulator": "trackscope.simulate",
        "model": model,
        "vehicle": params.name,
        "length_m": float(resp["vertical"]["distance_m"][-1] - resp["vertical"]["distance_m"][0]),
        "fs_hz": fs_hz,
        "speed_kmh_mean": float(np.mean(resp["vertical"]["speed_mps"]) * 3.6),
        "fra_class": fra_class,
        "psd_convention": convention,
        "wavelength_range_m": list(wavelength_range_m),
        "noise_pct": noise_pct,
        "seed": seed,
        "tilt_deg": list(tilt_deg),
        "acc_convention": acc_convention,
        "defects": [d.to_dict() for d in defects],
        "truth_file": truth_path.name,
        "sensor_profile_start_m": sensor0,
    }
    meta = {"vehicle": params.name if isinstance(vehicle, str) else params.to_dict(),
            "device": "trackscope-simulator", "train": "simulated", "simulation": summary}
    meta.update(metadata or {})
    log_path, meta_path = write_run_log(
        out_path, resp, sensor, gnss_rate_hz=gnss_rate_hz, tilt_deg=tilt_deg, start_lat_lon=start_lat_lon,
        heading_deg=gnss_kw.get("heading_deg", heading_deg), lat_lon_deg=gnss_kw.get("lat_lon_deg"),
        gnss_speed_noise_mps=gnss_speed_noise_mps, gnss_position_noise_m=gnss_position_noise_m, seed=rng_g,
        metadata=meta, comments={"source": "trackscope simulate", "truth": truth_path.name}, use_gzip=gzip, **ex)

    # truth on the 0.25 m grid of the sensor's distance
    d = np.arange(0.0, summary["length_m"] + 1e-9, GRID_M)
    lead0 = x_c_log0 + lc + lt
    t_log = resp["vertical"]["t_s"]
    dist_log = resp["vertical"]["distance_m"] - resp["vertical"]["distance_m"][0]
    speed_at_d = np.interp(d, dist_log, resp["vertical"]["speed_mps"]) * 3.6
    cols = {"distance_m": d, "speed_kmh": speed_at_d}
    bp = {}
    # the same cubic-spline reading of the profile grid as the simulator's
    splines = {ch: scipy.interpolate.CubicSpline(xp, pp) for ch, xp, pp in (("vertical", xv, pv), ("lateral", xl, pl))}
    for ch in ("vertical", "lateral"):
        cols[f"{ch}_mm"] = splines[ch](sensor0 + d) * 1e3
    for ch in ("vertical", "lateral"):
        cols[f"{ch}_leading_wheel_mm"] = splines[ch](lead0 + d) * 1e3
    for ch, xp, pp in (("vertical", xv, pv), ("lateral", xl, pl)):
        # filter the whole generated profile (longer than the run) so the run has no edge effects
        bp[ch] = scipy.interpolate.CubicSpline(xp, bandpass_distance(pp, float(xp[1] - xp[0])))(sensor0 + d) * 1e3
        cols[f"{ch}_bandpassed_mm"] = bp[ch]
    for ch in ("vertical", "lateral"):
        cols[f"{ch}_versine_mm"] = versine(bp[ch], GRID_M, 10.0)
    write_truth(truth_path, cols, comments={
        "truth_for": log_path.name,
        "position": "track below the sensor at distance_m (sensor distance since the first log sample)",
        "leading_wheel_offset_m": f"{lc + lt - xs:.4f}",
        "band": "bandpassed = butter(4, [1/60, 1/6] cycle/m) + filtfilt on 0.25 m; versine of the bandpassed",
        "fra_class": f"{fra_class} ({convention})",
        "seed": str(seed),
    })
    summary["t_end_s"] = float(t_log[-1])
    return {"log": log_path, "metadata": meta_path, "truth": truth_path, "summary": summary, "responses": resp}


def _crop_and_noise(r, n_lead, noise_pct, rng):
    """Drop the lead-in samples, restart time at 0, then add eq. 3.33 noise on the log part only."""
    out = {}
    n = r["t_s"].size
    for k, v in r.items():
        if isinstance(v, np.ndarray) and v.shape and v.shape[-1] == n:
            out[k] = v[..., n_lead:]
        else:
            out[k] = v
    out["t_s"] = out["t_s"] - out["t_s"][0]
    clean = {k: v[n_lead:] for k, v in r["clean"].items()}
    out["clean"] = clean
    for k, v in clean.items():
        out[k] = add_noise(v, noise_pct, rng)
    out["noise_pct"] = float(noise_pct)
    return out
