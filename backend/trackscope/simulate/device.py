"""Device signals (log v1) from simulated vehicle responses, and the log / metadata / truth writers.

Conventions (spec log-format-v1 section 1, docs/ARCHITECTURE.md):

* Body axes: x right, y forward, z up.  Device axes in the default mounting coincide with them;
  ``tilt_deg = (a, b)`` rotates the device by ``a`` about the body x axis (top edge up) and then
  by ``b`` about the (rotated) y axis (right edge down): ``R_body_device = Rx(a) @ Ry(b)``, and a
  vector measured by the device is ``R_body_device.T @ v_body``.
* Specific force ``f = a_kinematic - g_vector`` (``+1 g`` up at rest).  iOS reports ``-f / g0``
  (flat at rest ``(0, 0, -1)``), Android ``+f / g0``.
* Gyro: right-hand rule about the device axes.  Nose-up pitch -> ``+gyro_x``; right side down roll
  -> ``+gyro_y``; turning right (nose right) -> ``-gyro_z``.
* Body attitude used for the gravity projection: car-body pitch from the vertical model and an
  optional roll angle series (right side down +; e.g. cant in curves, supplied by the caller).
"""

from __future__ import annotations

import contextlib
import gzip
import io
import json
import math
from pathlib import Path

import numpy as np

from trackscope.track.earth import EARTH_RADIUS_M, G0_MPS2

__all__ = [
    "device_signals",
    "metadata_path_for",
    "rotation_body_device",
    "write_run_log",
    "write_truth",
]

#: Standard gravity, m/s^2 per g.
LOG_COLUMNS = ("time_s", "acc_x_g", "acc_y_g", "acc_z_g", "gyro_x_rps", "gyro_y_rps", "gyro_z_rps",
               "lat_deg", "lon_deg", "speed_mps")


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(b):
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_body_device(tilt_deg=(0.0, 0.0)):
    """``R_body_device = Rx(a) @ Ry(b)`` for ``tilt_deg = (a, b)`` in degrees (columns = device axes in body axes)."""
    a, b = (math.radians(float(v)) for v in tilt_deg)
    return _rx(a) @ _ry(b)


def _series(value, n, default=0.0):
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value, dtype=float)
    return np.broadcast_to(arr, (n,)).astype(float)


