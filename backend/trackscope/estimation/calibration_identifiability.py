"""Which vehicle parameters a set of car-body / bogie sensors identifies (structural and practical).

Structural identifiability (:func:`structural_identifiability`)
    The measurements are driven by an unknown random track, so all they carry about the vehicle is
    the transfer ``T(s) = H (sI - A)^-1 B_w`` of the Approach-(a) state space
    (:func:`~trackscope.estimation.statespace.build_state_space`) from the white jerk of the
    profile inputs to the sensors; the output spectrum is ``T q T^H`` plus noise.  A direction of
    log-parameters is identifiable when it changes ``T`` somewhere in the frequency band.  The
    Jacobian ``dT / dlog(theta)`` is exact: the model matrices are linear in every mass,
    stiffness and damping field, so ``dA`` follows from ``dM, dC, dK, dK_in, dC_in`` and
    ``dT = H (sI - A)^-1 dA (sI - A)^-1 B_w``.  Per parameter the answer uses the column-exclusion
    criterion of the dissertation's section 2.2.3 (the one ``observability.py`` applies to states):
    parameter ``i`` is identifiable when deleting its column lowers the rank.

    Results (docs/calibration.md): every mass, stiffness and damping scaled by one factor leaves
    ``T`` unchanged (only ratios such as ``k / m`` are identifiable), so the car-body mass is the
    reference.  With it fixed, car-body accelerations and rates identify every remaining
    parameter of the 4DOF models structurally; in the 6DOF models the bogie pitch (yaw) inertia is
    identifiable exactly when the bogie's pitch (yaw) rate is an observable state -- the same
    answer as the observability analysis, because bogie pitch couples to nothing the car body
    feels (tested for every sensor subset).

Practical identifiability (:func:`practical_identifiability`)
    The standard errors the Whittle likelihood of :mod:`trackscope.estimation.calibration`
    gives for a run of a given length and speed (expected Fisher information, nuisance parameters
    profiled out).  Structurally identifiable is not enough: the primary suspension is seen only
    through the bogie's small share of the car body's response.

Pure numerics, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from trackscope.estimation import calibration as cal
from trackscope.estimation.models import build_model
from trackscope.estimation.params import VehicleParams
from trackscope.estimation.statespace import Sensor, build_state_space

__all__ = ["STRUCTURAL_PARAMETERS", "IdentifiabilityResult", "structural_identifiability",
           "practical_identifiability"]

#: Parameters of the structural analysis per model direction: key -> fields scaled together.
STRUCTURAL_PARAMETERS = {
    "vertical": {
        "m_c": ("car_body_mass_kg",), "I_c": ("car_body_pitch_inertia_kg_m2",),
        "m_b": ("bogie_mass_kg",), "I_b": ("bogie_pitch_inertia_kg_m2",),
        "k_p": ("primary_vertical_stiffness_n_per_m",), "c_p": ("primary_vertical_damping_n_s_per_m",),
        "k_s": ("secondary_vertical_stiffness_n_per_m",), "c_s": ("secondary_vertical_damping_n_s_per_m",),
    },
    "lateral": {
        "m_c": ("car_body_mass_kg",), "I_c": ("car_body_yaw_inertia_kg_m2",),
        "m_b": ("bogie_mass_kg",), "I_b": ("bogie_yaw_inertia_kg_m2",),
        "k_p": ("primary_lateral_stiffness_n_per_m",), "c_p": ("primary_lateral_damping_n_s_per_m",),
        "k_s": ("secondary_lateral_stiffness_n_per_m",), "c_s": ("secondary_lateral_damping_n_s_per_m",),
    },
}


@dataclass
class IdentifiabilityResult:
    """Structural identifiability of vehicle parameters from one sensor set.

    Attributes
    ----------
    model_name : str
    sensors : tuple of str
    keys : tuple of str
        Parameters analysed (log-multipliers), the reference (fixed) one excluded.
    reference : str or None
        Parameter held fixed as the scale (default the car-body mass).
    rank : int
        Rank of the Jacobian of the transfer function.
    identifiable : dict key -> bool
        Column-exclusion result per parameter.
    singular_values : ndarray
        Of the column-normalised Jacobian (relative to the largest).
    null_directions : ndarray (k, k - rank)
        Unidentifiable combinations of log-parameters.
    """

    model_name: str
    sensors: tuple[str, ...]
    keys: tuple[str, ...]
    reference: str | None
    rank: int
    identifiable: dict[str, bool]
    singular_values: np.ndarray
    null_directions: np.ndarray

    def to_dict(self) -> dict:
        return {"model": self.model_name, "sensors": list(self.sensors), "keys": list(self.keys),
                "reference": self.reference, "rank": self.rank, "identifiable": dict(self.identifiable),
                "singular_values": self.singular_values.tolist()}


def _scaled(vehicle: VehicleParams, fields: Sequence[str], factor: float) -> VehicleParams:
    return vehicle.replace(**{f: getattr(vehicle, f) * factor for f in fields})


def _mech_matrices(model):
    return tuple(np.asarray(m, dtype=float) for m in (model.M, model.C, model.K, model.K_in, model.C_in))


def transfer_jacobian(vehicle: VehicleParams, model_name: str, sensors: Sequence[Sensor], keys: Sequence[str],
                      omega_rps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transfer ``T(i omega)`` of the Approach-(a) model and its exact log-parameter Jacobian.

    Parameters
    ----------
    vehicle : VehicleParams
    model_name : str
        ``"4dof-vertical"`` ... ``"6dof-lateral"``.
    sensors : sequence of Sensor
    keys : sequence of str
        Keys of :data:`STRUCTURAL_PARAMETERS` for the model's direction.
    omega_rps : ndarray (nf,)
        Angular frequencies (> 0), rad/s.

    Returns
    -------
    T : ndarray (nf, nz, nw) complex
    dT : ndarray (k, nf, nz, nw) complex
    """
    direction = model_name.split("-")[1]
    table = STRUCTURAL_PARAMETERS[direction]
    mdl = build_model(vehicle, model_name)
    ss = build_state_space(mdl, "a", sensors)
    A, H, B = np.asarray(ss.A, float), np.asarray(ss.H, float), np.asarray(ss.B_w, float)
    n, p = mdl.ndof, mdl.ninputs
    M, C, K, Kin, Cin = _mech_matrices(mdl)
    Minv = np.linalg.inv(M)
    mech = np.hstack([-K, -C, Kin, Cin])  # acts on [q, q', r, r']
    A_mech = Minv @ mech
    N = A.shape[0]
    I = np.eye(N)
    # the accelerometer rows of H are rows of A_mech (they read q''): they change with the parameters too
    acc_rows = [i for i, s in enumerate(ss.sensors) if s.kind == "acc"]
    w = np.asarray(omega_rps, dtype=float)
    R = np.linalg.inv(1j * w[:, None, None] * I[None] - A[None])  # (nf, N, N)
    T = H[None] @ R @ B[None]
    dT = np.empty((len(keys),) + T.shape, complex)
    for j, key in enumerate(keys):
        m2 = build_model(_scaled(vehicle, table[key], 2.0), model_name)
        dM, dC, dK, dKin, dCin = (b2 - b1 for b2, b1 in zip(_mech_matrices(m2), (M, C, K, Kin, Cin)))
        d_mech = Minv @ (np.hstack([-dK, -dC, dKin, dCin]) - dM @ A_mech)  # d(M^-1 X) = M^-1 (dX - dM M^-1 X)
        dA = np.zeros_like(A)
        dA[n:2 * n, :2 * n + 2 * p] = d_mech
        dH = np.zeros_like(H)
        for i in acc_rows:
            c = H[i, :2 * n + 2 * p] @ np.linalg.pinv(A_mech)  # sensor vector c with H_i = c @ A_mech
            dH[i, :2 * n + 2 * p] = c @ d_mech
        dT[j] = dH[None] @ R @ B[None] + H[None] @ R @ dA[None] @ R @ B[None]
    return T, dT


