"""Kalman filter / RTS smoother: fast path against the filterpy reference.

The model here is a self-contained augmented single-mass vehicle (body on a spring-damper over a
profile ``r`` with states ``[z, z', r, r', r'']``, ``r''`` a random walk), measured by an
accelerometer on the mass.  It has the same structure as the project's Approach (a) models
(unobservable profile integrators, observable ``r''``), small enough to run filterpy on it fast.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from trackscope.estimation.kalman import (
    SteadyStateError,
    kalman_rts_fast,
    reduce_model,
    unobservable_subspace,
    kalman_rts_reference,
    steady_state,
)

DT_S = 0.01


def _augmented_model(leak_rps: tuple[float, float, float] = (0.3, 0.4, 0.5), S: float = 1e-3):
    """Continuous [z, z', r, r', r''] model -> discrete F, H, Q.

    ``leak_rps`` are the leak rates of the r, r' and r'' integrators (0 = exact integrator).
    """
    k_over_m, c_over_m = (2 * np.pi * 1.2) ** 2, 2 * 0.2 * 2 * np.pi * 1.2
    a_r, a_dr, a_ddr = leak_rps
    A = np.zeros((5, 5))
    A[0, 1] = 1.0
    A[1, :] = [-k_over_m, -c_over_m, k_over_m, c_over_m, 0.0]
    A[2, 2], A[2, 3] = -a_r, 1.0          # r' leaks at a_r (0 = exact integrator)
    A[3, 3], A[3, 4] = -a_dr, 1.0         # r'' -> r' leaks at a_dr
    A[4, 4] = -a_ddr                      # r'' random walk leaks at a_ddr
    F = scipy.linalg.expm(A * DT_S)
    H = A[1:2, :].copy()                  # accelerometer: z'' = row 1 of A
    Q = np.zeros((5, 5))
    Q[4, 4] = S                           # random walk of r''
    Q[1, 1] = 1e-10                       # small model error on the body velocity
    R = np.array([[0.02**2]])
    return F, H, Q, R


def _simulate(F, H, Q, R, n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(Q + 1e-300 * np.eye(Q.shape[0]))
    x = np.zeros(F.shape[0])
    xs, zs = np.empty((n, F.shape[0])), np.empty((n, H.shape[0]))
    for k in range(n):
        xs[k] = x
        zs[k] = H @ x + rng.normal(scale=np.sqrt(np.diag(R)))
        x = F @ x + L @ rng.normal(size=F.shape[0])
    return xs, zs


def _observable_projector(F, H):
    N = unobservable_subspace(F, H)
    return np.eye(F.shape[0]) - N @ N.T, N.shape[1]


@pytest.mark.parametrize("leak", [(0.0, 0.0, 0.0), (3.0, 4.0, 5.0)])
def test_fast_equals_filterpy_reference(leak):
    """Exact integrators (2 unobservable modes, the project's case) and a leaky, observable model."""
    F, H, Q, R = _augmented_model(leak_rps=leak)
    _, z = _simulate(F, H, Q, R, 3000)
    x0, P0 = np.zeros(5), np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1.0])
    xf_ref, xs_ref = kalman_rts_reference(F, H, Q, R, z, x0, P0)
    xf, xs, info = kalman_rts_fast(F, H, Q, R, z, x0, P0, return_info=True)
    Pobs, n_unobs = _observable_projector(F, H)
    assert n_unobs == info["n_unobservable"] == (2 if leak[0] == 0 else 0)
    assert 1 < info["n_transient"] < 3000
    # r'' (state 4) and the suspension deflection z - r are observable: they must agree to
    # round-off with filterpy everywhere, the start-up included
    for c in (np.eye(5)[4], np.array([1.0, 0, -1.0, 0, 0]), np.array([0, 1.0, 0, -1.0, 0])):
        assert np.allclose(Pobs @ c, c, atol=1e-9)
        for fast, ref in ((xf, xf_ref), (xs, xs_ref)):
            scale = np.ptp(ref @ c)
            assert np.max(np.abs(fast @ c - ref @ c)) / scale < 1e-7


