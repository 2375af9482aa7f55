"""End-to-end truth that does not come from the matrices the estimator inverts.

``tests/independent_model.py`` integrates the rigid-body equations of motion of the half-car,
written as the forces of its springs and dampers from the dissertation (chapter 2/3, Table 3.3),
with ``scipy.integrate.solve_ivp``, driven by an analytic spectral track profile (eq. 3.20/3.22,
Table 3.2) under each of the four wheels at its own time.  It shares no code with
``trackscope.estimation.models.build_model`` or ``trackscope.simulate``.

Three things are checked:

1. the independent equations give the dissertation's natural frequencies (Tables 3.4, 3.6, and
   the bogie pitch / yaw of Tables 3.9 / 3.11);
2. the project's simulator, fed the same profile, speed and start, gives the same car-body
   signals (a cross-check of both forward models);
3. the estimator, alone and through the whole pipeline from a log v1 written from the spec's
   definitions, recovers the independent truth with the accuracy measured here.

Setting: FRA class 4 (Table 3.2, wavelengths 2-300 m), 90 km/h, 100 Hz, 600 m logged after a 4 s
run-in, 5 % noise (eq. 3.33), car-body accelerometer + gyro above the front bogie, R from the data
(pipeline defaults), truth = the profile under the sensor band-passed with the spec filter over
the whole track, scored over 50-550 m, uncorrected.  Seeds 2 and 3 of the same setting reach
vertical 4.9 / 6.8 % RMSD and lateral 17.2 / 9.1 % (docs/verification.md): the bounds below are
regression bounds for seed 1, not a statement about every track.
"""

from __future__ import annotations

import numpy as np
import pytest

from accuracy import check_accuracy
from independent_model import (
    TABLE_3_3,
    HalfCar,
    SpectralProfile,
    add_noise,
    log_v1,
    sensor_signals,
    spec_bandpass,
)
from trackscope.estimation.estimator import estimate_channel
from trackscope.estimation.models import build_model
from trackscope.estimation.params import load_vehicle
from trackscope.pipeline import analyze_run
from trackscope.simulate.responses import simulate_responses

SPEED_MPS = 25.0
FS_HZ = 100.0
RUN_IN_S = 4.0  # body modes (zeta ~ 0.35 at ~1 Hz) have decayed by e^-9 after the start at rest
LOGGED_M = 600.0
START_M = 300.0  # track coordinate of the car-body centre at t = 0
SENSOR_X_M = 7.2  # above the front bogie (l_c, spec default)
SEED = 1
NOISE_PCT = 5.0
SCORED_M = (50.0, LOGGED_M - 50.0)

#: Scores measured on seed 1 (2026-12-17): RMSD %, CC, gain.  Bounds: RMSD + 2, CC - 0.003, gain - 0.02.
MEASURED = {
    ("estimator", "vertical"): (8.77, 0.9964, 0.9696),
    ("estimator", "lateral"): (11.14, 0.9946, 0.9483),
    ("pipeline", "vertical"): (8.81, 0.9964, 0.9696),
    ("pipeline", "lateral"): (11.25, 0.9945, 0.9480),
}


def _bounds(path, plane):
    rmsd, c, g = MEASURED[(path, plane)]
    return {"rmsd_max_pct": rmsd + 2.0, "cc_min": c - 0.003, "gain_min": g - 0.02}


@pytest.fixture(scope="module")
def rides():
    """Both planes of one ride: the independent model's clean responses and the truth."""
    t = np.arange(int(round((RUN_IN_S + LOGGED_M / SPEED_MPS) * FS_HZ)) + 1) / FS_HZ
    out = {}
    for k, plane in enumerate(("vertical", "lateral")):
        profile = SpectralProfile(fra_class=4, seed=[SEED, k])
        model = HalfCar(TABLE_3_3[plane])
        response = model.run(profile, SPEED_MPS, t, START_M)
        acc, rate = sensor_signals(model, response, SENSOR_X_M)
        out[plane] = {"profile": profile, "response": response, "acc": acc, "rate": rate}
    logged = t >= RUN_IN_S - 1e-9
    rng = np.random.default_rng([SEED, 5])
    for plane in ("vertical", "lateral"):
        r = out[plane]
        r["acc_noisy"] = add_noise(r["acc"][logged], NOISE_PCT, rng)
        r["rate_noisy"] = add_noise(r["rate"][logged], NOISE_PCT, rng)
        # the sensor's track coordinate at the first logged sample is distance 0 of the result
        x0 = START_M + SPEED_MPS * RUN_IN_S + SENSOR_X_M
        grid = np.arange(-400.0, LOGGED_M + 400.0, 0.25)
        r["truth_grid_m"] = grid
        r["truth_mm"] = spec_bandpass(r["profile"].value(x0 + grid)) * 1e3
    return {"t_s": t, "logged": logged, **out}


def _truth_at(ride, distance_m):
    return np.interp(distance_m, ride["truth_grid_m"], ride["truth_mm"])


def _scored(distance_m):
    return (distance_m >= SCORED_M[0]) & (distance_m <= SCORED_M[1])


