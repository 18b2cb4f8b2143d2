"""Local NED <-> WGS-84 around a home, checked against the ellipsoid's radii of curvature."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.geodesy import DEFAULT_HOME, Home, geodetic_to_ned, ned_to_geodetic

A_M = 6378137.0  # WGS-84
E2 = 6.69437999014e-3


def radii_m(lat_deg: float) -> tuple[float, float]:
    """Meridian radius M and prime-vertical radius N at ``lat_deg`` (textbook formulas)."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    return A_M * (1 - E2) / (1 - E2 * s2) ** 1.5, A_M / math.sqrt(1 - E2 * s2)


def test_small_offsets_scale_by_the_ellipsoids_radii_of_curvature():
    m, n = radii_m(DEFAULT_HOME.lat_deg)
    lat, lon = ned_to_geodetic(10.0, -20.0)
    assert lat - DEFAULT_HOME.lat_deg == pytest.approx(math.degrees(10.0 / m), rel=1e-5)
    assert lon - DEFAULT_HOME.lon_deg == pytest.approx(math.degrees(-20.0 / (n * math.cos(math.radians(lat)))),
                                                       rel=1e-5)


def test_geodetic_to_ned_inverts_ned_to_geodetic_to_millimetres_over_kilometres():
    home = Home(51.5, -0.12, 30.0)
    for north, east in [(0.0, 0.0), (1234.5, -987.6), (-3000.0, 4000.0)]:
        assert geodetic_to_ned(*ned_to_geodetic(north, east, home), home) == pytest.approx((north, east), abs=2e-3)  # surface vs tangent plane


def test_arrays_give_arrays_of_the_same_shape_and_values_as_scalars():
    north, east = np.array([0.0, 5.0, -7.0]), np.array([1.0, 2.0, 3.0])
    lat, lon = ned_to_geodetic(north, east)
    assert lat.shape == lon.shape == (3,)
    for i in range(3):
        assert (lat[i], lon[i]) == pytest.approx(ned_to_geodetic(float(north[i]), float(east[i])), abs=1e-12)
    assert isinstance(ned_to_geodetic(1.0, 2.0)[0], float)


def test_that_geodetic_to_ned_of_arrays_is_the_scalar_answer_point_by_point():
    """The array path (fence rings, chart polygons) against the scalar one, itself pymap3d's to the bit, and
    against the round trip from known offsets; away from the default home, with an altitude."""
    home = Home(59.9, 10.7, 12.5)
    north, east = np.array([0.0, 250.0, -1200.0, 40.0]), np.array([0.0, -80.0, 900.0, 3000.0])
    lat, lon = ned_to_geodetic(north, east, home)
    n, e = geodetic_to_ned(lat, lon, home)
    assert n.shape == e.shape == (4,)
    for i in range(4):
        assert (n[i], e[i]) == pytest.approx(geodetic_to_ned(float(lat[i]), float(lon[i]), home), abs=1e-9)
    assert np.allclose(n, north, atol=2e-3) and np.allclose(e, east, atol=2e-3)   # surface vs tangent plane


def test_the_home_is_the_origin():
    assert ned_to_geodetic(0.0, 0.0) == pytest.approx((DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg), abs=1e-12)
    assert geodetic_to_ned(DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_that_one_point_gives_pymap3ds_numbers_to_the_bit():
    """The scalar path (home terms computed once) is pymap3d.geodetic2ned's arithmetic: bit for bit, over homes
    (altitudes too) and points from metres to hundreds of kilometres away, and for numpy floats as for floats."""
    import pymap3d
    rng = np.random.default_rng(3)
    for home in (DEFAULT_HOME, Home(59.9, 10.7, 12.5), Home(-0.001, -179.99, -3.0), Home(78.2, 15.6)):
        for span_deg in (1e-4, 1e-2, 3.0):
            for lat, lon in zip(home.lat_deg + rng.uniform(-span_deg, span_deg, 300),
                                home.lon_deg + rng.uniform(-span_deg, span_deg, 300)):
                n_ref, e_ref, _ = pymap3d.geodetic2ned(lat, lon, home.alt_m, home.lat_deg, home.lon_deg, home.alt_m)
                for a, b in ((float(lat), float(lon)), (lat, lon)):
                    n, e = geodetic_to_ned(a, b, home)
                    assert type(n) is float and (n, e) == (float(n_ref), float(e_ref))
