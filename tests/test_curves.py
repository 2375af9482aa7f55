"""Quasi-static curving: forward model physics and its removal (design geometry / measured)."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from trackscope.estimation.estimator import estimate_channel
from trackscope.estimation.params import load_vehicle
from trackscope.ingest.curves import detect_curves, remove_curving
from trackscope.ingest.placement import place_run
from trackscope.ingest.prepare import prepare_run
from trackscope.simulate.line_run import simulate_line_run
from trackscope.track.curving import CurvingVehicle, quasi_static_curving
from trackscope.track.earth import G0_MPS2, local_to_latlon
from trackscope.track.filters import bandpass_distance, resample_to_grid
from trackscope.track.line import Curve, Line, Station, integrate_shape
from trackscope.track.stats import rmse


def _line():
    curves = [Curve(700, 1500, 500, 80, 80, 85), Curve(2200, 2900, -700, 70, 70, 60)]
    proto = Line("C", "Curves", [Station("A", "A", 0.0), Station("B", "B", 3600.0)], curves=curves, max_speed_kmh=85)
    cg = np.arange(0, 3601, 1.0)
    e, n, _ = integrate_shape(proto.curvature_at(cg), 1.0, heading0_rad=2.0)
    lat, lon = local_to_latlon(e, n, 34.5, 135.5)
    return Line("C", "Curves", [Station("A", "A", 0.0, float(lat[0]), float(lon[0])),
                                Station("B", "B", 3600.0, float(lat[-1]), float(lon[-1]))],
                curves=curves, max_speed_kmh=85)


def test_quasi_static_model_in_the_circular_part():
    line = Line("Q", "Q", [Station("A", "A", 0, 35, 139), Station("B", "B", 2000, 35.01, 139.01)],
                curves=[Curve(200, 1800, 400, 100, 100, 100)])
    t = np.arange(0, 75, 0.01)
    v = np.full_like(t, 20.0)
    c = 300 + v * t
    s = 0.2
    q = quasi_static_curving(t, c, v, line, "up", sensor_x_m=0.0, vehicle=CurvingVehicle(half_base_m=0.0),
                             roll_coefficient=s)
    i = np.searchsorted(c, 1000)
    phi_c = math.asin(0.1 / line.rail_centre_distance_m)
    a_nc = 400 / 400 * math.cos(phi_c) - G0_MPS2 * math.sin(phi_c)
    phi = phi_c - s * a_nc / G0_MPS2
    assert q["yaw_rate_rps"][i] == pytest.approx(20 / 400 * math.cos(phi))
    assert q["acc_lateral_mps2"][i] == pytest.approx(1.0 * math.cos(phi) - G0_MPS2 * math.sin(phi))
    assert q["acc_lateral_mps2"][i] == pytest.approx((1 + s) * a_nc, rel=0.02)  # small-angle form
    assert q["pitch_rate_rps"][i] == pytest.approx(20 / 400 * math.sin(phi))
    assert q["roll_rate_rps"][i] == pytest.approx(0.0, abs=1e-9)
    # in the transition the body rolls at v * dφ/ds and the down direction mirrors everything
    j = np.searchsorted(c, 1750)  # exit transition: the cant (and the roll) run out
    dphi_ds = -(phi_c - s * (0.0 - 0.0)) / 100.0  # order of magnitude: cant angle over the ramp
    assert q["roll_rate_rps"][j] < 0.5 * 20 * dphi_ds
    qd = quasi_static_curving(t, 2000 - (c - 0), v, line, "down", vehicle=CurvingVehicle(half_base_m=0.0),
                              roll_coefficient=s)
    k = np.searchsorted(-(2000 - c), -1000)
    assert qd["yaw_rate_rps"][k] == pytest.approx(-q["yaw_rate_rps"][i], rel=1e-6)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    line = _line()
    out = {}
    d = tmp_path_factory.mktemp("curves")
    for curving in (True, False):
        sim = simulate_line_run(d / f"run_{curving}.csv.gz", line, direction="down", seed=21, tilt_deg=(2.0, -1.5),
                                curving=curving, roll_coefficient=0.3)
        meta = json.loads(sim["metadata"].read_text())
        out[curving] = (prepare_run(sim["log"], meta).pieces[0], sim)
    return line, out


def _bandpassed(piece, x):
    _, vals = resample_to_grid(piece.distance_m, x, 0.25)
    return bandpass_distance(vals, 0.25)


def test_removal_restores_the_straight_track_signals(runs):
    line, out = runs
    pc, sim = out[True]
    p0, _ = out[False]
    veh = load_vehicle("narrow-gauge-local")
    pl = place_run(pc.t_s, pc.distance_m, pc.lat_deg, pc.lon_deg, pc.gyro_rps[:, 2], pc.speed_mps, line, "down",
                   sensor_x_m=veh.half_car_body_base_m, half_base_m=veh.half_car_body_base_m,
                   distance_sigma_m=pc.distance_sigma_m)
    lat, yaw, info = remove_curving(pc.acc_mps2[:, 0], pc.gyro_rps[:, 2], pc.gyro_rps[:, 0], pc.speed_mps,
                                    chainage_m=pl.chainage_m, line=line, direction="down", vehicle=veh,
                                    fs_hz=pc.fs_hz, t_s=pc.t_s, acc_vertical_mps2=pc.acc_mps2[:, 2],
                                    pitch_rate_rps=pc.gyro_rps[:, 1])
    assert info["mode"] == "design"
    assert info["roll_coefficient"] == pytest.approx(0.3, abs=0.02)  # measured 0.302
    assert info["max_quasi_static_lateral_mps2"] > 0.3
    # in-band error left / curving signal, and left / straight-track signal; measured 2026-12-17:
    # lateral acc 0.101 / 0.0033, yaw 0.026 / 0.0019, vertical acc 0.051 / 8e-5, pitch 0.074 / 5.2e-4
    for corrected, raw, clean, max_left, max_signal in (
            (lat, pc.acc_mps2[:, 0], p0.acc_mps2[:, 0], 0.13, 0.005),
            (yaw, pc.gyro_rps[:, 2], p0.gyro_rps[:, 2], 0.05, 0.003),
            (info["acc_vertical_mps2"], pc.acc_mps2[:, 2], p0.acc_mps2[:, 2], 0.08, 0.0005),
            (info["pitch_rate_rps"], pc.gyro_rps[:, 1], p0.gyro_rps[:, 1], 0.10, 0.001)):
        ref = _bandpassed(pc, clean)
        before = _bandpassed(pc, raw - clean)
        after = _bandpassed(pc, corrected - clean)
        assert np.nanstd(after) < max_left * np.nanstd(before)
        assert np.nanstd(after) < max_signal * np.nanstd(ref)
    # without the line, the curves are recovered from the yaw rate itself
    lat_m, yaw_m, info_m = remove_curving(pc.acc_mps2[:, 0], pc.gyro_rps[:, 2], None, pc.speed_mps, vehicle=veh,
                                          fs_hz=pc.fs_hz, t_s=pc.t_s)
    assert info_m["mode"] == "measured" and info_m["n_curves"] == 2
    radii = sorted(abs(c["radius_m"]) for c in info_m["curves"])
    assert radii == [pytest.approx(500, abs=3.0), pytest.approx(700, abs=3.0)]  # measured 500.6, 701.0 m
    # down run: the first curve met (chainage 2200-2900, R = -700, left-hand looking up) turns right
    assert info_m["curves"][0]["radius_m"] > 0
    before = np.nanstd(_bandpassed(pc, pc.gyro_rps[:, 2] - p0.gyro_rps[:, 2]))
    assert np.nanstd(_bandpassed(pc, yaw_m - p0.gyro_rps[:, 2])) < 0.45 * before  # measured 0.41


def test_lateral_estimates_in_curves_as_good_as_on_straight_track(runs):
    line, out = runs
    pc, sim = out[True]
    p0, _ = out[False]
    veh = load_vehicle("narrow-gauge-local")
    truth = pd.read_csv(sim["truth"])
    prof = pd.read_csv(sim["profile"])
    chain = np.interp(pc.t_s, truth["time_s"], truth["chainage_m"])

    def curve_rmse(acc, rate, piece):
        est = estimate_channel("lateral", piece.t_s, acc, rate, piece.speed_mps, piece.distance_m, veh)
        d = np.asarray(est.distance_m)
        c = np.interp(d, piece.distance_m, chain)
        true_mm = bandpass_distance(-np.interp(c, prof["chainage_m"], prof["lateral_mm"]), 0.25)  # down: flip
        in_curve = np.abs(line.curvature_at(c)) > 0
        ok = in_curve & np.isfinite(est.profile_mm) & np.isfinite(true_mm)
        return rmse(true_mm[ok], np.asarray(est.profile_mm)[ok])

    straight_track = curve_rmse(p0.acc_mps2[:, 0], p0.gyro_rps[:, 2], p0)  # same track, no curving response
    uncorrected = curve_rmse(pc.acc_mps2[:, 0], pc.gyro_rps[:, 2], pc)
    lat, yaw, _ = remove_curving(pc.acc_mps2[:, 0], pc.gyro_rps[:, 2], None, pc.speed_mps, chainage_m=chain,
                                 line=line, direction="down", vehicle=veh, fs_hz=pc.fs_hz, t_s=pc.t_s)
    corrected = curve_rmse(lat, yaw, pc)
    # measured 2026-12-17: straight 0.176 mm, uncorrected 0.561 mm (3.19x), corrected 0.175 mm (0.994x)
    assert uncorrected > 2.9 * straight_track
    assert corrected < 1.03 * straight_track


def test_detect_curves_on_a_clean_record():
    g = np.arange(0, 3000, 0.5)
    line = _line()
    k = line.curvature_at(g)
    found = detect_curves(g, k)
    assert len(found) == 2
    a, b, c, e, kap = found[0]
    assert a == pytest.approx(700, abs=3) and b == pytest.approx(780, abs=3)
    assert c == pytest.approx(1420, abs=3) and e == pytest.approx(1500, abs=3)
    assert kap == pytest.approx(1 / 500, rel=0.01)


# ----------------------------------------------------------------------------------------------
# curves cut by the start or the end of an unreferenced run (no line)
def _cut_curve_weight(s_m, at):
    """Trapezoid weight of an R 600 m curve cut by the run start (full for the first 200 m, then a
    60 m exit ramp) or its mirror image cut by the run end."""
    u = s_m if at == "start" else s_m[-1] - s_m
    return np.clip(1.0 - (u - 200.0) / 60.0, 0.0, 1.0)


@pytest.mark.parametrize("at", ["start", "end"])
def test_detect_curves_keeps_a_curve_cut_by_the_record_full_at_its_end(at):
    g = np.arange(0.0, 1000.0, 0.5)
    found = detect_curves(g, _cut_curve_weight(g, at) / 600.0)
    assert len(found) == 1
    a, b, c, e, kap = found[0]
    assert kap == pytest.approx(1 / 600, rel=0.01)
    # full curvature at the cut end (before the fix: a ramp forced into the first / last metre,
    # i.e. zero curvature at the first / last sample)
    edge = g[0] if at == "start" else g[-1]
    weight = np.clip(min((edge - a) / max(b - a, 1e-9), (e - edge) / max(e - c, 1e-9)), 0.0, 1.0)
    assert weight == pytest.approx(1.0, abs=0.01)
    if at == "start":
        assert c == pytest.approx(200.0, abs=3) and e == pytest.approx(260.0, abs=3)
    else:
        assert a == pytest.approx(g[-1] - 260.0, abs=3) and b == pytest.approx(g[-1] - 200.0, abs=3)


def test_detect_curves_finds_a_ramp_cut_by_the_record_start():
    """The record starts 30 m into a 60 m entry ramp: half the curvature at the first sample."""
    g = np.arange(0.0, 1000.0, 0.5)
    s = g + 30.0
    found = detect_curves(g, np.clip(np.minimum(s / 60.0, (400.0 - s) / 60.0), 0.0, 1.0) / 600.0)
    assert len(found) == 1
    a, b, c, e, kap = found[0]
    assert a == pytest.approx(-30.0, abs=2) and b == pytest.approx(30.0, abs=2)
    assert e == pytest.approx(370.0, abs=3) and kap == pytest.approx(1 / 600, rel=0.01)


@pytest.fixture(scope="module")
def cut_runs(tmp_path_factory):
    """Prepared pieces of the same simulated track and noise (seed 1, 1 km at 90 km/h) on
    straight track and with an R 600 m curve cut by the run start / end (no cant), and the
    curving lateral acceleration that was added."""
    import math

    from trackscope.ingest.metadata import read_sidecar
    from trackscope.simulate.run import simulate_run

    d = tmp_path_factory.mktemp("cut")
    v, fs = 25.0, 100.0
    n = int(math.ceil(1000.0 / v * fs - 1e-9)) + 1
    s = np.arange(n) / fs * v
    out = {}
    for at in (None, "start", "end"):
        extras = None
        if at is not None:
            w = _cut_curve_weight(s, at)
            extras = {"extra_yaw_rate_rps": v * w / 600.0, "extra_lateral_acc_mps2": v * v * w / 600.0}
        run = simulate_run(d / f"run_{at}.csv", length_m=1000.0, speed_kmh=90.0, fs_hz=fs, seed=1, extras=extras)
        out[at] = (prepare_run(run["log"], read_sidecar(run["log"])).pieces[0], extras)
    return out


@pytest.mark.parametrize("at", ["start", "end"])
def test_removal_without_a_line_of_a_curve_cut_by_the_run_start_or_end(cut_runs, at):
    """As good as a curve in mid-run: the in-band (spec band) error left by the removal is a few
    per cent of the straight-track signal, with no spike where the run cuts the curve. Before the
    fix the fit forced an entry (exit) ramp into the first (last) metre, and the x·ṙ and roll of
    that curvature step left a 1 m/s² / 0.04 rad/s spike: in-band error 23 % / 67 % (start),
    13 % / 37 % (end) of the signal."""
    veh = load_vehicle("narrow-gauge-local")
    p0, _ = cut_runs[None]
    pc, extras = cut_runs[at]
    # The added signals are v²κ and vκ at the sensor, without a lever-arm term: sensor at x = 0.
    lat, yaw, info = remove_curving(pc.acc_mps2[:, 0], pc.gyro_rps[:, 2], pc.gyro_rps[:, 0], pc.speed_mps,
                                    vehicle=veh, fs_hz=pc.fs_hz, t_s=pc.t_s, sensor_x_m=0.0)
    assert info["mode"] == "measured" and info["n_curves"] == 1
    assert info["curves"][0]["radius_m"] == pytest.approx(600.0, rel=0.01)  # measured 598.2 / 601.5 m
    # No stop, no quiet stretch: the tilt comes from the whole-run mean, which includes the
    # curve's lateral acceleration; the fit finds that offset instead of a cant (measured within
    # 0.0007 / 0.0033 m/s^2 of it).
    assert info["lateral_offset_mps2"] == pytest.approx(-np.mean(extras["extra_lateral_acc_mps2"]), abs=0.006)
    # in-band error / signal and spike, measured (start / end): lateral acc 0.033 / 0.030 and
    # 0.073 / 0.030 m/s^2; yaw 0.038 / 0.024 and 0.0029 / 0.0005 rad/s
    for corrected, clean, spike in ((lat, p0.acc_mps2[:, 0], 0.09), (yaw, p0.gyro_rps[:, 2], 0.0035)):
        err = corrected - clean
        assert np.nanstd(_bandpassed(pc, err)) < 0.05 * np.nanstd(_bandpassed(pc, clean))
        assert np.max(np.abs(err - np.median(err))) < spike
