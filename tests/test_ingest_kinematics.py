"""Speed and distance fusion: accuracy, uncertainty, outages, gaps, stops."""

from __future__ import annotations

import numpy as np
import pytest

from trackscope.ingest.kinematics import fuse_speed_distance, speed_from_positions


def _truth(duration_s=300.0, fs=100.0, stop_s=20.0, v_max=25.0, acc=0.5):
    t = np.arange(int(duration_s * fs)) / fs
    v = np.clip(np.minimum(acc * (t - stop_s), v_max), 0, None)
    v = np.minimum(v, np.clip(acc * (duration_s - stop_s - t), 0, None))
    a = np.gradient(v, t)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return t, a, v, s


def _gnss(t, v, rng, sigma=0.2, every_s=1.0, stop_noise=True):
    tf = np.arange(0.0, t[-1], every_s) + 0.3
    vf = np.interp(tf, t, v) + rng.normal(0, sigma, tf.size)
    return tf, np.abs(vf) if stop_noise else np.clip(vf, 0, None)


def test_distance_accurate_and_uncertainty_honest():
    errs = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        t, a, v, s = _truth()
        acc = a + rng.normal(0, 0.3, a.size) + 0.05  # vibration and a bias
        tf, vf = _gnss(t, v, rng)
        k = fuse_speed_distance(t, acc, tf, vf, stationary=v == 0)
        assert np.all(np.diff(k.distance_m) >= 0) and np.all(k.speed_mps >= 0)
        assert k.distance_m[0] == 0.0 and k.distance_sigma_m[0] < 1e-6
        assert np.sqrt(np.mean((k.speed_mps - v) ** 2)) < 0.1
        mid = slice(3000, 27000)
        errs.append((k.distance_m[mid] - s[mid]) / k.distance_sigma_m[mid])
    z = np.concatenate(errs)
    # Normalised errors: not hidden by an inflated sigma, not beyond it either.
    assert 0.3 < np.std(z) < 1.5
    assert np.percentile(np.abs(z), 99) < 4.0


def test_stop_does_not_creep_with_zero_velocity_updates():
    rng = np.random.default_rng(1)
    t, a, v, s = _truth(duration_s=200.0, stop_s=60.0)
    tf, vf = _gnss(t, v, rng, sigma=0.2)  # |noise| at standstill: GNSS never reports < 0
    still = v == 0
    k = fuse_speed_distance(t, a + rng.normal(0, 0.3, a.size) * ~still, tf, vf, stationary=still)
    assert k.distance_m[5000] < 0.2  # first 50 s standing
    no_zupt = fuse_speed_distance(t, a, tf, vf)
    assert no_zupt.distance_m[5000] > 2.0  # the rectified GNSS noise creeps without them
    assert k.stops and k.stops[0][0] == 0.0 and k.stops[0][1] == pytest.approx(60.0, abs=1.5)
    assert not k.moving[:5000].any() and k.moving[8000:12000].all()


def test_outage_bridged_on_acceleration():
    rng = np.random.default_rng(2)
    t, a, v, s = _truth()
    tf, vf = _gnss(t, v, rng)
    keep = (tf < 100) | (tf > 150)
    acc = a + rng.normal(0, 0.3, a.size) + 0.03
    k = fuse_speed_distance(t, acc, tf[keep], vf[keep], stationary=v == 0)
    assert k.outages and k.outages[0][1] - k.outages[0][0] == pytest.approx(51.0, abs=0.1)
    assert k.speed_valid.all()
    inside = (t > 100) & (t < 150)
    err = np.abs(k.distance_m - s)
    assert np.all(err[inside] < 3 * k.distance_sigma_m[inside] + 0.5)
    assert k.distance_sigma_m[12500] > k.distance_sigma_m[9500] + 1.0


