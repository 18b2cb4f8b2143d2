"""COLREGs rule layer for the band sigma < d <= d_CR of Algorithm 1 (rules 7, 13-17).

The layer does not keep the discs apart: the avoidance QP (eq. 11) is always solved beneath
it. It only turns the desired velocity U (the capped direction to the target) into a biased
U' of the same speed, so the QP's closest safe velocity follows the rules of the road:

- :func:`assess` gives every moving contact a :data:`Role`, latched until the contact is past
  and clear (range opening and disc separation >= ``clear_separation_m``), so roles do not
  flicker as the geometry changes during the manoeuvre. Static contacts get no role. A latched role
  outlasts its contact reading slower than ``static_speed_mps`` until a second reading (a new velocity,
  that is a new report) confirms the stop, or for ``stopped_role_hold_s`` at most (30 s by default; 0: the paper's layer):
  one AIS speed report far in the tail can read a moving vessel stopped until the next report
  (fast-11-05956).
- :func:`manoeuvre` rotates U to starboard (clockwise from north, positive angles) for
  give-way (rules 15-16), head-on (rule 14) and a stand-on vessel whose own action Rule 17
  now allows; away from the overtaken vessel when overtaking (rule 13); not at all for
  stand-on. The alteration is at least ``min_alteration_deg`` ("substantial", rule 16) and the
  smallest step that clears the CPA; give-way for a crossing vessel must also pass astern.

Symmetric encounters (head-on pairs, n vessels converging on one point) cannot deadlock
on the rule layer: every vessel in them has at least one contact on its starboard bow or dead
ahead (give-way or head-on), so every vessel turns the same way, to starboard, and the
symmetric meeting becomes a roundabout.

Geometry: local NED, bearings and headings clockwise from north, relative bearing in (-pi, pi]
positive to starboard. Distances in settings are disc-edge clearances (as d_CR and sigma).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numba
import numpy as np

from companion.config import spec
from companion.guidance.risk import time_to_contact_s
from companion.obstacle import Obstacle
from companion.geometry import rotate, wrap_pi
from companion.records import fast_init

Role = Literal["none", "head_on", "give_way", "stand_on", "stand_on_acting", "overtaking", "overtaken"]
"""Own vessel's role toward one contact.

