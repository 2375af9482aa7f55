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
