"""Removal of the quasi-static curving response from the car body's signals.

In a curve the car body's lateral acceleration, yaw rate, roll rate, and (through the body's
roll) also its vertical acceleration and pitch rate carry the *quasi-static curving response*,
which is far larger than the response to the track irregularity (e.g. 0.5 m/s² uncompensated
lateral acceleration and 0.04 rad/s yaw rate in an R = 600 m curve at 90 km/h, against a few
hundredths of m/s² and 10⁻³ rad/s from the irregularity). Its steps at the transitions fall partly
inside the 6–60 m band, so it must be subtracted before the inverse analysis.

The forward model is :func:`trackscope.track.curving.quasi_static_curving` (the same one the
simulator uses; see its docstring for the formulas). Two ways to obtain its inputs:

* **line known** (run placed on the line): design curvature and cant at the placed chainage;
  the body's roll coefficient ``s`` is fitted to the run's own low-passed lateral acceleration
  (one parameter, bounded 0 … 0.6), so the model adapts to the vehicle;
* **line unknown**: the curves are recovered from the run itself. The curvature measured by the
  yaw rate (heading integrated in time, differentiated in distance) is low-passed (100 m); every
  stretch where it exceeds 1/5000 m⁻¹ is fitted with a trapezoid (tangent – clothoid – circle –
  clothoid – tangent, five parameters), which keeps the sharp transitions but none of the
  irregularity's 6–60 m content; the cant of each curve and the roll coefficient come from a
  least-squares fit of the low-passed lateral acceleration, together with a constant lateral
  offset (a device tilt taken from a whole-run mean absorbs part of the curving). A curve cut by
  the start or the end of the run keeps its ramp(s) outside the record instead of having one
  forced into the first / last metre.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.ingest.placement import measured_curvature
from trackscope.track.curving import CurvingVehicle, quasi_static_curving
from trackscope.track.earth import G0_MPS2
from trackscope.track.runs import mask_runs

__all__ = ["remove_curving", "detect_curves"]

#: Smallest curvature treated as a curve when the line is unknown (R = 5000 m), 1/m.
CURVE_THRESHOLD_1PM = 1.0 / 5000.0
DEFAULT_ROLL_COEFFICIENT = 0.25
V_MIN_MPS = 2.0
#: Distance between the rail centres when no line gives it (1 067 mm gauge + a 65 mm rail head), m.
DEFAULT_RAIL_CENTRE_DISTANCE_M = 1.132


class _MeasuredLine:
    """A stand-in 'line' in the running frame built from curves detected in the run itself."""

    def __init__(self, curves, rail_centre_distance_m):
        self.curves = curves  # list of (a, b, c, e, kappa, cant_m) in travelled distance
        self.rail_centre_distance_m = rail_centre_distance_m

    def _shape(self, x, a, b, c, e):
        w = np.zeros_like(x)
        w[(x >= b) & (x <= c)] = 1.0
        m = (x >= a) & (x < b)
        w[m] = (x[m] - a) / max(b - a, 1e-9)
        m = (x > c) & (x <= e)
        w[m] = (e - x[m]) / max(e - c, 1e-9)
        return w

    def curvature_at(self, x):
        x = np.atleast_1d(np.asarray(x, dtype=float))
        k = np.zeros_like(x)
        for a, b, c, e, kap, _ in self.curves:
            k += kap * self._shape(x, a, b, c, e)
        return k

    def cant_at(self, x):
        x = np.atleast_1d(np.asarray(x, dtype=float))
        h = np.zeros_like(x)
        for a, b, c, e, _, cant in self.curves:
            h += cant * self._shape(x, a, b, c, e)
        return h


def _lowpass_time(x, fs_hz, cutoff_hz, order=2):
    b, a = scipy.signal.butter(order, cutoff_hz / (0.5 * fs_hz))
    return scipy.signal.filtfilt(b, a, x) if len(x) > 3 * max(len(a), len(b)) else np.asarray(x, dtype=float)


def _distance(t, v):
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])


def detect_curves(distance_m, curvature_1pm, *, step_m: float = 0.5, lowpass_m: float = 100.0,
                  threshold_1pm: float = CURVE_THRESHOLD_1PM, max_outside_m: float = 300.0):
    """Fit tangent–clothoid–circle–clothoid–tangent trapezoids to a measured curvature record.

    Parameters
    ----------
    distance_m : ndarray, shape (m,)
        Uniform distance grid, m.
    curvature_1pm : ndarray, shape (m,)
        Measured curvature on that grid, 1/m (+ = right turn in running direction).
    step_m, lowpass_m, threshold_1pm : float
        Grid step, detection low-pass wavelength and detection threshold.
    max_outside_m : float
        How far, m, the ramps of a curve cut by the start or the end of the record may lie
        outside it.

    Returns
    -------
    list of tuple
        ``(a, b, c, e, kappa)`` per curve: the ramp runs from ``a`` to ``b`` (m), the circular part
        from ``b`` to ``c``, the exit ramp from ``c`` to ``e``; ``kappa`` signed, 1/m. For a curve
        cut by the start (end) of the record, ``a`` and ``b`` (``c`` and ``e``) may lie before
        the first (after the last) distance; where they do, only the part inside is determined.
    """
    d = np.asarray(distance_m, dtype=float)
    k = np.asarray(curvature_1pm, dtype=float)
    if len(d) < 50:
        return []
    b_, a_ = scipy.signal.butter(4, (1.0 / lowpass_m) / (0.5 / step_m))
    k_lp = scipy.signal.filtfilt(b_, a_, k)
    on = np.abs(k_lp) > threshold_1pm
    out = []
    # A curve cut by a run end (the run starts or stops inside it): its ramps may lie before the
    # first / after the last sample, so their bounds extend that far beyond the record; the model is
    # only compared with the data inside it. Without this the fit forces a ramp into the first /
    # last metre (a curvature step there: spurious x·ṙ and roll-rate spikes at the run end).
    beyond = int(round(max_outside_m / step_m))
    for i0, i1 in mask_runs(on):
        if (i1 - i0) * step_m < 30.0:
            continue
        cut_start, cut_end = i0 == 0, i1 == len(d)
        kap0 = float(np.median(k_lp[i0:i1]))
        # window with margins; the fit works on a lightly smoothed curvature (20 m)
        j0 = max(0, i0 - int(200 / step_m))
        j1 = min(len(d), i1 + int(200 / step_m))
        x = d[j0:j1]
        y = k[j0:j1]
        b2, a2 = scipy.signal.butter(2, (1.0 / 20.0) / (0.5 / step_m))
        y = scipy.signal.filtfilt(b2, a2, y) if len(y) > 20 else y
        if not x[-1] > x[0]:
            continue
        lo = x[0] - (beyond * step_m if cut_start else 0.0)
        hi = x[-1] + (beyond * step_m if cut_end else 0.0)
        xa, xe = d[i0], d[i1 - 1]
        # start guess: a ramp straddling the run end, so that the fit can still move it inwards
        # (a guess wholly outside the record would have no gradient)
        p0 = np.array([xa - 40, xa + 40, xe - 40, xe + 40, kap0])
        if cut_start:
            p0[:2] = [xa - 40.0, xa + 10.0]
        if cut_end:
            p0[2:4] = [xe - 10.0, xe + 40.0]
        # A curve within 40 m of a run end: the start guess must still lie inside the bounds.
        p0[:4] = np.clip(p0[:4], lo, hi)
        if p0[2] < p0[1]:  # a short record cut at both ends: keep the guess ordered
            p0[1] = p0[2] = 0.5 * (p0[1] + p0[2])
        p0[4] = np.clip(p0[4], -0.05, 0.05)

        def model(p, x=x):
            a, b, c, e, kap = p
            b = max(b, a + 1e-3)
            c = max(c, b)
            e = max(e, c + 1e-3)
            w = np.clip(np.minimum((x - a) / (b - a), (e - x) / (e - c)), 0.0, 1.0)
            return kap * w

        def fit(p_start, lower, upper):
            p_start = np.clip(p_start, lower, upper)
            r = scipy.optimize.least_squares(lambda p: model(p) - y, p_start, x_scale=[20, 20, 20, 20, abs(kap0)],
                                       bounds=(lower, upper))
            return r.x, float(np.sum(r.fun**2))

        lower = np.array([lo, lo, lo, lo, -0.05])
        upper = np.array([hi, hi, hi, hi, 0.05])
        p, rss = fit(p0, lower, upper)
        # Cut by a run end, a ramp that reaches only a few metres into the record is fitted to the
        # irregularity's own yaw (in-band signal, not curving) as readily as to a real ramp. Keep
        # such a ramp only if it beats "the curve is full at the run end" by a BIC margin, with
        # one independent residual per 20 m (the fit data's smoothing length).
        n_eff = max((x[-1] - x[0]) / 20.0, 3.0)
        for side, inside in ((0, cut_start and p[1] > x[0]), (1, cut_end and p[2] < x[-1])):
            if not inside:
                continue
            lo_c, up_c = lower.copy(), upper.copy()
            if side == 0:
                up_c[:2] = x[0]  # whole entry ramp before the first sample
                q0 = p.copy()
                q0[:2] = [x[0] - 40.0, x[0]]
            else:
                lo_c[2:4] = x[-1]  # whole exit ramp after the last sample
                q0 = p.copy()
                q0[2:4] = [x[-1], x[-1] + 40.0]
            q, rss_c = fit(q0, lo_c, up_c)
            if n_eff * np.log(max(rss_c, 1e-30) / max(rss, 1e-30)) < 2.0 * np.log(n_eff):
                p, rss = q, rss_c
        a, b, c, e, kap = p
        b = max(b, a)
        c = max(c, b)
        e = max(e, c)
        if abs(kap) >= threshold_1pm:
            out.append((float(a), float(b), float(c), float(e), float(kap)))
    # drop overlaps created by the fits (keep the first)
    cleaned = []
    for cv in sorted(out):
        if cleaned and cv[0] < cleaned[-1][3]:
            continue
        cleaned.append(cv)
    return cleaned


def remove_curving(
    acc_lateral_mps2,
    yaw_rate_rps,
    roll_rate_rps,
    speed_mps,
    *,
    chainage_m=None,
    line=None,
    direction: str = "up",
    vehicle=None,
    fs_hz: float,
    t_s=None,
    sensor_x_m: float | None = None,
    acc_vertical_mps2=None,
    pitch_rate_rps=None,
    roll_coefficient: float | None = None,
):
    """Subtract the quasi-static curving response from the car body's signals.

    Parameters
    ----------
    acc_lateral_mps2 : array_like, shape (n,)
        Car-body lateral acceleration, m/s², + to the right of the running direction (gravity
        removed for the body's mean attitude, as ``prepare_run`` delivers it).
    yaw_rate_rps : array_like, shape (n,)
        Yaw rate, rad/s, nose-right +.
    roll_rate_rps : array_like, shape (n,) or None
        Roll rate, rad/s, right side down + (returned corrected in ``info``).
    speed_mps : array_like, shape (n,)
        Speed, m/s.
    chainage_m : array_like, shape (n,), optional
        Placed chainage of the sensor per sample (NaN where not placed); with ``line`` selects the
        design-geometry mode.
    line : Line, optional
    direction : {"up", "down"}
    vehicle : VehicleParams, optional
        Gives the half bogie-centre distance (``half_car_body_base_m``) and the default sensor
        position (above the front bogie).
    fs_hz : float
        Sample rate, Hz.
    t_s : array_like, shape (n,), optional
        Sample times (default ``arange(n) / fs_hz``).
    sensor_x_m : float, optional
        Sensor position forward of the body centre, m (default: the vehicle's half base).
    acc_vertical_mps2, pitch_rate_rps : array_like, shape (n,), optional
        Vertical acceleration (up +) and pitch rate (nose-up +): when given, their roll coupling
        (``v²κ sin φ + g (cos φ − 1)`` and ``r sin φ``) is removed too and returned in ``info``.
    roll_coefficient : float, optional
        Fix the body's roll coefficient instead of fitting it.

    Returns
    -------
    acc_lateral_corrected : ndarray, shape (n,)
    yaw_rate_corrected : ndarray, shape (n,)
    info : dict
        ``mode`` ("design", "measured" or "none"), ``roll_coefficient``, ``n_curves``,
        ``curves`` (measured mode; ``start_m`` / ``full_start_m`` may be negative and
        ``full_end_m`` / ``end_m`` beyond the run for a curve cut by a run end),
        ``lateral_offset_mps2`` (measured mode: the constant lateral offset fitted with the cants,
        m/s², not subtracted), ``max_quasi_static_lateral_mps2``, the removed series
        ``quasi_static`` (dict of arrays) and, when given, ``acc_vertical_mps2``,
        ``pitch_rate_rps``, ``roll_rate_rps`` corrected.
    """
    a_lat = np.asarray(acc_lateral_mps2, dtype=float)
    yaw = np.asarray(yaw_rate_rps, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    n = len(a_lat)
    t = np.arange(n) / fs_hz if t_s is None else np.asarray(t_s, dtype=float)
    half_base = float(vehicle.half_car_body_base_m if vehicle is not None else CurvingVehicle().half_base_m)
    x_m = half_base if sensor_x_m is None else float(sensor_x_m)
    info: dict[str, Any] = {"mode": "none", "roll_coefficient": None, "n_curves": 0}
    if n < 10:
        return a_lat.copy(), yaw.copy(), info

    placed = chainage_m is not None and line is not None
    if placed:
        c = np.asarray(chainage_m, dtype=float)
        ok = np.isfinite(c)
        if ok.sum() < 0.5 * n:
            placed = False
    if placed:
        c_f = c.copy()
        if not ok.all():  # hold the placement across short unplaced stretches
            c_f[~ok] = np.interp(np.flatnonzero(~ok), np.flatnonzero(ok), c[ok])
        geo_line, geo_pos, geo_dir, mode = line, c_f, direction, "design"
        info["n_curves"] = len(line.curves)
    else:
        d = _distance(t, np.maximum(v, 0.0))
        step = 0.5
        grid = np.arange(0.0, d[-1] + step / 2, step)
        if len(grid) < 200:
            return a_lat.copy(), yaw.copy(), info
        kap = measured_curvature(t, d, yaw, v, grid, V_MIN_MPS)
        curves = detect_curves(grid, kap, step_m=step)
        rcd = float(line.rail_centre_distance_m if line is not None else DEFAULT_RAIL_CENTRE_DISTANCE_M)
        geo_line = _MeasuredLine([(a, b, cc, e, k, 0.0) for a, b, cc, e, k in curves], rcd)
        geo_pos, geo_dir, mode = d, "up", "measured"
        info["n_curves"] = len(curves)
        if not curves:
            info["mode"] = "measured"
            return a_lat.copy(), yaw.copy(), info
    cveh = CurvingVehicle(half_base_m=half_base if mode == "design" else 0.0)
    lp_hz = 0.5
    a_lp = _lowpass_time(a_lat, fs_hz, lp_hz)
    moving = v > V_MIN_MPS

    if mode == "measured":
        # cant per curve (and the roll coefficient, when the speed varies) from the lateral acc.
        # a_lat ≈ (1+s) (v² κ - g φc): with φc = φ0_i * shape_i the model is linear in
        # (1+s) and the products (1+s) φ0_i.
        base = quasi_static_curving(t, geo_pos, v, geo_line, "up", sensor_x_m=x_m, vehicle=cveh, roll_coefficient=0.0,
                                    geometry_at_sensor=True)
        cols = [_lowpass_time(base["lateral_specific_force_mps2"], fs_hz, lp_hz)]
        for i, cv in enumerate(geo_line.curves):
            one = _MeasuredLine([cv[:5] + (1.0,)], geo_line.rail_centre_distance_m)
            cols.append(_lowpass_time(-G0_MPS2 * one.cant_at(geo_pos) / geo_line.rail_centre_distance_m, fs_hz, lp_hz))
        # Last column: a constant lateral offset. Without a stop or a quiet stretch the device tilt
        # comes from the whole-run mean acceleration, which includes the curving: the level body
        # then reads a constant -mean(v²κ - g φ) on straight track. Left out of the fit, that
        # offset is taken up by the cants (a run that starts in a curve: 47 mm fitted, none
        # built) and the removed response steps by it at every transition.
        cols.append(np.ones(n))
        X = np.column_stack(cols)[moving]
        y = a_lp[moving]
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        one_s = coef[0]
        if roll_coefficient is not None or not (1.0 <= one_s <= 1.6):
            one_s = 1.0 + (DEFAULT_ROLL_COEFFICIENT if roll_coefficient is None else roll_coefficient)
            coef_c, *_ = np.linalg.lstsq(X[:, 1:], y - one_s * X[:, 0], rcond=None)
            coef = np.concatenate([[one_s], coef_c])
        s_coef = float(one_s - 1.0)
        offset_mps2 = float(coef[-1])
        cants = np.clip(coef[1:-1] / one_s, -0.25, 0.25)  # m
        geo_line = _MeasuredLine([cv[:5] + (float(h),) for cv, h in zip(geo_line.curves, cants)],
                                 geo_line.rail_centre_distance_m)
        info["lateral_offset_mps2"] = offset_mps2
        info["curves"] = [
            {"start_m": cv[0], "full_start_m": cv[1], "full_end_m": cv[2], "end_m": cv[3],
             "radius_m": 1.0 / cv[4], "cant_mm": 1e3 * cv[5]} for cv in geo_line.curves
        ]
    else:
        if roll_coefficient is not None:
            s_coef = float(roll_coefficient)
        else:
            # a_lat ≈ a_nc + x ṙ + s a_nc (linearised): one-parameter fit of s
            q0 = quasi_static_curving(t, geo_pos, v, geo_line, geo_dir, sensor_x_m=x_m, vehicle=cveh,
                                      roll_coefficient=0.0)
            a_nc = _lowpass_time(q0["acc_lateral_mps2"] - x_m * np.gradient(v * q0["curvature_1pm"], t), fs_hz, lp_hz)
            base_lp = _lowpass_time(q0["acc_lateral_mps2"], fs_hz, lp_hz)
            den = float(np.dot(a_nc[moving], a_nc[moving]))
            s_coef = float(np.dot(a_nc[moving], (a_lp - base_lp)[moving]) / den) if den > 1e-6 else DEFAULT_ROLL_COEFFICIENT
            if not (0.0 <= s_coef <= 0.6):
                s_coef = DEFAULT_ROLL_COEFFICIENT
    qs = quasi_static_curving(t, geo_pos, v, geo_line, geo_dir, sensor_x_m=x_m, vehicle=cveh, roll_coefficient=s_coef,
                              geometry_at_sensor=mode == "measured")
    info.update(mode=mode, roll_coefficient=s_coef,
                max_quasi_static_lateral_mps2=float(np.max(np.abs(qs["acc_lateral_mps2"]))), quasi_static=qs)
    out_lat = a_lat - qs["acc_lateral_mps2"]
    out_yaw = yaw - qs["yaw_rate_rps"]
    if roll_rate_rps is not None:
        info["roll_rate_rps"] = np.asarray(roll_rate_rps, dtype=float) - qs["roll_rate_rps"]
    if acc_vertical_mps2 is not None:
        info["acc_vertical_mps2"] = np.asarray(acc_vertical_mps2, dtype=float) - qs["acc_vertical_mps2"]
    if pitch_rate_rps is not None:
        info["pitch_rate_rps"] = np.asarray(pitch_rate_rps, dtype=float) - qs["pitch_rate_rps"]
    return out_lat, out_yaw, info
