"""Measure sets: which standard's quantities a line is judged by, computed from one estimate.

A line chooses one set (``Line.measures["set"]``):

* ``"jp-versine"`` -- 10 m chord versine of both channels (Japanese practice; operator tables);
* ``"en13848"`` -- EN 13848 longitudinal level / alignment in D1 and D2, isolated-defect peaks
  (kinds ``d1_peak`` / ``d2_peak``) and the D1 standard deviation per 200 m (kind ``sd_200m``);
* ``"fra"`` -- 49 CFR 213 mid-chord offsets on 31 ft and 62 ft chords (kinds ``mco_31ft`` /
  ``mco_62ft``).

:func:`compute_measures` turns the band-limited profile into the set's channels, finds the
exceedances of the rows of the tolerance table that belong to the set (rows of other kinds are
reported as ignored, never silently used), and states per measure what the estimate resolves
(:func:`trackscope.track.en13848.measure_resolution`). Reports, alerts and pages read the set's
channels from :data:`MEASURE_SETS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..results import Exceedance
from .en13848 import EN_CHANNEL_NAMES, band_profile, measure_resolution, segment_sds
from .filters import DEFAULT_BAND_M
from .ride import ride_thresholds
from .tolerances import KIND_CHORD_M, ToleranceTable, find_exceedances, find_sd_exceedances
from .versine import mid_chord_offset

__all__ = [
    "DEFAULT_MEASURE_SET",
    "MEASURE_SETS",
    "ChannelSpec",
    "Measures",
    "compute_measures",
    "infer_measure_set",
    "validate_measures_spec",
]


@dataclass(frozen=True)
class ChannelSpec:
    """One plotted / reported channel of a measure set.

    Attributes
    ----------
    column : str
        Column name on the profile grid, e.g. ``"vertical_d1_mm"``.
    channel : str
        ``"vertical"`` or ``"lateral"``.
    kind : str
        Tolerance-table kind compared with this channel (``"versine_10m"``, ``"d1_peak"``, ...).
    measure : str
        Measure name for :func:`~trackscope.track.en13848.measure_resolution`.
    label : str
        Human label, e.g. ``"longitudinal level D1"``.
    unit : str
    """

    column: str
    channel: str
    kind: str
    measure: str
    label: str
    unit: str = "mm"


def _specs() -> dict[str, list[ChannelSpec]]:
    jp = [ChannelSpec(f"{ch}_versine_mm", ch, "versine_10m", "versine_10m", f"{ch} 10 m versine")
          for ch in ("vertical", "lateral")]
    fra = [ChannelSpec(f"{ch}_mco_{c}ft_mm", ch, f"mco_{c}ft", f"mco_{c}ft",
                       f"{'profile' if ch == 'vertical' else 'alinement'} {c} ft mid-chord offset")
           for ch in ("vertical", "lateral") for c in (31, 62)]
    en = [ChannelSpec(f"{ch}_{b.lower()}_mm", ch, f"{b.lower()}_peak", b, f"{EN_CHANNEL_NAMES[ch]} {b}")
          for ch in ("vertical", "lateral") for b in ("D1", "D2")]
    return {"jp-versine": jp, "en13848": en, "fra": fra}


#: Channels of every measure set.
MEASURE_SETS: dict[str, list[ChannelSpec]] = _specs()
DEFAULT_MEASURE_SET = "jp-versine"
_SET_KINDS = {name: {s.kind for s in specs} | ({"sd_200m"} if name == "en13848" else set())
              for name, specs in MEASURE_SETS.items()}


def infer_measure_set(table: ToleranceTable | None) -> str:
    """The set a tolerance table was written for (used when a line names none).

    ``mco_*`` rows -> ``"fra"``; ``d1_peak`` / ``d2_peak`` / ``sd_200m`` rows -> ``"en13848"``;
    otherwise ``"jp-versine"``.
    """
    kinds = {lv.kind for lv in table.levels} if table is not None else set()
    if kinds & {"mco_31ft", "mco_62ft"}:
        return "fra"
    if kinds & {"d1_peak", "d2_peak", "sd_200m"}:
        return "en13848"
    return DEFAULT_MEASURE_SET


def validate_measures_spec(spec: Any) -> dict[str, Any]:
    """Check a line's ``measures`` object; returns it normalised. Raises ValueError (one line).

    ``{"set": "jp-versine" | "en13848" | "fra" (optional), "ride_thresholds": {...} (optional),
    "fra_class_spectrum": int (optional, class of the spectrum used for the resolution shares)}``.
    """
    if spec in (None, {}):
        return {}
    if not isinstance(spec, dict):
        raise ValueError("measures must be an object")
    unknown = set(spec) - {"set", "ride_thresholds", "fra_class_spectrum"}
    if unknown:
        raise ValueError(f"measures: unknown keys {sorted(unknown)}")
    if "set" in spec and spec["set"] not in MEASURE_SETS:
        raise ValueError(f"measures.set must be one of {sorted(MEASURE_SETS)}, got {spec['set']!r}")
    if spec.get("ride_thresholds") is not None:
        ride_thresholds(spec["ride_thresholds"])
    if "fra_class_spectrum" in spec and spec["fra_class_spectrum"] not in (1, 2, 3, 4, 5, 6):
        raise ValueError("measures.fra_class_spectrum must be an FRA class 1-6")
    return dict(spec)


@dataclass
class Measures:
    """The channels, exceedances and resolution statements of one measure set on one profile.

    Attributes
    ----------
    measure_set : str
    specs : list of ChannelSpec
    channels : dict of str to ndarray
        Column -> values on the profile grid, mm.
    exceedances : list of Exceedance
        Point measures and, for EN 13848, 200 m SD segments (kind ``sd_200m``).
    sd_200m : list of dict
        EN 13848 only: ``{"start_m", "end_m", "vertical_d1_sd_mm", "lateral_d1_sd_mm"}``.
    resolution : list of dict
        :meth:`Resolution.to_dict` per channel at the median running speed.
    notes : list of str
    """

    measure_set: str
    specs: list[ChannelSpec]
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    exceedances: list[Exceedance] = field(default_factory=list)
    sd_200m: list[dict[str, Any]] = field(default_factory=list)
    resolution: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (no arrays)."""
        return {
            "measure_set": self.measure_set,
            "channels": [{"column": s.column, "channel": s.channel, "kind": s.kind, "label": s.label,
                          "unit": s.unit} for s in self.specs],
            "sd_200m": self.sd_200m,
            "resolution": self.resolution,
            "notes": self.notes,
        }


