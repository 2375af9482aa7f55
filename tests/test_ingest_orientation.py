"""Orientation: axes validation, conventions, tilt from gravity, vehicle-axis signs."""

from __future__ import annotations

import numpy as np
import pytest

from trackscope.ingest.orientation import (
    MIN_YAW_OFFSET_DEG,
    MIN_YAW_SNR,
    axes_matrix,
    estimate_orientation,
    estimate_yaw_offset,
    to_vehicle_axes,
)
from trackscope.ingest.reader import LogError
from trackscope.track.earth import G0_MPS2

FLAT = {"lateral": "+x", "longitudinal": "+y", "vertical": "+z"}
STANDING = {"lateral": "+x", "longitudinal": "-z", "vertical": "+y"}


def _still(n=1000, reading=(0.0, 0.0, -1.0), seed=0):
    rng = np.random.default_rng(seed)
    acc = np.tile(np.asarray(reading, float), (n, 1)) + rng.normal(0, 0.001, (n, 3))
    gyro = rng.normal(0, 0.001, (n, 3))
    return acc, gyro


@pytest.mark.parametrize("axes,message", [
    ({"lateral": "+x", "longitudinal": "+y", "vertical": "+y"}, "device axis y is used twice"),
    ({"lateral": "+y", "longitudinal": "+x", "vertical": "+z"}, "mirror image"),
    ({"lateral": "+x", "longitudinal": "+y", "vertical": "+w"}, "is not one of"),
    ({"lateral": "+x", "longitudinal": "+y", "up": "+z"}, "unknown direction 'up'"),
    ("x,y,z", "must be an object"),
])
def test_bad_axes_are_clear_errors(axes, message):
    with pytest.raises(LogError, match=message):
        axes_matrix(axes)


def test_axes_matrices_are_proper_rotations():
    for axes in (FLAT, STANDING, {"lateral": "-y", "longitudinal": "+x", "vertical": "z"},
                 {"lateral": "-x", "longitudinal": "-y", "vertical": "+z"}):
        m = axes_matrix(axes)
        assert np.allclose(m @ m.T, np.eye(3)) and np.isclose(np.linalg.det(m), 1.0)
    assert np.array_equal(axes_matrix(None), np.eye(3))


@pytest.mark.parametrize("reading,expected", [((0, 0, -1), "ios"), ((0, 0, 1), "android")])
def test_convention_inferred_from_gravity_sign(reading, expected):
    acc, gyro = _still(reading=reading)
    o = estimate_orientation(acc, gyro, 100.0, None, np.zeros(len(acc)))
    assert o.convention == expected and o.convention_inferred
    a, _ = to_vehicle_axes(acc, gyro, o)
    assert np.allclose(a.mean(axis=0), 0.0, atol=0.01)


def test_declared_convention_contradicting_data():
    acc, gyro = _still(reading=(0, 0, 1))
    with pytest.raises(LogError, match="contradicts the data"):
        estimate_orientation(acc, gyro, 100.0, {"acc_convention": "ios"})


def test_ios_flat_signs_follow_the_spec():
    # iOS flat: upward acceleration makes acc_z more negative, rightward makes acc_x more negative.
    acc, gyro = _still(n=2000)
    o = estimate_orientation(acc, gyro, 100.0, None, np.zeros(len(acc)))
    probe = np.array([[-0.1, 0.0, -1.0], [0.0, 0.0, -1.2]])
    a, _ = to_vehicle_axes(probe, np.zeros((2, 3)), o)
    assert a[0, 0] == pytest.approx(0.1 * G0_MPS2, abs=0.02)  # lateral right +
    assert a[1, 2] == pytest.approx(0.2 * G0_MPS2, abs=0.02)  # vertical up +