def _rank_and_exclusion(J: np.ndarray, rtol: float):
    s = np.linalg.svd(J, compute_uv=False)
    smax = s[0] if s.size else 1.0
    rank = int(np.sum(s > rtol * smax))
    excl = []
    for i in range(J.shape[1]):
        si = np.linalg.svd(np.delete(J, i, axis=1), compute_uv=False)
        excl.append(int(np.sum(si > rtol * smax)) < rank)
    return rank, excl, s / smax


def structural_identifiability(vehicle: VehicleParams, model_name: str, sensors: Sequence[Sensor | str], *,
                               keys: Sequence[str] | None = None, reference: str | None = "m_c",
                               band_hz: tuple[float, float] = (0.2, 20.0), n_freq: int = 80,
                               rtol: float = 1e-7) -> IdentifiabilityResult:
    """Structural (local) identifiability of log-parameters from a sensor set.

    Parameters
    ----------
    vehicle : VehicleParams
        Point of the analysis.
    model_name : str
        ``"4dof-vertical"``, ``"4dof-lateral"``, ``"6dof-vertical"`` or ``"6dof-lateral"``.
    sensors : sequence of Sensor or str
        E.g. ``["car_body:acc@7.2", "car_body:rate"]``.
    keys : sequence of str, optional
        Parameters (default: those of :data:`STRUCTURAL_PARAMETERS` the model has; 4DOF models have
        no bogie rotation, so no ``I_b``).
    reference : str or None
        Parameter held fixed as the scale (``None``: analyse all, the scale direction then shows as
        a null direction).
    band_hz : (float, float)
        Frequency band of the analysis, Hz.
    n_freq : int
    rtol : float
        Relative singular-value threshold of the rank decisions (the Jacobian is exact, so the
        gap is many orders of magnitude; see the tests).

    Returns
    -------
    IdentifiabilityResult
    """
    sens = [s if isinstance(s, Sensor) else Sensor.parse(s) for s in sensors]
    direction = model_name.split("-")[1]
    allkeys = [k for k in STRUCTURAL_PARAMETERS[direction] if not (model_name.startswith("4dof") and k == "I_b")]
    keys = [k for k in (keys or allkeys) if k != reference]
    w = 2 * math.pi * np.geomspace(band_hz[0], band_hz[1], n_freq)
    T, dT = transfer_jacobian(vehicle, model_name, sens, keys, w)
    # relative sensitivity: each transfer entry normalised by its own size at that frequency
    scale = np.maximum(np.abs(T), 1e-300 + 1e-12 * np.max(np.abs(T)))
    rel = (dT / scale[None]).reshape(len(keys), -1)
    J = np.concatenate([rel.real, rel.imag], axis=1).T  # (2 nf nz nw, k)
    norms = np.linalg.norm(J, axis=0)
    Jn = J / np.where(norms > 0, norms, 1.0)
    Jn[:, norms <= 1e-12 * max(float(np.max(norms)), 1e-300)] = 0.0
    rank, excl, sv = _rank_and_exclusion(Jn, rtol)
    # only V is needed: the thin decomposition (V is still complete, k x k, while J has more rows than
    # columns; the full one would also build the (rows x rows) U, ~80 % of this function's time)
    _, _, vt = np.linalg.svd(J, full_matrices=J.shape[0] < J.shape[1])
    null = vt[rank:].T
    return IdentifiabilityResult(model_name=model_name, sensors=tuple(s.label for s in sens), keys=tuple(keys),
                                 reference=reference, rank=rank, identifiable=dict(zip(keys, map(bool, excl))),
                                 singular_values=sv, null_directions=null)


