"""End-to-end physical sign conventions, derived from the spec text (log-format-v1 sections 1-3).

Every test feeds a log through :func:`trackscope.pipeline.analyze_run` and checks the *physical*
meaning of the result, not the internals:

* a vertical dip (rail lower) comes out negative in ``vertical_mm`` at its distance (+-1 m);
* a lateral kink to the right of the running direction comes out positive in ``lateral_mm``;
* the iOS and Android accelerometer conventions of the same motion give the same result;
* a device mounted another way, described by ``sensor.axes``, gives the same result;
* a device tilted by a few degrees gives the same result;
* a "down" run mapped onto line chainage keeps the sign of a dip and reports the lateral kink in
  the line's up frame (docs/lines-references-curves.md).

Two kinds of logs are used.  ``_hand_built_log`` writes a log from the spec's definitions alone
(no simulator code): a car body that follows the track rigidly at long wavelengths, the device in
the default mounting, specific force ``f = a - g`` reported as ``-f/g`` (iOS) or ``+f/g``
(Android), right-hand-rule rates.  So a sign error shared by the simulator and the analyser
cannot cancel out there.  The other tests use :func:`trackscope.simulate.run.simulate_run`, and
build the other mountings by permuting / negating its default-mounted columns as the spec's
``sensor.axes`` definition says (an independent construction).
"""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest

from accuracy import record
from trackscope.estimation.params import load_vehicle
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import analyze_run
from trackscope.simulate.run import simulate_run
from trackscope.track.earth import EARTH_RADIUS_M
from trackscope.track.filters import bandpass_distance

G0 = 9.80665  # m/s^2 per g (spec section 1)
DEFAULT_AXES = {"lateral": "+x", "longitudinal": "+y", "vertical": "+z"}


# ----------------------------------------------------------------------------------------------
# helpers
def _cosine_bump(x_m, centre_m, length_m, amplitude_m):
    """Raised cosine of base ``length_m`` and peak ``amplitude_m`` centred at ``centre_m``."""
    u = (np.asarray(x_m, float) - centre_m) / length_m
    return np.where(np.abs(u) <= 0.5, amplitude_m * 0.5 * (1.0 + np.cos(2.0 * math.pi * u)), 0.0)


def _extreme(profile: pd.DataFrame, column: str, centre_m: float, half_window_m: float = 15.0):
    """(distance_m, value) of the largest |value| within +-half_window_m of centre_m."""
    q = profile[(profile["distance_m"] > centre_m - half_window_m) & (profile["distance_m"] < centre_m + half_window_m)]
    q = q[np.isfinite(q[column])]
    assert len(q) > 10, f"no finite {column} values around {centre_m} m"
    i = q[column].abs().idxmax()
    return float(q.loc[i, "distance_m"]), float(q.loc[i, column])


def _relative_difference(a: pd.DataFrame, b: pd.DataFrame, column: str) -> float:
    """RMS of (a - b) over the common finite distances, relative to the RMS of a."""
    m = a.merge(b, on="distance_m", suffixes=("_a", "_b"))
    va, vb = m[f"{column}_a"].to_numpy(), m[f"{column}_b"].to_numpy()
    ok = np.isfinite(va) & np.isfinite(vb)
    assert ok.sum() > 1000, "too few common samples"
    rel = float(np.sqrt(np.mean((va[ok] - vb[ok]) ** 2)) / np.sqrt(np.mean(va[ok] ** 2)))
    record(f"relative difference {column}", {"rel": rel}, {})
    return rel


