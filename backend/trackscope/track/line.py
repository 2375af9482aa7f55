"""Line definitions: stations, design curvature, cant, speed limits, sections, tolerance table.

A *line* is described in its **up frame**: chainage increases from the first station to the last,
"right" means right looking towards increasing chainage. Everything stored per line (design
curvature, cant, reference recordings, analysed profiles) is expressed in that frame:

* curvature ``+`` = the track bends to the right looking towards increasing chainage (1/m);
* cant ``+`` = left rail higher looking towards increasing chainage (the car rolls right side down),
  so a right-hand curve has positive curvature *and* positive cant;
* lateral irregularity ``+`` = displaced to the right looking towards increasing chainage.

A run in the ``"down"`` direction (decreasing chainage) sees the curvature, cant and lateral
irregularity with the opposite sign; :func:`lateral_sign` gives the factor that maps a run's
lateral quantity (``+`` = right of the running direction) into the up frame.

This module is the line model and its file formats (:func:`load_line`); placing a run on a line
is :mod:`trackscope.ingest.placement`.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from trackscope.track.earth import latlon_to_local, local_to_latlon
from trackscope.track.measures import infer_measure_set, validate_measures_spec
from trackscope.track.tolerances import ToleranceTable

__all__ = [
    "LineError",
    "Station",
    "Curve",
    "Line",
    "Section",
    "SectionSpan",
    "load_line",
    "split_sections",
    "lateral_sign",
]

#: Gauge (running edges) to distance between rail centres, narrow/standard gauge rails (~65 mm head).
RAIL_HEAD_WIDTH_M = 0.065
LINE_FORMAT = "trackscope-line-v1"
#: Straight extension of the polyline beyond the end stations (for map-matching), m.
EXTENSION_M = 1000.0


class LineError(ValueError):
    """A line definition is invalid (one-line human-readable message)."""


# ----------------------------------------------------------------------------------------------
# records
# ----------------------------------------------------------------------------------------------
@dataclass
class Station:
    """A station (or any named point) on the line.

    Attributes
    ----------
    code : str
        Short unique code, e.g. ``"S1"``.
    name : str
        Human-readable name.
    chainage_m : float
        Chainage of the station's reference point (platform centre), m.
    lat_deg, lon_deg : float
        WGS84 position, degrees (NaN when unknown).
    """

    code: str
    name: str
    chainage_m: float
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = {"code": self.code, "name": self.name, "chainage_m": float(self.chainage_m)}
        if math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg):
            d["lat_deg"] = float(self.lat_deg)
            d["lon_deg"] = float(self.lon_deg)
        return d


@dataclass
class Curve:
    """One horizontal curve with clothoid transitions and a linear cant ramp.

    Attributes
    ----------
    start_m : float
        Chainage where the entry transition starts (tangent to spiral), m.
    end_m : float
        Chainage where the exit transition ends (spiral to tangent), m.
    radius_m : float
        Radius of the circular part, m, **signed**: ``+`` = right-hand curve for an ``"up"`` run
        (bends to the right looking towards increasing chainage).
    transition_in_m, transition_out_m : float
        Lengths of the entry / exit clothoids, m (curvature and cant ramp linearly).
    cant_mm : float
        Cant (superelevation) of the circular part, mm, as a magnitude: the outer rail is raised.
        A negative value means adverse cant.
    """

    start_m: float
    end_m: float
    radius_m: float
    transition_in_m: float = 0.0
    transition_out_m: float = 0.0
    cant_mm: float = 0.0

    @property
    def curvature_1pm(self) -> float:
        """Signed curvature of the circular part, 1/m."""
        return 1.0 / self.radius_m

    def shape_at(self, chainage_m: np.ndarray) -> np.ndarray:
        """Ramp shape 0..1 (0 on tangent, 1 in the circular part) at the chainages given."""
        c = np.asarray(chainage_m, dtype=float)
        a, b = self.start_m, self.end_m
        ti, to = self.transition_in_m, self.transition_out_m
        w = np.zeros_like(c)
        inside = (c >= a) & (c <= b)
        w[inside] = 1.0
        if ti > 0:
            m = (c >= a) & (c < a + ti)
            w[m] = (c[m] - a) / ti
        if to > 0:
            m = (c > b - to) & (c <= b)
            w[m] = (b - c[m]) / to
        return w

    def to_dict(self) -> dict[str, Any]:
        return {
            "start_m": float(self.start_m),
            "end_m": float(self.end_m),
            "radius_m": float(self.radius_m),
            "transition_in_m": float(self.transition_in_m),
            "transition_out_m": float(self.transition_out_m),
            "cant_mm": float(self.cant_mm),
        }


class Section(NamedTuple):
    """A station-to-station section in increasing chainage (``code`` = ``"S1-S2"``)."""

    code: str
    from_code: str
    to_code: str
    start_m: float
    end_m: float


class SectionSpan(NamedTuple):
    """Samples of one run falling into one section (see :func:`split_sections`)."""

    code: str
    start_m: float
    end_m: float
    mask: np.ndarray


def lateral_sign(direction: str) -> float:
    """Factor mapping a run's lateral quantity into the line's up frame.

    Lateral irregularity, curvature and cant seen from a train are ``+`` to the right of its
    running direction; for a ``"down"`` run that is the *left* looking towards increasing
    chainage, so the factor is ``-1``; for ``"up"`` it is ``+1``.
    """
    if direction == "up":
        return 1.0
    if direction == "down":
        return -1.0
    raise ValueError(f"direction must be 'up' or 'down', not {direction!r}")


def integrate_shape(kappa: np.ndarray, step_m: float, heading0_rad: float = 0.0):
    """East/north of a path with curvature ``kappa`` (+ = right turn) sampled every ``step_m``.

    Heading is measured clockwise from north, so a right turn increases it.
    """
    heading = heading0_rad + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * step_m)])
    # midpoint rule on headings for the positions
    hm = 0.5 * (heading[1:] + heading[:-1])
    east = np.concatenate([[0.0], np.cumsum(np.sin(hm) * step_m)])
    north = np.concatenate([[0.0], np.cumsum(np.cos(hm) * step_m)])
    return east, north, heading


# ----------------------------------------------------------------------------------------------
# the line
# ----------------------------------------------------------------------------------------------
@dataclass
class Line:
    """A railway line in its up frame.

    Attributes
    ----------
    code, name : str
    stations : list of Station
        Sorted by chainage (at least two).
    curves : list of Curve
        Non-overlapping, sorted by ``start_m``.
    speed_limits : list of (start_m, end_m, kmh)
        Permanent speed limits; where none applies the line's ``max_speed_kmh``.
    tolerances : dict
        Tolerance tables in the JSON format of :mod:`trackscope.track.tolerances` (stored as
        given, converted by :meth:`tolerance_table`).
    gauge_m : float
        Nominal gauge (running edges), m.
    rail_centre_distance_m : float
        Distance between rail centres used to turn cant (mm) into an angle, m
        (default ``gauge_m + 0.065``).
    alignment : ndarray or None
        ``(k, 3)`` array of ``chainage_m, lat_deg, lon_deg`` rows (increasing chainage). When
        absent it is derived from the stations and the curves (see :meth:`polyline`).
    max_speed_kmh : float
        Line speed where no ``speed_limits`` entry applies, km/h.
    description : str
    measures : dict
        Measure set the line is judged by and its ride-quality thresholds,
        ``{"set": "jp-versine" | "en13848" | "fra", "ride_thresholds": {...}}`` (both optional; see
        :mod:`trackscope.track.measures`).
    """

    code: str
    name: str
    stations: list[Station]
    curves: list[Curve] = field(default_factory=list)
    speed_limits: list[tuple[float, float, float]] = field(default_factory=list)
    tolerances: dict[str, Any] = field(default_factory=dict)
    gauge_m: float = 1.067
    rail_centre_distance_m: float | None = None
    alignment: np.ndarray | None = None
    max_speed_kmh: float = 85.0
    description: str = ""
    measures: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.rail_centre_distance_m is None:
            self.rail_centre_distance_m = float(self.gauge_m) + RAIL_HEAD_WIDTH_M
        self.stations = sorted(self.stations, key=lambda s: s.chainage_m)
        self.curves = sorted(self.curves, key=lambda c: c.start_m)
        self.speed_limits = [tuple(map(float, s)) for s in self.speed_limits]  # type: ignore[misc]
        self._poly_cache: dict[str, Any] | None = None
        self.validate()

    # -- validation ------------------------------------------------------------------------
    def validate(self) -> None:
        """Check the definition; raise :class:`LineError` with a one-line message."""
        if not self.code or not isinstance(self.code, str):
            raise LineError("line: 'code' is required")
        if len(self.stations) < 2:
            raise LineError(f"line {self.code}: at least two stations are needed")
        codes = [s.code for s in self.stations]
        if len(set(codes)) != len(codes):
            raise LineError(f"line {self.code}: station codes must be unique")
        ch = [s.chainage_m for s in self.stations]
        if any(not math.isfinite(c) for c in ch) or any(b <= a for a, b in zip(ch, ch[1:])):
            raise LineError(f"line {self.code}: station chainages must be finite and strictly increasing")
        if not (0.5 < self.gauge_m < 2.0):
            raise LineError(f"line {self.code}: gauge_m {self.gauge_m} is not a railway gauge in metres")
        prev_end = -math.inf
        for c in self.curves:
            if not (c.end_m > c.start_m):
                raise LineError(f"line {self.code}: curve at {c.start_m} m ends before it starts")
            if c.radius_m == 0 or not math.isfinite(c.radius_m) or abs(c.radius_m) < 50:
                raise LineError(f"line {self.code}: curve at {c.start_m} m has radius {c.radius_m} m (|R| >= 50 m)")
            if c.transition_in_m < 0 or c.transition_out_m < 0 or (
                c.transition_in_m + c.transition_out_m > c.end_m - c.start_m + 1e-9
            ):
                raise LineError(f"line {self.code}: curve at {c.start_m} m: transitions longer than the curve")
            if abs(c.cant_mm) > 250:
                raise LineError(f"line {self.code}: curve at {c.start_m} m: cant {c.cant_mm} mm is not plausible")
            if c.start_m < prev_end - 1e-9:
                raise LineError(f"line {self.code}: curves overlap near {c.start_m} m")
            prev_end = c.end_m
        for s in self.speed_limits:
            if len(s) != 3 or not (s[1] > s[0]) or not (s[2] > 0):
                raise LineError(f"line {self.code}: speed limit {s} must be (start_m, end_m, kmh) with end > start")
        if self.alignment is not None:
            a = np.asarray(self.alignment, dtype=float)
            if a.ndim != 2 or a.shape[1] != 3 or len(a) < 2 or np.any(np.diff(a[:, 0]) <= 0):
                raise LineError(f"line {self.code}: alignment must be rows of increasing chainage_m, lat_deg, lon_deg")
            self.alignment = a
        try:
            self.measures = validate_measures_spec(self.measures)
        except ValueError as exc:
            raise LineError(f"line {self.code}: {exc}") from None

    # -- geometry ------------------------------------------------------------------------------
    @property
    def start_m(self) -> float:
        return float(self.stations[0].chainage_m)

    @property
    def end_m(self) -> float:
        return float(self.stations[-1].chainage_m)

    @property
    def length_m(self) -> float:
        return self.end_m - self.start_m

    def station(self, code: str) -> Station:
        """The station with this code (:class:`LineError` if unknown)."""
        for s in self.stations:
            if s.code == code:
                return s
        raise LineError(f"line {self.code}: no station {code!r}")

    def sections(self) -> list[Section]:
        """Station-to-station sections in increasing chainage: ``S1-S2``, ``S2-S3``, ..."""
        return [
            Section(f"{a.code}-{b.code}", a.code, b.code, float(a.chainage_m), float(b.chainage_m))
            for a, b in zip(self.stations, self.stations[1:])
        ]

    def curvature_at(self, chainage_m) -> np.ndarray:
        """Design horizontal curvature at the chainages given.

        Parameters
        ----------
        chainage_m : array_like, shape (n,)

        Returns
        -------
        ndarray, shape (n,)
            1/m, signed in the up frame (+ = bends right looking towards increasing chainage).
        """
        c = np.atleast_1d(np.asarray(chainage_m, dtype=float))
        k = np.zeros_like(c)
        for cv in self.curves:
            k += cv.curvature_1pm * cv.shape_at(c)
        return k

    def cant_at(self, chainage_m) -> np.ndarray:
        """Design cant at the chainages given.

        Returns
        -------
        ndarray, shape (n,)
            m, signed like the curvature: + = left rail higher looking towards increasing
            chainage (right-hand curves have positive cant).
        """
        c = np.atleast_1d(np.asarray(chainage_m, dtype=float))
        h = np.zeros_like(c)
        for cv in self.curves:
            h += math.copysign(1.0, cv.radius_m) * cv.cant_mm * 1e-3 * cv.shape_at(c)
        return h

    def cant_angle_at(self, chainage_m) -> np.ndarray:
        """Cant angle (rad, signed like :meth:`cant_at`) = asin(cant / rail-centre distance)."""
        return np.arcsin(np.clip(self.cant_at(chainage_m) / self.rail_centre_distance_m, -1, 1))

    def speed_limit_at(self, chainage_m) -> np.ndarray:
        """Permanent speed limit (km/h) at the chainages given (the lowest applying limit)."""
        c = np.atleast_1d(np.asarray(chainage_m, dtype=float))
        v = np.full_like(c, float(self.max_speed_kmh))
        for a, b, kmh in self.speed_limits:
            m = (c >= a) & (c <= b)
            v[m] = np.minimum(v[m], kmh)
        return v

    def _stations_have_positions(self) -> bool:
        return all(math.isfinite(s.lat_deg) and math.isfinite(s.lon_deg) for s in self.stations)

    def polyline(self, step_m: float = 2.0) -> dict[str, np.ndarray]:
        """The line's centreline as a dense polyline.

        From ``alignment`` when given; otherwise derived: between consecutive stations the shape
        obtained by integrating the design curvature is rotated and scaled so that it runs from
        one station's position to the next (a straight line when there are no curves).

        Returns
        -------
        dict
            ``chainage_m, east_m, north_m, lat_deg, lon_deg`` (arrays, shape (k,)) and the local
            plane origin ``lat0_deg, lon0_deg``.
        """
        if self._poly_cache is not None and self._poly_cache.get("step_m") == step_m:
            return self._poly_cache
        if self.alignment is not None:
            a = self.alignment
            lat0, lon0 = float(a[0, 1]), float(a[0, 2])
            e, n = latlon_to_local(a[:, 1], a[:, 2], lat0, lon0)
            ch = a[:, 0]
            grid = np.arange(ch[0], ch[-1] + 1e-9, step_m)
            east, north = np.interp(grid, ch, e), np.interp(grid, ch, n)
        else:
            if not self._stations_have_positions():
                raise LineError(f"line {self.code}: stations need lat_deg/lon_deg (or give an alignment)")
            lat0, lon0 = self.stations[0].lat_deg, self.stations[0].lon_deg
            se, sn = latlon_to_local([s.lat_deg for s in self.stations], [s.lon_deg for s in self.stations], lat0, lon0)
            parts_c, parts_e, parts_n = [], [], []
            for i, (a, b) in enumerate(zip(self.stations, self.stations[1:])):
                n_step = max(2, int(math.ceil((b.chainage_m - a.chainage_m) / step_m)) + 1)
                cg = np.linspace(a.chainage_m, b.chainage_m, n_step)
                ex, no, _ = integrate_shape(self.curvature_at(cg), cg[1] - cg[0])
                chord_shape = complex(ex[-1], no[-1])
                chord_true = complex(se[i + 1] - se[i], sn[i + 1] - sn[i])
                if abs(chord_shape) < 1e-6 or abs(chord_true) < 1e-6:
                    raise LineError(f"line {self.code}: stations {a.code} and {b.code} coincide")
                z = (ex + 1j * no) * (chord_true / chord_shape)
                sl = slice(0 if i == 0 else 1, None)
                parts_c.append(cg[sl])
                parts_e.append(z.real[sl] + se[i])
                parts_n.append(z.imag[sl] + sn[i])
            grid = np.concatenate(parts_c)
            east = np.concatenate(parts_e)
            north = np.concatenate(parts_n)
        # straight extensions beyond the end stations, so that fixes near (or standing at) an end
        # station project without being clipped (clipping would bias the chainage inwards)
        ext = np.arange(step_m, EXTENSION_M + step_m / 2, step_m)
        h0 = math.atan2(east[1] - east[0], north[1] - north[0])
        h1 = math.atan2(east[-1] - east[-2], north[-1] - north[-2])
        grid = np.concatenate([grid[0] - ext[::-1], grid, grid[-1] + ext])
        east = np.concatenate([east[0] - ext[::-1] * math.sin(h0), east, east[-1] + ext * math.sin(h1)])
        north = np.concatenate([north[0] - ext[::-1] * math.cos(h0), north, north[-1] + ext * math.cos(h1)])
        lat, lon = local_to_latlon(east, north, lat0, lon0)
        self._poly_cache = {
            "step_m": step_m,
            "chainage_m": grid,
            "east_m": east,
            "north_m": north,
            "lat_deg": lat,
            "lon_deg": lon,
            "lat0_deg": lat0,
            "lon0_deg": lon0,
        }
        return self._poly_cache

    def position_at(self, chainage_m):
        """``(lat_deg, lon_deg)`` of the centreline at the chainages given (from :meth:`polyline`)."""
        p = self.polyline()
        c = np.asarray(chainage_m, dtype=float)
        return np.interp(c, p["chainage_m"], p["lat_deg"]), np.interp(c, p["chainage_m"], p["lon_deg"])

    def heading_at(self, chainage_m) -> np.ndarray:
        """Heading of the centreline (rad, clockwise from north, up direction)."""
        p = self.polyline()
        c = np.asarray(chainage_m, dtype=float)
        h = np.unwrap(np.arctan2(np.gradient(p["east_m"]), np.gradient(p["north_m"])))
        return np.interp(c, p["chainage_m"], h)

    def tolerance_table(self) -> ToleranceTable | None:
        """The line's tolerance table (None when the line has none)."""
        if not self.tolerances:
            return None
        return ToleranceTable.from_dict(self.tolerances)

    def measure_set(self) -> str:
        """The line's measure set: ``measures["set"]``, else inferred from its tolerance table."""
        return self.measures.get("set") or infer_measure_set(self.tolerance_table())

    # -- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict in the line format (``format: trackscope-line-v1``)."""
        d: dict[str, Any] = {
            "format": LINE_FORMAT,
            "code": self.code,
            "name": self.name,
            "description": self.description,
            "gauge_m": float(self.gauge_m),
            "rail_centre_distance_m": float(self.rail_centre_distance_m),
            "max_speed_kmh": float(self.max_speed_kmh),
            "stations": [s.to_dict() for s in self.stations],
            "curves": [c.to_dict() for c in self.curves],
            "speed_limits": [{"start_m": a, "end_m": b, "kmh": v} for a, b, v in self.speed_limits],
            "tolerances": self.tolerances,
        }
        if self.measures:
            d["measures"] = self.measures
        if self.alignment is not None:
            d["alignment"] = [
                {"chainage_m": float(c), "lat_deg": float(la), "lon_deg": float(lo)} for c, la, lo in self.alignment
            ]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Line":
        """Build a line from the JSON format; raises :class:`LineError`."""
        if not isinstance(d, dict):
            raise LineError("line: expected a JSON object")
        fmt = d.get("format", LINE_FORMAT)
        if fmt != LINE_FORMAT:
            raise LineError(f"line: unsupported format {fmt!r} (expected {LINE_FORMAT!r})")
        try:
            stations = [
                Station(
                    code=str(s["code"]),
                    name=str(s.get("name", s["code"])),
                    chainage_m=float(s["chainage_m"]),
                    lat_deg=float(s.get("lat_deg", "nan")),
                    lon_deg=float(s.get("lon_deg", "nan")),
                )
                for s in d.get("stations", [])
            ]
            curves = [
                Curve(
                    start_m=float(c["start_m"]),
                    end_m=float(c["end_m"]),
                    radius_m=float(c["radius_m"]),
                    transition_in_m=float(c.get("transition_in_m", 0.0)),
                    transition_out_m=float(c.get("transition_out_m", 0.0)),
                    cant_mm=float(c.get("cant_mm", 0.0)),
                )
                for c in d.get("curves", [])
            ]
            limits = []
            for s in d.get("speed_limits", []):
                if isinstance(s, dict):
                    limits.append((float(s["start_m"]), float(s["end_m"]), float(s["kmh"])))
                else:
                    limits.append(tuple(float(x) for x in s))
            alignment = None
            if d.get("alignment"):
                alignment = np.array(
                    [
                        [float(p["chainage_m"]), float(p["lat_deg"]), float(p["lon_deg"])]
                        if isinstance(p, dict)
                        else [float(x) for x in p]
                        for p in d["alignment"]
                    ]
                )
            gauge = float(d.get("gauge_m", 1.067))
            rcd = d.get("rail_centre_distance_m")
            return cls(
                code=str(d.get("code", "")),
                name=str(d.get("name", d.get("code", ""))),
                stations=stations,
                curves=curves,
                speed_limits=limits,
                tolerances=dict(d.get("tolerances") or {}),
                gauge_m=gauge,
                rail_centre_distance_m=None if rcd is None else float(rcd),
                alignment=alignment,
                max_speed_kmh=float(d.get("max_speed_kmh", 85.0)),
                description=str(d.get("description", "")),
                measures=d.get("measures") or {},
            )
        except LineError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise LineError(f"line: invalid definition ({type(exc).__name__}: {exc})") from None


