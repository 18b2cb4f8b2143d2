"""companion/guided_turn.py: GUIDED targets far off the bow asked in steps, the side by the predicted arcs."""

import math

import numpy as np
import pytest

from companion.guided_turn import GuidedTurn, GuidedTurnSettings, arc_min_separation_m, shape
from companion.obstacle import Obstacle

S = GuidedTurnSettings(enabled=True, turn_rate_dps=10.0, decel_mps2=0.02, accel_mps2=0.1, max_offset_deg=90.0,
                       turn_speed_mps=0.1, after_turn_s=10.0, side_gain_m=0.5)


def static(n, e, radius_m=0.5, name="x"):
    return Obstacle(name, np.array([n, e], float), np.zeros(2), radius_m, radius_m)


def test_that_a_straight_run_toward_a_static_disc_closes_by_speed_times_time():
    # no turn, 0.2 m/s north for after_turn_s = 10 s: a 2.0 m run; a disc 7 m ahead, radii 2 + 2: 7 - 2 - 4 = 1.0 m
    sep = arc_min_separation_m(np.zeros(2), 0.0, 0.2, 1, 0.0, 0.0, 0.2, 2.0, [static(7.0, 0.0, 2.0)],
                               GuidedTurnSettings(turn_speed_mps=0.2))
    assert sep == pytest.approx(1.0, abs=1e-9)


def test_that_a_half_turn_sweeps_a_circle_of_radius_speed_over_rate_on_its_side():
    # 0.1 m/s held (turn speed = target speed = speed), 180 deg at 10 deg/s: r = 0.1 / 0.17453 = 0.5730 m; to starboard
    # the hull ends 2r = 1.1459 m east of where it started, the point of the circle nearest a disc at (0, 3):
    # 3 - 1.1459 - (0.5 + 0.5) = 0.854 m. To port it only moves away: the least is the first step, ~3 - 1 = 2.0 m.
    s = GuidedTurnSettings(turn_speed_mps=0.1, turn_rate_dps=10.0, after_turn_s=10.0)
    ob = [static(0.0, 3.0)]
    stbd = arc_min_separation_m(np.zeros(2), 0.0, 0.1, 1, math.pi, math.pi, 0.1, 0.5, ob, s)
    port = arc_min_separation_m(np.zeros(2), 0.0, 0.1, -1, math.pi, math.pi, 0.1, 0.5, ob, s)
    assert stbd == pytest.approx(3.0 - 2 * 0.1 / math.radians(10.0) - 1.0, abs=0.01)
    assert port == pytest.approx(2.0, abs=0.01)


def test_that_a_target_within_the_offset_is_sent_as_it_is():
    wanted = np.array([0.3, 0.3])            # 45 deg, heading 0: 45 deg off the bow
    step = shape(wanted, np.zeros(2), 0.0, 0.4, 3.5, [static(0.0, 8.0)], S)
    assert step.side == 0 and np.array_equal(step.vel_ned_mps, wanted)
    assert step.offset_rad == pytest.approx(math.radians(45.0))


def test_that_a_target_behind_the_beam_is_asked_90_deg_off_the_bow_slowly_the_short_way_when_clear():
    # heading 15 deg, target 187 deg (172 deg to starboard): no contact -> starboard, heading 105 deg at 0.1 m/s
    wanted = 0.33 * np.array([math.cos(math.radians(187.0)), math.sin(math.radians(187.0))])
    step = shape(wanted, np.zeros(2), math.radians(15.0), 0.35, 3.5, [], S)
    assert step.side == 1
    assert step.vel_ned_mps == pytest.approx(0.1 * np.array([math.cos(math.radians(105.0)), math.sin(math.radians(105.0))]))
    assert step.offset_rad == pytest.approx(math.radians(172.0))


def test_that_the_long_way_is_taken_when_the_short_way_turns_into_the_contact():
    # paper Case 2, run c2g_1, craft3 at t = 53.5 s: heading 15 deg at 0.35 m/s, asked 187 deg; craft2 8.0 m east
    # (centres 15 m apart, discs 3.5 + 3.5) closing west at 0.4 m/s. To starboard the arc runs east into it.
    wanted = 0.33 * np.array([math.cos(math.radians(187.0)), math.sin(math.radians(187.0))])
    craft2 = Obstacle("craft2", np.array([-1.9, 14.3]), np.array([0.16, -0.43]), 3.5, 2.0)
    step = shape(wanted, np.zeros(2), math.radians(15.0), 0.35, 3.5, [craft2], S)
    stbd, port = step.arc_separation_m
    assert port > stbd + S.side_gain_m
    assert step.side == -1
    assert step.vel_ned_mps == pytest.approx(0.1 * np.array([math.cos(math.radians(-75.0)), math.sin(math.radians(-75.0))]))


