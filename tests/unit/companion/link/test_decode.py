"""The decoder against real ArduRover traffic (fixtures/ardurover) and hand-computed numbers."""

from __future__ import annotations

import os
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import companion.link  # noqa: F401

from companion import geodesy
from companion.link import decode
from companion.link.settings import LinkSettings

FIXTURES = Path(os.environ["ARDUROVER_FIXTURES"])
GUIDED_TLOG = FIXTURES / "motorboat_guided_ais.tlog"
SETTINGS = LinkSettings()
AP_AIS_SHORTFALL = 16.66666603088379 / (1e7 / 600000.0)   # float32(1/600000 * 1e7) over the exact factor



@pytest.fixture(scope="module")
def guided(capture) -> list:
    return capture(GUIDED_TLOG.name)


def flat_earth_ned(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """Local tangent-plane NED from WGS-84 meridian and prime-vertical radii: independent of pymap3d,
    good to millimetres over a few hundred metres."""
    a, f = 6_378_137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    s = math.sin(math.radians(lat0))
    meridian = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    prime = a / math.sqrt(1 - e2 * s * s)
    return (math.radians(lat - lat0) * meridian, math.radians(lon - lon0) * prime * math.cos(math.radians(lat0)))


def test_that_fixes_before_the_first_gnss_lock_are_rejected_and_the_rest_decode(guided):
    fixes = [m for m in guided if m.get_type() == "GLOBAL_POSITION_INT"]
    assert len(fixes) == 817  # README message count
    ok, rejected = 0, 0
    for m in fixes:
        try:
            decode.decode_global_position(m, SETTINGS)
            ok += 1
        except decode.Rejected as exc:
            assert exc.field == "lat/lon" and m.lat == 0 and m.lon == 0
            rejected += 1
    assert rejected > 0 and ok + rejected == 817
    assert ok > 700


def test_that_the_final_own_ship_position_matches_the_readme_from_the_ekf_origin(guided):
    # README: the run ends at N 21.4 / E 20.6 (LOCAL_POSITION_NED, from the EKF origin) with vE 1.50.
    origin = next(m for m in guided if m.get_type() == "GPS_GLOBAL_ORIGIN")
    home = geodesy.Home(*decode.decode_home(origin))
    last_target = max(m._timestamp for m in guided if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    fix = decode.decode_global_position(
        [m for m in guided if m.get_type() == "GLOBAL_POSITION_INT" and m._timestamp <= last_target][-1], SETTINGS)
    n, e = geodesy.geodetic_to_ned(fix.lat_deg, fix.lon_deg, home)
    assert n == pytest.approx(21.4, abs=0.5) and e == pytest.approx(20.6, abs=0.5)
    assert fix.vel_ned_mps[1] == pytest.approx(1.50, abs=0.05)


def test_that_body_velocity_is_surge_1_5_while_the_boat_holds_the_north_target(guided):
    # README: 75 targets vx = 1.5 north from t = 45 to 60 s; speed settles at 1.50.
    t0 = guided[0]._timestamp
    att = None
    nus = []
    for m in guided:
        t = m._timestamp - t0
        if m.get_type() == "ATTITUDE":
            att = decode.decode_attitude(m)
        elif m.get_type() == "GLOBAL_POSITION_INT" and 55.0 < t < 59.9 and att is not None:
            fix = decode.decode_global_position(m, SETTINGS)
            nus.append(decode.body_velocity(fix.vel_ned_mps, att.heading_rad, att.yaw_rate_radps))
    nu = np.array(nus)
    assert len(nu) > 30
    assert np.median(nu[:, 0]) == pytest.approx(1.5, abs=0.05)   # surge
    assert abs(np.median(nu[:, 1])) < 0.1                        # little sway
    assert abs(np.median(nu[:, 2])) < 0.05                       # steady heading


def test_that_ais_contacts_decode_with_the_readme_identities_ranges_and_speeds(guided):
    home_msg = next(m for m in guided if m.get_type() == "HOME_POSITION")
    home = geodesy.Home(*decode.decode_home(home_msg))
    to_ned = lambda lat, lon: geodesy.geodetic_to_ned(lat, lon, home)  # noqa: E731
    msgs = [m for m in guided if m.get_type() == "AIS_VESSEL"]
    assert len(msgs) == 207
    contacts = [decode.decode_ais_vessel(m, SETTINGS) for m in msgs]  # none rejected
    assert len({c.mmsi for c in contacts}) == 7
    for m, c in zip(msgs, contacts):
        n, e = to_ned(c.lat_deg, c.lon_deg)
        # AP_AIS's degE7 are 3.8e-8 short of the NMEA value (module docstring): restored
        n_ref, e_ref = flat_earth_ned(home.lat_deg, home.lon_deg, m.lat * 1e-7 / AP_AIS_SHORTFALL,
                                      m.lon * 1e-7 / AP_AIS_SHORTFALL)
        assert (n, e) == pytest.approx((n_ref, e_ref), abs=0.05)
        dist = math.hypot(n_ref, e_ref)
        assert 100.0 < dist < 320.0                                 # README: 120-300 m from home
        speed = float(np.hypot(*c.vel_ned_mps))
        assert speed == pytest.approx(m.velocity / 100.0, abs=1e-9)  # COG invalid: heading stands in
        assert 1.58 <= speed <= 10.35                                # README: 159..1034 cm/s


def test_that_the_fast_ais_vessel_sails_its_heading_and_gets_the_disc_of_its_dimensions(guided):
    m = next(m for m in guided if m.get_type() == "AIS_VESSEL" and m.MMSI == 966779531)
    c = decode.decode_ais_vessel(m, SETTINGS)
    # heading 8100 cdeg, velocity 1034 cm/s, flags 0xc54 (no VALID_COG bit 2)
    assert c.vel_ned_mps[0] == pytest.approx(10.34 * math.cos(math.radians(81.0)))
    assert c.vel_ned_mps[1] == pytest.approx(10.34 * math.sin(math.radians(81.0)))
    # bow 260 + stern 398 = 658 m long (SITL's random dimensions; no ship is): clamped to 460 m, bow and
    # stern scaled by 460 / 658; port 4 + starboard 63 = 67 m wide (kept): r = 230, R = r + 1.5
    assert c.dimensions_clamped
    assert c.hull_radius_m == pytest.approx(230.0)
    assert c.disc_radius_m == pytest.approx(231.5)
    # hull centre (260 - 398) / 2 * 460 / 658 m ahead (i.e. aft), (63 - 4) / 2 = 29.5 m to starboard
    np.testing.assert_allclose(c.centre_offset_body_m, [-69.0 * 460 / 658, 29.5])


@pytest.mark.parametrize("field,value", [("dimension_bow", 512), ("dimension_stern", 65535),
                                         ("dimension_port", 64), ("dimension_starboard", 255)])
def test_that_dimensions_no_transponder_can_send_are_rejected_by_name(field, value):
    dims = dict(dimension_bow=30, dimension_stern=10, dimension_port=2, dimension_starboard=6)
    dims[field] = value
    msg = SimpleNamespace(MMSI=235012345, lat=-352950000, lon=1491250000, COG=9000, heading=9000, velocity=500,
                          flags=decode.AIS_FLAGS_VALID_DIMENSIONS, tslc=0, **dims)
    with pytest.raises(decode.Rejected) as exc:
        decode.decode_ais_vessel(msg, SETTINGS)
    assert exc.value.field == field


def test_that_the_largest_dimensions_a_transponder_sends_give_at_most_the_largest_ship():
    msg = SimpleNamespace(MMSI=235012345, lat=-352950000, lon=1491250000, COG=9000, heading=36000, velocity=500,
                          flags=decode.AIS_FLAGS_VALID_DIMENSIONS, tslc=0, dimension_bow=511, dimension_stern=511,
                          dimension_port=63, dimension_starboard=63)
    c = decode.decode_ais_vessel(msg, SETTINGS)
    # heading unknown: r = the largest distance from the antenna, 511 * 460 / 1022 = 230 m (not 511 m)
    assert c.dimensions_clamped and c.hull_radius_m == pytest.approx(230.0)
    ok = decode.decode_ais_vessel(SimpleNamespace(**{**vars(msg), "dimension_bow": 300, "dimension_stern": 100,
                                                     "dimension_port": 30, "dimension_starboard": 30}), SETTINGS)
    assert not ok.dimensions_clamped and ok.hull_radius_m == 300.0


def test_that_an_ais_report_sits_at_the_hull_centre_and_is_back_dated_by_tslc():
    msg = SimpleNamespace(MMSI=235012345, lat=-352950000, lon=1491250000, COG=9000, heading=9000,
                          velocity=500, flags=decode.AIS_FLAGS_VALID_COG | decode.AIS_FLAGS_VALID_VELOCITY
                          | decode.AIS_FLAGS_VALID_DIMENSIONS, dimension_bow=30, dimension_stern=10,
                          dimension_port=2, dimension_starboard=6, tslc=3)
    c = decode.decode_ais_vessel(msg, SETTINGS)
    rep = decode.ais_report(c, lambda lat, lon: (100.0, 50.0), 40.0, SETTINGS)
    # heading east: 10 m ahead of the antenna is +10 east, 2 m to starboard is -2 north
    np.testing.assert_allclose(rep.pos_ned_m, [98.0, 60.0])
    np.testing.assert_allclose(rep.vel_ned_mps, [0.0, 5.0], atol=1e-12)
    assert rep.t_s == 37.0 and rep.ident == "mmsi:235012345"
    assert rep.hull_radius_m == 20.0 and rep.disc_radius_m == 21.5


def ap_ais_e7(deg: float) -> tuple[int, int]:
    """(NMEA 1/10000 min, AP_AIS's degE7) of a position in degrees, as libraries/AP_AIS/AP_AIS.cpp computes
    it: ``const double scale_factor = (1.0 / 600000.0) * 1e7;`` under -fsingle-precision-constant, then
    the double product truncated to int32."""
    raw = round(deg * 600000.0)
    return raw, math.trunc(raw * float(np.float32(1e7) * (np.float32(1.0) / np.float32(600000.0))))


def test_that_ap_ais_positions_are_the_nmea_positions_again():
    """Paper Case 1's static craft3 at (15, 11) m from the SITL home: through AP_AIS it came out 0.16 m north
    and 0.52 m west of where the NMEA put it (measured on real ArduRover, tools.sitl --ardupilot)."""
    home = geodesy.DEFAULT_HOME
    lat, lon = geodesy.ned_to_geodetic(15.0, 11.0, home)
    (raw_lat, lat_e7), (raw_lon, lon_e7) = ap_ais_e7(lat), ap_ais_e7(lon)
    n_nmea, e_nmea = flat_earth_ned(home.lat_deg, home.lon_deg, raw_lat / 600000.0, raw_lon / 600000.0)
    n_e7, e_e7 = flat_earth_ned(home.lat_deg, home.lon_deg, lat_e7 * 1e-7, lon_e7 * 1e-7)
    assert n_e7 - n_nmea == pytest.approx(0.16, abs=0.02) and e_e7 - e_nmea == pytest.approx(-0.52, abs=0.02)
    msg = SimpleNamespace(MMSI=755887784, lat=lat_e7, lon=lon_e7, COG=0, heading=0, velocity=0,
                          flags=decode.AIS_FLAGS_VALID_COG | decode.AIS_FLAGS_VALID_VELOCITY, dimension_bow=0,
                          dimension_stern=0, dimension_port=0, dimension_starboard=0, tslc=0)
    c = decode.decode_ais_vessel(msg, SETTINGS)
    assert (c.lat_deg, c.lon_deg) == (raw_lat / 600000.0, raw_lon / 600000.0)
    assert flat_earth_ned(home.lat_deg, home.lon_deg, c.lat_deg, c.lon_deg) == pytest.approx((15.0, 11.0), abs=0.1)
    off = decode.decode_ais_vessel(msg, LinkSettings(ais_undo_ap_ais_scale=False))
    assert (off.lat_deg, off.lon_deg) == (lat_e7 * 1e-7, lon_e7 * 1e-7)


def test_that_every_ais_vessel_of_the_real_capture_has_the_ap_ais_scale(guided):
    msgs = [m for m in guided if m.get_type() == "AIS_VESSEL"]
    assert all(decode.undo_ap_ais_scale(m.lat, m.lon) is not None for m in msgs)


def test_that_positions_not_scaled_by_ap_ais_are_rarely_touched_and_never_far():
    """Exact degE7 (any other source): a pair matches AP_AIS's pattern by chance 1 time in ~280 (1/16.7 per
    number); the recovered value is then within one NMEA step (0.19 m) plus the 3.8e-8 shortfall of it."""
    rng = np.random.default_rng(9)
    lat_e7 = rng.integers(-900_000_000, 900_000_000, 20_000)
    lon_e7 = rng.integers(-1_800_000_000, 1_800_000_000, 20_000)
    moved = 0
    for la, lo in zip(lat_e7.tolist(), lon_e7.tolist()):
        got = decode.undo_ap_ais_scale(la, lo)
        if got is not None:
            moved += 1
            assert abs(got[0] - la * 1e-7) <= 1 / 600000.0 + 4e-8 * 90 and abs(got[1] - lo * 1e-7) <= 1 / 600000.0 + 4e-8 * 180
    assert 20_000 / 280 * 0.6 < moved < 20_000 / 280 * 1.5



@pytest.mark.parametrize("lat_e7,lon_e7", [(899_999_999, 0), (-899_999_999, 0), (0, 1_799_999_999), (0, -1_799_999_999)])
def test_that_the_ap_ais_scale_undo_never_moves_a_position_off_the_globe(lat_e7, lon_e7):
    # 89.9999999 deg matches AP_AIS's pattern, and its "NMEA value" would be 90.0000033 deg (found by hypothesis)
    got = decode.undo_ap_ais_scale(lat_e7, lon_e7)
    assert got is None or (abs(got[0]) <= 90.0 and abs(got[1]) <= 180.0)

def gpi(**kw):
    base = dict(time_boot_ms=1000, lat=-352950000, lon=1491250000, vx=10, vy=-20, hdg=9000)
    base.update(kw)
    return SimpleNamespace(**base)


@pytest.mark.parametrize("field,value", [("lat", 91 * 10**7), ("lon", -181 * 10**7), ("vx", 10**6), ("hdg", 40000)])
def test_that_out_of_range_fields_are_rejected_by_name(field, value):
    with pytest.raises(decode.Rejected) as exc:
        decode.decode_global_position(gpi(**{field: value}), SETTINGS)
    assert exc.value.field == field


@pytest.mark.parametrize("field", ["yaw", "yawspeed"])
def test_that_nan_attitude_is_rejected(field):
    msg = SimpleNamespace(time_boot_ms=5, yaw=0.1, yawspeed=0.0)
    setattr(msg, field, float("nan"))
    with pytest.raises(decode.Rejected):
        decode.decode_attitude(msg)


def test_that_unknown_heading_in_a_fix_decodes_as_none():
    assert decode.decode_global_position(gpi(hdg=65535), SETTINGS).heading_rad is None


def test_that_body_velocity_rotates_ned_velocity_by_the_heading():
    # heading 90 deg (east) moving north at 1 m/s: the boat slides to port, v = -1
    np.testing.assert_allclose(decode.body_velocity(np.array([1.0, 0.0]), math.pi / 2, 0.2), [0.0, -1.0, 0.2],
                               atol=1e-12)


def test_that_mission_items_in_local_frames_are_rejected():
    item = SimpleNamespace(frame=1, seq=1, command=16, x=0, y=0)
    with pytest.raises(decode.Rejected):
        decode.decode_mission_item(item)
    ok = decode.decode_mission_item(SimpleNamespace(frame=6, seq=1, command=16, x=-352940000, y=1491260000))
    assert ok.is_goal and ok.lat_deg == pytest.approx(-35.294) and ok.lon_deg == pytest.approx(149.126)


@pytest.mark.parametrize("flag,sigma", [(decode.AIS_FLAGS_POSITION_ACCURACY, None), (0, 5.0)])
def test_that_a_low_accuracy_ais_position_gets_the_low_accuracy_sigma(flag, sigma):
    """ITU-R M.1371's accuracy bit: 1 = high (<= 10 m), 0 = low (> 10 m). A high one keeps [tracking]
    default_pos_sigma_m (Report.pos_sigma_m None); a low one [link] ais_low_accuracy_pos_sigma_m, 5 m, so that
    the disc's R + 2 sigma covers the 10 m the flag says it may be off."""
    msg = SimpleNamespace(MMSI=235012345, lat=-352950000, lon=1491250000, COG=0, heading=0, velocity=100,
                          flags=flag | decode.AIS_FLAGS_VALID_COG | decode.AIS_FLAGS_VALID_VELOCITY, dimension_bow=0,
                          dimension_stern=0, dimension_port=0, dimension_starboard=0, tslc=0)
    c = decode.decode_ais_vessel(msg, SETTINGS)
    assert c.position_accurate is (sigma is None)
    assert decode.ais_report(c, lambda la, lo: (0.0, 0.0), 1.0, SETTINGS).pos_sigma_m == sigma


def test_that_the_real_capture_flags_its_simulated_ships_low_accuracy(guided):
    """ArduRover's own SIM_AIS ships (flags 0xc54 and the like: no POSITION_ACCURACY bit)."""
    msgs = [m for m in guided if m.get_type() == "AIS_VESSEL"]
    assert not any(decode.decode_ais_vessel(m, SETTINGS).position_accurate for m in msgs)
