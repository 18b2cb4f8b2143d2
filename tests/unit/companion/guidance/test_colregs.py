"""COLREGs rule layer: each rule against hand-made geometries, hysteresis, manoeuvre, Rule 17."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import ConfigError, from_mapping
from companion.guidance.colregs import (ColregsMemory, ColregsSettings, ContactMemory, assess, cpa, manoeuvre,
                                        relative_bearing_rad, rotate_starboard, rule_7_risk_of_collision,
                                        rule_13_overtaking, rule_14_head_on, rule_15_crossing, rule_16_give_way,
                                        rule_17_stand_on)
from companion.obstacle import Obstacle

S = ColregsSettings()
NORTH = 0.0
ORIGIN = np.zeros(2)


def vel(course_deg, speed_mps=1.0):
    c = math.radians(course_deg)
    return np.array([speed_mps * math.cos(c), speed_mps * math.sin(c)])


def contact(ident, pos, velocity, disc=1.0):
    return Obstacle(ident, np.asarray(pos, float), np.asarray(velocity, float), disc, 0.5)


def course_change_deg(before, after):
    """Signed course change (deg), positive clockwise from north (to starboard)."""
    d = math.atan2(after[1], after[0]) - math.atan2(before[1], before[0])
    return math.degrees(math.atan2(math.sin(d), math.cos(d)))


# -- geometry ---------------------------------------------------------------------------------
def test_that_cpa_matches_a_hand_calculation_for_a_right_angle_crossing():
    # own at origin going north 1 m/s; other 20 m east and 10 m north going west 2 m/s.
    # relative position r = (10, 20), relative velocity v = (-1, -2): r.v = -50, |v|^2 = 5,
    # tcpa = 10 s, r + 10 v = (0, 0): a collision course.
    dcpa, tcpa = cpa(ORIGIN, vel(0), np.array([10.0, 20.0]), vel(270, 2.0))
    assert tcpa == pytest.approx(10.0)
    assert dcpa == pytest.approx(0.0, abs=1e-9)
    # shift the other 5 m north: r = (15, 20), r.v = -55, tcpa = 11, r + 11 v = (4, -2)
    dcpa, tcpa = cpa(ORIGIN, vel(0), np.array([15.0, 20.0]), vel(270, 2.0))
    assert tcpa == pytest.approx(11.0)
    assert dcpa == pytest.approx(math.hypot(4.0, -2.0))


def test_that_cpa_past_reports_negative_tcpa_and_the_present_range():
    dcpa, tcpa = cpa(ORIGIN, vel(0), np.array([-10.0, 3.0]), vel(180))
    assert tcpa == pytest.approx(-5.0)
    assert dcpa == pytest.approx(math.hypot(10.0, 3.0))
    assert cpa(ORIGIN, vel(0), np.array([5.0, 5.0]), vel(0)) == (pytest.approx(math.hypot(5, 5)), 0.0)


def test_that_relative_bearing_is_positive_to_starboard():
    assert relative_bearing_rad(ORIGIN, NORTH, np.array([0.0, 10.0])) == pytest.approx(math.pi / 2)
    assert relative_bearing_rad(ORIGIN, NORTH, np.array([0.0, -10.0])) == pytest.approx(-math.pi / 2)
    # heading east, a contact due south is on the starboard beam
    assert relative_bearing_rad(ORIGIN, math.pi / 2, np.array([-10.0, 0.0])) == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(rotate_starboard(np.array([1.0, 0.0]), math.pi / 2), [0.0, 1.0], atol=1e-12)


# -- rules ------------------------------------------------------------------------------------
def test_that_rule_7_sees_risk_on_a_collision_course_and_not_on_a_wide_pass_or_a_distant_one():
    other_pos, other_vel = np.array([10.0, 20.0]), vel(270, 2.0)
    assert rule_7_risk_of_collision(S, ORIGIN, vel(0), other_pos, other_vel, radii_sum_m=2.0)
    assert not rule_7_risk_of_collision(S, ORIGIN, vel(0), other_pos + [30.0, 0.0], other_vel, radii_sum_m=2.0)
    far = ColregsSettings(risk_tcpa_s=5.0)  # the same collision course, but the CPA is 10 s away
    assert not rule_7_risk_of_collision(far, ORIGIN, vel(0), other_pos, other_vel, radii_sum_m=2.0)


def test_that_rule_14_finds_head_on_at_zero_bearing_on_a_reciprocal_course_only():
    assert rule_14_head_on(S, ORIGIN, NORTH, np.array([30.0, 0.0]), vel(180))
    assert rule_14_head_on(S, ORIGIN, NORTH, np.array([30.0, 2.0]), vel(185))  # within 10 deg
    assert not rule_14_head_on(S, ORIGIN, NORTH, np.array([30.0, 0.0]), vel(150))  # not reciprocal
    assert not rule_14_head_on(S, ORIGIN, NORTH, np.array([30.0, 0.0]), vel(0))  # same course ahead
    assert not rule_14_head_on(S, ORIGIN, NORTH, np.array([-30.0, 0.0]), vel(180))  # astern, opening


def test_that_rule_15_makes_own_vessel_give_way_to_starboard_traffic_and_stand_on_to_port_traffic():
    assert rule_15_crossing(ORIGIN, NORTH, np.array([10.0, 20.0])) == "give_way"
    assert rule_15_crossing(ORIGIN, NORTH, np.array([10.0, -20.0])) == "stand_on"


def test_that_rule_13_overtaking_needs_abaft_the_beam_and_more_speed():
    ahead_slow = np.array([20.0, 1.0]), vel(0, 0.5)
    assert rule_13_overtaking(S, ORIGIN, vel(0, 1.5), *ahead_slow)
    assert not rule_13_overtaking(S, ORIGIN, vel(0, 0.4), *ahead_slow)  # slower: not coming up
    # the other at the origin heading north; own 20 m off at 135 deg off its bow (abaft
    # 112.5 deg) is overtaking, and at 100 deg off its bow (forward of 112.5) it is crossing
    assert rule_13_overtaking(S, 20.0 * vel(135), vel(-20, 1.5), ORIGIN, vel(0, 0.5))
    assert not rule_13_overtaking(S, 20.0 * vel(100), vel(-80, 1.5), ORIGIN, vel(0, 0.5))
    # and the other way round: the slow vessel is overtaken, not overtaking
    assert not rule_13_overtaking(S, *ahead_slow, ORIGIN, vel(0, 1.5))


def test_that_rule_16_alters_substantially_to_starboard_and_passes_astern_of_the_crossing_vessel():
    other_pos, other_vel = np.array([10.0, 20.0]), vel(270, 2.0)
    desired = vel(0)
    a = rule_16_give_way(S, desired, ORIGIN, other_pos, other_vel, radii_sum_m=2.0)
    assert math.radians(S.min_alteration_deg) <= a <= math.radians(S.max_alteration_deg)
    v = rotate_starboard(desired, a)
    dcpa, tcpa = cpa(ORIGIN, v, other_pos, other_vel)
    assert tcpa <= 0.0 or dcpa - 2.0 >= S.risk_clearance_m
    own_at_cpa = v * tcpa
    other_at_cpa = other_pos + other_vel * tcpa
    assert float((own_at_cpa - other_at_cpa) @ other_vel) <= 0.0  # astern of the other
    # brute force: no smaller alteration on the search grid clears the CPA astern
    step = math.radians(S.alteration_step_deg)
    for smaller in np.arange(math.radians(S.min_alteration_deg), a - 1e-9, step):
        vs = rotate_starboard(desired, smaller)
        d, t = cpa(ORIGIN, vs, other_pos, other_vel)
        astern = float((vs * t - other_pos - other_vel * t) @ other_vel) <= 0.0
        assert not (d - 2.0 >= S.risk_clearance_m and astern)


def test_that_rule_17_allows_own_action_only_after_the_give_way_vessel_fails_to_act():
    mem = ContactMemory("stand_on", since_s=0.0, dcpa_at_start_m=1.0)
    assert not rule_17_stand_on(S, mem, dcpa_m=1.0, separation_m=20.0, t_s=S.stand_on_patience_s - 1.0)
    assert rule_17_stand_on(S, mem, dcpa_m=1.0, separation_m=20.0, t_s=S.stand_on_patience_s + 1.0)
    improved = 1.0 + S.give_way_improvement_m + 0.5
    assert not rule_17_stand_on(S, mem, dcpa_m=improved, separation_m=20.0, t_s=S.stand_on_patience_s + 1.0)
    assert rule_17_stand_on(S, mem, dcpa_m=improved, separation_m=S.stand_on_act_separation_m - 0.1, t_s=1.0)


# -- assess and manoeuvre ---------------------------------------------------------------------
def roles_for(own_pos, own_vel, heading, contacts, t_s=0.0, memory=ColregsMemory()):
    return assess(S, memory, own_pos, own_vel, heading, contacts, t_s)


def test_that_assess_gives_the_textbook_roles_and_none_to_static_or_safe_contacts():
    contacts = [
        contact("head", [30.0, 0.0], vel(180)),
        contact("stbd", [10.0, 20.0], vel(270, 2.0)),
        contact("port", [10.0, -20.0], vel(90, 2.0)),
        contact("slow_ahead", [10.0, 0.5], vel(0, 0.3)),
        contact("buoy", [15.0, 0.0], np.array([0.01, 0.0])),
        contact("far", [10.0, 200.0], vel(0)),
    ]
    roles, memory = roles_for(ORIGIN, vel(0), NORTH, contacts)
    assert roles == {"head": "head_on", "stbd": "give_way", "port": "stand_on", "slow_ahead": "overtaking",
                     "buoy": "none", "far": "none"}
    assert set(memory.contacts) == {"head", "stbd", "port", "slow_ahead"}
    roles, _ = roles_for(np.array([10.0, 0.5]), vel(0, 0.3), NORTH, [contact("fast_astern", [0.0, 0.0], vel(0))])
    assert roles == {"fast_astern": "overtaken"}


def test_that_a_role_is_held_across_small_geometry_changes_until_past_and_clear():
    # head-on: 5 deg off the bow on the reciprocal course
    other = contact("x", 30.0 * vel(5), vel(180))
    roles, memory = roles_for(ORIGIN, vel(0), NORTH, [other])
    assert roles["x"] == "head_on"
    # three seconds later the other has yawed 15 deg: a fresh look calls it a crossing ...
    later = contact("x", 25.0 * vel(5), vel(195))
    fresh, _ = roles_for(ORIGIN, vel(0), NORTH, [later], t_s=3.0)
    assert fresh["x"] == "give_way"
    # ... but the latched role stays head-on
    held, memory = roles_for(ORIGIN, vel(0), NORTH, [later], t_s=3.0, memory=memory)
    assert held["x"] == "head_on"
    # passing close (opening but within clear_separation_m): still held
    passing = contact("x", np.array([-3.0, 6.0]), vel(180))
    held, memory = roles_for(ORIGIN, vel(0), NORTH, [passing], t_s=20.0, memory=memory)
    assert held["x"] == "head_on"
    # past and clear: released
    clear = contact("x", np.array([-20.0, 6.0]), vel(180))
    released, memory = roles_for(ORIGIN, vel(0), NORTH, [clear], t_s=40.0, memory=memory)
    assert released["x"] == "none" and "x" not in memory.contacts


def _screened(own_pos, own_vel, contacts, own_disc=0.0):
    """(speeds, disc separations, dcpa, tcpa) as pilot._plan_screen hands them to assess, by hand."""
    cols = ([], [], [], [])
    for c in contacts:
        rel_p, rel_v = c.pos_ned_m - own_pos, c.vel_ned_mps - own_vel
        tcpa = 0.0 if rel_v @ rel_v < 1e-12 else -float(rel_p @ rel_v) / float(rel_v @ rel_v)
        radii = own_disc + c.disc_radius_m
        for col, x in zip(cols, (math.hypot(*c.vel_ned_mps), math.hypot(*rel_p) - radii,
                                 math.hypot(*(rel_p + tcpa * rel_v)) - radii, tcpa)):
            col.append(x)
    return cols


@pytest.mark.parametrize("screened", [False, True], ids=["loop", "screened"])
def test_that_a_latched_role_outlasts_one_reading_of_its_contact_stopped(screened):
    # a crosser from port (own stand-on), then one AIS speed report far in the tail reads it nearly stopped
    # (fast-11-05956: 0.196 m/s read 0.016, below static_speed_mps): the vessel is still there, and so is its role
    # until a second report says the same
    held_settings = ColregsSettings(stopped_role_hold_s=30.0)   # the default
    assert held_settings == S

    def look(c, t_s, memory, own=ORIGIN):
        extra = {"screened": _screened(own, vel(0), [c])} if screened else {}
        return assess(held_settings, memory, own, vel(0), NORTH, [c], t_s, **extra)
    roles, memory = look(contact("x", [10.0, -20.0], vel(90, 2.0)), 0.0, ColregsMemory())
    assert roles["x"] == "stand_on"
    first = memory
    stopped = contact("x", [10.0, -12.0], np.array([0.0, 0.3 * S.static_speed_mps]))
    roles, memory = look(stopped, 4.0, memory)
    assert roles["x"] == "stand_on" and "x" in memory.contacts
    # a contact first seen at that speed is a static obstacle: no role, as before
    fresh, _ = look(stopped, 4.0, ColregsMemory())
    assert fresh["x"] == "none"
    # past (own has run by it) and clear: released even though it still reads stopped
    released, _ = look(stopped, 10.0, memory, own=np.array([40.0, 0.0]))
    assert released["x"] == "none"
    # a second reading (a new report: another velocity) that still reads it stopped confirms the stop
    confirmed, after = look(contact("x", [10.0, -12.0], np.array([0.0, 0.2 * S.static_speed_mps])), 9.0, memory)
    assert confirmed["x"] == "none" and "x" not in after.contacts
    # a track silent after one slow report (its velocity unchanged) is believed after stopped_role_hold_s
    hold = held_settings.stopped_role_hold_s
    held, later = look(stopped, 4.0 + hold - 0.5, memory)
    assert held["x"] == "stand_on"
    gone, after = look(stopped, 4.0 + hold, later)
    assert gone["x"] == "none" and "x" not in after.contacts
    # moving again within the hold: the stop is forgotten, and the next one gets the whole hold again
    moving, memory = look(contact("x", [10.0, -11.0], vel(90, 2.0)), 4.0 + hold - 0.2, later)
    assert moving["x"] == "stand_on" and memory.contacts["x"].slow_since_s is None
    again, memory = look(stopped, 4.0 + hold, memory)
    assert again["x"] == "stand_on" and memory.contacts["x"].slow_since_s == 4.0 + hold
    # with no hold (0), a slow reading releases the role at once (the paper's layer)
    none_held, _ = assess(ColregsSettings(stopped_role_hold_s=0.0), first, ORIGIN, vel(0), NORTH, [stopped], 4.0)
    assert none_held["x"] == "none"
    # a role begun while the contact read barely underway (under twice static_speed_mps: a drifter whose speed
    # hovers at the threshold under AIS speed noise) is not held: its slow reading ends the role at once
    static = S.static_speed_mps
    for start_speed, kept in ((1.9 * static, False), (2.1 * static, True)):
        roles, memory = look(contact("x", [10.0, -10.0 * start_speed], vel(90, start_speed)), 0.0, ColregsMemory())
        assert roles["x"] == "stand_on"
        assert memory.contacts["x"].start_speed_mps == pytest.approx(start_speed)
        assert look(stopped, 4.0, memory)[0]["x"] == ("stand_on" if kept else "none")


def test_that_manoeuvre_turns_to_starboard_for_give_way_and_head_on_and_holds_for_stand_on():
    desired = vel(0, 1.2)
    cases = {"give_way": contact("c", [10.0, 20.0], vel(270, 2.0)),
             "head_on": contact("c", [30.0, 0.0], vel(180)),
             "stand_on": contact("c", [10.0, -20.0], vel(90, 2.0))}
    for expected_role, ob in cases.items():
        roles, _ = roles_for(ORIGIN, vel(0), NORTH, [ob])
        assert roles["c"] == expected_role
        u = manoeuvre(S, desired, ORIGIN, vel(0), NORTH, [ob], roles)
        assert math.hypot(*u) == pytest.approx(1.2)  # same speed cap
        turn = course_change_deg(desired, u)
        if expected_role == "stand_on":
            assert turn == pytest.approx(0.0)
        else:
            assert S.min_alteration_deg - 1e-9 <= turn <= S.max_alteration_deg + 1e-9


def test_that_a_stand_on_vessel_turns_to_starboard_only_after_the_give_way_vessel_fails_to_act():
    # the other comes from port on a collision course and holds it (fails to give way)
    own_pos, own_vel = ORIGIN, vel(0)
    other_at = lambda t: np.array([20.0, -20.0]) + vel(90) * t  # noqa: E731
    memory, turns = ColregsMemory(), []
    for t in np.arange(0.0, 14.0, 1.0):
        own_pos = vel(0) * t
        obs = [contact("p", other_at(t), vel(90))]
        roles, memory = assess(S, memory, own_pos, own_vel, NORTH, obs, float(t))
        u = manoeuvre(S, vel(0), own_pos, own_vel, NORTH, obs, roles)
        turns.append((t, roles["p"], course_change_deg(vel(0), u)))
    for t, role, turn in turns:
        if t < S.stand_on_patience_s:
            assert role == "stand_on" and turn == pytest.approx(0.0)
        else:
            assert role == "stand_on_acting" and turn >= S.min_alteration_deg - 1e-9  # starboard, never port


def test_that_a_stand_on_vessel_keeps_course_when_the_give_way_vessel_does_act():
    memory = ColregsMemory()
    for t in np.arange(0.0, 14.0, 1.0):
        own_pos = vel(0) * t
        # the other gives way: it turns to starboard (south of east) at t = 1 and so passes astern
        other_pos = np.array([20.0, -20.0]) + (vel(90) * t if t < 1 else vel(90) + vel(150) * (t - 1))
        other_vel = vel(90) if t < 1 else vel(150)
        obs = [contact("p", other_pos, other_vel)]
        roles, memory = assess(S, memory, own_pos, vel(0), NORTH, obs, float(t))
        assert roles["p"] == "stand_on" if t == 0.0 else roles["p"] in ("stand_on", "none")
        assert course_change_deg(vel(0), manoeuvre(S, vel(0), own_pos, vel(0), NORTH, obs, roles)) == 0.0


def test_that_every_vessel_of_a_symmetric_eight_way_circle_swap_turns_to_starboard():
    n, radius = 8, 20.0
    pos = [radius * vel(360.0 * i / n) for i in range(n)]
    v = [-p / radius for p in pos]  # 1 m/s toward the centre
    for i in range(n):
        others = [contact(f"v{j}", pos[j], v[j]) for j in range(n) if j != i]
        heading = math.atan2(v[i][1], v[i][0])
        roles, _ = assess(S, ColregsMemory(), pos[i], v[i], heading, others, 0.0)
        assert roles[f"v{(i + n // 2) % n}"] == "head_on"
        assert sorted(roles.values()).count("give_way") == 3
        u = manoeuvre(S, v[i], pos[i], v[i], heading, others, roles)
        assert course_change_deg(v[i], u) >= S.min_alteration_deg - 1e-9


def test_that_the_rule_layer_alone_resolves_an_eight_vessel_circle_swap_without_deadlock():
    # point-mass vessels that fly U' exactly (no QP beneath): the starboard roundabout must
    # bring all eight to the far side with their 1.5 m discs apart (measured minimum 3.0 m)
    n, radius, speed, disc, dt = 8, 20.0, 0.5, 1.5, 0.25
    pos = [radius * vel(360.0 * i / n) for i in range(n)]
    target = [-p for p in pos]
    velocity = [(t - p) / np.linalg.norm(t - p) * speed for p, t in zip(pos, target)]
    memory = [ColregsMemory() for _ in range(n)]
    min_separation = math.inf
    for k in range(int(120.0 / dt)):
        new = []
        for i in range(n):
            to_target = target[i] - pos[i]
            dist = np.linalg.norm(to_target)
            u = to_target / dist * min(speed, dist) if dist > 1e-9 else np.zeros(2)
            others = [Obstacle(f"v{j}", pos[j], velocity[j], disc, 1.0) for j in range(n) if j != i]
            heading = math.atan2(velocity[i][1], velocity[i][0])
            roles, memory[i] = assess(S, memory[i], pos[i], velocity[i], heading, others, k * dt,
                                      own_disc_radius_m=disc)
            new.append(manoeuvre(S, u, pos[i], velocity[i], heading, others, roles, own_disc_radius_m=disc))
        velocity = [v if np.linalg.norm(v) > 1e-6 else velocity[i] * 1e-6 for i, v in enumerate(new)]
        pos = [p + dt * v for p, v in zip(pos, new)]
        min_separation = min(min_separation, min(np.linalg.norm(pos[i] - pos[j]) - 2 * disc
                                                 for i in range(n) for j in range(i + 1, n)))
    assert min_separation > 0.0
    assert all(np.linalg.norm(p - t) < 1.0 for p, t in zip(pos, target))


def test_that_every_vessel_of_paper_case_2_gets_a_starboard_bias():
    start = [np.array(p, float) for p in ([0, 0], [0, 30], [0, 15], [30, 15])]
    target = [np.array(p, float) for p in ([30, 30], [30, 0], [30, 15], [0, 15])]
    vels = [(t - s) / np.linalg.norm(t - s) for s, t in zip(start, target)]
    settings = ColregsSettings(risk_clearance_m=3.0)
    for i in range(4):
        others = [Obstacle(f"c{j}", start[j], vels[j], 3.5, 2.0) for j in range(4) if j != i]
        heading = math.atan2(vels[i][1], vels[i][0])
        roles, _ = assess(settings, ColregsMemory(), start[i], vels[i], heading, others, 0.0, own_disc_radius_m=3.5)
        u = manoeuvre(settings, vels[i], start[i], vels[i], heading, others, roles, own_disc_radius_m=3.5)
        assert course_change_deg(vels[i], u) > 0.0, (i, roles)


def test_that_disabled_rules_give_no_roles_and_leave_u_unchanged():
    off = ColregsSettings(enabled=False)
    ob = [contact("c", [30.0, 0.0], vel(180))]
    roles, memory = assess(off, ColregsMemory(), ORIGIN, vel(0), NORTH, ob, 0.0)
    assert roles == {"c": "none"} and not memory.contacts
    np.testing.assert_array_equal(manoeuvre(off, vel(0), ORIGIN, vel(0), NORTH, ob, {"c": "head_on"}), vel(0))


def test_that_colregs_settings_load_from_a_table_and_reject_bad_values():
    s = from_mapping(ColregsSettings, {"risk_clearance_m": 5.0}, source="companion.toml", prefix="colregs")
    assert s.risk_clearance_m == 5.0
    with pytest.raises(ConfigError, match="colregs.overtaking_abaft_deg"):
        from_mapping(ColregsSettings, {"overtaking_abaft_deg": 45.0}, source="companion.toml", prefix="colregs")
    with pytest.raises(ConfigError, match="min_alteration_deg"):
        from_mapping(ColregsSettings, {"min_alteration_deg": 80.0, "max_alteration_deg": 60.0}, source="c.toml")


def test_that_a_contact_past_its_closest_approach_asks_for_no_turn_even_with_its_role_held():
    # own heads north at 0.4 m/s; a slower vessel 5 m to starboard, same course: range steady
    # (tcpa = 0 at 0.25 m/s relative speed), which never "opens" to release the role
    own_vel = vel(0, 0.4)
    slow = contact("s", (0.0, 5.0), vel(0, 0.15))
    assert cpa(ORIGIN, own_vel, slow.pos_ned_m, slow.vel_ned_mps)[1] <= 0.0
    u = manoeuvre(S, own_vel, ORIGIN, own_vel, NORTH, [slow], {"s": "stand_on_acting"})
    np.testing.assert_allclose(u, own_vel)


def test_that_a_stalled_pair_keeps_its_starboard_bias():
    # both stopped nose to nose: no relative motion, so the bias that breaks the deadlock stays
    other = contact("o", (6.0, 0.0), vel(180, 0.0))
    u = manoeuvre(S, vel(0, 0.4), ORIGIN, vel(0, 0.0), NORTH, [other], {"o": "head_on"})
    assert course_change_deg(vel(0), u) >= S.min_alteration_deg - 1e-9


def test_that_running_alongside_a_vessel_at_its_own_speed_drops_the_turn():
    # own pushed ahead of non-yielding traffic at the same velocity: turning away only keeps it there
    same = vel(265, 0.27)
    other = contact("t", (-3.0, 5.0), same)
    u = manoeuvre(S, vel(200, 0.25), ORIGIN, same, math.radians(265), [other], {"t": "stand_on_acting"})
    np.testing.assert_allclose(u, vel(200, 0.25))


# -- Rule 17 in time (issue 10) ---------------------------------------------------------------------
def test_that_rule_17_acts_at_once_when_overtaken_by_a_vessel_faster_than_our_top_speed():
    from companion.guidance.colregs import rule_17_act_in_time
    from companion.obstacle import Obstacle
    own, vel = np.zeros(2), np.array([0.4, 0.0])
    fast = Obstacle("x", np.array([-40.0, 0.0]), np.array([0.9, 0.0]), 3.5, 2.0)
    slow = Obstacle("x", np.array([-40.0, 0.0]), np.array([0.5, 0.0]), 3.5, 2.0)
    # 0.9 > 0.55: act now, 66 s before contact; 0.5 < 0.55: only once contact is within act_time_s
    assert rule_17_act_in_time("overtaken", own, vel, fast, 7.0, 25.0, 0.55)
    assert not rule_17_act_in_time("overtaken", own, vel, slow, 7.0, 25.0, 0.55)     # (40-7)/0.1 = 330 s
    assert not rule_17_act_in_time("overtaken", own, vel, fast, 7.0, 0.0, math.inf)  # the paper's rule layer
    crossing = Obstacle("y", np.array([10.0, -10.0]), np.array([0.0, 0.5]), 3.5, 2.0)
    # closing on own at ~(0.4, -0.5): contact when the centres are 7 m apart; with act_time_s 25 s it acts
    assert rule_17_act_in_time("stand_on", own, vel, crossing, 7.0, 25.0, 0.55)
    assert not rule_17_act_in_time("stand_on", own, vel, crossing, 7.0, 5.0, 0.55)


def test_that_the_screened_assess_and_its_positional_call_give_the_loops_roles_and_memory_along_encounters():
    """assess on (speed, separation, dcpa, tcpa) computed already (screened) and colregs.assess_screened (the pilot's
    positional call) against assess's own loop: the same roles and memory, step by step, with rule 17 action, slow
    readings and releases among them."""
    from dataclasses import replace
    from companion.guidance import colregs
    settings = replace(S, stopped_role_hold_s=2.0)
    rng = np.random.default_rng(5)
    kinds = set()
    for _ in range(60):
        k = int(rng.integers(1, 5))
        obs = []
        for i in range(k):
            a, r = rng.uniform(-math.pi, math.pi), rng.uniform(5.0, 30.0)
            p = np.array([r * math.cos(a), r * math.sin(a)])
            speed = float(rng.choice([0.0, 0.02, 0.3, 0.6, 1.0]))
            c = math.atan2(-p[1], -p[0]) + rng.uniform(-0.5, 0.5)
            obs.append(contact(f"c{i}", p, vel(math.degrees(c), speed), rng.uniform(0.5, 3.0)))
        own_v, mems = vel(rng.uniform(-30.0, 30.0), 0.5), [ColregsMemory()] * 3
        for step in range(40):
            t = 0.5 * step
            own = own_v * t
            now = [contact(ob.ident, ob.pos_ned_m + ob.vel_ned_mps * t * (step % 7 != 3), ob.vel_ned_mps
                           * (0.0 if step > 25 and ob.ident == "c0" else 1.0), ob.disc_radius_m) for ob in obs]
            radii = [1.5 + ob.disc_radius_m for ob in now]
            screened = ([math.hypot(*ob.vel_ned_mps) for ob in now],
                        [math.hypot(ob.pos_ned_m[0] - own[0], ob.pos_ned_m[1] - own[1]) - rr
                         for ob, rr in zip(now, radii)],
                        *map(list, zip(*[colregs._cpa_xy(own[0], own[1], own_v[0], own_v[1], ob.pos_ned_m[0],
                                                          ob.pos_ned_m[1], ob.vel_ned_mps[0], ob.vel_ned_mps[1])
                                          for ob in now])))
            kw = dict(own_disc_radius_m=1.5, act_time_s=8.0, own_max_speed_mps=0.55)
            got = [assess(settings, mems[0], own, own_v, 0.1, now, t, **kw),
                   assess(settings, mems[1], own, own_v, 0.1, now, t, **kw, screened=screened),
                   colregs.assess_screened(settings, mems[2], own, own_v, 0.1, now, t, 1.5, 8.0, 0.55, None, screened)]
            for roles, mem in got[1:]:
                assert roles == got[0][0] and list(roles) == list(got[0][0])
                assert dict(mem.contacts) == dict(got[0][1].contacts)
            mems = [m for _, m in got]
            kinds |= set(got[0][0].values())
    assert {"give_way", "stand_on", "stand_on_acting", "none"} <= kinds


def test_that_the_turn_constants_are_computed_once_per_settings_object_and_are_its_own():
    from dataclasses import replace
    from companion.guidance import colregs
    want = (math.radians(S.min_alteration_deg), math.radians(S.max_alteration_deg), math.radians(S.alteration_step_deg))
    got = colregs._turn_constants(S)
    assert got[:3] == want and got[3] == int(math.floor((want[1] - want[0]) / want[2] + 1e-9))
    assert got[4:] == (S.risk_tcpa_s, S.risk_clearance_m) and colregs._turn_constants(S) is got
    other = replace(S, max_alteration_deg=S.max_alteration_deg + 10.0, risk_tcpa_s=S.risk_tcpa_s + 1.0)
    assert colregs._turn_constants(other)[1] == math.radians(other.max_alteration_deg)
    assert colregs._turn_constants(other)[4] == other.risk_tcpa_s and colregs._turn_constants(S) is got


def test_that_the_memory_assess_builds_for_its_own_dict_is_the_constructors():
    import dataclasses
    from companion.guidance import colregs
    kept = {"a": ContactMemory("give_way", 1.0, 5.0), "b": ContactMemory("stand_on", 2.0, 3.0, True)}
    mine, made = colregs._memory_of(dict(kept)), ColregsMemory(kept)
    assert type(mine) is ColregsMemory and mine == made and list(mine.contacts) == ["a", "b"]
    with pytest.raises(TypeError):
        mine.contacts["c"] = None                                    # read-only, as the constructor's
    with pytest.raises(dataclasses.FrozenInstanceError):
        mine.contacts = {}
