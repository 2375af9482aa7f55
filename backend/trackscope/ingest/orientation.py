"""Device orientation: from the phone's own axes to the vehicle axes.

The log gives raw accelerometer readings (gravity included) and angular rates in
the device's axes.  ``sensor.axes`` in the metadata says which signed device axis
points along each vehicle direction (default: phone flat, screen up, top edge
forward: lateral ``+x``, longitudinal ``+y``, vertical ``+z``).  Real mountings are
tilted by a few degrees; :func:`estimate_orientation` measures the direction of
gravity (from stopped periods, else quiet periods, else the whole-run mean) and
adds the small rotation that brings it onto the vehicle vertical.  The yaw of the
device about the vertical cannot be seen from gravity and is taken from
``sensor.axes`` as given.

Sign conventions handed on (docs/ARCHITECTURE.md): accelerations ``[lateral
(right +), longitudinal (forward +), vertical (up +)]``, kinematic (gravity
removed), m/s^2; rates ``[roll (right side down +), pitch (nose up +), yaw (nose
right +)]``, rad/s.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trackscope.ingest.reader import LogError
from trackscope.track.earth import G0_MPS2

#: Vehicle directions, in the order of the rows of the axes matrix.
VEHICLE_DIRECTIONS = ("lateral", "longitudinal", "vertical")
DEFAULT_AXES = {"lateral": "+x", "longitudinal": "+y", "vertical": "+z"}
_DEVICE_AXES = {"x": 0, "y": 1, "z": 2}

#: Below this speed a sample counts as stopped for the gravity estimate, m/s.
STOPPED_SPEED_MPS = 0.3
#: Quiet 1-s blocks: largest per-axis standard deviation of the acceleration, g.
QUIET_STD_G = 0.01
#: At least this much stopped or quiet time is needed before it is used, s.
MIN_REFERENCE_S = 2.0
#: Largest accepted angle between measured gravity and the stated vertical, degrees.
MAX_TILT_DEG = 30.0


@dataclass
class Orientation:
    """How device readings map onto vehicle axes.

    Attributes
    ----------
    rotation : numpy.ndarray, shape (3, 3)
        Device -> vehicle rotation (proper, det = +1) applied to the specific force
        ``f_dev = sign * acc_g`` and to the rate vector; rows are vehicle
        ``[lateral, longitudinal, vertical]``.
    tilt_roll_deg : float
        Measured roll of the device relative to the stated mounting, right side down +, degrees.
    tilt_pitch_deg : float
        Measured pitch relative to the stated mounting, nose (device forward axis) up +, degrees.
    convention : str
        ``"ios"`` (readings are −specific force / g) or ``"android"`` (+specific force / g).
    method : str
        Where gravity was measured: ``"stopped"``, ``"quiet"`` or ``"mean"``.
    tilt_deg : float
        Total angle between measured gravity and the stated vertical, degrees.
    gravity_g : float
        Magnitude of the measured gravity reaction, g (1.0 for a perfect sensor);
        subtracted from the vertical so that its DC offset is removed.
    n_reference : int
        Number of samples used for the gravity estimate.
    axes_matrix : numpy.ndarray, shape (3, 3)
        The nominal signed permutation from ``sensor.axes`` (before the tilt).
    convention_inferred : bool
        True when ``sensor.acc_convention`` was absent and the sign of gravity decided.
    gyro_bias_rps : numpy.ndarray, shape (3,)
        Device-axis rate bias measured in the reference (stopped/quiet) samples and
        removed; zeros for the ``"mean"`` method.
    warnings : list of str
    yaw_offset_deg : float
        Heading offset about the vertical removed from ``rotation`` (see
        :func:`estimate_yaw_offset`), degrees; 0 when none was applied.
    yaw : dict
        The heading-offset estimate (``yaw_offset_deg``, ``sigma_deg``, ``gain``, ``n_pairs``,
        ``trusted``, ``applied``), empty when not attempted.
    """

    rotation: np.ndarray
    tilt_roll_deg: float
    tilt_pitch_deg: float
    convention: str
    method: str
    tilt_deg: float = 0.0
    gravity_g: float = 1.0
    n_reference: int = 0
    axes_matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    convention_inferred: bool = False
    gyro_bias_rps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    warnings: list[str] = field(default_factory=list)
    yaw_offset_deg: float = 0.0
    yaw: dict = field(default_factory=dict)

    @property
    def sign(self) -> float:
        """Factor turning readings into specific force: −1 for iOS, +1 for Android."""
        return -1.0 if self.convention == "ios" else 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (angles in degrees)."""
        return {
            "tilt_roll_deg": round(float(self.tilt_roll_deg), 3),
            "tilt_pitch_deg": round(float(self.tilt_pitch_deg), 3),
            "tilt_deg": round(float(self.tilt_deg), 3),
            "convention": self.convention,
            "convention_inferred": bool(self.convention_inferred),
            "method": self.method,
            "gravity_g": round(float(self.gravity_g), 5),
            "n_reference": int(self.n_reference),
            "gyro_bias_rps": [float(v) for v in self.gyro_bias_rps],
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "yaw_offset_deg": round(float(self.yaw_offset_deg), 3),
            "yaw": dict(self.yaw),
        }


