"""Line definitions (stations, design curvature, cant, speed limits) and chainage placement of runs.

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

Placement (:func:`place_run`) first map-matches the GNSS fixes to the line's polyline and fits a
smooth chainage(distance) mapping, then refines it by cross-correlating the curvature measured by
the yaw-rate sensor (yaw rate / speed, in distance) with the design curvature around every
transition curve (dissertation section 5.2.2.2, done automatically instead of by hand).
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
from scipy import signal

from trackscope.track.measures import infer_measure_set, validate_measures_spec

__all__ = [
    "LineError",
    "Station",
    "Curve",
    "Line",
    "Section",
    "SectionSpan",
    "Placement",
    "load_line",
    "place_run",
    "split_sections",
    "lateral_sign",
    "latlon_to_local",
    "local_to_latlon",
]

EARTH_RADIUS_M = 6_371_008.8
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


# ----------------------------------------------------------------------------------------------
# local plane
# ----------------------------------------------------------------------------------------------
def latlon_to_local(lat_deg, lon_deg, lat0_deg: float, lon0_deg: float):
    """Equirectangular projection to a local east/north plane around (lat0, lon0).

    Good to better than 0.1 m over a few tens of km, which is all a line needs.

    Returns
    -------
    east_m, north_m : ndarray
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    east = EARTH_RADIUS_M * math.cos(lat0) * (lon - lon0)
    north = EARTH_RADIUS_M * (lat - lat0)
    return east, north


def local_to_latlon(east_m, north_m, lat0_deg: float, lon0_deg: float):
    """Inverse of :func:`latlon_to_local`. Returns ``(lat_deg, lon_deg)``."""
    lat0 = math.radians(lat0_deg)
    lat = np.degrees(np.asarray(north_m, dtype=float) / EARTH_RADIUS_M) + lat0_deg
    lon = np.degrees(np.asarray(east_m, dtype=float) / (EARTH_RADIUS_M * math.cos(lat0))) + lon0_deg
    return lat, lon


def _integrate_shape(kappa: np.ndarray, step_m: float, heading0_rad: float = 0.0):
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
                ex, no, _ = _integrate_shape(self.curvature_at(cg), cg[1] - cg[0])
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

    def tolerance_table(self):
        """The line's tolerance table as a :class:`trackscope.track.tolerances.ToleranceTable`.

        Returns None when the line has no tolerances. Converted lazily so that a line can be
        loaded without the track layer's table code.
        """
        if not self.tolerances:
            return None
        from trackscope.track import tolerances as tol  # lazy: layer above

        for name in ("from_dict", "from_json", "load"):
            fn = getattr(tol.ToleranceTable, name, None)
            if fn is not None:
                return fn(self.tolerances)
        return tol.ToleranceTable(**self.tolerances)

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