def device_signals(vertical=None, lateral=None, *, tilt_deg=(0.0, 0.0), acc_convention="ios",
                   extra_lateral_acc_mps2=None, extra_vertical_acc_mps2=None, extra_yaw_rate_rps=None,
                   roll_rad=None, roll_rate_rps=None, sensor_on="car_body", bogie_offset_m=0.0):
    """Raw device accelerometer (g) and gyro (rad/s) samples from vertical and lateral responses.

    Parameters
    ----------
    vertical, lateral : dict or None
        Outputs of :func:`trackscope.simulate.responses.simulate_responses` for a vertical and a
        lateral model on the same time base (either may be None = no motion in that plane).  The
        sensor acceleration ``sensor_acc_mps2`` (noisy) is used when present, else the car-body
        translation acceleration; rates are the (noisy) car-body pitch / yaw rates.
    tilt_deg : (float, float)
        Mounting tilt, see the module docstring.
    acc_convention : {"ios", "android"}
    extra_lateral_acc_mps2, extra_vertical_acc_mps2 : array_like, shape (n,), optional
        Added body-frame kinematic accelerations (e.g. curving: v^2/R to the right when turning right).
    extra_yaw_rate_rps : array_like, shape (n,), optional
        Added yaw rate, nose-right positive (turning right).
    roll_rad, roll_rate_rps : array_like, shape (n,), optional
        Car-body roll angle and rate, right side down positive (gravity is projected with the angle).
    sensor_on : {"car_body", "front_bogie"}
        Body carrying the device.  On the front bogie the device sees the bogie's (noisy)
        translation acceleration plus ``bogie_offset_m`` times its rotational acceleration, the
        bogie's pitch/yaw rates (zero for the 4DOF models, whose bogies do not rotate) and gravity
        projected with the bogie pitch.
    bogie_offset_m : float
        Device position forward of the front bogie centre, m (only for ``sensor_on="front_bogie"``).

    Returns
    -------
    dict
        ``t_s``, ``acc_x_g``, ``acc_y_g``, ``acc_z_g``, ``gyro_x_rps``, ``gyro_y_rps``,
        ``gyro_z_rps`` (each shape (n,)), ``distance_m`` (car-body centre travel since t=0),
        ``speed_mps``, and ``specific_force_body_mps2`` (3, n).
    """
    if acc_convention not in ("ios", "android"):
        raise ValueError("acc_convention must be 'ios' or 'android'")
    base = vertical if vertical is not None else lateral
    if base is None:
        raise ValueError("give at least one of vertical / lateral responses")
    t = base["t_s"]
    n = t.size
    for other in (vertical, lateral):
        if other is not None and other["t_s"].size != n:
            raise ValueError("vertical and lateral responses must share the time base")

    if sensor_on not in ("car_body", "front_bogie"):
        raise ValueError("sensor_on must be 'car_body' or 'front_bogie'")
    zeros = np.zeros(n)

    def _acc(resp):
        if resp is None:
            return zeros
        if sensor_on == "car_body":
            return resp.get("sensor_acc_mps2", resp["acc_car_body_mps2"])
        return resp["acc_front_bogie_mps2"] + bogie_offset_m * resp.get("rot_acc_front_bogie_rps2", zeros)

    body = sensor_on
    a_vert = _acc(vertical) + _series(extra_vertical_acc_mps2, n)
    a_lat = _acc(lateral) + _series(extra_lateral_acc_mps2, n)
    a_long = base["acc_long_mps2"]
    pitch = vertical.get(f"angle_{body}_rad", zeros) if vertical is not None else zeros
    pitch_rate = vertical.get(f"rate_{body}_rps", zeros) if vertical is not None else zeros
    yaw_rate = (lateral.get(f"rate_{body}_rps", zeros) if lateral is not None else zeros) \
        + _series(extra_yaw_rate_rps, n)
    roll = _series(roll_rad, n)
    roll_rate = _series(roll_rate_rps, n)

    # gravity acceleration (0, 0, -g) in body axes for R_world_body = Rx(pitch) @ Ry(roll):
    # g_body = R^T (0, 0, -g) = -g * (third row of R)
    # third row of Rx(p) @ Ry(r): [-cos(p) sin(r), sin(p), cos(p) cos(r)]
    g_x = -G0_MPS2 * (-np.cos(pitch) * np.sin(roll))
    g_y = -G0_MPS2 * np.sin(pitch)
    g_z = -G0_MPS2 * np.cos(pitch) * np.cos(roll)
    f_body = np.vstack([a_lat - g_x, a_long - g_y, a_vert - g_z])
    w_body = np.vstack([pitch_rate, roll_rate, -yaw_rate])
    R = rotation_body_device(tilt_deg)
    f_dev = R.T @ f_body
    w_dev = R.T @ w_body
    sign = -1.0 if acc_convention == "ios" else 1.0
    acc = sign * f_dev / G0_MPS2
    dist = base["distance_m"] - base["distance_m"][0]
    return {
        "t_s": t,
        "acc_x_g": acc[0], "acc_y_g": acc[1], "acc_z_g": acc[2],
        "gyro_x_rps": w_dev[0], "gyro_y_rps": w_dev[1], "gyro_z_rps": w_dev[2],
        "distance_m": dist,
        "speed_mps": base["speed_mps"],
        "specific_force_body_mps2": f_body,
    }


