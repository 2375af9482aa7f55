"""Orientation: axes validation, conventions, tilt from gravity, vehicle-axis signs."""

from __future__ import annotations

import numpy as np
import pytest

from trackscope.ingest.orientation import (
    axes_matrix,
    estimate_orientation,
    to_vehicle_axes,
)
from trackscope.ingest.reader import G0_MPS2, LogError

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