none: no risk of collision, or a static obstacle (the QP alone handles it). head_on: rule 14,
both alter to starboard. give_way: rule 15, the contact is on own starboard side; rule 16
manoeuvre. stand_on: rule 15/17(a)(i), keep course and speed. stand_on_acting: a stand-on or
overtaken vessel whose give-way vessel has failed to act (rule 17(a)(ii)); turns to starboard.
overtaking: rule 13, own vessel keeps out of the way of the vessel it overtakes. overtaken:
the contact overtakes own vessel; stand on as in rule 17.
"""

MANOEUVRING_ROLES = frozenset({"head_on", "give_way", "stand_on_acting", "overtaking"})


@dataclass(frozen=True, slots=True, kw_only=True)
class ColregsSettings:
    """Config section ``[colregs]``."""

    enabled: bool = spec(True, doc="false: U' = U, every role none")
    static_speed_mps: float = spec(0.05, unit="m/s", lo=0.0,
                                   doc="contacts slower than this are static obstacles: no role")
    stopped_role_hold_s: float = spec(30.0, unit="s", lo=0.0,
                                      doc="a contact with a latched role that reads slower than static_speed_mps "
                                          "keeps the role until a second reading confirms it, at most this long "
                                          "(0: released at once, the paper's layer; README: Rule layer)")
    head_on_half_angle_deg: float = spec(10.0, unit="deg", lo=0.0, hi=45.0,
                                         doc="rule 14: contact within this of own bow on a reciprocal course within this")
    overtaking_abaft_deg: float = spec(112.5, unit="deg", lo=90.0, hi=180.0,
                                       doc="rule 13: coming up from more than this off the other's bow (22.5 deg abaft the beam)")
    risk_clearance_m: float = spec(3.0, unit="m", lo=0.0,
                                   doc="rule 7: risk of collision if the disc clearance at CPA is below this")
    risk_tcpa_s: float = spec(60.0, unit="s", lo=0.0, lo_open=True,
                              doc="rule 7: ... and the CPA is within this horizon")
    clear_separation_m: float = spec(6.0, unit="m", lo=0.0,
                                     doc="past and clear (role released): range opening and disc separation above this")
    min_alteration_deg: float = spec(30.0, unit="deg", lo=0.0, hi=90.0,
                                     doc="rule 16: smallest course alteration, large enough to be readily apparent")
    max_alteration_deg: float = spec(90.0, unit="deg", lo=0.0, hi=150.0,
                                     doc="largest course alteration the layer asks for")
    alteration_step_deg: float = spec(5.0, unit="deg", lo=0.1, hi=45.0,
                                      doc="search step from min to max alteration")
    stand_on_patience_s: float = spec(10.0, unit="s", lo=0.0,
                                      doc="rule 17: time the give-way vessel has to improve the CPA")
    give_way_improvement_m: float = spec(1.0, unit="m", lo=0.0,
                                         doc="rule 17: CPA gain over the patience that counts as the other acting")
    stand_on_act_separation_m: float = spec(2.0, unit="m", lo=0.0,
                                            doc="rule 17: disc separation below which the stand-on vessel acts anyway")

    def __post_init__(self) -> None:
        if self.min_alteration_deg > self.max_alteration_deg:
            raise ValueError("min_alteration_deg must not exceed max_alteration_deg")


@fast_init
@dataclass(frozen=True, slots=True)
class ContactMemory:
    """What assess remembers of one contact: the latched role, when it began (s), the CPA
    distance (m, centre to centre) then, whether Rule 17 own action has been taken, and since when (s)
    the contact has read slower than static_speed_mps (None: it has not) with the velocity (NED, m/s) it read
    then (a different one later is a second reading), and its speed (m/s) when the role began."""

    role: Role
    since_s: float
    dcpa_at_start_m: float
    acting: bool = False
    slow_since_s: float | None = None
    slow_vel_ned_mps: tuple[float, float] | None = None
    start_speed_mps: float = math.inf


@fast_init
@dataclass(frozen=True, slots=True)
class ColregsMemory:
    """Per-ident contact memory (read-only mapping; assess returns a new one)."""

    contacts: Mapping[str, ContactMemory] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "contacts", MappingProxyType(dict(self.contacts)))


_set_contacts = ColregsMemory.__dict__["contacts"].__set__   # its slot's store


def _memory_of(contacts: dict[str, ContactMemory]) -> ColregsMemory:
    """ColregsMemory(contacts) for a dict assess built and no one else holds: its read-only view without the copy
    __post_init__ makes of a caller's mapping (once a step: a third of the constructor's cost)."""
    memory = object.__new__(ColregsMemory)
    _set_contacts(memory, MappingProxyType(contacts))
    return memory


# -- geometry -------------------------------------------------------------------------------
def cpa(own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray, other_pos_ned_m: np.ndarray,
        other_vel_ned_mps: np.ndarray) -> tuple[float, float]:
    """Closest point of approach (dcpa_m, tcpa_s), centre to centre, straight-line motion.

    tcpa_s < 0: the closest approach is past (range opening); dcpa_m is then the present
    range (the distance at max(tcpa, 0)). No relative motion: tcpa 0, dcpa the present range.
    """
    # plain floats: called some 40 times a pilot step, where numpy's per-call cost dominated
    return _cpa_xy(float(own_pos_ned_m[0]), float(own_pos_ned_m[1]), float(own_vel_ned_mps[0]),
                   float(own_vel_ned_mps[1]), float(other_pos_ned_m[0]), float(other_pos_ned_m[1]),
                   float(other_vel_ned_mps[0]), float(other_vel_ned_mps[1]))


def _cpa_xy(own_n: float, own_e: float, own_vn: float, own_ve: float, oth_n: float, oth_e: float, oth_vn: float,
            oth_ve: float) -> tuple[float, float]:
    """:func:`cpa` on plain floats (NED components)."""
    rx, ry = oth_n - own_n, oth_e - own_e
    vx, vy = oth_vn - own_vn, oth_ve - own_ve
    vv = vx * vx + vy * vy
    tcpa = 0.0 if vv < 1e-12 else -(rx * vx + ry * vy) / vv
    t = max(tcpa, 0.0)
    return math.hypot(rx + vx * t, ry + vy * t), tcpa


def bearing_rad(from_pos_ned_m: np.ndarray, to_pos_ned_m: np.ndarray) -> float:
    """True bearing (rad, clockwise from north) of to_pos seen from from_pos."""
    return math.atan2(to_pos_ned_m[1] - from_pos_ned_m[1], to_pos_ned_m[0] - from_pos_ned_m[0])


def relative_bearing_rad(own_pos_ned_m: np.ndarray, own_heading_rad: float, other_pos_ned_m: np.ndarray) -> float:
    """Bearing of the other off own bow, in (-pi, pi], positive to starboard."""
    return wrap_pi(bearing_rad(own_pos_ned_m, other_pos_ned_m) - own_heading_rad)


def rotate_starboard(vec_ned: np.ndarray, angle_rad: float) -> np.ndarray:
    """vec (2,) turned clockwise seen from above (to starboard) by angle_rad; same length."""
    return np.array(rotate(float(vec_ned[0]), float(vec_ned[1]), angle_rad))


def _course_rad(vel_ned_mps: np.ndarray) -> float:
    return math.atan2(vel_ned_mps[1], vel_ned_mps[0])


# -- one function per rule ------------------------------------------------------------------
def rule_7_risk_of_collision(settings: ColregsSettings, own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray,
                             other_pos_ned_m: np.ndarray, other_vel_ned_mps: np.ndarray, radii_sum_m: float) -> bool:
    """Rule 7: risk exists if the CPA comes within risk_tcpa_s with disc clearance below risk_clearance_m."""
    dcpa, tcpa = cpa(own_pos_ned_m, own_vel_ned_mps, other_pos_ned_m, other_vel_ned_mps)
    return _rule_7_at_cpa(settings, dcpa, tcpa, radii_sum_m)


def _rule_7_at_cpa(settings: ColregsSettings, dcpa_m: float, tcpa_s: float, radii_sum_m: float) -> bool:
    """Rule 7's test on a CPA already computed (:func:`cpa`'s dcpa_m, tcpa_s)."""
    return 0.0 < tcpa_s <= settings.risk_tcpa_s and dcpa_m - radii_sum_m < settings.risk_clearance_m


def rule_13_overtaking(settings: ColregsSettings, own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray,
                       other_pos_ned_m: np.ndarray, other_vel_ned_mps: np.ndarray) -> bool:
    """Rule 13: own vessel is overtaking the other — it comes up from more than
    overtaking_abaft_deg off the other's course (22.5 deg abaft her beam), faster, closing."""
    other_speed = math.hypot(*other_vel_ned_mps)
    if other_speed <= 0.0 or math.hypot(*own_vel_ned_mps) <= other_speed:
        return False
    off_bow = abs(relative_bearing_rad(other_pos_ned_m, _course_rad(other_vel_ned_mps), own_pos_ned_m))
    r = np.asarray(other_pos_ned_m, float) - np.asarray(own_pos_ned_m, float)
    closing = float(r @ (np.asarray(other_vel_ned_mps, float) - np.asarray(own_vel_ned_mps, float))) < 0.0
    return off_bow > math.radians(settings.overtaking_abaft_deg) and closing


