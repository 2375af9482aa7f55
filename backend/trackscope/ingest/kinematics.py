"""Speed and distance: 1 Hz GNSS speed fused with the longitudinal acceleration.

Model (continuous time, per sample of the uniform IMU grid)::

    s' = v                      distance travelled, m
    v' = a_lon - b + w_a        a_lon: measured longitudinal kinematic acceleration, m/s^2
    b' = w_b                    slowly varying acceleration bias (tilt error, track gradient), m/s^2

with white ``w_a`` (PSD ``q_acc``) and ``w_b`` (PSD ``q_bias``).  GNSS speed fixes
measure ``v`` (standard deviation ``gnss_sigma_mps``, white).  A Kalman filter
runs forward over "knots" (every GNSS fix, every piece boundary and at least one
knot per second) with the exact discretisation of the model between knots, and a
Rauch-Tung-Striebel smoother runs back.  Between knots the 100 Hz speed and
distance are the integrated acceleration plus the linear share of the smoothed
correction (the conditional mean of a random walk pinned at both ends).

Across a time gap in the IMU data (a split between pieces) there is no
acceleration: the interval is a knot interval with zero input and a large process
noise ``q_gap``; the GNSS speeds on both sides place the next piece, with the
distance uncertainty that implies.  ``distance_sigma_m`` is the smoothed standard
deviation of ``s`` (it starts at 0: distance is counted from the first sample).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.ingest.validation import GAP_SPLIT_S, GNSS_OUTAGE_MAX_S, GNSS_OUTAGE_WARN_S, STOP_SPEED_MPS
from trackscope.track.earth import haversine_m
from trackscope.track.runs import mask_runs

#: PSD of the white acceleration error driving the speed, m^2/s^3.
Q_ACC = 0.003
#: PSD of the bias random walk, m^2/s^5 (0.1 m/s^2 change in ~100 s).
Q_BIAS = 1e-4
#: PSD of the unknown acceleration across a gap without IMU data, m^2/s^3.
Q_GAP = 0.5
#: Default standard deviation of a GNSS (Doppler) speed fix, m/s.
GNSS_SIGMA_MPS = 0.2
#: Prior standard deviation of the bias, m/s^2 (a 2 deg tilt error plus a 25 per-mille gradient).
BIAS_SIGMA0 = 0.3
#: GNSS speed below which, with a quiet accelerometer, the train is taken as standing (v = 0).
ZUPT_SPEED_MPS = 0.3
ZUPT_SIGMA_MPS = 0.02
#: A stop is at least this long, s.
MIN_STOP_S = 1.0


@dataclass
class Kinematics:
    """Fused speed and distance on the sample grid.

    Attributes
    ----------
    speed_mps : numpy.ndarray, shape (n,)
        Smoothed speed, m/s (>= 0, finite everywhere).
    distance_m : numpy.ndarray, shape (n,)
        Distance travelled since the first sample, m (non-decreasing).
    distance_sigma_m : numpy.ndarray, shape (n,)
        Standard deviation of ``distance_m`` under the model, m.
    speed_sigma_mps : numpy.ndarray, shape (n,)
        Standard deviation of ``speed_mps``, m/s.
    moving : numpy.ndarray of bool, shape (n,)
        Speed at least ``stop_speed_mps`` and the speed trustworthy (``speed_valid``).
    speed_valid : numpy.ndarray of bool, shape (n,)
        False in the middle of a GNSS outage longer than the dead-reckoning limit.
    bias_mps2 : numpy.ndarray, shape (n,)
        Smoothed longitudinal acceleration bias, m/s^2.
    stops : list of (float, float)
        ``(t0_s, t1_s)`` of each stop of at least :data:`MIN_STOP_S`.
    outages : list of (float, float)
        ``(t0_s, t1_s)`` of each stretch longer than the warning limit without a GNSS speed.
    warnings : list of str
    """

    speed_mps: np.ndarray
    distance_m: np.ndarray
    distance_sigma_m: np.ndarray
    speed_sigma_mps: np.ndarray
    moving: np.ndarray
    speed_valid: np.ndarray
    bias_mps2: np.ndarray
    stops: list[tuple[float, float]] = field(default_factory=list)
    outages: list[tuple[float, float]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def speed_from_positions(
    t_s: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, *, window: int = 5,
    position_sigma_m: float = 3.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed measurements from GNSS positions (chord over ``window`` fix intervals).

    Parameters
    ----------
    t_s, lat_deg, lon_deg : numpy.ndarray, shape (m,)
        Fix times (s) and positions (degrees), increasing time.
    window : int
        Number of fix intervals per chord.
    position_sigma_m : float
        Position noise of one fix, m.

    Returns
    -------
    t_mid_s, speed_mps, sigma_mps : numpy.ndarray, shape (k,)
        Chord mid-times, mean speeds over the chord and their standard deviation
        (``sqrt(2) * position_sigma_m / chord duration``).
    """
    m = len(t_s)
    if m < 2:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    w = int(min(window, m - 1))
    d = haversine_m(lat_deg[:-w], lon_deg[:-w], lat_deg[w:], lon_deg[w:])
    dur = t_s[w:] - t_s[:-w]
    ok = dur > 0
    t_mid = 0.5 * (t_s[w:] + t_s[:-w])
    return t_mid[ok], d[ok] / dur[ok], np.sqrt(2.0) * position_sigma_m / dur[ok]


