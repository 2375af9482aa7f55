"""Forward responses of the linear vehicle models to a track profile (exact discretisation).

The model ``M q'' + C q' + K q = K_in r + C_in r'`` is written in first-order form without input
derivatives by the change of variable ``v = q' - M^-1 C_in r``::

    q' = v + M^-1 C_in r
    v' = -M^-1 K q - M^-1 C v + M^-1 (K_in - C M^-1 C_in) r

and discretised exactly for inputs that are cubic between internal samples (a Hermite cubic through
``r`` and ``r'`` at both ends of each step; one block matrix exponential).  Inputs are the profile
under each wheel/axle/bogie, ``r_j(t) = q(x_c(t) + offset_j)`` with ``q`` a cubic spline through the
profile grid, and ``r_j' = q'(x) v``.  (A linear hold is not enough: the primary suspension makes the
bogie modes stiff -- bogie pitch has a ~4 ms time constant -- and the kinks of a piecewise-linear
input then show up in the bogie accelerations at the percent level.)  For the 4DOF models the input of each bogie is the mean of the profile under its two
axles (averaged track geometry, eq. 2.21-2.25), so that they see the same track as the 6DOF ones.

The system is advanced on an internal time grid ``oversample`` times finer than the output rate
(by default fine enough that the vehicle moves at most half a profile grid step per internal
sample) and point-sampled at ``fs_hz``.  Noise follows eq. 3.33: ``x + (noise_pct / 100) * N(0,1) *
std(x)`` independently per measured channel.
"""

from __future__ import annotations

import math

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import
import scipy.linalg

__all__ = ["integrate_speed", "simulate_responses", "add_noise"]


def add_noise(x, noise_pct, rng):
    """Eq. 3.33: add white Gaussian noise of ``noise_pct`` percent of the signal's standard deviation.

    Parameters
    ----------
    x : ndarray, shape (n,)
    noise_pct : float
        Noise level, percent of ``std(x)``.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n,)
    """
    x = np.asarray(x, dtype=float)
    if noise_pct <= 0:
        return x.copy()
    return x + (noise_pct / 100.0) * rng.standard_normal(x.shape) * float(np.std(x))


def integrate_speed(speed_mps, fs_hz, duration_s=None, length_m=None, max_duration_s=86400.0):
    """Sample times and speeds of a run from a constant, sampled or functional speed.

    Parameters
    ----------
    speed_mps : float, array_like or callable
        Constant speed; speeds at ``t = k / fs_hz`` (then the duration is their length); or a
        function ``speed(t_s) -> m/s`` accepting arrays.
    fs_hz : float
        Sample rate, Hz.
    duration_s, length_m : float, optional
        Stop after this time, or once this distance has been travelled (exactly one is needed
        unless ``speed_mps`` is an array).

    Returns
    -------
    t_s : ndarray, shape (n,)
    v_mps : ndarray, shape (n,)
    """
    dt = 1.0 / fs_hz
    if np.ndim(speed_mps) == 1:
        v = np.asarray(speed_mps, dtype=float)
        t = np.arange(v.size) * dt
    else:
        fun = speed_mps if callable(speed_mps) else (lambda t: np.full(np.shape(t), float(speed_mps)))
        if duration_s is not None:
            n = int(math.floor(duration_s * fs_hz + 1e-9)) + 1
        elif length_m is not None:
            if not callable(speed_mps):
                if float(speed_mps) <= 0:
                    raise ValueError("a constant speed must be > 0 to cover length_m")
                n = int(math.ceil(length_m / float(speed_mps) * fs_hz - 1e-9)) + 1
            else:
                horizon_s = 60.0
                while True:  # lengthen the horizon until the distance is covered
                    tb = np.arange(int(horizon_s * fs_hz) + 1) * dt
                    vb = np.asarray(fun(tb), dtype=float)
                    db = np.concatenate(([0.0], np.cumsum(0.5 * (vb[1:] + vb[:-1]) * dt)))
                    hit = np.flatnonzero(db >= length_m)
                    if hit.size:
                        n = int(hit[0]) + 1
                        break
                    if horizon_s >= max_duration_s:
                        raise ValueError("speed profile does not cover length_m within max_duration_s")
                    horizon_s *= 2
        else:
            raise ValueError("give duration_s or length_m")
        t = np.arange(n) * dt
        v = np.asarray(fun(t), dtype=float)
        if v.shape != t.shape:
            v = np.broadcast_to(v, t.shape).astype(float)
    if np.any(v < 0) or not np.all(np.isfinite(v)):
        raise ValueError("speeds must be finite and >= 0 (running backwards is not simulated)")
    return t, v


