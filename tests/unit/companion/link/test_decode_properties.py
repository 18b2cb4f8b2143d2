"""Property tests for companion/link/decode.py: whatever the wire carries, a decoder returns values in
their documented ranges or raises Rejected, never anything else (issue 13)."""

from __future__ import annotations

import math

import companion.link  # noqa: F401  (MAVLINK20=1 before pymavlink)
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from pymavlink.dialects.v20 import all as mavlink

from companion.link import decode
from companion.link.settings import LinkSettings

LINK = LinkSettings()
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ENC = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

u8, u16, u32 = st.integers(0, 2**8 - 1), st.integers(0, 2**16 - 1), st.integers(0, 2**32 - 1)
i8, i16, i32 = st.integers(-2**7, 2**7 - 1), st.integers(-2**15, 2**15 - 1), st.integers(-2**31, 2**31 - 1)
f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
# lat/lon: the whole int32 range, plus plenty of valid and boundary values
lat_e7 = st.one_of(i32, st.integers(-900_000_000, 900_000_000), st.sampled_from([0, 900_000_000, -900_000_001]))
lon_e7 = st.one_of(i32, st.integers(-1_800_000_000, 1_800_000_000), st.sampled_from([0, 1_800_000_001]))


def wire(msg):
    """The message as the node receives it: packed by pymavlink and parsed back."""
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(ENC)))


def decoded_or_rejected(fn, *args):
    try:
        return fn(*args)
    except decode.Rejected:
        return None


@FAST
@given(t=u32, lat=lat_e7, lon=lon_e7, alt=i32, rel=i32, vx=i16, vy=i16, vz=i16, hdg=u16)
def test_that_a_global_position_is_in_range_or_rejected(t, lat, lon, alt, rel, vx, vy, vz, hdg):
    fix = decoded_or_rejected(decode.decode_global_position,
                              wire(ENC.global_position_int_encode(t, lat, lon, alt, rel, vx, vy, vz, hdg)), LINK)
    if fix is None:
        return
    assert -90.0 <= fix.lat_deg <= 90.0 and -180.0 <= fix.lon_deg <= 180.0 and (lat, lon) != (0, 0)
    assert fix.lat_deg == pytest.approx(lat * 1e-7) and fix.lon_deg == pytest.approx(lon * 1e-7)
    assert np.all(np.abs(fix.vel_ned_mps) <= LINK.max_speed_mps)
    assert fix.heading_rad is None or 0.0 <= fix.heading_rad <= 2 * math.pi
    assert fix.t_boot_s == pytest.approx(t * 1e-3)


@FAST
@given(t=u32, roll=f32, pitch=f32, yaw=f32, rs=f32, ps=f32, ys=f32)
def test_that_an_attitude_is_finite_and_wrapped_or_rejected(t, roll, pitch, yaw, rs, ps, ys):
    att = decoded_or_rejected(decode.decode_attitude, wire(ENC.attitude_encode(t, roll, pitch, yaw, rs, ps, ys)))
    if att is None:
        assert not (math.isfinite(yaw) and abs(yaw) <= 2 * math.pi and math.isfinite(ys) and abs(ys) <= 20.0)
        return
    assert -math.pi <= att.heading_rad < math.pi
    assert math.isclose(math.cos(att.heading_rad), math.cos(yaw), abs_tol=1e-6)   # the same direction
    assert math.isclose(math.sin(att.heading_rad), math.sin(yaw), abs_tol=1e-6)
    assert abs(att.yaw_rate_radps) <= 20.0


@FAST
@given(t=u32, x=f32, y=f32, z=f32, vx=f32, vy=f32, vz=f32)
def test_that_a_local_position_is_in_range_or_rejected(t, x, y, z, vx, vy, vz):
    fix = decoded_or_rejected(decode.decode_local_position, wire(ENC.local_position_ned_encode(t, x, y, z, vx, vy, vz)),
                              LINK)
    if fix is None:
        return
    assert np.all(np.isfinite(fix.pos_ned_m)) and np.all(np.abs(fix.pos_ned_m) <= LINK.max_range_m)
    assert np.all(np.isfinite(fix.vel_ned_mps)) and np.all(np.abs(fix.vel_ned_mps) <= LINK.max_speed_mps)


@FAST
@given(mmsi=u32, lat=lat_e7, lon=lon_e7, cog=u16, heading=u16, velocity=u16, turn=i8, nav=u8, typ=u8,
       bow=u16, stern=u16, port=u8, stbd=u8, tslc=u16, flags=u16)