# ----------------------------------------------------------------------------------------------
# loading
# ----------------------------------------------------------------------------------------------
_CSV_FLOATS = ("chainage_m", "lat_deg", "lon_deg", "start_m", "end_m", "radius_m",
               "transition_in_m", "transition_out_m", "cant_mm", "kmh")


def _line_from_csv(text: str) -> Line:
    meta: dict[str, str] = {}
    body: list[str] = []
    for raw in text.splitlines():
        s = raw.strip()
        if not s:
            continue
        if s.startswith("#") and not body:
            kv = s[1:].split(":", 1)
            if len(kv) == 2:
                meta[kv[0].strip()] = kv[1].strip()
            continue
        body.append(raw)
    if not body:
        raise LineError("line CSV: no header line")
    reader = csv.DictReader(io.StringIO("\n".join(body)))
    if not reader.fieldnames or "record" not in [f.strip() for f in reader.fieldnames]:
        raise LineError("line CSV: the header needs a 'record' column (station / curve / speed / point)")
    d: dict[str, Any] = {"stations": [], "curves": [], "speed_limits": [], "alignment": []}
    for k in ("code", "name", "description"):
        if k in meta:
            d[k] = meta[k]
    for k in ("gauge_m", "rail_centre_distance_m", "max_speed_kmh"):
        if k in meta:
            try:
                d[k] = float(meta[k])
            except ValueError:
                raise LineError(f"line CSV: '# {k}:' must be a number") from None
    for key in ("tolerances", "measures"):
        if key in meta:
            try:
                d[key] = json.loads(meta[key])
            except json.JSONDecodeError:
                raise LineError(f"line CSV: '# {key}:' must be one line of JSON") from None
    for lineno, row in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
        kind = row.get("record", "").lower()
        vals: dict[str, Any] = {}
        for k in _CSV_FLOATS:
            if row.get(k):
                try:
                    vals[k] = float(row[k])
                except ValueError:
                    raise LineError(f"line CSV row {lineno}: {k} {row[k]!r} is not a number") from None
        try:
            if kind == "station":
                d["stations"].append({"code": row["code"], "name": row.get("name") or row["code"], **vals})
            elif kind == "curve":
                d["curves"].append(vals)
            elif kind == "speed":
                d["speed_limits"].append({"start_m": vals["start_m"], "end_m": vals["end_m"], "kmh": vals["kmh"]})
            elif kind == "point":
                d["alignment"].append({k: vals[k] for k in ("chainage_m", "lat_deg", "lon_deg")})
            else:
                raise LineError(f"line CSV row {lineno}: unknown record {kind!r}")
        except KeyError as exc:
            raise LineError(f"line CSV row {lineno}: {kind} needs {exc.args[0]}") from None
    if not d["alignment"]:
        d.pop("alignment")
    return Line.from_dict(d)


