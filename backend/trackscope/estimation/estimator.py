"""Profile estimation of one channel: measurements in time -> band-limited profile in distance.

Approach (a) (dissertation sections 2.3.1 and 3.2): the vehicle model is augmented with the profile
``r``, its slope ``r'`` and its second derivative ``r''`` (a random walk) per input; a Kalman filter
followed by a fixed-interval Rauch-Tung-Striebel smoother estimates ``r''`` (observable from
accelerometers and gyros) in time; ``r''`` is integrated twice with drift control, resampled from
time to the distance grid of the track point each input was on, the front and rear inputs are
combined, and the result is band-limited with the spec's defined filter
(:func:`trackscope.track.filters.bandpass_distance`).

Tuning (docs/estimation-filter.md has the derivations and the measured effect of each choice)
----------------------------------------------------------------------------------------------
``S`` (the regulariser, eq. 3.9): continuous density ``q`` of the white jerk ``r''' = w`` that drives
the ``r''`` random walk, derived from the FRA PSD of the chosen class at the running speed (a
random walk has a flat jerk spectrum; ``q`` is the geometric mean over the analysed band of
``pi * omega^6 * G(omega / v) / v``), times ``options.regulariser``.  It grows with ``v^5`` so it is
recomputed per speed class.
``R``: sensor noise variances (``accel_noise_mps2``, ``rate_noise_rps``), or, when not given,
estimated from the high-frequency floor of each measured signal (median Welch level between 70 %
and 95 % of Nyquist, where the car-body response to the track is negligible).
``Q`` (model error): a small white acceleration on every mechanical DOF,
``options.model_error`` times the accelerometer noise variance per second.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.estimation import kalman
from trackscope.estimation.models import MechanicalModel, build_model
from trackscope.estimation.params import VehicleParams
from trackscope.estimation.statespace import (
    Sensor,
    StateSpace,
    build_state_space,
    discrete_process_noise,
    discretize,
)
from trackscope.track.filters import bandpass_distance, resample_to_grid
from trackscope.track.runs import finite_runs, mask_runs
from trackscope.track.psd import fra_psd, welch_density

__all__ = [
    "EstimatorOptions",
    "ChannelEstimate",
    "ChannelModel",
    "NoiseModel",
    "build_channel_model",
    "measurement_noise",
    "process_noise",
    "estimate_channel",
    "jerk_density",
    "noise_floor",
]

CHANNELS = ("vertical", "lateral")
FORMULATIONS = ("a", "b", "conventional")
MODELS = ("4dof", "6dof")
METHODS = ("fast", "reference")


@dataclass(frozen=True)
class EstimatorOptions:
    """Options of :func:`estimate_channel` (defaults are the documented analysis defaults).

    Attributes
    ----------
    formulation : str
        ``"a"`` (Approach (a), default), ``"b"`` (Approach (b): first-derivative state vector fed
        with differentiated measurements) or ``"conventional"`` (ASKF, ``r`` and ``r'`` random
        walks; the profile is integrated from the estimated ``r'``).
    model : str
        ``"4dof"`` (car body bounce/pitch or sway/yaw + two bogies, one averaged input per bogie)
        or ``"6dof"`` (adds bogie pitch/yaw; one input per axle).
    band_m : (float, float)
        Output wavelength band, m (spec default 6-60 m).
    grid_m : float
        Distance grid, m.
    accel_noise_mps2, rate_noise_rps : float or None
        Standard deviation of the accelerometer / gyro noise (white, per sample).  ``None``:
        estimated from each signal's high-frequency floor (:func:`noise_floor`).
    track_class : int
        FRA class (4 worst .. 6) whose PSD sets the prior strength ``S`` of ``r''``.
    psd_convention : str
        ``"dissertation"`` (Table 3.2) or ``"fra-standard"`` for ``track_class``.
    regulariser : float
        Multiplier on the FRA-derived ``S`` (1 = use the PSD as is).
    model_error : float
        Mechanical process noise: white acceleration density on every DOF equal to
        ``model_error * accel_noise_variance`` per second (absorbs model error such as the bogie
        pitch a 4DOF model lacks).
    method : str
        ``"fast"`` (steady-state filter + smoother, :func:`kalman.kalman_rts_fast`) or
        ``"reference"`` (filterpy, :func:`kalman.kalman_rts_reference`; memory ``O(n nx^2)``).
    min_speed_mps : float
        Below this speed the estimate is NaN (stops, creeping); stretches between such samples are
        analysed separately.
    min_piece_s : float
        Moving stretches shorter than this are not analysed (NaN).
    speed_class_ratio : float
        A moving stretch whose speed varies by more than this ratio is split into speed classes,
        each with its own ``S`` (and steady-state gains).
    drift_highpass_m : float
        Drift control: wavelength of the zero-phase 2nd-order high-pass applied in time (at the
        stretch's median speed) before and after each integration; far above the band's long end.
    combine_axles : bool
        Average the front-input estimate with the rear-input estimate shifted by the input
        spacing (both describe the same track point).
    wheelbase_deconvolution : bool
        4DOF only: the averaged bogie input is ``(r(x + l_t) + r(x - l_t)) / 2``; undo that
        moving average inside the band (``1 / cos(2 pi l_t / lambda)``, regularised) so the output
        is the point profile under the sensor rather than the bogie mean.
    transient_steps : int
        Start-up samples of the exact time-varying filter in the fast path (upper bound).
    edge_trim_s : float
        Time dropped at both ends of every moving stretch (per input, before resampling): the
        smoothed ``r''`` is poorly determined there and the double integration amplifies it.
    device_accel_noise_mps2, device_rate_noise_rps : float
        Upper bound of a noise level estimated from the high-frequency floor: a smartphone-class
        MEMS IMU (accelerometer ~150-250 ug/sqrt(Hz), gyro ~0.005-0.01 deg/s/sqrt(Hz)) stays
        below these RMS values at 100 Hz.  The floor can only over-estimate the noise (real
        response adds to it), which it does on a bogie: up to Nyquist the bogie follows
        the short-wavelength track input.
    min_noise_fraction : float
        Lower bound of every sensor's noise standard deviation as a fraction of the signal's
        standard deviation (a model-error floor; applies to given and estimated levels).
    edge_taper_s : float
        When several inputs cover a track point, an input's weight ramps up linearly over this
        time from its own record start (and down towards its end): near a record end the
        smoother has little data for that input, while another input saw the point well inside
        its record.
    b_measurement : str
        Formulation ``"b"``: ``"states"`` (default; the raw accelerations and rates are components
        of the derivative state vector) or ``"derivative"`` (eq. 2.11 read literally: the
        measurements are differentiated in time, jerk and angular acceleration, which amplifies
        the sensor noise by ``1 / (sqrt(2) dt)``).
    """

    formulation: str = "a"
    model: str = "4dof"
    band_m: tuple[float, float] = (6.0, 60.0)
    grid_m: float = 0.25
    accel_noise_mps2: float | None = None
    rate_noise_rps: float | None = None
    track_class: int = 4
    psd_convention: str = "dissertation"
    regulariser: float = 1.0
    model_error: float = 1e-4
    method: str = "fast"
    min_speed_mps: float = 3.0
    min_piece_s: float = 10.0
    speed_class_ratio: float = 1.25
    drift_highpass_m: float = 300.0
    combine_axles: bool = True
    wheelbase_deconvolution: bool = True
    transient_steps: int = 20000
    b_measurement: str = "states"
    edge_trim_s: float = 0.0
    edge_taper_s: float = 5.0
    min_noise_fraction: float = 0.03
    initial_uncertainty: float = 1.0
    device_accel_noise_mps2: float = 0.03
    device_rate_noise_rps: float = 0.002

    def __post_init__(self) -> None:
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {self.formulation!r}")
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        short, long = sorted(self.band_m)
        if not (0 < short < long):
            raise ValueError(f"band_m must be two positive wavelengths, got {self.band_m!r}")
        if self.drift_highpass_m <= long:
            raise ValueError("drift_highpass_m must be longer than the band's long wavelength")
        if not (self.regulariser > 0 and self.grid_m > 0 and self.min_speed_mps > 0):
            raise ValueError("regulariser, grid_m and min_speed_mps must be > 0")


@dataclass
class ChannelEstimate:
    """Result of :func:`estimate_channel`.

    Attributes
    ----------
    distance_m : ndarray (k,)
        Grid of the sensor's travelled distance, m (multiples of ``grid_m``).
    profile_mm : ndarray (k,)
        Band-limited irregularity of the track point that was below the sensor when the sensor's
        distance was ``distance_m`` (the lever between the sensor and each model input is taken
        out), mm; NaN where the speed was too low or the stretch too short.
    speed_mps : ndarray (k,)
        Speed at that point, m/s (NaN outside the measured range).
    diagnostics : dict
        Details: noise levels used and their source, ``S`` per speed class, per-piece filter info,
        input weights and observable fractions, timings (all JSON-able), and the band-limited
        profile of each input separately (``inputs_mm``: ndarray per input, same grid).
    """

    distance_m: np.ndarray
    profile_mm: np.ndarray
    speed_mps: np.ndarray
    diagnostics: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# tuning helpers
# --------------------------------------------------------------------------------------------
def jerk_density(speed_mps: float, band_m=(6.0, 60.0), fra_class: int = 4, kind: str = "vertical",
                 convention: str = "dissertation") -> float:
    """Density ``q`` of the white jerk ``r''' = w`` that matches an FRA PSD over a band.

    A random walk ``r''`` has a flat jerk spectrum: its one-sided PSD per rad/s is ``q / pi`` for
    ``E[w(t) w(s)] = q delta(t - s)``.  The FRA profile seen at speed ``v`` has the jerk PSD
    ``omega^6 G(omega / v) / v`` (``G`` one-sided per rad/m).  The two are matched in the geometric
    mean over the band (``omega = 2 pi v / lambda``), i.e. in log-average.

    Parameters
    ----------
    speed_mps : float
        Running speed, m/s (> 0).
    band_m : (float, float)
        Wavelength band, m.
    fra_class : int
    kind : {"vertical", "lateral"}
    convention : {"dissertation", "fra-standard"}

    Returns
    -------
    float
        ``q`` in (m/s^3)^2 / Hz (i.e. m^2 s^-5); scales as ``v^5`` where ``G ~ Omega^-4``.
    """
    v = float(speed_mps)
    if not v > 0:
        raise ValueError("speed_mps must be > 0")
    short, long = sorted(band_m)
    om = np.geomspace(2 * math.pi * v / long, 2 * math.pi * v / short, 200)
    g_t = np.asarray(fra_psd(om / v, fra_class, kind, convention), dtype=float) / v
    return float(math.pi * np.exp(np.mean(np.log(om**6 * g_t))))


def noise_floor(signal_values, fs_hz: float, band_fraction=(0.7, 0.95)) -> float:
    """Standard deviation of white noise estimated from a signal's high-frequency floor.

    Parameters
    ----------
    signal_values : array_like (n,)
    fs_hz : float
        Sample rate, Hz.
    band_fraction : (float, float)
        Part of the Nyquist band whose median Welch level is taken as the white floor.

    Returns
    -------
    float
        Noise standard deviation per sample, in the signal's unit.
    """
    x = np.asarray(signal_values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 64:
        return float(np.std(x)) if x.size else math.nan
    f, p = welch_density(x - np.mean(x), fs_hz, min(1024, x.size))
    nyq = fs_hz / 2
    m = (f >= band_fraction[0] * nyq) & (f <= band_fraction[1] * nyq)
    level = float(np.median(p[m]))  # one-sided PSD, unit^2/Hz
    return math.sqrt(level * nyq)


# --------------------------------------------------------------------------------------------
# main entry point
# --------------------------------------------------------------------------------------------
def _speed_classes(speed, ratio, min_len):
    """Split a moving stretch into runs of roughly constant speed (log-speed bins of ``ratio``)."""
    n = speed.size
    if np.max(speed) / np.min(speed) <= ratio:
        return [(0, n)]
    code = np.floor(np.log(speed) / math.log(ratio)).astype(int)
    cuts = [0]
    for i in range(1, n):
        if code[i] != code[cuts[-1]] and i - cuts[-1] >= min_len:
            cuts.append(i)
    cuts.append(n)
    return [(cuts[i], cuts[i + 1]) for i in range(len(cuts) - 1)]


def _highpass_sos(fc_hz, fs_hz):
    return scipy.signal.butter(2, fc_hz, btype="highpass", fs=fs_hz, output="sos")


def _integrate(values, dt, sos, times, fc_hz):
    """Integrate ``times`` times with a zero-phase high-pass before and after each integration.

    The high-pass is padded (odd reflection) over three of its time constants: with filtfilt's
    default padding of a few samples its start-up transient would sit on the record ends.
    """
    n = values.size
    padlen = int(min(n - 1, 3.0 / (fc_hz * dt)))
    y = scipy.signal.sosfiltfilt(sos, values, padlen=padlen)
    for _ in range(times):
        y = np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)))
        y = y - np.linspace(y[0], y[-1], n)  # remove the end-to-end trend before reflecting
        y = scipy.signal.sosfiltfilt(sos, y, padlen=padlen)
    return y


def _deconvolve_wheelbase(values, grid_m, half_wheelbase_m, band_m, eps=0.15):
    """Undo the two-axle moving average ``(r(x+l) + r(x-l)) / 2`` inside the band (FFT, padded)."""
    out = np.full_like(values, np.nan)
    for a, b in finite_runs(values):
        seg = values[a:b]
        n = seg.size
        pad = min(n - 1, int(round(max(band_m) / grid_m)))
        ext = np.concatenate((seg[pad:0:-1], seg, seg[-2:-pad - 2:-1])) if pad > 0 else seg
        m = 1 << int(math.ceil(math.log2(ext.size * 2)))
        spec = np.fft.rfft(ext, m)
        f_cpm = np.fft.rfftfreq(m, grid_m)
        c = np.cos(2 * math.pi * f_cpm * half_wheelbase_m)
        inv = c / (c * c + eps * eps)
        # outside the band the output is band-passed away anyway; keep the gain bounded there
        inv[f_cpm > 1.0 / min(band_m) * 1.25] = 0.0
        y = np.fft.irfft(spec * inv, m)[: ext.size]
        out[a:b] = y[pad:pad + n]
    return out


# --------------------------------------------------------------------------------------------
# the filter model of one channel
# --------------------------------------------------------------------------------------------
@dataclass
class ChannelModel:
    """The filter model of one channel and measurement set: everything that does not depend on
    the speed.  Built once per :func:`estimate_channel` call by :func:`build_channel_model`.

    Attributes
    ----------
    channel : str
        ``"vertical"`` or ``"lateral"``.
    model_name : str
        ``"4dof"`` or ``"6dof"`` (a bogie-mounted sensor always uses ``"6dof"``).
    mech : MechanicalModel
    ss : StateSpace
        Continuous model of ``options.formulation`` with the measurement rows of ``sensors``.
    sensors : list of Sensor
    signals : ndarray (n, nz)
        The sensor signals in the order of ``sensors``, in their units.
    given_noise : list of (float or None)
        Noise standard deviation given per sensor by ``extra_measurements`` (``None``: the
        options' level of its kind, or from the data).
    F : ndarray (nx, nx)
        Discrete transition matrix at ``dt_s``.
    dt_s : float
        Sample interval, s.
    levers_m : ndarray (p,)
        Distance of each model input ahead of the sensor, m.
    differentiate : bool
        Formulation ``"b"`` with ``b_measurement="derivative"``: the filter measures the signals'
        time derivatives.
    """

    channel: str
    model_name: str
    mech: MechanicalModel
    ss: StateSpace
    sensors: list
    signals: np.ndarray
    given_noise: list
    F: np.ndarray
    dt_s: float
    levers_m: np.ndarray
    differentiate: bool

    def measurements(self) -> np.ndarray:
        """The filter's measurements ``z`` (n, nz): the signals, or their time derivatives."""
        if self.differentiate:
            return np.gradient(self.signals, self.dt_s, axis=0)
        return self.signals


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise of a :class:`ChannelModel` (the filter's ``R``).

    Attributes
    ----------
    sigma : ndarray (nz,)
        Noise standard deviation of each sensor signal, in its unit.
    R : ndarray (nz, nz)
        Measurement noise covariance (of the time derivatives where those are measured).
    given : ndarray of bool (nz,)
        True where the level was given (options or ``extra_measurements``), False where it was
        estimated from the data.
    acc_noise_var : float
        Largest accelerometer noise variance, (m/s^2)^2 (scales the mechanical model error in ``Q``).
    """

    sigma: np.ndarray
    R: np.ndarray
    given: np.ndarray
    acc_noise_var: float


def _sensors_for(mech, sensor_on, sensor_x_m, acc, rate, extra):
    """Sensors, their signals and given noise levels, and the sensor's position forward of the
    car-body centre (m) for the chosen model."""
    sensors, columns = [], []
    lc = mech.params.half_car_body_base_m if mech.params is not None else 0.0
    body = sensor_on
    if body not in ("car_body", "front_bogie", "rear_bogie"):
        raise ValueError(f"sensor_on must be car_body, front_bogie or rear_bogie, got {sensor_on!r}")
    if body == "car_body":
        x_body = lc if sensor_x_m is None else float(sensor_x_m)
    else:
        # sensor_x_m is forward of the car-body centre (spec); on a bogie it is relative to its centre
        centre = lc if body == "front_bogie" else -lc
        x_body = 0.0 if sensor_x_m is None else float(sensor_x_m) - centre
    if acc is not None:
        sensors.append(Sensor("acc", body, x_m=x_body))
        columns.append(np.asarray(acc, dtype=float))
    if rate is not None:
        if "rotation" in mech.body_index[body]:
            sensors.append(Sensor("rate", body))
            columns.append(np.asarray(rate, dtype=float))
    noise = [None] * len(sensors)
    for label, values in (extra or {}).items():
        s = label if isinstance(label, Sensor) else Sensor.parse(label)
        sigma = None
        if isinstance(values, tuple):
            values, sigma = values
        sensors.append(s)
        columns.append(np.asarray(values, dtype=float))
        noise.append(sigma)
    if not sensors:
        raise ValueError("no measurement given")
    if body == "car_body":
        x_ref = x_body
    else:
        x_ref = (lc if body == "front_bogie" else -lc) + x_body
    return sensors, columns, noise, x_ref


def build_channel_model(channel: str, vehicle: VehicleParams, dt_s: float, acc_mps2, rate_rps, *,
                        sensor_on: str = "car_body", sensor_x_m: float | None = None,
                        options: EstimatorOptions | None = None,
                        extra_measurements: Mapping | None = None, n_samples: int | None = None
                        ) -> ChannelModel:
    """The filter model of one channel: vehicle model, sensors, state space, discrete ``F``.

    Parameters
    ----------
    channel, vehicle, acc_mps2, rate_rps, sensor_on, sensor_x_m, options, extra_measurements
        As :func:`estimate_channel`.
    dt_s : float
        Sample interval, s.
    n_samples : int, optional
        Required length of every signal (the time base's).

    Returns
    -------
    ChannelModel
    """
    opts = options or EstimatorOptions()
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    model_name = opts.model
    if sensor_on != "car_body" and model_name == "4dof":
        # a bogie-mounted sensor measures the bogie's pitch/yaw too, which only the 6DOF model
        # has; with the 4DOF model the bogie gyro is unusable and one bogie accelerometer alone
        # does not determine the two inputs (docs/estimation-filter.md)
        model_name = "6dof"
    mech = build_model(vehicle, f"{model_name}-{channel}")
    sensors, columns, given_noise, x_ref = _sensors_for(mech, sensor_on, sensor_x_m, acc_mps2, rate_rps,
                                                        extra_measurements)
    shape = (n_samples,) if n_samples is not None else columns[0].shape
    if any(c.shape != shape or c.ndim != 1 for c in columns):
        raise ValueError("every measurement must have the shape of t_s")
    ss = build_state_space(mech, opts.formulation, sensors, b_measurement=opts.b_measurement)
    F, _ = discretize(ss, dt_s)
    return ChannelModel(
        channel=channel, model_name=model_name, mech=mech, ss=ss, sensors=sensors,
        signals=np.column_stack(columns), given_noise=given_noise, F=F, dt_s=float(dt_s),
        levers_m=np.asarray(mech.input_offsets_m, dtype=float) - x_ref,
        differentiate=opts.formulation == "b" and opts.b_measurement == "derivative",
    )


def measurement_noise(model: ChannelModel, moving, options: EstimatorOptions | None = None) -> NoiseModel:
    """Sensor noise: given levels, or the capped high-frequency floor; then the model-error floor.

    Parameters
    ----------
    model : ChannelModel
    moving : ndarray of bool (n,)
        Analysed samples; the levels are measured on them when there are more than 256.
    options : EstimatorOptions, optional

    Returns
    -------
    NoiseModel
    """
    opts = options or EstimatorOptions()
    fs = 1.0 / model.dt_s
    sig, given_mask = [], []
    for j, (s, own) in enumerate(zip(model.sensors, model.given_noise)):
        c = model.signals[:, j]
        given = own if own is not None else (opts.accel_noise_mps2 if s.kind == "acc" else opts.rate_noise_rps)
        use = c[moving] if np.count_nonzero(moving) > 256 else c
        if given is not None:
            level = float(given)
        else:
            floor = 1e-4 if s.kind == "acc" else 1e-6  # never trust a sensor beyond this
            cap = opts.device_accel_noise_mps2 if s.kind == "acc" else opts.device_rate_noise_rps
            level = min(max(noise_floor(use, fs), floor), cap)
        # model-error floor: no model of the vehicle explains a signal better than a few per cent
        # of its RMS; a near-noise-free signal would otherwise be fitted exactly, model error and all
        if use.size:
            level = max(level, opts.min_noise_fraction * float(np.std(use)))
        sig.append(level)
        given_mask.append(given is not None)
    sig = np.asarray(sig)
    # measurements differentiated by central differences: var = sigma^2 / (2 dt^2)
    sig_meas = sig / (math.sqrt(2.0) * model.dt_s) if model.differentiate else sig
    is_acc = np.array([s.kind == "acc" for s in model.sensors])
    acc_noise_var = float(np.max(sig[is_acc] ** 2)) if is_acc.any() else float(np.max(sig**2))
    return NoiseModel(sigma=sig, R=np.diag(sig_meas**2), given=np.array(given_mask), acc_noise_var=acc_noise_var)


def process_noise(model: ChannelModel, noise: NoiseModel, speed_mps: float,
                  options: EstimatorOptions | None = None) -> tuple[np.ndarray, float]:
    """Discrete ``Q`` at one speed: the FRA-matched random walk(s) of the inputs plus model error.

    Parameters
    ----------
    model : ChannelModel
    noise : NoiseModel
    speed_mps : float
        Speed of the speed class, m/s (``S`` grows with ``v^5``).
    options : EstimatorOptions, optional

    Returns
    -------
    Q : ndarray (nx, nx)
    q : float
        Jerk density ``S`` of every input's ``r''`` random walk, m^2 s^-5 (:func:`jerk_density`
        times ``options.regulariser``).
    """
    opts = options or EstimatorOptions()
    ss, dt = model.ss, model.dt_s
    q = opts.regulariser * jerk_density(speed_mps, opts.band_m, opts.track_class, model.channel,
                                        opts.psd_convention)
    if opts.formulation != "conventional":
        # the white jerk drives the r'' random walk of every input
        Q = discrete_process_noise(ss, dt, np.full(ss.B_w.shape[1], q))
    else:
        # r and r' are independent random walks (eq. 3.4), each matched to the FRA PSD
        Q = discrete_process_noise(ss, dt, _conventional_density(ss, speed_mps, opts, model.channel))
    # model error: white acceleration on every mechanical DOF
    ndof = ss.model.ndof
    rows = np.arange(ndof, 2 * ndof)
    Q[rows, rows] += opts.model_error * noise.acc_noise_var * dt
    return Q, q


def _conventional_density(ss, v, opts, channel):
    """Conventional ASKF: ``r`` and ``r'`` are independent random walks (eq. 3.4).

    Their densities are matched to the FRA PSD the same way as the jerk: a random walk ``u`` has a
    flat ``u'`` spectrum, so ``q_r = mean(pi omega^2 G_t)`` and ``q_r' = mean(pi omega^4 G_t)``.
    """
    short, long = sorted(opts.band_m)
    om = np.geomspace(2 * math.pi * v / long, 2 * math.pi * v / short, 200)
    g_t = np.asarray(fra_psd(om / v, opts.track_class, channel, opts.psd_convention), dtype=float) / v
    q_r = math.pi * math.exp(np.mean(np.log(om**2 * g_t)))
    q_dr = math.pi * math.exp(np.mean(np.log(om**4 * g_t)))
    p = ss.model.ninputs
    return opts.regulariser * np.concatenate((np.full(p, q_r), np.full(p, q_dr)))


# --------------------------------------------------------------------------------------------
# the steps of estimate_channel
# --------------------------------------------------------------------------------------------
def _check_time_base(t_s, speed_mps, distance_m):
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    d = np.asarray(distance_m, dtype=float)
    n = t.size
    if n < 2 or v.shape != (n,) or d.shape != (n,):
        raise ValueError("t_s, speed_mps and distance_m must be 1-D arrays of the same length >= 2")
    dt = float(np.median(np.diff(t)))
    if not dt > 0 or np.max(np.abs(np.diff(t) - dt)) > 1e-3 * dt:
        raise ValueError("t_s must be a uniform, increasing time grid")
    return t, v, d, dt


def _filter_method(opts: EstimatorOptions, n: int) -> tuple[str, int]:
    """The Kalman method actually used and the profile derivative (0: r, 2: r'') it estimates."""
    if opts.formulation != "conventional":
        return opts.method, 2
    # the conventional ASKF estimates the profile state r itself (eq. 3.3-3.6); r and r' are
    # unobservable from accelerations and rates, so only the full time-varying filter gives
    # an estimate (the fast path drops unobservable directions): use the reference filter
    if opts.method == "fast" and n > 200_000:
        raise ValueError("formulation 'conventional' needs method='reference'; the run is too "
                         "long for it (its profile state is unobservable)")
    return "reference", 0


def _profile_grid(d_all, levers_m, grid_m):
    """The grid covering every track point an input was on (the leading axle runs ahead of the
    sensor), m."""
    d_fin = d_all[np.isfinite(d_all)]
    g0 = math.floor((np.min(d_fin) + min(0.0, levers_m.min())) / grid_m) * grid_m
    g1 = math.ceil((np.max(d_fin) + max(0.0, levers_m.max())) / grid_m) * grid_m
    return g0 + grid_m * np.arange(int(round((g1 - g0) / grid_m)) + 1)


@dataclass
class _PieceSmoothing:
    """Smoothed profile derivatives of one moving stretch and what the input weights need."""

    xs: np.ndarray             # (m, p) smoothed r'' (or r) of every input
    info: dict                 # JSON-able per-piece diagnostics
    var_sum: np.ndarray        # (p,) sample-weighted steady smoothed variance of each input
    var_n: int                 # samples behind var_sum
    obs_frac: np.ndarray       # (p,) smallest observable fraction of each input's state


def _smooth_piece(model: ChannelModel, noise: NoiseModel, z, v, t, opts, method, order, min_len,
                  timings) -> _PieceSmoothing:
    """Kalman filter + RTS smoother over one moving stretch, speed class by speed class.

    Speed classes of one stretch are filtered one after the other with the state carried across;
    the smoother of a class ends at its last sample (a short seam; classes are >= min_piece_s / 2
    long).
    """
    ss, F, R = model.ss, model.F, noise.R
    nx = ss.n_states
    idx = ss.input_state_indices(order)
    p = len(idx)
    classes = _speed_classes(v, opts.speed_class_ratio, max(min_len // 2, 32))
    xs = np.empty((z.shape[0], p))  # the profile-derivative states of every input only
    sel_rows = np.eye(nx)[np.asarray(idx)]
    x_prev, P_prev = np.zeros(nx), None
    var_sum, var_n, obs_frac = np.zeros(p), 0, np.ones(p)
    info_piece = {"start_s": float(t[0]), "stop_s": float(t[-1]), "speed_classes": []}
    for ca, cb in classes:
        vc = float(np.median(v[ca:cb]))
        Q, q = process_noise(model, noise, vc, opts)
        t_s0 = time.perf_counter()
        rm = kalman.reduce_model(F, ss.H, Q, R)
        V = rm.V
        N = kalman.unobservable_subspace(F, ss.H) if rm.n_unobservable else np.zeros((nx, 0))
        # prior: the steady state of the observable part (no start-up transient), a broad
        # prior in the unobservable directions (irrelevant to every observable estimate)
        P0 = opts.initial_uncertainty * (V @ rm.steady.P_prior @ V.T) + (0.1**2) * (N @ N.T)
        x0 = x_prev if P_prev is not None else np.zeros(nx)
        zc = z[ca:cb]
        t_k0 = time.perf_counter()
        timings["model_setup"] += t_k0 - t_s0
        if method == "fast":
            # the full smoothed state of the last sample seeds the next speed class
            _, xs_c, info = kalman.kalman_rts_fast(F, ss.H, Q, R, zc, x0, P0, reduced=rm,
                                                   transient_steps=opts.transient_steps,
                                                   return_info=True, outputs=sel_rows, filtered=False)
            xs[ca:cb] = xs_c
            x_last = info.pop("x_last")
        elif opts.formulation == "conventional":
            # its profile state is unobservable: filterpy on the full model
            _, xs_c = kalman.kalman_rts_reference(F, ss.H, Q, R, zc, x0, P0)
            info = {"n_unobservable": rm.n_unobservable}
            xs[ca:cb] = xs_c[:, idx]
            x_last = xs_c[-1]
        else:
            # filterpy on the observable part (the same model the fast path solves).  On the
            # full model the growing variance of the unobservable integrators costs filterpy
            # precision (docs/estimation-filter.md: up to 3 % of the r'' scale).
            _, xo = kalman.kalman_rts_reference(rm.F, rm.H, rm.Q, R, zc, V.T @ x0, rm.steady.P_prior)
            xs_c = xo @ V.T
            info = {"n_unobservable": rm.n_unobservable}
            xs[ca:cb] = xs_c[:, idx]
            x_last = xs_c[-1]
        timings["kalman"] += time.perf_counter() - t_k0
        x_prev, P_prev = V @ (V.T @ x_last), P0
        if opts.formulation != "conventional":
            Ps = V @ kalman.smoothed_covariance(rm.steady) @ V.T
            var_sum += np.diag(Ps)[idx] * (cb - ca)
            var_n += cb - ca
            # observable fraction of each input's r'' (1: fully observable); the fast path
            # returns 0 for unobservable parts, which must not look like a perfect estimate
            obs_frac = np.minimum(obs_frac, np.sum(V[np.asarray(idx)] ** 2, axis=1))
        info_piece["speed_classes"].append({
            "start_s": float(t[ca]), "speed_mps": vc, "jerk_density_m2ps5": q,
            "n_unobservable": int(info.get("n_unobservable", 0)),
            "n_transient": int(info.get("n_transient", 0)),
        })
    return _PieceSmoothing(xs=xs, info=info_piece, var_sum=var_sum, var_n=var_n, obs_frac=obs_frac)


def _place_inputs(xs, d, v_med, levers_m, fs, order, opts, grid_d, per_input, taper) -> None:
    """Integrate each input's smoothed derivative to the profile (drift-controlled) and put it on
    the distance grid at the track point that input was on (in place: ``per_input``, ``taper``)."""
    dt = 1.0 / fs
    grid = opts.grid_m
    fc_hz = v_med / opts.drift_highpass_m
    sos = _highpass_sos(fc_hz, fs)
    for i in range(xs.shape[1]):
        r_i = _integrate(xs[:, i], dt, sos, order, fc_hz)
        # the smoother has little data beyond a record end (the car body answers an input
        # with a delay) and the double integration amplifies that: drop the ends
        n_edge = min(int(round(opts.edge_trim_s * fs)), xs.shape[0] // 4)
        if n_edge > 0:
            r_i = r_i.copy()
            r_i[:n_edge] = np.nan
            r_i[-n_edge:] = np.nan
        pos = d + levers_m[i]
        if not np.all(np.diff(pos) >= 0):
            keep = np.concatenate(([True], np.diff(pos) > 0))
            pos, r_i = pos[keep], r_i[keep]
        # trust of this input near its own record ends: the smoother has less data there
        nt = r_i.size
        k = np.arange(nt)
        tp = np.clip(np.minimum(k + 1, nt - k) / max(opts.edge_taper_s * fs, 1.0), 1e-3, 1.0)
        gd, gv2 = _resample(pos, np.column_stack([r_i, tp]), grid_d, grid)
        gv = gv2[:, 0] if gv2.size else gv2
        tpg = gv2[:, 1] if gv2.size else gv2
        sel = np.isfinite(gv)
        tgt = np.searchsorted(grid_d, gd[sel] - 1e-9 * grid)
        per_input[i, tgt] = gv[sel]
        taper[i, tgt] = tpg[sel]


def _input_weights(var_sum, var_n, obs_frac):
    """Inverse-variance weights of the inputs from their steady smoothed ``r''`` variance.

    Inputs whose ``r''`` is (nearly) unobservable get no weight when others are observable (a
    front-bogie sensor sees the rear bogie's inputs only through the car body).  Partially
    observable inputs (only the bogie's axle sum seen, fraction 0.5) keep their inverse-variance
    weight: excluding them (tried) helped the mean of M3/A3 but made the worst seed worse (M3
    14.8 % -> 20.4 %).
    """
    scale = np.where(obs_frac < 0.25, 0.0, 1.0) if np.any(obs_frac >= 0.25) else np.ones(obs_frac.size)
    if var_n > 0 and np.all(var_sum > 0):
        inv = scale * var_n / var_sum
    else:
        inv = scale.astype(float)
    return inv / np.sum(inv)


def _band_limited_inputs(model: ChannelModel, per_input, vehicle, opts):
    """Undo the wheelbase average (4DOF) and band-limit every input on its own.

    Combining first would put a step wherever an input starts or ends (the ends of the record),
    and the band-pass rings on it.
    """
    out = []
    for r_i in per_input:
        if model.model_name == "4dof" and opts.wheelbase_deconvolution:
            r_i = _deconvolve_wheelbase(r_i, opts.grid_m, vehicle.half_wheelbase_m, opts.band_m)
        out.append(bandpass_distance(r_i, opts.grid_m, opts.band_m))
    return np.array(out)


def estimate_channel(channel, t_s, acc_mps2, rate_rps, speed_mps, distance_m, vehicle: VehicleParams,
                     sensor_on="car_body", sensor_x_m=None, options: EstimatorOptions | None = None,
                     extra_measurements: Mapping | None = None) -> ChannelEstimate:
    """Estimate the band-limited vertical or lateral profile from one run piece.

    Parameters
    ----------
    channel : {"vertical", "lateral"}
    t_s : array_like (n,)
        Sample times, s, uniform.
    acc_mps2 : array_like (n,) or None
        Kinematic acceleration of the sensor in vehicle axes, m/s^2 (vertical up + / lateral
        right +).  ``None``: not used (measurement sets without it).
    rate_rps : array_like (n,) or None
        Pitch rate (nose-up +) or yaw rate (nose-right +) of the sensor's body, rad/s.
    speed_mps : array_like (n,)
        Speed, m/s.
    distance_m : array_like (n,)
        Distance travelled by the sensor, m (non-decreasing).
    vehicle : VehicleParams
    sensor_on : str
        Body carrying the sensor: ``"car_body"`` (default), ``"front_bogie"`` or ``"rear_bogie"``.
    sensor_x_m : float or None
        Sensor position forward of the car-body centre, m (default ``l_c``: above the front bogie).
    options : EstimatorOptions, optional
    extra_measurements : mapping, optional
        Further sensors for multi-sensor sets: ``{Sensor or "body:kind@x": values (n,)}`` (e.g.
        ``{"front_bogie:acc": a, "front_bogie:rate": w}``), same time base.  A value may be a
        tuple ``(values, noise_std)`` to give that sensor's own noise level (otherwise the
        options' level of its kind, or its high-frequency floor).

    Returns
    -------
    ChannelEstimate

    Notes
    -----
    The steps, each a function of this module: :func:`build_channel_model` (model, sensors,
    ``F``), :func:`measurement_noise` (``R``), per moving stretch ``_smooth_piece`` (speed
    classes, :func:`process_noise` and the Kalman filter + RTS smoother) and ``_place_inputs``
    (double integration, time -> distance), then ``_input_weights``, ``_band_limited_inputs``
    and ``_combine``.
    """
    opts = options or EstimatorOptions()
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    t, v_all, d_all, dt = _check_time_base(t_s, speed_mps, distance_m)
    n = t.size
    fs = 1.0 / dt
    model = build_channel_model(channel, vehicle, dt, acc_mps2, rate_rps, sensor_on=sensor_on,
                                sensor_x_m=sensor_x_m, options=opts,
                                extra_measurements=extra_measurements, n_samples=n)
    noise = measurement_noise(model, np.isfinite(v_all) & (v_all >= opts.min_speed_mps), opts)
    method, order = _filter_method(opts, n)
    p = model.mech.ninputs
    grid = opts.grid_m
    grid_d = _profile_grid(d_all, model.levers_m, grid)
    per_input = np.full((p, grid_d.size), np.nan)
    taper = np.zeros((p, grid_d.size))  # edge taper of each input's weight (0 where absent)
    diag = {
        "formulation": opts.formulation,
        "model": model.mech.name,
        "method": method,
        "sensors": [s.label for s in model.sensors],
        "noise_std": {s.label: float(x) for s, x in zip(model.sensors, noise.sigma)},
        "noise_source": ["given" if g else "high-frequency floor (capped)" for g in noise.given],
        "input_names": list(model.mech.input_names),
        "input_levers_m": model.levers_m.tolist(),
        "pieces": [],
        "timings_s": {},
    }
    timings = {"filter": 0.0, "kalman": 0.0, "model_setup": 0.0}
    min_len = max(int(opts.min_piece_s * fs), 64)
    var_sum, var_n, obs_frac = np.zeros(p), 0, np.ones(p)
    Y_all = model.measurements()
    for a, b in mask_runs(np.isfinite(v_all) & (v_all >= opts.min_speed_mps), min_length=min_len):
        z = Y_all[a:b]
        if not np.all(np.isfinite(z)):
            raise ValueError("measurements contain NaN inside a moving stretch")
        t0 = time.perf_counter()
        sm = _smooth_piece(model, noise, z, v_all[a:b], t[a:b], opts, method, order, min_len, timings)
        timings["filter"] += time.perf_counter() - t0
        var_sum += sm.var_sum
        var_n += sm.var_n
        obs_frac = np.minimum(obs_frac, sm.obs_frac)
        _place_inputs(sm.xs, d_all[a:b], float(np.median(v_all[a:b])), model.levers_m, fs, order, opts,
                      grid_d, per_input, taper)
        diag["pieces"].append(sm.info)

    t0 = time.perf_counter()
    weights = _input_weights(var_sum, var_n, obs_frac)
    diag["input_weights"] = weights.tolist()
    diag["input_observable_fraction"] = obs_frac.tolist()
    inputs_bp = _band_limited_inputs(model, per_input, vehicle, opts)
    profile = _combine(inputs_bp, weights[:, None] * taper, opts)
    timings["post"] = time.perf_counter() - t0
    diag["timings_s"] = timings

    # speed on the grid (sensor distance); NaN where not moving
    gd_v, gv_v = _resample(d_all, v_all, grid_d, grid)
    speed_grid = np.full(grid_d.size, np.nan)
    speed_grid[np.searchsorted(grid_d, gd_v - 1e-9 * grid)] = gv_v
    # spec: where the train passed too slowly the row is empty (even if another axle saw the point)
    slow = ~(speed_grid >= opts.min_speed_mps)
    profile[slow & np.isfinite(speed_grid)] = np.nan
    # rows exist for the distances the sensor travelled (spec: distance_m is the sensor's); track
    # points only an axle ahead of or behind the sensor saw are dropped
    d_fin = d_all[np.isfinite(d_all)]
    keep = (grid_d >= np.min(d_fin) - 1e-9 * grid) & (grid_d <= np.max(d_fin) + 1e-9 * grid)
    diag["inputs_mm"] = {name: arr[keep] * 1e3 for name, arr in zip(model.mech.input_names, inputs_bp)}
    return ChannelEstimate(distance_m=grid_d[keep], profile_mm=profile[keep] * 1e3,
                           speed_mps=speed_grid[keep], diagnostics=diag)


def _resample(pos, values, grid_d, grid):
    lo = math.ceil((pos[0] - grid_d[0]) / grid - 1e-9) * grid + grid_d[0]
    hi = math.floor((pos[-1] - grid_d[0]) / grid + 1e-9) * grid + grid_d[0]
    if hi < lo:
        return np.zeros(0), np.zeros(0)
    if np.all(np.diff(pos) > 0) and np.all(np.isfinite(values)):
        # strictly increasing positions (a moving stretch): plain linear interpolation, the same
        # result as resample_to_grid without its duplicate handling
        gd = lo + grid * np.arange(int(math.floor((hi - lo) / grid + 1e-9)) + 1)
        v = np.asarray(values, dtype=float)
        if v.ndim == 1:
            return gd, np.interp(gd, pos, v)
        return gd, np.column_stack([np.interp(gd, pos, v[:, j]) for j in range(v.shape[1])])
    return resample_to_grid(pos, values, grid, start_m=lo, end_m=hi)


def _combine(per_input, weights, opts):
    """Front and rear bogie/axle estimates of the same track point -> one profile.

    4DOF inputs are (front bogie, rear bogie); 6DOF inputs (1a, 1b, 2a, 2b).  Every input is
    already placed at its own track point, so all describe the same profile: a weighted mean
    (weights renormalised over the inputs present at each point).
    """
    if not opts.combine_axles:
        return per_input[0]
    ok = np.isfinite(per_input)
    w = np.where(ok, np.broadcast_to(np.asarray(weights, dtype=float).reshape(len(per_input), -1),
                                     per_input.shape), 0.0)
    wsum = w.sum(axis=0)
    total = (w * np.where(ok, per_input, 0.0)).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum > 0, total / np.where(wsum > 0, wsum, 1.0), np.nan)