def _hand_built_log(
    *,
    speed_kmh=50.0,
    length_m=700.0,
    fs_hz=100.0,
    dip=(300.0, 24.0, 15.0),
    kink=(450.0, 24.0, 10.0),
    vehicle="narrow-gauge-local",
    convention="ios",
):
    """A log written from the spec's definitions only (no simulator code).

    The car body follows the track rigidly (valid for wavelengths far above the body-mode
    wavelengths: a 24 m bump at 50 km/h is 0.58 Hz, below the ~1 Hz body modes, so the
    suspended body moves with it in phase to a few degrees).  Its vertical position at a bogie is
    the track level there; pitch ``theta = (z_front - z_rear) / (2 l_c)`` (nose up +); lateral the
    same with yaw ``psi = (y_front - y_rear) / (2 l_c)`` (nose right +).  The device lies flat
    above the front bogie (spec default ``x_m = l_c``), top edge forward.

    Parameters
    ----------
    dip, kink : (centre_m, length_m, size_mm)
        Centre as the sensor's distance since the first sample; the dip is ``-size`` (rail lower),
        the kink ``+size`` (to the right of the running direction).

    Returns
    -------
    bytes, dict
        Log v1 text and its metadata.
    """
    veh = load_vehicle(vehicle)
    lc = veh.half_car_body_base_m
    v = speed_kmh / 3.6
    dt = 1.0 / fs_hz
    t = np.arange(0.0, length_m / v, dt)
    s = v * t  # sensor (front bogie) distance since the first sample

    def vert(x):
        return _cosine_bump(x, dip[0], dip[1], -dip[2] * 1e-3)

    def lat(x):
        return _cosine_bump(x, kink[0], kink[1], kink[2] * 1e-3)

    # Analytic time derivatives of the raised cosine (d/dt = v d/dx).
    def d1(x, c, L, a):
        u = (x - c) / L
        return np.where(np.abs(u) <= 0.5, -a * math.pi / L * np.sin(2 * math.pi * u), 0.0) * v

    def d2(x, c, L, a):
        u = (x - c) / L
        return np.where(np.abs(u) <= 0.5, -a * 2 * math.pi**2 / L**2 * np.cos(2 * math.pi * u), 0.0) * v**2

    a_vert = d2(s, dip[0], dip[1], -dip[2] * 1e-3)  # sensor above the front bogie: z'' of the track there
    a_lat = d2(s, kink[0], kink[1], kink[2] * 1e-3)
    rear = s - 2 * lc
    theta = (vert(s) - vert(rear)) / (2 * lc)  # nose up +
    pitch_rate = (d1(s, dip[0], dip[1], -dip[2] * 1e-3) - d1(rear, dip[0], dip[1], -dip[2] * 1e-3)) / (2 * lc)
    yaw_rate = (d1(s, kink[0], kink[1], kink[2] * 1e-3) - d1(rear, kink[0], kink[1], kink[2] * 1e-3)) / (2 * lc)
    # Specific force f = a - g_vec in body axes (x right, y forward, z up); gravity (0, 0, -g) in
    # the world appears with the nose-up pitch as a forward component g sin(theta).
    f = np.column_stack([a_lat, G0 * np.sin(theta), a_vert + G0 * np.cos(theta)])
    sign = -1.0 if convention == "ios" else 1.0  # spec: iOS reports -f/g, Android +f/g
    rng = np.random.default_rng(7)
    # A quiet MEMS accelerometer; the noise is part of the measured specific force, so the iOS
    # and Android logs of one call describe exactly the same motion.
    f_g = f / G0 + rng.normal(0.0, 2e-4, f.shape)
    acc_g = sign * f_g
    # Right-hand rule: nose-up pitch -> +gyro_x; nose right -> -gyro_z.
    gyro = np.column_stack([pitch_rate, np.zeros_like(t), -yaw_rate])
    gyro = gyro + rng.normal(0.0, 2e-5, gyro.shape)
    # GNSS: 1 Hz fixes on a straight line heading north, exact ground speed.
    lat0, lon0 = 35.0, 135.0
    fix = (np.arange(t.size) % int(round(fs_hz))) == 0
    lat_deg = np.where(fix, lat0 + np.degrees(s / EARTH_RADIUS_M), np.nan)
    lon_deg = np.where(fix, lon0, np.nan)
    speed = np.where(fix, v, np.nan)
    frame = pd.DataFrame({
        "time_s": t, "acc_x_g": acc_g[:, 0], "acc_y_g": acc_g[:, 1], "acc_z_g": acc_g[:, 2],
        "gyro_x_rps": gyro[:, 0], "gyro_y_rps": gyro[:, 1], "gyro_z_rps": gyro[:, 2],
        "lat_deg": lat_deg, "lon_deg": lon_deg, "speed_mps": speed,
    })
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.9g", na_rep="")
    meta = {"vehicle": vehicle, "sensor": {"on": "car_body", "axes": dict(DEFAULT_AXES), "acc_convention": convention}}
    return buf.getvalue().encode(), meta


