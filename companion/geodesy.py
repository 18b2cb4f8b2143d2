"""Local NED (m) around a geodetic home <-> WGS-84 latitude/longitude, wrapping pymap3d.

The water surface is taken as down = 0 m relative to the home's altitude, so only north
and east travel through these functions. Shared by sim_bridge (telemetry, AIS) and the
companion's link (decoding GLOBAL_POSITION_INT and AIS_VESSEL).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pymap3d


class Home(NamedTuple):
    """Origin of the local NED frame: latitude and longitude in deg, altitude in m (WGS-84)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


# The ArduPilot SITL default home (CMAC, Canberra) used by the fixtures' captures; water at 0 m.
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
    n, e, _ = pymap3d.geodetic2ned(lat_deg, lon_deg, home[2], home[0], home[1], home[2])
    return _out(n), _out(e)


def _out(x):
    a = np.asarray(x, dtype=float)
    return float(a) if a.ndim == 0 else a
