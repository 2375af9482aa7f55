"""Profile estimator: fast path = reference, end-to-end accuracy, stops, tuning helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackscope.bench import seed
from trackscope.estimation import kalman
from trackscope.estimation.estimator import (
    EstimatorOptions,
    estimate_channel,
    jerk_density,
    noise_floor,
)
from trackscope.estimation.models import build_model
from trackscope.estimation.params import load_vehicle
from trackscope.estimation.statespace import Sensor, build_state_space, discrete_process_noise, discretize
from trackscope.track.stats import compare
from accuracy import check_scores, record

SHORT = seed.StudySetup(length_m=1000.0, score_from_m=50.0, score_to_m=950.0, seed=5)

#: Regression bounds (docs/verification.md): scores measured 2026-12-17 on SHORT (seed 5, 6DOF
#: responses, 5 % noise, leading-wheel truth, 50-950 m), as (RMSD %, CC, gain); a test allows
#: RMSD + 2 points, CC - 0.003 and gain - 0.02 (at most 1.05).
MEASURED = {
    ("vertical", "T", "a"): (5.82, 0.9986, 0.9755),
    ("lateral", "S", "a"): (9.42, 0.9961, 0.9596),
    ("vertical", "M3", "a"): (9.46, 0.9962, 0.9560),
    ("vertical", "T", "b"): (5.78, 0.9986, 0.9758),
    ("vertical", "T", "conventional"): (59.94, 0.8053, 0.5775),
    ("vertical", "front_bogie", "a"): (9.52, 0.9955, 0.9984),  # R from the data
    ("vertical", "speed ramp", "a"): (11.07, 0.9941, 0.9661),  # seed 4, 15 -> 30 m/s, 60-(end-60) m
}


def _check(label, key, s, min_pairs=3500):
    rmsd, c, g = MEASURED[key]
    return check_scores(label, s, rmsd_max_pct=rmsd + 2.0, cc_min=c - 0.003, gain_min=g - 0.02, min_pairs=min_pairs)


@pytest.fixture(scope="module")
def vertical_run():
    return seed.simulate_6dof("vertical", SHORT)


@pytest.fixture(scope="module")
def lateral_run():
    return seed.simulate_6dof("lateral", SHORT)


def test_fast_equals_reference_profile(vertical_run):
    """Fast path and filterpy reference give the same profile (tolerance 0.01 mm, everywhere)."""
    fast = seed.estimate_set(vertical_run, "vertical", "4dof", "T", "a", SHORT, method="fast")
    ref = seed.estimate_set(vertical_run, "vertical", "4dof", "T", "a", SHORT, method="reference")
    assert np.array_equal(np.isfinite(fast.profile_mm), np.isfinite(ref.profile_mm))
    assert np.nanmax(np.abs(ref.profile_mm)) > 1.0  # a real profile, not zeros
    assert np.nanmax(np.abs(fast.profile_mm - ref.profile_mm)) <= 0.01
    # rows on the sensor's own distance range, on the 0.25 m grid
    assert fast.distance_m[0] >= vertical_run.distance_m[0] - 1e-9
    assert fast.distance_m[-1] <= vertical_run.distance_m[-1] + 1e-9
    assert np.allclose(np.diff(fast.distance_m), 0.25)
    assert np.allclose(fast.distance_m / 0.25, np.round(fast.distance_m / 0.25))


def test_observable_reduction_does_not_change_in_band_estimate(vertical_run):
    """The fast path drops the unobservable integrators (profile level/slope, body heave and pitch
    angle); filterpy on the FULL model with exact integrators gives the same in-band r''."""
    veh = load_vehicle(SHORT.vehicle)
    mech = build_model(veh, "4dof-vertical")
    sensors = [Sensor("acc", "car_body", x_m=veh.half_car_body_base_m), Sensor("rate", "car_body")]
    ss = build_state_space(mech, "a", sensors)
    dt = 1.0 / SHORT.fs_hz
    F, _ = discretize(ss, dt)
    sig = np.array([0.05 * np.std(vertical_run.clean["cb:acc"]), 0.05 * np.std(vertical_run.clean["cb:rate"])])
    R = np.diag(sig**2)
    Q = discrete_process_noise(ss, dt, np.full(2, jerk_density(25.0)))
    z = np.column_stack([vertical_run.signals["cb:acc"], vertical_run.signals["cb:rate"]])[:1500]
    rm = kalman.reduce_model(F, ss.H, Q, R)
    N = kalman.unobservable_subspace(F, ss.H)
    assert rm.n_unobservable == N.shape[1] == 3
    P0 = rm.V @ rm.steady.P_prior @ rm.V.T + 1e-6 * (N @ N.T)
    _, xs_full = kalman.kalman_rts_reference(F, ss.H, Q, R, z, np.zeros(ss.n_states), P0)
    _, xs_fast = kalman.kalman_rts_fast(F, ss.H, Q, R, z, np.zeros(ss.n_states), P0, reduced=rm)
    idx = ss.input_state_indices(2)
    # the profile states themselves differ (unobservable: zero in the fast path) ...
    assert np.max(np.abs(xs_full[:, ss.input_state_indices(0)])) > 0
    # ... but r'', all that the profile is built from, agrees
    scale = np.std(xs_full[:, idx])
    assert np.max(np.abs(xs_fast[:, idx] - xs_full[:, idx])) < 1e-3 * scale


@pytest.mark.parametrize(
    "channel, set_name, model",
    [("vertical", "T", "4dof"), ("lateral", "S", "4dof"), ("vertical", "M3", "6dof")],
)
def test_end_to_end_accuracy(channel, set_name, model, vertical_run, lateral_run):
    """6DOF forward simulation (5 % noise, FRA class 4, 90 km/h) -> estimate; leading-wheel truth,
    uncorrected, 50-950 m.  The bench seed targets (T 20 %, S 10 %, M3 15 %) are far looser than
    what the code reaches; the bounds are regression bounds."""
    run = vertical_run if channel == "vertical" else lateral_run
    est = seed.estimate_set(run, channel, model, set_name, "a", SHORT)
    _check(f"estimator {set_name} seed 5", (channel, set_name, "a"), seed.score(run, est, SHORT))


@pytest.mark.parametrize("shift_m", [1.0, 2.0])
def test_misplaced_estimate_fails_accuracy(vertical_run, shift_m):
    """Guard: the same estimate shifted by 1 or 2 m (a lever or placement error) fails the bound."""
    est = seed.estimate_set(vertical_run, "vertical", "4dof", "T", "a", SHORT)
    est.profile_mm = np.roll(est.profile_mm, int(round(shift_m / 0.25)))
    s = seed.score(vertical_run, est, SHORT)
    assert s["rmsd_pct"] > MEASURED[("vertical", "T", "a")][0] + 2.0 + 5.0, s


def test_formulations_b_and_conventional_run(vertical_run):
    """(b) fed with the raw signals carries the information of (a) (docs/estimation-filter.md); the
    conventional ASKF estimates the unobservable profile state and is far worse (bench seed:
    RMSD ~60 %, CC 0.80)."""
    b = seed.estimate_set(vertical_run, "vertical", "4dof", "T", "b", SHORT)
    conv = seed.estimate_set(vertical_run, "vertical", "4dof", "T", "conventional", SHORT)
    assert conv.diagnostics["method"] == "reference"
    _check("estimator T formulation b", ("vertical", "T", "b"), seed.score(vertical_run, b, SHORT))
    _check("estimator T conventional", ("vertical", "T", "conventional"), seed.score(vertical_run, conv, SHORT))


def test_stop_gives_nan_not_zero():
    setup = seed.StudySetup(length_m=0.0, seed=3)
    fs = setup.fs_hz
    # 25 s at 20 m/s, brake in 10 s, 10 s standing, start in 10 s, 25 s at 20 m/s
    n = lambda s: int(s * fs)  # noqa: E731
    v = np.concatenate([np.full(n(25), 20.0), np.linspace(20.0, 0.0, n(10)), np.zeros(n(10)),
                        np.linspace(0.0, 20.0, n(10)), np.full(n(25), 20.0)])
    run = seed.simulate_6dof("vertical", setup, speed_mps=v)
    est = seed.estimate_set(run, "vertical", "4dof", "T", "a", setup)
    d_stop = run.distance_m[n(40)]
    near_stop = np.abs(est.distance_m - d_stop) < 0.5
    slow = est.speed_mps < 3.0
    assert np.count_nonzero(slow) >= 8 and np.all(slow[near_stop])
    assert np.all(np.isnan(est.profile_mm[slow]))
    moving = (est.distance_m > 150) & (est.distance_m < 450)
    assert np.all(np.isfinite(est.profile_mm[moving]))
    assert np.count_nonzero(est.profile_mm == 0.0) == 0
    assert len(est.diagnostics["pieces"]) == 2


def test_variable_speed_uses_speed_classes():
    setup = seed.StudySetup(length_m=0.0, seed=4)
    v = np.linspace(15.0, 30.0, int(60 * setup.fs_hz))
    run = seed.simulate_6dof("vertical", setup, speed_mps=v)
    est = seed.estimate_set(run, "vertical", "4dof", "T", "a", setup)
    classes = est.diagnostics["pieces"][0]["speed_classes"]
    assert len(classes) >= 3
    qs = [c["jerk_density_m2ps5"] for c in classes]
    assert all(b > a for a, b in zip(qs, qs[1:]))
    truth = seed.truth_on_grid(run, est.distance_m)
    m = (est.distance_m > 60) & (est.distance_m < run.distance_m[-1] - 60)
    _check("estimator 15->30 m/s ramp", ("vertical", "speed ramp", "a"), compare(truth[m], est.profile_mm[m]),
           min_pairs=4500)


def test_jerk_density_scales_with_speed_to_the_fifth():
    q1, q2 = jerk_density(15.0), jerk_density(30.0)
    assert q2 / q1 == pytest.approx(32.0, rel=1e-9)
    # class 6 track is smoother than class 4
    assert jerk_density(25.0, fra_class=6) < jerk_density(25.0, fra_class=4)


def test_noise_floor_recovers_white_noise():
    rng = np.random.default_rng(0)
    fs = 100.0
    t = np.arange(60000) / fs
    signal = 0.3 * np.sin(2 * math.pi * 1.1 * t) + 0.1 * np.sin(2 * math.pi * 4.0 * t)
    est = noise_floor(signal + 0.02 * rng.standard_normal(t.size), fs)
    assert est == pytest.approx(0.02, rel=0.05)


def test_options_validate():
    with pytest.raises(ValueError):
        EstimatorOptions(formulation="x")
    with pytest.raises(ValueError):
        EstimatorOptions(band_m=(6.0, 60.0), drift_highpass_m=50.0)
    with pytest.raises(ValueError):
        estimate_channel("up", np.arange(10.0), None, None, np.ones(10), np.arange(10.0), load_vehicle(None))


def test_front_bogie_sensor_meets_accuracy(vertical_run):
    """Spec allows the sensor on the front bogie: the 6DOF model is used (bogie pitch), R from the data."""
    veh = load_vehicle(SHORT.vehicle)
    est = estimate_channel("vertical", vertical_run.t_s, vertical_run.signals["front_bogie:acc"],
                           vertical_run.signals["front_bogie:rate"], vertical_run.speed_mps,
                           vertical_run.distance_m, veh, sensor_on="front_bogie",
                           sensor_x_m=veh.half_car_body_base_m)
    assert est.diagnostics["model"] == "6dof-vertical"
    # the rear bogie's axles are seen only through the car body: no weight
    assert est.diagnostics["input_weights"][2] == est.diagnostics["input_weights"][3] == 0.0
    _check("estimator front-bogie sensor seed 5", ("vertical", "front_bogie", "a"), seed.score(vertical_run, est, SHORT))


def test_clean_data_is_not_worse_than_noisy_data():
    """Model-error floor on R: noise-free signals must not make the filter fit the 4DOF model exactly."""
    out = {}
    for noise in (0.0, 5.0):
        setup = seed.StudySetup(seed=1, noise_pct=noise, known_noise=False)
        run = seed.simulate_6dof("vertical", setup)
        out[noise] = seed.score(run, seed.estimate_set(run, "vertical", "4dof", "T", "a", setup), setup)
        record(f"estimator T seed 1 R from data, noise {noise} %", out[noise], {})
    assert out[0.0]["rmsd_pct"] <= out[5.0]["rmsd_pct"] + 1.0, out
