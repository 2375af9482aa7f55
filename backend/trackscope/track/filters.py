"""Distance-domain resampling and the project's defined wavelength band-pass.

The default band (spec ``log-format-v1.md`` section 3) is a 4th-order Butterworth band-pass with
corners at 1/60 and 1/6 cycle/m, applied forward and backward (zero phase) on the 0.25 m grid,
exactly as ``scipy.signal.butter`` + ``scipy.signal.filtfilt`` with their default edge padding.

Edge handling
-------------
Every finite run of samples (a stretch without NaN) is filtered on its own, so a gap never smears
into valid data.  ``filtfilt`` pads each run by odd reflection over ``3 * (2 * order + 1)``
samples (27 samples = 6.75 m for the default filter); a run must be longer than that padding, so
runs of ``padlen`` samples or fewer come back as NaN.  The filter's start-up transient decays over
roughly one to two of the longest wavelengths in the band (60-120 m for the default band): values
that close to a run end are less reliable than the interior.  Callers that need a guard zone can use
:func:`trackscope.track.runs.finite_runs` and blank the ends themselves.
"""

from __future__ import annotations

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from .runs import finite_runs

__all__ = [
    "DEFAULT_BAND_M",
    "DEFAULT_GRID_M",
    "bandpass_coefficients",
    "bandpass_distance",
    "resample_to_grid",
]

#: Default analysis grid, m.
DEFAULT_GRID_M = 0.25
#: Default wavelength band (shortest, longest), m.
DEFAULT_BAND_M = (6.0, 60.0)


def bandpass_coefficients(grid_m=DEFAULT_GRID_M, band_m=DEFAULT_BAND_M, order=4):
    """Transfer-function coefficients of the wavelength band-pass.

    Parameters
    ----------
    grid_m : float
        Sample spacing, m.
    band_m : (float, float)
        Shortest and longest wavelength of the pass band, m (order does not matter).
    order : int
        Butterworth order (``scipy.signal.butter`` ``N``; the band-pass has ``2 * order`` poles).

    Returns
    -------
    b, a : ndarray
        Numerator and denominator as returned by ``scipy.signal.butter(order, [1/long, 1/short],
        btype="bandpass", fs=1/grid_m)``.
    """
    short_m, long_m = sorted(float(w) for w in band_m)
    fs_cpm = 1.0 / float(grid_m)
    if not (0 < short_m < long_m):
        raise ValueError(f"band_m must be two positive, different wavelengths, got {band_m!r}")
    if 1.0 / short_m >= fs_cpm / 2.0:
        raise ValueError(
            f"shortest wavelength {short_m} m is not above the grid's Nyquist wavelength {2 * grid_m} m"
        )
    return scipy.signal.butter(order, [1.0 / long_m, 1.0 / short_m], btype="bandpass", fs=fs_cpm)