def test_fast_without_exact_start_differs_then_converges():
    """Guard that the test above can fail: a one-sample start-up is wrong early, right later."""
    F, H, Q, R = _augmented_model(leak_rps=(0.0, 0.0, 0.0))
    _, z = _simulate(F, H, Q, R, 3000)
    x0, P0 = np.zeros(5), np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1.0])
    xf_ref, _ = kalman_rts_reference(F, H, Q, R, z, x0, P0)
    xf, _ = kalman_rts_fast(F, H, Q, R, z, x0, P0, transient_steps=1)
    scale = np.ptp(xf_ref[:, 4])
    assert np.max(np.abs(xf[:50, 4] - xf_ref[:50, 4])) / scale > 1e-3
    # the filtered r'' converges: the closed-loop filter forgets its start
    assert np.max(np.abs(xf[-500:, 4] - xf_ref[-500:, 4])) / scale < 1e-6


def test_smoother_improves_on_filter():
    F, H, Q, R = _augmented_model(leak_rps=(0.0, 0.0, 0.0))
    x_true, z = _simulate(F, H, Q, R, 4000, seed=11)
    x0, P0 = np.zeros(5), np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1.0])
    xf, xs = kalman_rts_fast(F, H, Q, R, z, x0, P0)
    sl = slice(500, 3500)
    err_f = np.sqrt(np.mean((xf[sl, 4] - x_true[sl, 4]) ** 2))
    err_s = np.sqrt(np.mean((xs[sl, 4] - x_true[sl, 4]) ** 2))
    assert err_s < 0.8 * err_f


def test_unobservable_integrator_has_no_steady_state():
    """The full model with exact profile integrators has no stabilising Riccati solution."""
    F, H, Q, R = _augmented_model(leak_rps=(0.0, 0.0, 0.0))
    with pytest.raises(SteadyStateError):
        steady_state(F, H, Q, R)
    # ... while its observable part has one
    rm = reduce_model(F, H, Q, R)
    assert rm.n_unobservable == 2 and rm.steady.spectral_radius < 1.0


def test_steady_state_satisfies_riccati():
    F, H, Q, R = _augmented_model(leak_rps=(0.0, 0.0, 0.0))
    rm = reduce_model(F, H, Q, R)
    Fo, Ho, Qo = rm.F, rm.H, rm.Q
    P = rm.steady.P_prior
    P_next = Fo @ (P - P @ Ho.T @ np.linalg.solve(Ho @ P @ Ho.T + R, Ho @ P)) @ Fo.T + Qo
    d = np.sqrt(np.diag(P))
    assert np.max(np.abs(P_next - P) / np.outer(d, d)) < 1e-8


def test_selected_outputs_in_place_equal_full_states():
    """outputs= / filtered=False (the memory-lean path the estimator uses) = the full result."""
    F, H, Q, R = _augmented_model(leak_rps=(0.0, 0.0, 0.0))
    _, z = _simulate(F, H, Q, R, 2000, seed=5)
    x0, P0 = np.zeros(5), np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1.0])
    _, xs_full = kalman_rts_fast(F, H, Q, R, z, x0, P0)
    E = np.eye(5)[[4, 1]]
    xf_sel, xs_sel, info = kalman_rts_fast(F, H, Q, R, z, x0, P0, outputs=E, filtered=False,
                                           return_info=True)
    assert xf_sel is None and xs_sel.shape == (2000, 2)
    assert np.allclose(xs_sel, xs_full @ E.T, rtol=0, atol=1e-12 * np.max(np.abs(xs_full)))
    assert np.allclose(info["x_last"], xs_full[-1], atol=1e-12 * np.max(np.abs(xs_full)))


