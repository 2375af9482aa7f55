"""Observability of the vehicle state-space formulations (dissertation section 2.2).

* :func:`observability_rank` -- rank of ``O = [H; HA; ...; HA^(N-1)]`` (eq. 2.3).
* :func:`observable_states` -- per-state observability. Section 2.2.3's criterion: state ``i`` is
  observable iff deleting column ``i`` of ``O`` lowers the rank. This is the same as ``e_i`` lying
  in the row space of ``O`` (deleting a coordinate is a linear map of the row space whose kernel is
  ``span(e_i) & rowspace(O)``); both criteria are implemented and tested against each other.
* :func:`minimal_sensor_sets` -- the inclusion-minimal sets of car-body / bogie accelerometers and
  gyros that make every ``r''`` state observable.

Three numerical methods:

``"exact"`` (default)
    The models are rebuilt with :class:`fractions.Fraction` entries (parameters read from their
    decimal form) and the row space of ``O`` is grown exactly as the smallest subspace that contains
    the rows of ``H`` and is invariant under ``v -> v A`` (a Krylov iteration in reduced row echelon
    form). No tolerance: the answer is the rank for exactly these parameter values.
``"svd"``
    Floating point: states scaled by :func:`scipy.linalg.matrix_balance`, time scaled by the
    largest eigenvalue modulus of ``A`` (neither changes the rank or the per-state answers), then
    an orthonormal basis of the row space of ``O`` is grown by an orthogonal Krylov iteration whose
    rank decisions keep singular values above ``rtol * 1`` (:data:`DEFAULT_RTOL` = 1e-8, the rows
    of ``H`` normalised). Per state: ``e_i`` is in the row space when its distance from it,
    ``sqrt(1 - |Q[:, i]|^2)``, is below 1e-6. Measured against ``"exact"`` on every sensor subset
    of 4dof-vertical, 6dof-lateral and 7dof, all formulations, two presets (1640 cases): the
    per-state answers agree in every case, the rank in all but 17 (7DOF with a single corner
    accelerometer, where nearly equal bogie modes make the rank numerically ambiguous).
``"matrix"``
    The literal eq. 2.3 matrix (balanced, block-normalised) and an SVD rank. Kept for comparison:
    the powers ``A^k`` spread the singular values over more decades than float64 holds; on the
    1640 cases above it misjudged 303 (rtol 1e-12).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations
from typing import Iterable, Sequence

import numpy as np
import scipy.linalg

from trackscope.estimation.models import MODEL_NAMES, MechanicalModel, build_model, to_exact
from trackscope.estimation.statespace import Sensor, StateSpace, build_state_space

METHODS = ("exact", "svd", "matrix")
#: Relative singular-value tolerance of the floating-point methods (on the balanced, time-scaled model).
DEFAULT_RTOL = 1e-8
#: Tolerance on ``sqrt(1 - |Q[:, i]|^2)`` (distance of ``e_i`` from the row space) for per-state answers.
_COLUMN_RTOL = 1e-6


# ---------------------------------------------------------------------------------------- exact
class _RowSpace:
    """Exact reduced-row-echelon basis of a growing row space."""

    def __init__(self, ncols: int):
        self.ncols = ncols
        self.rows: list[list[Fraction]] = []
        self.pivots: list[int] = []

    def reduce(self, v: Sequence[Fraction]) -> list[Fraction]:
        v = list(v)
        for row, piv in zip(self.rows, self.pivots):
            f = v[piv]
            if f:
                v = [a - f * b for a, b in zip(v, row)]
        return v

    def add(self, v: Sequence[Fraction]) -> list[Fraction] | None:
        """Add ``v``; returns the new (normalised) basis row or ``None`` if ``v`` was dependent."""
        v = self.reduce(v)
        piv = next((j for j, a in enumerate(v) if a), None)
        if piv is None:
            return None
        lead = v[piv]
        v = [a / lead for a in v]
        for k, row in enumerate(self.rows):  # keep the basis reduced
            f = row[piv]
            if f:
                self.rows[k] = [a - f * b for a, b in zip(row, v)]
        self.rows.append(v)
        self.pivots.append(piv)
        return v

    @property
    def rank(self) -> int:
        return len(self.rows)


def _exact_row_space(A: np.ndarray, H: np.ndarray) -> _RowSpace:
    N = A.shape[0]
    # every entry a Fraction: Python ints would turn into floats on division
    A_cols = [[Fraction(A[i, j]) for i in range(N)] for j in range(N)]  # column j of A
    space = _RowSpace(N)
    frontier = [[Fraction(a) for a in h] for h in H]
    while frontier and space.rank < N:
        nxt = []
        for v in frontier:
            w = space.add(v)
            if w is not None:
                nxt.append(w)
        # v A for every new basis vector keeps the space A-invariant
        frontier = [[sum((a * b for a, b in zip(w, col) if a and b), Fraction(0)) for col in A_cols] for w in nxt]
    return space


def _exact_rank_without_column(space: _RowSpace, i: int) -> int:
    sub = _RowSpace(space.ncols - 1)
    for row in space.rows:
        sub.add(row[:i] + row[i + 1:])
    return sub.rank


# ---------------------------------------------------------------------------------------- float
def observability_matrix(A: np.ndarray, H: np.ndarray, *, scaled: bool = False) -> np.ndarray:
    """``O = [H; H A; ...; H A^(N-1)]`` (eq. 2.3), shape (m N, N).

    With ``scaled=True`` the states are balanced (``A -> T^-1 A T``, ``H -> H T`` with diagonal
    ``T``), time is scaled by the largest eigenvalue modulus and every block is normalised: the
    rank and the per-column answers are unchanged, the conditioning is far better.
    """
    A = np.asarray(A, dtype=float)
    H = np.atleast_2d(np.asarray(H, dtype=float))
    N = A.shape[0]
    if H.size == 0:
        return np.zeros((0, N))
    if scaled:
        A, (s, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
        H = H * s[np.newaxis, :]
        rho = np.abs(np.linalg.eigvals(A)).max()
        if rho > 0:
            A = A / rho
    blocks, blk = [], H
    for _ in range(N):
        if scaled:
            nrm = np.linalg.norm(blk)
            blk = blk / nrm if nrm > 0 else blk
        blocks.append(blk)
        blk = blk @ A
    return np.vstack(blocks)


def _balanced(A: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal state scaling + time scaling: ``||A|| ~ 1``; rank and per-state answers unchanged."""
    A = np.asarray(A, dtype=float)
    H = np.atleast_2d(np.asarray(H, dtype=float))
    A, (s, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    H = H * s[np.newaxis, :]
    rho = max(np.abs(np.linalg.eigvals(A)).max(), np.linalg.norm(A, 2) * 1e-3)
    if rho > 0:
        A = A / rho
    norms = np.linalg.norm(H, axis=1)
    H = H[norms > 0] / norms[norms > 0, np.newaxis]
    return A, H


def _staircase_basis(A: np.ndarray, H: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis (rows) of the row space of O by an orthogonal Krylov iteration.

    Each step takes the candidates ``W A`` of the directions ``W`` found last, removes their
    component in the current basis (twice, for orthogonality) and keeps the singular directions
    of the remainder above ``rtol``. Unlike the powers ``H A^k`` of eq. 2.3 this never mixes
    magnitudes that differ by ``rho^k``. (An orthogonal-similarity staircase was tried too; on
    these models it overestimated ranks more often than this iteration.)
    """
    N = A.shape[0]
    Q = np.zeros((0, N))
    W = H
    while W.shape[0] and Q.shape[0] < N:
        for _ in range(2):
            W = W - (W @ Q.T) @ Q
        _, sv, Vt = np.linalg.svd(W, full_matrices=False)
        keep = sv > rtol
        if not np.any(keep):
            break
        new = Vt[keep]
        Q = np.vstack([Q, new])
        W = new @ A
    return Q


def _svd_rank(O: np.ndarray, rtol: float) -> int:
    if O.size == 0:
        return 0
    s = np.linalg.svd(O, compute_uv=False)
    return int(np.sum(s > rtol * s[0])) if s[0] > 0 else 0


# ---------------------------------------------------------------------------------------- API
def _exact_state_space(ss: StateSpace) -> StateSpace:
    if ss.A.dtype == object:
        return ss
    exact_model = _exact_model(ss.model)
    return build_state_space(exact_model, ss.formulation, ss.sensors, b_measurement=ss.b_measurement or "states")


def _exact_model(m: MechanicalModel) -> MechanicalModel:
    """The model in exact arithmetic: rebuilt from its parameters, or (hand-made models) with every
    matrix entry read exactly from its decimal form."""
    if m.M.dtype == object:
        return m
    if m.params is not None and m.name in MODEL_NAMES:
        return build_model(m.params, m.name, exact=True)
    conv = np.vectorize(to_exact, otypes=[object])
    return dataclasses.replace(m, M=conv(m.M), C=conv(m.C), K=conv(m.K), K_in=conv(m.K_in), C_in=conv(m.C_in))


@dataclass(frozen=True)
class ObservabilityResult:
    """Observability of one formulation with one sensor set.

    Attributes
    ----------
    rank : int
        Rank of the observability matrix.
    n_states : int
    observable : tuple of bool
        Per state (``state_names`` order): observable by column exclusion (section 2.2.3).
    state_names, meas_names : tuple of str
    formulation, model_name : str
    method : str
    """

    rank: int
    n_states: int
    observable: tuple[bool, ...]
    state_names: tuple[str, ...]
    meas_names: tuple[str, ...]
    formulation: str
    model_name: str
    method: str

    @property
    def fully_observable(self) -> bool:
        return self.rank == self.n_states

    @property
    def observable_states(self) -> tuple[str, ...]:
        return tuple(n for n, o in zip(self.state_names, self.observable) if o)

    def to_dict(self) -> dict:
        return {
            "model": self.model_name, "formulation": self.formulation, "method": self.method,
            "measurements": list(self.meas_names), "rank": self.rank, "n_states": self.n_states,
            "observable_states": list(self.observable_states),
        }


def analyze(ss: StateSpace, *, method: str = "exact", criterion: str = "column_exclusion",
            rtol: float = DEFAULT_RTOL) -> ObservabilityResult:
    """Rank and per-state observability of a state-space model.

    Parameters
    ----------
    ss : StateSpace
        From :func:`trackscope.estimation.statespace.build_state_space`.
    method : str
        ``"exact"`` or ``"svd"`` (module docstring).
    criterion : str
        ``"column_exclusion"`` (section 2.2.3) or ``"row_space"`` (``e_i`` in the row space of O).
    rtol : float
        Relative singular-value tolerance of ``"svd"``.

    Returns
    -------
    ObservabilityResult
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    if criterion not in ("column_exclusion", "row_space"):
        raise ValueError("criterion must be 'column_exclusion' or 'row_space'")
    N = ss.n_states
    if method == "exact":
        ess = _exact_state_space(ss)
        space = _exact_row_space(ess.A, ess.H)
        rank = space.rank
        if criterion == "column_exclusion":
            obs = tuple(_exact_rank_without_column(space, i) < rank for i in range(N))
        else:
            unit_rows = {piv for row, piv in zip(space.rows, space.pivots)
                         if all(a == 0 for j, a in enumerate(row) if j != piv)}
            obs = tuple(i in unit_rows for i in range(N))
    elif method == "svd":
        A, H = _balanced(ss.A, ss.H)
        Q = _staircase_basis(A, H, rtol)
        rank = Q.shape[0]
        if criterion == "column_exclusion":
            # Q has orthonormal rows: deleting column i leaves singular values 1 and sqrt(1 - |Q[:, i]|^2)
            obs = tuple(_svd_rank(np.delete(Q, i, axis=1), _COLUMN_RTOL) < rank for i in range(N))
        else:
            # distance of e_i from the row space
            obs = tuple(bool(np.sqrt(max(0.0, 1 - np.sum(Q[:, i] ** 2))) < _COLUMN_RTOL) for i in range(N))
    else:  # "matrix": the literal eq. 2.3 matrix; ill-conditioned, for comparison only
        O = observability_matrix(ss.A, ss.H, scaled=True)
        rank = _svd_rank(O, rtol)
        if criterion == "column_exclusion":
            obs = tuple(_svd_rank(np.delete(O, i, axis=1), rtol) < rank for i in range(N))
        else:
            if O.size:
                _, _, Vt = np.linalg.svd(O, full_matrices=False)  # V[:rank] only: no (rows x rows) U
                V = Vt[:rank].T
                obs = tuple(bool(np.linalg.norm(V[i]) > 1 - _COLUMN_RTOL) for i in range(N))
            else:
                obs = (False,) * N
    return ObservabilityResult(rank=rank, n_states=N, observable=obs, state_names=ss.state_names,
                               meas_names=ss.meas_names, formulation=ss.formulation,
                               model_name=ss.model.name, method=method)


def observability_rank(ss: StateSpace, *, method: str = "exact", rtol: float = DEFAULT_RTOL) -> int:
    """Rank of the observability matrix of ``ss`` (see :func:`analyze`)."""
    if method == "exact":
        ess = _exact_state_space(ss)
        return _exact_row_space(ess.A, ess.H).rank
    if method == "svd":
        return _staircase_basis(*_balanced(ss.A, ss.H), rtol).shape[0]
    return _svd_rank(observability_matrix(ss.A, ss.H, scaled=True), rtol)


def observable_states(ss: StateSpace, **kwargs) -> tuple[str, ...]:
    """Names of the observable states of ``ss`` (see :func:`analyze`)."""
    return analyze(ss, **kwargs).observable_states


def candidate_sensors(model: MechanicalModel) -> tuple[Sensor, ...]:
    """Every accelerometer and gyro the model can describe, each at its body's centre.

    One ``acc`` per body, one ``rate`` per body with a rotation DOF (7DOF car body: pitch and roll).
    """
    out = []
    for body, idx in model.body_index.items():
        out.append(Sensor("acc", body))
        if "rotation" in idx:
            out.append(Sensor("rate", body, axis="pitch" if "roll" in idx else None))
        if "roll" in idx:
            out.append(Sensor("rate", body, axis="roll"))
    return tuple(out)


def profile_target(ss: StateSpace, order: int = 2) -> tuple[int, ...]:
    """State indices of the profile derivative of ``order`` (2: ``r''``)."""
    return tuple(int(i) for i in ss.input_state_indices(order))


def minimal_sensor_sets(model: MechanicalModel, formulation: str = "a", *, order: int = 2,
                        candidates: Iterable[Sensor] | None = None, method: str = "exact",
                        max_size: int | None = None) -> list[tuple[Sensor, ...]]:
    """Inclusion-minimal sensor sets that make every profile derivative of ``order`` observable.

    Observability only grows when sensors are added, so subsets are tried by increasing size and
    every superset of a set already found is skipped.

    Parameters
    ----------
    model : MechanicalModel
    formulation : str
        ``"a"`` or ``"b"`` for ``order=2``; any formulation holding that derivative otherwise.
    order : int
        0: ``r``, 1: ``r'``, 2: ``r''``.
    candidates : iterable of Sensor, optional
        Default :func:`candidate_sensors`.
    method : str
        ``"exact"`` or ``"svd"``.
    max_size : int, optional
        Largest set size tried.

    Returns
    -------
    list of tuple of Sensor
        Sorted by size, then by candidate order.
    """
    cands = tuple(candidates) if candidates is not None else candidate_sensors(model)
    if method == "exact":
        model = _exact_model(model)
    found: list[tuple[int, ...]] = []
    limit = len(cands) if max_size is None else min(max_size, len(cands))
    for size in range(1, limit + 1):
        for combo in combinations(range(len(cands)), size):
            if any(set(f) <= set(combo) for f in found):
                continue
            ss = build_state_space(model, formulation, [cands[i] for i in combo])
            target = profile_target(ss, order)
            res = analyze(ss, method=method)
            if all(res.observable[i] for i in target):
                found.append(combo)
    return [tuple(cands[i] for i in f) for f in found]
