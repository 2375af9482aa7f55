"""Fast robustness regressions from the `trackscope bench robustness` matrix.

Each case simulates a 1 km run (6DOF response model, FRA class 4, seed 1), analyses it with the
default pipeline exactly as a user would, and scores ``vertical_mm`` / ``lateral_mm`` against the
spec-band-limited truth below the sensor over the run less 50 m at each end, uncorrected
(:func:`trackscope.bench.robustness.run_case`).

Bounds, and where they come from:

* ``TARGET_RMSD_PCT = 33``: the dissertation's own simulated result for Approach (a) with car-body
  acceleration + rate (Table 3.5: vertical 33.4 %; Table 3.7 lateral 11.1 %).  A condition the
  spec says the analyser accepts (50-1000 Hz, any speed, other presets, sensor anywhere on the
  body or on the front bogie, stops, curves, a phone's absolute noise at 40 km/h) must not be
  worse than that.  ``TARGET_CC = 0.95`` is what RMSD 33 % allows for a
  well-scaled estimate (CC ~ sqrt(1 - RMSD^2) = 0.94 for an error uncorrelated with the truth).
* ``PARAM_RMSD_PCT = 40``, ``PARAM_CC = 0.9`` for +-20 % wrong stiffness / damping / mass: above
  the body modes the receptance scales with 1/m, below them with 1/k, so a 20 % parameter error
  gives up to ~20 % relative error across most of the band; added in quadrature to the 33 % target
  that is sqrt(33^2 + 20^2) = 39 %.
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

TARGET_RMSD_PCT = 33.0
TARGET_CC = 0.95
PARAM_RMSD_PCT = 40.0
PARAM_CC = 0.90


def _check(row, rmsd_max, cc_min):
    assert row["error"] is None, f"{row['case']}: analysis failed: {row['error']}"
    for ch in ("vertical", "lateral"):
        s = row[ch]
        assert s["covered_m"] > 500.0, f"{row['case']} {ch}: only {s['covered_m']} m scored"
        assert s["rmsd_pct"] <= rmsd_max, f"{row['case']} {ch}: RMSD {s['rmsd_pct']:.1f} % > {rmsd_max} %"
        assert s["cc"] >= cc_min, f"{row['case']} {ch}: CC {s['cc']:.3f} < {cc_min}"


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
    _check(run_case(case, seed=1), TARGET_RMSD_PCT, TARGET_CC)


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
    _check(run_case(case, seed=1), PARAM_RMSD_PCT, PARAM_CC)


def test_uniform_scaling_of_all_parameters_changes_nothing():
    """M, C and K all x1.2: the equations of motion M q'' + C q' + K q = f(r) are the same divided
    by 1.2, so the estimate must be the nominal one (only the ratios are observable)."""
    every = STIFFNESS + DAMPING + MASS + BOGIE_MASS
    nominal = run_case(Case("nominal", "n"), seed=1)
    scaled = run_case(Case("all x1.2", "p", estimate_vehicle=_scaled(every, 1.2)), seed=1)
    for ch in ("vertical", "lateral"):
        assert scaled[ch]["rmsd_pct"] == pytest.approx(nominal[ch]["rmsd_pct"], abs=0.3), ch
        assert scaled[ch]["cc"] == pytest.approx(nominal[ch]["cc"], abs=0.002), ch


def test_down_run_on_a_curved_line_meets_the_target():
    """DEMO line S2 -> S1: two curves (R 400 m, 800 m), cant, a 60 km/h limit, placement on chainage."""
    _check(run_case(Case("DEMO down", "line", line="down"), seed=1), TARGET_RMSD_PCT, TARGET_CC)


# ----------------------------------------------------------------------------------------------
# cases that once failed: kept as regression tests
@pytest.mark.parametrize("seed", [
    1,
    3,  # crashed in detect_curves before its start guess was clipped to the bounds
])
def test_sensor_on_front_bogie(seed):
    """sensor.on = "front_bogie" is part of the spec (section 2).  Before commit 6aaecde the default
    4DOF estimator dropped the bogie gyro and silently returned a near-zero profile (RMSD 100 %)."""
    _check(run_case(Case("front bogie", "sensor", {"sensor_on": "front_bogie"}), seed=seed), TARGET_RMSD_PCT, TARGET_CC)


def test_run_starting_in_a_curve_without_a_line():
    # R = 600 m right-hand curve for the first 200 m, a 60 m linear exit ramp, then straight
    extras = _curve_at_start_extras()
    row = run_case(Case("starts in a curve", "curve", {"extras": extras}), seed=1)
    assert row["error"] is None, row["error"]
    # the curving response must be removed: the straight part must meet the target at least
    for ch in ("vertical", "lateral"):
        assert row[ch]["cc"] >= TARGET_CC, ch


def test_less_noise_is_not_worse():
    """Noise-free data must not be analysed worse than noisy data (exact GNSS speed, so that only
    the IMU noise differs).  At commit 1c5b0bb this failed (vertical RMSD 12.2 % clean vs 4.7 % at
    5 % noise): R came from the 35-47.5 Hz floor of each signal, ~0 on clean data, so the filter
    fitted the 4DOF model exactly, model error and all; the estimator's model-error floor
    (``EstimatorOptions.min_noise_fraction``) addresses it."""
    clean = run_case(Case("noise 0 %", "noise", {"noise_pct": 0.0, "gnss_speed_noise_mps": 0.0}), seed=1)
    noisy = run_case(Case("noise 5 %", "noise", {"noise_pct": 5.0, "gnss_speed_noise_mps": 0.0}), seed=1)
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
    the +-1 m position budget must also cover GNSS noise and several stops."""
    from trackscope.ingest.prepare import prepare_run
    from trackscope.ingest.metadata import read_sidecar
    from trackscope.simulate.run import simulate_run

    run = simulate_run(tmp_path / "stop.csv", speed_kmh=_one_stop_kmh(dwell_s), seed=1, gnss_speed_noise_mps=0.0)
    prepared = prepare_run(run["log"], read_sidecar(run["log"]))
    resp = run["responses"]["vertical"]
    true_d = resp["distance_m"] - resp["distance_m"][0]
    piece = prepared.pieces[-1]
    err_m = float(piece.distance_m[-1] - np.interp(piece.t_s[-1], resp["t_s"], true_d))
    assert abs(err_m) <= 0.25, f"distance error after one stop {err_m:+.2f} m"
