"""Vehicle calibration (issue 14): likelihood, identifiability, pooling, reference-based fits.

Simulated runs: 6DOF responses (``trackscope.simulate``) of cars that differ from their preset, FRA
class 4, 90 km/h, 5 % noise.  Bounds are measured values plus a margin (docs/calibration.md).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from trackscope.estimation import calibration as cal
from trackscope.estimation import calibration_identifiability as ci
from trackscope.estimation.models import build_model
from trackscope.estimation.observability import analyze, candidate_sensors
from trackscope.estimation.params import load_vehicle
from trackscope.estimation.statespace import Sensor, build_state_space
from trackscope.simulate.responses import simulate_responses
from trackscope.track.generator import generate_profile
from trackscope.track.versine import band_window

PRESET = load_vehicle("narrow-gauge-local")
SPEED_MPS = 25.0
SENSOR_X_M = PRESET.half_car_body_base_m
#: "worn dampers" of the issue, in units of the preset's car-body mass (only ratios are identifiable)
WORN = {"vertical": {"k_s": 0.8, "c_s": 0.5, "I_c": 1.0, "k_p": 1.0, "c_p": 0.6},
        "lateral": {"k_s": 0.8, "c_s": 0.5, "I_c": 1.0, "k_p": 1.0, "c_p": 0.6}}


def worn_vehicle():
    v = PRESET
    for ch in ("vertical", "lateral"):
        v = cal.apply_multipliers(v, WORN[ch], ch)
    return v


def simulate(vehicle, channel, seed, length_m=2000.0):
    """Car-body acc/rate of a 6DOF run and the run's true profile (for reference fits)."""
    x, p = generate_profile(length_m + 200.0, 0.25, 4, channel, seed=seed)
    r = simulate_responses(build_model(vehicle, f"6dof-{channel}"), x, p, SPEED_MPS, 100.0, length_m=length_m,
                           noise_pct=5.0, seed=seed + 1000, start_m=20.0, sensor_x_m=SENSOR_X_M)
    return r, x, p


@pytest.fixture(scope="session")
def worn_runs():
    """Two seeds x two channels of the worn car."""
    veh = worn_vehicle()
    return {(ch, seed): simulate(veh, ch, seed) for ch in ("vertical", "lateral") for seed in (1, 2)}


def spectra_of(run, channel):
    r = run[0]
    return cal.channel_spectra(channel, r["sensor_acc_mps2"], r["rate_car_body_rps"], r["speed_mps"], 100.0,
                               sensor_x_m=SENSOR_X_M)


@pytest.fixture(scope="session")
def worn_fits(worn_runs):
    return {key: cal.fit_channel(spectra_of(run, key[0]), PRESET) for key, run in worn_runs.items()}


# --------------------------------------------------------------------------------------------
def test_likelihood_is_maximal_at_the_true_parameters(worn_runs):
    """With the model right (multipliers relative to the true car), the maximum of the Whittle
    likelihood over the secondary suspension and the inertia lies at the truth (within its standard
    errors and its likelihood-ratio region), and moving any of them 10 % away from the truth
    (nuisance re-fitted) lowers the likelihood."""
    true_car = worn_vehicle()
    keys = ("k_s", "c_s", "I_c")
    flat = cal.Prior((), np.zeros(0), np.zeros((0, 0)))
    gains, truth_vs_mle = [], []
    for ch in ("vertical", "lateral"):
        sp = spectra_of(worn_runs[(ch, 1)], ch)
        fit = cal.fit_channel(sp, true_car, keys, prior=flat)
        # within 3 standard errors and 6 % (measured: lateral c_s -4.8 %, 2.3 standard errors)
        assert np.all(np.abs(fit.log_multipliers) < 3.0 * fit.std_error), (ch, fit.multipliers(), fit.std_error)
        assert np.all(np.abs(fit.log_multipliers) < 0.06), (ch, fit.multipliers())
        at_truth = cal.fit_channel(sp, true_car, keys, screen=False, covariance=False,
                                   prior=cal.Prior(keys, np.zeros(3), np.eye(3) * 1e-14))
        assert fit.nll <= at_truth.nll + 1e-6
        truth_vs_mle.append((at_truth.nll, fit.nll))
        for key in keys:
            for factor in (0.9, 1.1):
                moved = cal.apply_multipliers(true_car, {key: factor}, ch)
                f = cal.fit_channel(sp, moved, keys, screen=False, covariance=False,
                                    prior=cal.Prior(keys, np.zeros(3), np.eye(3) * 1e-14))
                gains.append((f.nll - at_truth.nll, ch, key, factor))
    # every move away from the truth lowers the likelihood (measured: by 3.8 to 270 units) ...
    assert min(g[0] for g in gains) > 1.0, sorted(gains)[:3]
    # ... and the truth is inside the likelihood-ratio confidence region of the fit (chi2_3, 0.999)
    assert all(2 * (t - m) < 16.3 for t, m in truth_vs_mle), truth_vs_mle


