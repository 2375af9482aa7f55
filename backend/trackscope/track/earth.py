"""The earth: its one radius, standard gravity, great-circle distance, a local east/north plane.

A spherical earth of the IUGG mean radius is accurate enough for everything a line or a run
needs: over a few tens of km the equirectangular plane is good to better than 0.1 m, and the
haversine distance between two GNSS fixes a second apart to well below their noise.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["EARTH_RADIUS_M", "G0_MPS2", "haversine_m", "latlon_to_local", "local_to_latlon"]

#: Standard gravity, m/s^2 (the log's accelerations are in units of it; spec section 1).
G0_MPS2 = 9.80665
#: IUGG mean earth radius R1, m (the one radius used for every lat/lon <-> metre conversion).
EARTH_RADIUS_M = 6_371_008.8


def haversine_m(lat1, lon1, lat2, lon2):
    """Great-circle distance between WGS84 points (spherical earth), m.

    Parameters
    ----------
    lat1, lon1, lat2, lon2 : array_like
        Degrees; broadcast against each other.

    Returns
    -------
    ndarray
        Distance, m.
    """
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp = p2 - p1
    dl = np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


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