def _first_order(model):
    M = np.asarray(model.M, dtype=float)
    C = np.asarray(model.C, dtype=float)
    K = np.asarray(model.K, dtype=float)
    Kin = np.asarray(model.K_in, dtype=float)
    Cin = np.asarray(model.C_in, dtype=float)
    n, m = M.shape[0], Kin.shape[1]
    Minv = np.linalg.inv(M)
    D = Minv @ Cin  # q' = v + D r
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    B = np.vstack([D, Minv @ (Kin - C @ D)])
    return A, B, D, Minv, M, C, K, Kin, Cin, n, m


def _cubic_hold(A, B, dt):
    """Exact discretisation for an input that is a cubic polynomial over each step.

    With ``u(tau) = u0 + u1 tau + u2 tau^2 / 2 + u3 tau^3 / 6`` the state after one step is
    ``Phi z + F0 u0 + F1 u1 + F2 u2 + F3 u3`` (one block matrix exponential of the system driven
    by a chain of integrators).
    """
    ns, m = A.shape[0], B.shape[1]
    big = np.zeros((ns + 4 * m, ns + 4 * m))
    big[:ns, :ns] = A
    big[:ns, ns:ns + m] = B
    for j in range(3):
        a = ns + j * m
        big[a:a + m, a + m:a + 2 * m] = np.eye(m)
    e = scipy.linalg.expm(big * dt)
    return e[:ns, :ns], [e[:ns, ns + j * m: ns + (j + 1) * m] for j in range(4)]


def _input_points(model, axle_average):
    """Offsets (from the car-body centre, m) of the profile points and the averaging matrix."""
    offs = np.asarray(model.input_offsets_m, dtype=float)
    if axle_average:
        lt = float(model.params.half_wheelbase_m)
        pts = np.concatenate([offs + lt, offs - lt])
        m = offs.size
        avg = np.hstack([np.eye(m), np.eye(m)]) * 0.5
        return pts, avg
    return offs, np.eye(offs.size)