def practical_identifiability(vehicle: VehicleParams, channel: str, *, duration_s: float = 300.0,
                              speeds_kmh: Sequence[float] = (90.0,), sensor_x_m: float | None = None,
                              noise_fraction: float = 0.05, keys: Sequence[str] | None = None,
                              fs_hz: float = 100.0, fit_tilt: bool = False) -> dict[str, float]:
    """Expected standard errors of the log-multipliers for a run of a given length and speeds.

    The data layout (bins, weights) of ``duration_s`` split evenly over ``speeds_kmh`` is built
    without data; the noise is ``noise_fraction`` of the model's own signal RMS in the band, as the
    simulations of chapter 3 (eq. 3.33).

    Returns
    -------
    dict key -> standard error of the log-multiplier (``inf``: not identifiable), nuisance
    parameters profiled out.
    """
    keys = list(keys or [s.key for s in cal.CHANNEL_PARAMETERS[channel]])
    xs = vehicle.half_car_body_base_m if sensor_x_m is None else float(sensor_x_m)
    spectra = cal.ChannelSpectra(channel, fs_hz, xs)
    per = duration_s / len(speeds_kmh)
    model = cal.ChannelModel(vehicle, channel, keys, xs, fs_hz)
    for v_kmh in speeds_kmh:
        v = v_kmh / 3.6
        n = int(per * fs_hz)
        freq = np.fft.rfftfreq(n, 1.0 / fs_hz)
        lo = max(cal.FIT_BAND_HZ[0], v / cal.FIT_WAVELENGTHS_M[1])
        hi = min(cal.FIT_BAND_HZ[1], v / cal.FIT_WAVELENGTHS_M[0])
        f_sel = freq[(freq >= lo) & (freq <= hi)]
        edges = lo * (1 + cal.BIN_RELATIVE_WIDTH) ** np.arange(
            int(math.ceil(math.log(hi / lo) / math.log1p(cal.BIN_RELATIVE_WIDTH))) + 1)
        idx = np.clip(np.searchsorted(edges, f_sel, side="right") - 1, 0, edges.size - 1)
        cnt = np.bincount(idx, minlength=edges.size).astype(float)
        used = cnt > 0
        fm = np.bincount(idx, weights=f_sel, minlength=edges.size)[used] / cnt[used]
        seg = cal.Segment(v, per, 2 * math.pi * fm, cnt[used], np.zeros((fm.size, 2, 2), complex), np.ones(fm.size))
        # noise: a share of the signal RMS of each sensor
        f0 = model.spectrum(np.concatenate([np.zeros(len(keys)), [0.0, -30.0, -30.0, 0.0]]), seg)
        bw = np.gradient(fm) * 2 / fs_hz  # share of the two-sided band per bin
        rms = np.sqrt(np.maximum(np.sum(f0[:, [0, 1], [0, 1]].real * bw[:, None], axis=0), 1e-300))
        spectra.noise_floor = (float(noise_fraction * rms[0]), float(noise_fraction * rms[1]))
        spectra.segments.append(seg)
    x = np.concatenate([np.zeros(len(keys)), [0.0, math.log(spectra.noise_floor[0]),
                                              math.log(spectra.noise_floor[1]), 0.0]])
    info, names = cal.expected_information(spectra, vehicle, keys, x=x, tilt=fit_tilt)
    cov = cal.profiled_covariance(info, len(keys))
    return {k: float(math.sqrt(cov[i, i])) if np.isfinite(cov[i, i]) else math.inf for i, k in enumerate(keys)}