def load_line(source) -> Line:
    """Load a line definition.

    Parameters
    ----------
    source : Line, dict, str or path-like
        A :class:`Line` (returned as is), a dict in the JSON format, a JSON string, CSV text, or
        a path to a ``.json`` or ``.csv`` file. The formats are documented in
        ``docs/lines-references-curves.md``.

    Returns
    -------
    Line

    Raises
    ------
    LineError
        For anything that is not a valid line definition.
    """
    if isinstance(source, Line):
        return source
    if isinstance(source, dict):
        return Line.from_dict(source)
    if isinstance(source, bytes):
        source = source.decode("utf-8-sig")
    text: str
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source and not source.lstrip().startswith("{")
                                    and len(source) < 4096 and Path(source).suffix.lower() in (".json", ".csv")):
        p = Path(source)
        if not p.is_file():
            raise LineError(f"line: file not found: {p}")
        text = p.read_text(encoding="utf-8-sig")
    elif isinstance(source, str):
        text = source
    else:
        raise LineError(f"line: cannot load from {type(source).__name__}")
    s = text.lstrip()
    if s.startswith("{"):
        try:
            return Line.from_dict(json.loads(s))
        except json.JSONDecodeError as exc:
            raise LineError(f"line: invalid JSON ({exc.msg} at line {exc.lineno})") from None
    return _line_from_csv(text)



def split_sections(chainage_m, line: Line) -> list[SectionSpan]:
    """Split a run's samples into the line's station-to-station sections.

    Parameters
    ----------
    chainage_m : array_like, shape (n,)
        Chainage per sample (or per profile point), m; NaN = not placed.
    line : Line

    Returns
    -------
    list of SectionSpan
        ``(code, start_m, end_m, mask)`` for every section the run touches, in increasing
        chainage; ``mask`` is a boolean array of shape (n,) (a sample at a station belongs to
        the section that starts there; the last station belongs to the last section).
    """
    c = np.asarray(chainage_m, dtype=float)
    out = []
    secs = line.sections()
    for i, s in enumerate(secs):
        last = i == len(secs) - 1
        m = (c >= s.start_m) & ((c <= s.end_m) if last else (c < s.end_m))
        if m.any():
            out.append(SectionSpan(s.code, s.start_m, s.end_m, m))
    return out
