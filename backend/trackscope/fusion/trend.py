"""Degradation trend of a section's condition and the forecast of the date it reaches a level.

Track geometry degrades roughly linearly between interventions (the 200 m SD grows by a fraction
of a millimetre a year; an intervention resets it: :mod:`trackscope.fusion.changes` splits the
series there).  A weighted least-squares line is fitted to the series of the current epoch; its
parameter covariance gives the confidence band of the mean line, and the forecast date is where
the line reaches the level, with the interval where the band does (Fieller's construction: the
times at which the level is inside the band).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

__all__ = ["Trend", "fit_trend", "forecast_crossing"]


@dataclass
class Trend:
    """A straight-line trend ``y = intercept + slope (t − t0)``.

    Attributes
    ----------
    t0_days : float
        Reference time (the weighted mean time of the data), days.
    intercept, slope_per_day : float
        In the series' unit and unit per day.
    cov : ndarray, shape (2, 2)
        Covariance of (intercept, slope).
    dof : int
        Residual degrees of freedom.
    residual_sd : float
        Scatter of the data around the line (unit weights), series unit.
    n : int
    """

    t0_days: float
    intercept: float
    slope_per_day: float
    cov: np.ndarray
    dof: int
    residual_sd: float
    n: int

    def predict(self, t_days) -> tuple[np.ndarray, np.ndarray]:
        """Mean line and its 1σ at the times given."""
        u = np.asarray(t_days, dtype=float) - self.t0_days
        mean = self.intercept + self.slope_per_day * u
        var = self.cov[0, 0] + 2 * u * self.cov[0, 1] + u * u * self.cov[1, 1]
        return mean, np.sqrt(np.maximum(var, 0.0))

    def band(self, t_days, confidence: float = 0.9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean line with the lower and upper limits of its confidence band."""
        mean, sd = self.predict(t_days)
        q = float(scipy.stats.t.ppf(0.5 + confidence / 2, max(self.dof, 1)))
        return mean, mean - q * sd, mean + q * sd

    def to_dict(self) -> dict:
        q = float(scipy.stats.t.ppf(0.95, max(self.dof, 1)))
        s = math.sqrt(max(self.cov[1, 1], 0.0))
        return {"t0_days": self.t0_days, "intercept": self.intercept, "slope_per_day": self.slope_per_day,
                "slope_per_year": 365.25 * self.slope_per_day,
                "slope_per_year_90ci": [365.25 * (self.slope_per_day - q * s), 365.25 * (self.slope_per_day + q * s)],
                "dof": self.dof, "residual_sd": self.residual_sd, "n": self.n, "cov": self.cov.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Trend":
        """Inverse of :meth:`to_dict`."""
        return cls(float(d["t0_days"]), float(d["intercept"]), float(d["slope_per_day"]), np.array(d["cov"], dtype=float),
                   int(d["dof"]), float(d["residual_sd"]), int(d["n"]))


def fit_trend(t_days, y, sigma=None) -> Trend:
    """Weighted least-squares straight line with its parameter covariance.

    Parameters
    ----------
    t_days : array_like, shape (n,)
        Times, days.
    y : array_like, shape (n,)
        Values (e.g. a section's fused 200 m SD, mm).
    sigma : array_like, shape (n,), optional
        1σ of each value.  The covariance is scaled by the reduced χ² when the scatter exceeds what
        the σ say (never shrunk below it); without σ the scatter alone sets it.

    Returns
    -------
    Trend

    Raises
    ------
    ValueError
        Fewer than 3 usable points or all at one time.
    """
    t = np.asarray(t_days, dtype=float)
    yy = np.asarray(y, dtype=float)
    s = np.ones_like(yy) if sigma is None else np.asarray(sigma, dtype=float)
    ok = np.isfinite(t) & np.isfinite(yy) & np.isfinite(s) & (s > 0)
    t, yy, s = t[ok], yy[ok], s[ok]
    if t.size < 3 or np.ptp(t) == 0:
        raise ValueError("a trend needs at least 3 values at 2 or more different times")
    w = 1.0 / s**2
    t0 = float(np.sum(w * t) / np.sum(w))
    A = np.column_stack([np.ones_like(t), t - t0])
    N = (A * w[:, None]).T @ A
    coef = np.linalg.solve(N, (A * w[:, None]).T @ yy)
    res = yy - A @ coef
    dof = t.size - 2
    chi2_red = float(np.sum(w * res**2) / max(dof, 1))
    cov = np.linalg.inv(N)
    scale = chi2_red if sigma is None else max(chi2_red, 1.0)
    cov = cov * scale
    return Trend(t0, float(coef[0]), float(coef[1]), cov, dof, float(np.sqrt(np.mean(res**2))), int(t.size))


def forecast_crossing(trend: Trend, level: float, *, confidence: float = 0.9, horizon_days: float = 36525.0
                      ) -> dict:
    """When the trend line reaches ``level``, with a confidence interval.

    Parameters
    ----------
    trend : Trend
    level : float
        The maintenance level, series unit.
    confidence : float
        Two-sided confidence of the band and the interval.
    horizon_days : float
        Dates further than this beyond the reference time are reported as not bounded.

    Returns
    -------
    dict
        ``level``, ``crossing_days`` (the mean line's crossing or None when it never reaches the level
        going forward in time), ``lower_days``, ``upper_days`` (the interval, None when unbounded),
        ``already_reached`` (the mean line is past the level at the reference time), ``slope_significant``.
    """
    a, b = trend.intercept, trend.slope_per_day
    va, vb, cab = trend.cov[0, 0], trend.cov[1, 1], trend.cov[0, 1]
    q = float(scipy.stats.t.ppf(0.5 + confidence / 2, max(trend.dof, 1)))
    d = a - level
    out = {"level": float(level), "confidence": confidence, "crossing_days": None, "lower_days": None,
           "upper_days": None, "already_reached": bool(d >= 0 if b >= 0 else d <= 0),
           "slope_significant": bool(b * b > q * q * vb)}
    if b != 0:
        u = -d / b
        if abs(u) <= horizon_days:
            out["crossing_days"] = trend.t0_days + u
    # times u with (d + b u)^2 <= q^2 (va + 2 u cab + u^2 vb): roots of a quadratic
    A = b * b - q * q * vb
    B = 2 * (d * b - q * q * cab)
    C = d * d - q * q * va
    if A > 0:
        disc = B * B - 4 * A * C
        if disc >= 0:
            r1 = (-B - math.sqrt(disc)) / (2 * A)
            r2 = (-B + math.sqrt(disc)) / (2 * A)
            lo, hi = min(r1, r2), max(r1, r2)
            out["lower_days"] = trend.t0_days + lo if abs(lo) <= horizon_days else None
            out["upper_days"] = trend.t0_days + hi if abs(hi) <= horizon_days else None
    return out
