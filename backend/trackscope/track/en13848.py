"""Measures of EN 13848 and 49 CFR 213 from the same band-limited estimate, and what of them a
car-body sensor resolves.

EN 13848 quantities (naming of EN 13848-1/-5/-6; the wavelength bands D1 3-25 m and D2 25-70 m are
as commonly quoted, marked *unconfirmed* in the project's standards reference):

* longitudinal level (vertical channel) and alignment (lateral channel) in the D1 and D2 bands
  (:func:`band_profile`: the project's zero-phase 4th-order Butterworth band-pass; the exact filter of
  EN 13848-2 was not checked);
* standard deviation per 200 m segment (EN 13848-6, D1) -- :func:`segment_sds`;
* isolated defects: mean-to-peak values of the band-passed signal (the band-pass removes the mean)
  classified against *alert / intervention / immediate action* limits (EN 13848-5 naming). The
  numbers of EN 13848-5 are not public here: :func:`isolated_defect_template` ships the structure with
  empty limits for the operator to fill.

US 49 CFR 213 mid-chord offsets on 31 ft and 62 ft chords come from
:func:`trackscope.track.versine.mid_chord_offset`; their limits are presets in
:mod:`trackscope.track.tolerances`.

What is resolved (:func:`measure_resolution`)
---------------------------------------------
An estimate exists only inside the analysed band (default 6-60 m, ``AnalysisOptions.band_m``), and
only where the wavelength's temporal frequency at the run's speed, ``f = v / lambda``, lies inside
the sensor band ``[f_min_hz, f_max_hz]`` in which the rigid car-body model and the sensor describe the
motion (defaults :data:`SENSOR_BAND_HZ`). A measure whose defining band (or chord transfer function)
reaches outside that is computed from part of its content only; it is labelled ``"reduced"``
confidence, with the resolved wavelengths and, for scale, the share of the measure's variance that
the resolved part carries on an FRA class spectrum (a model figure, not a measurement). Isolated
defects shorter than the resolved band's short end are not seen at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .filters import DEFAULT_BAND_M, bandpass_distance
from .psd import bandpass_power_gain, fra_psd_cpm
from .stats import segment_sd
from .versine import FT_M, versine_transfer

__all__ = [
    "EN_BANDS_M",
    "EN_CHANNEL_NAMES",
    "EN_LEVELS",
    "SENSOR_BAND_HZ",
    "Resolution",
    "band_profile",
    "isolated_defect_template",
    "measure_resolution",
    "resolved_band",
    "segment_sds",
]

#: EN 13848 wavelength bands (shortest, longest), m. Commonly quoted; unconfirmed (standards reference).
EN_BANDS_M: dict[str, tuple[float, float]] = {"D1": (3.0, 25.0), "D2": (25.0, 70.0)}
#: EN 13848 names of TrackScope's channels.
EN_CHANNEL_NAMES = {"vertical": "longitudinal level", "lateral": "alignment"}
#: EN 13848-5 isolated-defect levels, least to most severe (AL, IL, IAL).
EN_LEVELS = ("alert", "intervention", "immediate_action")
#: Temporal band (Hz) in which a car-body sensor and the estimator's rigid-body model describe the
#: track input. Upper end: the first car-body bending modes of passenger vehicles lie around 8-12 Hz,
#: above which a rigid body is no longer the right model (and the 0.4-10 Hz ride band ends). Lower end:
#: below ~0.1 Hz MEMS bias drift and the gravity leakage of a pitch/roll error (1 mrad -> 0.01 m/s^2)
#: are as large as the acceleration of a 60 m wave at walking-pace speeds. Engineering defaults, not
#: measured limits: pass your own to :func:`measure_resolution`.
SENSOR_BAND_HZ = (0.1, 8.0)
#: Wavelength range over which the variance shares are integrated, m.
_VARIANCE_RANGE_M = (1.0, 300.0)
#: A measure counts as resolved when the resolved part carries at least this share of its RMS.
_RMS_SHARE_MEASURED = 0.95


def resolved_band(analysed_band_m=DEFAULT_BAND_M, speed_kmh=None, sensor_band_hz=SENSOR_BAND_HZ):
    """Wavelengths the estimate resolves at a speed.

    Parameters
    ----------
    analysed_band_m : (float, float)
        The estimator's output band, m.
    speed_kmh : float or None
        Running speed, km/h; None = ignore the sensor band (the analysed band only).
    sensor_band_hz : (float, float)
        ``(f_min_hz, f_max_hz)``; a wavelength lambda is seen at ``f = v / lambda``.

    Returns
    -------
    (float, float) or None
        ``(shortest_m, longest_m)``, or None when nothing is resolved (e.g. standing still).
    """
    lo, hi = sorted(float(x) for x in analysed_band_m)
    if speed_kmh is not None:
        v = float(speed_kmh) / 3.6
        if not (v > 0 and math.isfinite(v)):
            return None
        f_min, f_max = sensor_band_hz
        lo = max(lo, v / f_max)
        hi = min(hi, v / f_min)
    return (lo, hi) if lo < hi else None


@dataclass(frozen=True)
class Resolution:
    """What of one measure the estimate resolves at one speed.

    Attributes
    ----------
    measure : str
        ``"D1"``, ``"D2"``, ``"versine_10m"``, ``"mco_31ft"``, ``"mco_62ft"``.
    nominal_m : (float, float) or None
        The measure's defining band (EN bands), None for chord offsets (all wavelengths).
    resolved_m : (float, float) or None
        Wavelengths resolved (analysed band and sensor band at the speed, within the nominal band).
    rms_share : float
        Share of the measure's RMS carried by the resolved wavelengths on an FRA class spectrum
        (sqrt of the variance share; model figure for scale), 0..1.
    confidence : str
        ``"measured"`` (rms_share >= 0.95 and the whole nominal band resolved), ``"reduced"`` or
        ``"not resolved"``.
    speed_kmh : float or None
    note : str
        One line for a report.
    """

    measure: str
    nominal_m: tuple[float, float] | None
    resolved_m: tuple[float, float] | None
    rms_share: float
    confidence: str
    speed_kmh: float | None
    note: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "measure": self.measure,
            "nominal_m": list(self.nominal_m) if self.nominal_m else None,
            "resolved_m": [round(x, 2) for x in self.resolved_m] if self.resolved_m else None,
            "rms_share": round(float(self.rms_share), 4),
            "confidence": self.confidence,
            "speed_kmh": None if self.speed_kmh is None else round(float(self.speed_kmh), 1),
            "note": self.note,
        }


def _measure_power_gain(measure: str, freq_cpm: np.ndarray, grid_m: float) -> np.ndarray:
    if measure in EN_BANDS_M:
        return bandpass_power_gain(freq_cpm, grid_m, EN_BANDS_M[measure])
    chord = {"versine_10m": 10.0, "mco_31ft": 31 * FT_M, "mco_62ft": 62 * FT_M}.get(measure)
    if chord is None:
        raise ValueError(f"unknown measure {measure!r}")
    return versine_transfer(1.0 / freq_cpm, chord) ** 2


def measure_resolution(measure, analysed_band_m=DEFAULT_BAND_M, speed_kmh=None, *,
                       sensor_band_hz=SENSOR_BAND_HZ, fra_class=4, kind="vertical", grid_m=0.25):
    """How much of a measure the estimate resolves at a speed (see the module docstring).

    Parameters
    ----------
    measure : str
        ``"D1"``, ``"D2"``, ``"versine_10m"``, ``"mco_31ft"`` or ``"mco_62ft"``.
    analysed_band_m : (float, float)
        Estimator output band, m.
    speed_kmh : float or None
        Running speed, km/h (None: analysed band only).
    sensor_band_hz : (float, float)
    fra_class : int
        FRA class (``fra-standard`` convention) of the spectrum used for the RMS share.
    kind : {"vertical", "lateral"}
    grid_m : float
        Grid of the estimate, m (for the band-pass response).

    Returns
    -------
    Resolution
    """
    nominal = EN_BANDS_M.get(measure)
    res = resolved_band(analysed_band_m, speed_kmh, sensor_band_hz)
    if res is not None and nominal is not None:
        lo, hi = max(res[0], nominal[0]), min(res[1], nominal[1])
        res = (lo, hi) if lo < hi else None
    speed = None if speed_kmh is None else float(speed_kmh)
    if res is None:
        return Resolution(measure, nominal, None, 0.0, "not resolved", speed,
                          f"{measure}: nothing resolved" + (f" at {speed:.0f} km/h" if speed is not None else ""))
    # RMS share: what the estimate's measure carries (measure filter x the estimate's own band-pass x
    # the wavelengths seen at this speed) against the measure of the true track.
    f = np.geomspace(1.0 / _VARIANCE_RANGE_M[1], 1.0 / _VARIANCE_RANGE_M[0], 4000)
    spectrum = fra_psd_cpm(f, fra_class, kind, "fra-standard")
    seen = (f >= 1.0 / res[1]) & (f <= 1.0 / res[0])
    estimate_gain = bandpass_power_gain(f, grid_m, analysed_band_m) * seen
    if nominal is not None:
        lo, hi = max(nominal[0], min(analysed_band_m)), min(nominal[1], max(analysed_band_m))
        w_est = spectrum * bandpass_power_gain(f, grid_m, (lo, hi)) * estimate_gain
    else:
        w_est = spectrum * _measure_power_gain(measure, f, grid_m) * estimate_gain
    w_true = spectrum * _measure_power_gain(measure, f, grid_m)
    total = float(np.trapezoid(w_true, f))
    share = math.sqrt(float(np.trapezoid(w_est, f)) / total) if total > 0 else 0.0
    full_band = nominal is None or (res[0] <= nominal[0] + 1e-9 and res[1] >= nominal[1] - 1e-9)
    confidence = "measured" if (share >= _RMS_SHARE_MEASURED and full_band) else "reduced"
    span = f"{res[0]:.1f}-{res[1]:.0f} m"
    if nominal is not None:
        span += f" of {nominal[0]:g}-{nominal[1]:g} m"
    at = f" at {speed:.0f} km/h" if speed is not None else ""
    note = (f"{measure}: resolved {span}{at}, {100 * share:.0f} % of its RMS on an FRA class {fra_class} "
            f"spectrum; defects shorter than {res[0]:.1f} m are not seen"
            + ("" if confidence == "measured" else ": reduced confidence"))
    return Resolution(measure, nominal, res, share, confidence, speed, note)


def band_profile(profile_mm, grid_m, band_name, analysed_band_m=DEFAULT_BAND_M):
    """Profile in an EN 13848 band, limited to what the analysed band contains.

    Parameters
    ----------
    profile_mm : array_like, shape (n,)
        Band-limited estimate on a uniform grid (NaN = not analysed), mm.
    grid_m : float
        Grid spacing, m.
    band_name : {"D1", "D2"}
    analysed_band_m : (float, float)
        The estimate's own band: the filter is applied to the intersection, so no wavelength the
        estimate does not contain is pretended to be there.

    Returns
    -------
    ndarray, shape (n,)
        Band-passed profile, mm (NaN where the input is NaN or the intersection is empty).
    """
    lo, hi = EN_BANDS_M[band_name]
    a_lo, a_hi = sorted(analysed_band_m)
    lo, hi = max(lo, a_lo), min(hi, a_hi)
    x = np.asarray(profile_mm, dtype=float)
    if not lo < hi:
        return np.full(x.shape, np.nan)
    return bandpass_distance(x, grid_m, (lo, hi))


def segment_sds(distance_m, values_mm, segment_m=200.0, start_m=None):
    """Standard deviation per segment (EN 13848-6 uses 200 m on D1).

    Parameters
    ----------
    distance_m : array_like, shape (n,)
        Chainage, m.
    values_mm : array_like, shape (n,)
        Band-passed profile, mm.
    segment_m : float
    start_m : float, optional
        First segment boundary (default: multiple of ``segment_m``).

    Returns
    -------
    list of dict
        ``{"start_m", "end_m", "sd", "n_valid"}`` (``sd`` in mm or None), as
        :func:`trackscope.track.stats.segment_sd`.
    """
    return segment_sd(distance_m, values_mm, segment_m, start_m=start_m)


def isolated_defect_template(speed_bands_kmh=((0, 80), (80, 120), (120, 160), (160, 230), (230, 300))):
    """EN 13848-5 isolated-defect table *structure*, with empty limits for the operator to fill.

    The speed bands are those commonly quoted for EN 13848-5 (unconfirmed here); the mm values of
    the standard are not public in this project and are deliberately left ``None``. Fill every
    ``limit_mm`` (or delete rows) and load the result with
    :meth:`trackscope.track.tolerances.ToleranceTable.from_dict`; it refuses ``None`` limits.

    Returns
    -------
    dict
        Tolerance-table JSON with ``illustrative: false`` and ``meta.template: true``.
    """
    levels = []
    for channel in ("vertical", "lateral"):
        for kind in ("d1_peak", "d2_peak"):
            for band in speed_bands_kmh:
                for name in EN_LEVELS:
                    levels.append({"name": name, "limit_mm": None, "kind": kind, "channel": channel,
                                   "speed_band_kmh": list(band), "applies_to": "any"})
    return {
        "name": "en13848-5-isolated-defects-OPERATOR",
        "source": "EN 13848-5 structure (alert / intervention / immediate action, mean-to-peak, D1 and D2); "
                  "numbers: operator data",
        "illustrative": False,
        "level_order": list(EN_LEVELS),
        "notes": "TEMPLATE: limits are not filled in. The operator supplies every limit_mm. Speed bands "
                 "as commonly quoted for EN 13848-5, unconfirmed.",
        "meta": {"template": True, "speed_is": "line speed"},
        "levels": levels,
    }