def axes_matrix(axes: dict | None) -> np.ndarray:
    """Signed permutation matrix from ``sensor.axes``.

    Parameters
    ----------
    axes : dict or None
        ``{"lateral": "+x", "longitudinal": "+y", "vertical": "+z"}``-style mapping of
        each vehicle direction to a signed device axis (``"x"`` means ``"+x"``).
        None gives the default flat mounting.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        ``M`` with ``vehicle = M @ device`` (rows lateral, longitudinal, vertical).

    Raises
    ------
    LogError
        Missing or unknown direction, bad axis name, an axis used twice, or a
        mirror-image mapping (not a proper rotation).
    """
    if axes is None:
        axes = DEFAULT_AXES
    if not isinstance(axes, dict):
        raise LogError("sensor.axes must be an object like "
                       '{"lateral": "+x", "longitudinal": "+y", "vertical": "+z"}')
    unknown = sorted(set(axes) - set(VEHICLE_DIRECTIONS))
    if unknown:
        raise LogError(f"sensor.axes: unknown direction {unknown[0]!r} "
                       "(use lateral, longitudinal, vertical)")
    missing = [d for d in VEHICLE_DIRECTIONS if d not in axes]
    if missing:
        raise LogError(f"sensor.axes: direction {missing[0]} missing")
    m = np.zeros((3, 3))
    used: dict[str, str] = {}
    for row, direction in enumerate(VEHICLE_DIRECTIONS):
        spec = axes[direction]
        text = spec.strip().lower() if isinstance(spec, str) else ""
        if len(text) == 1:
            text = "+" + text
        if len(text) != 2 or text[0] not in "+-" or text[1] not in _DEVICE_AXES:
            raise LogError(f"sensor.axes.{direction}: {spec!r} is not one of +x, -x, +y, -y, +z, -z")
        if text[1] in used:
            raise LogError(f"sensor.axes: device axis {text[1]} is used twice "
                           f"({used[text[1]]} and {direction})")
        used[text[1]] = direction
        m[row, _DEVICE_AXES[text[1]]] = 1.0 if text[0] == "+" else -1.0
    if np.linalg.det(m) < 0:
        raise LogError("sensor.axes is a mirror image, not a proper rotation: "
                       "lateral × longitudinal must equal vertical (flip the sign of one axis)")
    return m


def check_sensor_metadata(sensor: Any) -> tuple[np.ndarray, str | None]:
    """Validate the ``sensor`` object of the metadata.

    Parameters
    ----------
    sensor : dict or None

    Returns
    -------
    axes : numpy.ndarray, shape (3, 3)
        See :func:`axes_matrix`.
    convention : str or None
        ``"ios"``, ``"android"`` or None (to be inferred).

    Raises
    ------
    LogError
        For a malformed ``sensor`` object.
    """
    if sensor is None:
        return axes_matrix(None), None
    if not isinstance(sensor, dict):
        raise LogError("metadata sensor must be an object")
    on = sensor.get("on", "car_body")
    if on not in ("car_body", "front_bogie"):
        raise LogError(f"sensor.on: {on!r} is not car_body or front_bogie")
    if "x_m" in sensor and sensor["x_m"] is not None:
        x = sensor["x_m"]
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x):
            raise LogError(f"sensor.x_m: {x!r} is not a number of metres")
    conv = sensor.get("acc_convention")
    if conv is not None:
        if not isinstance(conv, str) or conv.strip().lower() not in ("ios", "android"):
            raise LogError(f"sensor.acc_convention: {conv!r} is not ios or android")
        conv = conv.strip().lower()
    return axes_matrix(sensor.get("axes")), conv


