"""Fast robustness regressions from the `trackscope bench robustness` matrix.

Each case simulates a 1 km run (6DOF response model, FRA class 4, seed 1), analyses it with the
default pipeline exactly as a user would, and scores ``vertical_mm`` / ``lateral_mm`` against the
spec-band-limited truth below the sensor over the run less 50 m at each end, uncorrected
(:func:`trackscope.bench.robustness.run_case`).

The bounds are regression bounds (docs/verification.md): ``MEASURED`` holds what each case reached
on seed 1 (vertical and lateral RMSD %, CC, gain), and a case fails when it is worse than that by
more than the margins of ``tests/accuracy.py`` (RMSD + 2 points, CC - 0.003, gain - 0.02).  The
physical limits the cases were once held to -- the dissertation's own Approach (a) figure (Table
3.5, 33 % RMSD) for accepted conditions, sqrt(33^2 + 20^2) = 39 % for a +-20 % wrong parameter --
are the targets in ``docs/robustness.md``; every case is far inside them, so they would let a
regression of 20 points pass.  The other seeds' spread is in the benchmark table
(``trackscope bench robustness``, docs/robustness.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from trackscope.bench.robustness import (
    BOGIE_MASS,
    DAMPING,
    MASS,
    PHONE_NOISE,
    STIFFNESS,
    Case,
    _curve_at_start_extras,
    _curve_mid_run_extras,
    _stop_profile_kmh,
    run_case,
)

from accuracy import check_scores, record

#: Measured 2026-12-17: (case, seed) -> ((V RMSD %, V CC, V gain), (L RMSD %, L CC, L gain)).
MEASURED = {
    ("50 Hz log", 1): ((12.02, 0.9929, 0.9681), (12.62, 0.9921, 0.9695)),
    ("200 Hz log", 1): ((11.81, 0.9932, 0.9665), (12.52, 0.9923, 0.9689)),
    ("40 km/h", 1): ((13.63, 0.9907, 0.9717), (12.74, 0.992, 0.9669)),
    ("120 km/h", 1): ((6.65, 0.9981, 0.97), (8.47, 0.997, 0.96)),
    ("noise 10 %", 1): ((12.2, 0.9929, 0.9574), (13.4, 0.9914, 0.9545)),
    ("40 km/h, phone IMU noise", 1): ((16.05, 0.9872, 0.9596), (16.33, 0.9867, 0.9567)),
    ("sensor at the body centre", 1): ((11.71, 0.9934, 0.9619), (12.55, 0.9923, 0.9659)),
    ("sensor 3 m forward", 1): ((11.65, 0.9935, 0.9634), (11.98, 0.993, 0.9655)),
    ("standard-gauge-set2", 1): ((12.25, 0.9928, 0.9615), (13.62, 0.9909, 0.9629)),
    ("stop in the run", 1): ((14.17, 0.99, 0.9701), (13.02, 0.9915, 0.9727)),
    ("curve mid-run, no line", 1): ((11.83, 0.9932, 0.9651), (15.46, 0.9884, 0.9487)),
    ("stiffness x1.2", 1): ((14.14, 0.9905, 0.947), (17.3, 0.9855, 0.9386)),
    ("stiffness x0.8", 1): ((19.33, 0.9815, 0.99), (23.46, 0.9736, 1.0009)),
    ("damping x0.8", 1): ((21.36, 0.9773, 0.929), (22.09, 0.976, 0.9174)),
    ("car-body mass x1.2", 1): ((24.11, 0.9707, 0.9593), (27.17, 0.9628, 0.954)),
    ("nominal", 1): ((11.73, 0.9934, 0.9635), (12.63, 0.9923, 0.9615)),
    ("DEMO down", 1): ((15.46, 0.9881, 0.9618), (17.77, 0.9841, 0.9597)),
    ("front bogie", 1): ((21.49, 0.9782, 1.0103), (21.42, 0.9776, 0.9934)),
    ("front bogie", 3): ((12.7, 0.9919, 0.9834), (19.87, 0.9807, 0.996)),
    ("starts in a curve", 1): ((11.89, 0.9932, 0.9646), (16.15, 0.9876, 0.9382)),
    ("noise 0 %", 1): ((4.15, 0.9995, 0.9739), (7.38, 0.9976, 0.9707)),
    ("noise 5 %", 1): ((4.66, 0.9993, 0.9696), (7.49, 0.9976, 0.9667)),
}


def _check(row, min_covered_m=850.0):
    assert row["error"] is None, f"{row['case']}: analysis failed: {row['error']}"
    measured = MEASURED[(row["case"], row["seed"])]
    for ch, (rmsd, c, g) in zip(("vertical", "lateral"), measured):
        s = row[ch]
        assert s["covered_m"] > min_covered_m, f"{row['case']} {ch}: only {s['covered_m']} m scored"
        check_scores(f"robustness {row['case']} seed {row['seed']} {ch}", s, rmsd_max_pct=rmsd + 2.0,
                     cc_min=c - 0.003, gain_min=g - 0.02)


ACCEPTED_CONDITIONS = [
    Case("50 Hz log", "sample rate", {"fs_hz": 50.0}),
    Case("200 Hz log", "sample rate", {"fs_hz": 200.0}),
    Case("40 km/h", "speed", {"speed_kmh": 40.0}),
    Case("120 km/h", "speed", {"speed_kmh": 120.0}),
    Case("noise 10 %", "noise", {"noise_pct": 10.0}),
    # fixed phone-grade IMU noise (2 mg, 0.07 deg/s RMS) instead of a share of the signal
    Case("40 km/h, phone IMU noise", "noise", {"speed_kmh": 40.0, "noise_pct": 0.0, "abs_noise": PHONE_NOISE}),
    Case("sensor at the body centre", "sensor", {"sensor_x_m": 0.0}),
    Case("sensor 3 m forward", "sensor", {"sensor_x_m": 3.0}),
    Case("standard-gauge-set2", "vehicle", {"vehicle": "standard-gauge-set2"}),
    Case("stop in the run", "speed profile", {"speed_kmh": _stop_profile_kmh()}),
    Case("curve mid-run, no line", "curve", {"extras": _curve_mid_run_extras()}),
]


@pytest.mark.parametrize("case", ACCEPTED_CONDITIONS, ids=lambda c: c.name)
def test_accepted_conditions_meet_the_target(case):
    _check(run_case(case, seed=1))


def _scaled(fields, factor):
    return {"scale": {f: factor for f in fields}}


PARAMETER_ERRORS = [
    Case("stiffness x1.2", "param", estimate_vehicle=_scaled(STIFFNESS, 1.2)),
    Case("stiffness x0.8", "param", estimate_vehicle=_scaled(STIFFNESS, 0.8)),
    Case("damping x0.8", "param", estimate_vehicle=_scaled(DAMPING, 0.8)),
    Case("car-body mass x1.2", "param", estimate_vehicle=_scaled(MASS, 1.2)),
]


@pytest.mark.parametrize("case", PARAMETER_ERRORS, ids=lambda c: c.name)
def test_20_percent_parameter_errors_do_not_destroy_the_estimate(case):
    _check(run_case(case, seed=1))


def test_uniform_scaling_of_all_parameters_changes_nothing():
    """M, C and K all x1.2: the equations of motion M q'' + C q' + K q = f(r) are the same divided
    by 1.2, so the estimate must be the nominal one (only the ratios are observable)."""
    every = STIFFNESS + DAMPING + MASS + BOGIE_MASS
    nominal = run_case(Case("nominal", "n"), seed=1)
    scaled = run_case(Case("all x1.2", "p", estimate_vehicle=_scaled(every, 1.2)), seed=1)
    _check(nominal)
    for ch in ("vertical", "lateral"):
        record(f"uniform scaling {ch}", {"d_rmsd": scaled[ch]["rmsd_pct"] - nominal[ch]["rmsd_pct"],
                                         "d_cc": scaled[ch]["cc"] - nominal[ch]["cc"],
                                         "d_gain": scaled[ch]["gain"] - nominal[ch]["gain"]}, {})
        # measured: identical to < 5e-5 points / 5e-5 (the factor cancels up to rounding)
        assert scaled[ch]["rmsd_pct"] == pytest.approx(nominal[ch]["rmsd_pct"], abs=0.01), ch
        assert scaled[ch]["cc"] == pytest.approx(nominal[ch]["cc"], abs=1e-4), ch
        assert scaled[ch]["gain"] == pytest.approx(nominal[ch]["gain"], abs=1e-4), ch


def test_down_run_on_a_curved_line_meets_the_target():
    """DEMO line S2 -> S1: two curves (R 400 m, 800 m), cant, a 60 km/h limit, placement on chainage."""
    _check(run_case(Case("DEMO down", "line", line="down"), seed=1), min_covered_m=2500.0)


# ----------------------------------------------------------------------------------------------
# cases that once failed: kept as regression tests
@pytest.mark.parametrize("seed", [
    1,
    3,  # crashed in detect_curves before its start guess was clipped to the bounds
])
def test_sensor_on_front_bogie(seed):
    """sensor.on = "front_bogie" is part of the spec (section 2).  Before commit 6aaecde the default
    4DOF estimator dropped the bogie gyro and silently returned a near-zero profile (RMSD 100 %)."""
    _check(run_case(Case("front bogie", "sensor", {"sensor_on": "front_bogie"}), seed=seed))


def test_run_starting_in_a_curve_without_a_line():
    # R = 600 m right-hand curve for the first 200 m, a 60 m linear exit ramp, then straight
    extras = _curve_at_start_extras()
    _check(run_case(Case("starts in a curve", "curve", {"extras": extras}), seed=1))


def test_less_noise_is_not_worse():
    """Noise-free data must not be analysed worse than noisy data (exact GNSS speed, so that only
    the IMU noise differs).  At commit 1c5b0bb this failed (vertical RMSD 12.2 % clean vs 4.7 % at
    5 % noise): R came from the 35-47.5 Hz floor of each signal, ~0 on clean data, so the filter
    fitted the 4DOF model exactly, model error and all; the estimator's model-error floor
    (``EstimatorOptions.min_noise_fraction``) addresses it."""
    clean = run_case(Case("noise 0 %", "noise", {"noise_pct": 0.0, "gnss_speed_noise_mps": 0.0}), seed=1)
    noisy = run_case(Case("noise 5 %", "noise", {"noise_pct": 5.0, "gnss_speed_noise_mps": 0.0}), seed=1)
    _check(clean)
    _check(noisy)
    for ch in ("vertical", "lateral"):
        # less measurement noise cannot make an optimal estimate worse; 2 points for model error
        assert clean[ch]["rmsd_pct"] <= noisy[ch]["rmsd_pct"] + 2.0, (ch, clean[ch]["rmsd_pct"], noisy[ch]["rmsd_pct"])


def _one_stop_kmh(dwell_s, fs_hz=100.0):
    """60 km/h, braking at 0.7 m/s^2 to a stop of dwell_s, away at 0.6 m/s^2, 10 s at 60 km/h."""
    dt, v = 1.0 / fs_hz, 60 / 3.6
    return 3.6 * np.concatenate([np.full(int(12 / dt), v), np.arange(v, 0, -0.7 * dt), np.zeros(int(round(dwell_s / dt))),
                                 np.arange(0, v, 0.6 * dt), np.full(int(10 / dt), v)])


@pytest.mark.parametrize("dwell_s", [15.0, 15.75])
def test_a_stop_does_not_lose_distance(tmp_path, dwell_s):
    """Exact GNSS speeds: the only distance error left is integration, far below the 0.25 m grid;
    the +-1 m position budget must also cover GNSS noise and several stops.  Measured -0.0003 m
    (15 s) and -0.0072 m (15.75 s); bound 0.03 m (before the fix of docs/robustness.md finding 2
    a stop lost up to 1.1 m)."""
    from trackscope.ingest.prepare import prepare_run
    from trackscope.ingest.metadata import read_sidecar
    from trackscope.simulate.run import simulate_run

    run = simulate_run(tmp_path / "stop.csv", speed_kmh=_one_stop_kmh(dwell_s), seed=1, gnss_speed_noise_mps=0.0)
    prepared = prepare_run(run["log"], read_sidecar(run["log"]))
    resp = run["responses"]["vertical"]
    true_d = resp["distance_m"] - resp["distance_m"][0]
    piece = prepared.pieces[-1]
    err_m = float(piece.distance_m[-1] - np.interp(piece.t_s[-1], resp["t_s"], true_d))
    record(f"distance error after a {dwell_s} s stop", {"err_m": err_m}, {"max_abs_m": 0.03})
    assert abs(err_m) <= 0.03, f"distance error after one stop {err_m:+.3f} m"