def test_fit_recovers_parameters_within_intervals(worn_fits):
    """Default fit (secondary, inertia, primary with its weak prior) on 80 s runs: the secondary
    suspension and the inertia lie within 3 standard errors of the truth (measured |z| <= 2.4),
    the secondary stiffness and the inertia within 10 % (measured <= 8.5 %).  The primary is only
    partly identified on so short a run; its Laplace interval is looser (measured |z| <= 3.8 here;
    the benchmark measures the coverage of every parameter over many seeds)."""
    for (ch, seed), f in worn_fits.items():
        assert f.converged
        truth = np.log([WORN[ch][k] for k in f.keys])
        z = dict(zip(f.keys, (f.log_multipliers - truth) / f.std_error))
        assert all(abs(z[k]) < 3.0 for k in ("k_s", "c_s", "I_c")), ((ch, seed), z)
        assert all(abs(z[k]) < 4.5 for k in ("k_p", "c_p")), ((ch, seed), z)
        for key in ("k_s", "I_c"):
            i = f.keys.index(key)
            assert abs(f.log_multipliers[i] - truth[i]) < 0.1, ((ch, seed), key, math.exp(f.log_multipliers[i]))


def test_guard_uses_a_calibration_only_when_the_preset_is_contradicted(worn_runs):
    """The worn car contradicts its preset by thousands of log-likelihood units; a car that
    matches its preset does not pass the chi-square test (measured LR 2-14 for 5 parameters)."""
    veh = PRESET
    sp_w = {ch: spectra_of(worn_runs[(ch, 1)], ch) for ch in ("vertical", "lateral")}
    c_w = cal.calibrate(sp_w, PRESET)
    assert set(c_w.used_channels) == {"vertical", "lateral"}
    assert all(f.lr_statistic > 1000 for f in c_w.fits.values())
    sp_m = {ch: spectra_of(simulate(veh, ch, 3), ch) for ch in ("vertical", "lateral")}
    c_m = cal.calibrate(sp_m, PRESET)
    assert c_m.used_channels == ()
    assert c_m.vehicle == PRESET
    d = c_w.to_dict()
    v = d["channels"]["vertical"]
    assert v["used"] and "contradict" in v["reason"]
    modes = {m["mode"]: m for m in v["modes"]}
    # worn secondary dampers: the bounce damping ratio falls, its interval excludes the preset's
    lo, hi = modes["bounce"]["damping_interval95"]
    assert hi < modes["bounce"]["preset_damping_ratio"]
    assert lo <= modes["bounce"]["damping_ratio"] <= hi


