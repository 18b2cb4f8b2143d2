"""Local NED (m) around a geodetic home <-> WGS-84 latitude/longitude, wrapping pymap3d.

The water surface is taken as down = 0 m relative to the home's altitude, so only north
and east travel through these functions. Shared by sim_bridge (telemetry, AIS) and the
companion's link (decoding GLOBAL_POSITION_INT and AIS_VESSEL).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import pymap3d


class Home(NamedTuple):
    """Origin of the local NED frame: latitude and longitude in deg, altitude in m (WGS-84)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


# The home of the fixtures' captures (SITL run with --home -35.2950,149.1250, near Canberra; not SITL's
# default CMAC at -35.363261, 149.165230); water at 0 m.
DEFAULT_HOME = Home(-35.2950, 149.1250, 0.0)


def ned_to_geodetic(north_m, east_m, home: Home = DEFAULT_HOME):
    """(lat_deg, lon_deg) of the point ``north_m``, ``east_m`` from ``home`` on the surface.

    Scalars give floats; arrays of one shape give arrays of that shape (one pymap3d call
    for many points costs about the same as for one, ~0.1 ms).
    """
    lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, home[0], home[1], home[2])
    return _out(lat), _out(lon)


def geodetic_to_ned(lat_deg, lon_deg, home: Home = DEFAULT_HOME):
    """(north_m, east_m) of ``lat_deg``, ``lon_deg`` (at the home's altitude) from ``home``; scalars or arrays."""
    if isinstance(lat_deg, float) and isinstance(lon_deg, float):
        return _geodetic_to_ned_scalar(lat_deg, lon_deg, home)
    n, e, _ = pymap3d.geodetic2ned(lat_deg, lon_deg, home[2], home[0], home[1], home[2])
    return _out(n), _out(e)


@functools.lru_cache(maxsize=16)
def _home_terms(home: Home) -> tuple:
    """What pymap3d.geodetic2ned computes from the home alone on every call (WGS-84)."""
    ell = pymap3d.Ellipsoid.from_name("wgs84")
    a, b = ell.semimajor_axis, ell.semiminor_axis
    x0, y0, z0 = pymap3d.geodetic2ecef(home[0], home[1], home[2])
    lat0, lon0 = np.radians(home[0]), np.radians(home[1])
    return a, b, a**2, (b / a) ** 2, x0, y0, z0, np.sin(lat0), np.cos(lat0), np.sin(lon0), np.cos(lon0)


def _geodetic_to_ned_scalar(lat_deg: float, lon_deg: float, home: Home) -> tuple[float, float]:
    """pymap3d.geodetic2ned for one point, its own operations in its own order (the same numbers to the bit,
    test_geodesy checks it) with the home's terms computed once: the companion converts own ship's fix and
    each AIS report every cycle (~15 us a call through pymap3d, most of it on the home)."""
    a, b, a2, ratio2, x0, y0, z0, slat0, clat0, slon0, clon0 = _home_terms(home)
    alt = home[2]
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    clat, slat = np.cos(lat), np.sin(lat)
    n = a2 / np.hypot(a * clat, b * slat)
    u = (n + alt) * clat * np.cos(lon) - x0
    v = (n + alt) * clat * np.sin(lon) - y0
    w = (n * ratio2 + alt) * slat - z0
    t = clon0 * u + slon0 * v
    return float(-slat0 * t + clat0 * w), float(-slon0 * u + clon0 * v)


def _out(x):
    a = np.asarray(x, dtype=float)
    return float(a) if a.ndim == 0 else a