#: Searched GNSS speed latencies, s (a fix row is logged after the speed it reports).
LAG_SEARCH_S = (-0.5, 2.0)
LAG_STEP_S = 0.05


def estimate_gnss_lag(
    t_s: np.ndarray,
    acc_long_mps2: np.ndarray,
    gnss_t_s: np.ndarray,
    gnss_speed_mps: np.ndarray,
    *,
    gap_s: float = GAP_SPLIT_S,
    window: int = 11,
    min_improvement: float | None = None,
) -> tuple[float, dict]:
    """Latency of the GNSS speed relative to the accelerometer.

    For each candidate lag ``tau`` the GNSS speeds are compared with the integrated
    acceleration at ``t_fix - tau``; their difference is the speed's constant of
    integration plus the integrated bias, which is smooth, so a local straight-line fit over
    ``window`` fixes is removed and the residual variance is measured. Acceleration onsets and
    ends make a wrong lag visible as residual steps of ``jerk * error``. The lag with the
    smallest residual variance wins if it beats ``tau = 0`` by at least ``min_improvement``
    (relative); otherwise 0 is returned.

    Parameters
    ----------
    t_s, acc_long_mps2 : numpy.ndarray, shape (n,)
        Sample times (s) and longitudinal acceleration (m/s^2).
    gnss_t_s, gnss_speed_mps : numpy.ndarray, shape (m,)
        Fix times (s) and speeds (m/s), valid only, increasing time.
    gap_s : float
        Time step treated as a gap, s.
    window : int
        Fixes per local detrending fit (odd).
    min_improvement : float, optional
        Required relative reduction of the residual variance; default ``max(0.01, 10 / n)``
        for ``n`` usable fixes (chance improvements of the best of the 51 candidates are of
        order a few ``/ n``).

    Returns
    -------
    lag_s : float
        Estimated latency (fix row time minus measurement time), s; 0 when not identifiable.
    info : dict
        ``{"lag_s", "candidate_s", "improvement", "n_fix"}``.
    """
    t = np.asarray(t_s, float)
    a = np.asarray(acc_long_mps2, float)
    gt = np.asarray(gnss_t_s, float)
    gv = np.asarray(gnss_speed_mps, float)
    info = {"lag_s": 0.0, "candidate_s": None, "improvement": 0.0, "n_fix": 0}
    if t.size < 2 or gt.size < 4 * window:
        return 0.0, info
    dt = np.diff(t)
    gap = dt >= gap_s
    dv = 0.5 * (a[1:] + a[:-1]) * dt
    dv[gap] = 0.0
    A = np.concatenate([[0.0], np.cumsum(dv)])
    piece = np.concatenate([[0], np.cumsum(gap)])
    lags = np.arange(LAG_SEARCH_S[0], LAG_SEARCH_S[1] + 1e-9, LAG_STEP_S)
    # Fixes usable for every candidate: moving (no rectified noise), inside the data.
    ok = (gv > 1.0) & (gt - lags[-1] >= t[0]) & (gt - lags[0] <= t[-1])
    # Work per run of consecutive usable fixes within one piece, 1-s-ish spacing.
    idx = np.flatnonzero(ok)
    if idx.size < 4 * window:
        return 0.0, info
    pc = piece[np.clip(np.searchsorted(t, gt[idx]), 0, t.size - 1)]
    brk = np.flatnonzero((np.diff(idx) > 1) | (np.diff(gt[idx]) > 1.5) | (np.diff(pc) != 0)) + 1
    runs = [r for r in np.split(idx, brk) if r.size >= window]
    n_fix = int(sum(r.size for r in runs))
    info["n_fix"] = n_fix
    if n_fix < 4 * window:
        return 0.0, info
    var = np.zeros(lags.size)
    for k, tau in enumerate(lags):
        total = 0.0
        for r in runs:
            res = gv[r] - np.interp(gt[r] - tau, t, A)
            res = res - scipy.signal.savgol_filter(res, window, 1, mode="interp")
            total += float(np.sum(res * res))
        var[k] = total / n_fix
    k0 = int(np.argmin(np.abs(lags)))
    kb = int(np.argmin(var))
    improvement = 1.0 - var[kb] / var[k0] if var[k0] > 0 else 0.0
    info.update(candidate_s=round(float(lags[kb]), 3), improvement=round(float(improvement), 4))
    if min_improvement is None:
        min_improvement = max(0.01, 10.0 / n_fix)
    if improvement >= min_improvement:
        info["lag_s"] = round(float(lags[kb]), 3)
    return float(info["lag_s"]), info


