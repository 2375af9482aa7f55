"""The report's input as plain data: what a track supervisor's exception report says.

:class:`ReportData` holds only strings, numbers and arrays -- no database rows, no analysis objects --
so one renderer serves a run's report (built from an :class:`~trackscope.pipeline.AnalysisResult`), a
line's report over a period (built from a fused condition or from stored runs) and a report
re-rendered from a saved JSON file (``trackscope report render``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = ["ReportChannel", "ReportData", "ReportError", "ReportException", "format_km"]

REPORT_FORMAT = "trackscope-report-v1"


class ReportError(ValueError):
    """Invalid report input (one-line human message)."""


def format_km(chainage_m: float) -> str:
    """Chainage as railway ``km+m`` (``12345.4 -> "12+345"``; negative: ``"-0+120"``)."""
    if chainage_m is None or not math.isfinite(chainage_m):
        return ""
    sign = "-" if chainage_m < 0 else ""
    m = int(round(abs(chainage_m)))
    return f"{sign}{m // 1000}+{m % 1000:03d}"


@dataclass
class ReportException:
    """One line of the exception list.

    Attributes
    ----------
    peak_m, start_m, end_m : float
        Chainage (or distance) of the peak and of the exceeding stretch, m.
    channel : str
        ``"vertical"`` / ``"lateral"``.
    measure : str
        Tolerance kind (``"versine_10m"``, ``"d1_peak"``, ``"mco_62ft"``, ``"sd_200m"``, ride kind).
    level : str
    peak_value : float
        Signed value at the peak, in ``unit``.
    threshold : float
        The level's limit, in ``unit``.
    unit : str
        ``"mm"`` or ``"m/s^2"``.
    speed_kmh : float or None
        Running speed at the peak.
    lat_deg, lon_deg : float or None
    nearest_station : str
        ``"S3 Hama (+120 m)"``-style text.
    section : str
    confidence : str
        ``"measured"`` / ``"reduced"`` (see :mod:`trackscope.track.en13848`).
    urgent : bool
        At the table's most severe level (alerts use it).
    source : str
        Run id / date for a line report built from several runs; empty for a run's report.
    """

    peak_m: float
    start_m: float
    end_m: float
    channel: str
    measure: str
    level: str
    peak_value: float
    threshold: float
    unit: str = "mm"
    speed_kmh: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    nearest_station: str = ""
    section: str = ""
    confidence: str = ""
    urgent: bool = False
    source: str = ""

    @property
    def length_m(self) -> float:
        return float(self.end_m - self.start_m)

    @property
    def location(self) -> str:
        return format_km(self.peak_m)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["length_m"] = self.length_m
        d["location"] = self.location
        return d


@dataclass
class ReportChannel:
    """One continuous distance plot.

    Attributes
    ----------
    column, label, unit, channel : str
    distance_m : ndarray, shape (n,)
    values : ndarray, shape (n,)
    limits : list of dict
        ``{"level", "value"}``: horizontal lines at +-value (distinct values of the table's rows).
    note : str
        Resolution / confidence statement for the plot.
    kind : str
        Tolerance kind of the plotted quantity (exceptions of that kind are marked on it).
    """

    column: str
    label: str
    unit: str
    channel: str
    distance_m: np.ndarray
    values: np.ndarray
    limits: list[dict[str, Any]] = field(default_factory=list)
    note: str = ""
    kind: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"column": self.column, "label": self.label, "unit": self.unit, "channel": self.channel,
                "distance_m": _floats(self.distance_m, 3), "values": _floats(self.values, 4),
                "limits": self.limits, "note": self.note, "kind": self.kind}


@dataclass
class ReportData:
    """Everything one exception report shows (see the module docstring).

    Attributes
    ----------
    kind : {"run", "line"}
    title : str
    line_code, line_name : str
    direction : str
    date : str
        Run date, or ``"from .. to .."`` for a line report.
    vehicle : str
    measure_set : str
    tolerance : dict or None
        The tolerance table (JSON form) with ``illustrative``.
    ride_thresholds : dict or None
    exceptions : list of ReportException
    channels : list of ReportChannel
    stations : list of dict
        ``{"code", "name", "chainage_m"}``.
    notes : list of str
        Warnings and resolution statements printed under the header.
    meta : dict
        Anything else worth a line in the header (run id, algorithm version, ...).
    """

    kind: str
    title: str
    line_code: str = ""
    line_name: str = ""
    direction: str = ""
    date: str = ""
    vehicle: str = ""
    measure_set: str = ""
    tolerance: dict[str, Any] | None = None
    ride_thresholds: dict[str, Any] | None = None
    exceptions: list[ReportException] = field(default_factory=list)
    channels: list[ReportChannel] = field(default_factory=list)
    stations: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def illustrative(self) -> bool:
        """True when any limit shown is not a confirmed, operator- or standard-given figure."""
        tol = bool(self.tolerance and self.tolerance.get("illustrative"))
        ride = bool(self.ride_thresholds and not self.ride_thresholds.get("confirmed", False))
        return tol or ride

    def extent_m(self) -> tuple[float, float] | None:
        """Chainage range covered by the channels (finite values), m."""
        lo, hi = math.inf, -math.inf
        for ch in self.channels:
            ok = np.isfinite(ch.values)
            if ok.any():
                lo, hi = min(lo, float(ch.distance_m[ok][0])), max(hi, float(ch.distance_m[ok][-1]))
        return (lo, hi) if lo < hi else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": REPORT_FORMAT, "kind": self.kind, "title": self.title, "line_code": self.line_code,
            "line_name": self.line_name, "direction": self.direction, "date": self.date, "vehicle": self.vehicle,
            "measure_set": self.measure_set, "tolerance": self.tolerance, "ride_thresholds": self.ride_thresholds,
            "exceptions": [e.to_dict() for e in self.exceptions], "channels": [c.to_dict() for c in self.channels],
            "stations": self.stations, "notes": self.notes, "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReportData:
        """Inverse of :meth:`to_dict`; raises ReportError."""
        if not isinstance(d, dict) or d.get("format") != REPORT_FORMAT:
            raise ReportError(f"report input must be a JSON object with format {REPORT_FORMAT!r}")
        try:
            exceptions = [ReportException(**{k: v for k, v in e.items() if k not in ("length_m", "location")})
                          for e in d.get("exceptions", [])]
            channels = []
            for c in d.get("channels", []):
                dist = np.asarray([np.nan if v is None else v for v in c["distance_m"]], dtype=float)
                vals = np.asarray([np.nan if v is None else v for v in c["values"]], dtype=float)
                if dist.shape != vals.shape:
                    raise ReportError(f"channel {c.get('column')!r}: distance_m and values differ in length")
                channels.append(ReportChannel(column=str(c["column"]), label=str(c.get("label", c["column"])),
                                              unit=str(c.get("unit", "mm")), channel=str(c.get("channel", "")),
                                              distance_m=dist, values=vals, limits=list(c.get("limits", [])),
                                              note=str(c.get("note", "")), kind=str(c.get("kind", ""))))
            return cls(kind=str(d.get("kind", "run")), title=str(d.get("title", "")),
                       line_code=str(d.get("line_code", "")), line_name=str(d.get("line_name", "")),
                       direction=str(d.get("direction", "")), date=str(d.get("date", "")),
                       vehicle=str(d.get("vehicle", "")), measure_set=str(d.get("measure_set", "")),
                       tolerance=d.get("tolerance"), ride_thresholds=d.get("ride_thresholds"),
                       exceptions=exceptions, channels=channels, stations=list(d.get("stations", [])),
                       notes=[str(n) for n in d.get("notes", [])], meta=dict(d.get("meta", {})))
        except ReportError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise ReportError(f"invalid report input ({type(exc).__name__}: {exc})") from None


def _floats(a: np.ndarray, decimals: int) -> list[float | None]:
    r = np.round(np.asarray(a, dtype=float), decimals)
    return [None if not math.isfinite(v) else v for v in r.tolist()]