def gravity_check(mean_acc_g: np.ndarray, m: np.ndarray, convention: str | None) -> tuple[str, list[str]]:
    """Check that gravity lies along the stated vertical; infer or check the convention.

    Parameters
    ----------
    mean_acc_g : numpy.ndarray, shape (3,)
        Mean raw reading in device axes, g.
    m : numpy.ndarray, shape (3, 3)
        Axes matrix (:func:`axes_matrix`).
    convention : str or None
        Declared convention, or None to infer.

    Returns
    -------
    convention : str
        ``"ios"`` or ``"android"``.
    errors : list of str
        Empty when consistent.
    """
    errors: list[str] = []
    norm = float(np.linalg.norm(mean_acc_g))
    vert = float((m @ mean_acc_g)[2])
    inferred = "android" if vert > 0 else "ios"
    if norm <= 0 or abs(vert) < np.cos(np.radians(MAX_TILT_DEG)) * norm:
        axis = "xyz"[int(np.argmax(np.abs(m[2])))]
        sign = "+" if m[2].sum() > 0 else "-"
        shown = ", ".join(f"{v:+.2f}" for v in mean_acc_g)
        angle = np.degrees(np.arccos(min(1.0, abs(vert) / norm))) if norm > 0 else 90.0
        errors.append(
            f"gravity is {angle:.0f}° away from the vertical axis {sign}{axis} given by sensor.axes "
            f"(mean reading ({shown}) g along device x, y, z): check sensor.axes"
        )
        return convention or inferred, errors
    if convention is not None and convention != inferred:
        expect = "−1" if convention == "ios" else "+1"
        errors.append(
            f"sensor.acc_convention {convention!r} contradicts the data: gravity reads {vert:+.2f} g "
            f"along the vertical axis, where an {convention} device reads about {expect} g"
        )
    return convention or inferred, errors


