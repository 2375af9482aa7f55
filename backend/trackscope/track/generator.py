"""Random track-irregularity profiles by the spectral representation method (eq. 3.22-3.32).

``r(x) = sqrt(2) * sum_n A_n cos(Omega_n x + alpha_n)`` with independent phases ``alpha_n``
uniform on [0, 2 pi) and ``A_n = sqrt(G(Omega_n) dOmega)``, where ``G`` is the one-sided PSD per
rad/m of :func:`trackscope.track.psd.fra_psd`.  For the dissertation's convention
``G = S_eq3.20 / (2 pi)``, so this is exactly eq. 3.29; the profile variance is
``sum A_n^2 ~= integral of G over the generated band`` (eq. 3.22 gives E[r^2] = sum A_n^2).

Two discretisations are offered:

``method="fft"`` (default)
    Frequencies ``Omega_n = n dOmega`` with ``dOmega = 2 pi / (M dx)`` and ``M`` a power of two at
    least twice the number of grid points, so the profile (period ``M dx``) never repeats within
    its length; only components with ``Omega_l <= Omega_n <= Omega_u`` are non-zero.  The sum is
    evaluated exactly by one inverse FFT, so long lines are cheap.
``method="direct"``
    Eq. 3.25-3.29 as printed: ``dOmega = (Omega_u - Omega_l) / N``, ``Omega_n = n dOmega`` for
    ``n = 1 .. N-1`` (the printed eq. 3.25 does not add ``Omega_l``, so components below
    ``Omega_l`` are included), ``A_0 = 0`` and the ``S(0)`` corrections of eq. 3.27-3.28 for
    ``n = 1, 2``.  Default ``N = 4000`` as in the dissertation.  Cost O(N x points).

The dissertation's cross-level spectrum (eq. 3.21) and the left/right split (eq. 3.30-3.32) are not
generated: TrackScope's models use the averaged track geometry of the two rails.
"""

from __future__ import annotations

import math

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from .psd import fra_psd

__all__ = ["generate_profile", "profile_variance_m2", "spectral_amplitudes"]

#: Wavelength range used by the dissertation's simulations (Omega_l = 0.0209, Omega_u = 12.566 rad/m).
DISSERTATION_WAVELENGTH_RANGE_M = (0.5, 300.0)


def profile_variance_m2(fra_class=4, kind="vertical", convention="dissertation",
                        wavelength_range_m=DISSERTATION_WAVELENGTH_RANGE_M):
    """Theoretical profile variance over a wavelength band: integral of ``fra_psd`` dOmega.

    Parameters
    ----------
    fra_class : int
    kind : {"vertical", "lateral"}
    convention : {"fra-standard", "dissertation"}
    wavelength_range_m : (float, float)
        Shortest and longest wavelength, m.

    Returns
    -------
    float
        Variance, m^2.
    """
    lo, hi = sorted(wavelength_range_m)
    om_l, om_u = 2 * math.pi / hi, 2 * math.pi / lo
    val, _ = scipy.integrate.quad(lambda om: float(fra_psd(om, fra_class, kind, convention)), om_l, om_u,
                            limit=200, epsabs=0, epsrel=1e-10)
    return val


