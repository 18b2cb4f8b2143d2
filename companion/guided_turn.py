"""GUIDED velocity targets that an autopilot which turns slowly and cannot brake can follow.

ArduRover flies a velocity target as a heading atan2(v_e, v_n) and a speed |v| (design/ARDUPILOT.md). It
turns at most ATC_STR_RAT_MAX and, with ATC_BRAKE 0 (reverse thrust spins a hull whose bow tunnel is
slaved to the steering), slows by drag alone. A target far behind the beam is then a turn at speed, on
the side the autopilot picks (the shorter way by heading), whatever lies on that side: in paper Case 2 a
boat at 0.35 m/s asked for a velocity 172 deg to starboard turned to starboard, into the vessel it was
avoiding (config/ardupilot/README.md).

This shaping is for the guided output only (section ``[guided_turn]``, off by default; the pilot's
velocity, eq. 9-11, is not changed). A target more than ``max_offset_deg`` off the bow is asked in steps:
a heading ``max_offset_deg`` off the bow, so the autopilot turns at its full rate on the side we choose,
at ``turn_speed_mps``, so the hull slows while it turns and its turning circle (radius speed / rate)
shrinks. The side is the one whose predicted arc (:func:`arc_min_separation_m`: heading at the turn
rate, speed toward the turn speed at the hull's decel or accel, every contact at constant velocity)
keeps the larger least disc separation; the shorter way unless the other is clearly better (by
``side_gain_m``) and the shorter one's arc keeps less than ``short_way_clear_m``. Once chosen,
the side is held until the target is within ``max_offset_deg`` of the bow (no flip-flop mid-turn).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.config import spec
from companion.geometry import wrap_pi
from companion.obstacle import Obstacle

ARC_STEP_S = 0.25


@dataclass(frozen=True, slots=True, kw_only=True)
class GuidedTurnSettings:
    """Config section ``[guided_turn]``: what the autopilot's GUIDED loop can do (guided output only)."""

    enabled: bool = spec(False, doc="ask targets far off the bow in steps (an autopilot that turns slowly, cannot brake)")
    turn_rate_dps: float = spec(10.0, unit="deg/s", lo=0.0, lo_open=True, hi=180.0,
                                doc="the autopilot's turn rate (ArduRover ATC_STR_RAT_MAX)")
    decel_mps2: float = spec(0.03, unit="m/s^2", lo=0.0, lo_open=True, hi=10.0,
                             doc="how fast the hull slows when asked to (drag alone with ATC_BRAKE 0)")
    accel_mps2: float = spec(0.1, unit="m/s^2", lo=0.0, lo_open=True, hi=10.0,
                             doc="how fast it speeds up (ArduRover ATC_ACCEL_MAX)")
    max_offset_deg: float = spec(90.0, unit="deg", lo=10.0, hi=170.0,
                                 doc="a target further off the bow than this is asked in steps")
    turn_speed_mps: float = spec(0.1, unit="m/s", lo=0.0, lo_open=True, hi=50.0,
                                 doc="the speed asked while turning in steps (> 0: a zero velocity has no heading)")
    after_turn_s: float = spec(10.0, unit="s", lo=0.0, hi=120.0,
                               doc="how long after the turn the predicted arc is still checked")
    side_gain_m: float = spec(0.5, unit="m", lo=0.0, hi=100.0,
                              doc="the longer way is taken only if its arc keeps this much more separation")
    short_way_clear_m: float = spec(math.inf, unit="m", lo=0.0,
                                    doc="the shorter way is taken whenever its arc keeps this much separation "
                                        "(inf: the arcs alone decide)")


@dataclass(frozen=True, slots=True)
class TurnStep:
    """The velocity to send (2,) NED m/s; side +1 starboard, -1 port, 0 the target as it was."""

    vel_ned_mps: np.ndarray
    side: int
    offset_rad: float                 # the target's course minus the heading, wrapped
    arc_separation_m: tuple[float, float] = (math.inf, math.inf)   # (starboard, port), when a side was chosen