def _remount(log_path, axes):
    """Rewrite a default-mounted log (device axes = vehicle axes) for another mounting.

    ``sensor.axes`` says which signed device axis points along each vehicle direction:
    ``vehicle_component = s * device_column``, so ``device_column = s * vehicle_component`` for
    both the accelerometer and the gyro (proper rotations move both the same way).
    """
    df = pd.read_csv(log_path, comment="#")
    out = df.copy()
    vehicle_col = {"lateral": "x", "longitudinal": "y", "vertical": "z"}  # default mounting
    for kind, suffix in (("acc", "_g"), ("gyro", "_rps")):
        for direction, spec in axes.items():
            s = 1.0 if spec[0] == "+" else -1.0
            out[f"{kind}_{spec[1]}{suffix}"] = s * df[f"{kind}_{vehicle_col[direction]}{suffix}"]
    buf = io.StringIO()
    out.to_csv(buf, index=False, float_format="%.9g", na_rep="")
    return buf.getvalue().encode()


DIP_AT_M, KINK_AT_M = 300.0, 450.0
SIM_DEFECTS = [
    {"type": "dip", "at_m": DIP_AT_M, "depth_mm": 12.0, "length_m": 12.0},
    {"type": "kink", "at_m": KINK_AT_M, "amplitude_mm": 10.0, "length_m": 12.0},
]


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("conventions")


def _simulate(sim_dir, name, **kw):
    kw.setdefault("seed", 3)
    kw.setdefault("speed_kmh", 90.0)
    return simulate_run(sim_dir / f"{name}.csv", length_m=700.0, fra_class=6, defects=SIM_DEFECTS, **kw)


@pytest.fixture(scope="module")
def default_run(sim_dir):
    run = _simulate(sim_dir, "default")
    meta = read_sidecar(run["log"])
    return run, meta, analyze_run(run["log"], meta).profile


@pytest.fixture(scope="module")
def sim_truth(default_run):
    """Band-limited truth extremes (dip, kink) under the sensor from the simulator's truth file."""
    truth = pd.read_csv(default_run[0]["truth"], comment="#")
    return (_extreme(truth, "vertical_bandpassed_mm", DIP_AT_M)[1], _extreme(truth, "lateral_bandpassed_mm", KINK_AT_M)[1])


#: Simulated runs (seed 3, 90 km/h, class 6): measured 2026-12-17 dip -11.02 mm at 299.75 m, kink
#: +8.43 mm at 449.25 m, against -11.38 / +8.74 mm band-limited truth at 300.0 / 449.75 m
#: (ratios 0.968 / 0.964); every mounting, convention and tilt below gives the same to 1e-4.
SIM_TOL_M = (0.5, 1.0)
SIM_MIN_RATIO = (0.92, 0.92)
#: Relative RMS difference of two analyses of the same motion written another way (convention,
#: mounting): measured 0 (conventions) and <= 2.9e-7 (mountings: the CSV's 9 significant digits).
SAME_MOTION_REL = 1e-5
#: ... and of a tilted device against the level one: measured <= 1.1e-4.
TILT_REL = 5e-4


def _assert_defect_signs(profile, dip_at_m=DIP_AT_M, kink_at_m=KINK_AT_M, tol_m=(1.0, 1.0), truth_mm=None,
                         min_ratio=None):
    """Sign and position of the dip and the kink extremes, and (``truth_mm``) their size.

    ``tol_m`` is (dip, kink) in m; ``truth_mm`` the band-limited truth's extreme (dip, kink) and
    ``min_ratio`` the smallest estimate / truth ratio accepted for each (at most 1.05).
    """
    d_at, d_val = _extreme(profile, "vertical_mm", dip_at_m)
    k_at, k_val = _extreme(profile, "lateral_mm", kink_at_m)
    record("defect extremes", {"d_at": d_at, "d_val": d_val, "k_at": k_at, "k_val": k_val,
                               "d_ratio": d_val / truth_mm[0] if truth_mm else None,
                               "k_ratio": k_val / truth_mm[1] if truth_mm else None}, {})
    assert d_val < 0, f"vertical dip came out {d_val:+.2f} mm (rail lower must be negative)"
    assert abs(d_at - dip_at_m) <= tol_m[0], f"dip found at {d_at} m, expected {dip_at_m} +- {tol_m[0]} m"
    assert k_val > 0, f"lateral kink to the right came out {k_val:+.2f} mm (must be positive)"
    assert abs(k_at - kink_at_m) <= tol_m[1], f"kink found at {k_at} m, expected {kink_at_m} +- {tol_m[1]} m"
    if truth_mm is not None:
        for name, val, true_val, lo in (("dip", d_val, truth_mm[0], min_ratio[0]), ("kink", k_val, truth_mm[1], min_ratio[1])):
            assert lo <= val / true_val <= 1.05, f"{name}: {val:+.2f} mm against {true_val:+.2f} mm band-limited truth"
    return d_val, k_val


