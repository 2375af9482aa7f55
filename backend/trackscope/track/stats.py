"""Track-quality and comparison statistics: 200 m SD, RMSE / RMSD / CC (eq. 3.16-3.19), and the
Hilbert phase-corrected comparison (eq. 3.34-3.41) as a clearly labelled diagnostic.

All comparison functions ignore sample pairs where either value is NaN.
"""

from __future__ import annotations

import math

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from .runs import finite_runs

__all__ = [
    "cc",
    "compare",
    "hilbert_phase_corrected_DIAGNOSTIC",
    "regression_gain",
    "rmsd_pct",
    "rmse",
    "segment_sd",
]

#: Label attached to every output of the Hilbert diagnostic.
HILBERT_DIAGNOSTIC_LABEL = (
    "DIAGNOSTIC ONLY: the estimate was given the TRUE signal's phase (dissertation eq. 3.34-3.41); "
    "these figures are not an accuracy measure"
)


def segment_sd(distance_m, values, segment_m=200.0, start_m=None, min_valid_fraction=0.5):
    """Standard deviation over consecutive fixed-length segments (EN 13848 style quality measure).

    Parameters
    ----------
    distance_m : array_like, shape (n,)
        Distance (or chainage) of each sample, m, increasing (a uniform grid is expected).
    values : array_like, shape (n,)
        Profile, any unit (the SD has the same unit); NaN = not analysed.
    segment_m : float
        Segment length, m.
    start_m : float, optional
        Start of the first segment.  Default: the first distance rounded down to a multiple of
        ``segment_m`` (so chainage-referenced runs share segment boundaries).
    min_valid_fraction : float
        A segment whose finite samples cover less than this fraction of the samples expected from
        the median spacing gets ``sd = None``.

    Returns
    -------
    list of dict
        ``{"start_m", "end_m", "sd", "n_valid"}`` per segment, in order.  ``sd`` is the sample
        standard deviation (ddof=1) about the segment mean, or None.  Segments run from
        ``start_m`` to past the last distance; a sample at exactly a boundary belongs to the segment
        that starts there.
    """
    d = np.asarray(distance_m, dtype=float)
    v = np.asarray(values, dtype=float)
    if d.shape != v.shape:
        raise ValueError("distance_m and values must have the same shape")
    ok = np.isfinite(d)
    if not np.any(ok):
        return []
    d0, d1 = float(np.min(d[ok])), float(np.max(d[ok]))
    if start_m is None:
        start_m = math.floor(d0 / segment_m) * segment_m
    spacing = float(np.median(np.diff(d[ok]))) if ok.sum() > 1 else segment_m
    expected = segment_m / spacing if spacing > 0 else 1.0
    # A sample exactly on a boundary belongs to the segment that starts there.
    n_seg = int(math.floor((d1 - start_m) / segment_m)) + 1
    idx = np.full(d.shape, -1, dtype=np.int64)
    idx[ok] = np.floor((d[ok] - start_m) / segment_m).astype(np.int64)
    # the samples of segment k are order[bounds[k]:bounds[k + 1]] (a stable sort keeps their order)
    order = np.argsort(idx, kind="stable")
    bounds = np.searchsorted(idx[order], np.arange(max(n_seg, 0) + 1))
    out = []
    for k in range(max(n_seg, 0)):
        a = start_m + k * segment_m
        b = a + segment_m
        seg = v[order[bounds[k]:bounds[k + 1]]]
        seg = seg[np.isfinite(seg)]
        n_valid = int(seg.size)
        sd = None
        if n_valid >= 2 and n_valid >= min_valid_fraction * expected:
            sd = float(np.std(seg, ddof=1))
        out.append({"start_m": float(a), "end_m": float(b), "sd": sd, "n_valid": n_valid})
    return out


def _pairs(reference, estimate):
    r = np.asarray(reference, dtype=float).ravel()
    e = np.asarray(estimate, dtype=float).ravel()
    if r.shape != e.shape:
        raise ValueError("reference and estimate must have the same length")
    m = np.isfinite(r) & np.isfinite(e)
    return r[m], e[m]


def rmse(reference, estimate):
    """Root-mean-square error, eq. 3.16: ``sqrt(sum (x0 - x1)^2 / N)``.

    Parameters
    ----------
    reference, estimate : array_like, shape (n,)
        Same unit u; NaN pairs are ignored.

    Returns
    -------
    float
        RMSE in u (NaN when there is no valid pair).
    """
    r, e = _pairs(reference, estimate)
    if r.size == 0:
        return math.nan
    return float(np.sqrt(np.mean((r - e) ** 2)))


