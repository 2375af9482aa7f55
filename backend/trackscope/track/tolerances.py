"""Tolerance tables as data, published presets, and exceedance detection.

A :class:`ToleranceTable` is a list of :class:`ToleranceLevel` rows.  Each row says: for
``channel`` ("vertical" / "lateral") and quantity ``kind`` (``"versine_10m"``, ``"mco_31ft"``,
``"mco_62ft"``, ``"sd_200m"``, or any operator-defined name), the absolute value must not exceed
``limit_mm``; the row may be restricted to a speed band (``lo < V <= hi`` km/h) and to tangent or
curved track.  Several rows may share a level name (one per speed band); levels are ranked by
``level_order`` (least to most severe).

Presets (:data:`PRESETS`) contain only figures marked *confirmed* in the project's
``standards-reference.md``: US 49 CFR 213.63 / 213.55 mid-chord offsets for track classes 1-5
(inches converted to mm exactly: 1 in = 25.4 mm) and the EN 13848-6 longitudinal-level SD classes
for the two confirmed speed bands.  Operator threshold tables (e.g. Japanese 10 m versine
maintenance values) are per-operator data; :data:`ILLUSTRATIVE` holds a demo table that is labelled
``illustrative=True`` and must never be presented as a standard.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..results import Exceedance
from .runs import mask_runs

__all__ = [
    "ILLUSTRATIVE",
    "KIND_CHORD_M",
    "PRESETS",
    "ToleranceError",
    "ToleranceLevel",
    "ToleranceTable",
    "find_exceedances",
    "find_sd_exceedances",
    "get_table",
]

INCH_MM = 25.4
FT_M = 0.3048
#: Chord length behind each chord-based kind, m.
KIND_CHORD_M = {"versine_10m": 10.0, "mco_31ft": 31 * FT_M, "mco_62ft": 62 * FT_M}
CHANNELS = ("vertical", "lateral")
APPLIES_TO = ("any", "tangent", "curve")


class ToleranceError(ValueError):
    """An invalid tolerance table (one-line human message)."""


@dataclass(frozen=True)
class ToleranceLevel:
    """One limit.

    Attributes
    ----------
    name : str
        Level name, e.g. ``"target"``, ``"maintenance"``, ``"urgent"``, ``"limit"``.
    limit_mm : float
        Absolute-value limit, mm (> 0); exceeded when ``|value| > limit_mm``.
    kind : str
        Quantity compared (``"versine_10m"``, ``"mco_62ft"``, ``"sd_200m"``, ...).
    channel : str
        ``"vertical"`` or ``"lateral"``.
    speed_band_kmh : (float, float) or None
        Applies where ``lo < speed <= hi`` km/h; None = at any speed.
    applies_to : str
        ``"any"``, ``"tangent"`` or ``"curve"``.
    """

    name: str
    limit_mm: float
    kind: str
    channel: str
    speed_band_kmh: tuple[float, float] | None = None
    applies_to: str = "any"

    def __post_init__(self):
        if self.channel not in CHANNELS:
            raise ToleranceError(f"level {self.name!r}: channel must be one of {CHANNELS}, got {self.channel!r}")
        if not (isinstance(self.limit_mm, (int, float)) and self.limit_mm > 0):
            raise ToleranceError(f"level {self.name!r}: limit_mm must be a positive number")
        if self.applies_to not in APPLIES_TO:
            raise ToleranceError(f"level {self.name!r}: applies_to must be one of {APPLIES_TO}")
        if self.speed_band_kmh is not None:
            lo, hi = self.speed_band_kmh
            if not lo < hi:
                raise ToleranceError(f"level {self.name!r}: speed_band_kmh must be (low, high) with low < high")
            object.__setattr__(self, "speed_band_kmh", (float(lo), float(hi)))
        if not self.name or not self.kind:
            raise ToleranceError("level name and kind must be non-empty")

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "limit_mm": float(self.limit_mm),
            "kind": self.kind,
            "channel": self.channel,
            "speed_band_kmh": list(self.speed_band_kmh) if self.speed_band_kmh else None,
            "applies_to": self.applies_to,
        }


@dataclass
class ToleranceTable:
    """A named set of limits for one line (or a published standard).

    Attributes
    ----------
    name : str
    levels : list of ToleranceLevel
    source : str
        Where the numbers come from (standard and section, or "operator data").
    illustrative : bool
        True for demo numbers that are not a standard; user interfaces must say so.
    level_order : list of str or None
        Level names from least to most severe; default: order of first appearance.
    notes : str
    """

    name: str
    levels: list[ToleranceLevel]
    source: str = ""
    illustrative: bool = False
    level_order: list[str] | None = None
    notes: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        names = list(dict.fromkeys(lv.name for lv in self.levels))
        if self.level_order is None:
            self.level_order = names
        missing = set(names) - set(self.level_order)
        if missing:
            raise ToleranceError(f"table {self.name!r}: level_order lacks {sorted(missing)}")

    def rank(self, level_name: str) -> int:
        """Severity rank of a level (0 = least severe)."""
        return self.level_order.index(level_name)

    def levels_for(self, channel: str, kind: str) -> list[ToleranceLevel]:
        """Rows for one channel and kind."""
        return [lv for lv in self.levels if lv.channel == channel and lv.kind == kind]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": self.source,
            "illustrative": bool(self.illustrative),
            "level_order": list(self.level_order),
            "notes": self.notes,
            "meta": dict(self.meta),
            "levels": [lv.to_dict() for lv in self.levels],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ToleranceTable:
        """Build from the JSON form (see docs/track-and-simulation.md); raises ToleranceError."""
        if not isinstance(d, dict):
            raise ToleranceError("tolerance table must be a JSON object")
        if "name" not in d or "levels" not in d:
            raise ToleranceError("tolerance table needs 'name' and 'levels'")
        levels = []
        for i, row in enumerate(d["levels"]):
            if not isinstance(row, dict):
                raise ToleranceError(f"levels[{i}] must be an object")
            try:
                band = row.get("speed_band_kmh")
                levels.append(ToleranceLevel(
                    name=str(row["name"]),
                    limit_mm=float(row["limit_mm"]),
                    kind=str(row["kind"]),
                    channel=str(row["channel"]),
                    speed_band_kmh=tuple(band) if band is not None else None,
                    applies_to=str(row.get("applies_to", "any")),
                ))
            except KeyError as exc:
                raise ToleranceError(f"levels[{i}] lacks {exc.args[0]!r}") from None
            except (TypeError, ValueError) as exc:
                if isinstance(exc, ToleranceError):
                    raise
                raise ToleranceError(f"levels[{i}]: {exc}") from None
        return cls(
            name=str(d["name"]),
            levels=levels,
            source=str(d.get("source", "")),
            illustrative=bool(d.get("illustrative", False)),
            level_order=list(d["level_order"]) if d.get("level_order") else None,
            notes=str(d.get("notes", "")),
            meta=dict(d.get("meta", {})),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text: str) -> ToleranceTable:
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise ToleranceError(f"tolerance table is not valid JSON: {exc}") from None


# --------------------------------------------------------------------------- presets
_US_SOURCE = ("49 CFR 213.63 (profile, 62 ft chord mid-ordinate) and 213.55 (alinement); "
              "track class speeds 213.9. Inches converted at 25.4 mm/in.")
# Inches per class 1..5 (standards-reference.md, confirmed).  None: no limit published.
_US_PROFILE_62 = (3.0, 2.75, 2.25, 2.0, 1.25)
_US_ALINE_TANGENT_62 = (5.0, 3.0, 1.75, 1.5, 0.75)
_US_ALINE_CURVE_31 = (None, None, 1.25, 1.0, 0.5)
_US_ALINE_CURVE_62 = (5.0, 3.0, 1.75, 1.5, 0.625)
_US_MAX_SPEED_MPH = ((10, 15), (25, 30), (40, 60), (60, 80), (80, 90))


def _us_table(track_class: int) -> ToleranceTable:
    i = track_class - 1
    rows = [
        ToleranceLevel("limit", _US_PROFILE_62[i] * INCH_MM, "mco_62ft", "vertical"),
        ToleranceLevel("limit", _US_ALINE_TANGENT_62[i] * INCH_MM, "mco_62ft", "lateral", applies_to="tangent"),
        ToleranceLevel("limit", _US_ALINE_CURVE_62[i] * INCH_MM, "mco_62ft", "lateral", applies_to="curve"),
    ]
    if _US_ALINE_CURVE_31[i] is not None:
        rows.append(ToleranceLevel("limit", _US_ALINE_CURVE_31[i] * INCH_MM, "mco_31ft", "lateral",
                                   applies_to="curve"))
    freight, passenger = _US_MAX_SPEED_MPH[i]
    return ToleranceTable(
        name=f"us-49cfr213-class{track_class}",
        levels=rows,
        source=_US_SOURCE,
        illustrative=False,
        notes=("Maximum allowable deviation from uniformity; values above the limit are defects under "
               "49 CFR 213. Profile is per rail; TrackScope's vertical channel is the mean of the two rails, "
               "so compare with care. Curve rows apply only where the caller marks track as curved."),
        meta={"track_class": track_class, "max_speed_mph": {"freight": freight, "passenger": passenger}},
    )


_EN_SOURCE = ("EN 13848-6 longitudinal level, standard deviation of D1 (3-25 m) over 200 m, "
              "quality class limits A/B/C/D for the confirmed speed bands only")
_EN_BANDS = {(80.0, 120.0): (0.75, 1.1, 1.8, 2.5), (120.0, 160.0): (0.65, 0.85, 1.4, 1.85)}


def _en_table() -> ToleranceTable:
    rows = []
    # A segment whose SD exceeds the upper bound of class A is class B or worse, and so on: level "E"
    # means worse than class D.
    for band, bounds in _EN_BANDS.items():
        for name, limit in zip(("B", "C", "D", "E"), bounds):
            rows.append(ToleranceLevel(name, limit, "sd_200m", "vertical", speed_band_kmh=band))
    return ToleranceTable(
        name="en13848-6-longitudinal-level-sd",
        levels=rows,
        source=_EN_SOURCE,
        illustrative=False,
        level_order=["B", "C", "D", "E"],
        notes=("Level X = the segment falls in quality class X or worse. Defined on the D1 band (3-25 m); "
               "TrackScope's default profile band is 6-60 m, so SDs are only comparable when computed on "
               "D1-filtered data. Speeds outside 80-160 km/h have no confirmed limits here."),
    )


PRESETS: dict[str, ToleranceTable] = {f"us-49cfr213-class{c}": _us_table(c) for c in range(1, 6)}
PRESETS["en13848-6-longitudinal-level-sd"] = _en_table()

#: Demo numbers for the 10 m chord versine -- NOT a standard (illustrative=True).
ILLUSTRATIVE: dict[str, ToleranceTable] = {
    "demo-illustrative-10m-versine": ToleranceTable(
        name="demo-illustrative-10m-versine",
        levels=[ToleranceLevel(n, lim, "versine_10m", ch)
                for ch in CHANNELS for n, lim in (("target", 6.0), ("maintenance", 10.0), ("urgent", 15.0))],
        source="TrackScope demo values, invented for illustration; not an operator's or a standard's figures",
        illustrative=True,
        level_order=["target", "maintenance", "urgent"],
        notes="ILLUSTRATIVE ONLY. Replace with the operator's own 10 m versine thresholds.",
    )
}


def get_table(spec) -> ToleranceTable:
    """A table from a preset name, an illustrative table name, a dict, a JSON file path or a table.

    Raises
    ------
    ToleranceError
        Unknown name or invalid content.
    """
    if isinstance(spec, ToleranceTable):
        return spec
    if isinstance(spec, dict):
        return ToleranceTable.from_dict(spec)
    if isinstance(spec, (str, Path)):
        key = str(spec)
        if key in PRESETS:
            return PRESETS[key]
        if key in ILLUSTRATIVE:
            return ILLUSTRATIVE[key]
        p = Path(key)
        if p.suffix == ".json" and p.is_file():
            return ToleranceTable.from_json(p.read_text(encoding="utf-8"))
        raise ToleranceError(
            f"unknown tolerance table {key!r}; presets: {sorted(PRESETS)}, illustrative: {sorted(ILLUSTRATIVE)}"
        )
    raise ToleranceError(f"cannot make a tolerance table from {type(spec).__name__}")


# --------------------------------------------------------------------------- exceedances
def _limit_arrays(table, channel, kind, n, speed_kmh, in_curve):
    """Per level name: per-sample limit (NaN where the level does not apply)."""
    speed = None if speed_kmh is None else np.broadcast_to(np.asarray(speed_kmh, dtype=float), (n,))
    curve = None if in_curve is None else np.broadcast_to(np.asarray(in_curve, dtype=bool), (n,))
    out: dict[str, np.ndarray] = {}
    for lv in table.levels_for(channel, kind):
        applies = np.ones(n, dtype=bool)
        if lv.speed_band_kmh is not None:
            if speed is None:
                continue  # speed-banded levels need the speed
            lo, hi = lv.speed_band_kmh
            applies &= (speed > lo) & (speed <= hi)
        if lv.applies_to != "any":
            if curve is None:
                if lv.applies_to == "curve":
                    continue  # unknown curvature: only tangent/any rows are used
            else:
                applies &= curve if lv.applies_to == "curve" else ~curve
        lim = out.setdefault(lv.name, np.full(n, np.nan))
        # Overlapping rows of one level: the stricter (smaller) limit wins.
        lim[applies] = np.fmin(lim[applies], lv.limit_mm)
    return out


def _stretches(mask, distance_m, max_step_m):
    """Contiguous True runs ``(start, stop)``, also split where the distance jumps by more than max_step_m."""
    m = np.asarray(mask, dtype=bool)
    jump = None
    if max_step_m is not None and m.size > 1:
        jump = np.concatenate(([False], np.diff(distance_m) > max_step_m))
    return mask_runs(m, split_before=jump)


def find_exceedances(distance_m, values_mm, table: ToleranceTable, channel: str, kind: str,
                     speed_kmh=None, in_curve=None, mode: str = "highest") -> list[Exceedance]:
    """Contiguous stretches where ``|values_mm|`` exceeds the table's levels.

    Parameters
    ----------
    distance_m : array_like, shape (n,)
        Distance or chainage, m (increasing).
    values_mm : array_like, shape (n,)
        The quantity named by ``kind`` (e.g. 10 m versine), mm; NaN never exceeds and breaks a stretch.
    table : ToleranceTable
    channel : {"vertical", "lateral"}
    kind : str
        Which rows of the table to use.
    speed_kmh : float or array_like, shape (n,), optional
        Speed at each sample; rows with a speed band are skipped when it is None.
    in_curve : bool or array_like of bool, shape (n,), optional
        Curved-track flag; rows for ``"curve"`` are skipped when it is None.
    mode : {"highest", "each"}
        ``"highest"``: one record per contiguous stretch over the least severe applicable level,
        carrying the most severe level reached inside it (``threshold_mm`` = that level's limit
        at the peak of the stretch; start/end/peak describe the whole stretch).  ``"each"``: one
        record per level per contiguous stretch over that level (stretches of higher levels are
        nested in those of lower ones).

    Returns
    -------
    list of trackscope.results.Exceedance
        Sorted by start, then severity.  Stretches also split where the distance jumps by more
        than 1.5 times the median spacing.
    """
    d = np.asarray(distance_m, dtype=float)
    v = np.asarray(values_mm, dtype=float)
    if d.shape != v.shape or d.ndim != 1:
        raise ValueError("distance_m and values_mm must be 1-D arrays of the same length")
    if mode not in ("highest", "each"):
        raise ValueError("mode must be 'highest' or 'each'")
    n = v.size
    limits = _limit_arrays(table, channel, kind, n, speed_kmh, in_curve)
    if not limits or n == 0:
        return []
    absv = np.abs(v)
    max_step = 1.5 * float(np.median(np.diff(d))) if n > 1 else None
    over = {}
    with np.errstate(invalid="ignore"):
        for name, lim in limits.items():
            over[name] = np.isfinite(absv) & np.isfinite(lim) & (absv > lim)
    ordered = sorted(limits, key=table.rank)
    out: list[Exceedance] = []

    def record(name, a, b):
        seg = absv[a:b]
        k = a + int(np.nanargmax(seg))
        return Exceedance(channel=channel, kind=kind, level=name, threshold_mm=float(limits[name][k])
                          if np.isfinite(limits[name][k]) else float(np.nanmin(limits[name][a:b])),
                          start_m=float(d[a]), end_m=float(d[b - 1]), peak_m=float(d[k]), peak_mm=float(v[k]))

    if mode == "each":
        for name in ordered:
            for a, b in _stretches(over[name], d, max_step):
                out.append(record(name, a, b))
    else:
        union = np.zeros(n, dtype=bool)
        for name in ordered:
            union |= over[name]
        for a, b in _stretches(union, d, max_step):
            top = max((nm for nm in ordered if over[nm][a:b].any()), key=table.rank)
            seg = absv[a:b]
            k = a + int(np.nanargmax(seg))
            # limit of the top level where it is exceeded most (its limit may vary with speed)
            hit = np.flatnonzero(over[top][a:b]) + a
            k_top = hit[int(np.argmax(absv[hit] - limits[top][hit]))]
            out.append(Exceedance(channel=channel, kind=kind, level=top, threshold_mm=float(limits[top][k_top]),
                                  start_m=float(d[a]), end_m=float(d[b - 1]), peak_m=float(d[k]),
                                  peak_mm=float(v[k])))
    out.sort(key=lambda e: (e.start_m, table.rank(e.level)))
    return out


def find_sd_exceedances(segments, table: ToleranceTable, channel: str = "vertical", speed_kmh=None,
                        kind: str = "sd_200m", sd_key: str = "sd") -> list[Exceedance]:
    """Segments whose standard deviation exceeds a level (highest level per segment).

    Parameters
    ----------
    segments : list of dict
        As returned by :func:`trackscope.track.stats.segment_sd` (``start_m``, ``end_m``, ``sd``).
    table : ToleranceTable
    channel : {"vertical", "lateral"}
    speed_kmh : float or array_like, optional
        Speed per segment (or one value), km/h; needed for speed-banded rows.
    kind : str
    sd_key : str
        Key of the SD (mm) in each segment dict.

    Returns
    -------
    list of trackscope.results.Exceedance
        ``start_m``/``end_m`` = the segment, ``peak_m`` = its middle, ``peak_mm`` = its SD.
    """
    n = len(segments)
    if n == 0:
        return []
    sd = np.array([np.nan if s.get(sd_key) is None else float(s[sd_key]) for s in segments])
    limits = _limit_arrays(table, channel, kind, n, speed_kmh, None)
    out = []
    for i, seg in enumerate(segments):
        if not np.isfinite(sd[i]):
            continue
        hit = [nm for nm, lim in limits.items() if np.isfinite(lim[i]) and sd[i] > lim[i]]
        if not hit:
            continue
        top = max(hit, key=table.rank)
        a, b = float(seg["start_m"]), float(seg["end_m"])
        out.append(Exceedance(channel=channel, kind=kind, level=top, threshold_mm=float(limits[top][i]),
                              start_m=a, end_m=b, peak_m=0.5 * (a + b), peak_mm=float(sd[i])))
    return out