def test_pooled_calibration_tightens_with_more_runs(worn_fits):
    """Pooling a vehicle's runs: two runs give a smaller standard error than either alone, and n
    copies of one run exactly 1/sqrt(n) of its data-determined standard errors (the prior is counted
    once); the pooled mean stays at the truth."""
    for ch in ("vertical", "lateral"):
        ests = [cal.RunEstimate.from_fit(worn_fits[(ch, s)], run_id=str(s)) for s in (1, 2)]
        two = cal.pool(ests)
        for key in ("k_s", "c_s", "I_c"):
            i = two.keys.index(key)
            assert two.std_error[i] < min(math.sqrt(e.cov[i, i]) for e in ests), (ch, key)
        i = [two.keys.index(k) for k in ("k_s", "I_c")]
        truth = np.log([WORN[ch][k] for k in two.keys])
        assert np.all(np.abs(two.mean[i] - truth[i]) < 0.1)  # measured 0.06
        one = cal.pool(ests[:1])
        assert np.allclose(one.mean, ests[0].mean, atol=1e-8)
        pooled = [cal.pool(ests[:1] * n) for n in (1, 2, 4)]
        Pd, _ = ests[0].data_information()
        _, P0 = ests[0].prior.on(ests[0].keys)
        for n, pe in zip((1, 2, 4), pooled):
            # the prior counts once, the data n times
            assert np.allclose(np.linalg.inv(pe.cov), n * Pd + P0, rtol=1e-6, atol=1e-6 * np.abs(Pd).max())
        for key in ("k_s", "c_s", "I_c"):
            i = two.keys.index(key)
            se = [pe.std_error[i] for pe in pooled]
            assert se[2] < se[1] < se[0] and se[2] / se[0] <= 0.75, (ch, key, se)


def test_a_run_of_another_car_contradicts_the_vehicle(worn_fits, worn_runs):
    """The preset car's run tested against the worn car's pooled calibration is flagged; a run of
    the worn car itself is not."""
    ch = "vertical"
    pooled = cal.pool([cal.RunEstimate.from_fit(worn_fits[(ch, 1)])])
    same = cal.consistency(cal.RunEstimate.from_fit(worn_fits[(ch, 2)]), pooled)
    assert not same.contradicts, same
    other_fit = cal.fit_channel(spectra_of(simulate(PRESET, ch, 4), ch), PRESET)
    other = cal.consistency(cal.RunEstimate.from_fit(other_fit), pooled)
    assert other.contradicts and other.largest in ("c_s", "k_s"), other


def test_reference_based_fit_recovers_known_parameters(worn_runs):
    """With the recording car's restored 6-60 m profile as the input, the secondary suspension and
    inertia come within 3 % (measured <= 1 %), the vertical primary damping within 25 % (measured
    1 %), and a 0.3 m placement offset is found."""
    for ch in ("vertical", "lateral"):
        r, x, p = worn_runs[(ch, 1)]
        fr = np.fft.rfftfreq(p.size, 0.25)
        ref = np.fft.irfft(np.fft.rfft(p) * band_window(fr), p.size)  # restoration band window
        prof = np.interp(r["distance_m"] + 0.3, x, ref)  # reference placed 0.3 m off
        sp = cal.reference_spectra(ch, r["sensor_acc_mps2"], r["rate_car_body_rps"], r["speed_mps"], prof, 100.0,
                                   sensor_x_m=SENSOR_X_M)
        f = cal.fit_reference(sp, PRESET)
        m = f.multipliers()
        for key in ("k_s", "c_s", "I_c"):
            assert abs(math.log(m[key] / WORN[ch][key])) < 0.03, (ch, key, m[key])
        if ch == "vertical":
            assert abs(math.log(m["c_p"] / WORN[ch]["c_p"])) < 0.25, m["c_p"]
        assert abs(f.nuisance["shift_m"][0] + 0.3) < 0.15, f.nuisance["shift_m"]
        assert f.lr_statistic > 1000


# --------------------------------------------------------------------------------------------
# identifiability
# --------------------------------------------------------------------------------------------
def test_only_ratios_are_identifiable():
    """Scaling every mass, stiffness and damping by one factor changes no acceleration or rate: with
    all parameters free the Jacobian has exactly one null direction, the all-equal one."""
    for model in ("4dof-vertical", "4dof-lateral"):
        r = ci.structural_identifiability(PRESET, model, ["car_body:acc@7.2", "car_body:rate"], reference=None)
        assert r.rank == len(r.keys) - 1
        null = r.null_directions[:, 0]
        assert np.allclose(np.abs(null), 1 / math.sqrt(len(r.keys)), atol=1e-6)
        # with the car-body mass as the scale, every ratio of the 4DOF model is identifiable
        r2 = ci.structural_identifiability(PRESET, model, ["car_body:acc@7.2", "car_body:rate"])
        assert r2.rank == len(r2.keys) and all(r2.identifiable.values())


