"""Per-point uncertainty of one run's profile estimate: a calibrated error model.

Why not the smoother's posterior: the Kalman/RTS posterior describes the sensor-noise part of the
error under the model only.  On simulated runs of cars that differ from their preset by ±5 % the
error is dominated by what the posterior does not know: the parameter mismatch (a gain/phase error
proportional to the irregularity itself, growing with speed), the shrinkage of the smoother and the
regularised wheelbase deconvolution at the band's short end (a gain of 0.78–0.88 at 6 m, the same
for every run), and the start-up of the smoother and the band-pass near the ends of every analysed
stretch (stops).  So the variance is modelled on those causes and its coefficients are fitted by
maximum likelihood on simulated runs (:func:`calibrate`, reproduced by
``trackscope bench fusion --calibrate``):

    σ²(x) = P(x) · (a0 + a1 (v/25 m/s)²) · (1 + c1 e^(−d/ℓ1) + c2 e^(−d/ℓ2)) + f²

* ``P`` — local mean square of the run's own estimate over ±25 m, mm² (errors scale with the
  irregularity: the relative error is nearly the same on FRA class 4, 5 and 6 track);
* ``v`` — the run's speed at the point, m/s (the relative error grows with speed: 3–4 % at
  45–50 km/h, 7–9 % at 100–110 km/h after registration);
* ``d`` — distance to the nearest end of the run's finite stretch (stop, run end, gap), m;
* ``f`` — a floor, mm.

A run whose residual against the other runs is larger than this model says is down-weighted by
the fusion (a measured, per-run inflation), which covers what the model does not: a loose device,
a car far from its preset, an unusual noise level.

The part of the error every run makes alike (:data:`COMMON_FRACTION`: the correlation of the
errors of two runs over the same track, measured on simulations) cannot be averaged out; the
fusion adds it to the fused σ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["ErrorModel", "DEFAULT_MODEL", "COMMON_FRACTION", "PLACEMENT_SCALE", "PLACEMENT_COMMON",
           "CHANGE_TAIL_RATE_PER_KM", "REFERENCE_ALIGNED_M", "placement_sigma_m", "run_features",
           "run_sd", "calibrate", "distance_to_end_m"]

V_REF_MPS = 25.0
POWER_HALF_WIDTH_M = 25.0


@dataclass(frozen=True)
class ErrorModel:
    """Coefficients of the variance model of one channel (see the module docstring).

    Attributes
    ----------
    a0, a1 : float
        Relative variance at zero speed and its growth with (v / 25 m/s)², –.
    c1, l1_m, c2, l2_m : float
        Amplitudes (–) and decay lengths (m) of the excess near a stretch end.
    floor_mm : float
        Floor of the standard deviation, mm.
    """

    a0: float
    a1: float
    c1: float
    l1_m: float
    c2: float
    l2_m: float
    floor_mm: float

    def variance(self, power_mm2, speed_mps, distance_to_end_m) -> np.ndarray:
        """σ² (mm²) for the features given (arrays of the same shape)."""
        p = np.asarray(power_mm2, dtype=float)
        v = np.asarray(speed_mps, dtype=float)
        d = np.asarray(distance_to_end_m, dtype=float)
        rel = self.a0 + self.a1 * (v / V_REF_MPS) ** 2
        end = 1.0 + self.c1 * np.exp(-d / self.l1_m) + self.c2 * np.exp(-d / self.l2_m)
        return p * rel * end + self.floor_mm**2

    def to_dict(self) -> dict:
        return dict(self.__dict__)


#: Fitted by :func:`calibrate` on the 24 calibration runs of ``trackscope bench fusion --calibrate``
#: (4 tracks of FRA class 4-6, 6 runs each, 40-120 km/h, cars ±5 %, both directions and
#: conventions; none of them the benchmark's track).  Validation on the benchmark's 8 runs:
#: docs/fusion.md.
DEFAULT_MODEL = {
    "vertical": ErrorModel(a0=3.36e-4, a1=3.13e-3, c1=531.6, l1_m=22.5, c2=21.6, l2_m=155.2, floor_mm=0.0170),
    "lateral": ErrorModel(a0=7.88e-4, a1=3.85e-3, c1=297.6, l1_m=19.7, c2=14.1, l2_m=165.7, floor_mm=0.0143),
}

#: Mean correlation of the errors of two runs over the same track (calibration runs: 0.505 vertical,
#: 0.508 lateral; runs over different tracks: about 0).  Shared errors: the smoother's shrinkage and
#: the regularised wheelbase deconvolution (gain 0.78-0.88 at 6 m for every run), the curving removal.
COMMON_FRACTION = {"vertical": 0.505, "lateral": 0.508}

#: Measured placement error over the placement's own σ: the calibration runs' chainage error
#: (registered to the truth) is 0.547 times the median σ that ``place_run`` reports.
PLACEMENT_SCALE = 0.547

#: Correlation of the chainage errors of two runs over the same track (calibration: 0.59; runs on
#: different tracks: -0.04): the curvature anchors are biased by the track's own long-wavelength
#: alignment, the same for every run, so most of the placement error does not average out.
PLACEMENT_COMMON = 0.594

#: Chainage error left after the pipeline aligned a run to a recording-car reference, m RMS
#: (docs/lines-references-curves.md: 0.06-0.07 m on the demo runs).
REFERENCE_ALIGNED_M = 0.07


def placement_sigma_m(summary: dict | None) -> float | None:
    """A run's chainage 1σ for the frame model, m, from the pipeline's summary.

    The placement's median σ (``summary["placement"][0]["chainage_sigma_median_m"]``; the frame model
    scales it by :data:`PLACEMENT_SCALE`), or, when the run was aligned to a reference, the residual
    of that alignment (:data:`REFERENCE_ALIGNED_M`, unscaled).  None when neither is known.
    """
    if not summary:
        return None
    if (summary.get("reference_alignment") or {}).get("applied"):
        return REFERENCE_ALIGNED_M / PLACEMENT_SCALE
    return ((summary.get("placement") or [{}])[0] or {}).get("chainage_sigma_median_m")


#: Rate (per km of run tested) of departures from the fused state whose peak |z| exceeds each
#: threshold, on the calibration runs over unchanged track (each run against the fusion of the
#: other 5 of its track; 137 km tested per channel).  Single runs have local error bursts, so the
#: tail is far heavier than a Gaussian's (4σ: 0.5/km where a Gaussian with a 2 m correlation
#: length gives 0.03/km).  Beyond the table the tail is continued no steeper than z^-3.
CHANGE_TAIL_RATE_PER_KM = {
    "vertical": [[3, 1.739], [4, 0.509], [5, 0.291], [6, 0.146], [7, 0.116], [8, 0.0873], [10, 0.0437],
                 [12, 0.0291], [15, 0.00728]],
    "lateral": [[3, 1.870], [4, 0.655], [5, 0.291], [6, 0.167], [7, 0.0873], [8, 0.0509], [10, 0.0218],
                [12, 0.00728]],
}


def distance_to_end_m(finite, grid_m: float) -> np.ndarray:
    """Distance of every point to the nearest non-finite point or array end, m.

    Parameters
    ----------
    finite : array_like of bool, shape (n,)
    grid_m : float

    Returns
    -------
    ndarray, shape (n,)
        0 where ``finite`` is False.
    """
    f = np.asarray(finite, dtype=bool)
    n = f.size
    idx = np.arange(n)
    bad = np.concatenate([[-1], np.flatnonzero(~f), [n]])
    pos = np.searchsorted(bad, idx)
    left = idx - bad[np.clip(pos - 1, 0, bad.size - 1)]
    right = bad[np.clip(pos, 0, bad.size - 1)] - idx
    d = np.minimum(left, right).astype(float) * grid_m
    return np.where(f, d, 0.0)


def run_features(values_mm, speed_kmh, grid_m: float) -> dict[str, np.ndarray]:
    """The model's features of one channel of one run.

    Parameters
    ----------
    values_mm : array_like, shape (n,)
        The run's estimate on a uniform grid, mm (NaN = none).
    speed_kmh : array_like, shape (n,)
        Its speed, km/h.
    grid_m : float

    Returns
    -------
    dict
        ``power_mm2``, ``speed_mps``, ``distance_to_end_m`` (arrays, shape (n,)).
    """
    x = np.asarray(values_mm, dtype=float)
    fin = np.isfinite(x)
    h = max(int(round(POWER_HALF_WIDTH_M / grid_m)), 1)
    n = x.size
    cs = np.concatenate([[0.0], np.cumsum(np.where(fin, x * x, 0.0))])
    cn = np.concatenate([[0], np.cumsum(fin)])
    lo = np.clip(np.arange(n) - h, 0, n)
    hi = np.clip(np.arange(n) + h + 1, 0, n)
    cnt = cn[hi] - cn[lo]
    power = np.where(cnt > 0, (cs[hi] - cs[lo]) / np.maximum(cnt, 1), np.nan)
    v = np.asarray(speed_kmh, dtype=float) / 3.6
    v = np.where(np.isfinite(v), v, np.nanmedian(v) if np.isfinite(v).any() else V_REF_MPS)
    return {"power_mm2": power, "speed_mps": v, "distance_to_end_m": distance_to_end_m(fin, grid_m)}


def run_sd(values_mm, speed_kmh, grid_m: float, channel: str, model: dict | None = None) -> np.ndarray:
    """1σ of a run's estimate at every point, mm (NaN where there is no estimate).

    Parameters
    ----------
    values_mm : array_like, shape (n,)
        One channel of the run on a uniform grid, mm.
    speed_kmh : array_like, shape (n,)
    grid_m : float
    channel : {"vertical", "lateral"}
    model : dict, optional
        ``{channel: ErrorModel}`` (default :data:`DEFAULT_MODEL`).

    Returns
    -------
    ndarray, shape (n,)
    """
    em = (model or DEFAULT_MODEL)[channel]
    f = run_features(values_mm, speed_kmh, grid_m)
    sd = np.sqrt(em.variance(f["power_mm2"], f["speed_mps"], f["distance_to_end_m"]))
    return np.where(np.isfinite(np.asarray(values_mm, dtype=float)), sd, np.nan)


def calibrate(samples: Sequence[dict], *, thin: int = 8, start: ErrorModel | None = None) -> ErrorModel:
    """Fit the model by maximum likelihood to errors of simulated runs.

    Parameters
    ----------
    samples : sequence of dict
        One per run and channel: ``error_mm`` (estimate registered to the truth minus the truth),
        ``power_mm2``, ``speed_mps``, ``distance_to_end_m`` (arrays of one shape; NaN dropped).
    thin : int
        Use every ``thin``-th point (neighbouring errors are correlated; this keeps the fit fast).
    start : ErrorModel, optional
        Starting point.

    Returns
    -------
    ErrorModel
    """
    from scipy.optimize import minimize  # local: only the calibration needs the optimiser

    data = []
    for s in samples:
        e = np.asarray(s["error_mm"], dtype=float)[::thin]
        p = np.asarray(s["power_mm2"], dtype=float)[::thin]
        v = np.asarray(s["speed_mps"], dtype=float)[::thin]
        d = np.asarray(s["distance_to_end_m"], dtype=float)[::thin]
        ok = np.isfinite(e) & np.isfinite(p) & np.isfinite(v) & np.isfinite(d)
        data.append((e[ok], p[ok], v[ok], d[ok]))
    e = np.concatenate([x[0] for x in data])
    p = np.concatenate([x[1] for x in data])
    v = np.concatenate([x[2] for x in data])
    d = np.concatenate([x[3] for x in data])
    if e.size < 100:
        raise ValueError("calibrate: too few error samples")
    s0 = start or DEFAULT_MODEL["vertical"]
    x0 = np.log([s0.a0, s0.a1, s0.c1, s0.l1_m, s0.c2, s0.l2_m, s0.floor_mm])

    def nll(q):
        m = ErrorModel(*np.exp(q))
        s2 = m.variance(p, v, d)
        return float(np.mean(np.log(s2) + e * e / s2))

    best = None
    for _ in range(2):  # a restart from the first optimum polishes the simplex
        res = minimize(nll, x0 if best is None else best.x, method="Nelder-Mead",
                       options={"maxiter": 20000, "maxfev": 20000, "xatol": 1e-5, "fatol": 1e-8})
        best = res
    return ErrorModel(*[float(math.exp(q)) for q in best.x])
