"""Filters, FRA PSD, generator and statistics of the track layer."""

import math

import numpy as np
import pytest
from scipy import integrate, signal

from trackscope.track import filters, generator, psd, stats


# ---------------------------------------------------------------- filters
def test_bandpass_passes_band_and_rejects_outside():
    grid = 0.25
    x = np.arange(0, 3000, grid)
    inband = np.sin(2 * np.pi * x / 20.0)
    short = np.sin(2 * np.pi * x / 2.0)
    long_ = np.sin(2 * np.pi * x / 400.0)
    y = filters.bandpass_distance(inband + short + long_, grid)
    core = slice(2000, -2000)  # away from the edge transients
    assert np.max(np.abs(y[core] - inband[core])) < 0.03


def test_bandpass_matches_scipy_definition_and_handles_nan_runs():
    rng = np.random.default_rng(3)
    v = rng.normal(size=4000)
    b, a = signal.butter(4, [1 / 60, 1 / 6], btype="bandpass", fs=4.0)
    ref = signal.filtfilt(b, a, v[:2500])
    v2 = v.copy()
    v2[2500:2510] = np.nan  # a gap
    v2[3990:] = np.nan
    v2[3980] = np.nan  # isolates the run 3981..3989 (9 samples): shorter than the padding -> NaN
    y = filters.bandpass_distance(v2, 0.25)
    np.testing.assert_allclose(y[:2500], ref, rtol=0, atol=1e-12)
    assert np.all(np.isnan(y[2500:2510]))
    assert np.all(np.isnan(y[3981:3990]))
    assert np.all(np.isfinite(y[2510:3980]))


def test_resample_to_grid_linear_and_gaps():
    d = np.array([0.0, 0.1, 0.1, 0.6, 1.0, 5.0, 5.3])
    v = np.array([0.0, 1.0, 3.0, 7.0, np.nan, 50.0, 53.0])
    g, y = filters.resample_to_grid(d, v, grid_m=0.25, max_gap_m=2.0)
    np.testing.assert_allclose(g[:3], [0.0, 0.25, 0.5])
    # duplicate distance 0.1 averaged to 2.0; at 0.25: 2 + (0.15/0.5)*5 = 3.5
    assert y[1] == pytest.approx(3.5)
    assert g[4] == 1.0 and np.isnan(y[4])  # the sample at 1.0 is NaN
    assert np.all(np.isnan(y[(g > 1.0) & (g < 5.0)]))  # 4 m gap > max_gap_m
    assert y[g == 5.25][0] == pytest.approx(52.5)


# ---------------------------------------------------------------- PSD
def test_published_forms():
    om = np.array([0.1, 0.5, 2.0])
    p = psd.FRA_CLASSES[4]
    expect = 0.25 * 0.5376 * 0.8245**2 / (om**2 * (om**2 + 0.8245**2))
    np.testing.assert_allclose(psd.fra_psd_published(om, 4), expect)
    np.testing.assert_allclose(psd.fra_psd(om, 4), expect * 1e-4)
    d = psd.DISSERTATION_TABLE_3_2[4]
    expect_d = 2.39e-5 * 0.825**2 / ((om**2 + 0.0206**2) * (om**2 + 0.825**2))
    np.testing.assert_allclose(psd.fra_psd(om, 4, convention="dissertation"), expect_d / (2 * np.pi))
    assert d.A_v == d.A_a
    # per-cycle/m form integrates to the same variance as the per-rad/m form
    v1, _ = integrate.quad(lambda o: psd.fra_psd(o, 3, "lateral"), 2 * np.pi / 60, 2 * np.pi / 6)
    v2, _ = integrate.quad(lambda f: psd.fra_psd_cpm(f, 3, "lateral"), 1 / 60, 1 / 6)
    assert v1 == pytest.approx(v2, rel=1e-8)


def test_class_ordering_and_errors():
    f = np.array([0.05])
    vals = [psd.fra_psd_cpm(f, c)[0] for c in range(1, 7)]
    assert all(a > b for a, b in zip(vals, vals[1:]))  # class 6 is the smoothest
    with pytest.raises(ValueError):
        psd.fra_psd(1.0, 2, convention="dissertation")