# ----------------------------------------------------------------------------------------------
# placement
# ----------------------------------------------------------------------------------------------
@dataclass
class Placement:
    """Where a run lies on a line.

    Attributes
    ----------
    chainage_m : ndarray, shape (n,)
        Line chainage of the track point below the sensor, per sample (NaN when not placed).
    direction : str
        ``"up"`` (increasing chainage) or ``"down"``.
    offset_m : float
        Chainage at distance 0 (the mapping's constant term), m.
    scale : float
        Mean d(chainage)/d(distance) magnitude (1 + distance scale error).
    residual_m : float
        Alignment residual: RMS disagreement, m, between the curvature-correlation anchors and the
        final mapping (GNSS along-track residual RMS / sqrt(n) when there were no anchors; NaN
        when nothing was matched).
    method : str
        ``"gnss+curvature"``, ``"gnss"``, ``"curvature"`` (stations + curvature, no GNSS),
        ``"stations"`` (from/to stations only) or ``"none"``.
    matched_stations : list of str
        Stations passed by the placed run, in running order.
    warnings : list of str
    details : dict
        Diagnostics: anchors (distance, chainage correction, sigma, residual), GNSS residual RMS,
        number of fixes used, median / max chainage sigma.
    chainage_sigma_m : ndarray, shape (n,) or None
        Standard deviation of ``chainage_m`` from the least-squares fit (its weights: GNSS
        sigma inflated for correlation, anchor sigma from the correlation fit), m.
    """

    chainage_m: np.ndarray
    direction: str
    offset_m: float
    scale: float
    residual_m: float
    method: str
    matched_stations: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)
    chainage_sigma_m: np.ndarray | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (without the per-sample chainage)."""
        return {
            "direction": self.direction,
            "offset_m": float(self.offset_m),
            "scale": float(self.scale),
            "residual_m": None if not math.isfinite(self.residual_m) else float(self.residual_m),
            "method": self.method,
            "matched_stations": list(self.matched_stations),
            "n_anchors": int(self.details.get("n_anchors", 0)),
            "chainage_sigma_median_m": self.details.get("chainage_sigma_median_m"),
            "chainage_sigma_max_m": self.details.get("chainage_sigma_max_m"),
            "warnings": list(self.warnings),
        }


def _project_to_polyline(east, north, poly_e, poly_n, poly_c):
    """Nearest-point chainage and signed cross-track offset of points on a polyline."""
    from scipy.spatial import cKDTree

    pts = np.column_stack([poly_e, poly_n])
    tree = cKDTree(pts)
    _, idx = tree.query(np.column_stack([east, north]))
    out_c = np.empty(len(east))
    out_x = np.empty(len(east))
    k = len(poly_c)
    for j, i in enumerate(idx):
        best = (math.inf, 0.0, 0.0)
        for a in (i - 1, i):
            if a < 0 or a + 1 >= k:
                continue
            ax, ay = pts[a]
            bx, by = pts[a + 1]
            dx, dy = bx - ax, by - ay
            L2 = dx * dx + dy * dy
            u = 0.0 if L2 == 0 else ((east[j] - ax) * dx + (north[j] - ay) * dy) / L2
            u = min(1.0, max(0.0, u))
            px, py = ax + u * dx, ay + u * dy
            dist = math.hypot(east[j] - px, north[j] - py)
            if dist < best[0]:
                # cross-track + = right of the up direction
                cross = ((east[j] - ax) * dy - (north[j] - ay) * dx) / math.sqrt(L2) if L2 > 0 else 0.0
                best = (dist, poly_c[a] + u * (poly_c[a + 1] - poly_c[a]), cross)
        out_c[j], out_x[j] = best[1], best[2]
    return out_c, out_x


def _hat_basis(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Linear B-spline (hat) basis matrix, shape (len(x), len(knots))."""
    B = np.zeros((len(x), len(knots)))
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    u = (x - knots[j]) / (knots[j + 1] - knots[j])
    u = np.clip(u, 0.0, 1.0)
    rows = np.arange(len(x))
    B[rows, j] = 1.0 - u
    B[rows, j + 1] = u
    return B


def _fit_mapping(knots, d_obs, c_obs, w_obs, smooth_sigma_m, prior=None, return_cov=False):
    """Weighted LS of chainage(distance) on a hat basis with a second-difference penalty.

    ``smooth_sigma_m`` is a scalar or one value per interior knot (shape (nk - 2,)).
    """
    B = _hat_basis(d_obs, knots)
    A = [B * np.sqrt(w_obs)[:, None]]
    y = [c_obs * np.sqrt(w_obs)]
    nk = len(knots)
    if nk >= 3:
        D = np.zeros((nk - 2, nk))
        for i in range(nk - 2):
            h1, h2 = knots[i + 1] - knots[i], knots[i + 2] - knots[i + 1]
            # second difference scaled to a slope change (chainage/distance), per knot spacing
            D[i, i], D[i, i + 1], D[i, i + 2] = 1 / h1, -(1 / h1 + 1 / h2), 1 / h2
        h = float(np.median(np.diff(knots)))
        A.append(D * h / np.broadcast_to(np.asarray(smooth_sigma_m, dtype=float), (nk - 2,))[:, None])
        y.append(np.zeros(nk - 2))
    if prior is not None:  # weak prior: chainage = c0 + slope * distance
        c0, slope, sigma = prior
        A.append(np.eye(nk) / sigma)
        y.append((c0 + slope * knots) / sigma)
    Am = np.vstack(A)
    ym = np.concatenate(y)
    # normal equations: small (knots x knots) and well conditioned thanks to the prior / penalty
    N = Am.T @ Am
    coef = np.linalg.solve(N + 1e-12 * np.eye(nk), Am.T @ ym)
    if return_cov:
        return coef, np.linalg.inv(N + 1e-12 * np.eye(nk))
    return coef