def _rotate_rows(x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``x @ r.T`` for x of shape (n, 3), written out (a BLAS call for a 3x3 is slower and threads)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.empty_like(x)
    for i in range(3):
        out[:, i] = r[i, 0] * x[:, 0] + r[i, 1] * x[:, 1] + r[i, 2] * x[:, 2]
    return out


def _rotation_onto_z(g_unit: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``g_unit`` onto (0, 0, 1) (Rodrigues)."""
    ez = np.array([0.0, 0.0, 1.0])
    axis = np.cross(g_unit, ez)
    s = float(np.linalg.norm(axis))
    c = float(np.dot(g_unit, ez))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def _quiet_mask(f: np.ndarray, fs_hz: float) -> np.ndarray:
    """Samples in 1-s blocks whose acceleration std is below :data:`QUIET_STD_G` on every axis."""
    n = f.shape[0]
    block = max(int(round(fs_hz)), 1)
    nb = n // block
    mask = np.zeros(n, dtype=bool)
    if nb == 0:
        return mask
    std = f[: nb * block].reshape(nb, block, 3).std(axis=1).max(axis=1)
    quiet = std < QUIET_STD_G
    mask[: nb * block] = np.repeat(quiet, block)
    return mask


#: Whole-run mean method: warn when curving could bias the roll by more than this, degrees.
MEAN_DOUBT_DEG = 0.3


def _mean_vehicle_acc(speed_mps, gyro_nominal: np.ndarray, fs_hz: float):
    """Mean longitudinal acceleration (net speed change / time) and mean centripetal v·yaw_rate, m/s^2.

    Returns (None, None) without a usable speed series (less than half of it known).
    """
    if speed_mps is None:
        return None, None
    sp = np.asarray(speed_mps, dtype=np.float64)
    known = np.flatnonzero(np.isfinite(sp))
    if known.size < 0.5 * sp.size or known.size < 2:
        return None, None
    v = np.interp(np.arange(sp.size), known, sp[known])
    duration = sp.size / fs_hz
    a_lon = float(v[known[-1]] - v[known[0]]) / duration
    yaw = -gyro_nominal[:, 2]  # nose right +
    a_lat = float(np.mean(v * yaw))
    return a_lon, a_lat


def estimate_orientation(
    acc_g: np.ndarray,
    gyro_rps: np.ndarray,
    fs_hz: float,
    metadata_sensor: dict | None = None,
    speed_mps: np.ndarray | None = None,
) -> Orientation:
    """Estimate the device tilt from gravity and build the device -> vehicle rotation.

    Gravity is measured, in order of preference, over stopped samples (speed below
    :data:`STOPPED_SPEED_MPS`, at least :data:`MIN_REFERENCE_S` of them), over quiet
    1-s blocks (acceleration std below :data:`QUIET_STD_G`), or as the whole-run mean.

    Parameters
    ----------
    acc_g : numpy.ndarray, shape (n, 3)
        Raw accelerometer readings in device axes (gravity included), g.
    gyro_rps : numpy.ndarray, shape (n, 3)
        Angular rates in device axes, rad/s.
    fs_hz : float
        Sample rate, Hz (for the quiet-block length).
    metadata_sensor : dict, optional
        The metadata ``sensor`` object (``axes``, ``acc_convention``).
    speed_mps : numpy.ndarray, shape (n,), optional
        Speed at each sample (NaN where unknown), m/s, for the stopped periods.

    Returns
    -------
    Orientation

    Raises
    ------
    LogError
        For a malformed ``sensor`` object, gravity more than :data:`MAX_TILT_DEG` off
        the stated vertical, or a declared convention contradicting the data.
    """
    acc_g = np.asarray(acc_g, dtype=np.float64)
    gyro_rps = np.asarray(gyro_rps, dtype=np.float64)
    m, declared = check_sensor_metadata(metadata_sensor)
    convention, errors = gravity_check(acc_g.mean(axis=0), m, declared)
    if errors:
        raise LogError(errors[0])
    sign = -1.0 if convention == "ios" else 1.0
    f_nominal = _rotate_rows(sign * acc_g, m)  # specific force, nominal vehicle axes, g

    n = acc_g.shape[0]
    min_n = int(MIN_REFERENCE_S * fs_hz)
    method, ref = "mean", np.ones(n, dtype=bool)
    if speed_mps is not None:
        sp = np.asarray(speed_mps, dtype=np.float64)
        stopped = np.isfinite(sp) & (sp < STOPPED_SPEED_MPS)
        if np.count_nonzero(stopped) >= min_n:
            method, ref = "stopped", stopped
    if method == "mean":
        quiet = _quiet_mask(f_nominal, fs_hz)
        if np.count_nonzero(quiet) >= min_n:
            method, ref = "quiet", quiet

    g = f_nominal[ref].mean(axis=0)
    a_lat_mean = None
    if method == "mean":
        a_lon_mean, a_lat_mean = _mean_vehicle_acc(speed_mps, _rotate_rows(gyro_rps, m), fs_hz)
        if a_lon_mean is not None:
            # The run's net speed change is a known mean longitudinal acceleration: not gravity.
            g = g - np.array([0.0, a_lon_mean / G0_MPS2, 0.0])
    g_norm = float(np.linalg.norm(g))
    g_unit = g / g_norm
    r_tilt = _rotation_onto_z(g_unit)
    rotation = r_tilt @ m
    tilt_deg = float(np.degrees(np.arccos(np.clip(g_unit[2], -1.0, 1.0))))
    # Device nose up -> its forward axis points partly up -> gravity reaction has a +lon part;
    # device right side down -> its right axis points partly down -> a −lat part.
    pitch_deg = float(np.degrees(np.arcsin(np.clip(g_unit[1], -1.0, 1.0))))
    roll_deg = float(np.degrees(np.arcsin(np.clip(-g_unit[0], -1.0, 1.0))))
    bias = gyro_rps[ref].mean(axis=0) if method != "mean" else np.zeros(3)

    warnings: list[str] = []
    if tilt_deg > 10.0:
        warnings.append(f"the device is tilted {tilt_deg:.1f}° from the mounting in sensor.axes; "
                        "corrected, but check the mounting")
    if abs(g_norm - 1.0) > 0.03:
        warnings.append(f"gravity reads {g_norm:.3f} g: the accelerometer scale looks off by "
                        f"{(g_norm - 1.0) * 100:+.1f} %")
    if method == "mean":
        if a_lat_mean is None:
            warnings.append("no stopped or quiet period found: the tilt is estimated from the "
                            "whole-run mean acceleration (less accurate)")
        elif np.degrees(abs(a_lat_mean) / G0_MPS2) > MEAN_DOUBT_DEG:
            warnings.append(f"no stopped or quiet period found: the tilt is estimated from the whole-run mean, "
                            f"which includes curving (mean centripetal acceleration {a_lat_mean:+.2f} m/s²): "
                            f"the roll may be off by up to {np.degrees(abs(a_lat_mean) / G0_MPS2):.1f}°")
    return Orientation(
        rotation=rotation, tilt_roll_deg=roll_deg, tilt_pitch_deg=pitch_deg, convention=convention,
        method=method, tilt_deg=tilt_deg, gravity_g=g_norm, n_reference=int(np.count_nonzero(ref)),
        axes_matrix=m, convention_inferred=declared is None, gyro_bias_rps=bias, warnings=warnings,
    )


def to_vehicle_axes(
    acc_g: np.ndarray, gyro_rps: np.ndarray, orientation: Orientation
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate device readings to vehicle axes and remove gravity.

    Parameters
    ----------
    acc_g : numpy.ndarray, shape (n, 3)
        Raw accelerometer readings in device axes, g.
    gyro_rps : numpy.ndarray, shape (n, 3)
        Angular rates in device axes, rad/s.
    orientation : Orientation

    Returns
    -------
    acc_vehicle_mps2 : numpy.ndarray, shape (n, 3)
        Kinematic acceleration ``[lateral (right +), longitudinal (forward +),
        vertical (up +)]``, m/s^2: rotated specific force minus the measured gravity
        reaction (``gravity_g`` along the vertical).
    gyro_vehicle_rps : numpy.ndarray, shape (n, 3)
        ``[roll (right side down +), pitch (nose up +), yaw (nose right +)]``, rad/s,
        with the measured rate bias removed.
    """
    r = orientation.rotation
    f = _rotate_rows(orientation.sign * np.asarray(acc_g, dtype=np.float64), r)
    f[:, 2] -= orientation.gravity_g
    acc = f * G0_MPS2
    w = _rotate_rows(np.asarray(gyro_rps, dtype=np.float64) - orientation.gyro_bias_rps, r)
    # Right-hand rates about (lateral, longitudinal, vertical): about lateral = nose up,
    # about longitudinal (forward) = right side down, about vertical (up) = nose LEFT.
    gyro = np.column_stack([w[:, 1], w[:, 0], -w[:, 2]])
    return acc, gyro


#: Heading offset: apply only when at least this large, degrees, and 3 standard deviations.
MIN_YAW_OFFSET_DEG = 1.0
#: Heading offset: trusted only when its standard deviation is below this, degrees.
MAX_YAW_SIGMA_DEG = 2.0
#: Heading offset: trusted only when the variance of the along-track speed changes explained by
#: the acceleration is at least this multiple of the unexplained (GNSS noise) variance.
MIN_YAW_SNR = 1.0
#: Heading trials for removing the centripetal part from a turned device's axes, degrees.
YAW_TRIAL_STEP_DEG = 10.0
#: Newey-West lags (GNSS pairs) for the serial correlation of the residuals across the direction.
YAW_HAC_LAGS = 5


def _yaw_regression(x: np.ndarray, y: np.ndarray) -> dict[str, float] | None:
    """Direction and scale of the integrated horizontal acceleration that follows the GNSS speed changes.

    The acceleration ``x`` (n, 2) is accurate, the speed changes ``y`` (n,) carry the GNSS noise:
    the direction is the least-squares one ``(sin psi, cos psi) ∝ x.T @ y`` and the gain
    ``|x.T @ y| / y @ y``. The angle's standard deviation comes from the residual across the
    direction, ``Var(sum x_across y) / (sum x_along y)^2``, the variance of the sum taken as the
    larger of the independent-sample and a Newey-West (:data:`YAW_HAC_LAGS` lags) estimate, so
    that serially correlated residuals (a curve, a gradient) are not counted as independent
    samples. ``snr = r^2 / (1 - r^2)``, ``r`` the correlation of the along-track part with ``y``:
    the variance of the speed changes the acceleration explains over the variance it does not
    (the GNSS noise floor). Returns None when there is no signal at all.
    """
    n = y.size
    syy = float(y @ y)
    s_xy = x.T @ y
    if syy <= 0 or not np.any(s_xy):
        return None
    psi = float(np.arctan2(s_xy[0], s_xy[1]))
    along = x[:, 0] * np.sin(psi) + x[:, 1] * np.cos(psi)
    across = x[:, 0] * np.cos(psi) - x[:, 1] * np.sin(psi)
    s_along = float(along @ y)  # = |x.T @ y| > 0
    z = across * y
    var_iid = float(z @ z)
    var_hac = var_iid
    for lag in range(1, min(YAW_HAC_LAGS, n - 1) + 1):
        var_hac += 2.0 * (1.0 - lag / (YAW_HAC_LAGS + 1.0)) * float(z[lag:] @ z[:-lag])
    sigma = float(np.sqrt(max(var_iid, var_hac))) / s_along
    saa = float(along @ along)
    r2 = min(s_along * s_along / (saa * syy), 1.0 - 1e-12) if saa > 0 else 0.0
    return {"psi_rad": psi, "gain": s_along / syy, "sigma_rad": sigma, "snr": r2 / (1.0 - r2),
            "noise_mps": float(np.sqrt(syy * (1.0 - r2) / n))}


def estimate_yaw_offset(
    acc_vehicle_mps2: np.ndarray,
    t_s: np.ndarray,
    gnss_t_s: np.ndarray,
    gnss_speed_mps: np.ndarray,
    *,
    yaw_rate_rps: np.ndarray | None = None,
    gap_s: float = 0.5,
) -> dict[str, Any]:
    """Heading offset of the device about the vertical, from speed changes.

    Gravity says nothing about the device's yaw. But when the train accelerates or brakes,
    the horizontal acceleration points along the track: if the true forward acceleration
    ``a`` appears as ``(a sin psi, a cos psi)`` on the (lateral, longitudinal) axes, the
    device's forward axis is rotated by ``psi`` (to the left, seen from above, for psi > 0)
    from the running direction. Over consecutive GNSS fixes (at most 1.5 s apart, no IMU gap
    between, moving) the speed change ``dv`` is regressed on the integrated horizontal
    acceleration ``(x_lat, x_lon)`` (:func:`_yaw_regression`): ``dv ≈ (x_lat sin psi +
    x_lon cos psi) / gain``.

    Curving: the centripetal acceleration ``v * yaw_rate`` is large (≈1 m/s² at 90 km/h in an
    R 600 m curve) and, integrated over the few seconds of a curve, can match the GNSS speed
    noise by chance; then a constant-speed run reads as a device turned by ±90°. It is removed
    before the regression (from the gyro yaw rate and the GNSS speed), along the device's reading
    of the vehicle lateral at a trial heading; the heading kept is a self-consistent one (the
    fitted direction returns the trial one, :data:`YAW_TRIAL_STEP_DEG` grid, then iterated),
    the best-correlated if several, so that a turned device in a curve is handled too.
    The estimate is only ``trusted`` when the speed changes are well above the GNSS noise:
    ``gain`` within 0.7-1.3, ``sigma_deg`` (from the residuals of ``dv``, robust to their
    serial correlation) at most :data:`MAX_YAW_SIGMA_DEG`, and ``snr`` (variance of the
    explained ``dv`` / residual variance) at least :data:`MIN_YAW_SNR`.

    Parameters
    ----------
    acc_vehicle_mps2 : numpy.ndarray, shape (n, 3)
        Kinematic acceleration after the tilt correction, ``[lat, lon, vert]``, m/s^2.
    t_s : numpy.ndarray, shape (n,)
        Sample times, s.
    gnss_t_s, gnss_speed_mps : numpy.ndarray, shape (m,)
        Valid GNSS speed fixes (s, m/s), increasing time.
    yaw_rate_rps : numpy.ndarray, shape (n,), optional
        Vehicle yaw rate (nose right +), rad/s, for the centripetal acceleration. Without it
        curving is not removed (and a curve can only make the estimate less trusted).
    gap_s : float
        Time step treated as a gap, s.

    Returns
    -------
    dict
        ``yaw_offset_deg`` (None if not identifiable), ``sigma_deg``, ``gain`` (acceleration
        scale relative to GNSS, ~1), ``snr``, ``noise_mps`` (residual SD of ``dv``, m/s),
        ``n_pairs``, ``trusted`` (bool).
    """
    out: dict[str, Any] = {"yaw_offset_deg": None, "sigma_deg": None, "gain": None, "snr": None,
                           "noise_mps": None, "n_pairs": 0, "trusted": False}
    t = np.asarray(t_s, float)
    a = np.asarray(acc_vehicle_mps2, float)
    gt = np.asarray(gnss_t_s, float)
    gv = np.asarray(gnss_speed_mps, float)
    if t.size < 2 or gt.size < 40:
        return out
    dt = np.diff(t)
    gap = dt >= gap_s
    piece = np.concatenate([[0], np.cumsum(gap)])
    inside = (gt >= t[0]) & (gt <= t[-1])
    gt, gv = gt[inside], gv[inside]
    if gt.size < 40:
        return out
    if yaw_rate_rps is not None:
        centripetal = np.interp(t, gt, gv) * np.asarray(yaw_rate_rps, float)  # right +, m/s^2
    else:
        centripetal = np.zeros(t.size)

    def cumulative(signal: np.ndarray) -> np.ndarray:
        inc = 0.5 * (signal[1:] + signal[:-1]) * dt
        inc[gap] = 0.0
        return np.concatenate([[0.0], np.cumsum(inc)])

    cum_lat, cum_lon, cum_c = cumulative(a[:, 0]), cumulative(a[:, 1]), cumulative(centripetal)
    pc = piece[np.clip(np.searchsorted(t, gt), 0, t.size - 1)]
    pair = (np.diff(gt) <= 1.5) & (np.diff(pc) == 0) & (np.maximum(gv[1:], gv[:-1]) > 1.0)
    n = int(np.count_nonzero(pair))
    out["n_pairs"] = n
    if n < 40:
        return out
    y = np.diff(gv)[pair]

    def over_pairs(cum: np.ndarray) -> np.ndarray:
        return (np.interp(gt[1:], t, cum) - np.interp(gt[:-1], t, cum))[pair]

    x_lat, x_lon, x_c = over_pairs(cum_lat), over_pairs(cum_lon), over_pairs(cum_c)
    def fit_at(trial_rad: float) -> dict[str, float] | None:
        # the centripetal part lies along the device's reading of the vehicle lateral, (cos, -sin)
        return _yaw_regression(np.column_stack([x_lat - x_c * np.cos(trial_rad),
                                                x_lon + x_c * np.sin(trial_rad)]), y)

    fit = fit_at(0.0)
    if fit is not None and np.any(x_c):
        # A turned device reads the centripetal part on other axes: find the heading at which
        # removing it is self-consistent (the fitted direction returns the trial one); among
        # several, the one whose along-track part follows the speed changes best.
        best = None
        for trial in np.radians(np.arange(-180.0, 180.0, YAW_TRIAL_STEP_DEG)):
            f = fit_at(trial)
            if f is None:
                continue
            miss = abs((f["psi_rad"] - trial + np.pi) % (2 * np.pi) - np.pi)
            if miss <= np.radians(YAW_TRIAL_STEP_DEG) and (best is None or f["snr"] > best["snr"]):
                best = f
        if best is not None:
            for _ in range(3):  # settle onto the fixed point
                nxt = fit_at(best["psi_rad"])
                if nxt is None:
                    break
                best = nxt
            fit = best
    if fit is None:
        return out
    sigma_deg = float(np.degrees(fit["sigma_rad"]))
    out.update(yaw_offset_deg=float(np.degrees(fit["psi_rad"])), sigma_deg=sigma_deg, gain=fit["gain"],
               snr=fit["snr"], noise_mps=fit["noise_mps"])
    out["trusted"] = bool(0.7 <= fit["gain"] <= 1.3 and sigma_deg <= MAX_YAW_SIGMA_DEG
                          and fit["snr"] >= MIN_YAW_SNR)
    return out


def with_yaw_offset(orientation: Orientation, yaw_offset_deg: float) -> Orientation:
    """A copy of ``orientation`` whose rotation also removes a heading offset.

    Parameters
    ----------
    orientation : Orientation
    yaw_offset_deg : float
        ``psi`` from :func:`estimate_yaw_offset`, degrees.

    Returns
    -------
    Orientation
        ``rotation = R_yaw @ rotation`` with ``R_yaw`` the rotation about the vertical that takes
        the measured running direction ``(sin psi, cos psi, 0)`` onto ``(0, 1, 0)``.
    """
    p = np.radians(yaw_offset_deg)
    r_yaw = np.array([[np.cos(p), -np.sin(p), 0.0], [np.sin(p), np.cos(p), 0.0], [0.0, 0.0, 1.0]])
    return dataclasses.replace(orientation, rotation=r_yaw @ orientation.rotation,
                               yaw_offset_deg=float(yaw_offset_deg),
                               warnings=list(orientation.warnings))
