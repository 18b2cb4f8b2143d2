"""NMEA 0183 AIS (!AIVDM traffic, !AIVDO own ship) -> AIS contacts for the tracker. Pure: lines in, values out.

A direct AIS receiver (a dAISy-style box on a serial port, a network feed) gives the companion every
report itself, instead of through the autopilot's AIS_VESSEL, whose updates ArduPilot shares between
all MAVLink channels (README: AIS). Decoding is pyais's; this module assembles multi-part sentences,
counts what it cannot use, and turns reports into :class:`companion.link.decode.AisContact`, the same
value AIS_VESSEL gives, so both sources reach the tracker the same way.

- Position reports: types 1/2/3 (class A), 18/19 (class B), 27 (long range). Not available:
  SOG 102.3 kn (types 1-3, 18, 19; 63 kn in type 27), COG 360 deg (511 in type 27), heading 511,
  latitude 91, longitude 181. A report without a position is counted and dropped; without SOG or
  course it gives a position only (the track's velocity then comes from its history).
- Static data: type 5 (class A), 19 (class B, with a position), 24 part A (name) and part B
  (dimensions). Dimensions A (bow), B (stern), C (port), D (starboard) are the antenna's distances to
  the hull's sides: the hull is A+B long and C+D wide, its centre ((A-B)/2 ahead, (D-C)/2 to
  starboard) of the reported position (:func:`companion.link.decode.ais_hull`). All zero: not available.
- The UTC second of the fix (types 1-3, 18, 19; 60..63 = not available) dates the report:
  age = (UTC now - second - 0.5 s), wrapped into [-30, 30) s, clamped at 0 (the fix lies within that
  second). An age above ``MAX_AGE_S`` (or more than ``MAX_AHEAD_S`` ahead) cannot be told from a clock
  error: it is counted as undated and 0 is used.
- !AIVDO is our own ship's transponder: never a contact (its MMSI is remembered and ignored in !AIVDM).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pyais.exceptions import InvalidNMEAMessageException, UnknownMessageException
from pyais.messages import AISSentence

from companion.link.decode import AisContact, Rejected, ais_hull, clamped_dimensions
from companion.link.settings import LinkSettings
from companion.tracking import cog_sog_velocity

MPS_PER_KNOT = 1852.0 / 3600.0
SOG_NOT_AVAILABLE_KN = 102.3          # types 1-3, 18, 19 (1023 in 0.1 kn)
SOG_NOT_AVAILABLE_KN_27 = 63.0        # type 27 (6 bits of 1 kn)
COG_NOT_AVAILABLE_DEG = 360.0         # types 1-3, 18, 19 (3600 in 0.1 deg)
COG_NOT_AVAILABLE_DEG_27 = 511.0      # type 27 (9 bits of 1 deg)
HEADING_NOT_AVAILABLE = 511
LAT_NOT_AVAILABLE_DEG = 91.0
LON_NOT_AVAILABLE_DEG = 181.0
SECOND_NOT_AVAILABLE = 60             # 60 n/a, 61 manual, 62 dead reckoning, 63 inoperative
MAX_AGE_S = 20.0                      # older by the UTC second than this: taken as a clock error
MAX_AHEAD_S = 2.0                     # a fix this far "ahead" of our UTC is clock jitter; further is an error
POSITION_TYPES = frozenset({1, 2, 3, 18, 19, 27})
STATIC_TYPES = frozenset({5, 19, 24})
MAX_PENDING_GROUPS = 16               # multi-part groups waiting for fragments; the oldest goes first


@dataclass(frozen=True, slots=True)
class AisPosition:
    """A decoded position report: degrees, m/s, rad clockwise from north; None where not available."""

    mmsi: int
    msg_type: int
    own_ship: bool
    lat_deg: float
    lon_deg: float
    sog_mps: float | None
    cog_rad: float | None
    heading_rad: float | None
    utc_second: int | None
    accurate: bool = True            # position accuracy bit: 1 = high (<= 10 m), 0 = low (> 10 m)


@dataclass(frozen=True, slots=True)
class AisStatic:
    """Decoded static data: name, and (bow, stern, port, starboard) in m, each None if not given."""

    mmsi: int
    msg_type: int
    own_ship: bool
    name: str | None
    dimensions_m: tuple[int, int, int, int] | None


def _float(value) -> float:
    return float(value)


def position_of(msg, own_ship: bool) -> AisPosition:
    """A pyais position message (types 1/2/3/18/19/27) in SI; raises :class:`Rejected` without a position."""
    t = int(msg.msg_type)
    lat, lon = _float(msg.lat), _float(msg.lon)
    if lat == LAT_NOT_AVAILABLE_DEG or not -90.0 <= lat <= 90.0:
        raise Rejected("lat", lat)
    if lon == LON_NOT_AVAILABLE_DEG or not -180.0 <= lon <= 180.0:
        raise Rejected("lon", lon)
    sog_na, cog_na = (SOG_NOT_AVAILABLE_KN_27, COG_NOT_AVAILABLE_DEG_27) if t == 27 else \
        (SOG_NOT_AVAILABLE_KN, COG_NOT_AVAILABLE_DEG)
    sog_kn, cog_deg = _float(msg.speed), _float(msg.course)
    sog = None if sog_kn >= sog_na - 1e-6 else sog_kn * MPS_PER_KNOT
    cog = None if cog_deg >= cog_na - 1e-6 or cog_deg >= 360.0 else math.radians(cog_deg)
    heading = getattr(msg, "heading", None)
    heading_rad = None if heading is None or int(heading) >= 360 else math.radians(int(heading))
    second = getattr(msg, "second", None)
    utc_second = None if second is None or int(second) >= SECOND_NOT_AVAILABLE else int(second)
    return AisPosition(int(msg.mmsi), t, own_ship, lat, lon, sog, cog, heading_rad, utc_second,
                       bool(getattr(msg, "accuracy", True)))


def static_of(msg, own_ship: bool) -> AisStatic | None:
    """A pyais static message (types 5, 19, 24 A/B) as :class:`AisStatic`; None if it carries neither field."""
    name = getattr(msg, "shipname", None)
    name = name.strip().rstrip("@").strip() or None if isinstance(name, str) else None
    dims = None
    if all(getattr(msg, k, None) is not None for k in ("to_bow", "to_stern", "to_port", "to_starboard")):
        d = (int(msg.to_bow), int(msg.to_stern), int(msg.to_port), int(msg.to_starboard))
        dims = d if any(d) else None
    if name is None and dims is None:
        return None
    return AisStatic(int(msg.mmsi), int(msg.msg_type), own_ship, name, dims)


def report_age_s(utc_second: int | None, utc_now_s: float | None) -> tuple[float, bool]:
    """(age of the fix in s, whether the UTC second was usable) from the report's second and UTC now."""
    if utc_second is None or utc_now_s is None:
        return 0.0, False
    age = (utc_now_s - utc_second - 0.5 + 30.0) % 60.0 - 30.0
    if age > MAX_AGE_S or age < -MAX_AHEAD_S:
        return 0.0, False
    return max(0.0, age), True