def rule_14_head_on(settings: ColregsSettings, own_pos_ned_m: np.ndarray, own_heading_rad: float,
                    other_pos_ned_m: np.ndarray, other_vel_ned_mps: np.ndarray) -> bool:
    """Rule 14: reciprocal or nearly reciprocal courses, each vessel ahead of the other
    (all three within head_on_half_angle_deg), so the test gives the same answer from both ships."""
    tol = math.radians(settings.head_on_half_angle_deg)
    other_course = _course_rad(other_vel_ned_mps)
    ahead = abs(relative_bearing_rad(own_pos_ned_m, own_heading_rad, other_pos_ned_m)) <= tol
    own_ahead_of_other = abs(relative_bearing_rad(other_pos_ned_m, other_course, own_pos_ned_m)) <= tol
    reciprocal = abs(wrap_pi(other_course - own_heading_rad - math.pi)) <= tol
    return ahead and own_ahead_of_other and reciprocal


def rule_15_crossing(own_pos_ned_m: np.ndarray, own_heading_rad: float,
                     other_pos_ned_m: np.ndarray) -> Literal["give_way", "stand_on"]:
    """Rule 15: the vessel with the other on her starboard side keeps out of the way.
    Dead ahead (bearing 0) counts as starboard: when in doubt, give way."""
    return "give_way" if relative_bearing_rad(own_pos_ned_m, own_heading_rad, other_pos_ned_m) >= 0.0 else "stand_on"


def _alteration_rad(settings: ColregsSettings, desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray,
                    other_pos_ned_m: np.ndarray, other_vel_ned_mps: np.ndarray, radii_sum_m: float,
                    side: int, pass_astern: bool) -> float:
    """Smallest alteration from min to max (signed by side: +1 starboard, -1 port) whose
    velocity clears the CPA (and, if pass_astern, leaves own astern of the other at CPA)."""
    lo, hi = math.radians(settings.min_alteration_deg), math.radians(settings.max_alteration_deg)
    step = math.radians(settings.alteration_step_deg)
    n = int(math.floor((hi - lo) / step + 1e-9))
    angle, decided = _alteration_search(
        float(desired_vel_ned_mps[0]), float(desired_vel_ned_mps[1]), float(own_pos_ned_m[0]), float(own_pos_ned_m[1]),
        float(other_pos_ned_m[0]), float(other_pos_ned_m[1]), float(other_vel_ned_mps[0]),
        float(other_vel_ned_mps[1]), float(radii_sum_m), side, pass_astern, lo, hi, step, n,
        float(settings.risk_tcpa_s), float(settings.risk_clearance_m), _REFINE_ITERATIONS)
    if decided:
        return angle
    return _alteration_rad_python(settings, desired_vel_ned_mps, own_pos_ned_m, other_pos_ned_m, other_vel_ned_mps,
                                  radii_sum_m, side, pass_astern, lo, hi, step, n)


def _alteration_rad_python(settings, desired_vel_ned_mps, own_pos_ned_m, other_pos_ned_m, other_vel_ned_mps,
                           radii_sum_m, side, pass_astern, lo, hi, step, n) -> float:
    """The search of :func:`_alteration_rad` in Python over :func:`_clears` (its definition; the
    compiled twin :func:`_alteration_search` hands over to it at a clearance tie)."""
    dx, dy = float(desired_vel_ned_mps[0]), float(desired_vel_ned_mps[1])
    # as plain-float pairs once: the search below evaluates the CPA some 20 times
    own = (float(own_pos_ned_m[0]), float(own_pos_ned_m[1]))
    other = (float(other_pos_ned_m[0]), float(other_pos_ned_m[1]))
    other_vel = (float(other_vel_ned_mps[0]), float(other_vel_ned_mps[1]))

    def clears(a: float) -> bool:
        v = rotate(dx, dy, side * a)
        return _clears(settings, v, own, other, other_vel, radii_sum_m, pass_astern)

    prev = None
    for a in [lo + i * step for i in range(n + 1)] + [hi]:
        if clears(a):
            if prev is None:
                return side * a
            # Refine between the last failing and the first clearing step, so the alteration is
            # continuous in the geometry: a 5 deg jump in U' kicks the PD loop's sway force to its limit.
            bad, good = prev, a
            for _ in range(_REFINE_ITERATIONS):
                mid = 0.5 * (bad + good)
                bad, good = (bad, mid) if clears(mid) else (mid, good)
            return side * good
        prev = a
    return side * hi


_REFINE_ITERATIONS = 6  # 5 deg / 2^6 = 0.08 deg
_TIE_M = 1e-9  # a CPA clearance this close to risk_clearance_m is decided in Python (hypot may differ by 1 ulp)


@numba.njit(cache=True)
def _alteration_search(dx, dy, own_n, own_e, oth_n, oth_e, ovx, ovy, radii, side, pass_astern, lo, hi, step, n,
                       risk_tcpa_s, risk_clearance_m, refine):  # pragma: no cover (compiled)
    """:func:`_alteration_rad_python` compiled, the same float operations on the same grid:
    (signed angle rad, decided). Not decided when a CPA clearance came within _TIE_M of
    risk_clearance_m, where numba's hypot and CPython's may round apart; the caller then
    runs the Python search."""
    rx, ry = oth_n - own_n, oth_e - own_e
    prev = 0.0
    have_prev = False
    for i in range(n + 2):
        a = lo + i * step if i <= n else hi
        c = _clears_code(dx, dy, side * a, rx, ry, own_n, own_e, oth_n, oth_e, ovx, ovy, radii, pass_astern,
                         risk_tcpa_s, risk_clearance_m)
        if c < 0:
            return 0.0, False
        if c == 1:
            if not have_prev:
                return side * a, True
            bad, good = prev, a
            for _ in range(refine):
                mid = 0.5 * (bad + good)
                c = _clears_code(dx, dy, side * mid, rx, ry, own_n, own_e, oth_n, oth_e, ovx, ovy, radii,
                                 pass_astern, risk_tcpa_s, risk_clearance_m)
                if c < 0:
                    return 0.0, False
                if c == 1:
                    good = mid
                else:
                    bad = mid
            return side * good, True
        prev, have_prev = a, True
    return side * hi, True


