"""FRA track-irregularity PSD model, Welch PSD of measured profiles and FRA class assignment.

PSD conventions (read this before comparing numbers)
----------------------------------------------------
Two published parameterisations are kept, each under its own name:

``convention="fra-standard"`` (:data:`FRA_CLASSES`, classes 1-6)
    The widely quoted FRA form ``S(Omega) = k A Omega_c^2 / (Omega^2 (Omega^2 + Omega_c^2))`` with
    ``k = 0.25``, ``A`` in cm^2 rad/m, ``Omega`` in rad/m and ``S`` in cm^2/(rad/m).  We take it to
    be a **one-sided PSD per rad/m**: profile variance = integral of S over Omega from 0 to infinity.
    (The values are "unconfirmed" in ``standards-reference.md``; the one-sided reading is the
    common one in the vehicle-dynamics literature and is an assumption of this code.)

``convention="dissertation"`` (:data:`DISSERTATION_TABLE_3_2`, classes 4-6)
    Eq. 3.20, ``S(Omega) = A_v Omega_c^2 / ((Omega^2 + Omega_r^2)(Omega^2 + Omega_c^2))`` with
    Table 3.2's ``A_v`` (printed as "m"; dimensionally m rad for S in m^2/(rad/m)).  The
    dissertation's generator (eq. 3.22-3.29) gives variance = (1/2 pi) * integral of S dOmega, so
    the published S is numerically the one-sided PSD per *cycle*/m, written as a function of
    Omega; the one-sided PSD per rad/m is S / (2 pi).  Table 3.2 gives only ``A_v``; eq. 3.20 and
    the generator (A_n = B_n, eq. 3.27-3.29) use it for alignment too, so ``kind="lateral"`` is
    identical to ``"vertical"`` in this convention.

Whatever the convention, the functions here return one normalisation:

* :func:`fra_psd` -- one-sided PSD per rad/m, m^2/(rad/m): variance = integral over Omega >= 0.
* :func:`fra_psd_cpm` -- one-sided PSD per cycle/m, m^2/(cycle/m) = 2 pi * fra_psd(2 pi f):
  variance = integral over f >= 0.  This is the unit of :func:`profile_psd` (Welch, one-sided,
  ``scaling="density"``) and of every PSD plot in TrackScope (plotted in mm^2/(cycle/m)).
* :func:`fra_psd_published` -- the formula exactly as printed (cm^2/(rad/m) for the FRA table,
  m^2 "per rad/m" for eq. 3.20), for checking against the sources.

For the same class the two conventions differ: over 6-60 m, the dissertation's class 4 has about
0.28 times the variance of the standard class 4 (see docs/track-and-simulation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from .filters import DEFAULT_BAND_M, bandpass_coefficients
from .runs import finite_runs

__all__ = [
    "DISSERTATION_TABLE_3_2",
    "FRA_CLASSES",
    "FraParams",
    "bandpass_power_gain",
    "class_curves",
    "fra_psd",
    "fra_psd_cpm",
    "fra_psd_published",
    "nearest_fra_class",
    "profile_psd",
    "welch_density",
    "welch_psd",
]

CONVENTIONS = ("fra-standard", "dissertation")
KINDS = ("vertical", "lateral")


@dataclass(frozen=True)
class FraParams:
    """Parameters of one FRA class.

    Attributes
    ----------
    A_v, A_a : float
        Roughness coefficients for vertical profile and alignment.  ``fra-standard``: cm^2 rad/m;
        ``dissertation``: m rad (Table 3.2 prints "m"); A_a = A_v there (not given separately).
    omega_s_rad_per_m, omega_c_rad_per_m, omega_r_rad_per_m : float
        Break frequencies, rad/m (omega_r = 0 in the standard form, which has an Omega^-4 tail).
    k : float
        Scale factor of the standard form (0.25); 1 for the dissertation form.
    unit : str
        Unit of the published S: ``"cm^2/(rad/m)"`` or ``"m^2/(rad/m)"``.
    source : str
    """

    A_v: float
    A_a: float
    omega_s_rad_per_m: float
    omega_c_rad_per_m: float
    omega_r_rad_per_m: float = 0.0
    k: float = 0.25
    unit: str = "cm^2/(rad/m)"
    source: str = ""


_STD_SRC = "FRA PSD classes as widely quoted (standards-reference.md; values unconfirmed), k = 0.25"
#: Standard FRA classes 1-6 (class 6 best), S in cm^2/(rad/m), A in cm^2 rad/m.
FRA_CLASSES: dict[int, FraParams] = {
    1: FraParams(1.2107, 3.3634, 0.6046, 0.8245, source=_STD_SRC),
    2: FraParams(1.0181, 1.2107, 0.9308, 0.8245, source=_STD_SRC),
    3: FraParams(0.6816, 0.4128, 0.8520, 0.8245, source=_STD_SRC),
    4: FraParams(0.5376, 0.3027, 1.1312, 0.8245, source=_STD_SRC),
    5: FraParams(0.2095, 0.0762, 0.8209, 0.8245, source=_STD_SRC),
    6: FraParams(0.0339, 0.0339, 0.4380, 0.8245, source=_STD_SRC),
}

_DIS_SRC = "Dissertation Table 3.2 / eq. 3.20 (classes 4 very poor, 5 poor, 6 moderate)"
#: The dissertation's Table 3.2 (classes 4-6), eq. 3.20 form, A_v in m rad, S in m^2/(rad/m) as printed.
DISSERTATION_TABLE_3_2: dict[int, FraParams] = {
    4: FraParams(2.39e-5, 2.39e-5, 1.130, 0.825, 2.06e-2, k=1.0, unit="m^2/(rad/m)", source=_DIS_SRC),
    5: FraParams(9.35e-6, 9.35e-6, 0.821, 0.825, 2.06e-2, k=1.0, unit="m^2/(rad/m)", source=_DIS_SRC),
    6: FraParams(1.50e-6, 1.50e-6, 0.438, 0.825, 2.06e-2, k=1.0, unit="m^2/(rad/m)", source=_DIS_SRC),
}


def _table(convention):
    if convention == "fra-standard":
        return FRA_CLASSES
    if convention == "dissertation":
        return DISSERTATION_TABLE_3_2
    raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")


def _params(fra_class, convention):
    table = _table(convention)
    try:
        return table[int(fra_class)]
    except KeyError:
        raise ValueError(
            f"FRA class {fra_class!r} not in the {convention!r} table (classes {sorted(table)})"
        ) from None


def fra_psd_published(omega_rad_per_m, fra_class, kind="vertical", convention="fra-standard"):
    """The PSD formula exactly as published, in the published unit.

    Parameters
    ----------
    omega_rad_per_m : array_like
        Spatial angular frequency Omega = 2 pi / wavelength, rad/m (> 0 for the standard form).
    fra_class : int
    kind : {"vertical", "lateral"}
    convention : {"fra-standard", "dissertation"}

    Returns
    -------
    ndarray
        ``fra-standard``: cm^2/(rad/m).  ``dissertation``: eq. 3.20 value, "m^2/(rad/m)" as printed
        (variance = (1/2 pi) * integral, see the module docstring).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    p = _params(fra_class, convention)
    om2 = np.asarray(omega_rad_per_m, dtype=float) ** 2
    a = p.A_v if kind == "vertical" else p.A_a
    oc2 = p.omega_c_rad_per_m**2
    with np.errstate(divide="ignore"):
        return p.k * a * oc2 / ((om2 + p.omega_r_rad_per_m**2) * (om2 + oc2))