def _mapping_sigma(x, knots, cov):
    """Standard deviation of the hat-basis mapping at x from the knot covariance."""
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    u = np.clip((x - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    var = (1 - u) ** 2 * cov[j, j] + u**2 * cov[j + 1, j + 1] + 2 * u * (1 - u) * cov[j, j + 1]
    return np.sqrt(np.maximum(var, 0.0))


def _lowpass_distance(x: np.ndarray, step_m: float, cutoff_wavelength_m: float) -> np.ndarray:
    b, a = signal.butter(2, (1.0 / cutoff_wavelength_m) / (0.5 / step_m))
    return signal.filtfilt(b, a, x)


def _measured_curvature(t_s, distance_m, yaw_rate_rps, speed_mps, grid_d, v_min_mps):
    """Curvature (+ = right turn) vs travelled distance from the yaw rate.

    The heading is integrated in time only while moving faster than ``v_min_mps`` (so a gyro
    bias during stops does not create heading steps), sampled on the distance grid and
    differentiated there: no division by a small speed.
    """
    moving = np.asarray(speed_mps) > v_min_mps
    r = np.where(moving, yaw_rate_rps, 0.0)
    # remove a constant gyro bias estimated while standing still, when there are stops
    still = np.asarray(speed_mps) < 0.2
    if still.sum() > 200:
        r = np.where(moving, yaw_rate_rps - np.median(yaw_rate_rps[still]), 0.0)
    # trapezoidal integration: a rectangle rule would shift the heading by half a sample
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t_s))])
    d_u, iu = np.unique(distance_m, return_index=True)
    h_grid = np.interp(grid_d, d_u, heading[iu])
    return np.gradient(h_grid, grid_d)


def _body_average_kernel(step_m: float, half_base_m: float):
    n = int(round(half_base_m / step_m))
    if n <= 0:
        return None
    return np.ones(2 * n + 1) / (2 * n + 1)