@numba.njit(cache=True)
def _clears_code(dx, dy, angle, rx, ry, own_n, own_e, oth_n, oth_e, ovx, ovy, radii, pass_astern,
                 risk_tcpa_s, risk_clearance_m):  # pragma: no cover (compiled)
    """:func:`_clears` of U turned by angle (geometry.rotate, colregs.cpa inlined): 1 clears, 0 not, -1 tie."""
    co, si = math.cos(angle), math.sin(angle)
    vn, ve = co * dx - si * dy, si * dx + co * dy
    vx, vy = ovx - vn, ovy - ve
    vv = vx * vx + vy * vy
    tcpa = 0.0 if vv < 1e-12 else -(rx * vx + ry * vy) / vv
    if tcpa <= 0.0 or tcpa > risk_tcpa_s:
        return 1
    t = max(tcpa, 0.0)
    gap = math.hypot(rx + vx * t, ry + vy * t) - radii
    if abs(gap - risk_clearance_m) <= _TIE_M:
        return -1
    if gap < risk_clearance_m:
        return 0
    if pass_astern:
        rel_x = (own_n + vn * tcpa) - (oth_n + ovx * tcpa)
        rel_y = (own_e + ve * tcpa) - (oth_e + ovy * tcpa)
        return 1 if rel_x * ovx + rel_y * ovy <= 0.0 else 0
    return 1


def _clears(settings: ColregsSettings, v: np.ndarray, own_pos_ned_m: np.ndarray, other_pos_ned_m: np.ndarray,
            other_vel_ned_mps: np.ndarray, radii_sum_m: float, pass_astern: bool) -> bool:
    """Own velocity v leaves no risk with the other (opening, beyond the horizon, or CPA
    clearance reached) and, if pass_astern, keeps own astern of the other at CPA."""
    dcpa, tcpa = cpa(own_pos_ned_m, v, other_pos_ned_m, other_vel_ned_mps)
    if tcpa <= 0.0 or tcpa > settings.risk_tcpa_s:
        return True
    if dcpa - radii_sum_m < settings.risk_clearance_m:
        return False
    if pass_astern:
        ovx, ovy = float(other_vel_ned_mps[0]), float(other_vel_ned_mps[1])
        rel_x = (own_pos_ned_m[0] + v[0] * tcpa) - (other_pos_ned_m[0] + ovx * tcpa)
        rel_y = (own_pos_ned_m[1] + v[1] * tcpa) - (other_pos_ned_m[1] + ovy * tcpa)
        return float(rel_x * ovx + rel_y * ovy) <= 0.0  # own not ahead of the other's bow at CPA
    return True


def rule_16_give_way(settings: ColregsSettings, desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray,
                     other_pos_ned_m: np.ndarray, other_vel_ned_mps: np.ndarray, radii_sum_m: float) -> float:
    """Rule 16 (with 15): early, substantial alteration to starboard, passing astern of the
    crossing vessel. Returns the alteration (rad, >= min_alteration_deg, positive = starboard)."""
    return _alteration_rad(settings, desired_vel_ned_mps, own_pos_ned_m, other_pos_ned_m, other_vel_ned_mps,
                           radii_sum_m, side=+1, pass_astern=True)


def rule_17_stand_on(settings: ColregsSettings, memory: ContactMemory, dcpa_m: float, separation_m: float,
                     t_s: float) -> bool:
    """Rule 17: True once own action is allowed — the give-way vessel has not improved the CPA by
    give_way_improvement_m within stand_on_patience_s, or the disc separation is below
    stand_on_act_separation_m. Latched by the caller. The action itself is a turn to starboard
    (17(c): never to port for a vessel on own port side), see :func:`manoeuvre`."""
    if memory.acting or separation_m < settings.stand_on_act_separation_m:
        return True
    failed_to_act = dcpa_m < memory.dcpa_at_start_m + settings.give_way_improvement_m
    return t_s - memory.since_s >= settings.stand_on_patience_s and failed_to_act


def rule_17_act_in_time(role: Role, own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray, ob: Obstacle,
                        radii_sum_m: float, act_time_s: float, own_max_speed_mps: float) -> bool:
    """Rule 17(a)(ii)/(b) in time: True when the discs would touch within act_time_s at constant
    velocities, or when an overtaking vessel is faster than our top speed (get out of its path)."""
    if role == "overtaken" and ob.speed_mps > own_max_speed_mps:
        return True
    return act_time_s > 0.0 and time_to_contact_s(own_pos_ned_m, own_vel_ned_mps, ob.pos_ned_m, ob.vel_ned_mps,
                                                  radii_sum_m) <= act_time_s


# -- classification and manoeuvre -----------------------------------------------------------
def _classify(settings: ColregsSettings, own_pos: np.ndarray, own_vel: np.ndarray, own_heading_rad: float,
              ob: Obstacle) -> Role:
    if rule_13_overtaking(settings, own_pos, own_vel, ob.pos_ned_m, ob.vel_ned_mps):
        return "overtaking"
    if rule_13_overtaking(settings, ob.pos_ned_m, ob.vel_ned_mps, own_pos, own_vel):
        return "overtaken"
    if rule_14_head_on(settings, own_pos, own_heading_rad, ob.pos_ned_m, ob.vel_ned_mps):
        return "head_on"
    return rule_15_crossing(own_pos, own_heading_rad, ob.pos_ned_m)