def fra_psd(omega_rad_per_m, fra_class, kind="vertical", convention="fra-standard"):
    """One-sided FRA PSD per rad/m, m^2/(rad/m).

    Profile variance over a band = integral of this over Omega (rad/m) in the band.

    Parameters
    ----------
    omega_rad_per_m : array_like
        Omega = 2 pi / wavelength, rad/m.
    fra_class : int
        1-6 for ``fra-standard``, 4-6 for ``dissertation``.
    kind : {"vertical", "lateral"}
    convention : {"fra-standard", "dissertation"}

    Returns
    -------
    ndarray
        PSD, m^2/(rad/m), same shape as ``omega_rad_per_m``.
    """
    s = fra_psd_published(omega_rad_per_m, fra_class, kind, convention)
    if convention == "fra-standard":
        return s * 1e-4  # cm^2 -> m^2, already one-sided per rad/m
    return s / (2.0 * math.pi)  # eq. 3.22-3.29: variance = (1/2pi) * integral of S


def fra_psd_cpm(freq_cpm, fra_class, kind="vertical", convention="fra-standard"):
    """One-sided FRA PSD per cycle/m, m^2/(cycle/m) (the unit of Welch estimates and plots).

    Parameters
    ----------
    freq_cpm : array_like
        Spatial frequency f = 1 / wavelength, cycle/m.
    fra_class, kind, convention
        As :func:`fra_psd`.

    Returns
    -------
    ndarray
        ``2 pi * fra_psd(2 pi f)``, m^2/(cycle/m).
    """
    f = np.asarray(freq_cpm, dtype=float)
    return 2.0 * math.pi * fra_psd(2.0 * math.pi * f, fra_class, kind, convention)