@pytest.mark.parametrize("axes,rates,expected", [
    # default mounting: nose-up pitch -> +gyro_x; turning right -> -gyro_z; right side down -> +gyro_y
    (FLAT, [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]),
    (FLAT, [0.0, 0.0, -0.1], [0.0, 0.0, 0.1]),
    (FLAT, [0.0, 0.1, 0.0], [0.1, 0.0, 0.0]),
    # standing phone (y up, z backward): turning right -> -gyro_y; right side down -> -gyro_z
    (STANDING, [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]),
    (STANDING, [0.0, -0.1, 0.0], [0.0, 0.0, 0.1]),
    (STANDING, [0.0, 0.0, -0.1], [0.1, 0.0, 0.0]),
])
def test_rate_signs(axes, rates, expected):
    up = axes_matrix(axes)[2]  # device components of the vehicle vertical
    acc, gyro = _still(reading=-up)  # iOS at rest reads -up
    o = estimate_orientation(acc, gyro, 100.0, {"axes": axes}, np.zeros(len(acc)))
    _, w = to_vehicle_axes(acc[:1], np.asarray([rates], float), o)
    np.testing.assert_allclose(w[0], expected, atol=2e-3)  # roll, pitch, yaw


def _tilted(roll_deg, pitch_deg, n, convention="ios"):
    r, p = np.radians(roll_deg), np.radians(pitch_deg)
    rp = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rr = np.array([[np.cos(r), 0, np.sin(r)], [0, 1, 0], [-np.sin(r), 0, np.cos(r)]])
    dev_in_veh = rp @ rr
    return dev_in_veh, (-1.0 if convention == "ios" else 1.0)


@pytest.mark.parametrize("roll,pitch", [(2.0, -3.0), (-5.0, 1.5), (0.0, 8.0)])
def test_tilt_recovered_from_stopped_period(roll, pitch):
    rng = np.random.default_rng(3)
    fs, n = 100.0, 6000
    dev_in_veh, sign = _tilted(roll, pitch, n)
    # Kinematic vehicle acceleration: stopped first 10 s, then running with vibration and braking.
    a = np.zeros((n, 3))
    a[1000:, :] = rng.normal(0, 0.3, (n - 1000, 3))
    a[1000:, 1] += -0.5
    f_veh = (a + [0, 0, G0_MPS2]) / G0_MPS2
    acc = sign * f_veh @ dev_in_veh
    speed = np.where(np.arange(n) < 1000, 0.0, 10.0)
    o = estimate_orientation(acc, np.zeros((n, 3)), fs, None, speed)
    assert o.method == "stopped" and o.n_reference == 1000
    assert o.tilt_roll_deg == pytest.approx(roll, abs=0.05)
    assert o.tilt_pitch_deg == pytest.approx(pitch, abs=0.05)
    back, _ = to_vehicle_axes(acc, np.zeros((n, 3)), o)
    np.testing.assert_allclose(back, a, atol=2e-3)
    # The braking (longitudinal -0.5) does not bias the tilt, unlike the whole-run mean.
    o_mean = estimate_orientation(acc[1000:], np.zeros((n - 1000, 3)), fs, None, None)
    assert o_mean.method == "mean"
    assert abs(o_mean.tilt_pitch_deg - pitch) > 2.0
    assert any("whole-run mean" in w for w in o_mean.warnings)


def test_quiet_period_used_without_speed():
    rng = np.random.default_rng(4)
    n = 5000
    dev_in_veh, sign = _tilted(3.0, 2.0, n)
    a = rng.normal(0, 0.4, (n, 3))
    a[:400] = rng.normal(0, 0.005, (400, 3))  # 4 s quiet at the start
    a[400:, 1] += 0.4
    acc = sign * ((a + [0, 0, G0_MPS2]) / G0_MPS2) @ dev_in_veh
    o = estimate_orientation(acc, np.zeros((n, 3)), 100.0, None, None)
    assert o.method == "quiet"
    assert o.tilt_roll_deg == pytest.approx(3.0, abs=0.1)
    assert o.tilt_pitch_deg == pytest.approx(2.0, abs=0.1)


