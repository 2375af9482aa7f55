"""Registration of one run's profile to another profile (the consensus) by the profile itself.

Placement by GNSS and curvature leaves chainage errors of decimetres to ~1.5 m that change slowly
along a run (docs/lines-references-curves.md section 3); at the band's 6 m end a 1 m shift is a
phase error of 60°, which costs more than averaging gains.  The irregularity itself is a
fingerprint of the track: every run of the same track carries it, so a run's chainage error is
measured by cross-correlating its profile with the consensus in short windows.

Convention: a warp ``w(c)`` (m) says that the feature the consensus has at chainage ``c`` lies at
``c + w(c)`` in the run as placed.  :func:`apply_warp` resamples the run at ``c + w(c)``, which puts
it in the consensus frame.

Method (:func:`register`)
    1. a constant lag over the whole overlap, ±``global_search_m`` (FFT cross-correlation of all
       channels, normalised by the overlapping energy) -- catches a gross placement error;
    2. windows of ``window_m`` every ``step_m``: the lag within ±``max_shift_m`` of that which
       maximises the normalised cross-correlation summed over the channels, refined below a grid
       step by a parabola through the peak; windows with too little overlap, a peak correlation
       below ``min_cc`` or the peak on the search boundary are dropped; each window's standard
       deviation comes from the least-squares shift variance (residual power × correlation
       length / slope energy);
    3. a smooth warp: a piecewise-linear function (knots every ``knot_m``) fitted by weighted least
       squares to the window lags with a penalty on its second differences (``bend_sigma_m`` per
       knot), so a constant shift, a slow stretch and a drift over kilometres are all followed
       while single bad windows are not; clipped to ±(``global`` lag + ``max_shift_m``).

All functions are array-in / array-out on one uniform chainage grid; NaN marks "no estimate".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

__all__ = ["Warp", "window_shifts", "fit_warp", "register", "apply_warp", "global_lag", "xcorr_lag"]


@dataclass
class Warp:
    """A run's chainage correction, on knots of the consensus chainage.

    Attributes
    ----------
    knots_m : ndarray, shape (k,)
        Consensus chainage of the knots, m (increasing).
    shift_m : ndarray, shape (k,)
        Warp at the knots, m: the consensus' chainage ``c`` is at ``c + shift`` in the run as placed.
    sigma_m : ndarray, shape (k,)
        1σ of the warp at the knots, m (from the window fits; NaN where none).
    global_lag_m : float
        Step 1's constant lag, m.
    n_windows, n_used : int
        Windows tried and windows accepted.
    window_cc_median : float
        Median peak correlation of the accepted windows (NaN when none).
    """

    knots_m: np.ndarray
    shift_m: np.ndarray
    sigma_m: np.ndarray
    global_lag_m: float = 0.0
    n_windows: int = 0
    n_used: int = 0
    window_cc_median: float = float("nan")
    windows: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @classmethod
    def identity(cls) -> "Warp":
        """No correction."""
        return cls(np.array([0.0, 1.0]), np.zeros(2), np.full(2, np.nan))

    @classmethod
    def constant(cls, shift_m: float) -> "Warp":
        """A constant shift, m."""
        return cls(np.array([0.0, 1.0]), np.full(2, float(shift_m)), np.full(2, np.nan), float(shift_m))

    def at(self, chainage_m) -> np.ndarray:
        """Warp at the chainages given, m (linear between knots, constant beyond the end knots)."""
        return np.interp(np.asarray(chainage_m, dtype=float), self.knots_m, self.shift_m)

    @property
    def offset_m(self) -> float:
        """Mean warp over the knots, m."""
        return float(np.mean(self.shift_m))

    @property
    def stretch_m_per_km(self) -> float:
        """Least-squares slope of the warp, m per km (a distance-scale error of the run)."""
        if len(self.knots_m) < 2 or np.ptp(self.knots_m) == 0:
            return 0.0
        return float(np.polyfit(self.knots_m, self.shift_m, 1)[0] * 1000.0)

    def to_dict(self, max_knots: int = 2000) -> dict[str, Any]:
        """JSON-able summary (knots thinned to at most ``max_knots``)."""
        step = max(1, int(math.ceil(len(self.knots_m) / max_knots)))
        resid = self.shift_m - np.polyval(np.polyfit(self.knots_m, self.shift_m, 1), self.knots_m) \
            if len(self.knots_m) > 2 else np.zeros_like(self.shift_m)
        return {
            "offset_m": round(self.offset_m, 4),
            "stretch_m_per_km": round(self.stretch_m_per_km, 4),
            "max_abs_m": round(float(np.max(np.abs(self.shift_m))), 4),
            "nonlinear_rms_m": round(float(np.sqrt(np.mean(resid**2))), 4),
            "global_lag_m": round(self.global_lag_m, 4),
            "n_windows": int(self.n_windows),
            "n_used": int(self.n_used),
            "window_cc_median": None if not np.isfinite(self.window_cc_median) else round(float(self.window_cc_median), 4),
            "knots_m": [round(float(x), 2) for x in self.knots_m[::step]],
            "shift_m": [round(float(x), 4) for x in self.shift_m[::step]],
        }


def _as_channels(values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    return a[None, :] if a.ndim == 1 else a


def global_lag(run, ref, grid_m: float, search_m: float) -> tuple[float, float]:
    """Constant lag (m) maximising the cross-correlation of all channels, and its peak value.

    Parameters
    ----------
    run, ref : array_like, shape (n,) or (n_channels, n)
        Profiles on the same grid (NaN = none); ``run(c + lag) ≈ ref(c)``.
    grid_m : float
        Grid step, m.
    search_m : float
        Largest |lag| tried, m.

    Returns
    -------
    lag_m : float
        Sub-sample (parabolic) lag, m; 0 when nothing overlaps.
    cc : float
        Normalised correlation at the lag (each channel normalised by its own overlapping energy,
        then averaged over channels), –.
    """
    x = _as_channels(run)
    y = _as_channels(ref)
    q = 4 if grid_m < 0.5 and x.shape[1] > 4000 else 1
    if q > 1:
        # long records: a 1 m grid (block means of 4) is enough for a lag that the window search
        # refines anyway; the block mean keeps 6 m waves (gain 0.95) and is NaN if any sample is
        m = x.shape[1] // q * q
        x = x[:, :m].reshape(x.shape[0], -1, q).mean(axis=2)
        y = y[:, :m].reshape(y.shape[0], -1, q).mean(axis=2)
        grid_m = grid_m * q
    K = int(round(search_m / grid_m))
    n = x.shape[1]
    total = np.zeros(2 * K + 1)
    n_ch = 0
    for xc, yc in zip(x, y):
        mx, my = np.isfinite(xc), np.isfinite(yc)
        if mx.sum() < 16 or my.sum() < 16:
            continue
        x0 = np.where(mx, xc, 0.0)
        y0 = np.where(my, yc, 0.0)
        # full correlation: c[k] = sum_j x[j + k] y[j]; lags -K..K sit at n - 1 + k
        num = scipy.signal.correlate(x0, y0, mode="full", method="fft")[n - 1 - K:n + K]
        both = mx & my
        if both.sum() > 20 * max(K, 1):
            # long overlap: the overlapping energies hardly change with the lag; normalise once
            den = np.full(2 * K + 1, math.sqrt(float(np.sum(x0[both] ** 2) * np.sum(y0[both] ** 2))))
        else:
            ex = scipy.signal.correlate(x0**2, my.astype(float), mode="full", method="fft")[n - 1 - K:n + K]
            ey = scipy.signal.correlate(mx.astype(float), y0**2, mode="full", method="fft")[n - 1 - K:n + K]
            den = np.sqrt(np.maximum(ex, 0) * np.maximum(ey, 0))
        total += np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        n_ch += 1
    if n_ch == 0:
        return 0.0, float("nan")
    total /= n_ch
    i = int(np.argmax(total))
    frac = 0.0
    if 0 < i < 2 * K:
        y0, y1, y2 = total[i - 1], total[i], total[i + 1]
        d = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / d if d < 0 else 0.0
    return float((i - K + frac) * grid_m), float(total[i])


def xcorr_lag(run, ref, grid_m: float, search_m: float = 5.0) -> float:
    """The plain baseline's alignment: one constant cross-correlation lag over the overlap, m."""
    return global_lag(run, ref, grid_m, search_m)[0]