#: Welch segments transformed at a time (bounds the working memory to ~50 MB at 1024 samples).
_WELCH_BLOCK_SEGMENTS = 2048


def welch_density(values, fs: float, nperseg: int):
    """One-sided Welch power spectral density: what ``scipy.signal.welch`` returns by default.

    Periodic Hann window of ``nperseg`` samples, 50 % overlap, each segment's mean removed,
    ``scaling="density"``, segments averaged by their mean; samples after the last whole segment
    are not used.  The same numbers as ``scipy.signal.welch(values, fs=fs, nperseg=nperseg)`` (to
    round-off), computed on a strided view of the samples in blocks of segments, which is about
    three times faster on long records (scipy 1.17 routes ``welch`` through its general
    short-time-Fourier-transform machinery).

    Parameters
    ----------
    values : array_like, shape (n,)
        Uniformly sampled signal, unit u, no NaN.
    fs : float
        Sample rate (Hz, or samples per metre for a distance-sampled profile).
    nperseg : int
        Segment length, samples; ``2 <= nperseg <= n``.

    Returns
    -------
    freq : ndarray, shape (nperseg // 2 + 1,)
        Frequency, in the unit of ``fs``.
    psd : ndarray, same shape
        One-sided PSD, u^2 per unit of ``fs``.
    """
    x = np.asarray(values, dtype=float)
    nperseg = int(nperseg)
    if x.ndim != 1 or not 2 <= nperseg <= x.size:
        raise ValueError(f"need a 1-D signal of at least nperseg = {nperseg} samples, got shape {x.shape}")
    step = nperseg - nperseg // 2
    window = 0.5 - 0.5 * np.cos(2.0 * math.pi * np.arange(nperseg) / nperseg)  # periodic Hann
    segments = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::step]
    total = np.zeros(nperseg // 2 + 1)
    for a in range(0, segments.shape[0], _WELCH_BLOCK_SEGMENTS):
        block = segments[a:a + _WELCH_BLOCK_SEGMENTS]
        spec = np.fft.rfft((block - block.mean(axis=1, keepdims=True)) * window, axis=1)
        total += (spec.real ** 2 + spec.imag ** 2).sum(axis=0)
    psd = total / (segments.shape[0] * fs * float(window @ window))
    psd[1:-1 if nperseg % 2 == 0 else None] *= 2.0  # one-sided: all but DC (and Nyquist) doubled
    return np.fft.rfftfreq(nperseg, 1.0 / fs), psd


def welch_psd(values, grid_m, nperseg=None):
    """Welch PSD of a distance-sampled profile, averaged over its NaN-free runs.

    Parameters
    ----------
    values : array_like, shape (n,)
        Profile on a uniform grid (NaN = gap), unit u.
    grid_m : float
        Grid spacing, m.
    nperseg : int, optional
        Segment length in samples; default the largest power of two <= 1024 that fits in the longest
        run (1024 samples = 256 m at 0.25 m: resolution 1/256 cycle/m).

    Returns
    -------
    freq_cpm : ndarray, shape (nperseg // 2 + 1,)
        Spatial frequency, cycle/m.
    psd : ndarray
        One-sided PSD, u^2/(cycle/m) (:func:`welch_density`, i.e. ``scipy.signal.welch``: Hann window,
        50 % overlap, ``scaling="density"``), averaged over runs weighted by the number of segments in each.
    n_segments : int
        Number of Welch segments used (0 when no run is long enough; then arrays are empty).
    """
    x = np.asarray(values, dtype=float)
    runs = finite_runs(x)
    longest = max((b - a for a, b in runs), default=0)
    if nperseg is None:
        nperseg = 1024
        while nperseg > longest and nperseg > 16:
            nperseg //= 2
    fs_cpm = 1.0 / grid_m
    total = None
    weight = 0
    for a, b in runs:
        n = b - a
        if n < nperseg:
            continue
        nseg = 1 + (n - nperseg) // (nperseg // 2)
        f, p = welch_density(x[a:b], fs_cpm, nperseg)
        total = p * nseg if total is None else total + p * nseg
        weight += nseg
    if total is None:
        return np.array([]), np.array([]), 0
    return f, total / weight, weight


def _band_mask(freq_cpm, band_m):
    short_m, long_m = sorted(band_m)
    f = np.asarray(freq_cpm, dtype=float)
    return (f >= 1.0 / long_m) & (f <= 1.0 / short_m) & (f > 0)


def nearest_fra_class(freq_cpm, psd, kind="vertical", band_m=DEFAULT_BAND_M, convention="fra-standard",
                      psd_unit="m^2/(cycle/m)"):
    """FRA class whose PSD curve is closest to a measured PSD over a wavelength band.

    Closeness is the mean squared difference of log10 PSD over the Welch bins inside the band
    (least squares in log space: equal weight per bin, so the short-wavelength end, with more bins,
    counts more -- as it does on a linear frequency axis).

    Parameters
    ----------
    freq_cpm : array_like, shape (n,)
        Spatial frequency, cycle/m.
    psd : array_like, shape (n,)
        One-sided PSD per cycle/m in ``psd_unit``.
    kind : {"vertical", "lateral"}
    band_m : (float, float)
        Wavelength band, m.
    convention : {"fra-standard", "dissertation"}
        Which class table to compare with.
    psd_unit : {"m^2/(cycle/m)", "mm^2/(cycle/m)"}

    Returns
    -------
    int or None
        The nearest class, or None when no usable bin lies inside the band.
    """
    f = np.asarray(freq_cpm, dtype=float)
    p = np.asarray(psd, dtype=float)
    scale = {"m^2/(cycle/m)": 1.0, "mm^2/(cycle/m)": 1e-6}[psd_unit]
    m = _band_mask(f, band_m) & np.isfinite(p) & (p > 0)
    if not np.any(m):
        return None
    logp = np.log10(p[m] * scale)
    best, best_err = None, math.inf
    for cls in sorted(_table(convention)):
        model = np.log10(fra_psd_cpm(f[m], cls, kind, convention))
        err = float(np.mean((logp - model) ** 2))
        if err < best_err:
            best, best_err = cls, err
    return best


def class_curves(freq_cpm, kind="vertical", convention="fra-standard", unit="mm^2/(cycle/m)"):
    """Class PSD curves for plotting next to a measured PSD.

    Parameters
    ----------
    freq_cpm : array_like
        Spatial frequency, cycle/m (> 0).
    kind, convention
        As :func:`fra_psd`.
    unit : {"mm^2/(cycle/m)", "m^2/(cycle/m)"}

    Returns
    -------
    dict
        ``{str(class): list of float}``, one-sided PSD per cycle/m.
    """
    scale = {"m^2/(cycle/m)": 1.0, "mm^2/(cycle/m)": 1e6}[unit]
    f = np.asarray(freq_cpm, dtype=float)
    return {str(c): [float(v) for v in fra_psd_cpm(f, c, kind, convention) * scale]
            for c in sorted(_table(convention))}


def bandpass_power_gain(freq_cpm, grid_m, band_m=DEFAULT_BAND_M, order=4):
    """Power gain of :func:`trackscope.track.filters.bandpass_distance` (filtfilt: ``|H(f)|^4``).

    Parameters
    ----------
    freq_cpm : array_like
        Spatial frequency, cycle/m.
    grid_m : float
    band_m : (float, float)
    order : int

    Returns
    -------
    ndarray
        PSD ratio output/input, in [0, 1].
    """
    b, a = bandpass_coefficients(grid_m, band_m, order)
    _, h = scipy.signal.freqz(b, a, worN=np.asarray(freq_cpm, dtype=float), fs=1.0 / grid_m)
    return np.abs(h) ** 4


def profile_psd(values, grid_m, band_m=DEFAULT_BAND_M, kind="vertical", units="mm",
                convention="fra-standard", nperseg=None, bandpassed=True):
    """Welch PSD of a profile over a band, with its nearest FRA class, as a JSON-able dict.

    Parameters
    ----------
    values : array_like, shape (n,)
        Profile on a uniform grid, in ``units`` (NaN = gap).
    grid_m : float
        Grid spacing, m.
    band_m : (float, float)
        Wavelength band reported and used for the class assignment, m.
    kind : {"vertical", "lateral"}
    units : {"mm", "m"}
        Unit of ``values``.
    convention : {"fra-standard", "dissertation"}
        Class table used for ``fra_class`` and ``class_curves``.
    nperseg : int, optional
        See :func:`welch_psd`.
    bandpassed : bool
        True (default) when ``values`` went through the defined band-pass over ``band_m``
        (:func:`~trackscope.track.filters.bandpass_distance`, as every TrackScope profile does):
        the class fit then divides the PSD by the filter's power gain and uses only bins where that
        gain is at least 0.25, so the filter's roll-off near the band edges does not push the class
        towards smoother track.  Pass False for unfiltered profiles.  The returned ``psd`` is always
        the measured one.

    Returns
    -------
    dict
        ``freq_cpm`` (list, cycle/m, only bins inside the band), ``psd`` (list), ``psd_unit``
        (``"mm^2/(cycle/m)"``, one-sided), ``fra_class`` (int or None), ``fra_convention``,
        ``class_curves`` ({class: list}, same unit and bins), ``band_m``, ``n_segments``,
        ``kind``, ``note``, ``fra_fit_filter_compensated``.  Empty lists and ``fra_class=None`` when the profile is too short.
    """
    if units not in ("mm", "m"):
        raise ValueError("units must be 'mm' or 'm'")
    x = np.asarray(values, dtype=float) * (1.0 if units == "mm" else 1e3)  # work in mm
    f, p, nseg = welch_psd(x, grid_m, nperseg=nperseg)
    out = {
        "kind": kind,
        "band_m": [float(min(band_m)), float(max(band_m))],
        "psd_unit": "mm^2/(cycle/m)",
        "fra_convention": convention,
        "note": "one-sided Welch PSD per cycle/m (variance = integral over f >= 0)",
        "n_segments": int(nseg),
        "freq_cpm": [],
        "psd": [],
        "fra_class": None,
        "class_curves": {},
    }
    if nseg == 0:
        return out
    m = _band_mask(f, band_m)
    fb, pb = f[m], p[m]
    out["freq_cpm"] = [float(v) for v in fb]
    out["psd"] = [float(v) for v in pb]
    if bandpassed:
        gain = bandpass_power_gain(fb, grid_m, band_m)
        ok = gain >= 0.25
        out["fra_class"] = nearest_fra_class(fb[ok], pb[ok] / gain[ok], kind, band_m, convention,
                                             psd_unit="mm^2/(cycle/m)")
    else:
        out["fra_class"] = nearest_fra_class(fb, pb, kind, band_m, convention, psd_unit="mm^2/(cycle/m)")
    out["fra_fit_filter_compensated"] = bool(bandpassed)
    out["class_curves"] = class_curves(fb, kind, convention, unit="mm^2/(cycle/m)")
    return out