def bandpass_distance(values, grid_m=DEFAULT_GRID_M, band_m=DEFAULT_BAND_M, order=4):
    """Zero-phase wavelength band-pass of a profile sampled on a uniform distance grid.

    The spec's defined filter: ``scipy.signal.butter(order, [1/long, 1/short] cycle/m,
    btype="bandpass")`` applied with ``scipy.signal.filtfilt`` (default odd padding), separately on
    each NaN-free run (see the module docstring for edge handling).

    Parameters
    ----------
    values : array_like, shape (n,)
        Profile (any unit; the output has the same unit) on a uniform grid; NaN marks gaps.
    grid_m : float
        Grid spacing, m.
    band_m : (float, float)
        Wavelength band, m.  Default 6-60 m.
    order : int
        Butterworth order (4 for the spec's filter).

    Returns
    -------
    ndarray, shape (n,)
        Band-passed values; NaN where the input is NaN and on runs too short for the padding.
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 1:
        raise ValueError("bandpass_distance expects a 1-D array")
    b, a = bandpass_coefficients(grid_m, band_m, order)
    padlen = 3 * max(len(a), len(b))  # filtfilt's default
    out = np.full_like(x, np.nan)
    for start, stop in finite_runs(x):
        if stop - start <= padlen:
            continue
        out[start:stop] = scipy.signal.filtfilt(b, a, x[start:stop])
    return out


def resample_to_grid(distance_m, values, grid_m=DEFAULT_GRID_M, start_m=None, end_m=None, max_gap_m=None):
    """Linear interpolation of samples taken at (non-uniform) distances onto a uniform grid.

    Repeated distances (the train standing still) are collapsed to the mean of their values.  A grid
    point whose two neighbouring samples are not both finite is NaN, as is any grid point outside
    the sampled range or inside a distance gap longer than ``max_gap_m``.

    Parameters
    ----------
    distance_m : array_like, shape (n,)
        Distance of each sample, m; must be non-decreasing.
    values : array_like, shape (n,) or (n, k)
        Values at those distances (NaN allowed).  Several columns are interpolated alike.
    grid_m : float
        Grid spacing, m.
    start_m, end_m : float, optional
        Grid range; default from the first to the last finite distance.  The grid is
        ``start_m + grid_m * k`` for ``k = 0..floor((end_m - start_m) / grid_m)``.
    max_gap_m : float, optional
        Largest distance between neighbouring samples that is bridged by interpolation.

    Returns
    -------
    grid_distance_m : ndarray, shape (m,)
    values_on_grid : ndarray, shape (m,) or (m, k)
    """
    d = np.asarray(distance_m, dtype=float)
    v = np.asarray(values, dtype=float)
    squeeze = v.ndim == 1
    if squeeze:
        v = v[:, None]
    if v.shape[0] != d.shape[0]:
        raise ValueError("distance_m and values must have the same length")
    ok_d = np.isfinite(d)
    d, v = d[ok_d], v[ok_d]
    if d.size == 0:
        raise ValueError("no finite distances")
    if np.any(np.diff(d) < 0):
        raise ValueError("distance_m must be non-decreasing")
    # Collapse repeated distances to their mean so that interpolation is well defined.
    ud, inverse, counts = np.unique(d, return_inverse=True, return_counts=True)
    if ud.size != d.size:
        sums = np.zeros((ud.size, v.shape[1]))
        nan_any = np.zeros((ud.size, v.shape[1]), dtype=bool)
        np.add.at(sums, inverse, np.where(np.isfinite(v), v, 0.0))
        np.logical_or.at(nan_any, inverse, ~np.isfinite(v))
        v = np.where(nan_any, np.nan, sums / counts[:, None])
        d = ud
    start = d[0] if start_m is None else float(start_m)
    end = d[-1] if end_m is None else float(end_m)
    n_grid = int(np.floor((end - start) / grid_m + 1e-9)) + 1
    grid = start + grid_m * np.arange(max(n_grid, 0))
    out = np.full((grid.size, v.shape[1]), np.nan)
    if grid.size == 0 or d.size < 2:
        if d.size == 1:
            hit = np.isclose(grid, d[0])
            out[hit] = v[0]
        return grid, (out[:, 0] if squeeze else out)
    inside = (grid >= d[0]) & (grid <= d[-1])
    gi = grid[inside]
    right = np.clip(np.searchsorted(d, gi, side="left"), 1, d.size - 1)
    left = right - 1
    dl, dr = d[left], d[right]
    w = (gi - dl) / (dr - dl)
    block = (1.0 - w)[:, None] * v[left] + w[:, None] * v[right]
    # A grid point exactly on a sample takes that sample even if its other neighbour is NaN.
    exact_l = w == 0.0
    exact_r = w == 1.0
    block[exact_l] = v[left[exact_l]]
    block[exact_r] = v[right[exact_r]]
    if max_gap_m is not None:
        block[(dr - dl) > max_gap_m] = np.nan
    out[inside] = block
    return grid, (out[:, 0] if squeeze else out)
