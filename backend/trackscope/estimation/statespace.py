"""State-space formulations of the vehicle models (dissertation sections 2.3 and 3.2).

For a :class:`~trackscope.estimation.models.MechanicalModel` ``M q'' + C q' + K q = K_in r + C_in r'``
(``n`` DOFs, ``p`` inputs) the mechanical accelerations are

    q'' = -M^-1 K q - M^-1 C q' + M^-1 K_in r + M^-1 C_in r'                          (*)

Formulations (continuous time, ``x' = A x + B_w w`` with ``w`` white noise, ``y = H x``):

``"conventional"`` -- conventional ASKF, eq. 3.1-3.6
    ``x = [q, q', r, r']`` (2n + 2p). The inputs ``u = [r, r']`` are *independent* random walks
    (``u_{k+1} = u_k + eta_k``, eq. 3.4): ``A = [[A_m, B], [0, 0]]``; no kinematic link between
    ``r`` and ``r'``. ``w`` drives the ``r`` and ``r'`` rows (2p channels). Discretising this
    ``A`` with the matrix exponential gives exactly eq. 3.4 with the zero-order-hold ``B``.
``"augmented"`` -- the chapter-2 baseline, eq. 2.17/2.18 and 2.24-2.26
    ``x = [q, q', r, r']`` with ``r`` the integral of ``r'`` and ``r'`` a random walk
    (``w`` drives ``r'``; p channels). This is the system of Tables 2.1, 2.3, 2.5, 2.7.
``"a"`` -- Approach (a), eq. 2.19/2.27/2.48
    ``x = [q, q', r, r', r'']`` (2n + 3p): ``r`` -> ``r'`` -> ``r''`` is a chain of integrators and
    ``r''' = w`` is white noise, i.e. ``r''`` is a random walk (p channels).
``"b"`` -- Approach (b), eq. 2.11/2.20/2.28/3.15
    ``x~ = d/dt [q, q', r, r'] = [q', q'', r', r'']`` (2n + 2p) with the *unaltered* transition
    matrix of ``"augmented"``: ``x~' = A x~``, so ``r''' = w`` again (``r''`` random walk, p
    channels). The measurements are the raw sensor signals, which are now *components* of the
    state: an accelerometer reads ``c . q''`` (the ``q''`` block of ``x~``), a gyro ``c . q'``
    (the ``q'`` block) -- "only the measurement matrix H is modified". This reading reproduces
    the Approach (b) columns of Tables 2.2 and 2.4. ``b_measurement="derivative"`` gives the
    literal ``y' = H x~`` of eq. 2.11 instead (jerk and angular acceleration as measurements); it
    does *not* reproduce those tables (see docs/estimation-models.md).

Measurements in ``"conventional"``, ``"augmented"`` and ``"a"`` are the raw sensor values: an
accelerometer row is a row of (*) (so it involves ``r`` and ``r'`` through ``K_in``/``C_in``,
eq. 3.6's ``H_a = [H D]``), a gyro row picks a body rate from ``q'``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.linalg

from trackscope.estimation.models import MechanicalModel, exact_zeros, to_exact

#: Formulations accepted by :func:`build_state_space`.
FORMULATIONS = ("conventional", "augmented", "a", "b")
SENSOR_KINDS = ("acc", "rate")


@dataclass(frozen=True)
class Sensor:
    """One accelerometer or gyro axis on a body of the vehicle model.

    Attributes
    ----------
    kind : str
        ``"acc"`` (acceleration along the model direction: vertical or lateral, m/s^2) or
        ``"rate"`` (angular rate of the body's main rotation, pitch or yaw, rad/s).
    body : str
        ``"car_body"``, ``"front_bogie"`` or ``"rear_bogie"`` (7DOF: also the corner bodies
        ``"front_bogie_left"`` ... ``"rear_bogie_right"``); must exist in the model's
        ``body_index``.
    x_m : float
        Position forward of the body's centre, m (acc only: ``z'' + x theta''``; for a body
        without a rotation DOF in the model it has no effect).
    y_m : float
        Position to the right of the body's centre, m (7DOF car-body acc only: ``- y phi''``).
    axis : str or None
        For ``"rate"`` on the 7DOF car body: ``"pitch"`` (default) or ``"roll"``.
    """

    kind: str
    body: str
    x_m: float = 0.0
    y_m: float = 0.0
    axis: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            raise ValueError(f"sensor kind must be one of {SENSOR_KINDS}, got {self.kind!r}")
        if not np.isfinite(self.x_m) or not np.isfinite(self.y_m):
            raise ValueError("sensor position must be finite")
        if self.axis not in (None, "pitch", "yaw", "roll"):
            raise ValueError(f"sensor axis must be pitch, yaw or roll, got {self.axis!r}")

    @property
    def label(self) -> str:
        """Short name, e.g. ``"car_body:acc@x=7.2"``, ``"front_bogie:rate"``."""
        s = f"{self.body}:{self.kind}"
        if self.axis:
            s += f"[{self.axis}]"
        pos = []
        if self.x_m:
            pos.append(f"x={self.x_m:g}")
        if self.y_m:
            pos.append(f"y={self.y_m:g}")
        return s + ("@" + ",".join(pos) if pos else "")

    @classmethod
    def parse(cls, text: str) -> "Sensor":
        """Parse ``body:kind[@x]``, e.g. ``"car_body:acc@7.2"``, ``"front_bogie:rate"``,
        ``"car_body:rate[roll]"``."""
        head, _, pos = text.strip().partition("@")
        body, sep, kind = head.partition(":")
        if not sep:
            raise ValueError(f"sensor {text!r}: expected BODY:KIND, e.g. car_body:acc")
        axis = None
        if "[" in kind and kind.endswith("]"):
            kind, axis = kind[:-1].split("[", 1)
        x = y = 0.0
        if pos:
            parts = pos.split(",")
            try:
                x = float(parts[0].removeprefix("x="))
                if len(parts) > 1:
                    y = float(parts[1].removeprefix("y="))
            except ValueError:
                raise ValueError(f"sensor {text!r}: bad position {pos!r}") from None
        return cls(kind=kind.strip(), body=body.strip(), x_m=x, y_m=y, axis=axis)


@dataclass(frozen=True, eq=False)
class StateSpace:
    """Continuous-time state-space model ``x' = A x + B_w w``, ``y = H x``.

    Attributes
    ----------
    A : ndarray, shape (N, N)
    H : ndarray, shape (m, N)
    B_w : ndarray, shape (N, nw)
        Entry of the white driving noise ``w`` (the random-walk increments of the input states).
    state_names : tuple of str
        ``q`` names, then ``<q>_dot``, then ``<r>``, ``<r>_dot``, ``<r>_ddot`` as present.
    meas_names : tuple of str
        One per sensor (:attr:`Sensor.label`); suffixed ``"_dot"`` in formulation ``"b"`` with
        ``b_measurement="derivative"``.
    formulation : str
    model : MechanicalModel
    sensors : tuple of Sensor
    profile_index : dict
        ``{0: idx or None, 1: idx or None, 2: idx or None}``: state indices (ndarray, shape (p,))
        of the profile ``r``, ``r'`` and ``r''`` per input, in ``model.input_names`` order.
    """

    A: np.ndarray
    H: np.ndarray
    B_w: np.ndarray
    state_names: tuple[str, ...]
    meas_names: tuple[str, ...]
    formulation: str
    model: MechanicalModel
    sensors: tuple[Sensor, ...] = ()
    profile_index: dict = field(default_factory=dict)
    b_measurement: str | None = None

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def index(self, state_name: str) -> int:
        """Index of a state by name (``ValueError`` if absent)."""
        try:
            return self.state_names.index(state_name)
        except ValueError:
            raise ValueError(f"no state {state_name!r} in formulation {self.formulation!r}") from None

    def input_state_indices(self, order: int) -> np.ndarray:
        """State indices of the ``order``-th derivative of the profile (0: r, 1: r', 2: r'').

        Raises ``ValueError`` when the formulation has no such state.
        """
        idx = self.profile_index.get(order)
        if idx is None:
            raise ValueError(f"formulation {self.formulation!r} has no profile derivative of order {order}")
        return idx


def _is_exact(model: MechanicalModel) -> bool:
    return model.M.dtype == object


def _zeros(shape, exact: bool) -> np.ndarray:
    return exact_zeros(shape) if exact else np.zeros(shape)


def _eye(n: int, exact: bool) -> np.ndarray:
    out = _zeros((n, n), exact)
    for i in range(n):
        out[i, i] = to_exact(1) if exact else 1.0
    return out


def _mechanical_rows(model: MechanicalModel):
    """``(Aqq, Aqv, Aqr, Aqrd)``: the blocks of (*) acting on q, q', r, r'."""
    exact = _is_exact(model)
    off_diagonal = model.M - np.diag(np.diag(model.M))
    if exact or not np.any(off_diagonal):
        if exact and any(v != 0 for v in off_diagonal.ravel()):
            raise ValueError("exact arithmetic needs a diagonal mass matrix")
        Minv = _zeros(model.M.shape, exact)
        for i in range(model.ndof):
            Minv[i, i] = 1 / model.M[i, i]
    else:
        Minv = np.linalg.inv(model.M)
    return -Minv @ model.K, -Minv @ model.C, Minv @ model.K_in, Minv @ model.C_in


def sensor_vector(model: MechanicalModel, sensor: Sensor) -> np.ndarray:
    """Coefficients ``c`` (shape (ndof,)) such that the sensor reads ``c . q''`` (acc) or ``c . q'`` (rate)."""
    if sensor.body not in model.body_index:
        raise ValueError(f"sensor body {sensor.body!r} does not exist in model {model.name!r}; "
                         f"bodies: {', '.join(model.body_index)}")
    bi = model.body_index[sensor.body]
    exact = _is_exact(model)
    num = to_exact if exact else float
    c = _zeros(model.ndof, exact)
    one = num(1)
    if sensor.kind == "acc":
        c[bi["translation"]] = one
        if sensor.x_m and "rotation" in bi:
            c[bi["rotation"]] += num(sensor.x_m)
        if sensor.y_m:
            if "roll" not in bi:
                raise ValueError(f"sensor y_m needs a roll DOF; {sensor.body!r} of {model.name!r} has none")
            c[bi["roll"]] -= num(sensor.y_m)  # roll right side down +: a point y to the right moves down
        return c
    axis = sensor.axis
    key = "roll" if axis == "roll" else "rotation"
    if key not in bi:
        raise ValueError(f"body {sensor.body!r} has no {'roll' if axis == 'roll' else 'rotation'} DOF in "
                         f"model {model.name!r}: a gyro there measures nothing the model describes")
    c[bi[key]] = one
    return c


def build_state_space(model: MechanicalModel, formulation: str, sensors: Sequence[Sensor], *,
                      b_measurement: str = "states") -> StateSpace:
    """Build the continuous state-space model of one formulation.

    Parameters
    ----------
    model : MechanicalModel
    formulation : str
        ``"conventional"``, ``"augmented"``, ``"a"`` or ``"b"`` (see the module docstring).
    sensors : sequence of Sensor
        Measurement set; may be empty (``H`` then has 0 rows).
    b_measurement : str
        Formulation ``"b"`` only: ``"states"`` (default; the raw sensor signals, components of
        ``x~``) or ``"derivative"`` (their time derivatives: jerk and angular acceleration, the
        literal eq. 2.11).

    Returns
    -------
    StateSpace
    """
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r}; choose one of {', '.join(FORMULATIONS)}")
    if b_measurement not in ("derivative", "states"):
        raise ValueError("b_measurement must be 'derivative' or 'states'")
    sensors = tuple(sensors)
    n, p = model.ndof, model.ninputs
    Aqq, Aqv, Aqr, Aqrd = _mechanical_rows(model)
    exact = _is_exact(model)
    I_n, I_p = _eye(n, exact), _eye(p, exact)
    Z = lambda shape: _zeros(shape, exact)  # noqa: E731
    qn, rn = list(model.dof_names), list(model.input_names)
    dot = lambda names, s: [f"{x}{s}" for x in names]  # noqa: E731

    if formulation in ("conventional", "augmented", "b"):
        N = 2 * n + 2 * p
        A = Z((N, N))
        A[:n, n:2 * n] = I_n
        A[n:2 * n] = np.hstack([Aqq, Aqv, Aqr, Aqrd])
        if formulation != "conventional":
            A[2 * n:2 * n + p, 2 * n + p:] = I_p  # r' is the derivative of r
        if formulation == "conventional":
            B_w = np.vstack([Z((2 * n, 2 * p)), _eye(2 * p, exact)])
        else:
            B_w = np.vstack([Z((2 * n + p, p)), I_p])
        if formulation == "b":
            names = dot(qn, "_dot") + dot(qn, "_ddot") + dot(rn, "_dot") + dot(rn, "_ddot")
            prof = {0: None, 1: np.arange(2 * n, 2 * n + p), 2: np.arange(2 * n + p, N)}
        else:
            names = qn + dot(qn, "_dot") + rn + dot(rn, "_dot")
            prof = {0: np.arange(2 * n, 2 * n + p), 1: np.arange(2 * n + p, N), 2: None}
    else:  # "a"
        N = 2 * n + 3 * p
        A = Z((N, N))
        A[:n, n:2 * n] = I_n
        A[n:2 * n, :2 * n + 2 * p] = np.hstack([Aqq, Aqv, Aqr, Aqrd])
        A[2 * n:2 * n + p, 2 * n + p:2 * n + 2 * p] = I_p
        A[2 * n + p:2 * n + 2 * p, 2 * n + 2 * p:] = I_p
        B_w = np.vstack([Z((2 * n + 2 * p, p)), I_p])
        names = qn + dot(qn, "_dot") + rn + dot(rn, "_dot") + dot(rn, "_ddot")
        prof = {0: np.arange(2 * n, 2 * n + p), 1: np.arange(2 * n + p, 2 * n + 2 * p),
                2: np.arange(2 * n + 2 * p, N)}

    acc_row = np.hstack([Aqq, Aqv, Aqr, Aqrd])  # (*) on [q, q', r, r'] (or on x~ in "b")
    rows, meas = [], []
    for s in sensors:
        c = sensor_vector(model, s)
        h = Z(N)
        if formulation == "b" and b_measurement == "states":
            # raw signals: accelerations are the q'' block, rates the q' block of x~
            if s.kind == "acc":
                h[n:2 * n] = c
            else:
                h[:n] = c
            meas.append(s.label)
        elif formulation == "b":
            if s.kind == "acc":
                h[:] = c @ acc_row  # jerk = d/dt of (*) = (*) applied to x~
            else:
                h[n:2 * n] = c  # angular acceleration
            meas.append(s.label + "_dot")
        else:
            if s.kind == "acc":
                h[:2 * n + 2 * p] = c @ acc_row
            else:
                h[n:2 * n] = c
            meas.append(s.label)
        rows.append(h)
    H = np.array(rows, dtype=object if exact else float).reshape(len(rows), N)
    return StateSpace(A=A, H=H, B_w=B_w, state_names=tuple(names), meas_names=tuple(meas),
                      formulation=formulation, model=model, sensors=sensors, profile_index=prof,
                      b_measurement=b_measurement if formulation == "b" else None)