@dataclass
class NmeaAisParser:
    """Assembles and decodes NMEA lines; :attr:`counters` says what became of each line.

    Multi-part sentences are grouped by (talker + formatter, sequential id, channel, fragment count);
    fragments may come in any order; a group that never completes is dropped once ``MAX_PENDING_GROUPS``
    newer ones wait, or when a fragment it already holds comes again (the id was reused).
    """

    counters: dict[str, int] = field(default_factory=dict)
    _pending: dict[tuple, list] = field(default_factory=dict)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def feed(self, line: bytes | str) -> list[AisPosition | AisStatic]:
        """One line (with or without CR LF) -> what it completes (nothing, or one decoded report)."""
        raw = line.encode("ascii", "replace") if isinstance(line, str) else bytes(line)
        raw = raw.strip()
        if not raw:
            return []
        self.count("lines")
        start = raw.find(b"!")
        if start < 0 or raw[start + 3:start + 6] not in (b"VDM", b"VDO"):
            self.count("not_ais")       # other NMEA ($GPGGA, ...) or noise
            return []
        try:
            s = AISSentence(raw[start:])
        except (InvalidNMEAMessageException, UnknownMessageException, ValueError, IndexError):
            self.count("malformed")
            return []
        if not s.is_valid:
            self.count("bad_checksum")
            return []
        if s.frag_cnt == 1:
            return self._decode([s])
        key = (s.talker, s.type, s.seq_id, s.channel, s.frag_cnt)
        parts = self._pending.get(key)
        if not 1 <= s.frag_num <= s.frag_cnt:
            self.count("malformed")
            return []
        if parts is not None and parts[s.frag_num - 1] is not None:   # this group id was reused: start over
            self.count("fragments_dropped", sum(p is not None for p in parts))
            parts = None
        if parts is None:
            parts = [None] * s.frag_cnt
        parts[s.frag_num - 1] = s
        self._pending.pop(key, None)
        if all(p is not None for p in parts):
            return self._decode(parts)
        self._pending[key] = parts
        while len(self._pending) > MAX_PENDING_GROUPS:
            old = next(iter(self._pending))
            self.count("fragments_dropped", sum(p is not None for p in self._pending.pop(old)))
        return []

    def _decode(self, parts: list) -> list[AisPosition | AisStatic]:
        own = parts[0].type == "VDO"
        try:
            sentence = parts[0] if len(parts) == 1 else AISSentence.assemble_from_iterable(parts)
            msg = sentence.decode()
        except Exception:  # noqa: BLE001 - pyais raises many kinds on truncated or odd payloads
            self.count("undecodable")
            return []
        t = int(msg.msg_type)
        out: list[AisPosition | AisStatic] = []
        if t in POSITION_TYPES:
            try:
                out.append(position_of(msg, own))
            except Rejected as exc:
                self.count(f"not_available.{exc.field}")
            except (TypeError, ValueError):
                self.count("undecodable")
        if t in STATIC_TYPES:
            st = static_of(msg, own)
            if st is not None:
                out.append(st)
        if t not in POSITION_TYPES and t not in STATIC_TYPES:
            self.count(f"ignored_type.{t}")
        self.count("decoded" if out else "decoded_unused")
        return out


