"""Chainage placement of runs on a line.

Placement (:func:`place_run`) first map-matches the GNSS fixes to the line's polyline and fits a
smooth chainage(distance) mapping, then refines it by cross-correlating the curvature measured by
the yaw-rate sensor (yaw rate / speed, in distance) with the design curvature around every
transition curve (dissertation section 5.2.2.2, done automatically instead of by hand).
The line model itself is :mod:`trackscope.track.line`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.track.earth import latlon_to_local
from trackscope.track.line import Line
from trackscope.track.runs import mask_runs

__all__ = ["Placement", "place_run", "measured_curvature"]

# ----------------------------------------------------------------------------------------------
# placement
# ----------------------------------------------------------------------------------------------
@dataclass
class Placement:
    """Where a run lies on a line.

    Attributes
    ----------
    chainage_m : ndarray, shape (n,)
        Line chainage of the track point below the sensor, per sample (NaN when not placed).
    direction : str
        ``"up"`` (increasing chainage) or ``"down"``.
    offset_m : float
        Chainage at distance 0 (the mapping's constant term), m.
    scale : float
        Mean d(chainage)/d(distance) magnitude (1 + distance scale error).
    residual_m : float
        Alignment residual: RMS disagreement, m, between the curvature-correlation anchors and the
        final mapping (GNSS along-track residual RMS / sqrt(n) when there were no anchors; NaN
        when nothing was matched).
    method : str
        ``"gnss+curvature"``, ``"gnss"``, ``"curvature"`` (stations + curvature, no GNSS),
        ``"stations"`` (from/to stations only) or ``"none"``.
    matched_stations : list of str
        Stations passed by the placed run, in running order.
    warnings : list of str
    details : dict
        Diagnostics: anchors (distance, chainage correction, sigma, residual), GNSS residual RMS,
        number of fixes used, median / max chainage sigma.
    chainage_sigma_m : ndarray, shape (n,) or None
        Standard deviation of ``chainage_m`` from the least-squares fit (its weights: GNSS
        sigma inflated for correlation, anchor sigma from the correlation fit), m.
    """

    chainage_m: np.ndarray
    direction: str
    offset_m: float
    scale: float
    residual_m: float
    method: str
    matched_stations: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)
    chainage_sigma_m: np.ndarray | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (without the per-sample chainage)."""
        return {
            "direction": self.direction,
            "offset_m": float(self.offset_m),
            "scale": float(self.scale),
            "residual_m": None if not math.isfinite(self.residual_m) else float(self.residual_m),
            "method": self.method,
            "matched_stations": list(self.matched_stations),
            "n_anchors": int(self.details.get("n_anchors", 0)),
            "chainage_sigma_median_m": self.details.get("chainage_sigma_median_m"),
            "chainage_sigma_max_m": self.details.get("chainage_sigma_max_m"),
            "warnings": list(self.warnings),
        }


def _project_to_polyline(east, north, poly_e, poly_n, poly_c):
    """Nearest-point chainage and signed cross-track offset of points on a polyline."""
    pts = np.column_stack([poly_e, poly_n])
    tree = scipy.spatial.cKDTree(pts)
    _, idx = tree.query(np.column_stack([east, north]))
    out_c = np.empty(len(east))
    out_x = np.empty(len(east))
    k = len(poly_c)
    for j, i in enumerate(idx):
        best = (math.inf, 0.0, 0.0)
        for a in (i - 1, i):
            if a < 0 or a + 1 >= k:
                continue
            ax, ay = pts[a]
            bx, by = pts[a + 1]
            dx, dy = bx - ax, by - ay
            L2 = dx * dx + dy * dy
            u = 0.0 if L2 == 0 else ((east[j] - ax) * dx + (north[j] - ay) * dy) / L2
            u = min(1.0, max(0.0, u))
            px, py = ax + u * dx, ay + u * dy
            dist = math.hypot(east[j] - px, north[j] - py)
            if dist < best[0]:
                # cross-track + = right of the up direction
                cross = ((east[j] - ax) * dy - (north[j] - ay) * dx) / math.sqrt(L2) if L2 > 0 else 0.0
                best = (dist, poly_c[a] + u * (poly_c[a + 1] - poly_c[a]), cross)
        out_c[j], out_x[j] = best[1], best[2]
    return out_c, out_x


def _hat_basis(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Linear B-spline (hat) basis matrix, shape (len(x), len(knots))."""
    B = np.zeros((len(x), len(knots)))
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    u = (x - knots[j]) / (knots[j + 1] - knots[j])
    u = np.clip(u, 0.0, 1.0)
    rows = np.arange(len(x))
    B[rows, j] = 1.0 - u
    B[rows, j + 1] = u
    return B


def _fit_mapping(knots, d_obs, c_obs, w_obs, smooth_sigma_m, prior=None, return_cov=False):
    """Weighted LS of chainage(distance) on a hat basis with a second-difference penalty.

    ``smooth_sigma_m`` is a scalar or one value per interior knot (shape (nk - 2,)).
    """
    B = _hat_basis(d_obs, knots)
    A = [B * np.sqrt(w_obs)[:, None]]
    y = [c_obs * np.sqrt(w_obs)]
    nk = len(knots)
    if nk >= 3:
        D = np.zeros((nk - 2, nk))
        for i in range(nk - 2):
            h1, h2 = knots[i + 1] - knots[i], knots[i + 2] - knots[i + 1]
            # second difference scaled to a slope change (chainage/distance), per knot spacing
            D[i, i], D[i, i + 1], D[i, i + 2] = 1 / h1, -(1 / h1 + 1 / h2), 1 / h2
        h = float(np.median(np.diff(knots)))
        A.append(D * h / np.broadcast_to(np.asarray(smooth_sigma_m, dtype=float), (nk - 2,))[:, None])
        y.append(np.zeros(nk - 2))
    if prior is not None:  # weak prior: chainage = c0 + slope * distance
        c0, slope, sigma = prior
        A.append(np.eye(nk) / sigma)
        y.append((c0 + slope * knots) / sigma)
    Am = np.vstack(A)
    ym = np.concatenate(y)
    # normal equations: small (knots x knots) and well conditioned thanks to the prior / penalty
    N = Am.T @ Am
    coef = np.linalg.solve(N + 1e-12 * np.eye(nk), Am.T @ ym)
    if return_cov:
        return coef, np.linalg.inv(N + 1e-12 * np.eye(nk))
    return coef


def _mapping_sigma(x, knots, cov):
    """Standard deviation of the hat-basis mapping at x from the knot covariance."""
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    u = np.clip((x - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    var = (1 - u) ** 2 * cov[j, j] + u**2 * cov[j + 1, j + 1] + 2 * u * (1 - u) * cov[j, j + 1]
    return np.sqrt(np.maximum(var, 0.0))


def _lowpass_distance(x: np.ndarray, step_m: float, cutoff_wavelength_m: float) -> np.ndarray:
    b, a = scipy.signal.butter(2, (1.0 / cutoff_wavelength_m) / (0.5 / step_m))
    return scipy.signal.filtfilt(b, a, x)


def measured_curvature(t_s, distance_m, yaw_rate_rps, speed_mps, grid_d, v_min_mps):
    """Curvature (+ = right turn) vs travelled distance from the yaw rate.

    The heading is integrated in time only while moving faster than ``v_min_mps`` (so a gyro
    bias during stops does not create heading steps), sampled on the distance grid and
    differentiated there: no division by a small speed.
    """
    moving = np.asarray(speed_mps) > v_min_mps
    r = np.where(moving, yaw_rate_rps, 0.0)
    # remove a constant gyro bias estimated while standing still, when there are stops
    still = np.asarray(speed_mps) < 0.2
    if still.sum() > 200:
        r = np.where(moving, yaw_rate_rps - np.median(yaw_rate_rps[still]), 0.0)
    # trapezoidal integration: a rectangle rule would shift the heading by half a sample
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t_s))])
    d_u, iu = np.unique(distance_m, return_index=True)
    h_grid = np.interp(grid_d, d_u, heading[iu])
    return np.gradient(h_grid, grid_d)


def _body_average_kernel(step_m: float, half_base_m: float):
    n = int(round(half_base_m / step_m))
    if n <= 0:
        return None
    return np.ones(2 * n + 1) / (2 * n + 1)


def place_run(
    t_s,
    distance_m,
    lat_deg,
    lon_deg,
    yaw_rate_rps,
    speed_mps,
    line: Line,
    direction: str | None = None,
    from_station: str | None = None,
    to_station: str | None = None,
    reference_curvature=None,
    *,
    sensor_x_m: float = 0.0,
    half_base_m: float = 0.0,
    gnss_sigma_m: float = 4.0,
    gnss_correlation_s: float = 30.0,
    max_cross_track_m: float = 60.0,
    search_m: float = 40.0,
    curvature_lowpass_m: float = 80.0,
    distance_sigma_m=None,
    scale_drift: float = 0.0003,
) -> Placement:
    """Place a run on the line's chainage.

    1. GNSS fixes are projected onto the line's polyline (nearest point, cross-track offset
       checked); a robust straight-line fit of chainage against travelled distance gives the
       direction, offset and scale.
    2. The curvature measured by the yaw-rate sensor (heading integrated in time, differentiated
       in distance) is low-passed (40 m) together with the design (or reference) curvature, which
       is first averaged over the car body's bogie base and moved to the body centre; around each
       transition curve the lag that maximises their normalised cross-correlation is found
       (±``search_m``, sub-sample by parabolic interpolation). Each lag is an *anchor*.
    3. Chainage(distance) is a piecewise-linear function (knots every 100 m of distance) fitted by
       weighted least squares to the GNSS chainages (σ = ``gnss_sigma_m``, outliers rejected) and
       the anchors (σ from the correlation fit), with a penalty on changes of the scale.

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Sample times, s.
    distance_m : array_like, shape (n,)
        Distance travelled by the sensor since the first sample, m (non-decreasing).
    lat_deg, lon_deg : array_like, shape (n,)
        GNSS fixes on the rows where one arrived, NaN elsewhere (or None when there is no GNSS).
    yaw_rate_rps : array_like, shape (n,)
        Car-body yaw rate, rad/s, nose-right positive (vehicle frame, ``-gyro_z``).
    speed_mps : array_like, shape (n,)
        Speed, m/s.
    line : Line
    direction : {"up", "down"} or None
        Running direction; None = decide from GNSS (or from the stations).
    from_station, to_station : str, optional
        Codes of the stations the run starts / ends at (used without GNSS, and to check).
    reference_curvature : tuple (chainage_m, curvature_1pm), optional
        Measured curvature of the line (e.g. from a recording car) used instead of the design.
    sensor_x_m : float
        Sensor position forward of the car-body centre, m: the body's yaw follows the track
        ``sensor_x_m`` behind the sensor.
    half_base_m : float
        Half the car body's bogie-centre distance, m (body yaw ≈ track heading averaged over it).
    distance_sigma_m : array_like, shape (n,), optional
        Standard deviation of ``distance_m`` per sample, m (``Piece.distance_sigma_m``): where it
        grows (GNSS outages, stops) the mapping may bend more.
    scale_drift : float
        Expected change of the distance scale per knot (100 m) of distance, –.
    curvature_lowpass_m : float
        Low-pass cut-off wavelength applied to measured and design curvature alike, m.
    gnss_sigma_m, max_cross_track_m, search_m : float
        GNSS along-track noise, m; fixes further than this from the line are ignored, m; lag
        search range of the curvature correlation, m.

    Returns
    -------
    Placement
    """
    t = np.asarray(t_s, dtype=float)
    d = np.asarray(distance_m, dtype=float)
    n = len(t)
    yaw = np.asarray(yaw_rate_rps, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    if not (len(d) == len(yaw) == len(v) == n):
        raise ValueError("place_run: t_s, distance_m, yaw_rate_rps and speed_mps must have the same length")
    if direction is not None and direction not in ("up", "down"):
        raise ValueError(f"place_run: direction must be 'up', 'down' or None, not {direction!r}")
    warnings: list[str] = []
    details: dict[str, Any] = {}

    # 1. GNSS map-matching and the straight-line fit of chainage against distance
    d_fix, c_fix = _map_match(t, d, lat_deg, lon_deg, line, max_cross_track_m, warnings, details)
    gnss = _fit_gnss_line(d, d_fix, c_fix, direction, warnings, details)
    direction = gnss.direction
    if direction is None:
        if from_station and to_station:
            direction = "up" if line.station(to_station).chainage_m > line.station(from_station).chainage_m else "down"
        else:
            return Placement(np.full(n, np.nan), "up", float("nan"), float("nan"), float("nan"), "none",
                             [], warnings + ["no GNSS and no stations: run not placed on the line"], details)
    sign = 1.0 if direction == "up" else -1.0
    if gnss.offset is None and not (from_station or to_station):
        return Placement(np.full(n, np.nan), direction, float("nan"), float("nan"), float("nan"), "none",
                         [], warnings + ["no usable GNSS fixes and no from_station: run not placed"], details)
    if gnss.ok:
        # GNSS errors are correlated over tens of seconds: inflate the per-fix sigma accordingly
        fix_rate_hz = len(d_fix) / max(float(t[-1] - t[0]), 1.0)
        gnss_sigma_m = gnss_sigma_m * math.sqrt(max(1.0, gnss_correlation_s * fix_rate_hz))
    start = _initial_mapping(d, gnss, sign, line, from_station, to_station, gnss_sigma_m, scale_drift,
                             distance_sigma_m, warnings)

    # 2. curvature anchors
    step = 0.5
    grid_d = np.arange(start.d_lo, start.d_hi + step / 2, step)
    anchors: list[tuple[float, float, float]] = []
    if len(grid_d) > 400 and (line.curves or reference_curvature is not None):
        anchors, corr = _curvature_anchors(t, d, yaw, v, grid_d, step, start, sign, line, reference_curvature,
                                           sensor_x_m, half_base_m, search_m, curvature_lowpass_m)
        details["n_anchors"] = len(anchors)
        if anchors:
            details["curvature_correlation"] = float(np.mean(corr))

    # 3. final mapping
    coef, cov, residual, method = _final_mapping(anchors, gnss, start, sign, gnss_sigma_m, warnings, details)
    if gnss.ok:
        res_g = gnss.c_fix - np.interp(gnss.d_fix, start.knots, coef)
        details["gnss_residual_rms_m"] = float(np.sqrt(np.mean(res_g**2)))
    return _placement(d, start.knots, coef, cov, direction, residual, method, line, warnings, details)


@dataclass
class _GnssFit:
    """The robust straight-line fit of chainage against travelled distance from the GNSS fixes."""

    ok: bool                   # enough fixes over a long enough run
    direction: str | None
    offset: float | None       # chainage at distance 0, m
    slope: float | None        # d(chainage)/d(distance)
    d_fix: np.ndarray          # inlier fixes: travelled distance, m
    c_fix: np.ndarray          # ... and their projected chainage, m


@dataclass
class _InitialMapping:
    """Knots of the chainage(distance) mapping and its start from GNSS or the stations."""

    knots: np.ndarray
    coef0: np.ndarray
    smooth_sigma_m: np.ndarray
    prior_sigma_m: float
    scale0: float
    offset: float              # chainage at distance 0 (GNSS fit or stations), m
    d_lo: float
    d_hi: float


def _map_match(t, d, lat_deg, lon_deg, line: Line, max_cross_track_m, warnings, details):
    """GNSS fixes projected onto the line's polyline: (distance, chainage) of the usable ones."""
    n = len(t)
    d_fix = c_fix = np.empty(0)
    if lat_deg is None or lon_deg is None or not (line.alignment is not None or line._stations_have_positions()):
        return d_fix, c_fix
    la = np.asarray(lat_deg, dtype=float)
    lo = np.asarray(lon_deg, dtype=float)
    ok = np.isfinite(la) & np.isfinite(lo)
    if ok.sum() > 2 * (t[-1] - t[0]) + 10:
        # positions interpolated to every sample (as prepare_run gives them): use 2 per second
        keep_every = max(1, int(round(ok.sum() / max(2 * (t[-1] - t[0]), 1.0))))
        sel = np.flatnonzero(ok)[::keep_every]
        ok = np.zeros(n, dtype=bool)
        ok[sel] = True
    if ok.any():
        poly = line.polyline()
        e, nn = latlon_to_local(la[ok], lo[ok], poly["lat0_deg"], poly["lon0_deg"])
        c_p, x_p = _project_to_polyline(e, nn, poly["east_m"], poly["north_m"], poly["chainage_m"])
        near = np.abs(x_p) <= max_cross_track_m
        inner = (c_p > poly["chainage_m"][0] + 1.0) & (c_p < poly["chainage_m"][-1] - 1.0)  # not beyond the extensions
        keep = near & inner
        if (~near).sum() > 0.2 * len(near):
            warnings.append(f"{int((~near).sum())} GNSS fixes lie more than {max_cross_track_m:.0f} m from the line")
        d_fix, c_fix = d[ok][keep], c_p[keep]
        details["n_fixes"] = int(keep.sum())
    return d_fix, c_fix


def _fit_gnss_line(d, d_fix, c_fix, direction, warnings, details) -> _GnssFit:
    """IRLS (Huber) fit of chainage = offset + slope * distance, outliers rejected; the direction
    from its slope (GNSS wins over a contradicting metadata direction)."""
    if len(d_fix) < 5:
        return _GnssFit(False, direction, None, None, d_fix, c_fix)
    A = np.column_stack([np.ones_like(d_fix), d_fix])
    w = np.ones_like(d_fix)
    for _ in range(8):  # IRLS with Huber weights, then hard rejection
        gcoef, *_ = np.linalg.lstsq(A * w[:, None], c_fix * w, rcond=None)
        res = c_fix - A @ gcoef
        s = 1.4826 * np.median(np.abs(res)) + 1e-3
        w = np.sqrt(np.minimum(1.0, 1.5 * s / np.maximum(np.abs(res), 1e-9)))
    inl = np.abs(res) < max(4 * s, 10.0)
    d_fix, c_fix = d_fix[inl], c_fix[inl]
    if (~inl).sum():
        details["n_fix_outliers"] = int((~inl).sum())
    gnss_dir = "up" if gcoef[1] > 0 else "down"
    if d.max() - d.min() < 50:
        warnings.append("run too short to place from GNSS")
        return _GnssFit(False, direction, None, None, d_fix, c_fix)
    if direction is None:
        direction = gnss_dir
    elif direction != gnss_dir:
        warnings.append(f"metadata direction {direction!r} contradicts GNSS ({gnss_dir!r}); GNSS used")
        direction = gnss_dir
    offset, slope = float(gcoef[0]), float(gcoef[1])
    if abs(abs(slope) - 1) > 0.05:
        warnings.append(f"distance scale {abs(slope):.3f} from GNSS is far from 1")
    return _GnssFit(True, direction, offset, slope, d_fix, c_fix)


def _initial_mapping(d, gnss: _GnssFit, sign, line: Line, from_station, to_station, gnss_sigma_m,
                     scale_drift, distance_sigma_m, warnings) -> _InitialMapping:
    """Knots every 100 m of distance, the scale-change penalty, and the mapping before the anchors
    (fitted to GNSS, or from the station the run starts or ends at)."""
    scale0 = 1.0
    if not gnss.ok and from_station and to_station:
        span = abs(line.station(to_station).chainage_m - line.station(from_station).chainage_m)
        if d[-1] - d[0] > 0:
            scale0 = span / (d[-1] - d[0])
            if abs(scale0 - 1) > 0.05:
                warnings.append(f"run distance {d[-1] - d[0]:.0f} m differs from {from_station}-{to_station} ({span:.0f} m)")
                scale0 = 1.0
    d_lo, d_hi = float(d.min()), float(d.max())
    offset = gnss.offset
    if not gnss.ok:
        # offset = chainage at distance 0, from the station the run starts (or ends) at
        offset = (line.station(from_station).chainage_m - sign * scale0 * d[0]) if from_station else (
            line.station(to_station).chainage_m - sign * scale0 * d[-1])
    knot_step = 100.0
    nk = max(2, int(math.ceil((d_hi - d_lo) / knot_step)) + 1)
    knots = np.linspace(d_lo, d_hi if d_hi > d_lo else d_lo + 1.0, nk)
    # the distance scale may change slowly along the run (speed-sensor errors) ...
    smooth_sigma_m = np.full(max(nk - 2, 0), scale_drift * knot_step)
    if distance_sigma_m is not None and nk >= 3:
        # ... and the distance error grows faster where the distance measurement was poor (GNSS
        # outages, stops): the growth of its variance over each knot interval loosens the penalty
        ds = np.asarray(distance_sigma_m, dtype=float)
        du, iu = np.unique(d, return_index=True)
        var_k = np.interp(knots, du, np.nan_to_num(ds[iu]) ** 2)
        dvar = np.maximum(np.diff(var_k), 0.0)  # per interval, m^2
        # the ordinary growth is what scale_drift models; only the excess marks poor stretches
        q = np.maximum(dvar - 4.0 * np.median(dvar), 0.0)
        smooth_sigma_m = np.sqrt(smooth_sigma_m**2 + q[:-1] + q[1:])
    prior_sigma_m = 50.0 if gnss.ok else 20.0
    if gnss.ok:
        coef0 = _fit_mapping(knots, gnss.d_fix, gnss.c_fix, np.full(len(gnss.d_fix), 1.0 / gnss_sigma_m**2),
                             smooth_sigma_m, prior=(offset, gnss.slope, prior_sigma_m))
    else:
        coef0 = offset + sign * scale0 * knots
    return _InitialMapping(knots=knots, coef0=coef0, smooth_sigma_m=smooth_sigma_m, prior_sigma_m=prior_sigma_m,
                           scale0=scale0, offset=offset, d_lo=d_lo, d_hi=d_hi)


def _curvature_anchors(t, d, yaw, v, grid_d, step, start: _InitialMapping, sign, line: Line, reference_curvature,
                       sensor_x_m, half_base_m, search_m, curvature_lowpass_m):
    """Chainage corrections at the transition curves: the lag maximising the correlation of the
    measured curvature with the design (or reference) curvature around each one.

    Returns
    -------
    anchors : list of (distance_m, correction_m, sigma_m)
    correlations : list of float
    """
    knots, coef0 = start.knots, start.coef0
    k_meas = measured_curvature(t, d, yaw, v, grid_d, v_min_mps=2.0)
    k_meas_f = _lowpass_distance(k_meas, step, curvature_lowpass_m)
    c_init = np.interp(grid_d, knots, coef0)
    # design curvature as the body's yaw sees it, in the running frame, on a chainage grid
    c_lo, c_hi = float(min(c_init.min(), c_init.max())) - 2 * search_m - 100, float(max(c_init.min(), c_init.max())) + 2 * search_m + 100
    cg = np.arange(c_lo, c_hi + step / 2, step)
    if reference_curvature is not None:
        rc, rk = (np.asarray(a, dtype=float) for a in reference_curvature)
        k_des = np.interp(cg, rc, rk, left=0.0, right=0.0)
    else:
        k_des = line.curvature_at(cg)
    ker = _body_average_kernel(step, half_base_m)
    if ker is not None:
        k_des = np.convolve(k_des, ker, mode="same")
    # sensor at chainage c: body centre at c - sign * x_m  => body-seen curvature at sensor c
    k_des = np.interp(cg - sign * sensor_x_m, cg, k_des) * sign
    k_des_f = _lowpass_distance(k_des, step, curvature_lowpass_m)
    # transitions (and abrupt curve ends) are the features
    feats = []
    if reference_curvature is None:
        for cv in line.curves:
            feats.append((cv.start_m, cv.start_m + cv.transition_in_m))
            feats.append((cv.end_m - cv.transition_out_m, cv.end_m))
    else:
        g = np.abs(np.gradient(_lowpass_distance(np.interp(cg, rc, rk, left=0, right=0), step, curvature_lowpass_m), step))
        thr = 0.3 * g.max() if g.max() > 0 else np.inf
        on = g > thr
        for a, b in mask_runs(on):
            feats.append((cg[a], cg[min(b, len(cg) - 1)]))
    c_run_lo, c_run_hi = min(c_init[0], c_init[-1]), max(c_init[0], c_init[-1])
    margin = 80.0
    nlag = int(round(search_m / step))
    anchors: list[tuple[float, float, float]] = []
    corr_all = []
    for fa, fb in feats:
        wa, wb = fa - margin, fb + margin
        if wa < c_run_lo + search_m or wb > c_run_hi - search_m:
            continue
        # measured curvature resampled onto chainage via the initial mapping
        order = np.argsort(c_init)
        cw = np.arange(wa, wb, step)
        km = np.interp(cw, c_init[order], k_meas_f[order])
        if not np.isfinite(km).all() or np.std(km) == 0:
            continue
        km0 = km - km.mean()
        best = []
        for lag in range(-nlag, nlag + 1):
            kd = np.interp(cw + lag * step, cg, k_des_f)
            kd0 = kd - kd.mean()
            den = math.sqrt(float(np.dot(km0, km0) * np.dot(kd0, kd0)))
            best.append(float(np.dot(km0, kd0) / den) if den > 0 else 0.0)
        best = np.asarray(best)
        i = int(np.argmax(best))
        if i == 0 or i == len(best) - 1 or best[i] < 0.8:
            continue
        y0, y1, y2 = best[i - 1], best[i], best[i + 1]
        denom = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
        tau = (i - nlag + frac) * step  # true chainage = initial chainage + tau
        # anchor uncertainty: residual noise / slope energy of the design curvature
        kd = np.interp(cw + tau, cg, k_des_f)
        gain = float(np.dot(km0, kd - kd.mean()) / max(np.dot(kd - kd.mean(), kd - kd.mean()), 1e-30))
        resid = km0 - gain * (kd - kd.mean())
        slope = np.gradient(kd, step)
        # LS shift variance sigma_n^2 / sum(slope^2), inflated by the noise's correlation length
        # (about the low-pass wavelength, in grid steps; calibrated on simulated runs)
        corr_steps = max(1.0, 1.0 * curvature_lowpass_m / step)
        sig = math.sqrt(float(np.mean(resid**2)) * corr_steps / max(float(np.sum(slope**2 * gain**2)), 1e-30))
        sig = max(sig, 0.05)
        cmid = 0.5 * (fa + fb)
        dmid = float(np.interp(cmid, c_init[order], grid_d[order]))
        anchors.append((dmid, tau, sig))
        corr_all.append(best[i])
    return anchors, corr_all


def _final_mapping(anchors, gnss: _GnssFit, start: _InitialMapping, sign, gnss_sigma_m, warnings, details):
    """The mapping fitted to the GNSS chainages and the anchors together.

    Returns
    -------
    coef : ndarray
        Chainage at the knots, m.
    cov : ndarray or None
        Its covariance.
    residual : float
        Alignment residual, m (:class:`Placement`).
    method : str
    """
    knots, coef0 = start.knots, start.coef0
    prior_slope = gnss.slope if gnss.ok else sign * start.scale0
    if anchors:
        ad = np.array([a[0] for a in anchors])
        ac = np.interp(ad, knots, coef0) + np.array([a[1] for a in anchors])
        aw = 1.0 / np.array([a[2] for a in anchors]) ** 2
        if gnss.ok:
            dd, cc = np.concatenate([gnss.d_fix, ad]), np.concatenate([gnss.c_fix, ac])
            ww = np.concatenate([np.full(len(gnss.d_fix), 1.0 / gnss_sigma_m**2), aw])
        else:
            dd, cc, ww = ad, ac, aw
        coef, cov = _fit_mapping(knots, dd, cc, ww, start.smooth_sigma_m,
                                 prior=(start.offset, prior_slope, start.prior_sigma_m), return_cov=True)
        res = ac - np.interp(ad, knots, coef)
        residual = float(np.sqrt(np.mean(res**2))) if len(res) > 1 else float(anchors[0][2])
        details["anchors"] = [
            {"distance_m": float(a[0]), "correction_m": float(a[1]), "sigma_m": float(a[2]), "residual_m": float(r)}
            for a, r in zip(anchors, res)
        ]
        return coef, cov, residual, "gnss+curvature" if gnss.ok else "curvature"
    if gnss.ok:
        _, cov = _fit_mapping(knots, gnss.d_fix, gnss.c_fix, np.full(len(gnss.d_fix), 1.0 / gnss_sigma_m**2),
                              start.smooth_sigma_m, prior=(start.offset, gnss.slope, start.prior_sigma_m),
                              return_cov=True)
        res = gnss.c_fix - np.interp(gnss.d_fix, knots, coef0)
        residual = float(np.sqrt(np.mean(res**2)) / math.sqrt(max(len(res) / 12.0, 1.0)))
        warnings.append("no curvature features matched: placement from GNSS only (a few metres)")
        return coef0, cov, residual, "gnss"
    warnings.append("placement from the station and the travelled distance only")
    return coef0, None, float("nan"), "stations"


def _placement(d, knots, coef, cov, direction, residual, method, line: Line, warnings, details) -> Placement:
    """The :class:`Placement` of a fitted mapping: chainage and its sigma per sample, stations passed."""
    n = len(d)
    d_lo, d_hi = float(d.min()), float(d.max())
    chain = np.interp(d, knots, coef)
    sigma = _mapping_sigma(d, knots, cov) if cov is not None else np.full(n, np.nan)
    if np.isfinite(sigma).any():
        details["chainage_sigma_median_m"] = float(np.nanmedian(sigma))
        details["chainage_sigma_max_m"] = float(np.nanmax(sigma))
    slope = np.diff(coef) / np.diff(knots)
    scale = float(np.mean(np.abs(slope)))
    off = float(np.interp(0.0, knots, coef)) if d_lo <= 0 <= d_hi else float(coef[0])
    c_lo_run, c_hi_run = float(chain.min()), float(chain.max())
    passed = [s for s in line.stations if c_lo_run - 50 <= s.chainage_m <= c_hi_run + 50]
    if direction == "down":
        passed = passed[::-1]
    if c_lo_run < line.start_m - 100 or c_hi_run > line.end_m + 100:
        warnings.append("part of the run lies beyond the line's end stations")
    return Placement(
        chainage_m=chain,
        direction=direction,
        offset_m=off,
        scale=scale,
        residual_m=residual,
        method=method,
        matched_stations=[s.code for s in passed],
        warnings=warnings,
        details=details,
        chainage_sigma_m=sigma,
    )