def generate_profile(length_m, grid_m=0.25, fra_class=4, kind="vertical", seed=None,
                     convention="dissertation", wavelength_range_m=DISSERTATION_WAVELENGTH_RANGE_M,
                     method="fft", n_frequencies=4000):
    """Generate a random FRA-class profile on a uniform distance grid.

    Parameters
    ----------
    length_m : float
        Profile length, m; the grid is ``0, grid_m, ..., <= length_m``.
    grid_m : float
        Grid spacing, m.  Must satisfy ``grid_m <= shortest wavelength / 2``.
    fra_class : int
        FRA class (1-6 standard, 4-6 dissertation).
    kind : {"vertical", "lateral"}
    seed : int or numpy.random.Generator, optional
        Random phases; the same seed gives the same profile.
    convention : {"dissertation", "fra-standard"}
        PSD table (see :mod:`trackscope.track.psd`).
    wavelength_range_m : (float, float)
        Generated band (shortest, longest wavelength), m.  Default 0.5-300 m as in the dissertation.
    method : {"fft", "direct"}
        See the module docstring.
    n_frequencies : int
        ``N`` of eq. 3.25 for ``method="direct"``.

    Returns
    -------
    x_m : ndarray, shape (n,)
        Distance, m.
    profile_m : ndarray, shape (n,)
        Irregularity, m (vertical: + = rail higher; lateral: + = to the right).
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n_pts = int(math.floor(length_m / grid_m + 1e-9)) + 1
    x = grid_m * np.arange(n_pts)
    om, amp = spectral_amplitudes(length_m, grid_m, fra_class, kind, convention, wavelength_range_m,
                                  method, n_frequencies)
    # One phase per listed frequency (alpha_n of eq. 3.22), drawn in frequency order.
    phase = rng.uniform(0.0, 2 * math.pi, size=om.size)
    if method == "fft":
        m = _fft_length(n_pts)
        coef = np.zeros(m, dtype=complex)
        coef[: om.size] = amp * np.exp(1j * phase)
        # sqrt(2) * Re(sum_n c_n exp(i n dOmega x_k)) with x_k = k dx: an inverse DFT of length m.
        return x, math.sqrt(2.0) * np.real(np.fft.ifft(coef) * m)[:n_pts]
    r = np.zeros(n_pts)
    chunk = max(1, int(4e6 // max(om.size, 1)))
    for s in range(0, n_pts, chunk):
        xs = x[s:s + chunk]
        r[s:s + chunk] = math.sqrt(2.0) * (np.cos(np.outer(xs, om) + phase) @ amp)
    return x, r


def _fft_length(n_pts):
    return 1 << max(int(math.ceil(math.log2(2 * n_pts))), 4)


def spectral_amplitudes(length_m, grid_m=0.25, fra_class=4, kind="vertical", convention="dissertation",
                        wavelength_range_m=DISSERTATION_WAVELENGTH_RANGE_M, method="fft",
                        n_frequencies=4000):
    """Discrete frequencies and amplitudes ``A_n`` used by :func:`generate_profile`.

    Parameters
    ----------
    As :func:`generate_profile`.

    Returns
    -------
    omega_rad_per_m : ndarray, shape (k,)
        ``Omega_n``, rad/m (``method="fft"``: ``n dOmega`` for n = 0 .. M/2, most amplitudes zero).
    amplitude_m : ndarray, shape (k,)
        ``A_n``, m; ``sum A_n^2`` is the expected profile variance.
    """
    lo, hi = sorted(float(w) for w in wavelength_range_m)
    if lo < 2 * grid_m:
        raise ValueError(f"shortest wavelength {lo} m needs grid_m <= {lo / 2} m")
    om_l, om_u = 2 * math.pi / hi, 2 * math.pi / lo
    n_pts = int(math.floor(length_m / grid_m + 1e-9)) + 1
    if method == "fft":
        m = _fft_length(n_pts)
        d_om = 2 * math.pi / (m * grid_m)
        n_idx = np.arange(m // 2 + 1)
        om = n_idx * d_om
        amp = np.zeros(om.size)
        inband = (om >= om_l) & (om <= om_u) & (n_idx > 0)
        amp[inband] = np.sqrt(fra_psd(om[inband], fra_class, kind, convention) * d_om)
        return om, amp
    if method == "direct":
        n_f = int(n_frequencies)
        d_om = (om_u - om_l) / n_f
        om = np.arange(1, n_f) * d_om
        amp2 = fra_psd(om, fra_class, kind, convention) * d_om
        if convention == "dissertation":
            # Eq. 3.27-3.28: extra share of the (finite) published S(0) for n = 1, 2.
            s0 = float(fra_psd(0.0, fra_class, kind, convention)) * 2 * math.pi
            amp2[0] += s0 / (3 * math.pi) * d_om
            if amp2.size > 1:
                amp2[1] += s0 / (12 * math.pi) * d_om
        return om, np.sqrt(amp2)
    raise ValueError(f"method must be 'fft' or 'direct', got {method!r}")