def test_centred_accelerometer_alone_does_not_identify_the_pitch_inertia():
    """One accelerometer at the car-body centre cannot see pitch: the pitch inertia is not
    identifiable, as the observability analysis says pitch is not observable from it."""
    r = ci.structural_identifiability(PRESET, "4dof-vertical", ["car_body:acc"])
    assert not r.identifiable["I_c"]
    obs = analyze(build_state_space(build_model(PRESET, "4dof-vertical"), "a", [cbs for cbs in
                                    candidate_sensors(build_model(PRESET, "4dof-vertical"))
                                    if cbs.label == "car_body:acc"]))
    assert "theta_c_dot" not in obs.observable_states


@pytest.mark.parametrize("direction", ["vertical", "lateral"])
def test_identifiability_agrees_with_observability(direction):
    """Bogie pitch (yaw) couples to nothing the car body feels.  (1) For every subset of one to three
    of the 6DOF model's candidate sensors, the bogie inertia is identifiable only if the
    observability analysis finds a bogie pitch (yaw) rate observable.  (2) Added to the phone's
    car-body pair (accelerometer above the bogie, gyro), which identifies every other ratio, each
    subset of the bogie sensors makes it identifiable exactly when that rate is observable."""
    model = build_model(PRESET, f"6dof-{direction}")
    rot = "theta" if direction == "vertical" else "psi"
    bog = "t" if direction == "vertical" else "b"
    cands = candidate_sensors(model)

    def check(subset):
        obs = analyze(build_state_space(model, "a", subset), method="svd")
        observable = set(obs.observable_states)
        r = ci.structural_identifiability(PRESET, f"6dof-{direction}", subset)
        return r.identifiable["I_b"], bool({f"{rot}_{bog}1_dot", f"{rot}_{bog}2_dot"} & observable)

    n1 = 0
    for size in (1, 2, 3):
        for subset in itertools.combinations(cands, size):
            ident, rate_obs = check(subset)
            assert rate_obs or not ident, [s.label for s in subset]
            n1 += 1
    assert n1 == 41
    phone = [Sensor.parse(f"car_body:acc@{SENSOR_X_M}"), Sensor.parse("car_body:rate")]
    bogie = [s for s in cands if s.body != "car_body"]
    seen = set()
    for size in range(len(bogie) + 1):
        for subset in itertools.combinations(bogie, size):
            ident, rate_obs = check(phone + list(subset))
            assert ident == rate_obs, [s.label for s in subset]
            seen.add(ident)
    assert seen == {True, False}


def test_practical_identifiability_ranks_secondary_above_primary():
    """Expected standard errors for 200 s at 90 km/h: secondary and inertia to ~1 %, the primary
    suspension an order of magnitude worse (docs/calibration.md)."""
    for ch in ("vertical", "lateral"):
        se = ci.practical_identifiability(PRESET, ch, duration_s=200.0, keys=cal.DEFAULT_KEYS)
        assert max(se["k_s"], se["c_s"], se["I_c"]) < 0.1, se
        assert min(se["k_p"], se["c_p"]) > 3 * max(se["k_s"], se["c_s"]), se


def test_spectra_round_trip_and_bad_input():
    r, _, _ = simulate(PRESET, "vertical", 5, length_m=800.0)
    sp = spectra_of((r,), "vertical")
    back = cal.ChannelSpectra.from_dict(sp.to_dict())
    assert len(back.segments) == len(sp.segments)
    assert np.allclose(back.segments[0].periodogram, sp.segments[0].periodogram)
    with pytest.raises(ValueError):
        cal.channel_spectra("sideways", r["sensor_acc_mps2"], r["rate_car_body_rps"], r["speed_mps"], 100.0,
                            sensor_x_m=7.2)
    with pytest.raises(ValueError):
        cal.fit_channel(cal.ChannelSpectra("vertical", 100.0, 7.2), PRESET)