def test_gyro_bias_from_stop_removed():
    acc, gyro = _still(n=1500)
    gyro += [0.01, -0.02, 0.005]
    o = estimate_orientation(acc, gyro, 100.0, None, np.zeros(len(acc)))
    _, w = to_vehicle_axes(acc, gyro, o)
    np.testing.assert_allclose(w.mean(axis=0), 0.0, atol=1e-4)
    np.testing.assert_allclose(o.gyro_bias_rps, [0.01, -0.02, 0.005], atol=1e-4)


def test_mean_method_removes_the_net_speed_change():
    rng = np.random.default_rng(5)
    n, fs = 5000, 100.0
    dev_in_veh, sign = _tilted(1.0, -2.0, n)
    a = rng.normal(0, 0.3, (n, 3))
    a[:, 1] += -0.5  # braking all along: 50 s from 30 to 5 m/s
    speed = 30.0 - 0.5 * np.arange(n) / fs
    acc = sign * ((a + [0, 0, G0_MPS2]) / G0_MPS2) @ dev_in_veh
    o = estimate_orientation(acc, np.zeros((n, 3)), fs, None, speed)
    assert o.method == "mean" and not o.warnings
    assert o.tilt_pitch_deg == pytest.approx(-2.0, abs=0.1)
    assert o.tilt_roll_deg == pytest.approx(1.0, abs=0.1)
    # Curving (a steady right-hand curve) cannot be told from a roll: a warning says how much.
    gyro = np.zeros((n, 3))
    gyro[:, 2] = -0.02  # turning right
    o2 = estimate_orientation(acc, gyro @ dev_in_veh, fs, None, speed)
    assert any("includes curving" in w for w in o2.warnings)


# --- heading offset (yaw about the vertical) from acceleration vs GNSS speed changes ---------------

GNSS_SPEED_SD_MPS = 0.066  # the robustness bench's GNSS speed noise


def _run_signals(speed_mps, radius_m, curve_end_m, yaw_deg=0.0, seed=0, fs_hz=100.0):
    """Vehicle-axis acceleration and yaw rate of a run with speed profile ``speed_mps`` (per sample)
    that starts in a right-hand curve of ``radius_m`` ending at ``curve_end_m`` (then straight), read
    by a device turned ``yaw_deg`` (forward axis to the left +) about the vertical; 1 Hz GNSS speed."""
    rng = np.random.default_rng(seed)
    v = np.asarray(speed_mps, float)
    t = np.arange(v.size) / fs_hz
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fs_hz)])
    kappa = np.where(s < curve_end_m, 1.0 / radius_m, 0.0)
    yaw_rate = v * kappa + rng.normal(0, 0.001, v.size)  # nose right +
    a_lon = np.gradient(v, 1.0 / fs_hz) + rng.normal(0, 0.05, v.size)
    a_lat = v * v * kappa + rng.normal(0, 0.05, v.size)
    p = np.radians(yaw_deg)
    acc = np.column_stack([a_lon * np.sin(p) + a_lat * np.cos(p), a_lon * np.cos(p) - a_lat * np.sin(p),
                           rng.normal(0, 0.05, v.size)])
    gt = np.arange(0.0, t[-1], 1.0)
    gv = np.interp(gt, t, v) + rng.normal(0, GNSS_SPEED_SD_MPS, gt.size)
    return acc, t, gt, gv, yaw_rate


def _applied(yaw):
    """The rule of ``prepare_run``: trusted and larger than 1° and 3 sigma."""
    psi = yaw["yaw_offset_deg"]
    return bool(yaw["trusted"] and abs(psi) >= max(MIN_YAW_OFFSET_DEG, 3 * yaw["sigma_deg"]))


