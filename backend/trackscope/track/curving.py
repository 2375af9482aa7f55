"""The quasi-static curving response of a car body: the forward model of ingest and simulator.

In a curve the car body's lateral acceleration, yaw rate, roll rate, and (through the body's roll)
its vertical acceleration and pitch rate carry the response to the design curvature and cant.
:func:`quasi_static_curving` computes it from a line's geometry (anything with ``curvature_at``,
``cant_at`` and ``rail_centre_distance_m``, e.g. :class:`trackscope.track.line.Line`);
the simulator adds it to its logs, :mod:`trackscope.ingest.curves` subtracts it from measured ones.
:func:`curve_versine_mm` is the chord offset a design curve adds to an alignment versine (removed
from recording-car references, added to simulated ones).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.track.earth import G0_MPS2
from trackscope.track.versine import mid_chord_offset

__all__ = ["CurvingVehicle", "quasi_static_curving", "curve_versine_mm"]


@dataclass(frozen=True)
class CurvingVehicle:
    """The few vehicle figures the quasi-static curving response needs.

    Attributes
    ----------
    half_base_m : float
        Half the distance between the bogie centres, m (the body's yaw follows the track heading
        averaged over ``2 * half_base_m``).
    roll_coefficient : float
        Body roll relative to the track plane per unit cant deficiency (EN 14363 "s"), –:
        the body rolls outward by ``s * a_nc / g`` rad for a track-plane lateral acceleration ``a_nc``.
    roll_frequency_hz, roll_damping_ratio : float
        Natural frequency and damping of the body's suspension roll (the suspension part of the
        roll follows the quasi-static value through this second-order lag).
    """

    half_base_m: float = 6.95
    roll_coefficient: float = 0.25
    roll_frequency_hz: float = 0.9
    roll_damping_ratio: float = 0.3


def _box_mean(values: np.ndarray, step_m: float, half_m: float) -> np.ndarray:
    n = int(round(half_m / step_m))
    if n <= 0:
        return values
    k = np.ones(2 * n + 1) / (2 * n + 1)
    padded = np.pad(values, n, mode="edge")
    return np.convolve(padded, k, mode="valid")


def quasi_static_curving(
    t_s,
    chainage_m,
    speed_mps,
    line,
    direction: str = "up",
    *,
    sensor_x_m: float = 0.0,
    vehicle: CurvingVehicle | None = None,
    roll_coefficient: float | None = None,
    dynamic_roll: bool = False,
    cant_scale: float = 1.0,
    geometry_at_sensor: bool = False,
) -> dict[str, np.ndarray]:
    """Quasi-static curving response of the car body at the sensor, in the running frame.

    Vehicle frame: lateral + to the right of the running direction, vertical + up, yaw rate
    nose-right +, pitch rate nose-up +, roll + = right side down. The body's centre is
    ``sensor_x_m`` behind the sensor; its yaw follows the design heading averaged over the bogie
    base; it rolls with the cant (cant angle ``φc = asin(cant / rail-centre distance)``) and
    outward in its suspension (``φs = -s a_nc / g``, ``a_nc = v²κ cos φc - g sin φc``), so
    ``φ = φc + φs``. With ``r = v κ̄`` (curving yaw rate) the sensor fixed to the rolled body reads

    * lateral acc (gravity removed as for a level body):  ``v²κ̄ cos φ - g sin φ + x ṙ``
    * vertical acc:  ``v²κ̄ sin φ + g (cos φ - 1)``
    * yaw rate ``r cos φ``, pitch rate ``r sin φ``, roll rate ``φ̇``.

    Parameters
    ----------
    t_s, chainage_m, speed_mps : array_like, shape (n,)
        Time (s), sensor chainage (m) and speed (m/s) per sample.
    line : Line
    direction : {"up", "down"}
    sensor_x_m : float
        Sensor position forward of the body centre, m.
    vehicle : CurvingVehicle, optional
    roll_coefficient : float, optional
        Overrides ``vehicle.roll_coefficient``.
    dynamic_roll : bool
        Pass the suspension roll through the body's roll mode (second-order lag) instead of
        taking it quasi-statically; the simulator uses True.
    cant_scale : float
        Factor on the design cant (1 = as designed).
    geometry_at_sensor : bool
        The line's curvature and cant are already the body-seen values at the sensor's position
        (e.g. curves recovered from the measured yaw rate): no shift to the body centre and no
        averaging over the bogie base (the ``x ṙ`` term is kept).

    Returns
    -------
    dict of ndarray, shape (n,)
        ``acc_lateral_mps2, acc_vertical_mps2, yaw_rate_rps, pitch_rate_rps, roll_rate_rps,
        roll_rad, cant_angle_rad, curvature_1pm`` (body-seen curvature, running frame),
        ``lateral_specific_force_mps2`` (the kinematic part ``v²κ̄ cos φ + x ṙ`` without gravity),
        ``gravity_lateral_mps2`` (``-g sin φ``) and ``gravity_vertical_mps2`` (``g (cos φ - 1)``).
    """
    veh = vehicle or CurvingVehicle()
    s_coef = veh.roll_coefficient if roll_coefficient is None else float(roll_coefficient)
    t = np.asarray(t_s, dtype=float)
    c = np.asarray(chainage_m, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    sign = 1.0 if direction == "up" else -1.0
    cb = c if geometry_at_sensor else c - sign * sensor_x_m  # body centre
    half = 0.0 if geometry_at_sensor else veh.half_base_m
    lo, hi = float(np.nanmin(cb)) - half - 5, float(np.nanmax(cb)) + half + 5
    step = 0.25
    g_c = np.arange(lo, hi + step, step)
    k_grid = _box_mean(line.curvature_at(g_c), step, half)
    kappa = sign * np.interp(cb, g_c, k_grid)
    rcd = float(line.rail_centre_distance_m)
    cant = sign * cant_scale * np.interp(cb, g_c, line.cant_at(g_c))
    phi_c = np.arcsin(np.clip(cant / rcd, -1, 1))
    a_nc = v**2 * kappa * np.cos(phi_c) - G0_MPS2 * np.sin(phi_c)
    phi_s = -s_coef * a_nc / G0_MPS2
    if dynamic_roll and len(t) > 10:
        fs = 1.0 / float(np.median(np.diff(t)))
        wn = 2 * np.pi * veh.roll_frequency_hz
        b, a = scipy.signal.bilinear([wn**2], [1.0, 2 * veh.roll_damping_ratio * wn, wn**2], fs=fs)
        zi = scipy.signal.lfilter_zi(b, a) * phi_s[0]
        phi_s, _ = scipy.signal.lfilter(b, a, phi_s, zi=zi)
    phi = phi_c + phi_s
    r = v * kappa
    r_dot = np.gradient(r, t) if len(t) > 1 else np.zeros_like(r)
    phi_dot = np.gradient(phi, t) if len(t) > 1 else np.zeros_like(phi)
    kin_lat = v**2 * kappa * np.cos(phi) + sensor_x_m * r_dot
    g_lat = -G0_MPS2 * np.sin(phi)
    g_vert = G0_MPS2 * (np.cos(phi) - 1.0)
    return {
        "acc_lateral_mps2": kin_lat + g_lat,
        "acc_vertical_mps2": v**2 * kappa * np.sin(phi) + g_vert,
        "yaw_rate_rps": r * np.cos(phi),
        "pitch_rate_rps": r * np.sin(phi),
        "roll_rate_rps": phi_dot,
        "roll_rad": phi,
        "cant_angle_rad": phi_c,
        "curvature_1pm": kappa,
        "lateral_specific_force_mps2": kin_lat,
        "gravity_lateral_mps2": g_lat,
        "gravity_vertical_mps2": g_vert,
    }


def curve_versine_mm(curvature_1pm, grid_m: float, chord_m: float = 10.0) -> np.ndarray:
    """Chord offset (mm, + = right) that a design curve adds to a centreline alignment versine.

    The lateral position of the curve relative to a straight reference is the double integral of
    the curvature; its mid-chord offset is ``-c² κ / 8`` in a circular curve (``-12 500 / R`` mm
    for c = 10 m: the middle of the chord lies on the outside, i.e. to the left in a right-hand
    curve) and ramps through the transitions.

    Parameters
    ----------
    curvature_1pm : array_like, shape (k,)
        Curvature on a uniform grid, 1/m (+ = bends right).
    grid_m, chord_m : float
        Grid step and chord, m.

    Returns
    -------
    ndarray, shape (k,)
    """
    k = np.nan_to_num(np.asarray(curvature_1pm, dtype=float))
    slope = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * grid_m)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * grid_m)])
    p = mid_chord_offset(y, grid_m, chord_m) * 1e3
    bad = ~np.isfinite(p)  # near the record's ends the chord leaves the record: local circular value
    p[bad] = -(chord_m**2) * k[bad] / 8.0 * 1e3
    return p