def window_shifts(run, ref, grid0_m: float, grid_m: float, *, window_m: float = 200.0, step_m: float = 100.0,
                  max_shift_m: float = 4.0, centre_lag_m: float = 0.0, min_cc: float = 0.5,
                  min_valid: float = 0.8, correlation_length_m: float = 2.0) -> dict[str, np.ndarray]:
    """Lag of the run against the reference in overlapping windows.

    Parameters
    ----------
    run, ref : array_like, shape (n,) or (n_channels, n)
        Profiles on the grid ``grid0_m + grid_m * arange(n)`` (NaN = none).
    grid0_m, grid_m : float
        Chainage of the first sample and grid step, m.
    window_m, step_m : float
        Window length and spacing, m.
    max_shift_m : float
        Search half-range around ``centre_lag_m``, m.
    centre_lag_m : float
        Centre of the search, m (the global lag).
    min_cc : float
        Windows whose peak normalised correlation is below this are dropped.
    min_valid : float
        Fraction of the window both profiles must cover.
    correlation_length_m : float
        Correlation length of the residual (band-limited) used for the shift variance, m.

    Returns
    -------
    dict of ndarray, shape (n_windows,)
        ``centre_m`` (window middle in the reference's chainage), ``shift_m``, ``sigma_m``, ``cc``
        and ``used`` (bool).
    """
    x = _as_channels(run)
    y = _as_channels(ref)
    n = x.shape[1]
    L = int(round(window_m / grid_m))
    S = int(round(step_m / grid_m))
    K = int(round(max_shift_m / grid_m))
    c0 = int(round(centre_lag_m / grid_m))
    empty = {k: np.zeros(0) for k in ("centre_m", "shift_m", "sigma_m", "cc")} | {"used": np.zeros(0, bool)}
    if n < L + 2 * (K + abs(c0)) + 2:
        return empty
    starts = np.arange(0, n - L + 1, S)
    pad = K + abs(c0) + 1
    nw = starts.size
    chans = []
    ch_used = np.zeros(nw)
    valid_ok = np.ones(nw, dtype=bool)
    slope_energy = np.zeros(nw)
    for ch in range(x.shape[0]):
        xm = np.isfinite(x[ch])
        ym = np.isfinite(y[ch])
        xp = np.concatenate([np.zeros(pad), np.where(xm, x[ch], 0.0), np.zeros(pad)])
        xmp = np.concatenate([np.zeros(pad), xm.astype(float), np.zeros(pad)])
        yw = sliding_window_view(np.where(ym, y[ch], 0.0), L)[starts]          # (w, L)
        ymw = sliding_window_view(ym.astype(float), L)[starts]
        ok_y = ymw.mean(axis=1) >= min_valid
        ey = np.sum(yw**2, axis=1)
        item = {"xv": sliding_window_view(xp, L), "xmv": sliding_window_view(xmp, L), "yw": yw, "ymw": ymw,
                "yw2": yw * yw}
        chans.append(item)
        # a channel counts in a window when both cover it at the centre lag
        xms0 = item["xmv"][starts + pad + c0]
        use_ch = ok_y & (ey > 0) & ((xms0 * ymw).mean(axis=1) >= min_valid)
        item["use"] = use_ch
        ch_used += use_ch
        dy = np.gradient(np.where(ym, y[ch], 0.0), grid_m)
        dyw = sliding_window_view(dy, L)[starts] * ymw
        slope_energy += np.where(use_ch, np.sum(dyw**2, axis=1) / np.where(ey > 0, ey, 1.0), 0.0)
        valid_ok &= ~(~use_ch & ok_y)  # a channel the reference has but the run lacks: drop window
    rows = np.arange(nw)

    def ncc_at(k_w: np.ndarray) -> np.ndarray:
        """Channel-averaged NCC of every window at its own lag ``k_w`` (samples, relative to c0)."""
        tot = np.zeros(nw)
        for it in chans:
            idx = starts + pad + c0 + k_w
            xs = it["xv"][idx]
            xms = it["xmv"][idx]
            # the arrays are zero where a profile has no value, so the products need no masks
            num = np.einsum("wj,wj->w", xs, it["yw"])
            ex = np.einsum("wj,wj,wj->w", xs, xs, it["ymw"])
            eyy = np.einsum("wj,wj->w", it["yw2"], xms)
            good = np.einsum("wj,wj->w", xms, it["ymw"]) >= min_valid * L
            den = np.sqrt(ex * eyy)
            tot += np.where(it["use"] & good & (den > 0), num / np.where(den > 0, den, 1.0), 0.0)
        return tot / np.maximum(ch_used, 1)

    # coarse search every 1 m (the correlation peak of a 6-60 m profile is several metres wide),
    # refined by a parabola, then the exact grid-step lags around it
    step = max(1, int(round(1.0 / grid_m)))
    coarse = np.unique(np.concatenate([np.arange(-K, K + 1, step), [K]]))
    cvals = np.array([ncc_at(np.full(nw, k)) for k in coarse])          # (n_coarse, w)
    jc = np.argmax(cvals, axis=0)
    jl, jr = np.clip(jc - 1, 0, coarse.size - 1), np.clip(jc + 1, 0, coarse.size - 1)
    c_0, c_1, c_2 = cvals[jl, rows], cvals[jc, rows], cvals[jr, rows]
    dd = c_0 - 2 * c_1 + c_2
    sub = np.where((jc > 0) & (jc < coarse.size - 1) & (dd < 0), 0.5 * (c_0 - c_2) / np.where(dd < 0, dd, -1.0), 0.0)
    kc = np.clip(np.rint(coarse[jc] + sub * step).astype(np.int64), -K, K)
    vals = {o: ncc_at(np.clip(kc + o, -K, K)) for o in (-1, 0, 1)}
    # walk to the local maximum on the grid (at most a few steps; the coarse parabola is close)
    for _ in range(3):
        move = np.where(vals[1] > vals[0], 1, np.where(vals[-1] > vals[0], -1, 0))
        move = np.where((kc + move >= -K) & (kc + move <= K), move, 0)
        if not move.any():
            break
        kc = kc + move
        vals = {o: ncc_at(np.clip(kc + o, -K, K)) for o in (-1, 0, 1)}
    kbest = kc
    y0, y1, y2 = vals[-1], vals[0], vals[1]
    peak = y1
    inner = (kbest > -K) & (kbest < K)
    d = y0 - 2 * y1 + y2
    frac = np.where(inner & (d < 0), 0.5 * (y0 - y2) / np.where(d < 0, d, -1.0), 0.0)
    shift = (kbest + c0 + frac) * grid_m
    # LS shift variance for unit-normalised signals: (1 - cc^2)/cc^2 noise-to-signal per sample,
    # one independent sample per correlation length, over the slope energy per unit power
    n_ind = max(correlation_length_m / grid_m, 1.0)
    nsr = np.clip((1.0 - peak**2) / np.maximum(peak**2, 1e-6), 1e-6, None)
    se = slope_energy / np.maximum(ch_used, 1)
    sigma = np.sqrt(nsr * n_ind / (L * np.maximum(se, 1e-12)) / np.maximum(ch_used, 1))
    used = valid_ok & inner & (peak >= min_cc)
    centre = grid0_m + (starts + 0.5 * (L - 1)) * grid_m
    return {"centre_m": centre, "shift_m": shift, "sigma_m": sigma, "cc": peak, "used": used}


