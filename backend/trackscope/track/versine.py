"""Chord versine / mid-chord offset (eq. 5.1) and band-limited restoration of the true waveform.

Mid-chord offset for a chord of length ``c`` (the Japanese 10 m chord versine is c = 10 m; US
49 CFR 213 uses 31 ft = 9.4488 m and 62 ft = 18.8976 m chords)::

    p(x) = q(x) - (q(x - c/2) + q(x + c/2)) / 2

For ``q = exp(i 2 pi x / lambda)`` this gives ``p = H q`` with the real, zero-phase transfer
function ``H(lambda) = 1 - cos(pi c / lambda)`` (0 at lambda = c/2, c/4, ...; 2 at lambda = c,
c/3, ...).

Restoration (section 5.2.1.6): the inverse ``1/H`` is infinite at the zeros of H and grows like
``2 lambda^2 / (pi c)^2`` at long wavelengths, so only a band-limited inverse is possible.
:func:`restore_from_versine` multiplies the spectrum of the versine by ``W(f) / H(f)`` where ``W``
is 1 inside the band and falls to 0 with raised-cosine tapers outside it (to 90 m and 5.45 m
for the default 6-60 m band), then transforms
back (FFT, zero phase).  The result is the profile band-limited by ``W`` (see :func:`band_window`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import fft as sp_fft

from .filters import DEFAULT_BAND_M
from .runs import finite_runs

__all__ = [
    "FT_M",
    "band_window",
    "mid_chord_offset",
    "restore_from_versine",
    "versine",
    "versine_transfer",
]

#: One international foot, m.
FT_M = 0.3048


def mid_chord_offset(profile, grid_m, chord_m):
    """Mid-chord offset of a profile for any chord length.

    Parameters
    ----------
    profile : array_like, shape (n,)
        Profile q on a uniform grid (any unit; output in the same unit); NaN propagates.
    grid_m : float
        Grid spacing, m.
    chord_m : float
        Chord length c, m.  When ``c/2`` is not a multiple of the grid, ``q(x +- c/2)`` is linearly
        interpolated between grid points (slight extra smoothing of wavelengths near 4 grid steps).

    Returns
    -------
    ndarray, shape (n,)
        ``p(x) = q(x) - (q(x - c/2) + q(x + c/2)) / 2``; NaN where ``x +- c/2`` leaves the record.
    """
    q = np.asarray(profile, dtype=float)
    n = q.size
    h = 0.5 * float(chord_m) / float(grid_m)  # half chord in samples
    out = np.full(n, np.nan)
    k = int(math.floor(h + 1e-9))
    frac = h - k
    if abs(frac) < 1e-9 or abs(frac - 1) < 1e-9:
        k = int(round(h))
        if 2 * k >= n:
            return out
        out[k:n - k] = q[k:n - k] - 0.5 * (q[: n - 2 * k] + q[2 * k:])
        return out
    # Linear interpolation at i +- h: needs samples i-k-1 .. i+k+1.
    lo = k + 1
    if 2 * lo >= n:
        return out
    i = np.arange(lo, n - lo)
    behind = (1 - frac) * q[i - k] + frac * q[i - k - 1]
    ahead = (1 - frac) * q[i + k] + frac * q[i + k + 1]
    out[lo:n - lo] = q[lo:n - lo] - 0.5 * (behind + ahead)
    return out


def versine(profile, grid_m, chord_m=10.0):
    """Chord versine (eq. 5.1); 10 m chord by default.  See :func:`mid_chord_offset`.

    Parameters
    ----------
    profile : array_like, shape (n,)
    grid_m : float
        Grid spacing, m.
    chord_m : float
        Chord length, m.

    Returns
    -------
    ndarray, shape (n,)
        Versine, same unit as ``profile``; NaN for the first and last ``c/2``.
    """
    return mid_chord_offset(profile, grid_m, chord_m)


def versine_transfer(wavelength_m, chord_m=10.0):
    """Transfer function of the mid-chord offset, ``H = 1 - cos(pi c / lambda)``.

    Parameters
    ----------
    wavelength_m : array_like
        Wavelength lambda, m (> 0).
    chord_m : float
        Chord length c, m.

    Returns
    -------
    ndarray
        Gain (real; the operator has zero phase).
    """
    lam = np.asarray(wavelength_m, dtype=float)
    return 1.0 - np.cos(math.pi * chord_m / lam)


def band_window(freq_cpm, band_m=DEFAULT_BAND_M, taper=(0.5, 0.1)):
    """Tapered band window W(f) used by the restoration.

    Parameters
    ----------
    freq_cpm : array_like
        Spatial frequency, cycle/m (sign ignored).
    band_m : (float, float)
        Pass band (shortest, longest wavelength), m; W = 1 inside.
    taper : (float, float) or float
        Relative widths ``(long_side, short_side)`` of the raised-cosine edges outside the band:
        W falls from 1 at ``1/long`` to 0 at ``1/(long (1 + long_side))`` and from 1 at ``1/short``
        to 0 at ``(1 + short_side)/short``.  Default (0.5, 0.1): for 6-60 m, zero beyond 90 m and
        below 5.45 m (the 10 m chord's zero is at 5 m).  A wide long-side taper keeps the inverse
        filter's impulse response short (the inverse gain rises steeply at long wavelengths).

    Returns
    -------
    ndarray
        W in [0, 1].
    """
    t_long, t_short = (taper, taper) if np.isscalar(taper) else taper
    short_m, long_m = sorted(band_m)
    f = np.abs(np.asarray(freq_cpm, dtype=float))
    f_lo, f_hi = 1.0 / long_m, 1.0 / short_m
    f_lo0, f_hi0 = f_lo / (1.0 + t_long), f_hi * (1.0 + t_short)
    w = np.zeros_like(f)
    w[(f >= f_lo) & (f <= f_hi)] = 1.0
    if t_long > 0:
        lo = (f > f_lo0) & (f < f_lo)
        w[lo] = 0.5 * (1 - np.cos(math.pi * (f[lo] - f_lo0) / (f_lo - f_lo0)))
    if t_short > 0:
        hi = (f > f_hi) & (f < f_hi0)
        w[hi] = 0.5 * (1 + np.cos(math.pi * (f[hi] - f_hi) / (f_hi0 - f_hi)))
    return w


def _check_band(chord_m, band_m, taper, min_gain=0.02):
    t_long, t_short = (taper, taper) if np.isscalar(taper) else taper
    short_m, long_m = sorted(band_m)
    lam = np.geomspace(short_m / (1 + t_short), long_m * (1 + t_long), 2000)
    h = versine_transfer(lam, chord_m)
    if np.min(np.abs(h)) < min_gain:
        bad = lam[np.argmin(np.abs(h))]
        raise ValueError(
            f"band {band_m} m (with taper) reaches a zero of the {chord_m} m chord transfer function "
            f"near {bad:.2f} m; restoration is impossible there"
        )


def restore_from_versine(versine_values, grid_m, chord_m=10.0, band_m=DEFAULT_BAND_M, taper=(0.5, 0.1),
                         blank_edges_m=0.0):
    """Band-limited inverse filter: true waveform from a chord-versine record (section 5.2.1.6).

    Each NaN-free run is processed on its own: mean removed, zero-padded by two longest band
    wavelengths on each side (to keep circular wrap-around away from the data), transformed,
    multiplied by ``W(f) / H(f)``, transformed back.  Near run ends the result is unreliable
    (the record stops, and the inverse gain of several times at 60-90 m amplifies the truncation):
    measured on a 20 m sinusoid, errors reach the signal amplitude within ~100 m of an end and
    fall below 1 % beyond ~250 m.  Use ``blank_edges_m`` to blank that zone.

    Parameters
    ----------
    versine_values : array_like, shape (n,)
        Chord versine on a uniform grid (any unit; output in the same unit); NaN = gap.
    grid_m : float
        Grid spacing, m.
    chord_m : float
        Chord of the versine, m.
    band_m : (float, float)
        Restoration band, m (default 6-60 m).  Must not reach a zero of H (for c = 10 m: 5 m).
    taper : (float, float)
        Edge tapers of the band window, see :func:`band_window`.
    blank_edges_m : float
        Set this many metres at each end of every run to NaN (default 0: keep everything).

    Returns
    -------
    ndarray, shape (n,)
        Restored profile band-limited by W; NaN where the input is NaN or a run is shorter than
        the longest band wavelength.
    """
    v = np.asarray(versine_values, dtype=float)
    _check_band(chord_m, band_m, taper)
    long_m = max(band_m)
    t_long = taper if np.isscalar(taper) else taper[0]
    pad = int(math.ceil(2 * long_m * (1 + t_long) / grid_m))
    blank = int(round(blank_edges_m / grid_m))
    min_run = int(math.ceil(long_m / grid_m))
    out = np.full(v.size, np.nan)
    for a, b in finite_runs(v):
        if b - a < min_run:
            continue
        seg = v[a:b] - np.mean(v[a:b])
        n_fft = sp_fft.next_fast_len(seg.size + 2 * pad)
        spec = sp_fft.rfft(seg, n_fft)
        f = sp_fft.rfftfreq(n_fft, d=grid_m)
        w = band_window(f, band_m, taper)
        gain = np.zeros_like(f)
        nz = w > 0
        gain[nz] = w[nz] / versine_transfer(1.0 / f[nz], chord_m)
        out[a:b] = sp_fft.irfft(spec * gain, n_fft)[: seg.size]
        if blank > 0:
            out[a:min(a + blank, b)] = np.nan
            out[max(b - blank, a):b] = np.nan
    return out
