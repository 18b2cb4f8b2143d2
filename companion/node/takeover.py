"""When the companion takes the helm, and when it hands it back: pure decisions on the autopilot's mode.

``guided`` output: with ``guided_always`` the boat is driven in GUIDED the whole way. Otherwise the
node takes over from AUTO or GUIDED only while the pilot is avoiding (colregs or emergency band),
remembers the mode it found, and asks for it back once clear (AUTO resumes the mission). An
operator's mode (MANUAL, HOLD, ...) is never taken over, also not when the operator picks it in the
middle of a take-over (the node then hands nothing back). With ``guided_always`` the node puts the
boat in GUIDED once; an operator who then picks another mode keeps it until GUIDED or AUTO comes back
(:func:`operator_took_over`).

``actuators`` output: RC overrides act only in MANUAL, so the node asks for MANUAL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.link.encode import ROVER_MODES

GUIDED, AUTO, MANUAL = ROVER_MODES["GUIDED"], ROVER_MODES["AUTO"], ROVER_MODES["MANUAL"]
TAKEOVER_MODES = (AUTO, GUIDED)
AVOIDING = ("colregs", "emergency")


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do this cycle: ask for ``set_mode`` (None: no request), send the pilot's command
    (``command``: arm if configured, then the setpoint), and the mode to hand back afterwards."""

    set_mode: int | None
    command: bool
    resume_mode: int | None
    refused: bool = False      # avoiding, but the operator's mode is left alone


def guided(mode: int, pilot_mode: str, resume_mode: int | None, guided_always: bool) -> Decision:
    """The guided output's decision for autopilot ``mode`` and the pilot's band ``pilot_mode``."""
    if guided_always or pilot_mode in AVOIDING:
        if mode == GUIDED:
            return Decision(None, True, resume_mode)
        if not guided_always and mode not in TAKEOVER_MODES:
            return Decision(None, False, None, refused=True)   # the operator's mode, even during a takeover
        if resume_mode is None and not guided_always:
            resume_mode = mode
        return Decision(GUIDED, True, resume_mode)
    if resume_mode is None:
        return Decision(None, False, None)
    if mode == resume_mode or mode != GUIDED:
        return Decision(None, False, None)      # handed back (or the operator chose another mode)
    return Decision(resume_mode, False, resume_mode)


def actuators(mode: int) -> Decision:
    """The actuators output's decision: MANUAL, then the RC overrides."""
    return Decision(None if mode == MANUAL else MANUAL, True, None)


def operator_took_over(old_mode: int, new_mode: int, commanding: bool) -> bool:
    """An autopilot mode change that hands the helm to the operator: out of GUIDED, which the node
    was commanding in, to a mode it does not take over from."""
    return commanding and old_mode == GUIDED and new_mode not in TAKEOVER_MODES


FINAL_APPROACH_VEL_TOL_MPS = 0.01   # the pilot's velocity counts as its desired one within this
FINAL_APPROACH_MAX_OFFSET_RAD = math.pi / 2.0  # entered with the goal within 90 deg of the bow
FINAL_APPROACH_HYSTERESIS_M = 1.0   # left this far beyond final_approach_m


def final_approach(active: bool, pilot_mode: str, radius_m: float, goal_distance_m: float, goal_offset_rad: float,
                   vel_gap_mps: float) -> bool:
    """[link] final_approach_m (guided output, in GUIDED): whether the goal is sent as a position target.

    The last metres to the goal are the autopilot's own waypoint navigation when nothing constrains the pilot:
    in the COLREGs band (a contact near the goal, e.g. a vessel parked beside it, keeps the boat in GUIDED all
    the way) with the pilot's velocity its desired one (``vel_gap_mps`` = |V - U'|: no contact's constraint is
    active and no rule biases U), the goal within ``radius_m`` and, to enter, within 90 deg of the bow
    (``goal_offset_rad``: the goal's bearing minus the heading, wrapped). ArduRover flies a velocity target as
    heading + forward speed, and on a hull that skids in turns that misses a 1 m arrival circle or orbits it;
    its waypoint navigation follows the ground track and arrives within WP_RADIUS. ``active``: the answer of
    the last cycle (kept up to ``radius_m`` + FINAL_APPROACH_HYSTERESIS_M, whatever the bow does)."""
    if radius_m <= 0.0 or pilot_mode != "colregs" or vel_gap_mps > FINAL_APPROACH_VEL_TOL_MPS:
        return False
    if active:
        return goal_distance_m <= radius_m + FINAL_APPROACH_HYSTERESIS_M
    return goal_distance_m <= radius_m and abs(goal_offset_rad) <= FINAL_APPROACH_MAX_OFFSET_RAD
