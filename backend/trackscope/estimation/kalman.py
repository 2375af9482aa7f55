"""Linear Kalman filter and fixed-interval Rauch-Tung-Striebel smoother.

Two implementations of the same estimator are provided:

``kalman_rts_reference``
    The textbook recursion of dissertation Table 3.1 (time update, gain, measurement update) run
    through :class:`filterpy.kalman.KalmanFilter`, followed by :func:`filterpy.kalman.rts_smoother`.
    It stores every covariance (memory ``O(n nx^2)``) and runs a Python loop; it is the reference
    the fast path is tested against.

``kalman_rts_fast``
    The exact time-varying filter over the first samples (until the Kalman gain has converged to its
    steady-state value), then the steady-state gain ``K`` from the discrete algebraic Riccati
    equation (:func:`scipy.linalg.solve_discrete_are`, or the doubling algorithm where QZ fails)
    applied by a compiled LTI recursion; the
    smoother uses the exact time-varying RTS gains over that start-up segment and the constant
    steady-state smoother gain elsewhere.  Memory is ``O(n nx)`` (states only) plus
    ``O(N_transient nx^2)`` for the start-up gains, independent of the run length.

Conventions (both implementations)
----------------------------------
Model ``x[k+1] = F x[k] + w[k]``, ``z[k] = H x[k] + v[k]`` with ``cov(w) = Q``, ``cov(v) = R``.
``x0, P0`` are the *prior* mean and covariance of the first sample (``x_{0|-1}``, ``P_{0|-1}``):
sample 0 is updated with ``z[0]`` before the first prediction.  ``x_filt[k] = x_{k|k}`` and
``x_smooth[k] = x_{k|n-1}``.  The measurement update is the Joseph form (as in filterpy).

The steady-state path needs a stabilising Riccati solution, i.e. every unobservable mode of
``(F, H)`` must be stable.  Augmented track-input models have unobservable integrators (the profile
and its slope); ``kalman_rts_fast`` splits them off first (:func:`reduce_model`).  A
:class:`SteadyStateError` is raised when no stabilising solution exists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.linalg

__all__ = [
    "SteadyStateError",
    "unobservable_subspace",
    "SteadyState",
    "steady_state",
    "ReducedModel",
    "smoothed_covariance",
    "reduce_model",
    "kalman_rts_reference",
    "kalman_rts_fast",
]


#: A closed-loop eigenvalue this close to the unit circle counts as not stabilising (an
#: unobservable pure integrator comes out of the Riccati solver at 1 - 1e-16).
_RADIUS_MARGIN = 1e-9


class SteadyStateError(ValueError):
    """The discrete Riccati equation has no stabilising solution for this model."""


@dataclass(frozen=True)
class SteadyState:
    """Steady-state quantities of a time-invariant Kalman filter / RTS smoother.

    Attributes
    ----------
    P_prior : ndarray (nx, nx)
        Steady prior covariance ``P_{k|k-1}`` (solution of the filter DARE).
    P_post : ndarray (nx, nx)
        Steady posterior covariance ``P_{k|k} = (I - K H) P_prior``.
    K : ndarray (nx, nz)
        Steady Kalman gain.
    C : ndarray (nx, nx)
        Steady RTS smoother gain ``P_post F^T P_prior^{-1}``.
    spectral_radius : float
        Spectral radius of the closed-loop filter matrix ``(I - K H) F`` (< 1 when stabilising).
    """

    P_prior: np.ndarray
    P_post: np.ndarray
    K: np.ndarray
    C: np.ndarray
    spectral_radius: float


def _as_2d_measurements(z: np.ndarray, nz: int) -> np.ndarray:
    z = np.asarray(z, dtype=float)
    if z.ndim == 1:
        z = z[:, None]
    if z.ndim != 2 or z.shape[1] != nz:
        raise ValueError(f"z must have shape (n, {nz}); got {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("z contains NaN or inf; split the record at gaps before filtering")
    return z


def _check_model(F, H, Q, R):
    F = np.asarray(F, dtype=float)
    H = np.asarray(H, dtype=float)
    Q = np.asarray(Q, dtype=float)
    R = np.atleast_2d(np.asarray(R, dtype=float))
    nx = F.shape[0]
    if F.shape != (nx, nx):
        raise ValueError(f"F must be square; got {F.shape}")
    if H.ndim != 2 or H.shape[1] != nx:
        raise ValueError(f"H must have shape (nz, {nx}); got {H.shape}")
    nz = H.shape[0]
    if Q.shape[-2:] != (nx, nx):
        raise ValueError(f"Q must have shape ({nx}, {nx}); got {Q.shape}")
    if R.shape != (nz, nz):
        raise ValueError(f"R must have shape ({nz}, {nz}); got {R.shape}")
    return F, H, Q, R


def steady_state(F, H, Q, R) -> SteadyState:
    """Steady-state filter and smoother gains of a time-invariant model.

    Parameters
    ----------
    F : array_like (nx, nx)
        Discrete state transition matrix.
    H : array_like (nz, nx)
        Measurement matrix.
    Q : array_like (nx, nx)
        Process noise covariance per step.
    R : array_like (nz, nz)
        Measurement noise covariance.

    Returns
    -------
    SteadyState

    Raises
    ------
    SteadyStateError
        If the Riccati equation has no stabilising solution (an unobservable mode of ``(F, H)``
        on or outside the unit circle, e.g. a pure integrator of an unobservable profile state).
    """
    F, H, Q, R = _check_model(F, H, Q, R)
    if Q.ndim != 2:
        raise ValueError("steady_state needs a constant Q")
    nx = F.shape[0]
    if np.max(np.abs(np.linalg.eigvals(F))) < 1.0 - _RADIUS_MARGIN:
        # Stable F (leaky augmented model): Newton from the open-loop stationary covariance
        # (gain 0 is stabilising) converges monotonically and is robust where the QZ-based
        # solve_discrete_are fails on badly scaled augmented models.
        P = scipy.linalg.solve_discrete_lyapunov(F, Q)
        P = _refine_riccati(F, H, Q, R, 0.5 * (P + P.T), iterations=64)
    else:
        P = _solve_dare(F, H, Q, R)
    S = H @ P @ H.T + R
    try:
        K = scipy.linalg.solve(S, H @ P, assume_a="pos").T
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SteadyStateError(f"innovation covariance not positive definite: {exc}") from exc
    IKH = np.eye(nx) - K @ H
    radius = float(np.max(np.abs(np.linalg.eigvals(IKH @ F))))
    if not np.all(np.isfinite(P)) or radius >= 1.0 - _RADIUS_MARGIN:
        raise SteadyStateError(
            f"Riccati solution is not stabilising (closed-loop spectral radius {radius:.6f})"
        )
    P_post = IKH @ P @ IKH.T + K @ R @ K.T
    P_post = 0.5 * (P_post + P_post.T)
    C = _smoother_gain(P_post, F, P)
    return SteadyState(P_prior=P, P_post=P_post, K=K, C=C, spectral_radius=radius)


def _solve_dare(F, H, Q, R) -> np.ndarray:
    """Stabilising solution of the filter DARE: QZ first, the doubling algorithm where QZ fails.

    ``solve_discrete_are`` (QZ with eigenvalue reordering) is accurate on well-conditioned
    models, but on augmented 6DOF models seen from a bogie (states from 1e-19 to 1e-3 in ``Q``,
    several closed-loop eigenvalues near 1) its reordering step can fail outright or return a
    non-stabilising solution, depending on round-off (scipy 1.17: "Reordering of (A, B)
    failed").  The structure-preserving doubling algorithm (:func:`_doubling_dare`) needs no
    eigenvalue reordering; both candidates are Newton-refined and the one with the smaller
    scaled Riccati residual among the stabilising ones is kept.  When neither is stabilising
    the QZ result (or the doubling one if QZ raised) is returned and :func:`steady_state`
    raises :class:`SteadyStateError`.
    """
    try:
        P_qz = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
        P_qz = _refine_riccati(F, H, Q, R, 0.5 * (P_qz + P_qz.T))
        if _is_stabilising(F, H, R, P_qz) and _riccati_residual(F, H, Q, R, P_qz) < 1e-8:
            return P_qz
    except (np.linalg.LinAlgError, ValueError):
        P_qz = None
    candidates = [] if P_qz is None else [P_qz]
    P_sda = _doubling_dare(F, H, Q, R)
    if P_sda is not None:
        refined = _refine_riccati(F, H, Q, R, P_sda)
        candidates += [P_sda, refined]
    stabilising = [P for P in candidates if _is_stabilising(F, H, R, P)]
    if stabilising:
        return min(stabilising, key=lambda P: _riccati_residual(F, H, Q, R, P))
    if candidates:
        return candidates[0]
    raise SteadyStateError("no stabilising Riccati solution: QZ and the doubling algorithm failed")


def _doubling_dare(F, H, Q, R, max_iterations: int = 80, rtol: float = 1e-14) -> np.ndarray | None:
    """Structure-preserving doubling algorithm (Chu, Fan & Lin 2005) for the filter DARE.

    Solves ``P = F P F^T - F P H^T (H P H^T + R)^{-1} H P F^T + Q`` as the control-form DARE
    ``X = A^T X (I + G X)^{-1} A + Q`` with ``A = F^T``, ``G = H^T R^{-1} H``.  Iteration ``k``
    equals the Riccati recursion after ``2^k`` steps, so it converges quadratically (error
    ``~ rho^(2^k)`` for the closed-loop spectral radius ``rho``): a radius of ``1 - 1e-9`` needs
    about 35 iterations.  Returns ``None`` when it breaks down (singular ``I + G X``, overflow).
    """
    nx = F.shape[0]
    eye = np.eye(nx)
    A = F.T.copy()
    G = H.T @ scipy.linalg.solve(R, H, assume_a="pos")
    G = 0.5 * (G + G.T)
    X = 0.5 * (Q + Q.T)
    for _ in range(max_iterations):
        try:
            W = eye + G @ X
            WA = scipy.linalg.solve(W, A)
            WG = scipy.linalg.solve(W, G)
        except (np.linalg.LinAlgError, ValueError):
            return None
        X_new = X + A.T @ X @ WA
        G = G + A @ WG @ A.T
        A = A @ WA
        X_new = 0.5 * (X_new + X_new.T)
        G = 0.5 * (G + G.T)
        if not (np.all(np.isfinite(X_new)) and np.all(np.isfinite(A))):
            return None
        change = np.max(np.abs(X_new - X)) / max(np.max(np.abs(X_new)), 1e-300)
        X = X_new
        if change < rtol:
            break
    return X


def _is_stabilising(F, H, R, P) -> bool:
    """``(I - K H) F`` of the gain from ``P`` has spectral radius below ``1 - _RADIUS_MARGIN``."""
    if not np.all(np.isfinite(P)):
        return False
    try:
        K = scipy.linalg.solve(H @ P @ H.T + R, H @ P, assume_a="pos").T
    except (np.linalg.LinAlgError, ValueError):
        return False
    A = (np.eye(F.shape[0]) - K @ H) @ F
    return bool(np.max(np.abs(np.linalg.eigvals(A))) < 1.0 - _RADIUS_MARGIN)


def _riccati_residual(F, H, Q, R, P) -> float:
    """Largest Riccati residual scaled by the state standard deviations (unit-free)."""
    S = H @ P @ H.T + R
    P_next = F @ (P - P @ H.T @ scipy.linalg.solve(S, H @ P, assume_a="pos")) @ F.T + Q
    d = np.sqrt(np.maximum(np.diag(P), 1e-300))
    return float(np.max(np.abs(P_next - P) / np.outer(d, d)))


def unobservable_subspace(F, H, *, rtol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of the unobservable subspace of ``(F, H)``.

    The largest ``F``-invariant subspace inside ``ker H``, found by the invariant-subspace
    recursion ``N <- {x in N : (F - I) x in N}`` on a diagonally balanced copy of ``F - I``
    (``F`` of a 100 Hz model is close to ``I``; ``F - I`` carries the dynamics and has the same
    invariant subspaces).  Stable without forming powers of ``F``.

    Parameters
    ----------
    F : array_like (nx, nx)
    H : array_like (nz, nx)
    rtol : float
        Singular values below ``rtol`` times the matrix norm count as zero.

    Returns
    -------
    ndarray (nx, nu)
        Orthonormal columns (``nu = 0`` when the pair is observable).
    """
    F = np.asarray(F, dtype=float)
    H = np.asarray(H, dtype=float)
    nx = F.shape[0]
    G = F - np.eye(nx)
    # balance for the rank decisions; the result is mapped back and re-orthonormalised
    _, (scale, _) = scipy.linalg.matrix_balance(G, permute=False, separate=True)
    Gb = G * scale[None, :] / scale[:, None]
    Hb = H * scale[None, :]
    Hn = Hb / np.maximum(np.linalg.norm(Hb, axis=1, keepdims=True), 1e-300)
    V = scipy.linalg.null_space(Hn, rcond=rtol)
    g_norm = np.linalg.norm(Gb, 2)
    for _ in range(nx):
        if V.shape[1] == 0:
            break
        M = Gb @ V
        M = M - V @ (V.T @ M)
        if np.linalg.norm(M, 2) <= rtol * g_norm:
            break
        u, sv, vt = np.linalg.svd(M, full_matrices=True)
        keep = np.sum(sv > rtol * g_norm)
        V = V @ vt[keep:].T
    if V.shape[1] == 0:
        return np.zeros((nx, 0))
    N = V * scale[:, None]  # back to original coordinates
    q, _ = np.linalg.qr(N)
    return q


def _refine_riccati(F, H, Q, R, P, iterations: int = 4) -> np.ndarray:
    """Newton (Hewer) refinement of a DARE solution.

    Augmented track models mix states of very different size (profile variance ~1e4 m^2 in a leaky
    model, body angles ~1e-8 rad^2), which costs ``solve_discrete_are`` several digits.  Each Newton
    step solves the Stein equation ``P = A P A^T + Q + L R L^T`` of the closed loop
    ``A = F - L H`` with the predictor gain ``L = F P H^T (H P H^T + R)^{-1}``; it converges
    quadratically from a stabilising start.
    """
    for _ in range(iterations):
        try:
            S = H @ P @ H.T + R
            L = scipy.linalg.solve(S, H @ P @ F.T, assume_a="pos").T
            A = F - L @ H
            if not np.all(np.isfinite(A)) or np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
                break
            P_new = scipy.linalg.solve_discrete_lyapunov(A, Q + L @ R @ L.T)
        except (np.linalg.LinAlgError, ValueError):
            break  # keep the last stabilising iterate; steady_state() checks it
        if not np.all(np.isfinite(P_new)):
            break
        P_new = 0.5 * (P_new + P_new.T)
        change = np.max(np.abs(P_new - P)) / max(np.max(np.abs(P_new)), 1e-300)
        P = P_new
        if change < 1e-14:
            break
    return P


def smoothed_covariance(steady: SteadyState) -> np.ndarray:
    """Steady-state covariance of the RTS-smoothed estimate (interior of a long record).

    Solves ``P_s = P_post + C (P_s - P_prior) C^T`` (a Stein equation).

    Parameters
    ----------
    steady : SteadyState

    Returns
    -------
    ndarray (nx, nx)
    """
    C = steady.C
    rhs = steady.P_post - C @ steady.P_prior @ C.T
    Ps = scipy.linalg.solve_discrete_lyapunov(C, 0.5 * (rhs + rhs.T))
    return 0.5 * (Ps + Ps.T)


def _smoother_gain(P_post: np.ndarray, F: np.ndarray, P_prior_next: np.ndarray) -> np.ndarray:
    """RTS gain ``P_post F^T P_prior_next^{-1}`` via a symmetric solve (no explicit inverse)."""
    try:
        return scipy.linalg.solve(P_prior_next, F @ P_post, assume_a="pos").T
    except (np.linalg.LinAlgError, ValueError):
        return scipy.linalg.solve(P_prior_next, F @ P_post).T


def kalman_rts_reference(F, H, Q, R, z, x0, P0) -> tuple[np.ndarray, np.ndarray]:
    """Kalman filter + fixed-interval RTS smoother with filterpy (reference implementation).

    Parameters
    ----------
    F : array_like (nx, nx)
        Discrete state transition matrix.
    H : array_like (nz, nx)
        Measurement matrix.
    Q : array_like (nx, nx) or (n, nx, nx)
        Process noise covariance of the step ``k -> k+1`` (constant, or one per sample).
    R : array_like (nz, nz)
        Measurement noise covariance.
    z : array_like (n, nz) or (n,)
        Measurements, finite.
    x0 : array_like (nx,)
        Prior mean of sample 0.
    P0 : array_like (nx, nx)
        Prior covariance of sample 0.

    Returns
    -------
    x_filt : ndarray (n, nx)
        Filtered states ``x_{k|k}``.
    x_smooth : ndarray (n, nx)
        RTS-smoothed states ``x_{k|n-1}``.

    Notes
    -----
    Memory is ``O(n nx^2)`` (filterpy's smoother needs every covariance); use it on short records.
    """
    F, H, Q, R = _check_model(F, H, Q, R)
    nx, nz = F.shape[0], H.shape[0]
    z = _as_2d_measurements(z, nz)
    n = z.shape[0]
    Qs = Q if Q.ndim == 3 else np.broadcast_to(Q, (n, nx, nx))
    if Qs.shape[0] != n:
        raise ValueError("a per-sample Q must have one matrix per sample")

    # imported here: filterpy (with scipy.stats) costs 0.6 s at start, and only this reference uses it
    from filterpy.kalman import KalmanFilter, rts_smoother

    kf = KalmanFilter(dim_x=nx, dim_z=nz)
    kf.F = F.copy()
    kf.H = H.copy()
    kf.R = R.copy()
    kf.x = np.asarray(x0, dtype=float).reshape(nx, 1).copy()
    kf.P = np.asarray(P0, dtype=float).copy()
    xs = np.empty((n, nx))
    Ps = np.empty((n, nx, nx))
    for k in range(n):
        if k > 0:
            kf.predict(Q=Qs[k - 1])
        kf.update(z[k].reshape(nz, 1))
        xs[k] = kf.x[:, 0]
        Ps[k] = kf.P
    Fs = np.broadcast_to(F, (n, nx, nx))
    x_smooth, _, _, _ = rts_smoother(xs, Ps, Fs, Qs)
    return xs, np.asarray(x_smooth)


# --------------------------------------------------------------------------------------------
# compiled recursions
# --------------------------------------------------------------------------------------------
@numba.njit(cache=True, fastmath=False, nogil=True)
def _forward_lti(Af, K, z, x_prev, out, start):  # pragma: no cover - compiled
    # out[k] = Af out[k-1] + K z[k]  for k = start ... n-1 (x_prev = out[start-1])
    nx = Af.shape[0]
    nz = K.shape[1]
    x = x_prev.copy()
    y = np.empty(nx)
    for k in range(start, z.shape[0]):
        for i in range(nx):
            acc = 0.0
            for j in range(nx):
                acc += Af[i, j] * x[j]
            for j in range(nz):
                acc += K[i, j] * z[k, j]
            y[i] = acc
        for i in range(nx):
            x[i] = y[i]
            out[k, i] = y[i]


@numba.njit(cache=True, fastmath=False, nogil=True)
def _backward_lti(B, C, xf, xs_next, out, stop, lo):  # pragma: no cover - compiled
    # out[k] = B xf[k] + C out[k+1]  for k = stop-1 ... lo (out[stop] already set)
    nx = B.shape[0]
    x = xs_next.copy()
    y = np.empty(nx)
    for k in range(stop - 1, lo - 1, -1):
        for i in range(nx):
            acc = 0.0
            for j in range(nx):
                acc += B[i, j] * xf[k, j] + C[i, j] * x[j]
            y[i] = acc
        for i in range(nx):
            x[i] = y[i]
            out[k, i] = y[i]


def _map_rows(X, V):
    """``X @ V.T`` for a tall ``X`` (n, no) and a small ``V`` (m, no).

    einsum's own loops rather than BLAS: threaded BLAS does badly on this tall-skinny product on a
    loaded machine (measured: 0.17 s vs 0.08 s for an hour at 100 Hz), and einsum is as fast as
    a compiled loop without a third kernel to compile and load at start-up.
    """
    return np.einsum("kj,ij->ki", X, V)


@dataclass(frozen=True)
class ReducedModel:
    """Observable part of a model, for the fast path.

    ``x_o = V^T x`` with ``V`` an orthonormal basis of the orthogonal complement of the
    unobservable subspace.  Because that subspace is ``F``-invariant and lies in ``ker H``, the
    observable coordinates evolve on their own: ``x_o[k+1] = F_o x_o[k] + V^T w``, ``z = H_o x_o``.
    Their Kalman estimate is therefore *identical* to the corresponding projection of the full
    filter's estimate, whatever happens in the unobservable directions.
    """

    V: np.ndarray            # (nx, no)
    F: np.ndarray            # (no, no)
    H: np.ndarray            # (nz, no)
    Q: np.ndarray            # (no, no)
    R: np.ndarray            # (nz, nz)
    steady: SteadyState
    n_unobservable: int


def reduce_model(F, H, Q, R, *, rtol: float = 1e-9) -> ReducedModel:
    """Split off the unobservable subspace and solve the steady state of the observable part.

    Parameters
    ----------
    F, H, Q, R : array_like
        Discrete model as in :func:`kalman_rts_reference` (constant ``Q``).
    rtol : float
        Rank tolerance of :func:`unobservable_subspace`.

    Returns
    -------
    ReducedModel
    """
    F, H, Q, R = _check_model(F, H, Q, R)
    nx = F.shape[0]
    last_exc = None
    # A direction that is observable only through a weak coupling (e.g. the rear bogie's input
    # seen from a front-bogie sensor through the car body) can leave a closed-loop eigenvalue at
    # 1 within round-off; such directions are treated as unobservable by retrying with a coarser
    # rank tolerance.
    for tol in (rtol, 1e-7, 1e-5, 1e-3):
        if tol < rtol:
            continue
        N = unobservable_subspace(F, H, rtol=tol)
        V = np.eye(nx) if N.shape[1] == 0 else scipy.linalg.null_space(N.T)
        Fo = V.T @ F @ V
        Ho = H @ V
        Qo = V.T @ Q @ V
        Qo = 0.5 * (Qo + Qo.T)
        try:
            ss = steady_state(Fo, Ho, Qo, R)
        except SteadyStateError as exc:
            last_exc = exc
            continue
        return ReducedModel(V=V, F=Fo, H=Ho, Q=Qo, R=R, steady=ss, n_unobservable=N.shape[1])
    raise last_exc


def kalman_rts_fast(
    F,
    H,
    Q,
    R,
    z,
    x0,
    P0,
    *,
    transient_steps: int = 20000,
    gain_rtol: float = 1e-9,
    reduced: ReducedModel | None = None,
    return_info: bool = False,
    outputs=None,
    filtered: bool = True,
):
    """Kalman filter + RTS smoother: exact start-up, then steady-state gains (fast path).

    Parameters
    ----------
    F, H, Q, R, z, x0, P0
        As :func:`kalman_rts_reference`; ``Q`` must be constant ``(nx, nx)``.
    transient_steps : int, optional
        Largest number of start-up samples run with the exact time-varying filter. The switch to
        the steady gain happens earlier, as soon as the time-varying gain agrees with the steady
        gain to ``gain_rtol`` (relative, max-norm).  Memory for the start-up is
        ``transient_steps * no^2`` floats at most.
    gain_rtol : float, optional
        Relative gain agreement at which the recursion switches to the steady-state gain.
    reduced : ReducedModel, optional
        Precomputed :func:`reduce_model` of the same ``F, H, Q, R`` (saves the Riccati solve when
        several records share a model).
    return_info : bool, optional
        Also return a dict with ``n_transient``, ``gain_mismatch`` (relative gain difference at the
        switch), ``spectral_radius`` and ``n_unobservable``.
    outputs : array_like (m, nx), optional
        Return ``x @ outputs.T`` (m functionals, e.g. selected states) instead of the full state:
        saves memory on long records.
    filtered : bool, optional
        ``False``: do not return the filtered estimate (``x_filt`` is ``None``); the smoother then
        runs in place, so one ``(n, no)`` array is the only per-sample storage.

    Returns
    -------
    x_filt : ndarray (n, nx) or (n, m), or None
    x_smooth : ndarray (n, nx) or (n, m)
        Estimates projected on the observable subspace: ``c @ x`` equals the reference filter's
        ``c @ x`` for every observable functional ``c`` (``c`` orthogonal to the unobservable
        subspace, e.g. the profile's second derivative in Approach (a)).  The unobservable
        components (the absolute profile level and slope, which no acceleration/rate measurement
        determines) are returned as zero.
    info : dict, only when ``return_info``

    Raises
    ------
    SteadyStateError
        If the observable part has no stabilising steady-state solution.

    Notes
    -----
    The unobservable subspace is split off first (:func:`reduce_model`): a pure integrator of an
    unobservable profile state has no stabilising Riccati solution, and removing it changes no
    observable estimate.  After the start-up segment the filter recursion is the LTI system
    ``x_{k|k} = (I - K H) F x_{k-1|k-1} + K z_k`` and the smoother is
    ``x_{k|n} = (I - C F) x_{k|k} + C x_{k+1|n}``; both run as compiled loops (numba).
    """
    F, H, Q, R = _check_model(F, H, Q, R)
    if Q.ndim != 2:
        raise ValueError("kalman_rts_fast needs a constant Q (split the record by speed class)")
    nz = H.shape[0]
    z = _as_2d_measurements(z, nz)
    rm = reduced if reduced is not None else reduce_model(F, H, Q, R)
    V = rm.V
    xo0 = V.T @ np.asarray(x0, dtype=float)
    Po0 = V.T @ np.asarray(P0, dtype=float) @ V
    xf_o, xs_o, info = _fast_observable(
        rm.F, rm.H, rm.Q, rm.R, z, xo0, 0.5 * (Po0 + Po0.T), rm.steady, transient_steps, gain_rtol,
        in_place=not filtered,
    )
    # outputs: rows of the full state to return (e.g. the r'' states), mapped through V
    Vout = np.ascontiguousarray(V if outputs is None else np.asarray(outputs, dtype=float) @ V)
    x_filt = _map_rows(xf_o, Vout) if filtered else None
    x_smooth = _map_rows(xs_o, Vout)
    if return_info:
        info["n_unobservable"] = rm.n_unobservable
        info["x_last"] = V @ xs_o[-1]  # full smoothed (= filtered) state of the last sample
        return x_filt, x_smooth, info
    return x_filt, x_smooth


def _flush_tiny(M: np.ndarray) -> np.ndarray:
    """Zero entries below 1e-200 of the matrix's largest: they are round-off, and as subnormal
    numbers (stiff models produce some in expm) they slow every multiplication ~100x."""
    M = np.ascontiguousarray(M, dtype=float).copy()
    M[np.abs(M) < 1e-200 * max(np.max(np.abs(M)), 1e-300)] = 0.0
    return M


def _fast_observable(F, H, Q, R, z, x0, P0, ss, transient_steps, gain_rtol, in_place=False):
    nx = F.shape[0]
    n = z.shape[0]
    I = np.eye(nx)

    # --- exact time-varying start-up; keep the RTS gains of that segment only ----------------
    cap = max(1, min(int(transient_steps), n))
    C_tv = np.empty((cap, nx, nx))
    x_filt = np.empty((n, nx))
    x = np.asarray(x0, dtype=float).copy()
    P = np.asarray(P0, dtype=float).copy()
    K_ss_norm = np.max(np.abs(ss.K))
    n_tv = cap
    mismatch = np.nan
    Kk = None
    for k in range(cap):
        if k > 0:
            x = F @ x
            P_prior = F @ P @ F.T + Q
            # RTS gain of step k-1 uses P_post[k-1] and P_prior[k]
            C_tv[k - 1] = _smoother_gain(P, F, P_prior)
            P = P_prior
        S = H @ P @ H.T + R
        Kk = scipy.linalg.solve(S, H @ P, assume_a="pos").T
        x = x + Kk @ (z[k] - H @ x)
        IKH = I - Kk @ H
        P = IKH @ P @ IKH.T + Kk @ R @ Kk.T
        P = 0.5 * (P + P.T)
        x_filt[k] = x
        mismatch = float(np.max(np.abs(Kk - ss.K)) / K_ss_norm)
        if mismatch <= gain_rtol:
            n_tv = k + 1
            break
    # gain of the step from the last time-varying sample to the first steady one
    if n_tv < n:
        P_prior = F @ P @ F.T + Q
        C_tv[n_tv - 1] = _smoother_gain(P, F, P_prior)

    # --- steady-state filter --------------------------------------------------------------------
    if n_tv < n:
        Af = _flush_tiny((I - ss.K @ H) @ F)
        _forward_lti(Af, _flush_tiny(ss.K), z, x_filt[n_tv - 1].copy(), x_filt, n_tv)

    # --- smoother: steady part backwards from the end, then the time-varying start -----------
    # the backward recursion at k reads x_filt[k] and x_smooth[k + 1] only, so it may overwrite
    # the filtered states (in_place: one (n, nx) array instead of two)
    x_smooth = x_filt if in_place else np.empty_like(x_filt)
    x_smooth[n - 1] = x_filt[n - 1]
    if n - 1 > n_tv:
        # samples n-2 ... n_tv use the constant smoother gain
        B = _flush_tiny(I - ss.C @ F)
        _backward_lti(B, _flush_tiny(ss.C), x_filt, x_smooth[n - 1].copy(), x_smooth,
                      n - 1, n_tv)
    # start-up samples n_tv-1 ... 0 use the exact time-varying smoother gains
    for k in range(min(n_tv, n - 1) - 1, -1, -1):
        Ck = C_tv[k]
        xf_k = x_filt[k].copy()
        x_smooth[k] = xf_k + Ck @ (x_smooth[k + 1] - F @ xf_k)
    info = {
        "n_transient": int(n_tv),
        "gain_mismatch": mismatch,
        "spectral_radius": ss.spectral_radius,
    }
    return x_filt, x_smooth, info