def assess(settings: ColregsSettings, memory: ColregsMemory, own_pos_ned_m: np.ndarray,
           own_vel_ned_mps: np.ndarray, own_heading_rad: float, obstacles: Sequence[Obstacle], t_s: float,
           *, own_disc_radius_m: float = 0.0, act_time_s: float = 0.0,
           own_max_speed_mps: float = math.inf, stacked=None,
           screened: tuple | None = None) -> tuple[dict[str, Role], ColregsMemory]:
    """Roles of own vessel toward every obstacle, and the memory for the next cycle.

    A contact with risk of collision (rule 7) is classified once (13 before 14 before 15) and
    keeps that role until past and clear; contacts no longer listed are forgotten.

    Rule 17 own action (issue 10), besides the patience of :func:`rule_17_stand_on`: a stand-on
    or overtaken vessel acts once the time to disc contact is at most ``act_time_s`` (17(a)(ii):
    the give-way vessel is not acting in time for our hull to keep clear), and at once when
    overtaken by a vessel faster than ``own_max_speed_mps`` (no speed of ours lets it pass
    clear; only getting out of its path does). Defaults: neither (the paper's rule layer).
    ``stacked``: (pos (k, 2), vel (k, 2), disc radius (k,)) of the obstacles if the caller has them.
    ``screened``: (speeds, disc separations, dcpa, tcpa) of the obstacles as lists, computed already by the caller
    with this function's operations (pilot._plan_screen, on CPython's hypot): the loop then reads them.
    """
    own_pos = np.asarray(own_pos_ned_m, float)
    own_vel = np.asarray(own_vel_ned_mps, float)
    roles: dict[str, Role] = {}
    kept: dict[str, ContactMemory] = {}
    if settings.enabled and len(obstacles) >= _VECTOR_MIN_CONTACTS:
        idents = [ob.ident for ob in obstacles]
        if len(set(idents)) == len(idents):  # (a repeated ident: the scalar loop, last one wins)
            roles = dict.fromkeys(idents, "none")
            idx = _maybe_roled(settings, memory, own_pos, own_vel, own_disc_radius_m, obstacles, stacked).tolist()
            obstacles = [obstacles[i] for i in idx]
            if screened is not None:
                screened = tuple([col[i] for i in idx] for col in screened)
    if screened is not None and settings.enabled:
        return _assess_screened(settings, memory, own_pos, own_vel, own_heading_rad, obstacles, t_s, own_disc_radius_m,
                                act_time_s, own_max_speed_mps, roles, screened)
    own_n, own_e, own_vn, own_ve = float(own_pos[0]), float(own_pos[1]), float(own_vel[0]), float(own_vel[1])
    for ob in obstacles:
        roles[ob.ident] = "none"
        if not settings.enabled:
            continue
        # each contact's components as plain floats once (ob.speed_mps, the separation and cpa on them)
        on, oe = float(ob.pos_ned_m[0]), float(ob.pos_ned_m[1])
        ovn, ove = float(ob.vel_ned_mps[0]), float(ob.vel_ned_mps[1])
        prior = memory.contacts.get(ob.ident)
        speed = math.hypot(ovn, ove)
        slow = speed < settings.static_speed_mps
        if slow or (prior is not None and prior.slow_since_s is not None):
            prior = _slow_memory(settings, prior, slow, t_s, ovn, ove)
            if slow and prior is None:
                continue
        radii = own_disc_radius_m + ob.disc_radius_m
        separation = math.hypot(on - own_n, oe - own_e) - radii
        dcpa, tcpa = _cpa_xy(own_n, own_e, own_vn, own_ve, on, oe, ovn, ove)
        if prior is not None and tcpa <= 0.0 and separation >= settings.clear_separation_m:
            continue  # past and clear: released
        prior = _contact_memory(settings, prior, ob, speed, own_pos, own_vel, own_heading_rad, t_s, dcpa, tcpa,
                                separation, radii, act_time_s, own_max_speed_mps)
        if prior is None:
            continue
        kept[ob.ident] = prior
        roles[ob.ident] = "stand_on_acting" if prior.acting else prior.role
    return roles, ColregsMemory(kept)


def assess_screened(settings: ColregsSettings, memory: ColregsMemory, own_pos_ned_m: np.ndarray,
                    own_vel_ned_mps: np.ndarray, own_heading_rad: float, obstacles: Sequence[Obstacle], t_s: float,
                    own_disc_radius_m: float, act_time_s: float, own_max_speed_mps: float, stacked,
                    screened: tuple) -> tuple[dict[str, Role], ColregsMemory]:
    """:func:`assess` with ``screened``, its arguments positional: the pilot's call every step, without the keyword
    handling (assess itself where it screens arrays first, from _VECTOR_MIN_CONTACTS contacts on, or is disabled)."""
    if not settings.enabled or len(obstacles) >= _VECTOR_MIN_CONTACTS:
        return assess(settings, memory, own_pos_ned_m, own_vel_ned_mps, own_heading_rad, obstacles, t_s,
                      own_disc_radius_m=own_disc_radius_m, act_time_s=act_time_s,
                      own_max_speed_mps=own_max_speed_mps, stacked=stacked, screened=screened)
    return _assess_screened(settings, memory, np.asarray(own_pos_ned_m, float), np.asarray(own_vel_ned_mps, float),
                            own_heading_rad, obstacles, t_s, own_disc_radius_m, act_time_s, own_max_speed_mps, {},
                            screened)


def _contact_memory(settings, prior, ob, speed_mps, own_pos, own_vel, own_heading_rad, t_s, dcpa, tcpa, separation,
                    radii, act_time_s, own_max_speed_mps):
    """A contact's role memory after this step (Rules 7 and 17), or None where no risk of collision starts
    (``speed_mps``: the contact's, as the caller's speed check read it)."""
    if prior is None:
        if not _rule_7_at_cpa(settings, dcpa, tcpa, radii):  # rule_7_risk_of_collision on the CPA above
            return None
        prior = ContactMemory(_classify(settings, own_pos, own_vel, own_heading_rad, ob), t_s, dcpa,
                              start_speed_mps=speed_mps)
    if prior.role in ("stand_on", "overtaken") and not prior.acting:
        if rule_17_stand_on(settings, prior, dcpa, separation, t_s) or rule_17_act_in_time(
                prior.role, own_pos, own_vel, ob, radii, act_time_s, own_max_speed_mps):
            prior = ContactMemory(prior.role, prior.since_s, prior.dcpa_at_start_m, True, prior.slow_since_s,
                                  prior.slow_vel_ned_mps, prior.start_speed_mps)
    return prior


