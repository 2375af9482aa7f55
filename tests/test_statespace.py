"""State-space formulations, measurement rows and discretisation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from trackscope.estimation.models import build_model
from trackscope.estimation.params import PRESETS
from trackscope.estimation.statespace import (
    Sensor,
    build_state_space,
    discrete_process_noise,
    discretize,
    sensor_vector,
)

LOCAL = PRESETS["narrow-gauge-local"]
RNG = np.random.default_rng(7)


def accelerations(model, q, qd, r, rd):
    """q'' straight from M q'' + C q' + K q = K_in r + C_in r'."""
    return np.linalg.solve(model.M, model.K_in @ r + model.C_in @ rd - model.C @ qd - model.K @ q)


@pytest.mark.parametrize("name", ["4dof-vertical", "6dof-lateral", "7dof"])
def test_formulation_a_structure_and_measurements(name):
    m = build_model(LOCAL, name)
    n, p = m.ndof, m.ninputs
    sensors = [Sensor("acc", "car_body", x_m=7.2), Sensor("rate", "car_body")]
    ss = build_state_space(m, "a", sensors)
    assert ss.A.shape == (2 * n + 3 * p,) * 2 and ss.H.shape == (2, 2 * n + 3 * p)
    r, rd, rdd = (ss.input_state_indices(k) for k in range(3))
    assert [ss.state_names[i] for i in rdd] == [f"{x}_ddot" for x in m.input_names]
    x = RNG.normal(size=ss.n_states)
    dx = ss.A @ x
    assert dx[r] == pytest.approx(x[rd]) and dx[rd] == pytest.approx(x[rdd])
    assert np.allclose(dx[rdd], 0)  # r''' is the white noise
    assert ss.B_w[rdd].T == pytest.approx(np.eye(p))
    qdd = accelerations(m, x[:n], x[n:2 * n], x[r], x[rd])
    assert dx[n:2 * n] == pytest.approx(qdd)
    cb = m.body_index["car_body"]
    # accelerometer 7.2 m forward: z'' + 7.2 theta'' (ARCHITECTURE.md)
    assert (ss.H @ x)[0] == pytest.approx(qdd[cb["translation"]] + 7.2 * qdd[cb["rotation"]])
    assert (ss.H @ x)[1] == pytest.approx(x[n + cb["rotation"]])
    assert ss.meas_names == ("car_body:acc@x=7.2", "car_body:rate")


def test_conventional_is_eq_3_4():
    m = build_model(LOCAL, "6dof-vertical")
    n, p = m.ndof, m.ninputs
    ss = build_state_space(m, "conventional", [Sensor("acc", "car_body"), Sensor("rate", "front_bogie")])
    assert ss.A.shape == (2 * n + 2 * p,) * 2
    assert np.all(ss.A[2 * n:] == 0)  # u = [r, r'] independent random walks
    assert ss.B_w.shape == (2 * n + 2 * p, 2 * p)
    dt = 0.01
    F, _ = discretize(ss, dt)
    Am = ss.A[:2 * n, :2 * n]
    Bm = ss.A[:2 * n, 2 * n:]
    Phi = scipy.linalg.expm(Am * dt)
    Gamma = np.linalg.solve(Am, (Phi - np.eye(2 * n)) @ Bm)  # ZOH input matrix, A_m invertible
    assert F[:2 * n, :2 * n] == pytest.approx(Phi, abs=1e-12)
    assert F[:2 * n, 2 * n:] == pytest.approx(Gamma, abs=1e-10)
    assert F[2 * n:, 2 * n:] == pytest.approx(np.eye(2 * p))
    assert F[2 * n:, :2 * n] == pytest.approx(np.zeros((2 * p, 2 * n)), abs=1e-12)


def test_formulation_b_is_derivative_of_augmented():
    m = build_model(LOCAL, "4dof-vertical")
    n = m.ndof
    sensors = [Sensor("acc", "car_body", x_m=3.0), Sensor("rate", "car_body"), Sensor("acc", "rear_bogie")]
    aug = build_state_space(m, "augmented", sensors)
    b = build_state_space(m, "b", sensors)
    assert np.array_equal(aug.A, b.A)  # the transition matrix is unaltered (eq. 2.11)
    x = RNG.normal(size=aug.n_states)
    xt = aug.A @ x  # x~ = d/dt x
    # raw measurements are components of x~: accelerations (q'') and rates (q')
    assert b.H @ xt == pytest.approx(aug.H @ x)
    assert b.state_names[:n] == tuple(f"{d}_dot" for d in m.dof_names)
    assert b.state_names[n:2 * n] == tuple(f"{d}_ddot" for d in m.dof_names)
    with pytest.raises(ValueError):
        b.input_state_indices(0)
    # literal eq. 2.11 reading: y' = H x~
    bd = build_state_space(m, "b", sensors, b_measurement="derivative")
    assert bd.H @ xt == pytest.approx(aug.H @ xt)  # d/dt (H x) = H x~
    assert bd.meas_names[0].endswith("_dot")


def test_sensor_vectors_and_errors():
    m6 = build_model(LOCAL, "6dof-vertical")
    assert sensor_vector(m6, Sensor("acc", "front_bogie", x_m=1.125)) == pytest.approx([0, 0, 1, 1.125, 0, 0])
    assert sensor_vector(m6, Sensor("rate", "rear_bogie")) == pytest.approx([0, 0, 0, 0, 0, 1])
    m4 = build_model(LOCAL, "4dof-lateral")
    with pytest.raises(ValueError, match="no rotation"):
        sensor_vector(m4, Sensor("rate", "front_bogie"))
    with pytest.raises(ValueError, match="does not exist"):
        sensor_vector(m4, Sensor("acc", "roof"))
    m7 = build_model(LOCAL, "7dof")
    v = sensor_vector(m7, Sensor("acc", "car_body", x_m=2.0, y_m=0.5))
    cb = m7.body_index["car_body"]
    assert v[cb["translation"]] == 1 and v[cb["rotation"]] == 2.0 and v[cb["roll"]] == -0.5
    assert sensor_vector(m7, Sensor("rate", "car_body", axis="roll"))[cb["roll"]] == 1
    with pytest.raises(ValueError):
        Sensor("displacement", "car_body")
    with pytest.raises(ValueError):
        build_state_space(m7, "c", [])


def test_sensor_parse_roundtrip():
    for text in ("car_body:acc", "car_body:acc@x=7.2", "front_bogie:rate", "car_body:rate[roll]",
                 "car_body:acc@x=1,y=0.5"):
        s = Sensor.parse(text)
        assert Sensor.parse(s.label) == s
    assert Sensor.parse("car_body:acc@7.2").x_m == 7.2
    with pytest.raises(ValueError):
        Sensor.parse("car_body")


@pytest.mark.parametrize("formulation", ["conventional", "augmented", "a", "b"])
def test_discretize_matches_scipy_zoh(formulation):
    m = build_model(LOCAL, "6dof-lateral")
    ss = build_state_space(m, formulation, [Sensor("acc", "car_body")])
    dt = 0.01
    F, G = discretize(ss, dt)
    Fd, Gd, *_ = scipy.signal.cont2discrete((ss.A, ss.B_w, ss.H, np.zeros((1, ss.B_w.shape[1]))), dt, "zoh")
    assert F == pytest.approx(Fd, abs=1e-12)
    assert G == pytest.approx(Gd, abs=1e-12)
    with pytest.raises(ValueError):
        discretize(ss, 0.0)


def test_van_loan_triple_integrator_closed_form():
    """In formulation a the r -> r' -> r'' chain is driven by white r''' alone."""
    m = build_model(LOCAL, "4dof-vertical")
    ss = build_state_space(m, "a", [Sensor("acc", "car_body")])
    dt, q = 0.01, 3.0
    Qd = discrete_process_noise(ss, dt, q)
    idx = np.concatenate([ss.input_state_indices(k)[:1] for k in range(3)])  # r_1, r_1', r_1''
    expected = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                             [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                             [dt**3 / 6, dt**2 / 2, dt]])
    assert Qd[np.ix_(idx, idx)] == pytest.approx(expected, rel=1e-9)
    assert np.allclose(Qd, Qd.T) and np.linalg.eigvalsh(Qd).min() > -1e-18


def test_van_loan_matches_quadrature():
    m = build_model(LOCAL, "4dof-lateral")
    ss = build_state_space(m, "conventional", [Sensor("acc", "car_body")])
    dt = 0.02
    qw = np.diag(RNG.uniform(0.5, 2.0, ss.B_w.shape[1]))
    Qc = ss.B_w @ qw @ ss.B_w.T
    Qd = discrete_process_noise(ss, dt, qw)

    def integrand(s):
        E = scipy.linalg.expm(ss.A * s)
        return (E @ Qc @ E.T).ravel()

    ref = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=1e-16, epsrel=1e-10)[0].reshape(Qd.shape)
    assert Qd == pytest.approx(ref, rel=1e-7, abs=1e-12 * np.abs(ref).max())
    assert discrete_process_noise(ss, dt, Qc) == pytest.approx(Qd, rel=1e-12, abs=1e-14 * np.abs(Qd).max())
    with pytest.raises(ValueError):
        discrete_process_noise(ss, dt, np.eye(3))


def test_harmonic_solution_obeys_formulation_a():
    """The steady harmonic response of (-w^2 M + i w C + K) q = (K_in + i w C_in) r, with the
    profile chain r, r', r'' and the jerk -i w^3 r entering through B_w, satisfies
    x' = A x + B_w jerk and gives the accelerometer reading -w^2 (q_z + x q_theta)."""
    m = build_model(LOCAL, "4dof-vertical")
    ss = build_state_space(m, "a", [Sensor("acc", "car_body", x_m=7.2)])
    w = 2 * np.pi * 1.5  # rad/s
    R = np.array([1.0, np.exp(-0.8j)]) * 1e-3  # front/rear inputs with a phase lag
    Q = np.linalg.solve(-w**2 * m.M + 1j * w * m.C + m.K, (m.K_in + 1j * w * m.C_in) @ R)
    x = np.concatenate([Q, 1j * w * Q, R, 1j * w * R, -w**2 * R])
    dx = 1j * w * x
    assert dx == pytest.approx(ss.A @ x + ss.B_w @ (-1j * w**3 * R), rel=1e-9, abs=1e-15)
    assert (ss.H @ x)[0] == pytest.approx(-w**2 * (Q[0] + 7.2 * Q[1]))


@pytest.mark.parametrize("formulation", ["conventional", "a", "b"])
def test_discrete_propagation_matches_ode(formulation):
    """Without driving noise, x_{k+1} = F x_k reproduces the solution of dx/dt = A x."""
    m = build_model(LOCAL, "6dof-vertical")
    ss = build_state_space(m, formulation, [Sensor("acc", "car_body")])
    dt, steps = 0.01, 50
    F, _ = discretize(ss, dt)
    x0 = RNG.normal(size=ss.n_states) * 1e-3
    sol = scipy.integrate.solve_ivp(lambda t, y: ss.A @ y, (0, dt * steps), x0, method="Radau",
                                    t_eval=[dt * steps], rtol=1e-10, atol=1e-14)
    x = x0.copy()
    for _ in range(steps):
        x = F @ x
    assert x == pytest.approx(sol.y[:, -1], rel=1e-6, abs=1e-10)