def _bandpassed_bump_extreme(centre_m, length_m, size_mm):
    """Extreme of a raised cosine after the spec's band-pass (what a perfect analyser reports)."""
    x = np.arange(0.0, 2.0 * centre_m, 0.25)
    bp = bandpass_distance(_cosine_bump(x, centre_m, length_m, size_mm), 0.25)
    return float(bp[np.argmax(np.abs(bp))])


#: Hand-built log: measured 2026-12-17 (both conventions): dip -7.63 mm at 299.5 m, kink +4.63 mm
#: at 449.0 m, against -9.17 / +6.11 mm band-limited truth (ratios 0.832 / 0.757: the rigidly
#: following body of the hand-built log is not the suspended model the filter inverts).
HAND_BUILT_TOL_M = (0.75, 1.0)
HAND_BUILT_MIN_RATIO = (0.80, 0.73)


# ----------------------------------------------------------------------------------------------
# hand-built logs (spec only)
@pytest.mark.parametrize("convention", ["ios", "android"])
def test_hand_built_log_dip_negative_kink_positive(convention):
    log, meta = _hand_built_log(convention=convention)
    profile = analyze_run(log, meta).profile
    truth = (_bandpassed_bump_extreme(300.0, 24.0, -15.0), _bandpassed_bump_extreme(450.0, 24.0, 10.0))
    _assert_defect_signs(profile, 300.0, 450.0, HAND_BUILT_TOL_M, truth, HAND_BUILT_MIN_RATIO)


def test_hand_built_log_convention_inferred_from_gravity():
    """Without ``sensor.acc_convention`` the sign of gravity decides (spec section 2)."""
    results = {}
    for convention in ("ios", "android"):
        log, meta = _hand_built_log(convention=convention)
        del meta["sensor"]["acc_convention"]
        results[convention] = analyze_run(log, meta).profile
        _assert_defect_signs(results[convention], 300.0, 450.0, HAND_BUILT_TOL_M)
    for ch in ("vertical_mm", "lateral_mm"):
        assert _relative_difference(results["ios"], results["android"], ch) < SAME_MOTION_REL  # measured 0


# ----------------------------------------------------------------------------------------------
# simulated logs
def test_default_mounting_signs_and_positions(default_run, sim_truth):
    _, _, profile = default_run
    _assert_defect_signs(profile, DIP_AT_M, KINK_AT_M, SIM_TOL_M, sim_truth, SIM_MIN_RATIO)


def test_ios_and_android_same_motion(sim_dir, default_run):
    """Android of the same motion: simulator's Android log, and the iOS log with its acc negated."""
    run, meta, profile = default_run
    android = _simulate(sim_dir, "android", acc_convention="android")
    p_android = analyze_run(android["log"], read_sidecar(android["log"])).profile
    _assert_defect_signs(p_android, DIP_AT_M, KINK_AT_M, SIM_TOL_M)
    df = pd.read_csv(run["log"], comment="#")
    for c in ("acc_x_g", "acc_y_g", "acc_z_g"):
        df[c] = -df[c]
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format="%.9g", na_rep="")
    meta2 = dict(meta, sensor=dict(meta["sensor"], acc_convention="android"))
    p_negated = analyze_run(buf.getvalue().encode(), meta2).profile
    for ch in ("vertical_mm", "lateral_mm"):
        # Same motion and same noise realisation: any difference beyond rounding is a convention bug.
        assert _relative_difference(profile, p_android, ch) < SAME_MOTION_REL, ch
        assert _relative_difference(profile, p_negated, ch) < SAME_MOTION_REL, ch


@pytest.mark.parametrize(
    "axes",
    [
        {"lateral": "+x", "longitudinal": "-z", "vertical": "+y"},  # phone standing in a holder, screen backwards
        {"lateral": "-x", "longitudinal": "-y", "vertical": "+z"},  # flat, rotated 180 deg about vertical
        {"lateral": "+y", "longitudinal": "-x", "vertical": "+z"},  # flat, rotated 90 deg (top edge to the left)
        {"lateral": "-z", "longitudinal": "+y", "vertical": "+x"},  # on its long edge against a side wall
    ],
)
def test_other_mountings_via_sensor_axes(default_run, axes):
    run, meta, profile = default_run
    log = _remount(run["log"], axes)
    meta2 = dict(meta, sensor=dict(meta["sensor"], axes=axes))
    remounted = analyze_run(log, meta2).profile
    _assert_defect_signs(remounted, DIP_AT_M, KINK_AT_M, SIM_TOL_M)
    for ch in ("vertical_mm", "lateral_mm"):
        assert _relative_difference(profile, remounted, ch) < SAME_MOTION_REL, ch