def arc_min_separation_m(pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float, side: int, turn_rad: float,
                         course_rad: float, target_speed_mps: float, own_disc_radius_m: float,
                         obstacles: Sequence[Obstacle], s: GuidedTurnSettings) -> float:
    """Least disc separation (m) over a turn of turn_rad (>= 0) to side (+1 starboard, -1 port) at the
    turn rate, speed going to turn_speed_mps during the turn and to target_speed_mps after it (at the
    decel / accel), then after_turn_s on course_rad; contacts at constant velocity. Euler steps of ARC_STEP_S."""
    if not obstacles:
        return math.inf
    rate = math.radians(s.turn_rate_dps)
    dt = ARC_STEP_S
    n_steps = int(math.ceil((turn_rad / rate + s.after_turn_s) / dt))
    x, y = float(pos_ned_m[0]), float(pos_ned_m[1])
    psi, turned, v = heading_rad, 0.0, speed_mps
    worst = math.inf
    for k in range(1, n_steps + 1):
        step = min(rate * dt, turn_rad - turned)
        turned += step
        psi = course_rad if turned >= turn_rad - 1e-12 else psi + side * step
        want = s.turn_speed_mps if turned < turn_rad - 1e-12 else target_speed_mps
        v = max(want, v - s.decel_mps2 * dt) if v > want else min(want, v + s.accel_mps2 * dt)
        x += v * math.cos(psi) * dt
        y += v * math.sin(psi) * dt
        t = k * dt
        for ob in obstacles:
            sep = math.hypot(x - ob.pos_ned_m[0] - ob.vel_ned_mps[0] * t, y - ob.pos_ned_m[1] - ob.vel_ned_mps[1] * t) \
                - own_disc_radius_m - ob.disc_radius_m
            worst = min(worst, sep)
    return worst


def shape(wanted_vel_ned_mps: np.ndarray, pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float,
          own_disc_radius_m: float, obstacles: Sequence[Obstacle], s: GuidedTurnSettings,
          held_side: int = 0) -> TurnStep:
    """The velocity to ask for ``wanted_vel_ned_mps`` (2,) given the heading and speed over ground now.

    Within max_offset_deg of the bow (or zero): the target as it is. Further: max_offset_deg off the bow
    on ``held_side`` if given, else on the side chosen by the arcs, at turn_speed_mps (or less, if the
    target is slower)."""
    wanted = np.asarray(wanted_vel_ned_mps, dtype=float)
    target_speed = math.hypot(wanted[0], wanted[1])
    if target_speed < 1e-9:
        return TurnStep(wanted, 0, 0.0)
    course = math.atan2(wanted[1], wanted[0])
    offset = wrap_pi(course - heading_rad)
    limit = math.radians(s.max_offset_deg)
    if abs(offset) <= limit:
        return TurnStep(wanted, 0, offset)
    arcs = (math.inf, math.inf)
    side = held_side
    if side == 0:
        short = 1 if offset > 0 else -1
        turns = {1: offset % (2 * math.pi), -1: (-offset) % (2 * math.pi)}
        arcs = tuple(arc_min_separation_m(pos_ned_m, heading_rad, speed_mps, d, turns[d], course, target_speed,
                                          own_disc_radius_m, obstacles, s) for d in (1, -1))
        sep = {1: arcs[0], -1: arcs[1]}
        side = -short if sep[short] < s.short_way_clear_m and sep[-short] > sep[short] + s.side_gain_m else short
    ask = heading_rad + side * limit
    speed = min(s.turn_speed_mps, target_speed)
    return TurnStep(np.array([speed * math.cos(ask), speed * math.sin(ask)]), side, offset, arcs)


class GuidedTurn:
    """The side held through one stepped turn; :meth:`step` each command."""

    def __init__(self, settings: GuidedTurnSettings):
        self.settings = settings
        self.side = 0

    def step(self, wanted_vel_ned_mps: np.ndarray, pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float,
             own_disc_radius_m: float, obstacles: Sequence[Obstacle]) -> TurnStep:
        if not self.settings.enabled:
            return TurnStep(np.asarray(wanted_vel_ned_mps, dtype=float), 0, 0.0)
        out = shape(wanted_vel_ned_mps, pos_ned_m, heading_rad, speed_mps, own_disc_radius_m, obstacles,
                    self.settings, self.side)
        self.side = out.side
        return out
