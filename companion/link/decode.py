"""MAVLink messages -> the core's types, with every field checked.

Each ``decode_*`` takes a pymavlink message (anything with the message's field attributes) and
returns a small frozen value, or raises :class:`Rejected` naming the field when a value is NaN,
out of range or a "not available" sentinel. The node counts rejections by message type.

Positions become local NED through a ``to_ned(lat_deg, lon_deg) -> (north_m, east_m)`` callable
built by the node from companion/geodesy.py and its fixed origin, so nothing here holds state.

Traffic discs (AIS_VESSEL): the reference point is the GNSS antenna at ``dimension_bow`` aft of
the bow, ``dimension_stern`` ahead of the stern, ``dimension_port``/``dimension_starboard`` from
the sides. The hull radius is r = max(L, B) / 2, L = bow + stern, B = port + starboard, about the
hull centre, which lies ((bow - stern) / 2 ahead, (starboard - port) / 2 to starboard) of the
antenna; the centre is used when the heading is valid (else the antenna, with r = the largest of
the four distances, which still covers the hull along either axis). The disc is R = r + delta,
delta = ``[link] ais_safety_margin_m``. No dimensions: r = ``ais_default_hull_radius_m``.

Dimension bounds: an AIS transponder can say at most 511 m to bow or stern and 63 m to either side
(9- and 6-bit fields, ITU-R M.1371); an AIS_VESSEL with more did not come from one, and is rejected
(``Rejected("dimension_bow")`` etc., counted by the node). Within those, the largest ships afloat are
about 460 m long and 70 m wide (ULCS, Seawise Giant 458 m x 69 m), so L and B are clamped to
``MAX_AIS_LENGTH_M`` and ``MAX_AIS_BEAM_M`` (bow/stern, port/starboard scaled down together, so the
antenna stays where it was along the hull); ``AisContact.dimensions_clamped`` says so and the node
counts it (``ais_dimensions_clamped``). One forged frame then cannot make a 65 km disc.

AIS_VESSEL positions from ArduPilot's AP_AIS: it turns the NMEA's 1/10000 minute into degE7 with a
factor that ArduPilot's build (``-fsingle-precision-constant``) computes in single precision,
16.666666031 instead of 16.666666667, and truncates: every position is pulled towards 0 deg lat/lon
by 3.8e-8 of itself (at 35 S 149 E: 0.16 m north, 0.52 m west). :func:`undo_ap_ais_scale` recovers
the NMEA value exactly when both numbers are what that product gives (all 187 AIS_VESSEL of the
real capture ``motorboat_guided_ais.tlog`` are); others are taken as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as _mavlink

from companion.link.settings import LinkSettings
from companion.records import fast_init
from companion.geometry import body_to_ned, ned_to_body, wrap_pi
from companion.tracking import Report, cog_sog_velocity

ToNed = Callable[[float, float], tuple[float, float]]

# MAVLink constants (common.xml). The MAV_* ones are spelled out; the AIS flags are pymavlink's.
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAMES_GLOBAL = {0, 3, 5, 6, 10, 11}     # GLOBAL, GLOBAL_RELATIVE_ALT and their _INT/TERRAIN forms
AIS_FLAGS_VALID_COG = _mavlink.AIS_FLAGS_VALID_COG                  # pymavlink's AIS_FLAGS, not retyped
AIS_FLAGS_POSITION_ACCURACY = _mavlink.AIS_FLAGS_POSITION_ACCURACY  # the NMEA's accuracy bit: 1 = high (<= 10 m)
AIS_FLAGS_VALID_VELOCITY = _mavlink.AIS_FLAGS_VALID_VELOCITY
AIS_FLAGS_HIGH_VELOCITY = _mavlink.AIS_FLAGS_HIGH_VELOCITY
AIS_FLAGS_VALID_DIMENSIONS = _mavlink.AIS_FLAGS_VALID_DIMENSIONS
AIS_HEADING_UNKNOWN_CDEG = 36000            # heading/COG >= 36000 means not available
GPI_HDG_UNKNOWN = 65535
AIS_MAX_BOW_STERN_M = 511                   # the largest an AIS transponder can say (9 bits, 511 = 511 m or more)
AIS_MAX_PORT_STARBOARD_M = 63               # (6 bits)
MAX_AIS_LENGTH_M = 460.0                    # the largest ships afloat (~458 m x 69 m)
MAX_AIS_BEAM_M = 70.0
AP_AIS_E7_PER_NMEA = float(np.float32(1.0) / np.float32(600000.0) * np.float32(1e7))  # AP_AIS's degE7 per 1/10000 min
NMEA_PER_DEG = 600000.0                                                            # 1/10000 min per degree


class Rejected(ValueError):
    """A message with an invalid field; ``field`` names it."""

    def __init__(self, field: str, value: object):
        self.field = field
        super().__init__(f"{field}={value!r}")


def _finite(name: str, value: float, lo: float = -math.inf, hi: float = math.inf) -> float:
    v = float(value)
    if not math.isfinite(v) or v < lo or v > hi:
        raise Rejected(name, value)
    return v


def _latlon_e7(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    lat, lon = _finite("lat", lat_e7 * 1e-7, -90.0, 90.0), _finite("lon", lon_e7 * 1e-7, -180.0, 180.0)
    if lat_e7 == 0 and lon_e7 == 0:  # ArduPilot sends 0, 0 before its first GNSS fix
        raise Rejected("lat/lon", (0, 0))
    return lat, lon


@dataclass(frozen=True, slots=True)
class Heartbeat:
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_autopilot(self) -> bool:
        return self.autopilot != MAV_AUTOPILOT_INVALID and self.mav_type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER)


def decode_heartbeat(msg) -> Heartbeat:
    return Heartbeat(msg.get_srcSystem(), msg.get_srcComponent(), int(msg.type), int(msg.autopilot),
                     int(msg.base_mode), int(msg.custom_mode))


@dataclass(frozen=True, slots=True)
class GlobalFix:
    """GLOBAL_POSITION_INT: t_boot_s autopilot clock; vel_ned_mps (2,); heading_rad None if unknown."""

    t_boot_s: float
    lat_deg: float
    lon_deg: float
    vel_ned_mps: np.ndarray
    heading_rad: float | None


def decode_global_position(msg, settings: LinkSettings) -> GlobalFix:
    lat, lon = _latlon_e7(msg.lat, msg.lon)
    vmax = settings.max_speed_mps
    vn = _finite("vx", msg.vx * 0.01, -vmax, vmax)
    ve = _finite("vy", msg.vy * 0.01, -vmax, vmax)
    hdg = None if msg.hdg == GPI_HDG_UNKNOWN else math.radians(_finite("hdg", msg.hdg * 0.01, 0.0, 360.0))
    return GlobalFix(msg.time_boot_ms * 1e-3, lat, lon, np.array([vn, ve]), hdg)


@dataclass(frozen=True, slots=True)
class LocalFix:
    """LOCAL_POSITION_NED (from the EKF origin): pos_ned_m (2,), vel_ned_mps (2,)."""

    t_boot_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray


def decode_local_position(msg, settings: LinkSettings) -> LocalFix:
    r, v = settings.max_range_m, settings.max_speed_mps
    pos = np.array([_finite("x", msg.x, -r, r), _finite("y", msg.y, -r, r)])
    vel = np.array([_finite("vx", msg.vx, -v, v), _finite("vy", msg.vy, -v, v)])
    return LocalFix(msg.time_boot_ms * 1e-3, pos, vel)


@dataclass(frozen=True, slots=True)
class Attitude:
    t_boot_s: float
    heading_rad: float          # yaw, clockwise from north, wrapped to [-pi, pi)
    yaw_rate_radps: float


def decode_attitude(msg) -> Attitude:
    yaw = _finite("yaw", msg.yaw, -2 * math.pi, 2 * math.pi)
    rate = _finite("yawspeed", msg.yawspeed, -20.0, 20.0)
    return Attitude(msg.time_boot_ms * 1e-3, wrap_pi(yaw), rate)


def decode_home(msg) -> tuple[float, float]:
    """HOME_POSITION (or GPS_GLOBAL_ORIGIN) -> (lat_deg, lon_deg)."""
    return _latlon_e7(msg.latitude, msg.longitude)


@dataclass(frozen=True, slots=True)
class MissionItem:
    seq: int
    command: int
    lat_deg: float
    lon_deg: float

    @property
    def is_goal(self) -> bool:
        return self.command == MAV_CMD_NAV_WAYPOINT


def decode_mission_item(msg) -> MissionItem:
    """MISSION_ITEM_INT in a global frame (x, y in degE7)."""
    if int(msg.frame) not in MAV_FRAMES_GLOBAL:
        raise Rejected("frame", msg.frame)
    lat, lon = _latlon_e7(msg.x, msg.y)
    return MissionItem(int(msg.seq), int(msg.command), lat, lon)


@fast_init
@dataclass(frozen=True, slots=True)
class AisContact:
    """One AIS_VESSEL, sized and with its velocity (NED) and covariance if it gave one."""

    mmsi: int
    lat_deg: float
    lon_deg: float
    heading_rad: float | None
    vel_ned_mps: np.ndarray | None
    vel_cov_ned_mps2: np.ndarray | None
    centre_offset_body_m: np.ndarray   # (2,) hull centre from the antenna, body [forward, starboard]
    hull_radius_m: float
    disc_radius_m: float
    age_s: float                       # tslc: time since the last AIS report of this vessel
    dimensions_clamped: bool = False   # L or B was beyond the largest ships and was clamped
    position_accurate: bool = True     # the AIS accuracy flag: False = low (> 10 m, ITU-R M.1371)

    @property
    def ident(self) -> str:
        return f"mmsi:{self.mmsi}"


def clamped_dimensions(bow_m: float, stern_m: float, port_m: float,
                       starboard_m: float) -> tuple[float, float, float, float, bool]:
    """(bow, stern, port, starboard, clamped): L = bow + stern at most MAX_AIS_LENGTH_M and B = port +
    starboard at most MAX_AIS_BEAM_M, each pair scaled by one factor (module docstring)."""
    length, beam = bow_m + stern_m, port_m + starboard_m
    f_l = MAX_AIS_LENGTH_M / length if length > MAX_AIS_LENGTH_M else 1.0
    f_b = MAX_AIS_BEAM_M / beam if beam > MAX_AIS_BEAM_M else 1.0
    return bow_m * f_l, stern_m * f_l, port_m * f_b, starboard_m * f_b, f_l < 1.0 or f_b < 1.0


def ais_hull(bow_m: float, stern_m: float, port_m: float, starboard_m: float,
             heading_known: bool, default_radius_m: float) -> tuple[np.ndarray, float]:
    """(centre offset body (2,), hull radius r) from AIS dimensions (clamped to the largest ships);
    see the module docstring."""
    bow_m, stern_m, port_m, starboard_m, _ = clamped_dimensions(bow_m, stern_m, port_m, starboard_m)
    if bow_m + stern_m <= 0.0 and port_m + starboard_m <= 0.0:
        return np.zeros(2), default_radius_m
    if not heading_known:
        return np.zeros(2), float(max(bow_m, stern_m, port_m, starboard_m))
    r = 0.5 * max(bow_m + stern_m, port_m + starboard_m)
    return np.array([(bow_m - stern_m) / 2.0, (starboard_m - port_m) / 2.0]), float(r)


def undo_ap_ais_scale(lat_e7: int, lon_e7: int) -> tuple[float, float] | None:
    """(lat_deg, lon_deg) of the NMEA position AP_AIS turned into these degE7 (see the module docstring),
    or None if they are not both trunc(n * AP_AIS_E7_PER_NMEA) for an integer n (not from AP_AIS's
    conversion: a value from any other source matches by chance with odds of about 1 in 280)."""
    raw = [round(v / AP_AIS_E7_PER_NMEA) for v in (lat_e7, lon_e7)]
    if (abs(raw[0]) <= 90 * NMEA_PER_DEG and abs(raw[1]) <= 180 * NMEA_PER_DEG   # an NMEA position is on the globe
            and all(math.trunc(n * AP_AIS_E7_PER_NMEA) == v for n, v in zip(raw, (lat_e7, lon_e7)))):
        return raw[0] / NMEA_PER_DEG, raw[1] / NMEA_PER_DEG
    return None


def decode_ais_vessel(msg, settings: LinkSettings) -> AisContact:
    mmsi = int(msg.MMSI)
    if mmsi <= 0:  # uint32 on the wire; simulators send 10-digit ones, which are still vessels
        raise Rejected("MMSI", mmsi)
    lat, lon = _latlon_e7(msg.lat, msg.lon)
    if settings.ais_undo_ap_ais_scale:
        lat, lon = undo_ap_ais_scale(int(msg.lat), int(msg.lon)) or (lat, lon)
    flags = int(msg.flags)
    heading = None if msg.heading >= AIS_HEADING_UNKNOWN_CDEG else math.radians(msg.heading * 0.01)
    vel = cov = None
    if flags & AIS_FLAGS_VALID_VELOCITY:
        sog = _finite("velocity", msg.velocity * 0.01, 0.0, settings.max_speed_mps)
        if flags & AIS_FLAGS_VALID_COG and msg.COG < AIS_HEADING_UNKNOWN_CDEG:
            course, sigma = math.radians(msg.COG * 0.01), math.radians(settings.ais_cog_sigma_deg)
        elif heading is not None:  # ArduRover's own AIS source flags COG invalid but gives the heading
            course, sigma = heading, math.radians(settings.ais_heading_as_course_sigma_deg)
        else:
            course = None
        if course is not None:
            vel, cov = cog_sog_velocity(course, sog, sigma, settings.ais_sog_sigma_mps)
    clamped = False
    if flags & AIS_FLAGS_VALID_DIMENSIONS:
        dims = (_finite("dimension_bow", msg.dimension_bow, 0, AIS_MAX_BOW_STERN_M),
                _finite("dimension_stern", msg.dimension_stern, 0, AIS_MAX_BOW_STERN_M),
                _finite("dimension_port", msg.dimension_port, 0, AIS_MAX_PORT_STARBOARD_M),
                _finite("dimension_starboard", msg.dimension_starboard, 0, AIS_MAX_PORT_STARBOARD_M))
        clamped = clamped_dimensions(*dims)[4]
        offset, r = ais_hull(*dims, heading is not None, settings.ais_default_hull_radius_m)
    else:
        offset, r = np.zeros(2), settings.ais_default_hull_radius_m
    age = _finite("tslc", msg.tslc, 0.0, 255.0)
    return AisContact(mmsi, lat, lon, heading, vel, cov, offset, r, r + settings.ais_safety_margin_m, age, clamped,
                      bool(flags & AIS_FLAGS_POSITION_ACCURACY))


def ais_report(contact: AisContact, to_ned: ToNed, t_s: float, settings: LinkSettings) -> Report:
    """The tracker's Report for a contact heard at own-clock time t_s (source time t_s - tslc)."""
    n, e = to_ned(contact.lat_deg, contact.lon_deg)
    pos = antenna = np.array([n, e])
    if contact.heading_rad is not None and contact.centre_offset_body_m.any():
        pos = pos + body_to_ned(contact.centre_offset_body_m, contact.heading_rad)
    if not np.hypot(*pos) <= settings.max_range_m:
        raise Rejected("range", float(np.hypot(*pos)))
    sigma = None if contact.position_accurate else settings.ais_low_accuracy_pos_sigma_m  # None: [tracking]'s
    return Report(contact.ident, t_s - contact.age_s, pos, contact.vel_ned_mps, contact.disc_radius_m,
                  contact.hull_radius_m, pos_sigma_m=sigma, vel_cov_ned_mps2=contact.vel_cov_ned_mps2,
                  antenna_ned_m=None if antenna is pos else antenna)


def peer_report(fix: GlobalFix, sysid: int, to_ned: ToNed, t_s: float, disc_radius_m: float,
                hull_radius_m: float, settings: LinkSettings) -> Report:
    """A peer USV's GLOBAL_POSITION_INT as a Report stamped t_s on our autopilot's clock (another
    autopilot's boot clock is not comparable with ours)."""
    n, e = to_ned(fix.lat_deg, fix.lon_deg)
    if not math.hypot(n, e) <= settings.max_range_m:
        raise Rejected("range", math.hypot(n, e))
    return Report(f"sysid:{sysid}", t_s, np.array([n, e]), fix.vel_ned_mps.copy(), disc_radius_m, hull_radius_m,
                  pos_sigma_m=settings.peer_pos_sigma_m, vel_sigma_mps=settings.peer_vel_sigma_mps)


def body_velocity(vel_ned_mps: np.ndarray, heading_rad: float, yaw_rate_radps: float) -> np.ndarray:
    """nu = [u, v, r] (3,): NED velocity rotated into the body frame by R(psi)^T (eq. 1)."""
    return np.array([*ned_to_body(vel_ned_mps, heading_rad), yaw_rate_radps])