def _front_bogie_6dof_model(monkeypatch=None):
    """The 6DOF vertical model with a front-bogie accelerometer + gyro, tuned as the estimator
    does for a 13.5 m/s speed class of the conventions test's simulated run (the exact case on
    which scipy 1.17's QZ reordering failed: dt from a 100 Hz time grid, R from the data)."""
    from trackscope.estimation.estimator import jerk_density
    from trackscope.estimation.models import build_model
    from trackscope.estimation.params import load_vehicle
    from trackscope.estimation.statespace import (
        Sensor, build_state_space, discrete_process_noise, discretize)

    mech = build_model(load_vehicle("narrow-gauge-local"), "6dof-vertical")
    ss = build_state_space(mech, "a", [Sensor("acc", "front_bogie", x_m=0.0),
                                       Sensor("rate", "front_bogie")])
    dt_s = float(np.median(np.diff(np.arange(22165) / 100.0)))
    F, _ = discretize(ss, dt_s)
    R = np.diag([1.231240589334222e-05, 1.5020732925219229e-09])
    Q = discrete_process_noise(ss, dt_s, np.full(ss.B_w.shape[1], jerk_density(13.490851409938418)))
    rows = np.arange(mech.ndof, 2 * mech.ndof)
    Q[rows, rows] += 1e-4 * R[0, 0] * dt_s
    return F, ss.H, Q, R


def _riccati_limit(F, H, Q, R, P, steps):
    """Plain Riccati recursion (the time-varying filter's prior covariance) for ``steps`` steps."""
    for _ in range(steps):
        P = F @ (P - P @ H.T @ np.linalg.solve(H @ P @ H.T + R, H @ P)) @ F.T + Q
        P = 0.5 * (P + P.T)
    return P


def _check_front_bogie_steady_state(rm, F, H, Q, R):
    assert rm.n_unobservable > 0 and rm.steady.spectral_radius < 1.0 - 1e-6
    # the steady gain is the limit of the time-varying filter: iterate the Riccati recursion of
    # the observable part from its open-loop-free start (P = Q) far past the closed-loop time
    # constant (radius ~0.977: 3000 steps shrink the start by 1e-30)
    P_lim = _riccati_limit(rm.F, rm.H, rm.Q, R, rm.Q.copy(), 3000)
    K_lim = np.linalg.solve(rm.H @ P_lim @ rm.H.T + R, rm.H @ P_lim).T
    assert np.max(np.abs(rm.steady.K - K_lim)) < 1e-6 * np.max(np.abs(K_lim))


def test_steady_state_of_front_bogie_6dof_model():
    """scipy 1.17: QZ reordering fails on this model ("very ill-conditioned"); the doubling
    fallback must give the stabilising solution, equal to the Riccati recursion's limit."""
    F, H, Q, R = _front_bogie_6dof_model()
    _check_front_bogie_steady_state(reduce_model(F, H, Q, R), F, H, Q, R)


def test_steady_state_without_qz(monkeypatch):
    """The same model and the test model with scipy's QZ solver failing outright: the doubling
    algorithm alone gives the steady state (QZ fails on other round-off on other machines)."""
    def failing_qz(*args, **kwargs):
        raise np.linalg.LinAlgError("simulated QZ failure")

    F6, H6, Q6, R6 = _front_bogie_6dof_model()
    F, H, Q, R = _augmented_model(leak_rps=(0.0, 0.0, 0.0))
    with_qz = reduce_model(F, H, Q, R)
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", failing_qz)
    _check_front_bogie_steady_state(reduce_model(F6, H6, Q6, R6), F6, H6, Q6, R6)
    without_qz = reduce_model(F, H, Q, R)
    assert np.allclose(without_qz.steady.K, with_qz.steady.K, rtol=1e-9, atol=0)
    # and the full model with exact unobservable integrators still has no steady state
    with pytest.raises(SteadyStateError):
        steady_state(F, H, Q, R)