def _hat_basis(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    B = np.zeros((len(x), len(knots)))
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    u = np.clip((x - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    rows = np.arange(len(x))
    B[rows, j] = 1.0 - u
    B[rows, j + 1] = u
    return B


def fit_warp(centre_m, shift_m, sigma_m, knots_m, *, bend_sigma_m: float = 0.02, prior_m: float = 0.0,
             prior_sigma_m: float = 3.0, max_abs_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smooth piecewise-linear warp through window lags (weighted LS, second-difference penalty).

    Parameters
    ----------
    centre_m, shift_m, sigma_m : array_like, shape (m,)
        Accepted window centres, lags and their 1σ, m.
    knots_m : array_like, shape (k,)
        Knot chainages, m (increasing, ``k >= 2``).
    bend_sigma_m : float
        1σ of the warp's second difference per knot, m: how much the chainage error may bend
        between neighbouring knots.
    prior_m, prior_sigma_m : float
        Weak prior on every knot (the global lag), m: keeps knots without windows determined.
    max_abs_m : float, optional
        The result is clipped to ±this, m.

    Returns
    -------
    shift_m : ndarray, shape (k,)
        Warp at the knots, m.
    sigma_m : ndarray, shape (k,)
        Its 1σ from the LS covariance, m.
    """
    from scipy.linalg import solveh_banded  # local: only the warp fit needs it

    knots = np.asarray(knots_m, dtype=float)
    c = np.asarray(centre_m, dtype=float)
    s = np.asarray(shift_m, dtype=float)
    w = 1.0 / np.maximum(np.asarray(sigma_m, dtype=float), 1e-4) ** 2
    nk = len(knots)
    # normal equations in banded form (hat basis: tridiagonal; second differences: pentadiagonal)
    ab = np.zeros((3, nk))  # upper form for solveh_banded: ab[2] diagonal, ab[1] 1st, ab[0] 2nd super
    rhs = np.full(nk, prior_m / prior_sigma_m**2)
    ab[2] += 1.0 / prior_sigma_m**2
    if c.size:
        j = np.clip(np.searchsorted(knots, c, side="right") - 1, 0, nk - 2)
        u = np.clip((c - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
        np.add.at(ab[2], j, w * (1 - u) ** 2)
        np.add.at(ab[2], j + 1, w * u**2)
        np.add.at(ab[1], j + 1, w * u * (1 - u))
        np.add.at(rhs, j, w * (1 - u) * s)
        np.add.at(rhs, j + 1, w * u * s)
    if nk >= 3:
        lam = 1.0 / bend_sigma_m**2
        # D^T D for rows (1, -2, 1)
        diag = np.zeros(nk)
        off1 = np.zeros(nk)
        off2 = np.zeros(nk)
        for r in range(nk - 2):
            diag[r] += 1
            diag[r + 1] += 4
            diag[r + 2] += 1
            off1[r + 1] += -2   # (r, r+1)
            off1[r + 2] += -2   # (r+1, r+2)
            off2[r + 2] += 1    # (r, r+2)
        ab[2] += lam * diag
        ab[1] += lam * off1
        ab[0] += lam * off2
    coef = solveh_banded(ab, rhs)
    # 1σ from the diagonal of the normal matrix (a lower bound; reporting only)
    sig = 1.0 / np.sqrt(ab[2])
    if max_abs_m is not None:
        coef = np.clip(coef, -max_abs_m, max_abs_m)
    return coef, sig


def register(run, ref, grid0_m: float, grid_m: float, *, global_search_m: float = 20.0,
             max_shift_m: float = 4.0, window_m: float = 200.0, step_m: float = 100.0, knot_m: float = 100.0,
             min_cc: float = 0.5, bend_sigma_m: float = 0.02, min_windows: int = 2) -> Warp:
    """Register a run to a reference profile: global lag, window lags, smooth warp.

    Parameters
    ----------
    run, ref : array_like, shape (n,) or (n_channels, n)
        The run and the reference on the same chainage grid ``grid0_m + grid_m * arange(n)``
        (NaN = no estimate); channels are used together (e.g. vertical and lateral, both in the
        line's up frame).
    grid0_m, grid_m : float
        Grid origin and step, m.
    global_search_m : float
        Search range of the constant pre-alignment, m.
    max_shift_m : float
        Search half-range of the window lags around the global lag, m; the warp is bounded by
        ``|global lag| + max_shift_m``.
    window_m, step_m, knot_m : float
        Window length, window spacing and knot spacing of the warp, m.
    min_cc : float
        Windows with a lower peak correlation are not used.
    bend_sigma_m : float
        Stiffness of the warp (see :func:`fit_warp`).
    min_windows : int
        With fewer accepted windows the warp is the global lag alone (constant).

    Returns
    -------
    Warp
    """
    x = _as_channels(run)
    y = _as_channels(ref)
    n = x.shape[1]
    both = np.any(np.isfinite(x), axis=0) & np.any(np.isfinite(y), axis=0)
    if both.sum() < 8:
        return Warp.identity()
    lag0, cc0 = global_lag(x, y, grid_m, global_search_m)
    if not np.isfinite(cc0) or cc0 < min_cc * 0.5:
        lag0 = 0.0
    win = window_shifts(x, y, grid0_m, grid_m, window_m=window_m, step_m=step_m, max_shift_m=max_shift_m,
                        centre_lag_m=lag0, min_cc=min_cc)
    covered = np.flatnonzero(np.any(np.isfinite(x), axis=0))
    lo = grid0_m + covered[0] * grid_m
    hi = grid0_m + covered[-1] * grid_m
    nk = max(2, int(math.ceil((hi - lo) / knot_m)) + 1)
    knots = np.linspace(lo, hi if hi > lo else lo + 1.0, nk)
    used = win["used"]
    n_used = int(used.sum())
    if n_used < min_windows:
        return Warp(knots, np.full(nk, lag0), np.full(nk, np.nan), lag0, int(used.size), n_used,
                    float(np.median(win["cc"][used])) if n_used else float("nan"), win)
    shift, sig = fit_warp(win["centre_m"][used], win["shift_m"][used], win["sigma_m"][used], knots,
                          bend_sigma_m=bend_sigma_m, prior_m=lag0, max_abs_m=abs(lag0) + max_shift_m)
    return Warp(knots, shift, sig, lag0, int(used.size), n_used, float(np.median(win["cc"][used])), win)


def _cubic_at(v: np.ndarray, src: np.ndarray) -> np.ndarray:
    """Keys cubic convolution (a = -1/2) of ``v`` at fractional indices ``src``.

    Uses the four neighbours when all are finite, linear interpolation when only the two around
    ``src`` are (a stretch end), NaN otherwise.
    """
    n = v.size
    out = np.full(src.shape, np.nan)
    inside = (src >= 0) & (src <= n - 1)
    i = np.floor(np.where(inside, src, 0)).astype(np.int64)
    i = np.minimum(i, n - 2)
    t = np.where(inside, src - i, 0.0)
    fin = np.isfinite(v)
    vv = np.where(fin, v, 0.0)
    f0, f1 = fin[i], fin[i + 1]
    lin = inside & f0 & f1
    im1 = np.clip(i - 1, 0, n - 1)
    ip2 = np.clip(i + 2, 0, n - 1)
    cub = lin & (i - 1 >= 0) & (i + 2 <= n - 1) & fin[im1] & fin[ip2]
    t2, t3 = t * t, t * t * t
    w_m1 = -0.5 * t3 + t2 - 0.5 * t
    w_0 = 1.5 * t3 - 2.5 * t2 + 1.0
    w_1 = -1.5 * t3 + 2.0 * t2 + 0.5 * t
    w_2 = 0.5 * t3 - 0.5 * t2
    cubic = w_m1 * vv[im1] + w_0 * vv[i] + w_1 * vv[i + 1] + w_2 * vv[ip2]
    linear = (1.0 - t) * vv[i] + t * vv[i + 1]
    out = np.where(cub, cubic, np.where(lin, linear, np.nan))
    # exactly on a grid point: the value itself (also at the last point)
    on = inside & (np.abs(src - np.rint(src)) < 1e-9)
    j = np.clip(np.rint(src).astype(np.int64), 0, n - 1)
    return np.where(on & fin[j], v[j], np.where(on, np.nan, out))


def apply_warp(values, grid0_m: float, grid_m: float, warp: Warp, *, linear: bool = False) -> np.ndarray:
    """Resample a run into the consensus frame: ``out(c) = values(c + w(c))``.

    Cubic convolution (Keys) between grid points: linear interpolation would attenuate a 6 m
    wavelength by up to 0.9 % half-way between grid points (0.25 m); the cubic kernel's error at
    24 points per wavelength is below 0.05 %.  Near the end of a finite stretch linear; NaN where
    the source lies outside every finite stretch.

    Parameters
    ----------
    values : array_like, shape (n,) or (n_channels, n)
        On the grid ``grid0_m + grid_m * arange(n)``.
    grid0_m, grid_m : float
    warp : Warp
    linear : bool
        Linear interpolation only (for smooth quantities such as a standard deviation).

    Returns
    -------
    ndarray, same shape as ``values``
    """
    a = np.asarray(values, dtype=float)
    x = _as_channels(a)
    n = x.shape[1]
    grid = grid0_m + grid_m * np.arange(n)
    src = (grid + warp.at(grid) - grid0_m) / grid_m  # fractional source index
    out = np.empty_like(x)
    for ch in range(x.shape[0]):
        if linear:
            fin = np.isfinite(x[ch])
            idx = np.arange(n, dtype=float)
            val = np.interp(src, idx, np.where(fin, x[ch], 0.0), left=np.nan, right=np.nan)
            ok = np.interp(src, idx, fin.astype(float), left=0.0, right=0.0) > 1.0 - 1e-9
            out[ch] = np.where(ok, val, np.nan)
        else:
            out[ch] = _cubic_at(x[ch], src)
    return out if a.ndim > 1 else out[0]
