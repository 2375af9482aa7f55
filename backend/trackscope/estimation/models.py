"""Linear rigid-body railway vehicle models (dissertation chapter 2).

Every model is written as

    M q'' + C q' + K q = K_in r + C_in r'

with ``q`` the degrees of freedom and ``r`` the track-profile inputs (one per wheel, axle, bogie or
vehicle corner). The matrices are not typed in from the dissertation: each model is a list of
spring/damper elements, and ``K, C, K_in, C_in`` follow from the potential energy
``V = 1/2 sum k (a.q - b.r)^2`` and the Rayleigh dissipation ``1/2 sum c (a.q' - b.r')^2`` of those
elements (Lagrange's equations), i.e. ``K = sum k a a^T`` and ``K_in = sum k a b^T``. The tests
compare the result with the printed equations. Physically the stiffness multiplies ``r`` and the
damping ``r'``; eq. 2.12/2.16 and 2.21/2.22 print them the other way round (a typo; see
docs/estimation-models.md).

Sign conventions (docs/ARCHITECTURE.md): vertical up +, pitch nose-up + (the front end rises);
lateral right +, yaw nose-right + (the front end moves right); roll right side down +. A point
``x`` forward and ``y`` to the right of a body centre therefore moves by ``z + x*theta - y*phi``
vertically and ``y_c + x*psi`` laterally.

Models
------
``4dof-vertical``  eq. 2.21-2.25: car-body bounce/pitch + two bogie bounces; input per bogie = mean
                   of its two axles' profile (averaged geometry).
``4dof-lateral``   eq. 2.38-2.42: the same in the yaw plane.
``6dof-vertical``  eq. 2.12-2.17: adds bogie pitch; one input per axle.
``6dof-lateral``   eq. 2.29-2.34: adds bogie yaw; one input per axle.
``7dof``           eq. 2.43-2.47, a full-car model applied to the railway vehicle: car-body bounce,
                   roll, pitch and four "corner" masses = the left/right half of each bogie frame,
                   each on the primary suspension of its side (both axles) and carrying the car body
                   through the secondary spring of its side. Input = vertical profile of that rail
                   under that bogie (mean of its two axles).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import scipy.linalg

from trackscope.estimation.params import ParameterError, VehicleParams

#: Names accepted by :func:`build_model`.
MODEL_NAMES = ("4dof-vertical", "4dof-lateral", "6dof-vertical", "6dof-lateral", "7dof")


@dataclass(frozen=True, eq=False)
class MechanicalModel:
    """Second-order linear vehicle model ``M q'' + C q' + K q = K_in r + C_in r'``.

    Attributes
    ----------
    name : str
        One of :data:`MODEL_NAMES`.
    direction : str
        ``"vertical"`` or ``"lateral"`` (what the inputs ``r`` are).
    M, C, K : ndarray, shape (ndof, ndof)
        Mass [kg, kg m^2], damping [N s/m, N m s/rad ...], stiffness matrices.
    K_in, C_in : ndarray, shape (ndof, ninputs)
        Input stiffness (multiplies the profile ``r`` [m]) and input damping (multiplies ``r'``
        [m/s]).
    dof_names : tuple of str
        Names of ``q``, e.g. ``("z_c", "theta_c", "z_t1", "z_t2")``.
    input_names : tuple of str
        Names of ``r``, e.g. ``("r_1", "r_2")``.
    input_offsets_m : ndarray, shape (ninputs,)
        Longitudinal position of each input relative to the car-body centre, forward positive
        (``+l_c`` for the front bogie, ``+l_c + l_t`` for its leading axle).
    input_lateral_offsets_m : ndarray, shape (ninputs,)
        Lateral position of each input, right positive (0 except for the 7DOF model's rails).
    body_index : dict
        ``{body: {"translation": i, "rotation": j, "roll": k}}`` -- the DOF index of each body's
        translation (vertical or lateral), main rotation (pitch or yaw) and, for the 7DOF car body,
        roll. Missing keys = the body has no such DOF in this model. Bodies: ``"car_body"``,
        ``"front_bogie"``, ``"rear_bogie"`` (7DOF: ``"front_bogie_left"``, ``"front_bogie_right"``,
        ``"rear_bogie_left"``, ``"rear_bogie_right"``).
    params : VehicleParams
        The parameters the model was built from.
    """

    name: str
    direction: str
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    K_in: np.ndarray
    C_in: np.ndarray
    dof_names: tuple[str, ...]
    input_names: tuple[str, ...]
    input_offsets_m: np.ndarray
    input_lateral_offsets_m: np.ndarray
    body_index: dict
    params: VehicleParams | None = field(default=None, repr=False)

    @property
    def ndof(self) -> int:
        """Number of degrees of freedom."""
        return len(self.dof_names)

    @property
    def ninputs(self) -> int:
        """Number of profile inputs."""
        return len(self.input_names)


def to_exact(value) -> Fraction:
    """Exact rational of a parameter value, read from its shortest decimal form (7.2 -> 36/5)."""
    if isinstance(value, Fraction):
        return value
    return Fraction(repr(float(value)))


def exact_zeros(shape) -> np.ndarray:
    """Object array of ``Fraction(0)`` (exact arithmetic)."""
    out = np.empty(shape, dtype=object)
    out.fill(Fraction(0))
    return out


class _Assembler:
    """Collects spring/damper elements and forms the Lagrangian matrices."""

    def __init__(self, dof_names, input_names, masses, exact=False):
        self.dof = {n: i for i, n in enumerate(dof_names)}
        self.inp = {n: i for i, n in enumerate(input_names)}
        nd, ni = len(dof_names), len(input_names)
        self.num = to_exact if exact else float
        self.zeros = exact_zeros if exact else np.zeros
        self.M = self.zeros((nd, nd))
        for i, m in enumerate(masses):
            self.M[i, i] = self.num(m)
        self.K = self.zeros((nd, nd))
        self.C = self.zeros((nd, nd))
        self.K_in = self.zeros((nd, ni))
        self.C_in = self.zeros((nd, ni))

    def element(self, k: float, c: float, q_terms: dict[str, float], r_terms: dict[str, float] | None = None):
        """Add an element whose elongation is ``sum(q_terms) - sum(r_terms)``."""
        k, c = self.num(k), self.num(c)
        a = self.zeros(self.K.shape[0])
        for name, coef in q_terms.items():
            a[self.dof[name]] += self.num(coef)
        b = self.zeros(self.K_in.shape[1])
        for name, coef in (r_terms or {}).items():
            b[self.inp[name]] += self.num(coef)
        self.K += k * np.outer(a, a)
        self.C += c * np.outer(a, a)
        self.K_in += k * np.outer(a, b)
        self.C_in += c * np.outer(a, b)


def _planar(p: VehicleParams, direction: str, bogie_rotation: bool, exact: bool = False) -> MechanicalModel:
    lc, lt = p.half_car_body_base_m, p.half_wheelbase_m
    if exact:
        lc, lt = to_exact(lc), to_exact(lt)
    if direction == "vertical":
        t, rot, bt, brot, rin = "z", "theta", "t", "theta", "r"
        I_c, I_b = p.car_body_pitch_inertia_kg_m2, p.bogie_pitch_inertia_kg_m2
        kp, cp = p.primary_vertical_stiffness_n_per_m, p.primary_vertical_damping_n_s_per_m
        ks, cs = p.secondary_vertical_stiffness_n_per_m, p.secondary_vertical_damping_n_s_per_m
    else:
        t, rot, bt, brot, rin = "y", "psi", "b", "psi", "s"
        I_c, I_b = p.car_body_yaw_inertia_kg_m2, p.bogie_yaw_inertia_kg_m2
        kp, cp = p.primary_lateral_stiffness_n_per_m, p.primary_lateral_damping_n_s_per_m
        ks, cs = p.secondary_lateral_stiffness_n_per_m, p.secondary_lateral_damping_n_s_per_m
    mc, mb = p.car_body_mass_kg, p.bogie_mass_kg
    zc, thc = f"{t}_c", f"{rot}_c"
    bog = [(f"{t}_{bt}1", f"{brot}_{bt}1", +lc, "1"), (f"{t}_{bt}2", f"{brot}_{bt}2", -lc, "2")]
    if bogie_rotation:
        dofs = [zc, thc, bog[0][0], bog[0][1], bog[1][0], bog[1][1]]
        masses = [mc, I_c, mb, I_b, mb, I_b]
        inputs = [f"{rin}_1a", f"{rin}_1b", f"{rin}_2a", f"{rin}_2b"]
        offsets = [lc + lt, lc - lt, -lc + lt, -lc - lt]
    else:
        dofs = [zc, thc, bog[0][0], bog[1][0]]
        masses = [mc, I_c, mb, mb]
        inputs = [f"{rin}_1", f"{rin}_2"]
        offsets = [lc, -lc]
    asm = _Assembler(dofs, inputs, masses, exact)
    for zb, thb, x_b, j in bog:
        # secondary suspension: car-body point above the bogie centre minus bogie centre
        asm.element(ks, cs, {zc: 1.0, thc: x_b, zb: -1.0})
        if bogie_rotation:
            # primary suspension at the leading (a, +l_t) and trailing (b, -l_t) axle
            asm.element(kp, cp, {zb: 1.0, thb: +lt}, {f"{rin}_{j}a": 1.0})
            asm.element(kp, cp, {zb: 1.0, thb: -lt}, {f"{rin}_{j}b": 1.0})
        else:
            # two axles without bogie rotation = one spring 2 k_p on the axle-mean profile r_j
            asm.element(2 * asm.num(kp), 2 * asm.num(cp), {zb: 1.0}, {f"{rin}_{j}": 1.0})
    body_index = {"car_body": {"translation": 0, "rotation": 1}}
    if bogie_rotation:
        body_index["front_bogie"] = {"translation": 2, "rotation": 3}
        body_index["rear_bogie"] = {"translation": 4, "rotation": 5}
    else:
        body_index["front_bogie"] = {"translation": 2}
        body_index["rear_bogie"] = {"translation": 3}
    name = f"{'6' if bogie_rotation else '4'}dof-{direction}"
    return MechanicalModel(
        name=name, direction=direction, M=asm.M, C=asm.C, K=asm.K, K_in=asm.K_in, C_in=asm.C_in,
        dof_names=tuple(dofs), input_names=tuple(inputs),
        input_offsets_m=np.array([float(o) for o in offsets]), input_lateral_offsets_m=np.zeros(len(inputs)),
        body_index=body_index, params=p,
    )


def _full_car(p: VehicleParams, exact: bool = False) -> MechanicalModel:
    if p.car_body_roll_inertia_kg_m2 is None:
        raise ParameterError("vehicle parameter 'car_body_roll_inertia_kg_m2' is missing (needed by the 7dof model)")
    if p.lateral_wheel_half_distance_m is None:
        raise ParameterError("vehicle parameter 'lateral_wheel_half_distance_m' is missing (needed by the 7dof model)")
    lc, d = p.half_car_body_base_m, p.lateral_wheel_half_distance_m
    if exact:
        lc, d = to_exact(lc), to_exact(d)
    # dissertation order (eq. 2.47): corners first, then heave, roll, pitch
    dofs = ["w_L1", "w_R1", "w_L2", "w_R2", "z_c", "phi_c", "theta_c"]
    inputs = ["u_L1", "u_R1", "u_L2", "u_R2"]
    half = Fraction(1, 2) if exact else 0.5
    corner = (to_exact(p.bogie_mass_kg) if exact else p.bogie_mass_kg) * half  # half a bogie frame per side
    masses = [corner] * 4 + [p.car_body_mass_kg, p.car_body_roll_inertia_kg_m2, p.car_body_pitch_inertia_kg_m2]
    asm = _Assembler(dofs, inputs, masses, exact)
    # per side: secondary = half the per-bogie value; "tyre" = primary of both axles of that side
    num = to_exact if exact else float
    ks = num(p.secondary_vertical_stiffness_n_per_m) * half
    cs = num(p.secondary_vertical_damping_n_s_per_m) * half
    kt, ct = p.primary_vertical_stiffness_n_per_m, p.primary_vertical_damping_n_s_per_m
    offsets, lat = [], []
    for w, u, x, y in (("w_L1", "u_L1", lc, -d), ("w_R1", "u_R1", lc, d), ("w_L2", "u_L2", -lc, -d),
                       ("w_R2", "u_R2", -lc, d)):
        # car-body point at (x, y): z + x theta - y phi (roll right side down +)
        asm.element(ks, cs, {"z_c": 1.0, "theta_c": x, "phi_c": -y, w: -1.0})
        asm.element(kt, ct, {w: 1.0}, {u: 1.0})
        offsets.append(x)
        lat.append(y)
    body_index = {
        "car_body": {"translation": 4, "rotation": 6, "roll": 5},
        "front_bogie_left": {"translation": 0},
        "front_bogie_right": {"translation": 1},
        "rear_bogie_left": {"translation": 2},
        "rear_bogie_right": {"translation": 3},
    }
    return MechanicalModel(
        name="7dof", direction="vertical", M=asm.M, C=asm.C, K=asm.K, K_in=asm.K_in, C_in=asm.C_in,
        dof_names=tuple(dofs), input_names=tuple(inputs), input_offsets_m=np.array([float(o) for o in offsets]),
        input_lateral_offsets_m=np.array([float(y) for y in lat]), body_index=body_index, params=p,
    )


def build_model(params: VehicleParams, model: str, *, exact: bool = False) -> MechanicalModel:
    """Build one of the rigid-body vehicle models.

    Parameters
    ----------
    params : VehicleParams
        Vehicle parameters (see :func:`trackscope.estimation.params.load_vehicle`).
    model : str
        One of :data:`MODEL_NAMES`.
    exact : bool
        Build the matrices as object arrays of :class:`fractions.Fraction` (parameters read from
        their decimal form), for exact observability ranks. Default: float64 arrays.

    Returns
    -------
    MechanicalModel

    Raises
    ------
    ValueError
        Unknown model name.
    ParameterError
        A parameter the model needs is missing.
    """
    if not isinstance(params, VehicleParams):
        raise TypeError("params must be a VehicleParams (use load_vehicle())")
    if model == "4dof-vertical":
        return _planar(params, "vertical", bogie_rotation=False, exact=exact)
    if model == "4dof-lateral":
        return _planar(params, "lateral", bogie_rotation=False, exact=exact)
    if model == "6dof-vertical":
        return _planar(params, "vertical", bogie_rotation=True, exact=exact)
    if model == "6dof-lateral":
        return _planar(params, "lateral", bogie_rotation=True, exact=exact)
    if model == "7dof":
        return _full_car(params, exact=exact)
    raise ValueError(f"unknown model {model!r}; choose one of {', '.join(MODEL_NAMES)}")


def natural_frequencies_hz(model: MechanicalModel, damped: bool = False) -> np.ndarray:
    """Natural frequencies of the free vehicle (inputs held at zero).

    Parameters
    ----------
    model : MechanicalModel
    damped : bool
        ``False``: undamped frequencies ``sqrt(eig(K, M)) / 2 pi`` (what Tables 3.4, 3.6, 3.9, 3.11
        list), one per DOF. ``True``: damped frequencies ``|Im(lambda)| / 2 pi`` of the oscillatory
        eigenvalue pairs of the first-order system; over-damped modes have none and are left out
        (the primary suspension of the dissertation's vehicles is over-damped on the bogies).

    Returns
    -------
    ndarray, shape (ndof,) or (n_oscillatory,)
        Ascending, Hz.
    """
    if not damped:
        w2 = scipy.linalg.eigh(model.K, model.M, eigvals_only=True)
        return np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)
    n = model.ndof
    Minv = np.linalg.inv(model.M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ model.K, -Minv @ model.C]])
    lam = np.linalg.eigvals(A)
    im = lam.imag[lam.imag > 1e-9 * max(1.0, np.abs(lam).max())]
    return np.sort(im) / (2 * np.pi)


def modes(model: MechanicalModel) -> list[dict]:
    """Undamped modes with a label naming the DOF that dominates each mode's kinetic energy.

    Returns
    -------
    list of dict
        ``{"frequency_hz": float, "dominant_dof": str, "energy_share": ndarray (ndof,)}`` in
        ascending frequency. ``energy_share`` is the share of each DOF in ``phi^T M phi``.
    """
    w2, phi = scipy.linalg.eigh(model.K, model.M)
    out = []
    for i in range(len(w2)):
        v = phi[:, i]
        e = np.diag(model.M) * v**2
        e = e / e.sum()
        out.append({
            "frequency_hz": float(np.sqrt(max(w2[i], 0.0)) / (2 * np.pi)),
            "dominant_dof": model.dof_names[int(np.argmax(e))],
            "energy_share": e,
        })
    return out
