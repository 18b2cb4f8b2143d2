"""tools.sitl --ardupilot's companion settings and figures, checked without the firmware."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import companion.link  # noqa: F401  (MAVLINK20 before pymavlink)

from companion import geodesy
from companion.link import decode
from companion.settings import load_settings
from companion.tracking import Tracker
from tools.sitl import ARDUPILOT_CONFIG, lag_figures

F32_E7_PER_NMEA = float(np.float32(1.0) / np.float32(600000.0) * np.float32(1e7))   # AP_AIS's factor, by hand


def ap_ais_vessel(north_m: float, east_m: float) -> SimpleNamespace:
    """The AIS_VESSEL real ArduRover sends for sim_bridge's NMEA of a motionless 4 m hull (r = 2) at (north, east)
    of the SITL home: NMEA 1/10000 min, times AP_AIS's single-precision factor, truncated."""
    lat, lon = geodesy.ned_to_geodetic(north_m, east_m, geodesy.DEFAULT_HOME)
    e7 = [math.trunc(round(x * 600000.0) * F32_E7_PER_NMEA) for x in (lat, lon)]
    return SimpleNamespace(MMSI=755887784, lat=e7[0], lon=e7[1], COG=0, heading=0, velocity=0,
                           flags=decode.AIS_FLAGS_POSITION_ACCURACY | decode.AIS_FLAGS_VALID_COG   # NMEA accuracy 1
                           | decode.AIS_FLAGS_VALID_VELOCITY | decode.AIS_FLAGS_VALID_DIMENSIONS, dimension_bow=2, dimension_stern=2,
                           dimension_port=2, dimension_starboard=2, tslc=0)


def test_that_a_usv_heard_through_ap_ais_is_where_it_is_with_its_own_disc():
    """Paper Case 1's static craft3 (disc 3.5 m) at (15, 11): the companion of an ArduPilot run has it within
    0.15 m, its disc R + 2 sigma with sigma 0.3 m on the report and, 2 s later when the next is due, sigma^2 =
    0.3^2 + (0.2 m/s SOG sigma * 2 s)^2 + q 2^3 / 3. With the defaults it was 0.55 m off (AP_AIS's scale) and
    9.5 m wide (sigma 3 m): "emergency at -2.6 m" at 11.6 m true range."""
    settings = load_settings(ARDUPILOT_CONFIG)
    home = geodesy.DEFAULT_HOME
    c = decode.decode_ais_vessel(ap_ais_vessel(15.0, 11.0), settings.link)
    rep = decode.ais_report(c, lambda la, lo: geodesy.geodetic_to_ned(la, lo, home), 10.0, settings.link)
    tracker = Tracker(settings.tracking)
    tracker.update(rep)
    for dt, sigma in ((0.0, 0.3), (2.0, math.sqrt(0.3**2 + (0.2 * 2.0) ** 2 + 0.005 * 2.0**3 / 3.0))):
        (ob,) = tracker.obstacles_at(10.0 + dt)
        assert math.hypot(ob.pos_ned_m[0] - 15.0, ob.pos_ned_m[1] - 11.0) < 0.15
        assert ob.disc_radius_m == pytest.approx(3.5 + 2.0 * sigma)


def test_that_the_default_settings_would_draw_that_disc_6_m_too_wide():
    """The same report with config/companion.toml: what the ArduPilot runs had before (the reason for the file)."""
    settings = load_settings()
    c = decode.decode_ais_vessel(ap_ais_vessel(15.0, 11.0), settings.link)
    rep = decode.ais_report(c, lambda la, lo: geodesy.geodetic_to_ned(la, lo, geodesy.DEFAULT_HOME), 10.0,
                            settings.link)
    tracker = Tracker(settings.tracking)
    tracker.update(rep)
    (ob,) = tracker.obstacles_at(10.0)
    assert ob.disc_radius_m == pytest.approx(3.5 + 2 * 3.0)


def test_that_lag_figures_are_order_statistics_of_the_samples():
    lags = [0.1] * 98 + [0.6, 2.0]
    f = lag_figures(lags)
    assert f["n"] == 100 and f["median_s"] == pytest.approx(0.1) and f["max_s"] == 2.0
    assert f["p99_s"] == pytest.approx(0.6 + 0.01 * (2.0 - 0.6))      # numpy's linear interpolation at 99 %
    assert lag_figures([]) is None
