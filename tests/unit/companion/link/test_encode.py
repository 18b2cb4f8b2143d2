"""The encoder against the bytes a real ground station sent to ArduRover (fixtures/ardurover)
and against PWM values worked out by hand from config/vessels/cybership2.toml."""

from __future__ import annotations

import os
import math
from pathlib import Path

import numpy as np
import pytest

import companion.link  # noqa: F401
from pymavlink.dialects.v20 import all as mavlink

from companion.link import encode
from companion.vessel import load_vessel

FIXTURES = Path(os.environ["ARDUROVER_FIXTURES"])
GCS_SENT = 3  # tlog link bits of frames the ground station sent


def sent(messages: list, msg_type: str) -> list:
    return [m for m in messages if m.get_type() == msg_type and m._link == GCS_SENT]


def payload(buf: bytes) -> bytes:
    return bytes(buf[10:-2])  # MAVLink 2: 10-byte header, 2-byte CRC, no signature


def gcs_mav() -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # the captures' GCS identity


needs_fixtures = pytest.mark.skipif(not FIXTURES.exists(), reason="ArduRover fixtures not present")


@needs_fixtures
def test_that_a_velocity_target_is_byte_identical_to_the_one_arduRover_obeyed(capture):
    ref = sent(capture("motorboat_guided_ais.tlog"), "SET_POSITION_TARGET_LOCAL_NED")[0]
    assert (ref.type_mask, ref.coordinate_frame, ref.vx) == (3527, 1, 1.5)  # README
    mav = gcs_mav()
    msg = encode.velocity_target(mav, 1, 1, 0, np.array([1.5, 0.0]))
    assert payload(msg.pack(mav)) == payload(ref.get_msgbuf())


@needs_fixtures
def test_that_an_rc_override_is_byte_identical_to_the_one_arduRover_obeyed(capture):
    ref = sent(capture("motorboat_manual_rc_override.tlog"), "RC_CHANNELS_OVERRIDE")[0]
    chans = [encode.RC_IGNORE] * 18
    chans[0], chans[2] = 1600, 1800  # README: ch1 1600, ch3 1800, the rest 65535
    mav = gcs_mav()
    msg = encode.rc_override(mav, 1, 1, chans)
    assert payload(msg.pack(mav)) == payload(ref.get_msgbuf())


@needs_fixtures
def test_that_set_mode_guided_matches_the_capture(capture):
    refs = [m for m in sent(capture("motorboat_guided_ais.tlog"), "COMMAND_LONG") if m.command == 176]
    assert refs and refs[0].param2 == 15
    mav = gcs_mav()
    msg = encode.set_mode(mav, 1, encode.ROVER_MODES["GUIDED"])
    assert payload(msg.pack(mav)) == payload(refs[0].get_msgbuf())


@needs_fixtures
def test_that_message_intervals_match_the_captured_requests(capture):
    refs = [m for m in sent(capture("motorboat_guided_ais.tlog"), "COMMAND_LONG") if m.command == 511]
    gpi = next(m for m in refs if m.param1 == 33)  # GLOBAL_POSITION_INT at 10 Hz
    mav = gcs_mav()
    msg = encode.message_interval(mav, 1, 33, 10.0)
    assert payload(msg.pack(mav)) == payload(gpi.get_msgbuf())


def test_that_rc_channels_follow_the_vessel_pwm_table_by_hand():
    v = load_vessel("cybership2")
    force = np.array([1.0, -2.0, 0.0])           # stbd, port, bow tunnel (N)
    az = np.radians([17.5, -35.0, 0.0])
    ch = encode.rc_channels(v.actuator, v.pwm, force, az)
    # ch1 stbd force +1 N of 2: trim 1500 + deadband 10 + 390 * 0.5 = 1705
    # ch2 stbd azimuth +17.5 of 35 deg, no deadband: 1500 + 400 * 0.5 = 1700
    # ch3 port force -2 N: the bottom, 1100; ch4 port azimuth -35 deg: 1100; ch5 zero force: trim
    assert ch[:5] == [1705, 1700, 1100, 1100, 1500]
    assert ch[5:] == [encode.RC_IGNORE] * 13


def test_that_release_zeroes_only_the_table_channels():
    v = load_vessel("cybership2")
    ch = encode.rc_release(v.pwm)
    assert ch[:5] == [0] * 5 and ch[5:] == [encode.RC_IGNORE] * 13


def test_that_a_heartbeat_says_onboard_controller_from_the_obstacle_avoidance_component():
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=196)
    buf = encode.heartbeat(mav).pack(mav)
    back = mavlink.MAVLink(None).decode(bytearray(buf))
    assert (back.type, back.autopilot) == (18, 8)
    assert (back.get_srcSystem(), back.get_srcComponent()) == (255, 196)


def test_that_statustext_is_cut_to_fifty_characters_and_round_trips():
    mav = gcs_mav()
    text = "COLAV emergency: MMSI 235012345 at 3.2 m " + "x" * 30
    back = mavlink.MAVLink(None).decode(bytearray(encode.statustext(mav, 4, text).pack(mav)))
    assert back.text == text[:50] and back.severity == 4


def test_that_named_value_float_round_trips_and_long_names_are_refused():
    mav = gcs_mav()
    back = mavlink.MAVLink(None).decode(bytearray(encode.named_value_float(mav, 1234, "COLAV_SEP", 2.5).pack(mav)))
    assert (back.name, back.value, back.time_boot_ms) == ("COLAV_SEP", 2.5, 1234)
    with pytest.raises(ValueError):
        encode.named_value_float(mav, 0, "A_VERY_LONG_NAME", 1.0)


def test_that_a_non_finite_velocity_target_is_refused():
    with pytest.raises(ValueError):
        encode.velocity_target(gcs_mav(), 1, 1, 0, np.array([math.nan, 0.0]))


def test_that_a_position_target_asks_the_position_alone_in_degE7_and_refuses_non_finite():
    mav = gcs_mav()
    back = mavlink.MAVLink(None).decode(bytearray(
        encode.position_target(mav, 1, 1, 4321, -35.2949911, 149.1252201).pack(mav)))
    ignore = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    assert back.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" and back.type_mask == ignore
    assert (back.lat_int, back.lon_int, back.time_boot_ms) == (-352949911, 1491252201, 4321)
    assert back.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    for bad in ((math.nan, 149.0), (-35.0, math.inf), (91.0, 0.0)):
        with pytest.raises(ValueError):
            encode.position_target(mav, 1, 1, 0, *bad)