def metadata_path_for(log_path):
    """Sidecar JSON path: same base name (``run.csv.gz`` -> ``run.json``)."""
    p = Path(log_path)
    name = p.name
    for suffix in (".csv.gz", ".csv", ".gz"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    return p.with_name(name + ".json")


def _fmt(values, fmt):
    v = np.asarray(values, dtype=float)
    out = np.char.mod(fmt, np.where(np.isfinite(v), v, 0.0)).astype(object)
    out[~np.isfinite(v)] = ""
    return out


@contextlib.contextmanager
def _open_text(path, use_gzip):
    if not use_gzip:
        with open(path, "w", encoding="utf-8", newline="") as fh:
            yield fh
        return
    # mtime=0 and no file name in the header: identical inputs give identical bytes
    with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz, \
            io.TextIOWrapper(gz, encoding="utf-8", newline="") as fh:
        yield fh


def gnss_track(t_s, distance_m, speed_mps, *, gnss_rate_hz=1.0, start_lat_lon=(35.0, 135.0), heading_deg=0.0,
               lat_lon_deg=None, speed_noise_mps=0.0, position_noise_m=0.0, rng=None):
    """GNSS fix rows: indices of the fix samples and their lat/lon/speed.

    Parameters
    ----------
    t_s, distance_m, speed_mps : ndarray, shape (n,)
        Sample times, distance travelled and speed.
    gnss_rate_hz : float
        Fix rate (1 Hz typical); fixes fall on the nearest samples.
    start_lat_lon : (float, float)
        Position at t = 0, degrees WGS84.
    heading_deg : float or array_like, shape (n,)
        Course over ground, degrees clockwise from north (constant = straight line).
    lat_lon_deg : array_like, shape (n, 2), optional
        Exact positions per sample (overrides the dead-reckoned track; e.g. a curved line).
    speed_noise_mps, position_noise_m : float
        Standard deviations of Gaussian noise added to the fixes.
    rng : numpy.random.Generator, optional

    Returns
    -------
    idx : ndarray of int, lat_deg, lon_deg, speed_mps : ndarray, shape (k,)
    """
    rng = rng or np.random.default_rng(0)
    n = t_s.size
    fs = 1.0 / float(np.median(np.diff(t_s))) if n > 1 else 1.0
    step = max(1, int(round(fs / gnss_rate_hz)))
    idx = np.arange(0, n, step)
    if lat_lon_deg is not None:
        ll = np.asarray(lat_lon_deg, dtype=float)
        lat, lon = ll[idx, 0].copy(), ll[idx, 1].copy()
    else:
        h = np.radians(_series(heading_deg, n))
        dd = np.concatenate(([0.0], np.diff(distance_m)))
        north = np.cumsum(dd * np.cos(h))
        east = np.cumsum(dd * np.sin(h))
        lat0, lon0 = start_lat_lon
        lat = lat0 + np.degrees(north[idx] / EARTH_RADIUS_M)
        lon = lon0 + np.degrees(east[idx] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    if position_noise_m > 0:
        lat = lat + np.degrees(rng.normal(0, position_noise_m, idx.size) / EARTH_RADIUS_M)
        lon = lon + np.degrees(rng.normal(0, position_noise_m, idx.size)
                               / (EARTH_RADIUS_M * np.cos(np.radians(lat))))
    spd = np.asarray(speed_mps, dtype=float)[idx]
    if speed_noise_mps > 0:
        spd = np.maximum(spd + rng.normal(0, speed_noise_mps, idx.size), 0.0)
    return idx, lat, lon, spd


def write_run_log(path, responses, sensor, *, gnss_rate_hz=1.0, tilt_deg=(0.0, 0.0), start_lat_lon=(35.0, 135.0),
                  heading_deg=0.0, lat_lon_deg=None, time_origin_s=0.0, gnss_speed_noise_mps=0.0,
                  gnss_position_noise_m=0.0, seed=None, metadata=None, comments=None, use_gzip=None,
                  **extras):
    """Write a run log v1 (CSV or gzip CSV) and its JSON metadata sidecar.

    Parameters
    ----------
    path : str or Path
        Log path; ``.gz`` suffix -> gzip (unless ``use_gzip`` says otherwise).
    responses : dict
        ``{"vertical": resp or None, "lateral": resp or None}`` from ``simulate_responses``.
    sensor : dict
        Metadata ``sensor`` object: ``on`` ("car_body"), ``x_m``, ``axes`` (default mounting),
        ``acc_convention`` ("ios" / "android").
    gnss_rate_hz, start_lat_lon, heading_deg, lat_lon_deg, gnss_speed_noise_mps, gnss_position_noise_m
        See :func:`gnss_track`.
    tilt_deg : (float, float)
        Mounting tilt (see module docstring).
    time_origin_s : float
        ``time_s`` of the first sample.
    seed : int, optional
        GNSS noise seed.
    metadata : dict, optional
        Extra metadata keys (vehicle, line, ...), merged into the sidecar.
    comments : dict, optional
        ``# key: value`` comment lines written before the header.
    **extras
        Passed to :func:`device_signals` (``extra_lateral_acc_mps2``, ``extra_yaw_rate_rps``,
        ``roll_rad``, ...).

    Returns
    -------
    log_path, metadata_path : Path
    """
    path = Path(path)
    if use_gzip is None:
        use_gzip = path.suffix == ".gz"
    conv = sensor.get("acc_convention", "ios")
    on = sensor.get("on", "car_body")
    if on == "front_bogie" and "bogie_offset_m" not in extras:
        bogie_x_m = None
        for r in (responses.get("vertical"), responses.get("lateral")):
            if r is not None and "front_bogie_centre_x_m" in r:
                bogie_x_m = r["front_bogie_centre_x_m"]
        if bogie_x_m is not None and "x_m" in sensor:
            extras["bogie_offset_m"] = float(sensor["x_m"]) - float(bogie_x_m)
    sig = device_signals(responses.get("vertical"), responses.get("lateral"), tilt_deg=tilt_deg,
                         acc_convention=conv, sensor_on=on, **extras)
    rng = np.random.default_rng(seed)
    idx, lat, lon, spd = gnss_track(sig["t_s"], sig["distance_m"], sig["speed_mps"], gnss_rate_hz=gnss_rate_hz,
                                    start_lat_lon=start_lat_lon, heading_deg=heading_deg, lat_lon_deg=lat_lon_deg,
                                    speed_noise_mps=gnss_speed_noise_mps, position_noise_m=gnss_position_noise_m,
                                    rng=rng)
    n = sig["t_s"].size
    lat_col = np.full(n, np.nan)
    lon_col = np.full(n, np.nan)
    spd_col = np.full(n, np.nan)
    lat_col[idx], lon_col[idx], spd_col[idx] = lat, lon, spd
    cols = [
        _fmt(sig["t_s"] + time_origin_s, "%.4f"),
        _fmt(sig["acc_x_g"], "%.6f"), _fmt(sig["acc_y_g"], "%.6f"), _fmt(sig["acc_z_g"], "%.6f"),
        _fmt(sig["gyro_x_rps"], "%.7f"), _fmt(sig["gyro_y_rps"], "%.7f"), _fmt(sig["gyro_z_rps"], "%.7f"),
        _fmt(lat_col, "%.8f"), _fmt(lon_col, "%.8f"), _fmt(spd_col, "%.3f"),
    ]
    lines = [",".join(row) for row in zip(*cols)]
    with _open_text(path, use_gzip) as fh:
        for k, v in (comments or {}).items():
            fh.write(f"# {k}: {v}\n")
        fh.write(",".join(LOG_COLUMNS) + "\n")
        fh.write("\n".join(lines))
        fh.write("\n")
    meta = {"sensor": dict(sensor)}
    meta.update(metadata or {})
    meta_path = metadata_path_for(path)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return path, meta_path


def write_truth(path, columns, comments=None):
    """Write a truth CSV (plain text).

    Parameters
    ----------
    path : str or Path
    columns : dict of str to ndarray
        Ordered columns, all of shape (m,); ``distance_m`` first by convention.  NaN -> empty cell.
    comments : dict, optional
        ``# key: value`` lines before the header.

    Returns
    -------
    Path
    """
    path = Path(path)
    names = list(columns)
    fmts = {"distance_m": "%.2f", "speed_kmh": "%.3f"}
    cols = [_fmt(columns[k], fmts.get(k, "%.5f")) for k in names]
    with open(path, "w", encoding="utf-8", newline="") as fh:
        for k, v in (comments or {}).items():
            fh.write(f"# {k}: {v}\n")
        fh.write(",".join(names) + "\n")
        fh.write("\n".join(",".join(r) for r in zip(*cols)))
        fh.write("\n")
    return path