def rmsd_pct(reference, estimate):
    """Normalised root-mean-square deviation, eq. 3.17: ``sqrt(sum (x0 - x1)^2 / sum x0^2) * 100``.

    Parameters
    ----------
    reference, estimate : array_like, shape (n,)
        NaN pairs are ignored.

    Returns
    -------
    float
        RMSD in percent of the reference's RMS (NaN when undefined).
    """
    r, e = _pairs(reference, estimate)
    den = float(np.sum(r**2))
    if r.size == 0 or den == 0.0:
        return math.nan
    return float(np.sqrt(np.sum((r - e) ** 2) / den) * 100.0)


def cc(reference, estimate):
    """Correlation coefficient, eq. 3.18-3.19 (Pearson, sample standard deviations).

    Parameters
    ----------
    reference, estimate : array_like, shape (n,)
        NaN pairs are ignored.

    Returns
    -------
    float
        CC in [-1, 1] (NaN with fewer than 2 pairs or a constant series).
    """
    r, e = _pairs(reference, estimate)
    n = r.size
    if n < 2:
        return math.nan
    sr, se = np.std(r, ddof=1), np.std(e, ddof=1)
    if sr == 0 or se == 0:
        return math.nan
    return float(np.sum((r - r.mean()) / sr * (e - e.mean()) / se) / (n - 1))


def regression_gain(reference, estimate):
    """Gain of the estimate: least-squares slope of the estimate on the reference.

    ``cov(x0, x1) / var(x0)``: 1 for the right amplitude.  An estimate scaled by ``a`` has gain
    ``a`` but the same CC, so the gain catches amplitude errors that the CC cannot.

    Parameters
    ----------
    reference, estimate : array_like, shape (n,)
        NaN pairs are ignored.

    Returns
    -------
    float
        Slope (dimensionless; NaN with fewer than 2 pairs or a constant reference).
    """
    r, e = _pairs(reference, estimate)
    if r.size < 2:
        return math.nan
    rc = r - r.mean()
    den = float(np.dot(rc, rc))
    if den == 0.0:
        return math.nan
    return float(np.dot(rc, e - e.mean()) / den)


def compare(reference, estimate):
    """All four metrics at once.

    Returns
    -------
    dict
        ``{"rmse", "rmsd_pct", "cc", "gain", "n"}`` (rmse in the inputs' unit; gain from
        :func:`regression_gain`).
    """
    r, e = _pairs(reference, estimate)
    return {"rmse": rmse(r, e), "rmsd_pct": rmsd_pct(r, e), "cc": cc(r, e), "gain": regression_gain(r, e),
            "n": int(r.size)}


def hilbert_phase_corrected_DIAGNOSTIC(reference, estimate):  # noqa: N802 -- the name is a warning
    """Dissertation's "misfit criteria" (eq. 3.34-3.41): the estimate's envelope with the TRUE phase.

    The analytic signals of both series are formed (``scipy.signal.hilbert``); the estimate is
    rebuilt as ``|H(estimate)| * exp(i * angle(H(reference)))`` and its real part compared with the
    reference.  Because it borrows the reference's phase, any phase or position error of the
    estimate is erased: **this is never an accuracy figure**.  It only shows how well the envelope
    (local amplitude) matches.

    Parameters
    ----------
    reference, estimate : array_like, shape (n,)
        Same unit.  The transform is applied to the longest stretch where both are finite.

    Returns
    -------
    dict
        ``label`` (the warning text), ``start_index``, ``stop_index`` (slice used), ``updated``
        (ndarray, phase-corrected estimate on that slice), and ``rmse``, ``rmsd_pct``, ``cc`` of
        reference vs updated, all under the key ``"DIAGNOSTIC_metrics"``.
    """
    r = np.asarray(reference, dtype=float)
    e = np.asarray(estimate, dtype=float)
    both = np.where(np.isfinite(r) & np.isfinite(e), 0.0, np.nan)
    runs = finite_runs(both)
    if not runs:
        raise ValueError("no common finite stretch")
    a, b = max(runs, key=lambda ab: ab[1] - ab[0])
    h_true = scipy.signal.hilbert(r[a:b])
    h_est = scipy.signal.hilbert(e[a:b])
    theta_true = np.angle(h_true)  # eq. 3.36, four-quadrant
    updated = np.real(np.abs(h_est) * np.exp(1j * theta_true))  # eq. 3.39-3.40
    return {
        "label": HILBERT_DIAGNOSTIC_LABEL,
        "start_index": int(a),
        "stop_index": int(b),
        "updated": updated,
        "DIAGNOSTIC_metrics": {
            "rmse": rmse(r[a:b], updated),
            "rmsd_pct": rmsd_pct(r[a:b], updated),
            "cc": cc(r[a:b], updated),
        },
    }
