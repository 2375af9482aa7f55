"""Ride quality, model-free: car-body accelerations band-passed 0.4-10 Hz along chainage.

This is what phone-based recorders report (EN 14363 / UIC 518 practice of filtering car-body
accelerations 0.4-10 Hz): no vehicle model, no estimation, just the measured acceleration where the
passenger feels it. The filter here is a 4th-order Butterworth band-pass applied forward and backward
(zero phase, so a peak stays where it happened); the exact filter order of EN 14363 was not checked.

Thresholds are a table (:class:`RideThresholds`). The default levels 2.0 / 2.5 / 3.0 m/s^2 vertical and
1.5 / 2.0 / 2.5 m/s^2 lateral are what open phone recorders ship as "EN 14363 car-body limits"; they
were **not confirmed** against the standard and are marked so (``confirmed: false``); replace them
with the operator's own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from ..results import Exceedance
from .runs import finite_runs
from .tolerances import ToleranceError, ToleranceLevel, ToleranceTable, find_exceedances

__all__ = [
    "DEFAULT_RIDE_THRESHOLDS",
    "RIDE_BAND_HZ",
    "RIDE_KIND",
    "RideExceedance",
    "RideThresholds",
    "find_ride_exceedances",
    "ride_filter",
    "ride_on_grid",
    "ride_thresholds",
]

#: Ride-quality band, Hz.
RIDE_BAND_HZ = (0.4, 10.0)
#: ``kind`` of ride-quality exceedances.
RIDE_KIND = "ride_0.4-10hz"
_CHANNELS = ("vertical", "lateral")


def ride_filter(acc_mps2, fs_hz, band_hz=RIDE_BAND_HZ, order=4):
    """Zero-phase band-pass of a car-body acceleration in time.

    Parameters
    ----------
    acc_mps2 : array_like, shape (n,)
        Acceleration sampled uniformly at ``fs_hz``, m/s^2; NaN separates stretches (each filtered on
        its own).
    fs_hz : float
        Sample rate, Hz; must exceed ``2 * band_hz[1] / 0.9`` (10 Hz needs > 22 Hz).
    band_hz : (float, float)
        Pass band, Hz.
    order : int
        Butterworth order (the band-pass has ``2 * order`` poles).

    Returns
    -------
    ndarray, shape (n,)
        Filtered acceleration, m/s^2; NaN on stretches too short for the filter's padding.
    """
    x = np.asarray(acc_mps2, dtype=float)
    lo, hi = sorted(float(b) for b in band_hz)
    if not (0 < lo < hi) or hi >= 0.45 * float(fs_hz):
        raise ValueError(f"ride band {band_hz} Hz needs a sample rate above {hi / 0.45:.0f} Hz (got {fs_hz} Hz)")
    sos = scipy.signal.butter(order, [lo, hi], btype="bandpass", fs=float(fs_hz), output="sos")
    out = np.full(x.shape, np.nan)
    pad = int(3 * fs_hz / lo)  # a few periods of the lowest frequency: the transient dies out in the pad
    for a, b in finite_runs(x):
        if b - a <= 3 * (2 * order + 1):
            continue
        out[a:b] = scipy.signal.sosfiltfilt(sos, x[a:b], padlen=min(pad, b - a - 1))
    return out


@dataclass
class RideThresholds:
    """Ride-quality limits (absolute value of the filtered acceleration), m/s^2.

    Attributes
    ----------
    name : str
    levels : list of dict
        ``{"name", "channel", "limit_mps2"}``.
    level_order : list of str
        Least to most severe.
    confirmed : bool
        False when the numbers were not checked against the standard they are attributed to.
    source, notes : str
    """

    name: str
    levels: list[dict[str, Any]]
    level_order: list[str] = field(default_factory=list)
    confirmed: bool = False
    source: str = ""
    notes: str = ""

    def __post_init__(self):
        if not self.levels:
            raise ToleranceError(f"ride thresholds {self.name!r}: no levels")
        for i, lv in enumerate(self.levels):
            if not isinstance(lv, dict) or lv.get("channel") not in _CHANNELS:
                raise ToleranceError(f"ride thresholds levels[{i}]: channel must be one of {_CHANNELS}")
            lim = lv.get("limit_mps2")
            if not isinstance(lim, (int, float)) or isinstance(lim, bool) or not (0 < lim < 100):
                raise ToleranceError(f"ride thresholds levels[{i}]: limit_mps2 must be a number in (0, 100)")
            if not lv.get("name"):
                raise ToleranceError(f"ride thresholds levels[{i}]: name is required")
        names = list(dict.fromkeys(str(lv["name"]) for lv in self.levels))
        self.level_order = list(self.level_order) or names
        if set(names) - set(self.level_order):
            raise ToleranceError(f"ride thresholds {self.name!r}: level_order lacks {sorted(set(names) - set(self.level_order))}")

    def as_table(self) -> ToleranceTable:
        """The same limits as a :class:`ToleranceTable` of kind :data:`RIDE_KIND` (values in m/s^2;
        the table machinery is unit-agnostic, its ``_mm`` field names are not)."""
        return ToleranceTable(
            name=self.name,
            levels=[ToleranceLevel(str(lv["name"]), float(lv["limit_mps2"]), RIDE_KIND, lv["channel"])
                    for lv in self.levels],
            source=self.source, illustrative=not self.confirmed, level_order=list(self.level_order),
            notes=self.notes)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "unit": "m/s^2", "confirmed": bool(self.confirmed), "source": self.source,
                "notes": self.notes, "level_order": list(self.level_order),
                "levels": [{"name": str(lv["name"]), "channel": lv["channel"], "limit_mps2": float(lv["limit_mps2"])}
                           for lv in self.levels]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RideThresholds:
        """Build from the JSON form (:meth:`to_dict`); raises ToleranceError."""
        if not isinstance(d, dict) or "levels" not in d or not isinstance(d["levels"], list):
            raise ToleranceError("ride thresholds must be an object with a 'levels' list")
        return cls(name=str(d.get("name", "ride")), levels=[dict(x) if isinstance(x, dict) else x for x in d["levels"]],
                   level_order=list(d.get("level_order") or []), confirmed=bool(d.get("confirmed", False)),
                   source=str(d.get("source", "")), notes=str(d.get("notes", "")))


DEFAULT_RIDE_THRESHOLDS = RideThresholds(
    name="ride-phone-recorder-defaults-UNCONFIRMED",
    levels=[{"name": n, "channel": ch, "limit_mps2": lim}
            for ch, lims in (("vertical", (2.0, 2.5, 3.0)), ("lateral", (1.5, 2.0, 2.5)))
            for n, lim in zip(("level 1", "level 2", "level 3"), lims)],
    level_order=["level 1", "level 2", "level 3"],
    confirmed=False,
    source="levels shipped by open phone-based recorders as EN 14363 car-body limits",
    notes="UNCONFIRMED: not checked against EN 14363. Replace with the operator's own limits.",
)


def ride_thresholds(spec=None) -> RideThresholds:
    """Thresholds from None (the unconfirmed defaults), a dict or a :class:`RideThresholds`."""
    if spec is None or spec == {}:
        return DEFAULT_RIDE_THRESHOLDS
    if isinstance(spec, RideThresholds):
        return spec
    return RideThresholds.from_dict(spec)


@dataclass(frozen=True)
class RideExceedance:
    """A stretch where the filtered car-body acceleration exceeds a ride level.

    Attributes
    ----------
    channel : str
    level : str
    threshold_mps2 : float
    start_m, end_m, peak_m : float
        Chainage (or distance) of the stretch and of its peak, m.
    peak_mps2 : float
        Signed filtered acceleration at the peak, m/s^2.
    """

    channel: str
    level: str
    threshold_mps2: float
    start_m: float
    end_m: float
    peak_m: float
    peak_mps2: float
    kind: str = RIDE_KIND

    @property
    def length_m(self) -> float:
        return float(self.end_m - self.start_m)

    def to_dict(self) -> dict[str, Any]:
        return {"channel": self.channel, "kind": self.kind, "level": self.level,
                "threshold_mps2": self.threshold_mps2, "start_m": self.start_m, "end_m": self.end_m,
                "peak_m": self.peak_m, "peak_mps2": self.peak_mps2, "length_m": self.length_m}


def _from_exceedance(e: Exceedance) -> RideExceedance:
    return RideExceedance(e.channel, e.level, e.threshold_mm, e.start_m, e.end_m, e.peak_m, e.peak_mm)


def find_ride_exceedances(distance_m, acc_mps2, thresholds: RideThresholds, channel: str) -> list[RideExceedance]:
    """Stretches where ``|acc_mps2|`` exceeds the ride levels (highest level per stretch).

    Parameters
    ----------
    distance_m : array_like, shape (n,)
        Chainage or distance, m (increasing).
    acc_mps2 : array_like, shape (n,)
        Filtered acceleration on the same points, m/s^2.
    thresholds : RideThresholds
    channel : {"vertical", "lateral"}

    Returns
    -------
    list of RideExceedance
    """
    found = find_exceedances(distance_m, acc_mps2, thresholds.as_table(), channel, RIDE_KIND)
    return [_from_exceedance(e) for e in found]


def ride_on_grid(position_m, acc_mps2, grid_m):
    """Put time samples of a filtered acceleration on a distance grid, keeping the peaks.

    Each grid point takes the sample of largest ``|acc|`` among those nearest to it (so a peak is
    not averaged away when several samples fall on one grid point, e.g. at low speed); grid points
    without a sample are interpolated linearly when their neighbours are at most 4 grid steps apart,
    else left NaN (a stop or a gap).

    Parameters
    ----------
    position_m : array_like, shape (n,)
        Chainage or distance of each sample, m (any order; NaN samples are dropped).
    acc_mps2 : array_like, shape (n,)
        Filtered acceleration, m/s^2.
    grid_m : array_like, shape (k,)
        Uniform, increasing grid, m.

    Returns
    -------
    ndarray, shape (k,)
        m/s^2 on the grid.
    """
    pos = np.asarray(position_m, dtype=float)
    a = np.asarray(acc_mps2, dtype=float)
    g = np.asarray(grid_m, dtype=float)
    out = np.full(g.shape, np.nan)
    ok = np.isfinite(pos) & np.isfinite(a)
    if g.size == 0 or not ok.any():
        return out
    step = float(g[1] - g[0]) if g.size > 1 else 1.0
    idx = np.rint((pos[ok] - g[0]) / step).astype(np.int64)
    vals = a[ok]
    inside = (idx >= 0) & (idx < g.size)
    idx, vals = idx[inside], vals[inside]
    if idx.size == 0:
        return out
    order = np.lexsort((np.abs(vals), idx))  # by grid index, then |acc| ascending
    idx, vals = idx[order], vals[order]
    last = np.concatenate((idx[1:] != idx[:-1], [True]))  # largest |acc| of each grid index
    filled = np.zeros(g.size, dtype=bool)
    out[idx[last]] = vals[last]
    filled[idx[last]] = True
    hit = np.flatnonzero(filled)
    if hit.size > 1:
        i = np.arange(g.size)
        interp = np.interp(i, hit, out[hit])
        nxt = np.clip(np.searchsorted(hit, i), 1, hit.size - 1)
        gap = hit[nxt] - hit[nxt - 1]  # spacing of the samples on both sides of each grid point
        fill = ~filled & (gap <= 4) & (i > hit[0]) & (i < hit[-1])
        out[fill] = interp[fill]
    return out