def test_long_outage_middle_not_valid():
    rng = np.random.default_rng(3)
    t, a, v, s = _truth(duration_s=400.0)
    tf, vf = _gnss(t, v, rng)
    keep = (tf < 100) | (tf > 250)
    k = fuse_speed_distance(t, a, tf[keep], vf[keep])
    bad = ~k.speed_valid
    assert bad.any() and any("too deep in GNSS outages" in w for w in k.warnings)
    tb = t[bad]
    assert tb.min() == pytest.approx(99.3 + 30.0, abs=0.05)
    assert tb.max() == pytest.approx(250.3 - 30.0, abs=0.05)
    assert not k.moving[bad].any()


def test_imu_gap_bridged_by_gnss_speed():
    rng = np.random.default_rng(4)
    t, a, v, s = _truth()
    keep = (t < 120) | (t >= 125)  # 5 s without IMU samples
    tf, vf = _gnss(t, v, rng)
    k = fuse_speed_distance(t[keep], a[keep], tf, vf, stationary=v[keep] == 0)
    err = np.abs(k.distance_m - s[keep])
    j = np.searchsorted(t[keep], 125.0)
    assert err[j] < 3 * k.distance_sigma_m[j] + 0.2
    assert np.all(err < 3 * k.distance_sigma_m + 0.2)
    assert k.distance_sigma_m[j] > k.distance_sigma_m[j - 1]


def test_gradient_bias_is_estimated():
    rng = np.random.default_rng(5)
    t, a, v, s = _truth()
    tf, vf = _gnss(t, v, rng)
    k = fuse_speed_distance(t, a + 0.15, tf, vf)
    assert np.median(k.bias_mps2[5000:25000]) == pytest.approx(0.15, abs=0.03)


def test_no_gnss_at_all_is_flagged():
    t, a, v, s = _truth(duration_s=60.0)
    k = fuse_speed_distance(t, a, np.zeros(0), np.zeros(0))
    assert not k.speed_valid.any() and not k.moving.any()
    assert any("no GNSS speed" in w for w in k.warnings)


def test_speed_from_positions():
    t = np.arange(0.0, 60.0, 1.0)
    lat = 35.0 + 15.0 * t / 111_195.0  # 15 m/s northwards
    tm, vm, sm = speed_from_positions(t, lat, np.full(t.size, 139.0), window=5)
    np.testing.assert_allclose(vm, 15.0, rtol=2e-3)
    assert np.all(sm == pytest.approx(np.sqrt(2) * 3.0 / 5.0))


def _stations(duration_s=1200.0, fs=100.0):
    """Station to station every 200 s: accelerate 0.6 m/s², cruise 22 m/s, brake 0.8 m/s², stand."""
    from scipy.ndimage import gaussian_filter1d

    t = np.arange(int(duration_s * fs)) / fs
    c = t % 200.0
    v = np.clip(np.minimum(np.minimum(0.6 * (c - 10), 22.0), 0.8 * (190 - c)), 0, None)
    v = gaussian_filter1d(v, fs)  # finite jerk
    a = np.gradient(v, t)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return t, a, v, s


@pytest.mark.parametrize("lag_s", [0.0, 1.0])
def test_gnss_lag_estimated_and_removed(lag_s):
    from trackscope.ingest.kinematics import estimate_gnss_lag

    t, a, v, s = _stations()
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        tf = np.arange(0.3, t[-1] - 3, 1.0)
        vf = np.abs(np.interp(tf - lag_s, t, v) + rng.normal(0, 0.15, tf.size))
        acc = a + rng.normal(0, 0.3, a.size) + 0.05
        est, info = estimate_gnss_lag(t, acc, tf, vf)
        if lag_s == 0.0:
            assert est == 0.0, info  # no false latency
        else:
            assert est == pytest.approx(lag_s, abs=0.25), info
            raw = fuse_speed_distance(t, acc, tf, vf, stationary=v == 0)
            fixed = fuse_speed_distance(t, acc, tf - est, vf, stationary=v == 0)
            # Uncorrected, the lag moves the distance by ~lag × 22 m/s, beyond its stated sigma.
            assert np.max(np.abs(raw.distance_m - s)) > 3 * raw.distance_sigma_m.max()
            assert np.all(np.abs(fixed.distance_m - s) < 3 * fixed.distance_sigma_m + 0.5)