def test_constant_speed_run_starting_in_a_curve_gives_no_heading_offset():
    """Regression: at constant speed the GNSS speed changes are only noise, and the integrated
    centripetal acceleration of a curve at the start matched it by chance; the estimate came out
    as a ±90° turn, trusted (gain ~0.7-1, sigma ~1°), and swapped lateral and longitudinal (bench
    case "starts in R 600 m curve, no line", seeds 4 and 7). Over these seeds the old estimator
    applied a ~±90° offset to several runs."""
    v = np.full(4200, 25.0)  # 90 km/h for 42 s, R 600 m curve for the first 200 m
    for seed in range(30):
        acc, t, gt, gv, yaw_rate = _run_signals(v, 600.0, 200.0, seed=seed)
        yaw = estimate_yaw_offset(acc, t, gt, gv, yaw_rate_rps=yaw_rate)
        assert not _applied(yaw), (seed, yaw)
        assert yaw["snr"] < MIN_YAW_SNR, (seed, yaw)  # nothing in the speed changes but noise
        # Without the yaw rate the curve cannot be removed, but the significance test still holds.
        bare = estimate_yaw_offset(acc, t, gt, gv)
        assert not bare["trusted"] and not _applied(bare), (seed, bare)


def _stop_and_go(fs_hz=100.0):
    """20 m/s, braking at 0.8 m/s^2 to 5 m/s, away at 0.6 m/s^2 to 20 m/s, 10 s cruise; 2 cycles."""
    dt = 1.0 / fs_hz
    cycle = np.concatenate([np.full(int(10 / dt), 20.0), np.arange(20.0, 5.0, -0.8 * dt),
                            np.arange(5.0, 20.0, 0.6 * dt)])
    return np.concatenate([cycle, cycle, np.full(int(10 / dt), 20.0)])


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, 180.0, -90.0, -20.0])
def test_turned_device_detected_on_a_run_with_braking_and_a_curve(yaw_deg):
    # A curve of R 400 m over the first 600 m puts a large centripetal part on the device's axes;
    # with the device turned it lands on the device's "longitudinal" axis and must not bias the angle.
    v = _stop_and_go()
    for seed in (1, 2, 3):
        acc, t, gt, gv, yaw_rate = _run_signals(v, 400.0, 600.0, yaw_deg=yaw_deg, seed=seed)
        yaw = estimate_yaw_offset(acc, t, gt, gv, yaw_rate_rps=yaw_rate)
        assert yaw["trusted"] and yaw["snr"] > 5.0, (seed, yaw)
        err = (yaw["yaw_offset_deg"] - yaw_deg + 180.0) % 360.0 - 180.0
        assert abs(err) < 2.0, (seed, yaw)
        assert _applied(yaw) == (yaw_deg != 0.0), (seed, yaw)
        assert yaw["gain"] == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize("seed", [4, 7])
def test_bench_run_starting_in_a_curve_keeps_its_axes(tmp_path, seed):
    """Regression for the robustness case "starts in R 600 m curve, no line": before the fix,
    seeds 4 and 7 gave a trusted heading offset of -89° / -90° (gain 0.95 / 0.74, sigma 1.4° /
    1.1°) on this constant-speed run, and the profiles were wrecked (lateral RMSD 81 % / 83 %)."""
    from trackscope.bench.robustness import _curve_at_start_extras
    from trackscope.ingest.prepare import prepare_run
    from trackscope.ingest.metadata import read_sidecar
    from trackscope.simulate.run import simulate_run

    run = simulate_run(tmp_path / "run.csv", length_m=1000.0, speed_kmh=90.0, fs_hz=100.0, noise_pct=5.0,
                       seed=seed, extras=_curve_at_start_extras())
    prepared = prepare_run(run["log"], read_sidecar(run["log"]))
    yaw = prepared.orientation.yaw
    assert yaw["n_pairs"] >= 40  # the estimate was attempted
    assert not yaw["applied"] and prepared.orientation.yaw_offset_deg == 0.0, yaw
    assert not yaw["trusted"] and yaw["snr"] < MIN_YAW_SNR, yaw
