"""Take-over and hand-back decisions, as a table of ArduRover modes and pilot bands."""

from __future__ import annotations

import math

import pytest

from companion.node import takeover

MANUAL, HOLD, AUTO, GUIDED = 0, 4, 10, 15


@pytest.mark.parametrize("mode, band, resume, expected", [
    (AUTO, "free", None, takeover.Decision(None, False, None)),                 # AUTO drives
    (AUTO, "colregs", None, takeover.Decision(GUIDED, True, AUTO)),             # take over, remember AUTO
    (GUIDED, "emergency", AUTO, takeover.Decision(None, True, AUTO)),           # in GUIDED: command
    (GUIDED, "free", AUTO, takeover.Decision(AUTO, False, AUTO)),               # clear: ask for AUTO back
    (AUTO, "free", AUTO, takeover.Decision(None, False, None)),                 # handed back
    (HOLD, "free", AUTO, takeover.Decision(None, False, None)),                 # operator chose HOLD
    (MANUAL, "emergency", None, takeover.Decision(None, False, None, refused=True)),
    (HOLD, "colregs", None, takeover.Decision(None, False, None, refused=True)),
    (GUIDED, "colregs", None, takeover.Decision(None, True, None)),             # the GCS set GUIDED itself
    (GUIDED, "arrived", AUTO, takeover.Decision(AUTO, False, AUTO)),
    (MANUAL, "emergency", AUTO, takeover.Decision(None, False, None, refused=True)),   # operator, mid take-over
    (HOLD, "colregs", AUTO, takeover.Decision(None, False, None, refused=True)),
])
def test_that_the_guided_output_takes_over_only_from_auto_or_guided_while_avoiding(mode, band, resume, expected):
    assert takeover.guided(mode, band, resume, guided_always=False) == expected


@pytest.mark.parametrize("mode", [MANUAL, HOLD, AUTO, GUIDED])
def test_that_guided_always_drives_in_guided_from_any_mode_and_remembers_nothing(mode):
    d = takeover.guided(mode, "free", None, guided_always=True)
    assert d == takeover.Decision(None if mode == GUIDED else GUIDED, True, None)


def test_that_the_actuators_output_asks_for_manual_and_always_commands():
    assert takeover.actuators(GUIDED) == takeover.Decision(MANUAL, True, None)
    assert takeover.actuators(MANUAL) == takeover.Decision(None, True, None)


def test_that_leaving_guided_for_an_operator_mode_while_commanding_hands_over_the_helm():
    assert takeover.operator_took_over(GUIDED, MANUAL, commanding=True)
    assert takeover.operator_took_over(GUIDED, HOLD, commanding=True)
    assert not takeover.operator_took_over(GUIDED, AUTO, commanding=True)      # our own hand-back
    assert not takeover.operator_took_over(GUIDED, HOLD, commanding=False)
    assert not takeover.operator_took_over(AUTO, HOLD, commanding=True)         # AUTO finished its mission


@pytest.mark.parametrize("active, band, dist_m, offset_deg, gap_mps, expected", [
    (False, "colregs", 4.9, 80.0, 0.0, True),      # near, ahead enough, unconstrained
    (False, "colregs", 5.1, 0.0, 0.0, False),      # beyond the radius
    (False, "colregs", 4.0, 100.0, 0.0, False),    # goal behind the beam: turned to in steps first
    (True, "colregs", 5.9, 170.0, 0.0, True),      # once in: kept to radius + 1 m, whatever the bow does
    (True, "colregs", 6.1, 0.0, 0.0, False),
    (False, "colregs", 2.0, 0.0, 0.011, False),    # a contact's constraint or a rule bends V off U
    (True, "colregs", 2.0, 0.0, 0.011, False),
    (False, "emergency", 2.0, 0.0, 0.0, False),    # emergency band: the pilot's velocity, always
    (False, "free", 2.0, 0.0, 0.0, False),         # free: AUTO sails (hand-back)
])
def test_that_the_final_approach_is_taken_only_near_the_goal_unconstrained_in_the_colregs_band(
        active, band, dist_m, offset_deg, gap_mps, expected):
    assert takeover.final_approach(active, band, 5.0, dist_m, math.radians(offset_deg), gap_mps) is expected


def test_that_a_final_approach_radius_of_zero_never_approaches():
    assert not takeover.final_approach(False, "colregs", 0.0, 0.0, 0.0, 0.0)
    assert not takeover.final_approach(True, "colregs", 0.0, 0.0, 0.0, 0.0)