def simulate_responses(model, x_profile_m, profile_m, speed_mps, fs_hz=100.0, duration_s=None,
                       length_m=None, noise_pct=5.0, seed=None, start_m=0.0, sensor_x_m=None,
                       oversample=None, axle_average=None):
    """Time responses of a vehicle model running over a profile.

    Parameters
    ----------
    model : trackscope.estimation.models.MechanicalModel
        ``4dof-*`` or ``6dof-*`` (built with float matrices).
    x_profile_m : array_like, shape (p,)
        Uniform distance grid of the profile, m.
    profile_m : array_like, shape (p,)
        Track irregularity on that grid, m (vertical: + up; lateral: + right).  Must be finite and
        cover every wheel position during the run.
    speed_mps : float, array_like of shape (n,), or callable
        Speed (see :func:`integrate_speed`).
    fs_hz : float
        Output sample rate, Hz.
    duration_s, length_m : float, optional
        Run length in time, or in distance travelled.
    noise_pct : float
        Measurement noise per eq. 3.33 on the measured channels (``acc_*``, ``rate_*``, ``sensor_acc``).
    seed : int or numpy.random.Generator, optional
        Noise seed.
    start_m : float
        Car-body-centre position on the profile's x axis at t = 0, m.
    sensor_x_m : float, optional
        Longitudinal position (forward of the car-body centre) of a car-body sensor, m: adds
        ``sensor_acc_mps2 = q''_c + x * rot''_c`` (the car body's translation + rotation terms).
    oversample : int, optional
        Internal steps per output sample; default ``max(1, ceil(2 v_max / (fs dx)))``.
    axle_average : bool, optional
        Average the profile of each bogie's two axles for one-input-per-bogie models; default
        True for ``4dof-*`` models.

    Returns
    -------
    dict
        ``t_s`` (n,), ``distance_m`` (n,) car-body centre on the profile axis, ``speed_mps``,
        ``acc_long_mps2`` (dv/dt), ``q``, ``qd``, ``qdd`` (ndof, n), ``r``, ``r_dot``
        (ninputs, n), ``r_points`` (profile under every axle, (npoints, n); equals ``r`` unless
        axle-averaged) with ``point_offsets_m``, ``dof_names``, ``input_names``, ``input_offsets_m``, ``model``,
        ``direction``, ``noise_pct``; for each body of ``model.body_index``:
        ``acc_<body>_mps2`` (translation acceleration), ``rate_<body>_rps`` (pitch or yaw rate,
        when the body rotates), ``angle_<body>_rad``; ``sensor_acc_mps2`` when ``sensor_x_m`` is
        given.  Measured channels carry noise; their clean versions are under ``"clean"``.
    """
    if model.name not in ("4dof-vertical", "4dof-lateral", "6dof-vertical", "6dof-lateral"):
        raise ValueError(f"simulate_responses supports the planar 4DOF/6DOF models, not {model.name!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    xp = np.asarray(x_profile_m, dtype=float)
    qp = np.asarray(profile_m, dtype=float)
    if xp.shape != qp.shape or xp.ndim != 1 or xp.size < 4:
        raise ValueError("x_profile_m and profile_m must be 1-D arrays of the same length")
    if not np.all(np.isfinite(qp)):
        raise ValueError("profile_m must be finite")
    dx = float(xp[1] - xp[0])
    # A C2 cubic spline through the grid values gives a profile and slope that agree with each other.
    spline = scipy.interpolate.CubicSpline(xp, qp)
    dspline = spline.derivative()

    t_out, v_out = integrate_speed(speed_mps, fs_hz, duration_s, length_m)
    if axle_average is None:
        axle_average = model.name.startswith("4dof")
    vmax = float(np.max(v_out)) if v_out.size else 0.0
    ovs = int(oversample) if oversample else max(1, int(math.ceil(2.0 * vmax / (fs_hz * dx))))
    dt = 1.0 / (fs_hz * ovs)
    n_out = t_out.size
    n_int = (n_out - 1) * ovs + 1
    t_int = np.arange(n_int) * dt
    v_int = np.interp(t_int, t_out, v_out)
    x_c = start_m + np.concatenate(([0.0], np.cumsum(0.5 * (v_int[1:] + v_int[:-1]) * dt)))

    pts, avg = _input_points(model, axle_average)
    pos = x_c[None, :] + pts[:, None]
    if pos.min() < xp[0] or pos.max() > xp[-1]:
        raise ValueError(
            f"profile covers {xp[0]:.1f}..{xp[-1]:.1f} m but the wheels reach {pos.min():.1f}..{pos.max():.1f} m"
        )
    r_pts = spline(pos)
    rd_pts = dspline(pos) * v_int[None, :]
    r = avg @ r_pts  # (ninputs, n_int)
    rd = avg @ rd_pts

    A, B, D, Minv, M, C, K, Kin, Cin, n, m = _first_order(model)
    phi, F = _cubic_hold(A, B, dt)
    # z = [q, v]; start in static equilibrium on the initial input: K q0 = K_in r0, q'0 = 0.
    q0 = np.linalg.solve(K, Kin @ r[:, 0])
    z = np.concatenate([q0, -D @ r[:, 0]])
    # Hermite cubic through (r, r') at both ends of every internal step
    r0, r1, d0, d1 = r[:, :-1], r[:, 1:], rd[:, :-1], rd[:, 1:]
    c2 = (3 * (r1 - r0) / dt - 2 * d0 - d1) / dt
    c3 = (2 * (r0 - r1) / dt + d0 + d1) / dt**2
    drive = (F[0] @ r0 + F[1] @ d0 + F[2] @ (2 * c2) + F[3] @ (6 * c3)).T  # (n_int - 1, 2n)
    zs = np.empty((n_int, 2 * n))
    zs[0] = z
    phi_t = phi.T
    for k in range(n_int - 1):
        z = z @ phi_t + drive[k]
        zs[k + 1] = z
    sel = slice(0, n_int, ovs)
    zo = zs[sel].T
    ro, rdo = r[:, sel], rd[:, sel]
    q = zo[:n]
    qd = zo[n:] + D @ ro
    qdd = Minv @ (-K @ q - C @ qd + Kin @ ro + Cin @ rdo)

    acc_long = np.gradient(v_out, t_out) if n_out > 1 else np.zeros(n_out)
    out = {
        "t_s": t_out,
        "distance_m": x_c[sel],
        "speed_mps": v_out,
        "acc_long_mps2": acc_long,
        "q": q, "qd": qd, "qdd": qdd, "r": ro, "r_dot": rdo,
        "r_points": r_pts[:, sel], "point_offsets_m": pts,
        "dof_names": tuple(model.dof_names),
        "input_names": tuple(model.input_names),
        "input_offsets_m": np.asarray(model.input_offsets_m, dtype=float),
        "model": model.name,
        "front_bogie_centre_x_m": float(model.params.half_car_body_base_m),
        "direction": model.direction,
        "noise_pct": float(noise_pct),
        "oversample": ovs,
    }
    clean = {}
    for body, idx in model.body_index.items():
        if "translation" in idx:
            clean[f"acc_{body}_mps2"] = qdd[idx["translation"]]
        if "rotation" in idx:
            clean[f"rate_{body}_rps"] = qd[idx["rotation"]]
            out[f"angle_{body}_rad"] = q[idx["rotation"]]
            out[f"rot_acc_{body}_rps2"] = qdd[idx["rotation"]]
    if sensor_x_m is not None:
        cb = model.body_index["car_body"]
        clean["sensor_acc_mps2"] = qdd[cb["translation"]] + float(sensor_x_m) * qdd[cb["rotation"]]
        out["sensor_x_m"] = float(sensor_x_m)
    for key, val in clean.items():
        out[key] = add_noise(val, noise_pct, rng)
    out["clean"] = clean
    return out
