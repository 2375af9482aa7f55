"""Output-only calibration of the vehicle model from a run's own car-body measurements.

Method (docs/calibration.md has the derivation, what else was tried and the measured numbers)
--------------------------------------------------------------------------------------------
The car body's acceleration and rate spectra at a steady speed ``v`` follow from the vehicle
model and the track's spatial PSD:

    f_y(omega) = a * pi / dt * G(omega / v) / v * g(omega) g(omega)^H + diag(sigma^2)       (1)

* ``g(omega)`` (2,) is the transfer from the profile at the car-body centre to the two sensors
  (accelerometer at ``x_m``, gyro) of the 4DOF planar model ``M q'' + C q' + K q = K_in r + C_in
  r'`` with **the exact input geometry**: bogie ``j`` at ``x_j = +-l_c`` sees the mean of its two
  axles, ``r_j = cos(omega l_t / v) exp(i omega x_j / v) P(omega)``.  The front and rear bogies
  run over the *same* track, ``2 l_c / v`` apart; the Kalman filter's model treats them as
  independent random walks, whose spectra miss that geometric filtering (bounce/pitch excitation
  wrong by x0.2..x2 at the body modes), which biases an innovation likelihood (measured, see the
  docs);
* ``G`` is the FRA PSD shape of the analysis (class 4 of the dissertation's Table 3.2; every
  class of eq. 3.20 has the same shape, only the level differs) with the level ``a`` free: the
  track is known up to its level;
* ``sigma^2`` are the white sensor-noise variances (free, started from the high-frequency floor).

The log-likelihood of the tapered discrete Fourier transform of each constant-speed stretch is
Whittle's, ``-sum_k [log det f(omega_k) + tr(f^-1 I_k)]`` over the frequencies of the fit band;
adjacent Fourier frequencies are pooled into bins of 2 % relative width (``L_b`` frequencies, the
model evaluated at their mean), so an hour of data costs a few hundred 2x2 terms per stretch.
Speed changes separate the vehicle (fixed in time frequency) from the track (fixed in spatial
frequency), so stretches at several speeds inform each other ("response spectra across speeds").

Parameters are log-multipliers of preset fields.  The car-body mass is the reference: scaling
every mass, stiffness and damping by one factor changes no acceleration or rate, so only ratios
such as ``k / m`` are identifiable (:func:`identifiability`).  The estimator only needs those
ratios, so a fitted vehicle keeps the preset's car-body mass and carries the ratios in the other
fields.

Everything here is pure numerics (numpy/scipy), no I/O.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import scipy.linalg
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.estimation.models import build_model
from trackscope.estimation.params import VehicleParams
from trackscope.track.psd import fra_psd

__all__ = [
    "CHANNEL_PARAMETERS", "DEFAULT_KEYS", "PRESET_PRIOR_SD", "NUISANCE", "ALPHA",
    "ParameterSpec", "Segment", "ChannelSpectra", "ChannelModel", "ChannelFit", "Prior", "Calibration",
    "RunEstimate", "PooledEstimate", "Consistency", "ReferenceSegment",
    "channel_spectra", "merge_spectra", "pool_speed_groups", "run_spectra", "neg_log_likelihood",
    "fit_channel", "calibrate", "lr_threshold", "preset_prior", "apply_multipliers", "car_body_modes",
    "expected_information", "profiled_covariance", "pool", "consistency", "pooled_calibration",
    "reference_spectra", "fit_reference", "calibrate_reference",
]

CHANNELS = ("vertical", "lateral")


@dataclass(frozen=True)
class ParameterSpec:
    """One calibrated quantity: a log-multiplier applied to one or more preset fields.

    Attributes
    ----------
    key : str
        Short symbol (``k_s``, ``c_s`` ...), unique within a channel.
    fields : tuple of str
        :class:`~trackscope.estimation.params.VehicleParams` fields multiplied together.
    label : str
        Human description.
    """

    key: str
    fields: tuple[str, ...]
    label: str


#: Everything the 4DOF planar model of a channel depends on, relative to the car-body mass (the
#: scale that no acceleration or rate can see).  Which of these a run identifies is decided by the
#: data (:func:`identifiability`, docs/calibration.md); the rest stay at the preset.
CHANNEL_PARAMETERS: dict[str, tuple[ParameterSpec, ...]] = {
    "vertical": (
        ParameterSpec("k_s", ("secondary_vertical_stiffness_n_per_m",), "secondary vertical stiffness"),
        ParameterSpec("c_s", ("secondary_vertical_damping_n_s_per_m",), "secondary vertical damping"),
        ParameterSpec("I_c", ("car_body_pitch_inertia_kg_m2",), "car-body pitch inertia"),
        ParameterSpec("k_p", ("primary_vertical_stiffness_n_per_m",), "primary vertical stiffness"),
        ParameterSpec("c_p", ("primary_vertical_damping_n_s_per_m",), "primary vertical damping"),
        ParameterSpec("m_b", ("bogie_mass_kg",), "bogie mass"),
    ),
    "lateral": (
        ParameterSpec("k_s", ("secondary_lateral_stiffness_n_per_m",), "secondary lateral stiffness"),
        ParameterSpec("c_s", ("secondary_lateral_damping_n_s_per_m",), "secondary lateral damping"),
        ParameterSpec("I_c", ("car_body_yaw_inertia_kg_m2",), "car-body yaw inertia"),
        ParameterSpec("k_p", ("primary_lateral_stiffness_n_per_m",), "primary lateral stiffness"),
        ParameterSpec("c_p", ("primary_lateral_damping_n_s_per_m",), "primary lateral damping"),
        ParameterSpec("m_b", ("bogie_mass_kg",), "bogie mass"),
    ),
}


def _specs(channel: str, keys: Sequence[str] | None) -> tuple[ParameterSpec, ...]:
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    allspecs = CHANNEL_PARAMETERS[channel]
    if keys is None:
        return allspecs
    by_key = {s.key: s for s in allspecs}
    unknown = [k for k in keys if k not in by_key]
    if unknown:
        raise ValueError(f"unknown {channel} calibration parameter(s) {unknown}; known: {sorted(by_key)}")
    return tuple(by_key[k] for k in keys)


def apply_multipliers(vehicle: VehicleParams, multipliers: Mapping[str, float], channel: str,
                      name: str | None = None) -> VehicleParams:
    """Vehicle with the fields of the given parameters multiplied.

    Parameters
    ----------
    vehicle : VehicleParams
    multipliers : mapping key -> factor
        Keys of :data:`CHANNEL_PARAMETERS` ``[channel]`` (factors > 0).
    channel : {"vertical", "lateral"}
    name : str, optional
        Name of the result (default: unchanged).

    Returns
    -------
    VehicleParams
    """
    changes: dict[str, Any] = {}
    for spec in _specs(channel, list(multipliers)):
        f = float(multipliers[spec.key])
        for fname in spec.fields:
            base = changes.get(fname, getattr(vehicle, fname))
            changes[fname] = base * f
    if name is not None:
        changes["name"] = name
    return vehicle.replace(**changes) if changes else vehicle


# --------------------------------------------------------------------------------------------
# measured spectra
# --------------------------------------------------------------------------------------------
@dataclass
class Segment:
    """Pooled periodogram of one constant-speed stretch of one channel.

    Attributes
    ----------
    speed_mps : float or ndarray (nb,)
        Median speed, m/s (per bin in a stacked segment, :meth:`ChannelSpectra.stacked`).
    duration_s : float
    omega_rps : ndarray (nb,)
        Mean angular frequency of each bin, rad/s.
    weight : ndarray (nb,)
        Number of Fourier frequencies pooled in each bin.
    periodogram : ndarray (nb, 2, 2) complex
        Mean of ``Y_k Y_k^H / sum(w^2)`` over the bin (``Y`` the tapered DFT of acc, rate).
    highpass_gain : ndarray (nb,)
        Power gain of the zero-phase pre-filter at ``omega_rps`` (multiplies the model).
    bin_index : ndarray (nb,) of int, optional
        Index of each bin on the global logarithmic grid (for pooling stretches).
    """

    speed_mps: float
    duration_s: float
    omega_rps: np.ndarray
    weight: np.ndarray
    periodogram: np.ndarray
    highpass_gain: np.ndarray
    bin_index: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (complex periodogram as real/imag parts of its three distinct entries)."""
        P = self.periodogram
        return {"speed_mps": self.speed_mps, "duration_s": self.duration_s,
                "omega_rps": self.omega_rps.tolist(), "weight": self.weight.tolist(),
                "p11": P[:, 0, 0].real.tolist(), "p22": P[:, 1, 1].real.tolist(),
                "p12_re": P[:, 0, 1].real.tolist(), "p12_im": P[:, 0, 1].imag.tolist(),
                "highpass_gain": self.highpass_gain.tolist(),
                "bin_index": None if self.bin_index is None else self.bin_index.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Segment":
        p11, p22 = np.asarray(d["p11"], float), np.asarray(d["p22"], float)
        p12 = np.asarray(d["p12_re"], float) + 1j * np.asarray(d["p12_im"], float)
        P = np.empty((p11.size, 2, 2), complex)
        P[:, 0, 0], P[:, 1, 1], P[:, 0, 1], P[:, 1, 0] = p11, p22, p12, np.conj(p12)
        bi = d.get("bin_index")
        return cls(float(d["speed_mps"]), float(d["duration_s"]), np.asarray(d["omega_rps"], float),
                   np.asarray(d["weight"], float), P, np.asarray(d["highpass_gain"], float),
                   None if bi is None else np.asarray(bi, dtype=np.int64))


@dataclass
class ChannelSpectra:
    """Everything the likelihood of one channel needs from one or more runs.

    Attributes
    ----------
    channel : str
    fs_hz : float
    sensor_x_m : float
        Accelerometer position forward of the car-body centre, m.
    segments : list of Segment
    noise_floor : (float, float)
        High-frequency-floor estimate of the acc / rate noise standard deviation (start values).
    """

    channel: str
    fs_hz: float
    sensor_x_m: float
    segments: list[Segment] = field(default_factory=list)
    noise_floor: tuple[float, float] = (1e-3, 1e-5)

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    def stacked(self) -> list["Segment"]:
        """All segments as one (bins concatenated, a speed per bin): one vectorised evaluation of
        the model instead of one per stretch.  Cached; rebuilt when the segment list changes."""
        key = tuple(id(sg) for sg in self.segments)
        cache = getattr(self, "_stack_cache", None)
        if cache is not None and cache[0] == key:
            return cache[1]
        segs = [sg for sg in pool_speed_groups(self.segments) if isinstance(sg, Segment)]
        if not segs:
            return []
        cat = lambda name: np.concatenate([np.broadcast_to(np.asarray(getattr(sg, name)), sg.omega_rps.shape)  # noqa: E731
                                           if name == "speed_mps" else getattr(sg, name) for sg in segs])
        one = Segment(cat("speed_mps"), self.duration_s, cat("omega_rps"), cat("weight"),
                      np.concatenate([sg.periodogram for sg in segs]), cat("highpass_gain"))
        object.__setattr__(self, "_stack_cache", (key, [one]))
        return [one]

    def to_dict(self) -> dict[str, Any]:
        return {"channel": self.channel, "fs_hz": self.fs_hz, "sensor_x_m": self.sensor_x_m,
                "noise_floor": list(self.noise_floor), "segments": [s.to_dict() for s in self.segments]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ChannelSpectra":
        return cls(d["channel"], float(d["fs_hz"]), float(d["sensor_x_m"]),
                   [Segment.from_dict(s) for s in d["segments"]], tuple(d["noise_floor"]))


#: Default fit band, Hz: above the quasi-static curving and below the car body's structural modes
#: (which a rigid-body model does not have).
FIT_BAND_HZ = (0.3, 8.0)
#: Shortest / longest track wavelength the fit uses, m (the generated and FRA-modelled range).
FIT_WAVELENGTHS_M = (1.0, 150.0)
BIN_RELATIVE_WIDTH = 0.02
_BIN_ORIGIN_HZ = 0.01
#: Stretches whose speeds agree within this ratio are pooled into one segment (bin by bin): the
#: model at their mean speed differs from each one's by far less than the sampling error.
SPEED_POOL_RATIO = 1.02


def _stretches(speed_mps: np.ndarray, min_speed: float, ratio: float, min_len: int, max_len: int,
               block: int = 50):
    """Index ranges of moving stretches whose speed stays within ``ratio`` (max/min).

    Grown greedily in blocks of ``block`` samples (their speed range taken whole), so an hour costs a
    few thousand steps rather than a Python step per sample.
    """
    moving = np.isfinite(speed_mps) & (speed_mps >= min_speed)
    padded = np.concatenate(([False], moving, [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    out = []
    for a, b in zip(edges[0::2], edges[1::2]):
        nblk = (b - a) // block
        if nblk == 0:
            continue
        v = speed_mps[a:a + nblk * block].reshape(nblk, block)
        lo_b, hi_b = v.min(axis=1), v.max(axis=1)
        max_blocks = max(1, max_len // block)
        i = 0
        while i < nblk:
            lo, hi = lo_b[i], hi_b[i]
            j = i + 1
            while j < nblk and j - i < max_blocks:
                lo2, hi2 = min(lo, lo_b[j]), max(hi, hi_b[j])
                if hi2 > ratio * lo2:
                    break
                lo, hi = lo2, hi2
                j += 1
            if (j - i) * block >= min_len and hi <= ratio * lo:
                out.append((int(a + i * block), int(a + j * block)))
            i = j
    return out


def channel_spectra(channel: str, acc_mps2, rate_rps, speed_mps, fs_hz: float, *, sensor_x_m: float,
                    band_hz: tuple[float, float] = FIT_BAND_HZ,
                    wavelengths_m: tuple[float, float] = FIT_WAVELENGTHS_M,
                    min_speed_mps: float = 5.0, speed_ratio: float = 1.08, min_stretch_s: float = 20.0,
                    max_stretch_s: float = 600.0, highpass_hz: float = 0.1,
                    max_total_s: float | None = None) -> ChannelSpectra:
    """Binned cross-periodograms of one channel's car-body signals, per steady-speed stretch.

    Parameters
    ----------
    channel : {"vertical", "lateral"}
    acc_mps2, rate_rps : array_like (n,)
        Car-body acceleration (vertical up + / lateral right +) at ``sensor_x_m`` and pitch / yaw
        rate, at a uniform rate ``fs_hz``; gravity and quasi-static curving need not be removed
        (the pre-filter and the band exclude them).  Several pieces of a run: call once per piece
        and merge with :func:`merge_spectra`.
    speed_mps : array_like (n,)
    fs_hz : float
    sensor_x_m : float
        Accelerometer position forward of the car-body centre, m.
    band_hz, wavelengths_m
        Fit band in time frequency, and the track wavelengths that may enter it.
    min_speed_mps, speed_ratio, min_stretch_s, max_stretch_s
        Stretches at least ``min_stretch_s`` long whose speed stays within ``speed_ratio``.
    highpass_hz : float
        Zero-phase 2nd-order Butterworth pre-filter (its power gain is part of the model).
    max_total_s : float, optional
        Use at most this much data (evenly spread stretches): the cost bound for long logs.

    Returns
    -------
    ChannelSpectra
    """
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    acc = np.asarray(acc_mps2, dtype=float)
    rate = np.asarray(rate_rps, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    if not (acc.shape == rate.shape == v.shape and acc.ndim == 1):
        raise ValueError("acc_mps2, rate_rps and speed_mps must be 1-D arrays of the same length")
    fs = float(fs_hz)
    from trackscope.estimation.estimator import noise_floor

    spectra = ChannelSpectra(channel, fs, float(sensor_x_m))
    ok = np.isfinite(acc) & np.isfinite(rate) & np.isfinite(v) & (v >= min_speed_mps)
    if ok.sum() > 512:
        spectra.noise_floor = (max(noise_floor(acc[ok], fs), 1e-5), max(noise_floor(rate[ok], fs), 1e-7))
    v_clean = np.where(np.isfinite(acc) & np.isfinite(rate), v, np.nan)
    pieces = _stretches(v_clean, min_speed_mps, speed_ratio, int(min_stretch_s * fs), int(max_stretch_s * fs))
    if max_total_s is not None and pieces:
        total = sum(b - a for a, b in pieces) / fs
        if total > max_total_s:
            # keep evenly spread stretches (different speeds / track) up to the budget
            order = np.argsort([(k * 0.6180339887) % 1.0 for k in range(len(pieces))])
            kept, used = [], 0.0
            for k in order:
                a, b = pieces[k]
                if used >= max_total_s:
                    break
                take = min(b - a, int((max_total_s - used) * fs))
                if take >= int(min_stretch_s * fs):
                    kept.append((a, a + take))
                    used += take / fs
            pieces = sorted(kept)
    sos = scipy.signal.butter(2, highpass_hz, btype="highpass", fs=fs, output="sos")
    for a, b in pieces:
        seg = _segment(acc[a:b], rate[a:b], v[a:b], fs, sos, band_hz, wavelengths_m)
        if seg is not None:
            spectra.segments.append(seg)
    return spectra


def pool_speed_groups(segments: Sequence[Segment], ratio: float = SPEED_POOL_RATIO) -> list[Segment]:
    """Pool stretches of nearly the same speed bin by bin (weights add, periodograms average)."""
    segs = sorted([sg for sg in segments if isinstance(sg, Segment) and sg.bin_index is not None],
                  key=lambda sg: sg.speed_mps)
    other = [sg for sg in segments if not (isinstance(sg, Segment) and sg.bin_index is not None)]
    groups: list[list[Segment]] = []
    for sg in segs:
        if groups and sg.speed_mps <= ratio * groups[-1][0].speed_mps:
            groups[-1].append(sg)
        else:
            groups.append([sg])
    out = list(other)
    for grp in groups:
        if len(grp) == 1:
            out.append(grp[0])
            continue
        allk = np.unique(np.concatenate([g.bin_index for g in grp]))
        pos = {int(k): i for i, k in enumerate(allk)}
        nb = allk.size
        w = np.zeros(nb)
        wom = np.zeros(nb)
        wgain = np.zeros(nb)
        P = np.zeros((nb, 2, 2), complex)
        dur = 0.0
        vw = 0.0
        for g in grp:
            ii = np.array([pos[int(k)] for k in g.bin_index])
            np.add.at(w, ii, g.weight)
            np.add.at(wom, ii, g.weight * g.omega_rps)
            np.add.at(wgain, ii, g.weight * g.highpass_gain)
            np.add.at(P, ii, g.weight[:, None, None] * g.periodogram)
            dur += g.duration_s
            vw += g.duration_s * g.speed_mps
        out.append(Segment(vw / dur, dur, wom / w, w, P / w[:, None, None], wgain / w, allk))
    return out


def merge_spectra(parts: Iterable[ChannelSpectra]) -> ChannelSpectra:
    """Join the spectra of several pieces (or runs) of one channel and vehicle into one."""
    parts = [p for p in parts if p is not None]
    if not parts:
        raise ValueError("nothing to merge")
    first = parts[0]
    for p in parts[1:]:
        if p.channel != first.channel or abs(p.fs_hz - first.fs_hz) > 1e-9 or abs(p.sensor_x_m - first.sensor_x_m) > 1e-9:
            raise ValueError("spectra of different channels, sample rates or sensor positions cannot be merged")
    dur = np.array([p.duration_s for p in parts]) + 1e-9
    nf = np.exp(np.average(np.log(np.array([p.noise_floor for p in parts])), axis=0, weights=dur))
    return ChannelSpectra(first.channel, first.fs_hz, first.sensor_x_m,
                          [s for p in parts for s in p.segments], (float(nf[0]), float(nf[1])))


def _segment(acc, rate, v, fs, sos, band_hz, wavelengths_m) -> Segment | None:
    n = acc.size
    pad = min(n - 1, int(3 * fs / 0.1))
    y = np.vstack([acc - np.mean(acc), rate - np.mean(rate)])
    y = scipy.signal.sosfiltfilt(sos, y, axis=1, padlen=pad)
    w = scipy.signal.windows.tukey(n, 0.1)
    Y = np.fft.rfft(y * w, axis=1)
    norm = float(np.sum(w * w))
    freq = np.fft.rfftfreq(n, 1.0 / fs)
    v_med = float(np.median(v))
    lo = max(band_hz[0], v_med / wavelengths_m[1])
    hi = min(band_hz[1], v_med / wavelengths_m[0], 0.45 * fs)
    if hi <= lo * (1 + 2 * BIN_RELATIVE_WIDTH):
        return None
    sel = (freq >= lo) & (freq <= hi)
    if sel.sum() < 8:
        return None
    f_sel, Ys = freq[sel], Y[:, sel]
    # bins on one global logarithmic grid, so that stretches at the same speed can be pooled bin by bin
    kk = np.floor(np.log(f_sel / _BIN_ORIGIN_HZ) / math.log1p(BIN_RELATIVE_WIDTH)).astype(np.int64)
    k0 = int(kk.min())
    idx = kk - k0
    edges = np.arange(int(idx.max()) + 1)
    cnt = np.bincount(idx, minlength=edges.size).astype(float)
    used = cnt > 0
    def pool(x):
        return np.bincount(idx, weights=x, minlength=edges.size)[used]
    c = cnt[used]
    f_mean = pool(f_sel) / c
    P = np.empty((c.size, 2, 2), complex)
    P[:, 0, 0] = pool(np.abs(Ys[0]) ** 2) / c / norm
    P[:, 1, 1] = pool(np.abs(Ys[1]) ** 2) / c / norm
    cross = Ys[0] * np.conj(Ys[1])
    P[:, 0, 1] = (pool(cross.real) + 1j * pool(cross.imag)) / c / norm
    P[:, 1, 0] = np.conj(P[:, 0, 1])
    _, h = scipy.signal.sosfreqz(sos, worN=f_mean, fs=fs)
    gain = np.abs(h) ** 4  # filtfilt: magnitude squared, power squared again
    return Segment(v_med, n / fs, 2 * math.pi * f_mean, c, P, gain, (np.flatnonzero(used) + k0).astype(np.int64))


# --------------------------------------------------------------------------------------------
# model spectra and likelihood
# --------------------------------------------------------------------------------------------
#: Nuisance parameters of every channel fit, in order after the vehicle log-multipliers.
NUISANCE = ("log_level", "log_noise_acc", "log_noise_rate", "tilt")
#: Spatial frequency the optional PSD tilt pivots about, rad/m (20 m wavelength).
_TILT_PIVOT_RAD_PER_M = 2 * math.pi / 20.0


def _solve_small(Z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve ``Z X = R`` for many small systems at once (``Z`` (nb, n, n), ``R`` (nb, n, m)).

    Gaussian elimination vectorised over the bins (numpy's batched LAPACK calls cost microseconds
    per 4x4 system, which dominated the likelihood).  No pivoting: the dynamic stiffness of a
    damped vehicle model has non-vanishing diagonal entries at every frequency ``omega > 0``.
    """
    A = np.array(Z, dtype=complex, copy=True)
    B = np.array(R, dtype=complex, copy=True)
    n = A.shape[1]
    for k in range(n - 1):
        f = A[:, k + 1:, k] / A[:, k, k][:, None]
        A[:, k + 1:, k:] -= f[:, :, None] * A[:, k, None, k:]
        B[:, k + 1:] -= f[:, :, None] * B[:, k, None, :]
    X = np.empty_like(B)
    for k in range(n - 1, -1, -1):
        acc = B[:, k]
        if k + 1 < n:
            acc = acc - np.einsum("bj,bjm->bm", A[:, k, k + 1:], X[:, k + 1:])
        X[:, k] = acc / A[:, k, k][:, None]
    return X


def _track_shape(channel: str, omega_rps: np.ndarray, speed_mps, fs_hz: float,
                 convention: str = "dissertation", fra_class: int = 4) -> np.ndarray:
    """``pi / dt * G(omega / v) / v``: the profile's spectrum per sample at the car-body centre."""
    g = np.asarray(fra_psd(omega_rps / speed_mps, fra_class, channel, convention), dtype=float)
    return math.pi * fs_hz * g / speed_mps


class ChannelModel:
    """Spectral model (eq. 1 of the module docstring) of one channel, with analytic derivatives.

    The model matrices are linear in every mass, stiffness and damping field, so with
    log-multipliers ``x`` they are ``X(x) = X_0 + sum_i (exp(x_i) - 1) dX_i`` where ``dX_i`` is the
    change of ``X`` when parameter ``i``'s fields are doubled (exact).

    Parameters
    ----------
    vehicle : VehicleParams
        The preset (multipliers relative to it).
    channel : {"vertical", "lateral"}
    keys : sequence of str
        Fitted parameters (keys of :data:`CHANNEL_PARAMETERS`).
    sensor_x_m : float
        Accelerometer position forward of the car-body centre, m.
    fs_hz : float
    """

    def __init__(self, vehicle: VehicleParams, channel: str, keys: Sequence[str], sensor_x_m: float, fs_hz: float):
        self.vehicle = vehicle
        self.channel = channel
        self.specs = _specs(channel, keys)
        self.keys = tuple(s.key for s in self.specs)
        self.sensor_x_m = float(sensor_x_m)
        self.fs_hz = float(fs_hz)
        base = build_model(vehicle, f"4dof-{channel}")
        self._base = tuple(np.asarray(m, dtype=float) for m in (base.M, base.C, base.K, base.K_in, base.C_in))
        self._d = []
        for spec in self.specs:
            m2 = build_model(apply_multipliers(vehicle, {spec.key: 2.0}, channel), f"4dof-{channel}")
            self._d.append(tuple(np.asarray(b2, float) - b0 for b2, b0 in
                                 zip((m2.M, m2.C, m2.K, m2.K_in, m2.C_in), self._base)))
        cb = base.body_index["car_body"]
        n = base.ndof
        self._c_acc = np.zeros(n)
        self._c_acc[cb["translation"]] = 1.0
        self._c_acc[cb["rotation"]] += self.sensor_x_m
        self._c_rate = np.zeros(n)
        self._c_rate[cb["rotation"]] = 1.0
        # Per-bin products below are einsum loops, never BLAS: the operands are tiny, and BLAS
        # threads waiting for a share of a loaded machine made single products take 50 ms (measured)

        self._offsets = np.asarray(base.input_offsets_m, dtype=float)
        self._lt = float(vehicle.half_wheelbase_m)
        self._shape_cache: dict[int, np.ndarray] = {}

    @property
    def n_vehicle(self) -> int:
        return len(self.keys)

    def matrices(self, x: np.ndarray):
        """``(M, C, K, K_in, C_in)`` at log-multipliers ``x``."""
        fac = np.expm1(np.asarray(x, dtype=float))
        out = [b.copy() for b in self._base]
        for f, d in zip(fac, self._d):
            for o, di in zip(out, d):
                o += f * di
        return out

    def transfer(self, xv: np.ndarray, omega_rps: np.ndarray, speed_mps, internals: bool = False):
        """Transfer ``g`` (nb, 2) from the profile at the car-body centre to (acc, rate).

        Bogie ``j`` sees the mean of its two axles at its own position: ``r_j = cos(omega l_t / v)
        exp(i omega x_j / v) P(omega)``.
        """
        M, C, K, Kin, Cin = self.matrices(xv)
        w = np.asarray(omega_rps, dtype=float)
        s = 1j * w
        v = np.broadcast_to(np.asarray(speed_mps, dtype=float), w.shape)
        Z = (s * s)[:, None, None] * M + s[:, None, None] * C + K
        u = np.cos(w * self._lt / v)[:, None] * np.exp(1j * np.outer(w, self._offsets) / v[:, None])
        rhs = np.einsum("bj,dj->bd", u, Kin) + s[:, None] * np.einsum("bj,dj->bd", u, Cin)
        Q = _solve_small(Z, rhs[:, :, None])[:, :, 0]
        g = np.stack([(s * s) * np.einsum("bd,d->b", Q, self._c_acc), s * np.einsum("bd,d->b", Q, self._c_rate)],
                     axis=1)
        return (g, (Z, Q, u, s)) if internals else g

    def spectrum(self, x: np.ndarray, seg: Segment, derivatives: bool = False):
        """Model cross-spectrum at a segment's bins, and optionally its derivatives.

        Parameters
        ----------
        x : ndarray (k + 4,)
            Log-multipliers, then :data:`NUISANCE` (level, noise acc, noise rate, tilt).
        seg : Segment
        derivatives : bool

        Returns
        -------
        f : ndarray (nb, 2, 2) complex
        df : list of ndarray (nb, 2, 2), one per entry of ``x`` (only with ``derivatives``)
        """
        k = self.n_vehicle
        xv = x[:k]
        lvl, na, nr, tilt = x[k], x[k + 1], x[k + 2], x[k + 3]
        g, (Z, Q, u, s) = self.transfer(xv, seg.omega_rps, seg.speed_mps, internals=True)
        w = seg.omega_rps
        v = seg.speed_mps
        key = id(seg)
        shape = self._shape_cache.get(key)
        if shape is None:
            shape = _track_shape(self.channel, w, v, self.fs_hz)
            self._shape_cache[key] = shape
        logratio = np.log(w / v / _TILT_PIVOT_RAD_PER_M)
        sp = math.exp(lvl) * shape * np.exp(tilt * logratio)
        hp = seg.highpass_gain
        ggh = g[:, :, None] * np.conj(g[:, None, :])
        sig = (sp * hp)[:, None, None] * ggh
        f = sig.copy()
        ea, er = math.exp(2 * na), math.exp(2 * nr)
        f[:, 0, 0] += ea * hp
        f[:, 1, 1] += er * hp
        if not derivatives:
            return f
        df = []
        ex = np.exp(xv)
        k = len(self._d)
        if k:
            R = np.empty(Q.shape + (k,), complex)
            for i, (dM, dC, dK, dKin, dCin) in enumerate(self._d):
                dZ = ex[i] * ((s * s)[:, None, None] * dM + s[:, None, None] * dC + dK)
                drhs = ex[i] * (np.einsum("bj,dj->bd", u, dKin) + s[:, None] * np.einsum("bj,dj->bd", u, dCin))
                R[:, :, i] = drhs - np.einsum("bij,bj->bi", dZ, Q)
            dQ = _solve_small(Z, R)  # (nb, ndof, k)
            for i in range(k):
                dg = np.stack([(s * s) * np.einsum("bd,d->b", dQ[:, :, i], self._c_acc),
                               s * np.einsum("bd,d->b", dQ[:, :, i], self._c_rate)], axis=1)
                t = dg[:, :, None] * np.conj(g[:, None, :])
                df.append((sp * hp)[:, None, None] * (t + np.conj(np.swapaxes(t, 1, 2))))
        df.append(sig)  # level
        e00 = np.zeros_like(f)
        e00[:, 0, 0] = 2 * ea * hp
        e11 = np.zeros_like(f)
        e11[:, 1, 1] = 2 * er * hp
        df += [e00, e11, sig * logratio[:, None, None]]
        return f, df


def _inv2(f: np.ndarray):
    """Inverse and determinant of Hermitian 2x2 blocks (nb, 2, 2)."""
    a, d = f[:, 0, 0].real, f[:, 1, 1].real
    b = f[:, 0, 1]
    det = a * d - (b * np.conj(b)).real
    inv = np.empty_like(f)
    inv[:, 0, 0] = d
    inv[:, 1, 1] = a
    inv[:, 0, 1] = -b
    inv[:, 1, 0] = -np.conj(b)
    return inv / det[:, None, None], det


def segment_terms(model: ChannelModel, x: np.ndarray, seg: Segment, gradient: bool = False,
                  information: bool = False):
    """Whittle terms of one segment: ``nll``, optionally its gradient, per-bin scores, information.

    Returns
    -------
    nll : float
        ``sum_b L_b [log det f_b + tr(f_b^-1 P_b)]``.
    grad : ndarray (n,) or None
    scores : ndarray (nb, n) or None
        Per-bin contributions to the gradient (for the sandwich covariance).
    info : ndarray (n, n) or None
        Expected information ``sum_b L_b tr(f^-1 df_i f^-1 df_j)``.
    """
    need = gradient or information
    res = model.spectrum(x, seg, derivatives=need)
    f, df = (res if need else (res, None))
    finv, det = _inv2(f)
    if np.any(det <= 0) or not np.all(np.isfinite(det)):
        return math.inf, None, None, None
    P = seg.periodogram
    wgt = seg.weight
    tr = np.einsum("bij,bji->b", finv, P).real
    nll = float(np.sum(wgt * (np.log(det) + tr)))
    grad = scores = info = None
    D = np.stack(df) if need else None  # (n, nb, 2, 2)
    if gradient:
        FP = np.einsum("bij,bjk->bik", finv, P)
        A = finv - np.einsum("bij,bjk->bik", FP, finv)
        scores = (wgt[:, None] * np.einsum("nbij,bji->bn", D, A).real)
        grad = scores.sum(axis=0)
    if information:
        G = np.einsum("bij,nbjk->nbik", finv, D)
        # tr(G_i G_j) for Hermitian 2x2 blocks, all pairs in one pass
        info = np.einsum("nbij,mbji,b->nm", G, G, wgt.astype(complex)).real
        info = 0.5 * (info + info.T)
    return nll, grad, scores, info


def neg_log_likelihood(model: ChannelModel, spectra: ChannelSpectra, x: np.ndarray, gradient: bool = False,
                       information: bool = False):
    """Whittle negative log-likelihood (up to a constant) of one channel's spectra.

    Parameters
    ----------
    model : ChannelModel
    spectra : ChannelSpectra
    x : ndarray (k + 4,)
        Log-multipliers of ``model.keys``, then :data:`NUISANCE`.
    gradient, information : bool
        Also return the gradient and the expected information (``inf`` value: invalid point).

    Returns
    -------
    float, or tuple ``(nll, grad, info)`` when ``gradient`` or ``information``
    """
    x = np.asarray(x, dtype=float)
    total = 0.0
    n = x.size
    g = np.zeros(n)
    info = np.zeros((n, n))
    for seg in spectra.stacked():
        nll, gs, _, inf_s = segment_terms(model, x, seg, gradient=gradient, information=information)
        if not math.isfinite(nll):
            total = math.inf
            break
        total += nll
        if gradient:
            g += gs
        if information:
            info += inf_s
    if gradient or information:
        return total, g, info
    return total


# --------------------------------------------------------------------------------------------
# fitting
# --------------------------------------------------------------------------------------------
@dataclass
class ChannelFit:
    """Maximum-likelihood fit of one channel.

    Attributes
    ----------
    channel : str
    keys : tuple of str
        Fitted vehicle parameters (log-multipliers of the preset fields).
    log_multipliers : ndarray (k,)
    covariance : ndarray (k, k)
        Of the log-multipliers, nuisance parameters accounted for: the sandwich estimate
        ``F^-1 J F^-1`` (``F`` the expected information, ``J`` the sum of per-bin score products,
        both with the prior's precision), which stays honest when the model is not quite right;
        NaN when the information is singular.
    nuisance : dict
        ``log_level``, ``log_noise_acc``, ``log_noise_rate``, ``tilt``.
    nll : float
        Negative log-likelihood at the optimum (without the prior).
    nll_preset : float
        The same with the vehicle at the preset (nuisance re-fitted).
    n_bins, n_frequencies : int
    duration_s : float
    converged : bool
    n_evaluations : int
    elapsed_s : float
    x : ndarray
        The whole parameter vector at the optimum (vehicle, then :data:`NUISANCE`).
    at_bound : tuple of str
        Vehicle parameters that ended on their bound (the interval is then not trustworthy).
    """

    channel: str
    keys: tuple[str, ...]
    log_multipliers: np.ndarray
    covariance: np.ndarray
    nuisance: dict
    nll: float
    nll_preset: float
    n_bins: int
    n_frequencies: int
    duration_s: float
    converged: bool
    n_evaluations: int
    elapsed_s: float
    x: np.ndarray | None = None
    at_bound: tuple[str, ...] = ()

    @property
    def lr_statistic(self) -> float:
        """``2 (log L_fit - log L_preset)``."""
        return float(2.0 * (self.nll_preset - self.nll))

    @property
    def std_error(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None))

    def multipliers(self) -> dict[str, float]:
        return {k: float(math.exp(x)) for k, x in zip(self.keys, self.log_multipliers)}


def _nuisance_start(model: ChannelModel, spectra: ChannelSpectra, xv: np.ndarray | None = None,
                    noise: tuple[float, float] | None = None) -> np.ndarray:
    """Start values: noise from the high-frequency floor, level by matching the acc power."""
    if noise is None:
        noise = (math.log(max(spectra.noise_floor[0], 1e-6)), math.log(max(spectra.noise_floor[1], 1e-8)))
    if xv is None:
        xv = np.zeros(model.n_vehicle)
    num = den = 0.0
    x = np.concatenate([xv, [0.0, -30.0, -30.0, 0.0]])
    for seg in spectra.stacked():
        f1 = model.spectrum(x, seg)
        num += float(np.sum(seg.weight * seg.periodogram[:, 0, 0].real))
        den += float(np.sum(seg.weight * f1[:, 0, 0].real))
    level = math.log(num / den) if num > 0 and den > 0 else 0.0
    return np.array([level, noise[0], noise[1], 0.0])


def _fisher_scoring(fgi, x0, lo, hi, max_iter=60, tol=1e-5):
    """Bounded Fisher scoring with backtracking (Newton steps with the expected information).

    ``fgi(x) -> (f, grad, info)``; ``f(x)`` alone via ``fgi(x, False)``.  Returns
    ``(x, f, grad, info, converged, n_evaluations)``.
    """
    x = np.clip(np.asarray(x0, float), lo, hi)
    f, g, F = fgi(x)
    n_eval = 1
    converged = False
    fixed = hi - lo <= 0
    for _ in range(max_iter):
        eps = 1e-10
        blocked = fixed | ((x <= lo + eps) & (g > 0)) | ((x >= hi - eps) & (g < 0))
        free = ~blocked
        if not np.any(free):
            converged = True
            break
        Ff = F[np.ix_(free, free)]
        lam = 1e-9 * max(float(np.trace(Ff)) / max(free.sum(), 1), 1e-300)
        try:
            step_f = -np.linalg.solve(Ff + lam * np.eye(free.sum()), g[free])
        except np.linalg.LinAlgError:
            step_f = -g[free] / max(float(np.max(np.diag(Ff))), 1.0)
        step = np.zeros_like(x)
        step[free] = step_f
        # the expected decrease of a full step; stop when it is negligible
        dec = -float(g[free] @ step_f)
        if dec < tol:
            converged = True
            break
        t = 1.0
        accepted = False
        while t > 1e-8:
            xn = np.clip(x + t * step, lo, hi)
            fn = fgi(xn, False)
            n_eval += 1
            if math.isfinite(fn) and fn <= f + 1e-4 * float(g @ (xn - x)):
                accepted = True
                break
            t *= 0.5
        if not accepted:
            converged = dec < 1e-3
            break
        x = xn
        f, g, F = fgi(x)
        n_eval += 1
    return x, f, g, F, converged, n_eval


def _bfgs_polish(fg, x0, F0, lo, hi, max_iter=100, gtol=1e-6):
    """Projected BFGS from the Fisher-scoring optimum, started with the inverse information.

    (scipy's L-BFGS-B would do; on the shared machine its tiny BLAS calls waited ~10 ms each for
    threads, which made it the most expensive part of a fit.)  ``fg(x) -> (f, grad)``, ``fg(x,
    False) -> f``.  Returns ``(x, f)``.
    """
    x = np.clip(np.asarray(x0, float), lo, hi)
    f, g = fg(x)
    fixed = hi - lo <= 0
    n = x.size
    free = ~fixed
    try:
        Hi = np.zeros((n, n))
        Hi[np.ix_(free, free)] = np.linalg.inv(F0[np.ix_(free, free)] + 1e-12 * np.eye(free.sum()))
    except np.linalg.LinAlgError:
        Hi = np.diag(free.astype(float))
    for _ in range(max_iter):
        blocked = fixed | ((x <= lo + 1e-10) & (g > 0)) | ((x >= hi - 1e-10) & (g < 0))
        gf = np.where(blocked, 0.0, g)
        if np.max(np.abs(gf)) < gtol:
            break
        d = -(Hi @ gf)
        d[blocked] = 0.0
        if float(gf @ d) >= 0:  # not a descent direction: restart from the gradient
            Hi = np.diag((~blocked).astype(float)) / max(float(np.max(np.abs(np.diag(F0)))), 1.0)
            d = -(Hi @ gf)
        t = 1.0
        while t > 1e-10:
            xn = np.clip(x + t * d, lo, hi)
            fn = fg(xn, False)
            if math.isfinite(fn) and fn <= f + 1e-4 * float(g @ (xn - x)):
                break
            t *= 0.5
        else:
            break
        fn, gn = fg(xn)
        s_, y_ = xn - x, gn - g
        sy = float(s_ @ y_)
        if sy > 1e-12 * float(np.linalg.norm(s_) * np.linalg.norm(y_) + 1e-300):
            rho = 1.0 / sy
            I = np.eye(n)
            Hi = (I - rho * np.outer(s_, y_)) @ Hi @ (I - rho * np.outer(y_, s_)) + rho * np.outer(s_, s_)
        converged = f - fn < 1e-10 * max(1.0, abs(f))
        x, f, g = xn, fn, gn
        if converged:
            break
    return x, f


def fit_channel(spectra: ChannelSpectra, vehicle: VehicleParams, keys: Sequence[str] | None = None, *,
                fit_tilt: bool = False, prior: "Prior | None" = None, bounds_log: float = math.log(4.0),
                starts: Sequence[Mapping[str, float]] | None = None, screen: bool = True,
                covariance: bool = True) -> ChannelFit:
    """Maximum-a-posteriori log-multipliers of the preset fields for one channel.

    Parameters
    ----------
    spectra : ChannelSpectra
        From :func:`channel_spectra` (one or several runs of one vehicle).
    vehicle : VehicleParams
        The preset (the multipliers are relative to it).
    keys : sequence of str, optional
        Parameters to fit (default :data:`DEFAULT_KEYS`).
    fit_tilt : bool
        Also fit a tilt of the track PSD shape (nuisance).
    prior : Prior, optional
        Gaussian prior on log-multipliers (default :func:`preset_prior`: weak on the primary
        suspension, none on the rest); parameters it does not cover have a flat prior.
    bounds_log : float
        Each log-multiplier stays within +- this value (default: a factor of 4).
    starts : sequence of mappings key -> multiplier, optional
        Extra start points (the preset and the prior mean are always tried).
    screen : bool
        Also start from the best points of a coarse grid over the first three parameters (the
        likelihood has local optima where a body mode is weakly excited at the run's speed).
    covariance : bool
        Compute the covariance (needed for intervals).

    Returns
    -------
    ChannelFit
    """
    t0 = time.perf_counter()
    keys = tuple(keys) if keys is not None else DEFAULT_KEYS
    model = ChannelModel(vehicle, spectra.channel, keys, spectra.sensor_x_m, spectra.fs_hz)
    k = model.n_vehicle
    if not spectra.segments:
        raise ValueError("no steady-speed stretch long enough to calibrate on")
    nuis0 = _nuisance_start(model, spectra)
    if prior is None:
        prior = preset_prior(keys)
    pm, P_inv = prior.on(keys)
    if not np.any(P_inv):
        pm = P_inv = None
    n_eval = [0]

    def fgi(x, derivs=True, with_prior=True, info=True):
        n_eval[0] += 1
        if derivs:
            val, g, F = neg_log_likelihood(model, spectra, x, gradient=True, information=info)
        else:
            val = neg_log_likelihood(model, spectra, x)
        if with_prior and pm is not None and P_inv is not None and math.isfinite(val):
            d = x[:k] - pm
            val += 0.5 * float(d @ P_inv @ d)
            if derivs:
                g = g.copy()
                g[:k] += P_inv @ d
                F = F.copy()
                F[:k, :k] += P_inv
        return (val, g, F) if derivs else val

    lo = np.concatenate([np.full(k, -bounds_log), [nuis0[0] - 15, nuis0[1] - 8, nuis0[2] - 8,
                                                  -3.0 if fit_tilt else 0.0]])
    hi = np.concatenate([np.full(k, bounds_log), [nuis0[0] + 15, nuis0[1] + 4, nuis0[2] + 4,
                                                 3.0 if fit_tilt else 0.0]])
    # the preset: nuisance only
    lo0, hi0 = lo.copy(), hi.copy()
    lo0[:k] = hi0[:k] = 0.0
    x_pre, _, _, _, _, _ = _fisher_scoring(lambda x, d=True: fgi(x, d, with_prior=False),
                                           np.concatenate([np.zeros(k), nuis0]), lo0, hi0)
    nll_preset = float(fgi(x_pre, False, with_prior=False))
    nuis_preset = x_pre[k:]

    start_list = [np.zeros(k)]
    if pm is not None:
        start_list.append(np.clip(pm, -bounds_log, bounds_log))
    for st in starts or ():
        start_list.append(np.clip([math.log(float(st.get(kk, 1.0))) for kk in keys], -bounds_log, bounds_log))
    if screen and k >= 2:
        start_list += _screen(model, spectra, nuis_preset, k, bounds_log)
    best = None
    for xs in start_list:
        z0 = np.concatenate([xs, nuis_preset])
        z0[k] = _nuisance_start(model, spectra, xs, (nuis_preset[1], nuis_preset[2]))[0]
        res = _fisher_scoring(fgi, z0, lo, hi)
        if best is None or res[1] < best[1] - 1e-9:
            best = res
    x, fbest, _, F, converged, _ = best
    # Fisher scoring crawls along flat valleys (the expected information exceeds the curvature
    # there): polish with quasi-Newton steps on the analytic gradient
    xp, fp = _bfgs_polish(lambda z, d=True: fgi(z, d, info=False)[:2] if d else fgi(z, False), x, F, lo, hi)
    if fp < fbest:
        x = xp
        F = fgi(x)[2]
    nll = float(fgi(x, False, with_prior=False))
    cov = _covariance(model, spectra, x, F, fit_tilt, k, P_inv) if covariance else np.full((k, k), np.nan)
    at_bound = tuple(kk for kk, v in zip(keys, x[:k]) if abs(abs(v) - bounds_log) < 1e-6)
    nbins = sum(s.omega_rps.size for s in spectra.segments)
    nfreq = int(sum(np.sum(s.weight) for s in spectra.segments))
    return ChannelFit(channel=spectra.channel, keys=keys, log_multipliers=x[:k].copy(), covariance=cov,
                      nuisance={name: float(v) for name, v in zip(NUISANCE, x[k:])},
                      nll=nll, nll_preset=nll_preset, n_bins=nbins, n_frequencies=nfreq,
                      duration_s=spectra.duration_s, converged=bool(converged), n_evaluations=n_eval[0],
                      elapsed_s=time.perf_counter() - t0, x=x.copy(), at_bound=at_bound)


#: Parameters fitted by default (docs/calibration.md, identifiability): the secondary suspension
#: and the car-body inertia, which a run identifies to about 1 %, and the primary suspension,
#: which it identifies only partly (kept near the preset by :data:`PRESET_PRIOR_SD`).
DEFAULT_KEYS = ("k_s", "c_s", "I_c", "k_p", "c_p")
#: Log-normal prior standard deviation around the preset for weakly identified parameters (0.5 is
#: a factor 1.65 per sigma: worn or half-rate primary suspensions are within 1.4 sigma).
PRESET_PRIOR_SD = {"k_p": 0.5, "c_p": 0.5, "m_b": 0.3}


@dataclass
class Prior:
    """Gaussian prior on log-multipliers.

    Attributes
    ----------
    keys : tuple of str
    mean : ndarray (m,)
    cov : ndarray (m, m)
    source : str
        ``"preset"`` or ``"reference"`` (a reference-based calibration) or ``"pooled"``.
    """

    keys: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray
    source: str = "preset"

    def on(self, keys: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """Mean (k,) and precision (k, k) over ``keys`` (zero precision where not covered)."""
        k = len(keys)
        mean = np.zeros(k)
        prec = np.zeros((k, k))
        idx = [i for i, kk in enumerate(keys) if kk in self.keys]
        if idx:
            src = [self.keys.index(keys[i]) for i in idx]
            C = np.asarray(self.cov, float)[np.ix_(src, src)]
            mean[idx] = np.asarray(self.mean, float)[src]
            prec[np.ix_(idx, idx)] = np.linalg.inv(C)
        return mean, prec

    def to_dict(self) -> dict[str, Any]:
        return {"keys": list(self.keys), "mean": np.asarray(self.mean).tolist(),
                "cov": np.asarray(self.cov).tolist(), "source": self.source}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Prior":
        return cls(tuple(d["keys"]), np.asarray(d["mean"], float), np.asarray(d["cov"], float), d.get("source", ""))


def preset_prior(keys: Sequence[str]) -> Prior:
    """The default prior: :data:`PRESET_PRIOR_SD` around the preset for the keys it names."""
    ks = tuple(k for k in keys if k in PRESET_PRIOR_SD)
    return Prior(ks, np.zeros(len(ks)), np.diag([PRESET_PRIOR_SD[k] ** 2 for k in ks]), "preset")
_SCREEN_GRID = (0.55, 1.0, 1.8)


def _screen(model, spectra, nuis, k, bounds_log, n_best=2):
    """Best points of a coarse grid over the first (up to) three parameters (level power-matched)."""
    m = min(k, 3)
    grid = np.array(np.meshgrid(*[np.log(_SCREEN_GRID)] * m, indexing="ij")).reshape(m, -1).T
    segs = spectra.stacked()
    vals = []
    for gpt in grid:
        xv = np.zeros(k)
        xv[:m] = gpt
        total = 0.0
        for seg in segs:
            # one model evaluation: the track term at level 1, scaled to the measured acc power
            sig = model.spectrum(np.concatenate([xv, [0.0, -30.0, -30.0, 0.0]]), seg)
            lvl = float(np.sum(seg.weight * seg.periodogram[:, 0, 0].real) / max(np.sum(seg.weight * sig[:, 0, 0].real), 1e-300))
            f = sig * lvl
            f[:, 0, 0] += math.exp(2 * nuis[1]) * seg.highpass_gain
            f[:, 1, 1] += math.exp(2 * nuis[2]) * seg.highpass_gain
            finv, det = _inv2(f)
            if np.any(det <= 0):
                total = math.inf
                break
            total += float(np.sum(seg.weight * (np.log(det) + np.einsum("bij,bji->b", finv, seg.periodogram).real)))
        vals.append(total)
    out = []
    for i in np.argsort(vals)[:n_best]:
        xv = np.zeros(k)
        xv[:m] = grid[i]
        out.append(np.clip(xv, -bounds_log, bounds_log))
    return out


def _covariance(model, spectra, x, F, fit_tilt, k, P_inv=None):
    """Sandwich covariance ``F^-1 (J + P) F^-1`` of the vehicle log-multipliers (nuisance included).

    ``F`` is the expected information plus the prior precision ``P``; ``J`` the sum of the per-bin
    score products, i.e. the observed spread of the data's information (it stays honest when the
    model is not quite right; with the model right ``J ~ F - P`` and the result is ``F^-1``).
    """
    n = x.size
    free = [i for i in range(n) if fit_tilt or i != k + 3]
    J = np.zeros((n, n))
    for seg in spectra.stacked():
        _, _, sc, _ = segment_terms(model, x, seg, gradient=True)
        J += sc.T @ sc
    if P_inv is not None:
        J[:k, :k] += P_inv
    Ff = F[np.ix_(free, free)]
    Jf = J[np.ix_(free, free)]
    try:
        Fi = np.linalg.inv(Ff)
    except np.linalg.LinAlgError:
        return np.full((k, k), np.nan)
    out = (Fi @ Jf @ Fi)[:k, :k]
    out = 0.5 * (out + out.T)
    if not np.all(np.isfinite(out)) or np.any(np.diag(out) <= 0):
        return np.full((k, k), np.nan)
    return out


# --------------------------------------------------------------------------------------------
# modes
# --------------------------------------------------------------------------------------------
def car_body_modes(vehicle: VehicleParams, channel: str) -> list[dict[str, Any]]:
    """Oscillatory modes of the 4DOF model of a channel dominated by the car body.

    Returns
    -------
    list of dict
        ``{"mode": "bounce"|"pitch"|"sway"|"yaw", "frequency_hz": undamped natural frequency
        |lambda| / 2 pi, "damping_ratio": -Re(lambda) / |lambda|}`` sorted by frequency.
    """
    mdl = build_model(vehicle, f"4dof-{channel}")
    n = mdl.ndof
    Minv = np.linalg.inv(mdl.M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ mdl.K, -Minv @ mdl.C]])
    lam, vec = np.linalg.eig(A)
    names = ("bounce", "pitch") if channel == "vertical" else ("sway", "yaw")
    cb = mdl.body_index["car_body"]
    out = []
    for i in np.flatnonzero(lam.imag > 1e-9):
        v = vec[:n, i]
        # kinetic-energy share of the car-body DOFs (translation, rotation)
        e = np.abs(v) ** 2 * np.diag(mdl.M)
        e = e / e.sum()
        j = int(np.argmax(e))
        if j not in (cb["translation"], cb["rotation"]):
            continue
        mode = names[0] if j == cb["translation"] else names[1]
        out.append({"mode": mode, "frequency_hz": float(abs(lam[i]) / (2 * math.pi)),
                    "damping_ratio": float(-lam[i].real / abs(lam[i]))})
    out.sort(key=lambda m: m["frequency_hz"])
    return out


# --------------------------------------------------------------------------------------------
# information and identifiability
# --------------------------------------------------------------------------------------------
def expected_information(spectra: ChannelSpectra, vehicle: VehicleParams, keys: Sequence[str] | None = None, *,
                         x: np.ndarray | None = None, tilt: bool = False) -> tuple[np.ndarray, list[str]]:
    """Expected (Whittle) Fisher information of the log-multipliers and the nuisance parameters.

    ``F_ij = sum_b L_b tr(f^-1 df/dx_i f^-1 df/dx_j)`` over the bins and weights of ``spectra``
    (only its layout is used -- speeds, bins, weights, noise floor -- not its periodograms).

    Parameters
    ----------
    spectra : ChannelSpectra
    vehicle : VehicleParams
        Point of the analysis when ``x`` is None (multipliers 1, FRA class-4 level, the spectra's
        noise floor).
    keys : sequence of str, optional
        Vehicle parameters (default: all of :data:`CHANNEL_PARAMETERS` for the channel).
    x : ndarray (k + 4,), optional
        Full parameter vector (log-multipliers then :data:`NUISANCE`).
    tilt : bool
        Include the PSD tilt as a parameter.

    Returns
    -------
    info : ndarray (n, n)
    names : list of str
        The keys, then ``log_level``, ``log_noise_acc``, ``log_noise_rate`` [, ``tilt``].
    """
    keys = [s.key for s in _specs(spectra.channel, keys)]
    model = ChannelModel(vehicle, spectra.channel, keys, spectra.sensor_x_m, spectra.fs_hz)
    k = len(keys)
    if x is None:
        x = np.concatenate([np.zeros(k), [0.0, math.log(spectra.noise_floor[0]), math.log(spectra.noise_floor[1]), 0.0]])
    info = np.zeros((k + 4, k + 4))
    for seg in spectra.stacked():
        info += segment_terms(model, np.asarray(x, float), seg, information=True)[3]
    names = keys + list(NUISANCE)
    if not tilt:
        info = info[: k + 3, : k + 3]
        names = names[: k + 3]
    return info, names


def profiled_covariance(info: np.ndarray, k: int) -> np.ndarray:
    """Covariance of the first ``k`` parameters with the others profiled out (``(F^-1)[:k, :k]``).

    A singular information gives ``inf`` variances for every parameter touching its null space.
    """
    A = info[:k, :k]
    B = info[:k, k:]
    D = info[k:, k:]
    S = A - B @ np.linalg.solve(D, B.T) if D.size else A
    S = 0.5 * (S + S.T)
    w, V = np.linalg.eigh(S)
    tol = max(float(np.max(np.abs(w))), 1e-300) * 1e-10
    good = w > tol
    inv_w = np.where(good, 1.0 / np.where(good, w, 1.0), 0.0)
    cov = (V * inv_w) @ V.T
    if not np.all(good):
        touch = np.any(np.abs(V[:, ~good]) > 1e-6, axis=1)
        cov[touch, :] = np.inf
        cov[:, touch] = np.inf
    return cov


# --------------------------------------------------------------------------------------------
# whole-vehicle calibration, decision, intervals
# --------------------------------------------------------------------------------------------
#: Significance level of the likelihood-ratio test that decides whether a calibration is used.
ALPHA = 1e-3


def lr_threshold(n_params: int, n_frequencies: int, alpha: float = ALPHA) -> float:
    """The likelihood ratio a calibration must exceed to be used.

    Both the chi-square test at level ``alpha`` and the Bayesian information criterion (``k ln n``
    with ``n`` the Fourier frequencies fitted) must prefer the calibration.  The BIC term guards
    against the small, real misfit of any rigid-body model on long records: with tens of thousands
    of frequencies a chi-square test alone declares a few-per-cent model imperfection
    "significant" (measured on the simulated curved demo line: LR 14-43 for the preset car).
    """
    chi2 = float(scipy.stats.chi2.ppf(1.0 - alpha, n_params))
    return max(chi2, n_params * math.log(max(n_frequencies, 2)))
#: Multipliers whose 95 % interval is wider than this factor either way are reported as "not
#: identified" (the prior, not the data, sets them).
IDENTIFIED_MAX_FACTOR = 1.5


@dataclass
class Calibration:
    """Calibration of one vehicle from one run (or pooled runs).

    Attributes
    ----------
    preset : VehicleParams
        The named preset the multipliers refer to.
    fits : dict channel -> ChannelFit
    used_channels : tuple of str
        Channels whose calibration passed the likelihood-ratio test.
    vehicle : VehicleParams
        The vehicle to analyse with: the preset with the used channels' multipliers applied.
    alpha : float
        Test level.
    source : str
        ``"output-only"``, ``"reference"`` or ``"pooled"``.
    elapsed_s : float
    """

    preset: VehicleParams
    fits: dict[str, ChannelFit]
    used_channels: tuple[str, ...]
    vehicle: VehicleParams
    alpha: float = ALPHA
    source: str = "output-only"
    elapsed_s: float = 0.0
    n_runs: int = 1

    @property
    def used(self) -> bool:
        return bool(self.used_channels)

    def threshold(self, channel: str) -> float:
        """Likelihood-ratio threshold of a channel (:func:`lr_threshold`)."""
        f = self.fits[channel]
        return lr_threshold(len(f.keys), f.n_frequencies, self.alpha)

    def prior(self, channel: str) -> Prior:
        """This calibration as a prior for later fits (posterior mean and covariance)."""
        f = self.fits[channel]
        cov = f.covariance if np.all(np.isfinite(f.covariance)) else np.diag(np.full(len(f.keys), 1.0))
        return Prior(f.keys, f.log_multipliers.copy(), cov.copy(), self.source)

    def to_dict(self, n_samples: int = 150, seed: int = 0) -> dict[str, Any]:
        """JSON-able summary: per channel the fitted vs preset parameters with 95 % intervals,
        the car-body modes (frequency, damping ratio) with 95 % intervals, the likelihood gain,
        the test and whether the calibration is used."""
        rng = np.random.default_rng(seed)
        channels = {}
        for ch, f in self.fits.items():
            se = f.std_error
            params = []
            for spec, x, s in zip(_specs(ch, f.keys), f.log_multipliers, se):
                field0 = spec.fields[0]
                base = float(getattr(self.preset, field0))
                ok = bool(np.isfinite(s))
                lo_f, hi_f = (math.exp(x - 1.96 * s), math.exp(x + 1.96 * s)) if ok else (None, None)
                params.append({
                    "key": spec.key, "field": field0, "label": spec.label, "preset": base,
                    "fitted": base * math.exp(x), "multiplier": math.exp(x),
                    "interval95": [base * lo_f, base * hi_f] if ok else None,
                    "multiplier_interval95": [lo_f, hi_f] if ok else None,
                    "std_log": float(s) if ok else None,
                    "identified": bool(ok and math.exp(1.96 * s) <= IDENTIFIED_MAX_FACTOR),
                })
            fitted_vehicle = apply_multipliers(self.preset, f.multipliers(), ch)
            modes_fit = car_body_modes(fitted_vehicle, ch)
            modes_pre = car_body_modes(self.preset, ch)
            intervals = _mode_intervals(self.preset, ch, f, rng, n_samples)
            modes = []
            for m in modes_fit:
                pre = next((p for p in modes_pre if p["mode"] == m["mode"]), None)
                iv = intervals.get(m["mode"], {})
                modes.append({**m, "frequency_interval95_hz": iv.get("frequency_hz"),
                              "damping_interval95": iv.get("damping_ratio"),
                              "preset_frequency_hz": pre["frequency_hz"] if pre else None,
                              "preset_damping_ratio": pre["damping_ratio"] if pre else None})
            thr = self.threshold(ch)
            lr = f.lr_statistic
            used = ch in self.used_channels
            if used:
                why = f"the data contradict the preset: likelihood-ratio {lr:.1f} > {thr:.1f} (p < {self.alpha:g})"
            elif not f.converged:
                why = "the fit did not converge"
            else:
                why = f"no significant improvement over the preset: likelihood-ratio {lr:.1f} <= {thr:.1f}"
            channels[ch] = {
                "used": used, "reason": why, "lr_statistic": lr, "threshold": thr,
                "log_likelihood_gain": -(f.nll - f.nll_preset), "parameters": params, "modes": modes,
                "nuisance": f.nuisance, "duration_s": f.duration_s, "n_bins": f.n_bins,
                "n_frequencies": f.n_frequencies,
                "converged": f.converged, "at_bound": list(f.at_bound), "elapsed_s": f.elapsed_s,
                "covariance_log": np.asarray(f.covariance).tolist(), "keys": list(f.keys),
                "log_multipliers": f.log_multipliers.tolist(),
            }
        return {"source": self.source, "preset": self.preset.name, "used": self.used,
                "used_channels": list(self.used_channels), "alpha": self.alpha, "n_runs": self.n_runs,
                "mass_reference": "car-body mass of the preset (only ratios such as k/m are identifiable)",
                "vehicle": self.vehicle.to_dict(), "channels": channels, "elapsed_s": self.elapsed_s}


def _mode_intervals(preset: VehicleParams, channel: str, fit: ChannelFit, rng, n: int) -> dict[str, dict]:
    """95 % intervals of the car-body modes by sampling the log-multipliers' posterior.

    (The delta method was tried: its frequency intervals came out up to 40 % narrower than the
    sampled ones, because the modes depend non-linearly on the weakly determined primary.)
    """
    if not np.all(np.isfinite(fit.covariance)) or n <= 0:
        return {}
    try:
        L = np.linalg.cholesky(fit.covariance + 1e-12 * np.eye(len(fit.keys)))
    except np.linalg.LinAlgError:
        return {}
    samples: dict[str, dict[str, list]] = {}
    for z in rng.standard_normal((n, len(fit.keys))):
        x = fit.log_multipliers + L @ z
        try:
            veh = apply_multipliers(preset, dict(zip(fit.keys, np.exp(x))), channel)
        except ValueError:
            continue
        for m in car_body_modes(veh, channel):
            d = samples.setdefault(m["mode"], {"frequency_hz": [], "damping_ratio": []})
            d["frequency_hz"].append(m["frequency_hz"])
            d["damping_ratio"].append(m["damping_ratio"])
    return {mode: {k: [float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))] for k, v in d.items()}
            for mode, d in samples.items() if len(d["frequency_hz"]) >= n // 2}


def calibrate(spectra: Mapping[str, ChannelSpectra], preset: VehicleParams, *,
              priors: Mapping[str, Prior] | None = None, keys: Sequence[str] | None = None,
              alpha: float = ALPHA, fit_tilt: bool = False, name: str | None = None) -> Calibration:
    """Calibrate a vehicle from the spectra of its run(s) and decide whether to use it.

    Parameters
    ----------
    spectra : mapping channel -> ChannelSpectra
        ``"vertical"`` and/or ``"lateral"`` (:func:`channel_spectra`).
    preset : VehicleParams
        The named preset (prior centre and the reference of the multipliers).
    priors : mapping channel -> Prior, optional
        E.g. a reference-based calibration of this vehicle (:meth:`Calibration.prior`); default
        :func:`preset_prior`.
    keys : sequence of str, optional
        Fitted parameters (default :data:`DEFAULT_KEYS`).
    alpha : float
        Level of the likelihood-ratio test: a channel's calibration is used only when
        ``2 (log L_fit - log L_preset)`` exceeds :func:`lr_threshold` (the chi-square ``1 - alpha``
        quantile with as many degrees of freedom as fitted parameters, and the BIC penalty).
    fit_tilt : bool
        Fit a tilt of the track PSD (nuisance).
    name : str, optional
        Name of the calibrated vehicle (default ``<preset>-calibrated``).

    Returns
    -------
    Calibration
    """
    t0 = time.perf_counter()
    fits: dict[str, ChannelFit] = {}
    used = []
    vehicle = preset
    for ch in CHANNELS:
        sp = spectra.get(ch)
        if sp is None or not sp.segments:
            continue
        prior = (priors or {}).get(ch)
        f = fit_channel(sp, preset, keys, fit_tilt=fit_tilt, prior=prior)
        fits[ch] = f
        if f.converged and f.lr_statistic > lr_threshold(len(f.keys), f.n_frequencies, alpha):
            used.append(ch)
            vehicle = apply_multipliers(vehicle, f.multipliers(), ch)
    if used:
        vehicle = vehicle.replace(name=name or f"{preset.name}-calibrated",
                                  source=f"{preset.source}; calibrated from run data ({', '.join(used)})")
    return Calibration(preset=preset, fits=fits, used_channels=tuple(used), vehicle=vehicle, alpha=alpha,
                       elapsed_s=time.perf_counter() - t0)


def run_spectra(pieces: Iterable[Mapping[str, Any]], *, sensor_x_m: float, fs_hz: float,
                max_total_s: float | None = 900.0, **kwargs) -> dict[str, ChannelSpectra]:
    """Spectra of both channels from the pieces of one run.

    Parameters
    ----------
    pieces : iterable of mapping
        Each with ``speed_mps`` and per channel ``acc_vertical_mps2``, ``rate_pitch_rps``,
        ``acc_lateral_mps2``, ``rate_yaw_rps`` (arrays of one length, vehicle axes).
    sensor_x_m : float
        Accelerometer position forward of the car-body centre, m.
    fs_hz : float
    max_total_s : float, optional
        Cost bound: at most this much data per channel (evenly spread over the run).
    **kwargs
        Passed to :func:`channel_spectra`.

    Returns
    -------
    dict channel -> ChannelSpectra (channels without a usable stretch are left out)
    """
    pieces = list(pieces)
    total = sum(np.size(p["speed_mps"]) for p in pieces) / fs_hz
    out = {}
    for ch, acc_key, rate_key in (("vertical", "acc_vertical_mps2", "rate_pitch_rps"),
                                  ("lateral", "acc_lateral_mps2", "rate_yaw_rps")):
        parts = []
        for p in pieces:
            share = None
            if max_total_s is not None and total > 0:
                share = max_total_s * np.size(p["speed_mps"]) / fs_hz / total
            parts.append(channel_spectra(ch, p[acc_key], p[rate_key], p["speed_mps"], fs_hz,
                                         sensor_x_m=sensor_x_m, max_total_s=share, **kwargs))
        parts = [q for q in parts if q.segments]
        if parts:
            out[ch] = merge_spectra(parts)
    return out


# --------------------------------------------------------------------------------------------
# pooling a vehicle's runs; runs that contradict their vehicle
# --------------------------------------------------------------------------------------------
@dataclass
class RunEstimate:
    """One run's calibration of one channel in Gaussian form (what pooling needs and stores).

    Attributes
    ----------
    channel : str
    keys : tuple of str
    mean : ndarray (k,)
        Posterior log-multipliers.
    cov : ndarray (k, k)
        Their covariance (finite).
    prior : Prior
        The prior the run was fitted with (taken out again when pooling, so that it counts once).
    run_id : str
    duration_s : float
    """

    channel: str
    keys: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray
    prior: Prior
    run_id: str = ""
    duration_s: float = 0.0
    n_frequencies: int = 0

    @classmethod
    def from_fit(cls, fit: ChannelFit, prior: Prior | None = None, run_id: str = "") -> "RunEstimate":
        return cls(fit.channel, fit.keys, fit.log_multipliers.copy(), np.asarray(fit.covariance, float).copy(),
                   prior or preset_prior(fit.keys), run_id, fit.duration_s, fit.n_frequencies)

    def data_information(self) -> tuple[np.ndarray, np.ndarray]:
        """Precision and precision-weighted mean of the data alone (posterior minus prior)."""
        P = np.linalg.inv(self.cov)
        pm, pp = self.prior.on(self.keys)
        Pd = P - pp
        return 0.5 * (Pd + Pd.T), P @ self.mean - pp @ pm

    def to_dict(self) -> dict[str, Any]:
        return {"channel": self.channel, "keys": list(self.keys), "mean": self.mean.tolist(),
                "cov": self.cov.tolist(), "prior": self.prior.to_dict(), "run_id": self.run_id,
                "duration_s": self.duration_s, "n_frequencies": self.n_frequencies}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RunEstimate":
        return cls(d["channel"], tuple(d["keys"]), np.asarray(d["mean"], float), np.asarray(d["cov"], float),
                   Prior.from_dict(d["prior"]), d.get("run_id", ""), float(d.get("duration_s", 0.0)),
                   int(d.get("n_frequencies", 0)))


@dataclass
class PooledEstimate:
    """Precision-weighted combination of a vehicle's runs for one channel.

    Attributes
    ----------
    channel : str
    keys : tuple of str
    mean, cov : ndarray
        Pooled posterior (the prior counted once).
    n_runs : int
    run_ids : tuple of str
    duration_s : float
    n_frequencies : int
        Summed over the runs.
    """

    channel: str
    keys: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray
    n_runs: int
    run_ids: tuple[str, ...] = ()
    duration_s: float = 0.0
    n_frequencies: int = 0

    @property
    def std_error(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    def as_prior(self) -> Prior:
        return Prior(self.keys, self.mean.copy(), self.cov.copy(), "pooled")


def pool(estimates: Sequence[RunEstimate], prior: Prior | None = None) -> PooledEstimate:
    """Combine the runs of one vehicle and channel (Gaussian approximation of summed log-likelihoods).

    Each run's data information is its posterior precision minus its prior's; the pooled
    posterior is ``(sum P_i + P_0)^-1 (sum P_i x_i + P_0 m_0)`` with the prior ``(m_0, P_0)``
    counted once (default: the first run's prior).  More runs give tighter intervals, as
    ``1 / sqrt(n)`` for equal runs.

    Parameters
    ----------
    estimates : sequence of RunEstimate
        Same channel and keys.
    prior : Prior, optional

    Returns
    -------
    PooledEstimate
    """
    if not estimates:
        raise ValueError("nothing to pool")
    ch, keys = estimates[0].channel, estimates[0].keys
    for e in estimates:
        if e.channel != ch or tuple(e.keys) != tuple(keys):
            raise ValueError("estimates of different channels or parameter sets cannot be pooled")
    prior = prior or estimates[0].prior
    m0, P0 = prior.on(keys)
    P = P0.copy()
    b = P0 @ m0
    for e in estimates:
        Pd, bd = e.data_information()
        P += Pd
        b += bd
    P = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(P)
    if w.min() <= 0:
        # the inflated (sandwich) covariances can leave a weakly informed direction with less
        # precision than the prior: never below the prior's own
        floor = max(float(np.min(np.linalg.eigvalsh(P0))) if np.any(P0) else 0.0, 1e-9 * float(w.max()))
        P = (V * np.maximum(w, floor)) @ V.T
    cov = np.linalg.inv(P)
    cov = 0.5 * (cov + cov.T)
    return PooledEstimate(ch, tuple(keys), cov @ b, cov, len(estimates), tuple(e.run_id for e in estimates),
                          float(sum(e.duration_s for e in estimates)), int(sum(e.n_frequencies for e in estimates)))


@dataclass
class Consistency:
    """Whether one run agrees with its vehicle's pooled calibration (the other runs).

    Attributes
    ----------
    statistic : float
        ``d^T (C_run + C_pool)^-1 d`` with ``d`` the difference of the log-multipliers.
    dof : int
    p_value : float
    contradicts : bool
        ``p_value < alpha``.
    largest : str
        The parameter with the largest standardised difference.
    """

    statistic: float
    dof: int
    p_value: float
    contradicts: bool
    largest: str

    def to_dict(self) -> dict[str, Any]:
        return {"statistic": self.statistic, "dof": self.dof, "p_value": self.p_value,
                "contradicts": self.contradicts, "largest": self.largest}


def consistency(run: RunEstimate, others: PooledEstimate, alpha: float = ALPHA) -> Consistency:
    """Test a run against the pooled calibration of the vehicle's other runs.

    A phone moved to another car or a different load shows as a difference far outside both
    intervals.  The prior is common to both sides and is taken out of the run's covariance.

    Parameters
    ----------
    run : RunEstimate
    others : PooledEstimate
        Pooled over the vehicle's runs *without* ``run``.
    alpha : float

    Returns
    -------
    Consistency
    """
    if tuple(run.keys) != tuple(others.keys):
        raise ValueError("different parameter sets")
    d = run.mean - others.mean
    S = run.cov + others.cov
    stat = float(d @ np.linalg.solve(S, d))
    k = len(run.keys)
    p = float(scipy.stats.chi2.sf(stat, k))
    z = np.abs(d) / np.sqrt(np.diag(S))
    return Consistency(stat, k, p, p < alpha, run.keys[int(np.argmax(z))])


# --------------------------------------------------------------------------------------------
# reference-based calibration (input-output: the recording car's profile is the input)
# --------------------------------------------------------------------------------------------
#: Wavelengths a restored recording-car reference is trusted over, m (inside its 6-60 m
#: restoration band, away from the band edges where the restoration filter rolls off).
REFERENCE_WAVELENGTHS_M = (7.0, 50.0)
_REF_BIN_RELATIVE_WIDTH = 0.05


@dataclass
class ReferenceSegment:
    """Binned auto- and cross-spectra of measurements and the reference profile of one stretch.

    Attributes
    ----------
    speed_mps, duration_s : float
    omega_rps, weight : ndarray (nb,)
    s_yy : ndarray (nb, 2, 2) complex
        Mean of ``Y Y^H`` (acc, rate), normalised like :class:`Segment`.
    s_yp : ndarray (nb, 2) complex
        Mean of ``Y P^*`` (``P`` the DFT of the reference profile at the car-body centre, m).
    s_pp : ndarray (nb,)
        Mean of ``|P|^2``.
    """

    speed_mps: float
    duration_s: float
    omega_rps: np.ndarray
    weight: np.ndarray
    s_yy: np.ndarray
    s_yp: np.ndarray
    s_pp: np.ndarray


def reference_spectra(channel: str, acc_mps2, rate_rps, speed_mps, profile_m, fs_hz: float, *,
                      sensor_x_m: float, wavelengths_m: tuple[float, float] = REFERENCE_WAVELENGTHS_M,
                      min_speed_mps: float = 5.0, speed_ratio: float = 1.08, min_stretch_s: float = 20.0,
                      max_stretch_s: float = 600.0) -> ChannelSpectra:
    """Spectra for a reference-based fit of one channel.

    Parameters
    ----------
    channel : {"vertical", "lateral"}
    acc_mps2, rate_rps, speed_mps : array_like (n,)
        As :func:`channel_spectra`.
    profile_m : array_like (n,)
        The reference profile under the **car-body centre** at every sample, m, in vehicle axes
        (lateral + = right of the running direction); NaN where the reference does not cover.
    fs_hz, sensor_x_m
    wavelengths_m : (float, float)
        Band where the reference is trusted.

    Returns
    -------
    ChannelSpectra
        Its ``segments`` are :class:`ReferenceSegment`.
    """
    acc = np.asarray(acc_mps2, float)
    rate = np.asarray(rate_rps, float)
    v = np.asarray(speed_mps, float)
    prof = np.asarray(profile_m, float)
    if not (acc.shape == rate.shape == v.shape == prof.shape and acc.ndim == 1):
        raise ValueError("acc_mps2, rate_rps, speed_mps and profile_m must be 1-D arrays of one length")
    fs = float(fs_hz)
    out = ChannelSpectra(channel, fs, float(sensor_x_m))
    ok = np.isfinite(acc) & np.isfinite(rate) & np.isfinite(prof)
    pieces = _stretches(np.where(ok, v, np.nan), min_speed_mps, speed_ratio, int(min_stretch_s * fs),
                        int(max_stretch_s * fs))
    for a, b in pieces:
        n = b - a
        vm = float(np.median(v[a:b]))
        lo, hi = vm / wavelengths_m[1], min(vm / wavelengths_m[0], FIT_BAND_HZ[1], 0.45 * fs)
        if hi <= lo * 1.2:
            continue
        w = scipy.signal.windows.tukey(n, 0.1)
        norm = float(np.sum(w * w))
        Y = np.fft.rfft(np.vstack([acc[a:b] - acc[a:b].mean(), rate[a:b] - rate[a:b].mean()]) * w, axis=1)
        P = np.fft.rfft((prof[a:b] - prof[a:b].mean()) * w)
        freq = np.fft.rfftfreq(n, 1.0 / fs)
        sel = (freq >= lo) & (freq <= hi)
        f_sel, Ys, Ps = freq[sel], Y[:, sel], P[sel]
        nb = int(math.ceil(math.log(hi / lo) / math.log1p(_REF_BIN_RELATIVE_WIDTH)))
        edges = lo * (1 + _REF_BIN_RELATIVE_WIDTH) ** np.arange(nb + 1)
        idx = np.clip(np.searchsorted(edges, f_sel, side="right") - 1, 0, nb)
        cnt = np.bincount(idx, minlength=nb + 1).astype(float)
        used = cnt >= 1

        def pool(x):
            return (np.bincount(idx, weights=x.real, minlength=nb + 1)
                    + 1j * np.bincount(idx, weights=x.imag, minlength=nb + 1))[used] / cnt[used] / norm

        if used.sum() < 3:
            continue
        syy = np.empty((int(used.sum()), 2, 2), complex)
        for i in range(2):
            for j in range(2):
                syy[:, i, j] = pool(Ys[i] * np.conj(Ys[j]))
        syp = np.stack([pool(Ys[0] * np.conj(Ps)), pool(Ys[1] * np.conj(Ps))], axis=1)
        spp = pool(np.abs(Ps) ** 2 + 0j).real
        fm = (np.bincount(idx, weights=f_sel, minlength=nb + 1)[used] / cnt[used])
        out.segments.append(ReferenceSegment(vm, n / fs, 2 * math.pi * fm, cnt[used], syy, syp, spp))
    return out


def _reference_residual(model: ChannelModel, seg: ReferenceSegment, xv: np.ndarray, shift_m: float) -> np.ndarray:
    """Binned auto-spectra (nb, 2) of the residual ``Y - g P exp(i omega shift / v)``."""
    g = model.transfer(xv, seg.omega_rps, seg.speed_mps)
    c = seg.s_yp * np.exp(-1j * seg.omega_rps * shift_m / seg.speed_mps)[:, None]
    diag = np.stack([seg.s_yy[:, 0, 0].real, seg.s_yy[:, 1, 1].real], axis=1)
    return diag - 2 * (g * np.conj(c)).real + seg.s_pp[:, None] * np.abs(g) ** 2


def _reference_nll(model: ChannelModel, spectra: ChannelSpectra, xv: np.ndarray, shifts_m: np.ndarray,
                   noise: np.ndarray) -> float:
    """Negative log-likelihood of the residual with a smooth noise spectrum per sensor,
    ``sigma_i^2(omega) = exp(2 a_i) (omega / 2 pi)^(b_i)`` (``noise = [a_acc, b_acc, a_rate, b_rate]``):
    sensor noise plus what the reference and the model miss."""
    total = 0.0
    for seg, sh in zip(spectra.segments, shifts_m):
        res = _reference_residual(model, seg, xv, sh)
        lf = np.log(seg.omega_rps / (2 * math.pi))
        for i in range(2):
            logvar = 2 * noise[2 * i] + noise[2 * i + 1] * lf
            total += float(np.sum(seg.weight * (logvar + res[:, i] * np.exp(-logvar))))
    return total


def fit_reference(spectra: ChannelSpectra, vehicle: VehicleParams, keys: Sequence[str] | None = None, *,
                  max_shift_m: float = 2.0, bounds_log: float = math.log(4.0), prior: Prior | None = None) -> ChannelFit:
    """Fit the vehicle parameters so that the reference profile, run through the model, gives the
    measured car-body accelerations and rates (input-output; no prior, no track-level nuisance).

    A position offset between the run's placement and the reference (placement error, decimetres
    to a metre) is a nuisance parameter per stretch.  The covariance is the inverse Hessian of the
    concentrated log-likelihood.

    Parameters
    ----------
    spectra : ChannelSpectra
        From :func:`reference_spectra`.
    vehicle : VehicleParams
        The preset.
    keys : sequence of str, optional
        Default :data:`DEFAULT_KEYS`.
    max_shift_m : float
    bounds_log : float
    prior : Prior, optional
        Default :func:`preset_prior` (the primary suspension above the reference band, e.g. the
        stiff lateral primary at 10 Hz, is not seen even with a known input).

    Returns
    -------
    ChannelFit
        ``nuisance`` holds ``shift_m`` (list, per stretch); ``nll_preset`` is the preset's value.
    """
    t0 = time.perf_counter()
    keys = tuple(keys) if keys is not None else DEFAULT_KEYS
    if not spectra.segments:
        raise ValueError("no steady-speed stretch covered by the reference")
    model = ChannelModel(vehicle, spectra.channel, keys, spectra.sensor_x_m, spectra.fs_hz)
    k, ns = len(keys), len(spectra.segments)
    n_eval = [0]
    pm, P_inv = (prior or preset_prior(keys)).on(keys)

    def fun(z, with_prior=True):
        n_eval[0] += 1
        val = _reference_nll(model, spectra, z[:k], z[k:k + ns], z[k + ns:])
        if with_prior:
            d = z[:k] - pm
            val += 0.5 * float(d @ P_inv @ d)
        return val if math.isfinite(val) else 1e300

    # noise start: the residual level at the preset
    res0 = np.concatenate([_reference_residual(model, seg, np.zeros(k), 0.0) for seg in spectra.segments])
    noise0 = np.array([0.5 * math.log(max(np.median(res0[:, 0]), 1e-30)), 0.0,
                       0.5 * math.log(max(np.median(res0[:, 1]), 1e-30)), 0.0])
    # shifts first, at the preset (a coarse scan per stretch: the likelihood has side maxima)
    shifts = np.zeros(ns)
    for i in range(ns):
        grid = np.linspace(-max_shift_m, max_shift_m, 41)
        vals = []
        for sh in grid:
            z = np.concatenate([np.zeros(k), shifts, noise0])
            z[k + i] = sh
            vals.append(fun(z, False))
        shifts[i] = grid[int(np.argmin(vals))]
    bounds = ([(-bounds_log, bounds_log)] * k + [(-max_shift_m, max_shift_m)] * ns
              + [(noise0[0] - 10, noise0[0] + 10), (-4, 4), (noise0[2] - 10, noise0[2] + 10), (-4, 4)])
    pre = scipy.optimize.minimize(lambda q: fun(np.concatenate([np.zeros(k), q]), False),
                                  np.concatenate([shifts, noise0]), method="L-BFGS-B", bounds=bounds[k:])
    nll_preset = float(pre.fun)
    z0 = np.concatenate([np.zeros(k), pre.x])
    res = scipy.optimize.minimize(fun, z0, method="L-BFGS-B", bounds=bounds,
                                  options={"maxiter": 500, "ftol": 1e-13, "gtol": 1e-9})
    z = res.x
    H = _numeric_hessian(fun, z, 1e-4)
    cov = np.full((k, k), np.nan)
    try:
        Ci = np.linalg.inv(H)
        if np.all(np.diag(Ci)[:k] > 0):
            cov = 0.5 * (Ci[:k, :k] + Ci[:k, :k].T)
    except np.linalg.LinAlgError:
        pass
    nbins = sum(s.omega_rps.size for s in spectra.segments)
    return ChannelFit(channel=spectra.channel, keys=keys, log_multipliers=z[:k].copy(), covariance=cov,
                      nuisance={"shift_m": z[k:k + ns].tolist(), "noise": z[k + ns:].tolist()},
                      nll=float(fun(z, False)), nll_preset=nll_preset,
                      n_bins=nbins, n_frequencies=int(sum(np.sum(s.weight) for s in spectra.segments)),
                      duration_s=spectra.duration_s, converged=bool(res.success), n_evaluations=n_eval[0],
                      elapsed_s=time.perf_counter() - t0, x=z.copy(),
                      at_bound=tuple(kk for kk, v in zip(keys, z[:k]) if abs(abs(v) - bounds_log) < 1e-6))


def _numeric_hessian(fun, x, step):
    n = x.size
    H = np.empty((n, n))
    f0 = fun(x)
    for i in range(n):
        ei = np.zeros(n)
        ei[i] = step
        H[i, i] = (fun(x + ei) - 2 * f0 + fun(x - ei)) / step**2
        for j in range(i + 1, n):
            ej = np.zeros(n)
            ej[j] = step
            H[i, j] = H[j, i] = (fun(x + ei + ej) - fun(x + ei - ej) - fun(x - ei + ej) + fun(x - ei - ej)) / (4 * step**2)
    return 0.5 * (H + H.T)


def calibrate_reference(spectra: Mapping[str, ChannelSpectra], preset: VehicleParams, *,
                        keys: Sequence[str] | None = None, alpha: float = ALPHA,
                        name: str | None = None) -> Calibration:
    """Reference-based calibration of both channels (:func:`fit_reference`), tested like
    :func:`calibrate`; the result's :meth:`Calibration.prior` serves later output-only fits."""
    t0 = time.perf_counter()
    fits, used, vehicle = {}, [], preset
    for ch in CHANNELS:
        sp = spectra.get(ch)
        if sp is None or not sp.segments:
            continue
        f = fit_reference(sp, preset, keys)
        fits[ch] = f
        if f.lr_statistic > lr_threshold(len(f.keys), f.n_frequencies, alpha) and np.all(np.isfinite(f.covariance)):
            used.append(ch)
            vehicle = apply_multipliers(vehicle, f.multipliers(), ch)
    if used:
        vehicle = vehicle.replace(name=name or f"{preset.name}-calibrated",
                                  source=f"{preset.source}; calibrated against a recording-car reference ({', '.join(used)})")
    return Calibration(preset=preset, fits=fits, used_channels=tuple(used), vehicle=vehicle, alpha=alpha,
                       source="reference", elapsed_s=time.perf_counter() - t0)


def pooled_calibration(preset: VehicleParams, pooled: Mapping[str, PooledEstimate], *, alpha: float = ALPHA,
                       name: str | None = None) -> Calibration:
    """A :class:`Calibration` from pooled estimates, decided by the Wald test against the preset.

    The statistic ``x^T C^-1 x`` (``x`` the pooled log-multipliers, ``C`` their covariance) takes
    the likelihood ratio's place (the two agree to second order); it is compared with the same
    threshold (:func:`lr_threshold`).
    """
    fits, used, vehicle = {}, [], preset
    for ch, pe in pooled.items():
        W = float(pe.mean @ np.linalg.solve(pe.cov, pe.mean))
        fits[ch] = ChannelFit(channel=ch, keys=pe.keys, log_multipliers=pe.mean.copy(), covariance=pe.cov.copy(),
                              nuisance={}, nll=0.0, nll_preset=0.5 * W, n_bins=0, n_frequencies=pe.n_frequencies,
                              duration_s=pe.duration_s, converged=True, n_evaluations=0, elapsed_s=0.0)
        if W > lr_threshold(len(pe.keys), pe.n_frequencies, alpha):
            used.append(ch)
            vehicle = apply_multipliers(vehicle, dict(zip(pe.keys, np.exp(pe.mean))), ch)
    n_runs = max((pe.n_runs for pe in pooled.values()), default=0)
    if used:
        vehicle = vehicle.replace(name=name or f"{preset.name}-calibrated",
                                  source=f"{preset.source}; calibrated from {n_runs} run(s) ({', '.join(used)})")
    return Calibration(preset=preset, fits=fits, used_channels=tuple(used), vehicle=vehicle, alpha=alpha,
                       source="pooled", n_runs=n_runs)