def test_other_mounting_with_convention_inferred(default_run):
    """Standing phone, Android, no declared convention: gravity along device +y must decide."""
    run, meta, profile = default_run
    axes = {"lateral": "+x", "longitudinal": "-z", "vertical": "+y"}
    df = pd.read_csv(io.BytesIO(_remount(run["log"], axes)))
    for c in ("acc_x_g", "acc_y_g", "acc_z_g"):
        df[c] = -df[c]
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format="%.9g", na_rep="")
    sensor = {k: v for k, v in meta["sensor"].items() if k != "acc_convention"}
    sensor["axes"] = axes
    p = analyze_run(buf.getvalue().encode(), dict(meta, sensor=sensor)).profile
    _assert_defect_signs(p, DIP_AT_M, KINK_AT_M, SIM_TOL_M)
    for ch in ("vertical_mm", "lateral_mm"):
        assert _relative_difference(profile, p, ch) < SAME_MOTION_REL, ch


@pytest.mark.parametrize("tilt_deg", [(3.0, -2.0), (-4.0, 5.0)])
def test_tilted_mounting(sim_dir, default_run, tilt_deg):
    """A few degrees of tilt: uncorrected, 5 deg would leak sin(5 deg) = 9 % of the other plane's
    acceleration and of gravity; corrected, the result matches the level device's (measured to
    1.1e-4)."""
    _, _, profile = default_run
    run = _simulate(sim_dir, f"tilt_{tilt_deg[0]}_{tilt_deg[1]}", tilt_deg=tilt_deg)
    tilted = analyze_run(run["log"], read_sidecar(run["log"])).profile
    _assert_defect_signs(tilted, DIP_AT_M, KINK_AT_M, SIM_TOL_M)
    for ch in ("vertical_mm", "lateral_mm"):
        assert _relative_difference(profile, tilted, ch) < TILT_REL, ch


# ----------------------------------------------------------------------------------------------
# up and down runs on a line
LINE_DIP = (1600.0, 1616.0, 12.0)  # start_m, end_m, depth mm (straight track between two curves)
LINE_KINK = (1900.0, 1916.0, 10.0)  # + = right looking towards increasing chainage


@pytest.fixture(scope="module")
def line_runs(tmp_path_factory):
    from trackscope.track.line import load_line
    from trackscope.simulate.defects import Defect
    from trackscope.simulate.line_run import simulate_line_run

    from pathlib import Path

    line_path = Path(__file__).resolve().parents[1] / "sample_runs" / "DEMO_line.json"
    line = load_line(line_path)
    d = tmp_path_factory.mktemp("line_conventions")
    defects = [Defect("dip", LINE_DIP[0], LINE_DIP[1], -LINE_DIP[2]), Defect("kink", LINE_KINK[0], LINE_KINK[1], LINE_KINK[2])]
    out = {}
    for direction, a, b in (("up", "S1", "S2"), ("down", "S2", "S1")):
        run = simulate_line_run(d / f"{direction}.csv.gz", line, direction=direction, from_station=a, to_station=b,
                                seed=11, defects=defects, fra_class=6, stops=False)
        meta = read_sidecar(run["log"])
        out[direction] = analyze_run(run["log"], meta, line=line).profile
        out[f"{direction}_input"] = (run["log"], meta, line)
        # band-limited true track, up frame, on the chainage grid
        true = pd.read_csv(run["profile"])
        grid = np.arange(true["chainage_m"].iloc[0], true["chainage_m"].iloc[-1], 0.25)
        bp = {c: bandpass_distance(np.interp(grid, true["chainage_m"], true[c]), 0.25) for c in ("vertical_mm", "lateral_mm")}
        truth = pd.DataFrame({"distance_m": grid, **bp})
        out[f"{direction}_truth"] = (_extreme(truth, "vertical_mm", 0.5 * (LINE_DIP[0] + LINE_DIP[1]))[1],
                                     _extreme(truth, "lateral_mm", 0.5 * (LINE_KINK[0] + LINE_KINK[1]))[1])
    return out