def place_run(
    t_s,
    distance_m,
    lat_deg,
    lon_deg,
    yaw_rate_rps,
    speed_mps,
    line: Line,
    direction: str | None = None,
    from_station: str | None = None,
    to_station: str | None = None,
    reference_curvature=None,
    *,
    sensor_x_m: float = 0.0,
    half_base_m: float = 0.0,
    gnss_sigma_m: float = 4.0,
    gnss_correlation_s: float = 30.0,
    max_cross_track_m: float = 60.0,
    search_m: float = 40.0,
    curvature_lowpass_m: float = 80.0,
    distance_sigma_m=None,
    scale_drift: float = 0.0003,
) -> Placement:
    """Place a run on the line's chainage.

    1. GNSS fixes are projected onto the line's polyline (nearest point, cross-track offset
       checked); a robust straight-line fit of chainage against travelled distance gives the
       direction, offset and scale.
    2. The curvature measured by the yaw-rate sensor (heading integrated in time, differentiated
       in distance) is low-passed (40 m) together with the design (or reference) curvature, which
       is first averaged over the car body's bogie base and moved to the body centre; around each
       transition curve the lag that maximises their normalised cross-correlation is found
       (±``search_m``, sub-sample by parabolic interpolation). Each lag is an *anchor*.
    3. Chainage(distance) is a piecewise-linear function (knots every 100 m of distance) fitted by
       weighted least squares to the GNSS chainages (σ = ``gnss_sigma_m``, outliers rejected) and
       the anchors (σ from the correlation fit), with a penalty on changes of the scale.

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Sample times, s.
    distance_m : array_like, shape (n,)
        Distance travelled by the sensor since the first sample, m (non-decreasing).
    lat_deg, lon_deg : array_like, shape (n,)
        GNSS fixes on the rows where one arrived, NaN elsewhere (or None when there is no GNSS).
    yaw_rate_rps : array_like, shape (n,)
        Car-body yaw rate, rad/s, nose-right positive (vehicle frame, ``-gyro_z``).
    speed_mps : array_like, shape (n,)
        Speed, m/s.
    line : Line
    direction : {"up", "down"} or None
        Running direction; None = decide from GNSS (or from the stations).
    from_station, to_station : str, optional
        Codes of the stations the run starts / ends at (used without GNSS, and to check).
    reference_curvature : tuple (chainage_m, curvature_1pm), optional
        Measured curvature of the line (e.g. from a recording car) used instead of the design.
    sensor_x_m : float
        Sensor position forward of the car-body centre, m: the body's yaw follows the track
        ``sensor_x_m`` behind the sensor.
    half_base_m : float
        Half the car body's bogie-centre distance, m (body yaw ≈ track heading averaged over it).
    distance_sigma_m : array_like, shape (n,), optional
        Standard deviation of ``distance_m`` per sample, m (``Piece.distance_sigma_m``): where it
        grows (GNSS outages, stops) the mapping may bend more.
    scale_drift : float
        Expected change of the distance scale per knot (100 m) of distance, –.
    curvature_lowpass_m : float
        Low-pass cut-off wavelength applied to measured and design curvature alike, m.
    gnss_sigma_m, max_cross_track_m, search_m : float
        GNSS along-track noise, m; fixes further than this from the line are ignored, m; lag
        search range of the curvature correlation, m.

    Returns
    -------
    Placement
    """
    t = np.asarray(t_s, dtype=float)
    d = np.asarray(distance_m, dtype=float)
    n = len(t)
    yaw = np.asarray(yaw_rate_rps, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    if not (len(d) == len(yaw) == len(v) == n):
        raise ValueError("place_run: t_s, distance_m, yaw_rate_rps and speed_mps must have the same length")
    warnings: list[str] = []
    details: dict[str, Any] = {}
    if direction is not None and direction not in ("up", "down"):
        raise ValueError(f"place_run: direction must be 'up', 'down' or None, not {direction!r}")

    # ---- 1. GNSS map-matching ----------------------------------------------------------------
    d_fix = c_fix = np.empty(0)
    if lat_deg is not None and lon_deg is not None and (line.alignment is not None or line._stations_have_positions()):
        la = np.asarray(lat_deg, dtype=float)
        lo = np.asarray(lon_deg, dtype=float)
        ok = np.isfinite(la) & np.isfinite(lo)
        if ok.sum() > 2 * (t[-1] - t[0]) + 10:
            # positions interpolated to every sample (as prepare_run gives them): use 2 per second
            keep_every = max(1, int(round(ok.sum() / max(2 * (t[-1] - t[0]), 1.0))))
            sel = np.flatnonzero(ok)[::keep_every]
            ok = np.zeros(n, dtype=bool)
            ok[sel] = True
        if ok.any():
            poly = line.polyline()
            e, nn = latlon_to_local(la[ok], lo[ok], poly["lat0_deg"], poly["lon0_deg"])
            c_p, x_p = _project_to_polyline(e, nn, poly["east_m"], poly["north_m"], poly["chainage_m"])
            near = np.abs(x_p) <= max_cross_track_m
            inner = (c_p > poly["chainage_m"][0] + 1.0) & (c_p < poly["chainage_m"][-1] - 1.0)  # not beyond the extensions
            keep = near & inner
            if (~near).sum() > 0.2 * len(near):
                warnings.append(f"{int((~near).sum())} GNSS fixes lie more than {max_cross_track_m:.0f} m from the line")
            d_fix, c_fix = d[ok][keep], c_p[keep]
            details["n_fixes"] = int(keep.sum())
    have_gnss = len(d_fix) >= 5
    if have_gnss:
        # GNSS errors are correlated over tens of seconds: inflate the per-fix sigma accordingly
        fix_rate_hz = len(d_fix) / max(float(t[-1] - t[0]), 1.0)
        gnss_sigma_m = gnss_sigma_m * math.sqrt(max(1.0, gnss_correlation_s * fix_rate_hz))

    sign = None
    offset = None
    if have_gnss:
        A = np.column_stack([np.ones_like(d_fix), d_fix])
        w = np.ones_like(d_fix)
        for _ in range(8):  # IRLS with Huber weights, then hard rejection
            gcoef, *_ = np.linalg.lstsq(A * w[:, None], c_fix * w, rcond=None)
            res = c_fix - A @ gcoef
            s = 1.4826 * np.median(np.abs(res)) + 1e-3
            w = np.sqrt(np.minimum(1.0, 1.5 * s / np.maximum(np.abs(res), 1e-9)))
        inl = np.abs(res) < max(4 * s, 10.0)
        d_fix, c_fix = d_fix[inl], c_fix[inl]
        if (~inl).sum():
            details["n_fix_outliers"] = int((~inl).sum())
        gnss_dir = "up" if gcoef[1] > 0 else "down"
        if d.max() - d.min() < 50:
            have_gnss = False
            warnings.append("run too short to place from GNSS")
        elif direction is None:
            direction = gnss_dir
        elif direction != gnss_dir:
            warnings.append(f"metadata direction {direction!r} contradicts GNSS ({gnss_dir!r}); GNSS used")
            direction = gnss_dir
        if have_gnss:
            offset, gnss_slope = float(gcoef[0]), float(gcoef[1])
            if abs(abs(gnss_slope) - 1) > 0.05:
                warnings.append(f"distance scale {abs(gnss_slope):.3f} from GNSS is far from 1")
    if direction is None:
        if from_station and to_station:
            direction = "up" if line.station(to_station).chainage_m > line.station(from_station).chainage_m else "down"
        else:
            return Placement(np.full(n, np.nan), "up", float("nan"), float("nan"), float("nan"), "none",
                             [], warnings + ["no GNSS and no stations: run not placed on the line"], details)
    sign = 1.0 if direction == "up" else -1.0
    method = "gnss" if have_gnss else "stations"
    if offset is None:
        if not (from_station or to_station):
            return Placement(np.full(n, np.nan), direction, float("nan"), float("nan"), float("nan"), "none",
                             [], warnings + ["no usable GNSS fixes and no from_station: run not placed"], details)
    scale0 = 1.0
    if not have_gnss and from_station and to_station:
        span = abs(line.station(to_station).chainage_m - line.station(from_station).chainage_m)
        if d[-1] - d[0] > 0:
            scale0 = span / (d[-1] - d[0])
            if abs(scale0 - 1) > 0.05:
                warnings.append(f"run distance {d[-1] - d[0]:.0f} m differs from {from_station}-{to_station} ({span:.0f} m)")
                scale0 = 1.0

    d_lo, d_hi = float(d.min()), float(d.max())
    if not have_gnss:
        # offset = chainage at distance 0, from the station the run starts (or ends) at
        offset = (line.station(from_station).chainage_m - sign * scale0 * d[0]) if from_station else (
            line.station(to_station).chainage_m - sign * scale0 * d[-1])
    knot_step = 100.0
    nk = max(2, int(math.ceil((d_hi - d_lo) / knot_step)) + 1)
    knots = np.linspace(d_lo, d_hi if d_hi > d_lo else d_lo + 1.0, nk)
    # the distance scale may change slowly along the run (speed-sensor errors) ...
    smooth_sigma_m = np.full(max(nk - 2, 0), scale_drift * knot_step)
    if distance_sigma_m is not None and nk >= 3:
        # ... and the distance error grows faster where the distance measurement was poor (GNSS
        # outages, stops): the growth of its variance over each knot interval loosens the penalty
        ds = np.asarray(distance_sigma_m, dtype=float)
        du, iu = np.unique(d, return_index=True)
        var_k = np.interp(knots, du, np.nan_to_num(ds[iu]) ** 2)
        dvar = np.maximum(np.diff(var_k), 0.0)  # per interval, m^2
        # the ordinary growth is what scale_drift models; only the excess marks poor stretches
        q = np.maximum(dvar - 4.0 * np.median(dvar), 0.0)
        smooth_sigma_m = np.sqrt(smooth_sigma_m**2 + q[:-1] + q[1:])
    prior_sigma_m = 50.0 if have_gnss else 20.0
    if have_gnss:
        coef0 = _fit_mapping(knots, d_fix, c_fix, np.full(len(d_fix), 1.0 / gnss_sigma_m**2),
                             smooth_sigma_m, prior=(offset, gnss_slope, prior_sigma_m))
    else:
        coef0 = offset + sign * scale0 * knots

    # ---- 2. curvature anchors ------------------------------------------------------------------
    step = 0.5
    grid_d = np.arange(d_lo, d_hi + step / 2, step)
    anchors: list[tuple[float, float, float]] = []
    if len(grid_d) > 400 and (line.curves or reference_curvature is not None):
        k_meas = _measured_curvature(t, d, yaw, v, grid_d, v_min_mps=2.0)
        k_meas_f = _lowpass_distance(k_meas, step, curvature_lowpass_m)
        c_init = np.interp(grid_d, knots, coef0)
        # design curvature as the body's yaw sees it, in the running frame, on a chainage grid
        c_lo, c_hi = float(min(c_init.min(), c_init.max())) - 2 * search_m - 100, float(max(c_init.min(), c_init.max())) + 2 * search_m + 100
        cg = np.arange(c_lo, c_hi + step / 2, step)
        if reference_curvature is not None:
            rc, rk = (np.asarray(a, dtype=float) for a in reference_curvature)
            k_des = np.interp(cg, rc, rk, left=0.0, right=0.0)
        else:
            k_des = line.curvature_at(cg)
        ker = _body_average_kernel(step, half_base_m)
        if ker is not None:
            k_des = np.convolve(k_des, ker, mode="same")
        # sensor at chainage c: body centre at c - sign * x_m  => body-seen curvature at sensor c
        k_des = np.interp(cg - sign * sensor_x_m, cg, k_des) * sign
        k_des_f = _lowpass_distance(k_des, step, curvature_lowpass_m)
        # transitions (and abrupt curve ends) are the features
        feats = []
        if reference_curvature is None:
            for cv in line.curves:
                feats.append((cv.start_m, cv.start_m + cv.transition_in_m))
                feats.append((cv.end_m - cv.transition_out_m, cv.end_m))
        else:
            g = np.abs(np.gradient(_lowpass_distance(np.interp(cg, rc, rk, left=0, right=0), step, curvature_lowpass_m), step))
            thr = 0.3 * g.max() if g.max() > 0 else np.inf
            on = g > thr
            edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                feats.append((cg[a], cg[min(b, len(cg) - 1)]))
        c_run_lo, c_run_hi = min(c_init[0], c_init[-1]), max(c_init[0], c_init[-1])
        margin = 80.0
        nlag = int(round(search_m / step))
        corr_all = []
        for fa, fb in feats:
            wa, wb = fa - margin, fb + margin
            if wa < c_run_lo + search_m or wb > c_run_hi - search_m:
                continue
            # measured curvature resampled onto chainage via the initial mapping
            order = np.argsort(c_init)
            cw = np.arange(wa, wb, step)
            km = np.interp(cw, c_init[order], k_meas_f[order])
            if not np.isfinite(km).all() or np.std(km) == 0:
                continue
            km0 = km - km.mean()
            best = []
            for lag in range(-nlag, nlag + 1):
                kd = np.interp(cw + lag * step, cg, k_des_f)
                kd0 = kd - kd.mean()
                den = math.sqrt(float(np.dot(km0, km0) * np.dot(kd0, kd0)))
                best.append(float(np.dot(km0, kd0) / den) if den > 0 else 0.0)
            best = np.asarray(best)
            i = int(np.argmax(best))
            if i == 0 or i == len(best) - 1 or best[i] < 0.8:
                continue
            y0, y1, y2 = best[i - 1], best[i], best[i + 1]
            denom = y0 - 2 * y1 + y2
            frac = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
            tau = (i - nlag + frac) * step  # true chainage = initial chainage + tau
            # anchor uncertainty: residual noise / slope energy of the design curvature
            kd = np.interp(cw + tau, cg, k_des_f)
            gain = float(np.dot(km0, kd - kd.mean()) / max(np.dot(kd - kd.mean(), kd - kd.mean()), 1e-30))
            resid = km0 - gain * (kd - kd.mean())
            slope = np.gradient(kd, step)
            # LS shift variance sigma_n^2 / sum(slope^2), inflated by the noise's correlation length
            # (about the low-pass wavelength, in grid steps; calibrated on simulated runs)
            corr_steps = max(1.0, 1.0 * curvature_lowpass_m / step)
            sig = math.sqrt(float(np.mean(resid**2)) * corr_steps / max(float(np.sum(slope**2 * gain**2)), 1e-30))
            sig = max(sig, 0.05)
            cmid = 0.5 * (fa + fb)
            dmid = float(np.interp(cmid, c_init[order], grid_d[order]))
            anchors.append((dmid, tau, sig))
            corr_all.append(best[i])
        details["n_anchors"] = len(anchors)
        if anchors:
            details["curvature_correlation"] = float(np.mean(corr_all))

    # ---- 3. final mapping ------------------------------------------------------------------------
    if anchors:
        ad = np.array([a[0] for a in anchors])
        ac = np.interp(ad, knots, coef0) + np.array([a[1] for a in anchors])
        aw = 1.0 / np.array([a[2] for a in anchors]) ** 2
        if have_gnss:
            dd, cc = np.concatenate([d_fix, ad]), np.concatenate([c_fix, ac])
            ww = np.concatenate([np.full(len(d_fix), 1.0 / gnss_sigma_m**2), aw])
        else:
            dd, cc, ww = ad, ac, aw
        coef, cov = _fit_mapping(knots, dd, cc, ww, smooth_sigma_m,
                                 prior=(offset, gnss_slope if have_gnss else sign * scale0, prior_sigma_m),
                                 return_cov=True)
        res = ac - np.interp(ad, knots, coef)
        residual = float(np.sqrt(np.mean(res**2))) if len(res) > 1 else float(anchors[0][2])
        details["anchors"] = [
            {"distance_m": float(a[0]), "correction_m": float(a[1]), "sigma_m": float(a[2]), "residual_m": float(r)}
            for a, r in zip(anchors, res)
        ]
        method = "gnss+curvature" if have_gnss else "curvature"
    else:
        coef = coef0
        cov = None
        if have_gnss:
            _, cov = _fit_mapping(knots, d_fix, c_fix, np.full(len(d_fix), 1.0 / gnss_sigma_m**2),
                                  smooth_sigma_m, prior=(offset, gnss_slope, prior_sigma_m), return_cov=True)
            res = c_fix - np.interp(d_fix, knots, coef)
            residual = float(np.sqrt(np.mean(res**2)) / math.sqrt(max(len(res) / 12.0, 1.0)))
            details["gnss_residual_rms_m"] = float(np.sqrt(np.mean(res**2)))
            warnings.append("no curvature features matched: placement from GNSS only (a few metres)")
        else:
            residual = float("nan")
            warnings.append("placement from the station and the travelled distance only")
    if have_gnss:
        res_g = c_fix - np.interp(d_fix, knots, coef)
        details["gnss_residual_rms_m"] = float(np.sqrt(np.mean(res_g**2)))
    chain = np.interp(d, knots, coef)
    sigma = _mapping_sigma(d, knots, cov) if cov is not None else np.full(n, np.nan)
    if np.isfinite(sigma).any():
        details["chainage_sigma_median_m"] = float(np.nanmedian(sigma))
        details["chainage_sigma_max_m"] = float(np.nanmax(sigma))
    slope = np.diff(coef) / np.diff(knots)
    scale = float(np.mean(np.abs(slope)))
    off = float(np.interp(0.0, knots, coef)) if d_lo <= 0 <= d_hi else float(coef[0])
    c_lo_run, c_hi_run = float(chain.min()), float(chain.max())
    passed = [s for s in line.stations if c_lo_run - 50 <= s.chainage_m <= c_hi_run + 50]
    if direction == "down":
        passed = passed[::-1]
    if c_lo_run < line.start_m - 100 or c_hi_run > line.end_m + 100:
        warnings.append("part of the run lies beyond the line's end stations")
    return Placement(
        chainage_m=chain,
        direction=direction,
        offset_m=off,
        scale=scale,
        residual_m=residual,
        method=method,
        matched_stations=[s.code for s in passed],
        warnings=warnings,
        details=details,
        chainage_sigma_m=sigma,
    )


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