@pytest.mark.parametrize("cls", [2, 3, 4, 6])
def test_nearest_class_recovers_generating_class(cls):
    x, r = generator.generate_profile(4000, 0.25, cls, seed=cls, convention="fra-standard",
                                      wavelength_range_m=(2.0, 300.0))
    out = psd.profile_psd(r, 0.25, units="m", kind="vertical", bandpassed=False)
    assert out["fra_class"] == cls
    # the same after the defined 6-60 m filter (the fit compensates the filter's roll-off)
    filt = psd.profile_psd(filters.bandpass_distance(r, 0.25), 0.25, units="m", kind="vertical")
    assert filt["fra_class"] == cls and filt["fra_fit_filter_compensated"]
    assert out["psd_unit"] == "mm^2/(cycle/m)"
    assert len(out["freq_cpm"]) == len(out["psd"]) > 20
    assert set(out["class_curves"]) == {"1", "2", "3", "4", "5", "6"}


def test_welch_level_matches_model():
    # Welch of a generated profile matches the one-sided per-cycle/m model over the band (within ~2 dB)
    x, r = generator.generate_profile(8000, 0.25, 4, seed=11, convention="dissertation")
    f, p, n = psd.welch_psd(r, 0.25)
    m = (f >= 1 / 60) & (f <= 1 / 6)
    ratio_db = 10 * np.log10(np.mean(p[m] / psd.fra_psd_cpm(f[m], 4, convention="dissertation")))
    assert abs(ratio_db) < 1.0


# ---------------------------------------------------------------- generator
@pytest.mark.parametrize("convention,cls", [("dissertation", 4), ("fra-standard", 5)])
def test_generator_variance_matches_psd_integral(convention, cls):
    band = (2.0, 100.0)
    theory = generator.profile_variance_m2(cls, "vertical", convention, band)
    # the discrete spectrum: sum of A_n^2 (= E[r^2] of eq. 3.22) equals the PSD integral
    om, amp = generator.spectral_amplitudes(4000, 0.25, cls, "vertical", convention, band)
    assert np.sum(amp**2) == pytest.approx(theory, rel=0.01)
    # and the realised profiles have that variance (mean over seeds; each is a random sample)
    var = np.mean([generator.generate_profile(4000, 0.25, cls, seed=s, convention=convention,
                                              wavelength_range_m=band)[1].var() for s in range(6)])
    assert var == pytest.approx(theory, rel=0.1)


def test_generator_fft_equals_cosine_sum():
    # the FFT evaluation is exactly eq. 3.22 with the returned components
    x, r = generator.generate_profile(300, 0.25, 4, seed=np.random.default_rng(9),
                                      wavelength_range_m=(1.0, 100.0))
    om, amp = generator.spectral_amplitudes(300, 0.25, 4, wavelength_range_m=(1.0, 100.0))
    phase = np.random.default_rng(9).uniform(0, 2 * np.pi, size=om.size)
    direct = np.sqrt(2) * np.cos(np.outer(x, om) + phase) @ amp
    np.testing.assert_allclose(r, direct, atol=1e-12)


def test_generator_variance_statistical_and_direct_method():
    band = (1.0, 50.0)
    theory = generator.profile_variance_m2(4, "lateral", "dissertation", band)
    var_fft = np.mean([generator.generate_profile(3000, 0.25, 4, "lateral", seed=s,
                                                  wavelength_range_m=band)[1].var() for s in range(8)])
    assert var_fft == pytest.approx(theory, rel=0.1)
    var_dir = np.mean([generator.generate_profile(1000, 0.25, 4, "lateral", seed=s, method="direct",
                                                  n_frequencies=1000, wavelength_range_m=band)[1].var()
                       for s in range(4)])
    # direct (eq. 3.25 as printed) also carries components below Omega_l and the S(0) terms
    theory_dir = theory + generator.profile_variance_m2(4, "lateral", "dissertation", (50.0, 1e9))
    assert var_dir == pytest.approx(theory_dir, rel=0.35)


def test_generator_reproducible_and_grid():
    x1, r1 = generator.generate_profile(500, 0.25, 4, seed=42)
    x2, r2 = generator.generate_profile(500, 0.25, 4, seed=42)
    _, r3 = generator.generate_profile(500, 0.25, 4, seed=43)
    assert x1.size == 2001 and x1[-1] == 500.0
    np.testing.assert_array_equal(r1, r2)
    assert not np.allclose(r1, r3)
    with pytest.raises(ValueError):
        generator.generate_profile(100, 0.5, 4, wavelength_range_m=(0.5, 300))


