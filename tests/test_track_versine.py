"""Chord versine / mid-chord offset and the band-limited restoration filter."""

import numpy as np
import pytest
from scipy import fft as sp_fft

from trackscope.track import filters, generator, stats
from trackscope.track.versine import (FT_M, band_window, mid_chord_offset, restore_from_versine,
                                      versine, versine_transfer)

GRID = 0.25


def _gain(wavelength_m, chord_m, grid=GRID, length=2000.0):
    """Measured gain of the chord operator on a sinusoid (least-squares amplitude)."""
    x = np.arange(0, length, grid)
    q = np.sin(2 * np.pi * x / wavelength_m)
    p = mid_chord_offset(q, grid, chord_m)
    m = np.isfinite(p)
    return float(np.dot(p[m], q[m]) / np.dot(q[m], q[m]))


@pytest.mark.parametrize("lam", [3.0, 3.3333333, 5.0, 6.0, 7.5, 10.0, 15.0, 20.0, 30.0, 40.0, 70.0])
def test_10m_versine_transfer_equals_1_minus_cos(lam):
    expected = 1 - np.cos(10 * np.pi / lam)
    assert versine_transfer(lam, 10.0) == pytest.approx(expected)
    assert _gain(lam, 10.0) == pytest.approx(expected, abs=2e-3)


def test_published_gain_values():
    # standards-reference.md: H = 0.5 at 6 m and 30 m, 1.5 at 7.5 and 15 m, 2 at 10 m, 0 at 5 m
    lam = np.array([5.0, 6.0, 7.5, 10.0, 15.0, 30.0])
    np.testing.assert_allclose(versine_transfer(lam), [0, 0.5, 1.5, 2.0, 1.5, 0.5], atol=1e-12)


@pytest.mark.parametrize("chord_ft", [31.0, 62.0])
@pytest.mark.parametrize("lam", [12.0, 25.0, 50.0])
def test_us_chords_off_grid_interpolated(chord_ft, lam):
    c = chord_ft * FT_M
    assert _gain(lam, c) == pytest.approx(1 - np.cos(np.pi * c / lam), abs=0.01)


def test_versine_definition_and_ends():
    q = np.zeros(201)
    q[100] = 4.0
    p = versine(q, GRID, 10.0)  # half chord = 20 samples
    assert np.all(np.isnan(p[:20])) and np.all(np.isnan(p[-20:]))
    assert p[100] == 4.0 and p[80] == -2.0 and p[120] == -2.0
    assert np.count_nonzero(p[20:-20]) == 3


def test_restoration_returns_band_limited_profile():
    x, q = generator.generate_profile(3000, GRID, 4, seed=7)
    v = versine(q, GRID, 10.0)
    r = restore_from_versine(v, GRID, 10.0, band_m=(6.0, 60.0))
    # the band-limited truth: same window applied to the true profile's spectrum
    seg = q - q.mean()
    n_fft = sp_fft.next_fast_len(seg.size + 2000)
    f = sp_fft.rfftfreq(n_fft, GRID)
    q_bl = sp_fft.irfft(sp_fft.rfft(seg, n_fft) * band_window(f, (6.0, 60.0)), n_fft)[: seg.size]
    core = slice(800, -800)  # 200 m from the ends
    err = stats.rmsd_pct(q_bl[core], r[core])
    assert err < 1.0, err  # measured ~0.1-0.2 %
    # after the project's Butterworth 6-60 m filter, restored and true profiles agree closely; not
    # exactly, because the Butterworth skirts pass some 4.5-5.5 m content that W removes
    s = slice(400, -400)
    r_f = filters.bandpass_distance(r[s], GRID)
    q_f = filters.bandpass_distance(q[s], GRID)
    assert stats.cc(q_f, r_f) > 0.99
    assert stats.rmsd_pct(filters.bandpass_distance(q_bl[s], GRID), r_f) < 1.0


def test_restoration_of_a_sinusoid_in_band_is_exact():
    x = np.arange(0, 2000, GRID)
    q = 3.0 * np.cos(2 * np.pi * x / 20.0)
    r = restore_from_versine(versine(q, GRID), GRID)
    core = slice(1000, -1000)  # 250 m from the ends
    assert np.max(np.abs(r[core] - q[core])) < 0.03  # 1 % of the 3.0 amplitude
    r2 = restore_from_versine(versine(q, GRID), GRID, blank_edges_m=100.0)
    assert np.all(np.isnan(r2[:420])) and np.isfinite(r2[421])


def test_restoration_rejects_band_through_a_zero():
    with pytest.raises(ValueError):
        restore_from_versine(np.zeros(1000), GRID, 10.0, band_m=(4.0, 60.0))


def test_restoration_nan_runs():
    x, q = generator.generate_profile(1500, GRID, 5, seed=1)
    v = versine(q, GRID)
    v[3000:3010] = np.nan
    r = restore_from_versine(v, GRID)
    assert np.all(np.isnan(r[3000:3010]))
    assert np.isfinite(r[2000]) and np.isfinite(r[4000])