def test_that_an_ais_vessel_gives_a_disc_about_its_hull_or_is_rejected(mmsi, lat, lon, cog, heading, velocity,
                                                                          turn, nav, typ, bow, stern, port, stbd,
                                                                          tslc, flags):
    msg = wire(ENC.ais_vessel_encode(mmsi, lat, lon, cog, heading, velocity, turn, nav, typ, bow, stern, port, stbd,
                                     b"CALL", b"NAME", tslc, flags))
    c = decoded_or_rejected(decode.decode_ais_vessel, msg, LINK)
    if c is None:
        return
    assert c.mmsi == mmsi > 0 and -90.0 <= c.lat_deg <= 90.0 and -180.0 <= c.lon_deg <= 180.0
    assert 0.0 <= c.age_s <= 255.0
    assert math.isfinite(c.hull_radius_m) and c.hull_radius_m >= 0.0
    assert c.disc_radius_m == pytest.approx(c.hull_radius_m + LINK.ais_safety_margin_m)
    if c.vel_ned_mps is not None:
        assert np.all(np.isfinite(c.vel_ned_mps)) and np.hypot(*c.vel_ned_mps) <= LINK.max_speed_mps + 1e-9
        assert np.all(np.isfinite(c.vel_cov_ned_mps2)) and np.all(np.linalg.eigvalsh(c.vel_cov_ned_mps2) >= -1e-12)
    if flags & decode.AIS_FLAGS_VALID_DIMENSIONS:
        # more than a transponder can say was rejected above; beyond the largest ships, L and B are clamped
        assert max(bow, stern) <= decode.AIS_MAX_BOW_STERN_M and max(port, stbd) <= decode.AIS_MAX_PORT_STARBOARD_M
        assert c.dimensions_clamped == (bow + stern > decode.MAX_AIS_LENGTH_M or port + stbd > decode.MAX_AIS_BEAM_M)
        assert c.hull_radius_m <= decode.MAX_AIS_LENGTH_M
        bow, stern, port, stbd, _ = decode.clamped_dimensions(bow, stern, port, stbd)
    if flags & decode.AIS_FLAGS_VALID_DIMENSIONS and (bow + stern > 0 or port + stbd > 0):
        # The hull rectangle's corners, from the antenna (body: forward, starboard). As documented, r = max(L, B) / 2
        # about the centre covers the length and the beam; a corner sticks out by up to (sqrt 2 - 1) r (a wide
        # hull's corners lie outside the hull circle: the safety margin, not r, has to cover them).
        corners = np.array([[bow, stbd], [bow, -port], [-stern, stbd], [-stern, -port]], dtype=float)
        if c.heading_rad is not None:
            centre = c.centre_offset_body_m
            assert abs(centre[0] - (bow - stern) / 2) < 1e-9 and abs(centre[1] - (stbd - port) / 2) < 1e-9
            half_extent = np.abs(corners - centre).max(axis=0)            # (L / 2, B / 2)
            assert half_extent.max() == pytest.approx(c.hull_radius_m)
            assert np.all(np.hypot(*(corners - centre).T) <= c.hull_radius_m * math.sqrt(2) + 1e-9)
        else:
            assert np.all(np.abs(corners) <= c.hull_radius_m + 1e-9)   # each axis covered from the antenna


@FAST
@given(seq=u16, frame=u8, command=u16, x=lat_e7, y=lon_e7, z=f32)
def test_that_a_mission_item_is_a_global_position_or_rejected(seq, frame, command, x, y, z):
    msg = wire(ENC.mission_item_int_encode(255, 196, seq, frame, command, 1, 1, 0, 0, 0, 0, x, y, z))
    item = decoded_or_rejected(decode.decode_mission_item, msg)
    if item is None:
        return
    assert frame in decode.MAV_FRAMES_GLOBAL
    assert -90.0 <= item.lat_deg <= 90.0 and -180.0 <= item.lon_deg <= 180.0 and item.seq == seq


DECODERS = {"GLOBAL_POSITION_INT": lambda m: decode.decode_global_position(m, LINK),
            "ATTITUDE": decode.decode_attitude,
            "LOCAL_POSITION_NED": lambda m: decode.decode_local_position(m, LINK),
            "AIS_VESSEL": lambda m: decode.decode_ais_vessel(m, LINK)}


def frame(name: str, payload: bytes) -> bytes:
    """A MAVLink 2 frame of message ``name`` carrying ``payload`` as its (possibly trimmed) payload, with the
    CRC its crc_extra gives: any bit pattern of the fields, as a peer or a fault on the wire could send them."""
    from pymavlink.generator.mavcrc import x25crc
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
    header = bytes([0xFD, len(payload), 0, 0, 7, 1, 1, cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16])
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return header + payload + bytes([crc.crc & 0xFF, crc.crc >> 8])


@FAST
@given(data=st.binary(min_size=0, max_size=600), name=st.sampled_from(sorted(DECODERS)),
       payload=st.binary(min_size=1, max_size=58))
def test_that_random_bytes_and_random_payloads_come_out_as_bad_data_or_messages_that_decode_or_are_rejected(
        data, name, payload):
    # What the link does with garbage: pymavlink's robust parser yields messages or BAD_DATA (an exception it
    # raises the link counts as bad data: companion/link/connection.py). Random bytes almost never hold a frame
    # with a valid CRC (none of the four types in 20 000 buffers of up to 600 bytes), so a frame of each decoded
    # type with random payload bytes (trimmed payloads are zero-filled by the parser) follows the garbage on a
    # parser of its own: it must come out as that message, and decode or be rejected.
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception:   # noqa: BLE001 - counted as bad data by the link (companion/link/connection.py)
        msgs = []
    fresh = mavlink.MAVLink(None)
    fresh.robust_parsing = True
    [m] = fresh.parse_buffer(frame(name, payload[:getattr(mavlink, f"MAVLink_{name.lower()}_message").unpacker.size]))
    assert m.get_type() == name
    for m in [*msgs, m]:
        fn = DECODERS.get(m.get_type())
        if fn is not None:
            decoded_or_rejected(fn, m)