# ---------------------------------------------------------------- statistics
def test_metrics_definitions():
    ref = np.array([1.0, -2.0, 3.0, np.nan, 0.5])
    est = np.array([1.5, -2.0, 2.0, 7.0, np.nan])
    r, e = ref[:3], est[:3]
    assert stats.rmse(ref, est) == pytest.approx(math.sqrt((0.25 + 0 + 1) / 3))
    assert stats.rmsd_pct(ref, est) == pytest.approx(math.sqrt(1.25 / 14) * 100)
    assert stats.cc(ref, est) == pytest.approx(np.corrcoef(r, e)[0, 1])
    assert stats.cc(ref, -2 * ref + 1) == pytest.approx(-1.0)


def test_regression_gain_sees_amplitude_errors_that_cc_does_not():
    rng = np.random.default_rng(3)
    ref = rng.standard_normal(4000)
    noise = 0.3 * rng.standard_normal(4000)
    # slope of the estimate on the reference: scale and offset of the estimate do not hide it
    assert stats.regression_gain(ref, 0.8 * ref + 2.0) == pytest.approx(0.8)
    assert stats.cc(ref, 0.8 * ref) == pytest.approx(1.0)
    # noise independent of the reference leaves the gain (not the CC) unbiased
    assert stats.regression_gain(ref, ref + noise) == pytest.approx(
        np.polyfit(ref, ref + noise, 1)[0], rel=1e-12)
    with_nan = np.r_[ref[:10], np.nan]
    assert stats.regression_gain(with_nan, np.r_[3 * ref[:10], 5.0]) == pytest.approx(3.0)
    assert math.isnan(stats.regression_gain(np.ones(5), np.arange(5.0)))
    assert stats.compare(ref, 0.8 * ref)["gain"] == pytest.approx(0.8)


def test_segment_sd():
    d = np.arange(0, 450, 0.25) + 100.0  # 100..549.75
    v = np.where(d < 200, 1.0, np.sin(d))
    v[(d >= 400) & (d < 560)] = np.nan
    segs = stats.segment_sd(d, v)
    assert [s["start_m"] for s in segs] == [0.0, 200.0, 400.0]
    assert segs[0]["sd"] == pytest.approx(0.0)
    assert segs[1]["sd"] == pytest.approx(np.std(np.sin(d[(d >= 200) & (d < 400)]), ddof=1))
    assert segs[2]["sd"] is None and segs[2]["n_valid"] == 0


def test_hilbert_diagnostic_is_labelled_and_hides_shift():
    x = np.arange(0, 1000, 0.25)
    ref = np.sin(2 * np.pi * x / 25)
    shifted = np.sin(2 * np.pi * (x - 3.0) / 25)  # 3 m position error
    plain_cc = stats.cc(ref, shifted)
    diag = stats.hilbert_phase_corrected_DIAGNOSTIC(ref, shifted)
    assert "DIAGNOSTIC" in diag["label"] and "not an accuracy" in diag["label"]
    assert plain_cc < 0.75
    assert diag["DIAGNOSTIC_metrics"]["cc"] > 0.99  # the phase error has been erased


@pytest.mark.parametrize("n, nperseg", [(360_000, 1024), (5000, 1024), (1024, 1024), (3001, 257), (70, 64), (9, 2)])
def test_welch_density_is_scipy_welch(n, nperseg):
    # the fast Welch must return what scipy.signal.welch returns with its defaults, bin for bin
    # (odd and even segment lengths, one segment, a tail shorter than a step, a non-zero mean)
    import scipy.signal

    x = np.random.default_rng(n).normal(3.0, 2.0, n) + np.sin(np.arange(n) * 0.3)
    f_ref, p_ref = scipy.signal.welch(x, fs=100.0, nperseg=nperseg)
    f, p = psd.welch_density(x, 100.0, nperseg)
    np.testing.assert_allclose(f, f_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(p, p_ref, rtol=1e-10, atol=1e-14 * p_ref.max())


def test_welch_density_refuses_short_input():
    with pytest.raises(ValueError, match="nperseg"):
        psd.welch_density(np.ones(10), 1.0, 16)