def _channel_values(spec: ChannelSpec, profiles: dict[str, np.ndarray], grid_m: float, band_m) -> np.ndarray:
    q = profiles[spec.channel]
    if spec.kind in KIND_CHORD_M:
        return mid_chord_offset(q, grid_m, KIND_CHORD_M[spec.kind])
    return band_profile(q, grid_m, spec.measure, band_m)


def compute_measures(distance_m, vertical_mm, lateral_mm, speed_kmh=None, *, measure_set=None,
                     table: ToleranceTable | None = None, grid_m=0.25, analysed_band_m=DEFAULT_BAND_M,
                     in_curve=None, line_speed_kmh=None, sd_start_m=None, fra_class_spectrum=4) -> Measures:
    """Channels, exceedances and resolution of a measure set on a band-limited profile.

    Parameters
    ----------
    distance_m : array_like, shape (n,)
        Uniform grid (chainage or distance), m.
    vertical_mm, lateral_mm : array_like, shape (n,)
        Band-limited profiles, mm (NaN = not analysed).
    speed_kmh : array_like, shape (n,), optional
        Running speed, km/h: speed-banded rows of the jp / fra sets, and the resolution statement.
    measure_set : str, optional
        One of :data:`MEASURE_SETS`; default :func:`infer_measure_set` of the table.
    table : ToleranceTable, optional
        The line's limits; None = channels and resolution only.
    grid_m : float
    analysed_band_m : (float, float)
        The estimate's band, m.
    in_curve : array_like of bool, shape (n,), optional
        Curved track (for the 49 CFR 213.55 curve rows).
    line_speed_kmh : array_like, shape (n,), optional
        Permitted line speed, km/h: EN 13848 limits are chosen by line speed, so the en13848 set
        uses it for speed-banded rows when given (else the running speed).
    sd_start_m : float, optional
        First 200 m segment boundary (e.g. the section start).
    fra_class_spectrum : int
        FRA class of the spectrum behind the RMS shares of the resolution statement.

    Returns
    -------
    Measures
    """
    name = measure_set or infer_measure_set(table)
    if name not in MEASURE_SETS:
        raise ValueError(f"unknown measure set {name!r}; one of {sorted(MEASURE_SETS)}")
    d = np.asarray(distance_m, dtype=float)
    profiles = {"vertical": np.asarray(vertical_mm, dtype=float), "lateral": np.asarray(lateral_mm, dtype=float)}
    speed = None if speed_kmh is None else np.asarray(speed_kmh, dtype=float)
    out = Measures(measure_set=name, specs=list(MEASURE_SETS[name]))
    for spec in out.specs:
        out.channels[spec.column] = _channel_values(spec, profiles, grid_m, analysed_band_m)

    moving = speed[np.isfinite(speed) & (speed > 0)] if speed is not None else np.array([])
    v_med = float(np.median(moving)) if moving.size else None
    for spec in out.specs:
        r = measure_resolution(spec.measure, analysed_band_m, v_med, kind=spec.channel, grid_m=grid_m,
                               fra_class=fra_class_spectrum)
        out.resolution.append({"column": spec.column, "channel": spec.channel, **r.to_dict()})

    if name == "en13848" and d.size:
        seg_v = segment_sds(d, out.channels["vertical_d1_mm"], 200.0, start_m=sd_start_m)
        seg_l = segment_sds(d, out.channels["lateral_d1_mm"], 200.0, start_m=sd_start_m)
        out.sd_200m = [{"start_m": a["start_m"], "end_m": a["end_m"], "vertical_d1_sd_mm": a["sd"],
                        "lateral_d1_sd_mm": b["sd"]} for a, b in zip(seg_v, seg_l)]

    if table is None or d.size == 0:
        return out
    ignored = sorted({lv.kind for lv in table.levels} - _SET_KINDS[name])
    if ignored:
        out.notes.append(f"tolerance rows of kind {', '.join(ignored)} are not part of measure set {name!r} "
                         "and were not evaluated")
    band_speed = line_speed_kmh if (name == "en13848" and line_speed_kmh is not None) else speed
    for spec in out.specs:
        out.exceedances.extend(find_exceedances(d, out.channels[spec.column], table, spec.channel, spec.kind,
                                                speed_kmh=band_speed, in_curve=in_curve))
    if name == "en13848" and table.levels_for("vertical", "sd_200m") + table.levels_for("lateral", "sd_200m"):
        for ch in ("vertical", "lateral"):
            segs = [{"start_m": s["start_m"], "end_m": s["end_m"], "sd": s[f"{ch}_d1_sd_mm"]} for s in out.sd_200m]
            seg_speed = None
            if band_speed is not None:
                bs = np.asarray(band_speed, dtype=float)
                seg_speed = np.array([_segment_median(d, bs, s["start_m"], s["end_m"]) for s in segs])
            out.exceedances.extend(find_sd_exceedances(segs, table, ch, speed_kmh=seg_speed))
    out.exceedances.sort(key=lambda e: (e.start_m, e.channel, e.kind))
    return out


def _segment_median(d, values, a, b) -> float:
    m = (d >= a) & (d < b) & np.isfinite(values)
    return float(np.median(values[m])) if m.any() else float("nan")