# ----------------------------------------------------------------------------------------------
def test_independent_equations_give_the_dissertation_frequencies():
    """Undamped frequencies of the equations as written (Tables 3.4, 3.6; bogie pitch/yaw of
    Tables 3.9/3.11).  The fourth vertical value is printed 5.6804 Hz, a repeat of the third; the
    anti-phase bogie bounce of the printed parameters is 5.6864 Hz (docs/estimation-models.md)."""
    vertical = HalfCar(TABLE_3_3["vertical"]).natural_frequencies_hz()
    lateral = HalfCar(TABLE_3_3["lateral"]).natural_frequencies_hz()
    assert vertical == pytest.approx([1.0594, 1.2699, 5.6804, 5.6864], abs=5e-5)
    assert lateral == pytest.approx([0.8678, 1.0414, 9.8714, 9.8718], abs=5e-5)
    # with bogie pitch / yaw (6DOF): the bounce modes are unchanged, bogie rotation decoupled
    v6 = HalfCar(TABLE_3_3["vertical"], bogie_rotation=True).natural_frequencies_hz()
    l6 = HalfCar(TABLE_3_3["lateral"], bogie_rotation=True).natural_frequencies_hz()
    assert v6 == pytest.approx([1.0594, 1.2699, 5.6804, 5.6864, 7.8031, 7.8031], abs=5e-5)
    assert l6 == pytest.approx([0.8678, 1.0414, 9.8714, 9.8718, 14.2587, 14.2587], abs=5e-5)


def test_static_equilibrium_is_force_free():
    model = HalfCar(TABLE_3_3["vertical"], bogie_rotation=True)
    w = np.array([0.004, 0.002, -0.001, 0.001])  # front bogie's rails 3 mm higher than the rear's
    q = model.static_equilibrium(w)
    assert np.abs(model.generalised_forces(q, np.zeros(6), w, np.zeros(4))).max() < 1e-9
    # nose-up car body when the front rails are higher
    assert q[1] > 0


# Relative RMS difference of the clean car-body signals, measured 2026-12-17 (seed 1, both
# project models): vertical acc 2.6e-7, rate 1.2e-8; lateral acc 5.3e-7, rate 9.6e-9 (seeds 2, 3
# the same to 10 %).  Bounds: 4x the measured value.  The residual is the ODE tolerance (rtol
# 1e-9) and the simulator's cubic hold; a wrong lever, sign or wheel delay gives >1e-2.
CROSS_CHECK_BOUND = {"vertical": (1e-6, 5e-8), "lateral": (2e-6, 5e-8)}


@pytest.mark.parametrize("project_model", ["4dof", "6dof"])
@pytest.mark.parametrize("plane", ["vertical", "lateral"])
def test_project_simulator_agrees_with_the_independent_model(rides, plane, project_model):
    """Same profile (sampled on a 0.05 m grid for the simulator's spline), speed, start and
    static-equilibrium start at rest: the car-body accelerometer and gyro agree.  The project's
    4DOF model averages each bogie's two axles, its 6DOF model has bogie pitch/yaw; both must give
    the independent model's car-body signals (bogie rotation does not couple to the body)."""
    ride = rides[plane]
    t = rides["t_s"]
    x = np.arange(START_M - 20.0, START_M + SPEED_MPS * t[-1] + 20.0, 0.05)
    vehicle = load_vehicle("narrow-gauge-local")
    sim = simulate_responses(build_model(vehicle, f"{project_model}-{plane}"), x, ride["profile"].value(x),
                             SPEED_MPS, FS_HZ, duration_s=float(t[-1]), noise_pct=0.0, start_m=START_M,
                             sensor_x_m=SENSOR_X_M)
    assert sim["t_s"].size == t.size
    acc_bound, rate_bound = CROSS_CHECK_BOUND[plane]
    for mine, theirs, bound in ((ride["acc"], sim["clean"]["sensor_acc_mps2"], acc_bound),
                                (ride["rate"], sim["clean"]["rate_car_body_rps"], rate_bound)):
        rel = float(np.sqrt(np.mean((mine - theirs) ** 2) / np.mean(theirs**2)))
        assert rel < bound, (plane, project_model, rel)


@pytest.mark.parametrize("plane", ["vertical", "lateral"])
def test_estimator_recovers_the_independent_truth(rides, plane):
    ride = rides[plane]
    t = rides["t_s"][rides["logged"]] - RUN_IN_S
    distance = SPEED_MPS * t
    est = estimate_channel(plane, t, ride["acc_noisy"], ride["rate_noisy"], np.full(t.size, SPEED_MPS), distance,
                           load_vehicle("narrow-gauge-local"), sensor_x_m=SENSOR_X_M)
    m = _scored(est.distance_m)
    check_accuracy(f"independent truth, estimator, {plane}", _truth_at(ride, est.distance_m[m]),
                   est.profile_mm[m], min_pairs=1990, **_bounds("estimator", plane))


def test_pipeline_recovers_the_independent_truth_from_a_log_v1(rides):
    """The whole pipeline (reader, orientation from gravity, GNSS-speed distance, estimator) on a
    log written from the spec's definitions (iOS convention, default mounting, 1 Hz exact GNSS)."""
    v, lat = rides["vertical"], rides["lateral"]
    logged = rides["logged"]
    log = log_v1(rides["t_s"][logged] - RUN_IN_S, v["acc_noisy"], lat["acc_noisy"], v["rate_noisy"],
                 lat["rate_noisy"], v["response"]["q"][1][logged], SPEED_MPS)
    result = analyze_run(log, {"vehicle": "narrow-gauge-local",
                               "sensor": {"on": "car_body", "x_m": SENSOR_X_M, "acc_convention": "ios"}})
    assert result.warnings == []
    d = result.profile["distance_m"].to_numpy()
    m = _scored(d)
    for plane, ride in (("vertical", v), ("lateral", lat)):
        check_accuracy(f"independent truth, pipeline, {plane}", _truth_at(ride, d[m]),
                       result.profile[f"{plane}_mm"].to_numpy()[m], min_pairs=1990, **_bounds("pipeline", plane))
