"""An independent forward model of the rail vehicle, for end-to-end truths.

Nothing here comes from ``trackscope``: the vehicle data are typed in from the dissertation's
Table 3.3, and the equations of motion are written as the force of every spring and damper on the
bodies it joins (the free-body diagrams of Figures 2.1-2.4, chapter 2 eq. 2.12-2.16 / 2.21-2.22 /
2.29-2.33 / 2.38-2.39 in their physical form: stiffness on the displacement, damping on the
velocity).  They are integrated as a second-order ODE system with
:func:`scipy.integrate.solve_ivp` (DOP853, tight tolerances), driven by the track profile at each
wheel at its own time (the wheel's track position is the car-body centre's plus its lever, so the
rear wheels see a point ``2 l_c`` later than the front ones at ``2 l_c / v``).

So a test built on it does not share the ``build_model`` matrices, the state-space formulation or
the exact cubic-hold discretisation of :mod:`trackscope.simulate.responses` with the estimator it
checks.  Sign conventions are those of the log spec and ``docs/ARCHITECTURE.md``: vertical up +,
pitch nose-up + (a point ``x`` forward of a body centre rises by ``x theta``); lateral right +, yaw
nose-right + (the point moves right by ``x psi``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.signal

G0_MPS2 = 9.80665  # m/s^2 per g (log spec section 1)


@dataclass(frozen=True)
class PlaneParams:
    """One plane (vertical or lateral) of the half-car: masses, inertias, suspension, geometry.

    Primary values are per axle (both sides), secondary values per bogie (both sides): a bogie
    stands on two primary elements ``l_t`` ahead of and behind its centre, the car body on two
    secondary elements ``l_c`` ahead of and behind its centre (Table 3.3 and eq. 2.14-2.15, whose
    bogie diagonal ``2 k_p + k_s`` and car-body diagonal ``2 k_s`` say so).
    """

    car_body_mass_kg: float
    car_body_inertia_kg_m2: float      # pitch (vertical) or yaw (lateral)
    bogie_mass_kg: float
    bogie_inertia_kg_m2: float         # bogie pitch / yaw (used only with bogie rotation)
    primary_stiffness_n_per_m: float
    primary_damping_n_s_per_m: float
    secondary_stiffness_n_per_m: float
    secondary_damping_n_s_per_m: float
    half_car_body_base_m: float        # l_c
    half_wheelbase_m: float            # l_t


#: Dissertation Table 3.3 (local narrow-gauge car), typed in from the table.
TABLE_3_3 = {
    "vertical": PlaneParams(11571.5, 416574.0, 2042.5, 1211.0, 1150e3, 115e3, 290e3, 29e3, 7.2, 1.125),
    "lateral": PlaneParams(11571.5, 416574.0, 2042.5, 1211.0, 3840e3, 384e3, 176e3, 17.6e3, 7.2, 1.125),
}

#: Table 3.4 / 3.6: the 4DOF natural frequencies the dissertation prints (Hz).  The fourth
#: vertical value is printed 5.6804 (a repeat of the third); the anti-phase bogie bounce of the
#: printed parameters is 5.6864 Hz (docs/estimation-models.md section 5, item 3).
TABLE_FREQUENCIES_HZ = {
    "vertical": (1.0594, 1.2699, 5.6804, 5.6804),
    "lateral": (0.8678, 1.0414, 9.8714, 9.8718),
}


class HalfCar:
    """Car body (translation + rotation) on two bogies, each on two wheelsets that follow the rail.

    Degrees of freedom, in this order: car-body translation, car-body rotation, front-bogie
    translation, [front-bogie rotation], rear-bogie translation, [rear-bogie rotation].  Without
    bogie rotation it is the 4DOF model of eq. 2.21-2.25 / 2.38-2.42 -- but the bogie still stands
    on its two real axles, so its input is the profile under each wheel, not a pre-averaged one.

    Parameters
    ----------
    params : PlaneParams
    bogie_rotation : bool
        Add bogie pitch / yaw (the 6DOF model of eq. 2.12-2.16 / 2.29-2.33).
    """

    def __init__(self, params: PlaneParams, bogie_rotation: bool = False):
        self.p = params
        self.bogie_rotation = bool(bogie_rotation)
        lc, lt = params.half_car_body_base_m, params.half_wheelbase_m
        self.bogie_x_m = np.array([lc, -lc])  # front, rear bogie centre, forward of the car-body centre
        # wheel levers forward of the car-body centre: front bogie leading/trailing, rear bogie ...
        self.wheel_x_m = np.array([lc + lt, lc - lt, -lc + lt, -lc - lt])
        self.n_dof = 6 if self.bogie_rotation else 4
        masses = [params.car_body_mass_kg, params.car_body_inertia_kg_m2]
        for _ in range(2):
            masses.append(params.bogie_mass_kg)
            if self.bogie_rotation:
                masses.append(params.bogie_inertia_kg_m2)
        self.mass = np.array(masses)
        step = 2 if self.bogie_rotation else 1
        self.bogie_dof = [2, 2 + step]  # translation DOF of each bogie

    # ------------------------------------------------------------------ forces
    def generalised_forces(self, q, qd, w, wd):
        """Generalised forces of every spring and damper.

        Parameters
        ----------
        q, qd : ndarray, shape (n_dof,) or (n_dof, k)
            Displacements (m, rad) and velocities.
        w, wd : ndarray, shape (4,) or (4, k)
            Rail position under each wheel (order of ``wheel_x_m``) and its time derivative.

        Returns
        -------
        ndarray, shape like ``q``
        """
        p = self.p
        f = np.zeros_like(q, dtype=float)
        lt = p.half_wheelbase_m
        for j, x_j in enumerate(self.bogie_x_m):
            b = self.bogie_dof[j]
            # secondary element j: car-body point above bogie j minus the bogie centre
            e = q[0] + x_j * q[1] - q[b]
            ed = qd[0] + x_j * qd[1] - qd[b]
            force = -(p.secondary_stiffness_n_per_m * e + p.secondary_damping_n_s_per_m * ed)  # on the car body
            f[0] += force
            f[1] += x_j * force
            f[b] -= force
            # the two primary elements of bogie j: bogie point above the wheel minus the rail there
            for a, sign in ((2 * j, 1.0), (2 * j + 1, -1.0)):
                e = q[b] - w[a]
                ed = qd[b] - wd[a]
                if self.bogie_rotation:
                    e = e + sign * lt * q[b + 1]
                    ed = ed + sign * lt * qd[b + 1]
                force = -(p.primary_stiffness_n_per_m * e + p.primary_damping_n_s_per_m * ed)  # on the bogie
                f[b] += force
                if self.bogie_rotation:
                    f[b + 1] += sign * lt * force
        return f

    def accelerations(self, q, qd, w, wd):
        """``q''`` from Newton/Euler: generalised force over mass or inertia (diagonal mass matrix)."""
        f = self.generalised_forces(q, qd, w, wd)
        return f / (self.mass if f.ndim == 1 else self.mass[:, None])

    def static_equilibrium(self, w):
        """Displacements with every element unstressed for rail positions ``w`` (4,), all at rest.

        Each bogie sits at the mean of its two rails (pitched by their difference with bogie
        rotation), the car body on the line through the two bogie centres.
        """
        q = np.zeros(self.n_dof)
        lc, lt = self.p.half_car_body_base_m, self.p.half_wheelbase_m
        z = []
        for j in range(2):
            b = self.bogie_dof[j]
            q[b] = 0.5 * (w[2 * j] + w[2 * j + 1])
            if self.bogie_rotation:
                q[b + 1] = (w[2 * j] - w[2 * j + 1]) / (2 * lt)
            z.append(q[b])
        q[0] = 0.5 * (z[0] + z[1])
        q[1] = (z[0] - z[1]) / (2 * lc)
        return q

    def natural_frequencies_hz(self):
        """Undamped natural frequencies (Hz, ascending) of these equations, by linearisation.

        The stiffness matrix is read off the force function column by column (unit displacement,
        rails fixed), so it checks the equations written above, not a matrix typed in.
        """
        n = self.n_dof
        K = np.zeros((n, n))
        zero4 = np.zeros(4)
        for i in range(n):
            e = np.zeros(n)
            e[i] = 1.0
            K[:, i] = -self.generalised_forces(e, np.zeros(n), zero4, zero4)
        lam = scipy.linalg.eigvals(K, np.diag(self.mass)).real
        return np.sort(np.sqrt(lam) / (2 * math.pi))

    # ------------------------------------------------------------------ time response
    def run(self, profile, speed_mps, t_s, start_m, *, rtol=1e-9, atol=1e-13, method="LSODA"):
        """Integrate the ride over a profile at constant speed.

        Parameters
        ----------
        profile : SpectralProfile
            Track irregularity ``r(x)`` (m) and its slope, at any track coordinate.
        speed_mps : float
            Constant running speed, m/s.
        t_s : ndarray, shape (n,)
            Output times, s (from 0).
        start_m : float
            Track coordinate of the car-body centre at ``t = 0``, m.  The run starts at rest in
            static equilibrium on the rails under the wheels then.
        rtol, atol : float
            ``solve_ivp`` tolerances (states in m, rad, m/s, rad/s).

        Returns
        -------
        dict
            ``t_s``, ``centre_m`` (n,) car-body centre track coordinate, ``q``, ``qd``, ``qdd``
            (n_dof, n), ``w`` (4, n) rail under each wheel, ``n_rhs`` (right-hand-side calls).
        """
        v = float(speed_mps)
        n = self.n_dof
        calls = [0]
        # The equations are linear, so the element forces above are exactly
        #   f = -K q - C q' + K_w w + C_w w';
        # probing them once with unit vectors gives those operators and keeps the right-hand side
        # cheap (the ODE is solved with them, the outputs below with the forces themselves).
        eye_q, eye_w, zq, zw = np.eye(n), np.eye(4), np.zeros((n, 4)), np.zeros((4, n))
        K = -self.generalised_forces(eye_q, np.zeros((n, n)), np.zeros((4, n)), np.zeros((4, n)))
        C = -self.generalised_forces(np.zeros((n, n)), eye_q, np.zeros((4, n)), np.zeros((4, n)))
        K_w = self.generalised_forces(zq, zq, eye_w, np.zeros((4, 4)))
        C_w = self.generalised_forces(zq, zq, np.zeros((4, 4)), eye_w)
        inv_m = 1.0 / self.mass
        # each wheel's rail in time: with p_an = W_n (start + lever_a) + a_n,
        # r_a(t) = sum A_n cos(p_an + W_n v t) = sum A_n (cos p_an cos W_n v t - sin p_an sin W_n v t)
        p_an = profile.omega * (start_m + self.wheel_x_m)[:, None] + profile.phase  # (4, N)
        cos_p, sin_p = np.cos(p_an), np.sin(p_an)
        amp, amp_slope = profile.amplitude_m, -v * profile.amplitude_m * profile.omega

        def rails(t):
            c, s = np.cos(profile.omega * v * t), np.sin(profile.omega * v * t)
            return cos_p @ (amp * c) - sin_p @ (amp * s), sin_p @ (amp_slope * c) + cos_p @ (amp_slope * s)

        def rhs(t, y):
            calls[0] += 1
            w, wd = rails(t)
            q, qd = y[:n], y[n:]
            return np.concatenate((qd, inv_m * (K_w @ w + C_w @ wd - K @ q - C @ qd)))

        w0, _ = rails(0.0)
        y0 = np.concatenate((self.static_equilibrium(w0), np.zeros(n)))
        t_s = np.asarray(t_s, dtype=float)
        jac = np.block([[np.zeros((n, n)), np.eye(n)], [-inv_m[:, None] * K, -inv_m[:, None] * C]])
        extra = {} if method in ("RK45", "RK23", "DOP853") else {"jac": lambda t, y: jac}  # implicit: exact Jacobian
        sol = scipy.integrate.solve_ivp(rhs, (float(t_s[0]), float(t_s[-1])), y0, method=method,
                                        t_eval=t_s, rtol=rtol, atol=atol, **extra)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        q, qd = sol.y[:n], sol.y[n:]
        x_wheels = start_m + v * t_s[None, :] + self.wheel_x_m[:, None]  # (4, n)
        w, wd = profile.value(x_wheels), profile.slope(x_wheels) * v
        qdd = self.accelerations(q, qd, w, wd)
        return {"t_s": t_s, "centre_m": start_m + v * t_s, "q": q, "qd": qd, "qdd": qdd, "w": w,
                "n_rhs": calls[0]}


class SpectralProfile:
    """Track irregularity as a finite sum of cosines: eq. 3.22, ``r(x) = sqrt(2) sum A_n cos(W_n x + a_n)``.

    The PSD is eq. 3.20 with Table 3.2's coefficients, ``A_n = sqrt(S(W_n) dW_n / (2 pi))`` as eq.
    3.29 (the ``1/(2 pi)`` is the dissertation's).  Unlike eq. 3.25 the frequencies are
    log-spaced bins, each with a random frequency inside it, so that the sum does not repeat
    and the long wavelengths get as many components as the short ones; and the shortest
    wavelength is ``wavelength_m[0]`` (default 2 m, not 0.5 m): the sum is then smooth on the
    scale of the integrator's steps, which keeps the ODE integration cheap, while the 6-60 m band and an
    out-of-band share below 6 m remain.  Being analytic, it gives the exact profile and slope at
    every wheel and every time, with no interpolation.

    Parameters
    ----------
    fra_class : {4, 5, 6}
    seed : int
    wavelength_m : (float, float)
        Shortest and longest wavelength, m.
    n_components : int
    """

    #: Table 3.2: class -> (A_v [m rad], Omega_c [rad/m], Omega_r [rad/m]).
    TABLE_3_2 = {4: (2.39e-5, 0.825, 2.06e-2), 5: (9.35e-6, 0.825, 2.06e-2), 6: (1.50e-6, 0.825, 2.06e-2)}

    def __init__(self, fra_class=4, seed=0, wavelength_m=(2.0, 300.0), n_components=400):
        a_v, w_c, w_r = self.TABLE_3_2[fra_class]
        rng = np.random.default_rng(seed)
        edges = np.geomspace(2 * math.pi / wavelength_m[1], 2 * math.pi / wavelength_m[0], n_components + 1)
        self.omega = edges[:-1] + rng.uniform(0.0, 1.0, n_components) * np.diff(edges)
        psd = a_v * w_c**2 / ((self.omega**2 + w_r**2) * (self.omega**2 + w_c**2))  # eq. 3.20
        self.amplitude_m = math.sqrt(2.0) * np.sqrt(psd * np.diff(edges) / (2 * math.pi))
        self.phase = rng.uniform(0.0, 2 * math.pi, n_components)

    def value(self, x_m):
        """``r(x)``, m, for any array of track coordinates."""
        x = np.asarray(x_m, dtype=float)
        return np.cos(x[..., None] * self.omega + self.phase) @ self.amplitude_m

    def slope(self, x_m):
        """``dr/dx``, m/m."""
        x = np.asarray(x_m, dtype=float)
        return -np.sin(x[..., None] * self.omega + self.phase) @ (self.amplitude_m * self.omega)


def sensor_signals(model: HalfCar, response: dict, sensor_x_m: float):
    """Car-body accelerometer ``q''_c + x rot''_c`` (m/s^2) and gyro ``rot'_c`` (rad/s) at ``sensor_x_m``."""
    return (response["qdd"][0] + sensor_x_m * response["qdd"][1], response["qd"][1].copy())


def add_noise(x, noise_pct, rng):
    """Eq. 3.33: ``x + eps gamma sigma(x)``, white, standard deviation ``noise_pct`` % of ``std(x)``."""
    return x + noise_pct / 100.0 * rng.standard_normal(x.shape) * np.std(x)


def spec_bandpass(values, grid_m=0.25, band_m=(6.0, 60.0)):
    """The log spec's defined filter (section 3): 4th-order Butterworth 1/60-1/6 cycle/m, filtfilt."""
    b, a = scipy.signal.butter(4, [1.0 / band_m[1], 1.0 / band_m[0]], btype="bandpass", fs=1.0 / grid_m)
    return scipy.signal.filtfilt(b, a, values)


def log_v1(t_s, acc_vertical_mps2, acc_lateral_mps2, pitch_rate_rps, yaw_rate_rps, pitch_rad, speed_mps,
           *, convention="ios", lat0_deg=35.0, lon0_deg=135.0, earth_radius_m=6_371_000.0, fs_gnss_hz=1.0):
    """A run log in format v1 written from the spec's definitions alone (log-format-v1 section 1).

    Default mounting (device x right, y forward, z up), specific force ``f = a - g`` in body axes
    with gravity seen through the car-body pitch (nose up tilts the forward axis upwards, so
    ``f_y = g sin(theta)``); iOS reports ``-f / g``, Android ``+f / g``; right-hand-rule rates:
    nose-up pitch is ``+gyro_x``, nose-right yaw is ``-gyro_z``.  GNSS fixes on every
    ``fs / fs_gnss_hz``-th row, exact ground speed, heading north.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
    acc_vertical_mps2, acc_lateral_mps2 : ndarray, shape (n,)
        Kinematic car-body accelerations at the device (up +, right +).
    pitch_rate_rps, yaw_rate_rps, pitch_rad : ndarray, shape (n,)
        Car-body pitch rate (nose up +), yaw rate (nose right +), pitch angle.
    speed_mps : float
        Constant speed.

    Returns
    -------
    bytes
        The log text (CSV, LF line ends).
    """
    t = np.asarray(t_s, float)
    f = np.column_stack([acc_lateral_mps2, G0_MPS2 * np.sin(pitch_rad), acc_vertical_mps2 + G0_MPS2 * np.cos(pitch_rad)])
    acc_g = (-1.0 if convention == "ios" else 1.0) * f / G0_MPS2
    gyro = np.column_stack([pitch_rate_rps, np.zeros_like(t), -np.asarray(yaw_rate_rps, float)])
    fs_hz = 1.0 / float(np.median(np.diff(t)))
    fix = (np.arange(t.size) % int(round(fs_hz / fs_gnss_hz))) == 0
    north_m = speed_mps * (t - t[0])
    rows = ["time_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_rps,gyro_y_rps,gyro_z_rps,lat_deg,lon_deg,speed_mps"]
    for k in range(t.size):
        gnss = (f"{lat0_deg + math.degrees(north_m[k] / earth_radius_m):.8f},{lon0_deg:.8f},{speed_mps:.4f}"
                if fix[k] else ",,")
        rows.append(f"{t[k]:.4f},{acc_g[k, 0]:.9g},{acc_g[k, 1]:.9g},{acc_g[k, 2]:.9g},"
                    f"{gyro[k, 0]:.9g},{gyro[k, 1]:.9g},{gyro[k, 2]:.9g},{gnss}")
    return ("# written by tests/independent_model.py from the log v1 definitions\n" + "\n".join(rows) + "\n").encode()