_SAME_READING_MPS = 1e-9   # a track's velocity is constant between its reports (constant-velocity prediction)
# The hold is for a contact that read clearly underway when its role began: one whose speed hovers at the static
# threshold (a drifter under AIS speed noise) reads slow every other report, and a held role kept own giving way to
# it at 90 deg, 14 s in the emergency band and no arrival (tests/tiny_campaign.py's drifter at 0.05 m/s)
_HOLD_MIN_START_FACTOR = 2.0


def _slow_memory(settings, prior, slow, t_s, vn, ve):
    """The memory of a contact (velocity vn, ve m/s) after its speed check: ``prior`` (None: no role, it is
    static or new) with when and at what velocity it first read slower than static_speed_mps; None where the
    latched role ends (a second slow reading, or stopped_role_hold_s since the first, or a role begun at under
    _HOLD_MIN_START_FACTOR x static_speed_mps) or a contact without one reads static."""
    if not slow:
        if prior is not None and prior.slow_since_s is not None:
            return ContactMemory(prior.role, prior.since_s, prior.dcpa_at_start_m, prior.acting,
                                 start_speed_mps=prior.start_speed_mps)
        return prior
    if prior is None or settings.stopped_role_hold_s <= 0.0 \
            or prior.start_speed_mps < _HOLD_MIN_START_FACTOR * settings.static_speed_mps:
        return None
    if prior.slow_since_s is None:
        return ContactMemory(prior.role, prior.since_s, prior.dcpa_at_start_m, prior.acting, t_s, (vn, ve),
                             prior.start_speed_mps)
    first_n, first_e = prior.slow_vel_ned_mps
    if (t_s - prior.slow_since_s >= settings.stopped_role_hold_s
            or abs(vn - first_n) > _SAME_READING_MPS or abs(ve - first_e) > _SAME_READING_MPS):
        return None
    return prior


def _assess_screened(settings, memory, own_pos, own_vel, own_heading_rad, obstacles, t_s, own_disc_radius_m,
                     act_time_s, own_max_speed_mps, roles, screened):
    """The loop of :func:`assess` on each contact's speed, separation and CPA computed already (``screened``)."""
    kept: dict[str, ContactMemory] = {}
    static, clear = settings.static_speed_mps, settings.clear_separation_m
    prior_of = memory.contacts.get
    for ob, speed, separation, dcpa, tcpa in zip(obstacles, *screened):
        roles[ob.ident] = "none"
        prior = prior_of(ob.ident)
        slow = speed < static
        if slow or (prior is not None and prior.slow_since_s is not None):
            prior = _slow_memory(settings, prior, slow, t_s, float(ob.vel_ned_mps[0]), float(ob.vel_ned_mps[1]))
            if slow and prior is None:
                continue
        radii = own_disc_radius_m + ob.disc_radius_m
        if prior is None:
            if not _rule_7_at_cpa(settings, dcpa, tcpa, radii):
                continue  # no role and no risk (_contact_memory's own first test, asked before the call)
        elif tcpa <= 0.0 and separation >= clear:
            continue  # past and clear: released
        if prior is None or (not prior.acting and prior.role in _STANDING_ROLES):   # else _contact_memory keeps it
            prior = _contact_memory(settings, prior, ob, speed, own_pos, own_vel, own_heading_rad, t_s, dcpa, tcpa,
                                    separation, radii, act_time_s, own_max_speed_mps)
            if prior is None:
                continue
        kept[ob.ident] = prior
        roles[ob.ident] = "stand_on_acting" if prior.acting else prior.role
    return roles, _memory_of(kept)


_STANDING_ROLES = ("stand_on", "overtaken")   # the roles whose memory _contact_memory may change (rule 17 action)
_VECTOR_MIN_CONTACTS = 12  # from this many contacts on, assess screens them on arrays first
_SCREEN_TIE = 1e-9         # m, m/s: numpy's hypot and math's may round 1 ulp apart


def _maybe_roled(settings: ColregsSettings, memory: ColregsMemory, own_pos: np.ndarray, own_vel: np.ndarray,
                 own_disc_radius_m: float, obstacles: Sequence[Obstacle], stacked=None) -> np.ndarray:
    """Indices (ascending) of the contacts the loop of :func:`assess` may give a role: those it
    remembers, and those neither static nor free of rule 7 risk. The others get "none" from the
    loop for certain: rule 7's tcpa is the same arithmetic here (exact), and its clearance and the
    static speed are screened _SCREEN_TIE wide, so a contact on either threshold is kept and the
    loop decides it."""
    if stacked is None:
        stacked = (np.array([ob.pos_ned_m for ob in obstacles], dtype=float),
                   np.array([ob.vel_ned_mps for ob in obstacles], dtype=float),
                   np.array([ob.disc_radius_m for ob in obstacles], dtype=float))
    P, V, Rj = stacked
    keep = _risk_screen(P, V, Rj, float(own_disc_radius_m), float(own_pos[0]), float(own_pos[1]), float(own_vel[0]),
                        float(own_vel[1]), float(settings.risk_tcpa_s), float(settings.risk_clearance_m),
                        float(settings.static_speed_mps))
    if memory.contacts:
        keep |= np.array([ob.ident in memory.contacts for ob in obstacles])
    return np.flatnonzero(keep)


@numba.njit(cache=True)
def _risk_screen(P, V, Rj, own_R, own_n, own_e, own_vn, own_ve, risk_tcpa_s, risk_clearance_m,
                 static_speed_mps):  # pragma: no cover (compiled)
    """The screen of :func:`_maybe_roled` contact by contact: moving (not static) and rule 7 not ruled
    out (cpa's operations in its order; the hypot-based tests _SCREEN_TIE wide)."""
    k = P.shape[0]
    keep = np.zeros(k, dtype=np.bool_)
    for i in range(k):
        if not math.hypot(V[i, 0], V[i, 1]) >= static_speed_mps - _SCREEN_TIE:
            continue
        rx, ry = P[i, 0] - own_n, P[i, 1] - own_e
        vx, vy = V[i, 0] - own_vn, V[i, 1] - own_ve
        vv = vx * vx + vy * vy
        tcpa = 0.0 if vv < 1e-12 else -(rx * vx + ry * vy) / vv
        if not (0.0 < tcpa <= risk_tcpa_s):
            continue
        keep[i] = math.hypot(rx + vx * tcpa, ry + vy * tcpa) - (own_R + Rj[i]) < risk_clearance_m + _SCREEN_TIE
    return keep


