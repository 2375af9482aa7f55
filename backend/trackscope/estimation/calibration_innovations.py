"""The alternative that was measured and not chosen: maximum likelihood of the Kalman filter's innovations.

The estimator's own filter model (Approach (a), :func:`trackscope.estimation.estimator.build_channel_model`)
gives, for any vehicle parameters, the steady-state innovation sequence of a run and so its Gaussian
log-likelihood ``-1/2 sum (log det S + e^T S^-1 e)``.  Maximising it over the vehicle parameters (and
the random-walk strength of ``r''``, a nuisance: the track is known only up to its level) is the
textbook output-only identification.  It is kept for the comparison of ``trackscope bench
calibration --compare-methods``: its filter model treats the front and rear bogie inputs as
independent random walks, while the real bogies run over the same track ``2 l_c / v`` apart, so
its spectra are wrong at the body modes and the maximum is biased (docs/calibration.md has the
numbers).  It also costs a filter pass per evaluation instead of a few hundred 2x2 terms.
"""

from __future__ import annotations

import math
import time
from typing import Sequence

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.estimation import kalman
from trackscope.estimation.calibration import CHANNEL_PARAMETERS, DEFAULT_KEYS, apply_multipliers
from trackscope.estimation.estimator import (
    EstimatorOptions,
    build_channel_model,
    measurement_noise,
    process_noise,
)
from trackscope.estimation.params import VehicleParams

__all__ = ["innovation_nll", "fit_innovations"]


def innovation_nll(vehicle: VehicleParams, channel: str, acc_mps2, rate_rps, speed_mps: float, fs_hz: float, *,
                   sensor_x_m: float, log_regulariser: float = 0.0, burn_in_s: float = 5.0) -> float:
    """Negative log-likelihood of the steady-state innovations of one constant-speed stretch.

    Parameters
    ----------
    vehicle : VehicleParams
    channel : {"vertical", "lateral"}
    acc_mps2, rate_rps : array_like (n,)
    speed_mps : float
        The stretch's (constant) speed.
    fs_hz : float
    sensor_x_m : float
    log_regulariser : float
        Natural log of the multiplier of the FRA-derived ``r''`` random-walk strength.
    burn_in_s : float
        Innovations of the first seconds are left out (the filter starts from its steady state,
        but its state estimate needs a few body periods).

    Returns
    -------
    float
    """
    acc = np.asarray(acc_mps2, float)
    rate = np.asarray(rate_rps, float)
    dt = 1.0 / fs_hz
    # the estimator's model without its robustness floors (R >= 3 % of the signal, model error in
    # Q): a likelihood needs the noise the data have, not a deliberately pessimistic one
    opts = EstimatorOptions(regulariser=math.exp(log_regulariser), min_noise_fraction=0.0, model_error=1e-9)
    model = build_channel_model(channel, vehicle, dt, acc, rate, sensor_x_m=sensor_x_m, options=opts)
    noise = measurement_noise(model, np.ones(acc.size, bool), opts)
    Q, _ = process_noise(model, noise, speed_mps, opts)
    rm = kalman.reduce_model(model.F, model.ss.H, Q, noise.R)
    st = rm.steady
    A = (np.eye(rm.F.shape[0]) - st.K @ rm.H) @ rm.F
    # state s_k = x_{k-1|k-1}: s_{k+1} = A s_k + K z_k, innovation e_k = z_k - H F s_k
    z = model.measurements() - np.mean(model.measurements(), axis=0)
    _, e, _ = scipy.signal.dlsim((A, st.K, -rm.H @ rm.F, np.eye(z.shape[1]), dt), z)
    S = rm.H @ st.P_prior @ rm.H.T + noise.R
    e = e[int(burn_in_s * fs_hz):]
    Si = np.linalg.inv(S)
    _, logdet = np.linalg.slogdet(S)
    return float(0.5 * (e.shape[0] * logdet + np.einsum("ki,ij,kj->", e, Si, e)))


def fit_innovations(vehicle: VehicleParams, channel: str, acc_mps2, rate_rps, speed_mps: float, fs_hz: float, *,
                    sensor_x_m: float, keys: Sequence[str] = DEFAULT_KEYS, bounds_log: float = math.log(4.0)):
    """Maximum innovation likelihood over log-multipliers of ``keys`` and the regulariser.

    Returns
    -------
    dict
        ``multipliers`` (key -> factor), ``regulariser``, ``nll``, ``nll_preset``, ``elapsed_s``,
        ``n_evaluations``.
    """
    t0 = time.perf_counter()
    k = len(keys)
    specs = {s.key for s in CHANNEL_PARAMETERS[channel]}
    if not set(keys) <= specs:
        raise ValueError(f"unknown parameters {sorted(set(keys) - specs)}")
    n = [0]

    def fun(z):
        n[0] += 1
        try:
            veh = apply_multipliers(vehicle, dict(zip(keys, np.exp(z[:k]))), channel)
            return innovation_nll(veh, channel, acc_mps2, rate_rps, speed_mps, fs_hz, sensor_x_m=sensor_x_m,
                                  log_regulariser=z[k])
        except (ValueError, np.linalg.LinAlgError, kalman.SteadyStateError):
            return 1e300

    pre = scipy.optimize.minimize_scalar(lambda r: fun(np.concatenate([np.zeros(k), [r]])), bounds=(-6, 6),
                                         method="bounded", options={"xatol": 1e-3})
    res = scipy.optimize.minimize(fun, np.concatenate([np.zeros(k), [pre.x]]), method="L-BFGS-B",
                                  bounds=[(-bounds_log, bounds_log)] * k + [(-6.0, 6.0)],
                                  options={"maxiter": 200, "eps": 1e-4})
    return {"multipliers": dict(zip(keys, np.exp(res.x[:k]).tolist())), "regulariser": math.exp(res.x[k]),
            "nll": float(res.fun), "nll_preset": float(pre.fun), "elapsed_s": time.perf_counter() - t0,
            "n_evaluations": n[0]}
