"""Fast robustness regressions from the `trackscope bench robustness` matrix.

Each case simulates a 1 km run (6DOF response model, FRA class 4, seed 1), analyses it with the
default pipeline exactly as a user would, and scores ``vertical_mm`` / ``lateral_mm`` against the
spec-band-limited truth below the sensor over the run less 50 m at each end, uncorrected
(:func:`trackscope.bench.robustness.run_case`).

Bounds, and where they come from:

* ``TARGET_RMSD_PCT = 33``: the dissertation's own simulated result for Approach (a) with car-body
  acceleration + rate (Table 3.5: vertical 33.4 %; Table 3.7 lateral 11.1 %).  A condition the
  spec says the analyser accepts (50-1000 Hz, any speed, other presets, sensor anywhere on the
  body, stops) must not be worse than that.  ``TARGET_CC = 0.95`` is what RMSD 33 % allows for a
  well-scaled estimate (CC ~ sqrt(1 - RMSD^2) = 0.94 for an error uncorrelated with the truth).
* ``PARAM_RMSD_PCT = 40``, ``PARAM_CC = 0.9`` for +-20 % wrong stiffness / damping / mass: above
  the body modes the receptance scales with 1/m, below them with 1/k, so a 20 % parameter error
  gives up to ~20 % relative error across most of the band; added in quadrature to the 33 % target
  that is sqrt(33^2 + 20^2) = 39 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from trackscope.bench.robustness import DAMPING, MASS, STIFFNESS, Case, _stop_profile_kmh, run_case

TARGET_RMSD_PCT = 33.0
TARGET_CC = 0.95
PARAM_RMSD_PCT = 40.0
PARAM_CC = 0.90
BOGIE_MASS = ("bogie_mass_kg", "bogie_pitch_inertia_kg_m2", "bogie_yaw_inertia_kg_m2")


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
    Case("sensor at the body centre", "sensor", {"sensor_x_m": 0.0}),
    Case("sensor 3 m forward", "sensor", {"sensor_x_m": 3.0}),
    Case("standard-gauge-set2", "vehicle", {"vehicle": "standard-gauge-set2"}),
    Case("stop in the run", "speed profile", {"speed_kmh": _stop_profile_kmh()}),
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
# known failures (strict xfail: the test turns red the moment the behaviour changes)
@pytest.mark.xfail(strict=True, reason=(
    "BROKEN: sensor.on='front_bogie' (allowed by spec section 2). estimator._sensors_for drops the "
    "bogie gyro for the default 4DOF model (its bogies have no rotation DOF), leaving one bogie "
    "accelerometer, which docs/estimation-models.md ('no single sensor suffices') says is "
    "unobservable; pipeline.analyze_run does not check this and silently returns a near-zero profile "
    "(SD 0.3 mm vs 4.9 mm, RMSD 100 %, CC 0.25/0.05). Other seeds crash in ingest/curves.py "
    "detect_curves (see the curve test); AnalysisOptions(model='6dof') raises SteadyStateError."))
def test_sensor_on_front_bogie():
    _check(run_case(Case("front bogie", "sensor", {"sensor_on": "front_bogie"}), seed=1), TARGET_RMSD_PCT, TARGET_CC)


@pytest.mark.xfail(strict=True, reason=(
    "BROKEN: an unreferenced run (no line) that starts in a curve crashes with 'ValueError: Initial "
    "guess is outside of provided bounds' in ingest/curves.py detect_curves: "
    "p0 = [xa - 40, xa + 40, ...] is not clipped to the fit window [x[0], x[-1]] that bounds "
    "least_squares, so any curve within 40 m of either end of the run raises."))
def test_run_starting_in_a_curve_without_a_line():
    v_mps, fs_hz, length_m = 90 / 3.6, 100.0, 1000.0
    n = int(np.ceil(length_m / v_mps * fs_hz)) + 1
    s = np.arange(n) / fs_hz * v_mps
    # R = 600 m right-hand curve for the first 200 m, then a 60 m linear exit ramp
    kappa = np.where(s < 200.0, 1 / 600, np.clip(1 - (s - 200.0) / 60.0, 0.0, 1.0) / 600)
    extras = {"extra_yaw_rate_rps": v_mps * kappa, "extra_lateral_acc_mps2": v_mps**2 * kappa}
    row = run_case(Case("starts in a curve", "curve", {"extras": extras}), seed=1)
    assert row["error"] is None, row["error"]
    # the curving response must be removed: the straight part must meet the target at least
    for ch in ("vertical", "lateral"):
        assert row[ch]["cc"] >= TARGET_CC, ch


@pytest.mark.xfail(strict=True, reason=(
    "SUSPECT: noise-free data are analysed WORSE than 5 %-noise data (seed 1, exact GNSS speed: "
    "vertical RMSD ~12 % vs ~5 %). estimator.estimate_channel sets R from noise_floor(), the "
    "35-47.5 Hz floor of each signal; on clean data that is ~1e-6 rad/s (clamped floor) so the filter "
    "trusts the 4DOF model exactly and the 6DOF/wheelbase model error goes straight into the profile. "
    "A very clean logger (quantisation-limited IMU) is a recording the analyser must accept."))
def test_less_noise_is_not_worse():
    clean = run_case(Case("noise 0 %", "noise", {"noise_pct": 0.0, "gnss_speed_noise_mps": 0.0}), seed=1)
    noisy = run_case(Case("noise 5 %", "noise", {"noise_pct": 5.0, "gnss_speed_noise_mps": 0.0}), seed=1)
    for ch in ("vertical", "lateral"):
        # less measurement noise cannot make an optimal estimate worse; 2 points for model error
        assert clean[ch]["rmsd_pct"] <= noisy[ch]["rmsd_pct"] + 2.0, (ch, clean[ch]["rmsd_pct"], noisy[ch]["rmsd_pct"])