def test_that_the_side_is_held_through_the_turn_and_let_go_once_the_target_is_near_the_bow():
    turn = GuidedTurn(S)
    wanted = 0.33 * np.array([math.cos(math.radians(187.0)), math.sin(math.radians(187.0))])
    craft2 = Obstacle("craft2", np.array([-1.9, 14.3]), np.array([0.16, -0.43]), 3.5, 2.0)
    assert turn.step(wanted, np.zeros(2), math.radians(15.0), 0.35, 3.5, [craft2]).side == -1
    # 40 deg later (heading -25 deg), the contact gone: a fresh choice would be the short way (now port anyway at
    # 212 deg to starboard = 148 to port); check the hold with the target back at 172 deg to starboard of the bow
    wanted2 = 0.33 * np.array([math.cos(math.radians(147.0)), math.sin(math.radians(147.0))])
    assert shape(wanted2, np.zeros(2), math.radians(-25.0), 0.3, 3.5, [], S).side == 1
    held = turn.step(wanted2, np.zeros(2), math.radians(-25.0), 0.3, 3.5, [])
    assert held.side == -1
    assert held.vel_ned_mps == pytest.approx(0.1 * np.array([math.cos(math.radians(-115.0)), math.sin(math.radians(-115.0))]))
    near = turn.step(wanted2, np.zeros(2), math.radians(100.0), 0.2, 3.5, [])   # 47 deg off the bow
    assert near.side == 0 and np.array_equal(near.vel_ned_mps, wanted2) and turn.side == 0


def test_that_a_slower_target_than_the_turn_speed_keeps_its_speed_and_that_off_means_unchanged():
    wanted = np.array([-0.05, 0.0])          # 180 deg off a north heading, 0.05 m/s < turn speed 0.1
    assert np.hypot(*shape(wanted, np.zeros(2), 0.0, 0.3, 3.5, [], S).vel_ned_mps) == pytest.approx(0.05)
    off = GuidedTurn(GuidedTurnSettings())
    assert np.array_equal(off.step(wanted, np.zeros(2), 0.0, 0.3, 3.5, []).vel_ned_mps, wanted)
    assert np.array_equal(shape(np.zeros(2), np.zeros(2), 0.0, 0.3, 3.5, [], S).vel_ned_mps, np.zeros(2))


@pytest.mark.parametrize("clear_m, side", [(math.inf, -1), (0.9, -1), (0.8, 1)])
def test_that_the_short_way_is_kept_when_its_arc_keeps_short_way_clear_m(clear_m, side):
    # the half-turn geometry above: heading north at 0.1 m/s, asked due south (180 deg: the shorter way is starboard),
    # a disc at (0, 3). Starboard's arc keeps 0.854 m, port's 2.0 m > 0.854 + side_gain 0.5: the arcs alone take the
    # long way (port); with short_way_clear_m 0.8 the starboard arc (0.854 >= 0.8) is clear enough and kept, at 0.9 not.
    s = GuidedTurnSettings(enabled=True, turn_speed_mps=0.1, turn_rate_dps=10.0, after_turn_s=10.0, side_gain_m=0.5,
                           short_way_clear_m=clear_m)
    step = shape(np.array([-0.1, 0.0]), np.zeros(2), 0.0, 0.1, 0.5, [static(0.0, 3.0)], s)
    stbd, port = step.arc_separation_m
    assert stbd == pytest.approx(0.854, abs=0.01) and port == pytest.approx(2.0, abs=0.01)
    assert step.side == side


def test_that_the_arc_slows_and_speeds_up_at_the_settings_rates_step_by_step():
    # no turn, after_turn_s = 10 s in 40 Euler steps of 0.25 s; a disc 7 m ahead, radii 2 + 2.
    s = GuidedTurnSettings(turn_speed_mps=0.2, decel_mps2=0.02, accel_mps2=0.1, after_turn_s=10.0)
    ahead = [static(7.0, 0.0, 2.0)]
    # 0.4 -> 0.2 m/s at 0.02 m/s^2: v_k = 0.4 - 0.005 k (k = 1..40): 0.25 (16 - 0.005 * 820) = 2.975 m run
    slow = arc_min_separation_m(np.zeros(2), 0.0, 0.4, 1, 0.0, 0.0, 0.2, 2.0, ahead, s)
    assert slow == pytest.approx(7.0 - 2.975 - 4.0, abs=1e-9)
    # 0.1 -> 0.3 m/s at 0.1 m/s^2: 0.1 + 0.025 k up to k = 8, then 0.3: 0.25 (0.8 + 0.9 + 32 * 0.3) = 2.825 m
    fast = arc_min_separation_m(np.zeros(2), 0.0, 0.1, 1, 0.0, 0.0, 0.3, 2.0, ahead, s)
    assert fast == pytest.approx(7.0 - 2.825 - 4.0, abs=1e-9)


def test_that_a_contact_moves_at_its_velocity_over_the_arc():
    # own stopped (target 0), a contact 20 m north closing south at 1 m/s: at t = 10 s it is 10 m off,
    # separation 10 - 2 - 2 = 6 m, the least of the run
    s = GuidedTurnSettings(after_turn_s=10.0)
    closing = Obstacle("c", np.array([20.0, 0.0]), np.array([-1.0, 0.0]), 2.0, 1.0)
    assert arc_min_separation_m(np.zeros(2), 0.0, 0.0, 1, 0.0, 0.0, 0.0, 2.0, [closing], s) == pytest.approx(6.0)