_PAST_RELATIVE_SPEED_MPS = 0.05  # below this the pair moves as one: stalled, or running alongside
_RUNNING_SPEED_MPS = 0.1         # own speed above which matched velocities mean running alongside


def _past(own_pos: np.ndarray, own_vel_ned_mps: np.ndarray, ob: Obstacle) -> bool:
    """True once the CPA with ``ob`` is behind (tcpa <= 0) and the vessels really move relative
    to each other; a stalled pair keeps its bias, which is what breaks a symmetric deadlock."""
    rel_n = float(ob.vel_ned_mps[0]) - float(own_vel_ned_mps[0])
    rel_e = float(ob.vel_ned_mps[1]) - float(own_vel_ned_mps[1])
    if math.hypot(rel_n, rel_e) < _PAST_RELATIVE_SPEED_MPS:
        # Matched velocities: stalled nose to nose (keep the bias), or running alongside the
        # other at its own speed, where the turn only keeps own ahead of it (drop the bias and
        # let the QP take the velocity closest to the target's: slower, astern of it).
        return math.hypot(own_vel_ned_mps[0], own_vel_ned_mps[1]) > _RUNNING_SPEED_MPS
    return cpa(own_pos, own_vel_ned_mps, ob.pos_ned_m, ob.vel_ned_mps)[1] <= 0.0


def manoeuvre(settings: ColregsSettings, desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray,
              own_vel_ned_mps: np.ndarray, own_heading_rad: float, obstacles: Sequence[Obstacle],
              roles: Mapping[str, Role], *, own_disc_radius_m: float = 0.0,
              slacken_for_port_crossers: bool = False, stacked=None) -> np.ndarray:
    """U' (2,): desired_vel rotated for the rules, same speed (the cap of U is kept).

    ``slacken_for_port_crossers`` (the velocity-obstacle method): a stand-on vessel acting under
    Rule 17 toward a crosser on its port side that no starboard turn up to max_alteration clears
    asks for the smallest alteration only; the constraint beneath then slows own down.

    Each manoeuvring contact asks for an alteration; any starboard request wins and the
    largest is taken (starboard is the common direction of every rule); only when all requests
    are to port (overtaking a vessel that is on own starboard bow) the largest port one.
    A contact whose closest approach is already past (range not closing at a real relative
    speed) asks for nothing, even while its role is still held: otherwise a vessel abeam at a
    steady range keeps own turned away for as long as the range does not open.
    ``stacked``: (pos (k, 2), vel (k, 2), disc radius (k,)) of the obstacles if the caller has them; the
    loop below then runs compiled (:func:`_manoeuvre_turn`, the same operations; a tie goes back to it).
    """
    desired = np.asarray(desired_vel_ned_mps, float)
    d = desired.tolist()     # plain floats (the same values), not numpy scalars
    if not settings.enabled or math.hypot(d[0], d[1]) < 1e-9:
        return desired.copy()
    own_pos = np.asarray(own_pos_ned_m, float)
    if stacked is not None and COMPILED_MANOEUVRE:
        code, role_of = _MANOEUVRE_CODE.get, roles.get
        codes = [code(role_of(ob.ident, "none"), 0) for ob in obstacles]
        if not any(codes):
            return desired.copy()
        lo, hi, step, n, risk_tcpa, risk_clear = _turn_constants(settings)
        P, V, R = stacked
        p, v = own_pos.tolist(), np.asarray(own_vel_ned_mps, float).tolist()
        turned = np.empty(2)
        status = _manoeuvre_turn_into(
            turned, d[0], d[1], p[0], p[1], v[0], v[1], float(own_heading_rad), P, V, R,
            np.array(codes, dtype=np.int64), float(own_disc_radius_m), bool(slacken_for_port_crossers), lo, hi, step,
            n, risk_tcpa, risk_clear, _REFINE_ITERATIONS)
        if status >= 0:
            return turned
        # a tie (a hypot or CPA clearance on its threshold to 1e-9) or a non-finite input: the loop decides
    requests = []
    for ob in obstacles:
        role = roles.get(ob.ident, "none")
        if role not in MANOEUVRING_ROLES or _past(own_pos, own_vel_ned_mps, ob):
            continue
        radii = own_disc_radius_m + ob.disc_radius_m
        if role == "give_way":
            a = rule_16_give_way(settings, desired, own_pos, ob.pos_ned_m, ob.vel_ned_mps, radii)
        elif role == "overtaking":
            side = +1 if relative_bearing_rad(own_pos, own_heading_rad, ob.pos_ned_m) <= 0.0 else -1
            a = _alteration_rad(settings, desired, own_pos, ob.pos_ned_m, ob.vel_ned_mps, radii, side, False)
        else:  # head_on (rule 14) and stand_on_acting (rule 17(c)): starboard
            a = _alteration_rad(settings, desired, own_pos, ob.pos_ned_m, ob.vel_ned_mps, radii, +1, False)
            if (role == "stand_on_acting" and slacken_for_port_crossers and abs(a) >= math.radians(
                    settings.max_alteration_deg) - 1e-9 and relative_bearing_rad(own_pos, own_heading_rad,
                                                                                 ob.pos_ned_m) < 0.0):
                # no starboard turn clears a crosser from port (it is as fast as we are): the least
                # readily apparent one (rule 8) and let the constraint beneath slacken speed (8(e))
                # instead of racing it on a parallel course
                a = math.radians(settings.min_alteration_deg)
        requests.append(a)
    if not requests:
        return desired.copy()
    starboard = [a for a in requests if a > 0.0]
    angle = max(starboard) if starboard else min(requests)
    return rotate_starboard(desired, angle)