def discretize(ss: StateSpace, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation with the matrix exponential.

    Parameters
    ----------
    ss : StateSpace
    dt_s : float
        Sample interval, s (``1 / fs_hz`` of the log).

    Returns
    -------
    F : ndarray, shape (N, N)
        ``expm(A dt)``.
    G : ndarray, shape (N, nw)
        ``int_0^dt expm(A s) ds B_w`` (response to a noise sample held over the interval).
    """
    if not (dt_s > 0 and np.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive finite number, got {dt_s!r}")
    N, nw = ss.B_w.shape
    blk = np.zeros((N + nw, N + nw))
    blk[:N, :N] = ss.A
    blk[:N, N:] = ss.B_w
    E = scipy.linalg.expm(blk * dt_s)
    return E[:N, :N], E[:N, N:]


def discrete_process_noise(ss: StateSpace, dt_s: float, q_continuous) -> np.ndarray:
    """Discrete process-noise covariance ``Qd = int_0^dt e^{As} Qc e^{A^T s} ds`` (Van Loan, 1978).

    Parameters
    ----------
    ss : StateSpace
    dt_s : float
        Sample interval, s.
    q_continuous : float, ndarray shape (nw,), (nw, nw) or (N, N)
        Spectral density of the driving white noise. Shapes (nw,)/(nw, nw) (or a scalar, same for
        every channel) are the density of ``w`` and are mapped through ``B_w``; shape (N, N) is
        taken as the full state-space density ``Qc`` (use it to add noise on the mechanical
        states). Units: (state unit)^2 / s, e.g. (m/s^3)^2 / Hz for ``r'''`` in formulation a.

    Returns
    -------
    ndarray, shape (N, N)
        Symmetric positive semi-definite.
    """
    N, nw = ss.B_w.shape
    q = np.asarray(q_continuous, dtype=float)
    if q.ndim == 0:
        q = np.eye(nw) * float(q)
    elif q.ndim == 1:
        q = np.diag(q)
    if q.shape == (nw, nw) and not (nw == N):
        Qc = ss.B_w @ q @ ss.B_w.T
    elif q.shape == (N, N):
        Qc = q
    else:
        raise ValueError(f"q_continuous must have shape ({nw},), ({nw}, {nw}) or ({N}, {N}), got {q.shape}")
    blk = np.zeros((2 * N, 2 * N))
    blk[:N, :N] = -ss.A
    blk[:N, N:] = Qc
    blk[N:, N:] = ss.A.T
    E = scipy.linalg.expm(blk * dt_s)
    F = E[N:, N:].T
    Qd = F @ E[:N, N:]
    return 0.5 * (Qd + Qd.T)