#: DEMO line runs (seed 11): measured 2026-12-17 dip -9.31 / -9.34 mm (up / down) at 1607.75 /
#: 1607.5 m (centre 1608 m), kink +6.58 / +6.57 mm at 1908.25 m (centre 1908 m); estimate / band-
#: limited truth 0.974 / 0.977 (dip), 0.971 / 0.969 (kink).
LINE_TOL_M = (0.75, 0.5)
LINE_MIN_RATIO = (0.92, 0.92)


@pytest.mark.slow
@pytest.mark.parametrize("direction", ["up", "down"])
def test_line_run_signs_in_up_frame(line_runs, direction):
    """Dip negative at its chainage in both directions; the kink, stored in the line's up frame
    (docs/lines-references-curves.md: lateral + = right looking towards increasing chainage),
    positive in both directions."""
    profile = line_runs[direction]
    dip_c = 0.5 * (LINE_DIP[0] + LINE_DIP[1])
    kink_c = 0.5 * (LINE_KINK[0] + LINE_KINK[1])
    _assert_defect_signs(profile, dip_c, kink_c, LINE_TOL_M, line_runs[f"{direction}_truth"], LINE_MIN_RATIO)


@pytest.mark.slow
def test_down_run_without_declared_direction(line_runs):
    """``direction``, ``from_station`` and ``to_station`` are optional (spec section 2): the analyser
    must find the direction itself and give the same up-frame signs."""
    log, meta, line = line_runs["down_input"]
    meta = {k: v for k, v in meta.items() if k not in ("direction", "from_station", "to_station")}
    profile = analyze_run(log, meta, line=line).profile
    _assert_defect_signs(profile, 0.5 * (LINE_DIP[0] + LINE_DIP[1]), 0.5 * (LINE_KINK[0] + LINE_KINK[1]), LINE_TOL_M,
                         line_runs["down_truth"], LINE_MIN_RATIO)
    pd.testing.assert_frame_equal(profile, line_runs["down"])  # the direction found is the declared one


@pytest.mark.slow
def test_line_run_up_and_down_agree(line_runs):
    """The same track seen up and down agrees on chainage (both in the up frame)."""
    up, down = line_runs["up"], line_runs["down"]
    for ch in ("vertical_mm", "lateral_mm"):
        m = up.merge(down, on="distance_m", suffixes=("_u", "_d"))
        m = m[(m["distance_m"] > 1400) & (m["distance_m"] < 2200)]  # straight stretch
        a, b = m[f"{ch}_u"].to_numpy(), m[f"{ch}_d"].to_numpy()
        ok = np.isfinite(a) & np.isfinite(b)
        corr = float(np.corrcoef(a[ok], b[ok])[0, 1])
        record(f"up/down correlation {ch}", {"cc": corr, "n": int(ok.sum())}, {})
        assert ok.sum() > 3000
        # measured 0.9950 (vertical), 0.9949 (lateral)
        assert corr > 0.992, f"{ch}: up/down correlation {corr:.4f} on the straight 1400-2200 m"


@pytest.mark.slow
def test_sensor_x_m_means_the_same_point_on_the_bogie(tmp_path):
    """Spec section 2: ``x_m`` is forward of the car-body centre whatever ``on`` says, so the GNSS
    antenna (the phone) is at the same place and the run must land on the same chainage."""
    import copy
    from pathlib import Path

    from trackscope.track.line import load_line
    from trackscope.simulate.line_run import simulate_line_run

    line = load_line(Path(__file__).resolve().parents[1] / "sample_runs" / "DEMO_line.json")
    run = simulate_line_run(tmp_path / "lever.csv.gz", line, direction="up", from_station="S1", to_station="S2",
                            seed=5, fra_class=6, stops=False)
    meta = read_sidecar(run["log"])
    first = {}
    for on in ("car_body", "front_bogie"):
        m = copy.deepcopy(meta)
        m["sensor"]["on"] = on
        p = analyze_run(run["log"], m, line=line).profile
        ok = np.isfinite(p["vertical_mm"].to_numpy())
        first[on] = (float(p["distance_m"][ok].iloc[0]), float(p["distance_m"][ok].iloc[-1]))
    record("bogie vs car-body placement", {"first": first}, {})
    for k in (0, 1):
        # measured: the same first and last chainage (37.75 / 3212.75 m); a lever read from the
        # bogie centre would move them by l_c = 7.2 m
        assert abs(first["front_bogie"][k] - first["car_body"][k]) <= 0.25, first