COMPILED_MANOEUVRE = True   # manoeuvre with stacked obstacles: its loop compiled (_manoeuvre_turn)
_TURN_CONSTANTS: dict[int, tuple] = {}   # id(settings) -> (settings, its constants): see _turn_constants


def _turn_constants(settings: ColregsSettings) -> tuple:
    """(least, largest alteration, step (rad), steps, risk_tcpa_s, risk_clearance_m) of the settings, as manoeuvre
    hands them to _manoeuvre_turn_into: computed once per settings object (the settings are frozen), not per call."""
    hit = _TURN_CONSTANTS.get(id(settings))
    if hit is not None and hit[0] is settings:
        return hit[1]
    lo, hi = math.radians(settings.min_alteration_deg), math.radians(settings.max_alteration_deg)
    step = math.radians(settings.alteration_step_deg)
    consts = (lo, hi, step, int(math.floor((hi - lo) / step + 1e-9)), float(settings.risk_tcpa_s),
              float(settings.risk_clearance_m))
    if len(_TURN_CONSTANTS) > 64:   # (a handful of settings per process; tests build many)
        _TURN_CONSTANTS.clear()
    _TURN_CONSTANTS[id(settings)] = (settings, consts)
    return consts
_MANOEUVRE_CODE = {"give_way": 1, "overtaking": 2, "head_on": 3, "stand_on_acting": 4}
_HYPOT_TIE = 1e-12          # m/s: numba's hypot and CPython's differ by 1 ulp in ~0.5 % of calls


@numba.njit(cache=True)
def _manoeuvre_turn(dx, dy, own_n, own_e, own_vn, own_ve, heading, P, V, R, codes, own_R, slacken, lo, hi, step,
                     n, risk_tcpa_s, risk_clearance_m, refine):  # pragma: no cover (compiled)
    """The request loop of :func:`manoeuvre` (_past, the rules' alterations, the choice among the requests),
    its operations in its order, over stacked obstacles with role codes (_MANOEUVRE_CODE, 0: none).
    Returns (U' (2,), status): 1 U turned by the chosen angle (rotate_starboard), 0 no request (U' = U),
    -1 undecided (a hypot within _HYPOT_TIE of its threshold, an alteration search tie, a non-finite
    input): the caller runs the Python loop."""
    out = np.empty(2)
    status = _manoeuvre_turn_into(out, dx, dy, own_n, own_e, own_vn, own_ve, heading, P, V, R, codes, own_R, slacken,
                                  lo, hi, step, n, risk_tcpa_s, risk_clearance_m, refine)
    return out, status


@numba.njit(cache=True)
def _manoeuvre_turn_into(out, dx, dy, own_n, own_e, own_vn, own_ve, heading, P, V, R, codes, own_R, slacken, lo, hi,
                         step, n, risk_tcpa_s, risk_clearance_m, refine):  # pragma: no cover (compiled)
    """:func:`_manoeuvre_turn` with U' written into out (2,), the status returned (numba boxes a returned array for
    ~0.5-1 us, more than the caller's np.empty)."""
    out[0], out[1] = dx, dy
    if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(own_n) and math.isfinite(own_e)
            and math.isfinite(own_vn) and math.isfinite(own_ve) and math.isfinite(heading)):
        return -1
    have_stbd, best_stbd, least, count = False, 0.0, 0.0, 0
    for i in range(P.shape[0]):
        code = codes[i]
        if code == 0:
            continue
        if not (math.isfinite(P[i, 0]) and math.isfinite(P[i, 1]) and math.isfinite(V[i, 0])
                and math.isfinite(V[i, 1]) and math.isfinite(R[i])):
            return -1
        # _past
        rel_n, rel_e = V[i, 0] - own_vn, V[i, 1] - own_ve
        h = math.hypot(rel_n, rel_e)
        if abs(h - _PAST_RELATIVE_SPEED_MPS) <= _HYPOT_TIE:
            return -1
        if h < _PAST_RELATIVE_SPEED_MPS:
            own_speed = math.hypot(own_vn, own_ve)
            if abs(own_speed - _RUNNING_SPEED_MPS) <= _HYPOT_TIE:
                return -1
            past = own_speed > _RUNNING_SPEED_MPS
        else:
            rx, ry = P[i, 0] - own_n, P[i, 1] - own_e          # cpa's tcpa
            vv = rel_n * rel_n + rel_e * rel_e
            tcpa = 0.0 if vv < 1e-12 else -(rx * rel_n + ry * rel_e) / vv
            past = tcpa <= 0.0
        if past:
            continue
        radii = own_R + R[i]
        side, astern = 1, code == 1
        bearing = 0.0
        if code == 2 or code == 4:
            b = (math.atan2(P[i, 1] - own_e, P[i, 0] - own_n) - heading + math.pi) % (2.0 * math.pi)  # wrap_pi
            if b <= 0.0:
                b += 2.0 * math.pi
            bearing = b - math.pi
            if code == 2 and bearing > 0.0:
                side = -1
        a, decided = _alteration_search(dx, dy, own_n, own_e, P[i, 0], P[i, 1], V[i, 0], V[i, 1], radii, side,
                                        astern, lo, hi, step, n, risk_tcpa_s, risk_clearance_m, refine)
        if not decided:
            return -1
        if code == 4 and slacken and abs(a) >= hi - 1e-9 and bearing < 0.0:
            a = lo
        if a > 0.0 and (not have_stbd or a > best_stbd):
            have_stbd, best_stbd = True, a
        if count == 0 or a < least:
            least = a
        count += 1
    if count == 0:
        return 0
    angle = best_stbd if have_stbd else least
    co, si = math.cos(angle), math.sin(angle)       # geometry.rotate
    out[0], out[1] = co * dx - si * dy, si * dx + co * dy
    return 1
