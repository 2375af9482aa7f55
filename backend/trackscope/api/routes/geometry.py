"""A line's centreline for the map page (``/api/v1/lines/{code}/geometry``), drawn from the line's own
definition: no tile server is needed (an optional tile URL is passed on when configured)."""

from __future__ import annotations

import math
from urllib.parse import urlsplit

import numpy as np
from fastapi import APIRouter, Query

from trackscope.api import views
from trackscope.api.deps import DbSession, ViewerKey
from trackscope.api.report_schemas import LineGeometry
from trackscope.api.schemas import ERRORS, err
from trackscope.config import get_settings
from trackscope.db import arrays, repo
from trackscope.track.line import Line, LineError

router = APIRouter(tags=["map"], responses=ERRORS)


def tile_origins(tile_url: str | None) -> list[str]:
    """CSP ``img-src`` sources for a ``{z}/{x}/{y}`` tile URL template: its ``scheme://host[:port]`` ({s}
    sub-domains as a wildcard), or none."""
    if not tile_url:
        return []
    parts = urlsplit(tile_url.replace("{s}", "a"))
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return []
    host = parts.hostname if "{s}" not in tile_url else "*." + parts.hostname.split(".", 1)[-1]
    return [f"{parts.scheme}://{host}{f':{parts.port}' if parts.port else ''}"]


def schematic(line: Line, chainage_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A plan of the line without coordinates: its design curvature integrated from the first station, starting
    eastwards (right curves turn clockwise), m.

    Parameters
    ----------
    line : Line
    chainage_m : ndarray, shape (k,)
        Increasing chainage, m.

    Returns
    -------
    (x_m, y_m) : ndarrays, shape (k,)
        East and north of the start, m.
    """
    kappa = np.asarray(line.curvature_at(chainage_m), dtype=float)
    ds = np.diff(chainage_m, prepend=chainage_m[0])
    heading = math.pi / 2 + np.cumsum(kappa * ds)  # clockwise from north; east at the start
    x = np.cumsum(np.sin(heading) * ds)
    y = np.cumsum(np.cos(heading) * ds)
    return x, y


@router.get("/lines/{code}/geometry", response_model=LineGeometry, responses={404: err("unknown line")})
def line_geometry(code: str, p: ViewerKey, db: DbSession, max_points: int = Query(2000, ge=10, le=50000)):
    """The line's centreline as chainage + lat/lon (and local x/y in m) from its alignment polyline, else from
    its stations' positions joined by the design curvature, else a schematic from the curves alone; the
    stations on it; the configured tile URL (``TRACKSCOPE_MAP_TILE_URL``) if any."""
    row = views.get_line(db, code)
    line = repo.line_object(row)
    step_m = max(2.0, float(line.length_m) / max_points)
    ch = np.arange(line.start_m, line.end_m + step_m / 2, step_m)
    ch[-1] = min(ch[-1], line.end_m)
    lat = lon = None
    try:
        poly = line.polyline()
        source = "alignment" if line.alignment is not None else "stations"
        x = np.interp(ch, poly["chainage_m"], poly["east_m"])
        y = np.interp(ch, poly["chainage_m"], poly["north_m"])
        lat = np.interp(ch, poly["chainage_m"], poly["lat_deg"])
        lon = np.interp(ch, poly["chainage_m"], poly["lon_deg"])
    except LineError:  # stations without positions and no alignment
        source = "schematic"
        x, y = schematic(line, ch)
    st_ch = np.array([s.chainage_m for s in line.stations], dtype=float)
    sx, sy = np.interp(st_ch, ch, x), np.interp(st_ch, ch, y)
    slat = np.interp(st_ch, ch, lat) if lat is not None else None
    slon = np.interp(st_ch, ch, lon) if lon is not None else None
    s = get_settings()
    return {
        "line": row.code, "name": row.name, "source": source, "georeferenced": lat is not None, "step_m": step_m,
        "chainage_m": arrays.to_json_list(ch, 2), "lat_deg": arrays.to_json_list(lat, 7) if lat is not None else None,
        "lon_deg": arrays.to_json_list(lon, 7) if lon is not None else None,
        "x_m": arrays.to_json_list(x, 2), "y_m": arrays.to_json_list(y, 2),
        "stations": [{"code": st.code, "name": st.name, "chainage_m": st.chainage_m,
                      "lat_deg": float(slat[i]) if slat is not None else None,
                      "lon_deg": float(slon[i]) if slon is not None else None,
                      "x_m": float(sx[i]), "y_m": float(sy[i])} for i, st in enumerate(line.stations)],
        "tile_url": s.map_tile_url or None, "tile_attribution": s.map_tile_attribution or "",
    }