@dataclass
class NmeaAisContacts:
    """Static data per MMSI, and positions turned into :class:`AisContact` with the latest dimensions.

    Own-ship reports (!AIVDO) set :attr:`own_mmsi` and never become contacts; nor does an !AIVDM of
    that MMSI (our own transponder's reports repeated by a base station).
    """

    settings: LinkSettings
    dimensions_m: dict[int, tuple[int, int, int, int]] = field(default_factory=dict)
    names: dict[int, str] = field(default_factory=dict)
    own_mmsi: int | None = None
    counters: dict[str, int] = field(default_factory=dict)

    def count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def update(self, item: AisPosition | AisStatic, utc_now_s: float | None) -> AisContact | None:
        """Take one decoded item; a contact for a traffic position report, else None."""
        if item.own_ship:
            self.own_mmsi = item.mmsi
            self.count("own_ship")
            return None
        if item.mmsi == self.own_mmsi:
            self.count("own_ship_repeated")
            return None
        if isinstance(item, AisStatic):
            if item.dimensions_m is not None:
                self.dimensions_m[item.mmsi] = item.dimensions_m
            if item.name is not None:
                self.names[item.mmsi] = item.name
            return None
        if item.mmsi <= 0:
            self.count("bad_mmsi")
            return None
        age, dated = report_age_s(item.utc_second, utc_now_s)
        self.count("dated_by_utc_second" if dated else "undated")
        return contact_of(item, self.dimensions_m.get(item.mmsi), self.settings, age)


def contact_of(p: AisPosition, dimensions_m: tuple[int, int, int, int] | None, settings: LinkSettings,
               age_s: float) -> AisContact:
    """The same :class:`AisContact` an AIS_VESSEL of this report gives (decode.decode_ais_vessel)."""
    vel = cov = None
    if p.sog_mps is not None:
        if p.sog_mps > settings.max_speed_mps:
            raise Rejected("speed", p.sog_mps)
        if p.cog_rad is not None:
            course, sigma = p.cog_rad, math.radians(settings.ais_cog_sigma_deg)
        elif p.heading_rad is not None:
            course, sigma = p.heading_rad, math.radians(settings.ais_heading_as_course_sigma_deg)
        else:
            course = None
        if course is not None:
            vel, cov = cog_sog_velocity(course, p.sog_mps, sigma, settings.ais_sog_sigma_mps)
    clamped = False
    if dimensions_m is not None:
        offset, r = ais_hull(*dimensions_m, p.heading_rad is not None, settings.ais_default_hull_radius_m)
        clamped = clamped_dimensions(*dimensions_m)[4]
    else:
        offset, r = np.zeros(2), settings.ais_default_hull_radius_m
    return AisContact(p.mmsi, p.lat_deg, p.lon_deg, p.heading_rad, vel, cov, offset, r,
                      r + settings.ais_safety_margin_m, age_s, clamped, p.accurate)
