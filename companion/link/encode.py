"""Commands and reports the companion sends, as pymavlink message objects ready for ``Link.send``.

``mav`` is a pymavlink ``MAVLink`` object (``Link.mav``); it only builds the message here, and
``send`` packs it with our system id, component id and sequence.
"""

from __future__ import annotations

import companion.link  # noqa: F401  (MAVLINK20=1 before pymavlink)

import math
from typing import Sequence

import numpy as np
from pymavlink.dialects.v20 import all as mavlink

from companion.actuators import Actuator, PwmChannel
from companion.pwm import value_to_pwm

# SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position (bits 0-2), acceleration (6-8), yaw
# (10) and yaw rate (11); use velocity. ArduRover turns to atan2(vy, vx) at speed |v| (docs/ardupilot.md).
TYPE_MASK_VELOCITY_ONLY = 3527
# SET_POSITION_TARGET_GLOBAL_INT type_mask: ignore velocity (bits 3-5), acceleration, yaw and yaw rate; use
# the position. ArduRover's GUIDED then navigates to it as to a mission waypoint (AR_WPNav, WP_RADIUS).
TYPE_MASK_POSITION_ONLY = 3576
RC_IGNORE = 65535            # UINT16_MAX: leave this channel alone
RC_RELEASE = 0               # hand the channel back to the RC receiver
RC_CHANNELS = 18
STATUSTEXT_LEN = 50
NAMED_VALUE_NAME_LEN = 10

ROVER_MODES = {"MANUAL": 0, "HOLD": 4, "LOITER": 5, "AUTO": 10, "RTL": 11, "GUIDED": 15}


def heartbeat(mav):
    """Our HEARTBEAT: an onboard controller, not an autopilot."""
    return mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)


def velocity_target(mav, target_system: int, target_component: int, time_boot_ms: int,
                    vel_ned_mps: np.ndarray):
    """SET_POSITION_TARGET_LOCAL_NED with velocity only (type_mask 3527), frame LOCAL_NED."""
    vn, ve = float(vel_ned_mps[0]), float(vel_ned_mps[1])
    if not (math.isfinite(vn) and math.isfinite(ve)):
        raise ValueError(f"velocity target must be finite, got {vel_ned_mps!r}")
    return mav.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED,
        TYPE_MASK_VELOCITY_ONLY, 0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def position_target(mav, target_system: int, target_component: int, time_boot_ms: int,
                    lat_deg: float, lon_deg: float):
    """SET_POSITION_TARGET_GLOBAL_INT with the position only (type_mask 3576), frame GLOBAL_RELATIVE_ALT_INT."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0):
        raise ValueError(f"position target must be a finite latitude, longitude, got {lat_deg!r}, {lon_deg!r}")
    return mav.set_position_target_global_int_encode(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        TYPE_MASK_POSITION_ONLY, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def rc_channels(actuators: Sequence[Actuator], pwm_table: Sequence[PwmChannel], force_n: np.ndarray,
                azimuth_rad: np.ndarray) -> list[int]:
    """The 18 RC channel values: each [[pwm]] channel from its thruster's force (N) or azimuth
    (deg) through companion.pwm.value_to_pwm; every other channel RC_IGNORE."""
    index = {a.name: i for i, a in enumerate(actuators)}
    chans = [RC_IGNORE] * RC_CHANNELS
    for ch in pwm_table:
        i = index[ch.actuator]
        value = float(force_n[i]) if ch.quantity == "force" else math.degrees(float(azimuth_rad[i]))
        chans[ch.channel - 1] = value_to_pwm(ch, value)
    return chans


def rc_release(pwm_table: Sequence[PwmChannel]) -> list[int]:
    """Channel values that hand the table's channels back (0) and leave the others alone."""
    chans = [RC_IGNORE] * RC_CHANNELS
    for ch in pwm_table:
        chans[ch.channel - 1] = RC_RELEASE
    return chans


def rc_override(mav, target_system: int, target_component: int, channels: Sequence[int]):
    """RC_CHANNELS_OVERRIDE (accepted only from the autopilot's MAV_GCS_SYSID)."""
    if len(channels) != RC_CHANNELS:
        raise ValueError(f"need {RC_CHANNELS} channel values, got {len(channels)}")
    return mav.rc_channels_override_encode(target_system, target_component, *[int(c) for c in channels])


def command_long(mav, target_system: int, target_component: int, command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return mav.command_long_encode(target_system, target_component, command, 0, *p)


def set_mode(mav, target_system: int, custom_mode: int):
    """MAV_CMD_DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and a Rover custom mode."""
    return command_long(mav, target_system, 1, mavlink.MAV_CMD_DO_SET_MODE,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)


def arm(mav, target_system: int, armed: bool = True):
    return command_long(mav, target_system, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)


def message_interval(mav, target_system: int, message_id: int, rate_hz: float):
    """MAV_CMD_SET_MESSAGE_INTERVAL: param2 is the interval in microseconds."""
    return command_long(mav, target_system, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id,
                        1e6 / rate_hz)


def mission_request_list(mav, target_system: int):
    return mav.mission_request_list_encode(target_system, 1, mavlink.MAV_MISSION_TYPE_MISSION)


def mission_request_int(mav, target_system: int, seq: int):
    return mav.mission_request_int_encode(target_system, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION)


def statustext(mav, severity: int, text: str):
    """STATUSTEXT, cut to the 50 characters one message holds."""
    return mav.statustext_encode(severity, text.encode("ascii", "replace")[:STATUSTEXT_LEN])


def named_value_float(mav, time_boot_ms: int, name: str, value: float):
    if len(name) > NAMED_VALUE_NAME_LEN:
        raise ValueError(f"NAMED_VALUE_FLOAT name {name!r} is longer than {NAMED_VALUE_NAME_LEN}")
    return mav.named_value_float_encode(int(time_boot_ms) & 0xFFFFFFFF, name.encode("ascii"), float(value))