def _q_matrix(T: float, q_a: float, q_b: float) -> np.ndarray:
    """Exact process-noise covariance over ``T`` for the (s, v, b) model."""
    T2, T3 = T * T, T * T * T
    return np.array([
        [q_a * T3 / 3 + q_b * T2 * T3 / 20, q_a * T2 / 2 + q_b * T2 * T2 / 8, -q_b * T3 / 6],
        [q_a * T2 / 2 + q_b * T2 * T2 / 8, q_a * T + q_b * T3 / 3, -q_b * T2 / 2],
        [-q_b * T3 / 6, -q_b * T2 / 2, q_b * T],
    ])


def fuse_speed_distance(
    t_s: np.ndarray,
    acc_long_mps2: np.ndarray,
    gnss_t_s: np.ndarray,
    gnss_speed_mps: np.ndarray,
    *,
    gnss_sigma_mps: float | np.ndarray = GNSS_SIGMA_MPS,
    stationary: np.ndarray | None = None,
    q_acc: float = Q_ACC,
    q_bias: float = Q_BIAS,
    q_gap: float = Q_GAP,
    gap_s: float = GAP_SPLIT_S,
    outage_max_s: float = GNSS_OUTAGE_MAX_S,
    stop_speed_mps: float = STOP_SPEED_MPS,
) -> Kinematics:
    """Fuse GNSS speed with longitudinal acceleration into speed and distance.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Sample times, s, increasing; steps of at least ``gap_s`` are gaps without IMU data.
    acc_long_mps2 : numpy.ndarray, shape (n,)
        Longitudinal kinematic acceleration (forward +), m/s^2.
    gnss_t_s, gnss_speed_mps : numpy.ndarray, shape (m,)
        Times (s, same clock as ``t_s``) and values (m/s) of the speed fixes; NaN or
        negative values are ignored.
    gnss_sigma_mps : float or numpy.ndarray, shape (m,)
        Standard deviation of each fix, m/s.
    stationary : numpy.ndarray of bool, shape (n,), optional
        Samples where the accelerometer is quiet; a fix below :data:`ZUPT_SPEED_MPS`
        there is taken as an exact standstill (zero-velocity update).
    q_acc, q_bias, q_gap : float
        Process-noise PSDs (see module docstring).
    gap_s : float
        Time step treated as a gap, s.
    outage_max_s : float
        Longest GNSS outage bridged on acceleration alone, s; in longer outages the
        samples farther than half of it from every fix are marked not ``speed_valid``
        (at the ends of the log, farther than all of it from the first/last fix).
    stop_speed_mps : float
        Below this the train is stopped, m/s.

    Returns
    -------
    Kinematics
    """
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(acc_long_mps2, dtype=np.float64)
    n = t.size
    if n < 2:
        raise ValueError("need at least two samples")
    gt = np.asarray(gnss_t_s, dtype=np.float64)
    gv = np.asarray(gnss_speed_mps, dtype=np.float64)
    gs = np.broadcast_to(np.asarray(gnss_sigma_mps, dtype=np.float64), gt.shape).copy()
    ok = np.isfinite(gt) & np.isfinite(gv) & (gv >= 0) & (gt >= t[0] - 0.5) & (gt <= t[-1] + 0.5)
    gt, gv, gs = gt[ok], gv[ok], gs[ok]
    order = np.argsort(gt, kind="stable")
    gt, gv, gs = gt[order], gv[order], gs[order]

    dt = np.diff(t)
    gap = dt >= gap_s
    # Trapezoidal velocity increment (zero across gaps), and its integral for distance.
    dv = 0.5 * (a[1:] + a[:-1]) * dt
    dv[gap] = 0.0
    A = np.concatenate([[0.0], np.cumsum(dv)])
    B = np.concatenate([[0.0], np.cumsum(0.5 * (A[1:] + A[:-1]) * dt)])

    # Knots: fixes (nearest sample), both ends of every gap, one per second at least.
    fix_idx = np.clip(np.searchsorted(t, gt), 0, n - 1)
    prev = np.clip(fix_idx - 1, 0, n - 1)
    fix_idx = np.where(np.abs(t[prev] - gt) < np.abs(t[fix_idx] - gt), prev, fix_idx)
    step = max(int(round(1.0 / np.median(dt[~gap]))) if (~gap).any() else 1, 1)
    gap_idx = np.flatnonzero(gap)
    knots = np.unique(np.concatenate([np.arange(0, n, step), [n - 1], fix_idx, gap_idx, gap_idx + 1]))
    K = knots.size
    # Measurements per knot (the first fix on a knot wins; stationary fixes become v = 0).
    z = np.full(K, np.nan)
    r = np.full(K, np.nan)
    kpos = np.searchsorted(knots, fix_idx)
    for j in range(gt.size - 1, -1, -1):
        zj, sj = gv[j], gs[j]
        if stationary is not None and zj < ZUPT_SPEED_MPS and stationary[fix_idx[j]]:
            zj, sj = 0.0, ZUPT_SIGMA_MPS
        z[kpos[j]] = zj
        r[kpos[j]] = sj * sj

    # Forward Kalman filter over the knots.
    xf = np.zeros((K, 3))
    Pf = np.zeros((K, 3, 3))
    xp = np.zeros((K, 3))
    Pp = np.zeros((K, 3, 3))
    Fs = np.zeros((K, 3, 3))
    v0 = gv[0] if gv.size else 0.0
    x = np.array([0.0, v0, 0.0])
    P = np.diag([0.0, 25.0, BIAS_SIGMA0**2])
    H = np.array([0.0, 1.0, 0.0])
    for k in range(K):
        if k > 0:
            i0, i1 = knots[k - 1], knots[k]
            T = t[i1] - t[i0]
            is_gap = i1 == i0 + 1 and gap[i0]
            F = np.array([[1.0, T, -0.5 * T * T], [0.0, 1.0, -T], [0.0, 0.0, 1.0]])
            u = np.array([B[i1] - B[i0] - A[i0] * T, A[i1] - A[i0], 0.0])
            x = F @ x + u
            P = F @ P @ F.T + _q_matrix(T, q_gap if is_gap else q_acc, q_bias)
            Fs[k] = F
        xp[k], Pp[k] = x, P
        if np.isfinite(z[k]):
            S = P[1, 1] + r[k]
            Kg = P[:, 1] / S
            x = x + Kg * (z[k] - x[1])
            P = P - np.outer(Kg, H @ P)
            P = 0.5 * (P + P.T)
        xf[k], Pf[k] = x, P
    # Rauch-Tung-Striebel smoother.
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(K - 2, -1, -1):
        C = np.linalg.solve(Pp[k + 1], Fs[k + 1] @ Pf[k]).T  # Pf F' Pp^-1 (Pp symmetric)
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T

    # Samples between knots: integrated acceleration + linear share of the smoothed mismatch.
    seg = np.clip(np.searchsorted(knots, np.arange(n), side="right") - 1, 0, K - 2)
    k0, k1 = knots[seg], knots[seg + 1]
    tau = t - t[k0]
    T = t[k1] - t[k0]
    frac = np.where(T > 0, tau / np.where(T > 0, T, 1.0), 0.0)
    s0, v0s, b0 = xs[seg, 0], xs[seg, 1], xs[seg, 2]

    def reconstruct(idx, tau_):
        v_ = v0s + (A[idx] - A[k0]) - b0 * tau_
        s_ = s0 + v0s * tau_ + (B[idx] - B[k0] - A[k0] * tau_) - 0.5 * b0 * tau_ * tau_
        return s_, v_

    s_i, v_i = reconstruct(np.arange(n), tau)
    s_e, v_e = reconstruct(k1, T)
    v = v_i + frac * (xs[seg + 1, 1] - v_e)
    s = s_i + frac * (xs[seg + 1, 0] - s_e)
    sig_s_k = np.sqrt(np.clip(Ps[:, 0, 0], 0, None))
    sig_v_k = np.sqrt(np.clip(Ps[:, 1, 1], 0, None))
    t_k = t[knots]
    sigma_s = np.interp(t, t_k, sig_s_k)
    sigma_v = np.interp(t, t_k, sig_v_k)
    bias = np.interp(t, t_k, xs[:, 2])

    speed = np.clip(v, 0.0, None)
    distance = np.maximum.accumulate(s - s[0])

    # GNSS outages and the dead-reckoning limit.
    warnings: list[str] = []
    valid = np.ones(n, dtype=bool)
    outages: list[tuple[float, float]] = []
    if gt.size == 0:
        valid[:] = False
        warnings.append("no GNSS speed at all: the speed is unknown (acceleration alone cannot "
                        "fix its level)")
        outages.append((float(t[0]), float(t[-1])))
    else:
        ft = t[np.unique(fix_idx)]
        edges = np.concatenate([[t[0]], ft, [t[-1]]])
        for e0, e1 in zip(edges[:-1], edges[1:]):
            if e1 - e0 > GNSS_OUTAGE_WARN_S:
                outages.append((float(e0), float(e1)))
        nxt = np.searchsorted(ft, t)
        t_prev = np.where(nxt > 0, ft[np.clip(nxt - 1, 0, ft.size - 1)], -np.inf)
        t_next = np.where(nxt < ft.size, ft[np.clip(nxt, 0, ft.size - 1)], np.inf)
        edge = ~np.isfinite(t_prev) | ~np.isfinite(t_next)
        near = np.minimum(t - t_prev, t_next - t)
        valid = np.where(edge, near <= outage_max_s, near <= 0.5 * outage_max_s)
        if not valid.all():
            warnings.append(f"{np.count_nonzero(~valid) / n * 100:.1f} % of the samples lie too deep in "
                            f"GNSS outages (> {outage_max_s:.0f} s): not analysed")
    moving = (speed >= stop_speed_mps) & valid
    stops = []
    for i0, i1 in mask_runs(speed < stop_speed_mps):
        if t[i1 - 1] - t[i0] >= MIN_STOP_S:
            stops.append((float(t[i0]), float(t[i1 - 1])))
    return Kinematics(
        speed_mps=speed, distance_m=distance, distance_sigma_m=sigma_s, speed_sigma_mps=sigma_v,
        moving=moving, speed_valid=valid, bias_mps2=bias, stops=stops, outages=outages,
        warnings=warnings,
    )
