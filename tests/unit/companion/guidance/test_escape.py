import math

import numpy as np
import pytest

from companion.guidance.avoidance import avoid_cones
from companion.guidance.escape import COURSE_STEP_DEG, SPEED_FRACTIONS, Envelope, escape_velocity, track_clearance_m, unicycle_tracks
from companion.obstacle import Obstacle
from companion.zones import ZONE_IDENT_PREFIX

ENV = Envelope(turn_rate_radps=0.3, accel_mps2=0.06, top_speed_mps=0.55, lag_s=1.5)


def contact(pos, vel, ident="mmsi:1", radius=3.5):
    return Obstacle(ident, np.array(pos, float), np.array(vel, float), radius, 2.0)


def test_that_a_held_course_and_speed_is_a_straight_line():
    t = np.arange(0.0, 10.01, 0.5)
    tr = unicycle_tracks(np.array([1.0, 2.0]), math.pi / 2, 0.4, np.zeros(1), np.array([0.4]), np.zeros(1), ENV, t)
    assert np.allclose(tr[0], np.array([1.0, 2.0]) + 0.4 * t[:, None] * np.array([0.0, 1.0]), atol=1e-12)


def test_that_speeding_up_follows_the_acceleration_after_the_lag():
    # from rest, 0.5 m/s^2 to 1 m/s after a 1 s lag: 0 m at 1 s, 1 m at 3 s (half of 1 m/s x 2 s), 3 m at 5 s
    env = Envelope(1.0, 0.5, 1.0, lag_s=1.0)
    t = np.arange(0.0, 5.01, 0.5)
    tr = unicycle_tracks(np.zeros(2), 0.0, 0.0, np.zeros(1), np.array([1.0]), np.zeros(1), env, t)
    assert tr[0, 2, 0] == pytest.approx(0.0) and tr[0, 6, 0] == pytest.approx(1.0) and tr[0, 10, 0] == pytest.approx(3.0)


def test_that_a_turn_follows_the_circle_of_its_rate():
    # 1 m/s, 90 deg to starboard at pi/4 rad/s: after 2 s at (sin(w t), 1 - cos(w t)) / w = (4/pi, 4/pi)
    env = Envelope(math.pi / 4, 0.1, 1.0)
    t = np.arange(0.0, 2.0 + 1e-9, 0.001)
    tr = unicycle_tracks(np.zeros(2), 0.0, 1.0, np.array([math.pi / 2]), np.array([1.0]), np.zeros(1), env, t)
    assert tr[0, -1] == pytest.approx([4 / math.pi, 4 / math.pi], abs=1e-5)


def test_that_the_clearance_is_the_least_disc_separation_over_the_horizon():
    own = np.zeros((1, 21, 2))                      # holding still at the origin
    ob = contact([10.0, 0.0], [-1.0, 0.0])          # straight at us: centres meet at 10 s
    assert track_clearance_m(own, np.arange(0.0, 10.01, 0.5), 3.5, [ob])[0] == pytest.approx(-7.0)
    assert track_clearance_m(own[:, :11], np.arange(0.0, 5.01, 0.5), 3.5, [ob])[0] == pytest.approx(10 - 5 - 7.0)


def test_that_a_zone_edge_counts_as_its_half_plane():
    # the edge's point 10 m north, own running east along it: sailing past the point is not past the shore
    t = np.arange(0.0, 20.01, 0.5)
    east = unicycle_tracks(np.zeros(2), math.pi / 2, 0.5, np.zeros(1), np.array([0.5]), np.zeros(1), ENV, t)
    edge = contact([10.0, 0.0], [0.0, 0.0], ident=ZONE_IDENT_PREFIX + "a:0", radius=0.0)
    assert track_clearance_m(east, t, 3.5, [edge])[0] == pytest.approx(10.0 - 3.5)


def test_that_a_faster_overtaker_is_escaped_sideways_where_the_truncated_cone_runs_ahead():
    # own at top speed north, a 1.0 m/s contact 13 m of separation astern on our track: the cone truncated at
    # the 25 s band time keeps straight ahead (with the 1 m margin it catches us at 12 / 0.45 = 26.7 s); the
    # 50 s look-ahead sees it catch us (at 13 / 0.45 = 28.9 s)
    own_pos, own_vel = np.zeros(2), np.array([0.55, 0.0])
    ob = contact([-20.0, 0.0], [1.0, 0.0])
    cone = avoid_cones(own_vel, own_pos, 3.5, [ob], sides={}, horizon_s=25.0, h_s=6.0, margin_m=1.0,
                       max_speed_mps=0.55)
    assert np.allclose(cone.result.vel_ned_mps, own_vel, atol=1e-6)
    choice = escape_velocity(own_vel, own_pos, 0.0, own_vel, 3.5, [ob], env=ENV, horizon_s=50.0, clearance_m=3.0)
    assert choice.safe and choice.clearance_m >= 3.0
    V = choice.vel_ned_mps
    assert abs(V[1]) > 0.3 and math.hypot(*V) <= 0.55 + 1e-9        # out of its path, within our top speed
    # the clearance it claims, checked on a fine grid of the same manoeuvre
    t = np.arange(0.0, 50.0 + 1e-9, 0.05)
    tr = unicycle_tracks(own_pos, 0.0, 0.55, np.array([math.atan2(V[1], V[0])]), np.array([math.hypot(*V)]),
                         np.zeros(1), ENV, t)
    assert track_clearance_m(tr, t, 3.5, [ob])[0] == pytest.approx(choice.clearance_m, abs=0.05)


def test_that_without_a_clear_escape_the_largest_clearance_answers():
    # three 1 m/s contacts closing from north, east and west, 2 m of separation: nothing keeps 3 m
    obs = [contact([9.0, 0.0], [-1.0, 0.0], "a"), contact([0.0, 9.0], [0.0, -1.0], "b"),
           contact([0.0, -9.0], [0.0, 1.0], "c")]
    choice = escape_velocity(np.array([0.4, 0.0]), np.zeros(2), 0.0, np.zeros(2), 3.5, obs, env=ENV,
                             horizon_s=50.0, clearance_m=3.0)
    assert not choice.safe
    # the largest clearance over the courses (7.5 deg) and speeds, enumerated here
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    best = -math.inf
    for course in np.radians(np.arange(-180.0, 180.0, 7.5)):
        for speed in (0.0, *(0.55 * f for f in SPEED_FRACTIONS)):
            tr = unicycle_tracks(np.zeros(2), 0.0, 0.0, np.array([course]), np.array([speed]), np.zeros(1), ENV, t)
            best = max(best, track_clearance_m(tr, t, 3.5, obs)[0])
    assert choice.clearance_m == pytest.approx(best, abs=0.01) and choice.clearance_m < 3.0


def test_that_without_a_clear_escape_the_escape_held_stays_within_the_slack_of_the_largest_clearance():
    # under AIS noise near-equal max-CPA courses on either side of a contact swapped with each report
    # (fast-4-00451): the previous answer stays while it keeps within hold_clearance_m of the largest
    obs = [contact([-10.0, 0.0], [1.2, 0.0])]    # 2 m of separation dead astern, closing at 0.8 m/s
    U, own_vel = np.array([0.4, 0.0]), np.array([0.4, 0.0])
    kw = dict(env=ENV, horizon_s=50.0, clearance_m=3.0, hold_clearance_m=1.0)
    best = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, obs, **kw)
    assert not best.safe
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    near, far = None, None
    for course in np.radians(np.arange(-180.0, 180.0, 1.0)):     # held answers 0.3-0.9 m and > 1.2 m worse
        v = 0.55 * np.array([math.cos(course), math.sin(course)])
        tr = unicycle_tracks(np.zeros(2), 0.0, 0.4, np.array([course]), np.array([0.55]), np.zeros(1), ENV, t)
        lost = best.clearance_m - track_clearance_m(tr, t, 3.5, obs)[0]
        if near is None and 0.3 <= lost <= 0.9:
            near = v
        if far is None and lost >= 1.2:
            far = v
    assert near is not None and far is not None
    kept = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, obs, previous=near, **kw)
    assert np.allclose(kept.vel_ned_mps, near) and kept.clearance_m < best.clearance_m
    given_up = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, obs, previous=far, **kw)
    assert np.allclose(given_up.vel_ned_mps, best.vel_ned_mps) and given_up.clearance_m == best.clearance_m


def test_that_the_escape_held_wins_a_near_tie():
    own_pos, own_vel = np.zeros(2), np.array([0.55, 0.0])
    ob = contact([-20.0, 0.0], [1.0, 0.0])
    free = escape_velocity(own_vel, own_pos, 0.0, own_vel, 3.5, [ob], env=ENV, horizon_s=50.0, clearance_m=3.0)
    mirror = free.vel_ned_mps * np.array([1.0, -1.0])     # the other side: as good, by symmetry
    held = escape_velocity(own_vel, own_pos, 0.0, own_vel, 3.5, [ob], env=ENV, horizon_s=50.0, clearance_m=3.0,
                           previous=mirror)
    assert np.allclose(held.vel_ned_mps, mirror)


def test_that_the_escape_held_stays_while_it_keeps_most_of_the_clearance():
    # a held escape that keeps 2.5 m (under the 3 m asked of a new choice) is kept with 1 m of slack,
    # and given up for the cheapest clear one without it
    own_pos, own_vel = np.zeros(2), np.array([0.55, 0.0])
    ob = contact([-20.0, 0.0], [1.0, 0.0])
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    held, clear = None, None
    for course in np.radians(np.arange(0.0, 180.0, 1.0)):        # the first course to starboard keeping 2.5 m
        tr = unicycle_tracks(own_pos, 0.0, 0.55, np.array([course]), np.array([0.55]), np.zeros(1), ENV, t)
        c = track_clearance_m(tr, t, 3.5, [ob])[0]
        if 2.5 <= c < 3.0:
            held, clear = 0.55 * np.array([math.cos(course), math.sin(course)]), c
            break
    assert held is not None
    args = (own_vel, own_pos, 0.0, own_vel, 3.5, [ob])
    kept = escape_velocity(*args, env=ENV, horizon_s=50.0, clearance_m=3.0, previous=held, hold_clearance_m=1.0)
    assert np.allclose(kept.vel_ned_mps, held) and kept.clearance_m == pytest.approx(clear) and kept.safe
    fresh = escape_velocity(*args, env=ENV, horizon_s=50.0, clearance_m=3.0, previous=held, hold_clearance_m=0.0)
    assert not np.allclose(fresh.vel_ned_mps, held) and fresh.clearance_m >= 3.0


def _later_clearance(vel, own_vel, ob, from_s=25.0):
    """The least separation from from_s on of the track the look-ahead drives toward vel (own at 0, heading north)."""
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    s, course = math.hypot(vel[0], vel[1]), math.atan2(vel[1], vel[0])
    tr = unicycle_tracks(np.zeros(2), 0.0, math.hypot(*own_vel), np.array([course]), np.array([s]), np.zeros(1), ENV, t)
    k = int(round(from_s / 0.5))
    return track_clearance_m(tr, t, 3.5, [ob])[0], track_clearance_m(tr[:, k:], t[k:], 3.5, [ob])[0]


def test_that_inside_a_disc_the_max_cpa_tie_goes_to_an_escape_clear_again_later():
    # fast-8-01415: the tracked disc came up around us (-2 m now, the least any candidate has): every candidate
    # that does not close further scores the present's -2 m; the cheapest of them, U' = the contact's own
    # velocity, stays 2 m inside it for the whole horizon while the truth closes. Rule 2(b): open the range.
    ob = contact([-5.0, 0.0], [0.3, 0.0])
    U, own_vel = np.array([0.3, 0.0]), np.array([0.4, 0.0])
    stay, stay_later = _later_clearance(U, own_vel, ob)
    assert stay == pytest.approx(-2.0, abs=0.01) and stay_later < -1.5      # U' ties and stays inside
    kw = dict(env=ENV, horizon_s=50.0, clearance_m=3.0)
    choice = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], apart_later=True, **kw)
    now, later = _later_clearance(choice.vel_ned_mps, own_vel, ob)
    assert not choice.safe and choice.clearance_m == pytest.approx(-2.0, abs=0.01) and now == pytest.approx(-2.0, abs=0.01)
    assert later >= 3.0                                                     # apart by the clearance asked, later
    off = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], **kw)  # the default ([guidance] key off): U'
    assert np.allclose(off.vel_ned_mps, U) and off.clearance_m == pytest.approx(-2.0, abs=0.01)


def test_that_a_held_max_cpa_escape_that_stays_inside_the_disc_is_given_up():
    # the hold (within 0.3 m of the largest clearance) kept a velocity that never left the disc (fast-8-01415:
    # a near-stop held 15 s while the contact's truth closed 3 m); it must also be within the slack later on
    ob = contact([-5.0, 0.0], [0.3, 0.0])
    U, own_vel, held = np.array([-0.4, 0.0]), np.array([0.4, 0.0]), np.array([0.3, 0.0])
    kw = dict(env=ENV, horizon_s=50.0, clearance_m=3.0, previous=held, hold_cost=0.05, hold_clearance_m=1.0,
              hold_max_cpa_m=0.3)
    choice = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], apart_later=True, **kw)
    assert _later_clearance(held, own_vel, ob)[1] < -1.5
    assert not np.allclose(choice.vel_ned_mps, held) and _later_clearance(choice.vel_ned_mps, own_vel, ob)[1] >= 3.0
    assert np.allclose(escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], **kw).vel_ned_mps, held)  # off: held


def test_that_a_clear_escape_ends_out_of_the_faster_contacts_path():
    # fast-5-01425, fast-8-02171: running ahead on the track of a contact barely faster than us keeps the clearance
    # over the horizon and was held for 200 s (no arrival). Rule 17(b), out of its path: stopped where the
    # manoeuvre ends, the faster contact must still pass clear over the next 50 s.
    ob = contact([-14.0, 0.0], [0.58, 0.0])      # dead astern, 0.58 m/s > our 0.55, 7 m of separation
    U, own_vel = np.array([0.4, 0.0]), np.array([0.4, 0.0])
    kw = dict(env=ENV, horizon_s=50.0, clearance_m=3.0)
    ahead = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], **kw)
    assert ahead.safe and abs(ahead.vel_ned_mps[1]) < 1e-9 and ahead.vel_ned_mps[0] > 0.5    # runs ahead on its track

    def stopped_clear(vel):     # stopped where the look-ahead's track toward vel ends: the contact's least separation
        t = np.arange(0.0, 50.0 + 1e-9, 0.5)
        tr = unicycle_tracks(np.zeros(2), 0.0, 0.4, np.array([math.atan2(vel[1], vel[0])]),
                             np.array([math.hypot(*vel)]), np.zeros(1), ENV, t)
        end = tr[0, -1]
        later = contact(ob.pos_ned_m + 50.0 * ob.vel_ned_mps, ob.vel_ned_mps)
        return track_clearance_m(np.repeat(tr[:, -1:], len(t), axis=1), t, 3.5, [later])[0], end

    assert stopped_clear(ahead.vel_ned_mps)[0] < 0.0
    out = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], terminal_s=50.0, terminal_obstacles=[ob], **kw)
    assert out.safe and out.clearance_m >= 3.0
    assert stopped_clear(out.vel_ned_mps)[0] >= 0.0
    # the escape held on the contact's track is given up for it as well
    held = escape_velocity(U, np.zeros(2), 0.0, own_vel, 3.5, [ob], terminal_s=50.0, terminal_obstacles=[ob],
                           previous=ahead.vel_ned_mps, hold_cost=0.05, hold_clearance_m=1.0, **kw)
    assert np.allclose(held.vel_ned_mps, out.vel_ned_mps)


def test_that_a_held_escape_keeps_to_its_side_of_the_faster_contacts_track_while_one_there_is_clear():
    # A 1 m/s overtaker from dead astern; we hold an escape to port (-36 deg) that now keeps only 2.5 m (no
    # slack: not acceptable), and U' points to starboard. Without keep_side the cheapest clear candidate is
    # across the contact's track (+45 deg); with it, the cheapest clear one on our side (-45 deg, as clear):
    # fast-10-00275 changed side five times in 27 s and ended 6.6 m off the track where the discs need 7.
    # A shore edge 8 m to port leaves no clear candidate on that side: then the other side, as before.
    own_pos, own_vel, U = np.zeros(2), np.array([0.55, 0.0]), np.array([0.3, 0.3])
    ob = contact([-20.0, 0.0], [1.0, 0.0])
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    held = None
    for course in np.radians(-np.arange(0.0, 180.0, 1.0)):        # the first course to port keeping 2.5 m
        tr = unicycle_tracks(own_pos, 0.0, 0.55, np.array([course]), np.array([0.55]), np.zeros(1), ENV, t)
        if 2.5 <= track_clearance_m(tr, t, 3.5, [ob])[0] < 3.0:
            held = 0.55 * np.array([math.cos(course), math.sin(course)])
            break
    assert held is not None and held[1] < 0.0
    shore = contact([0.0, -8.0], [0.0, 0.0], ident=ZONE_IDENT_PREFIX + "a:0", radius=0.0)

    def choose(obstacles, keep_side):
        return escape_velocity(U, own_pos, 0.0, own_vel, 3.5, obstacles, env=ENV, horizon_s=50.0, clearance_m=3.0,
                               previous=held, hold_clearance_m=0.0, terminal_obstacles=[ob], keep_side=keep_side)

    free, kept = choose([ob], False), choose([ob], True)
    assert free.safe and free.vel_ned_mps[1] > 0.0                  # across its track
    assert kept.safe and kept.vel_ned_mps[1] < 0.0 and kept.clearance_m >= 3.0   # our side, clear
    assert not np.allclose(kept.vel_ned_mps, held)
    # the cheapest clear candidate to port: every candidate of the grid that costs less and ends on the port side
    # of the contact's track (y < 0) is not clear
    for c in np.radians(np.arange(0.0, 360.0, COURSE_STEP_DEG)):
        for f in SPEED_FRACTIONS:
            v = f * 0.55 * np.array([math.cos(c), math.sin(c)])
            if np.sum((v - U) ** 2) >= np.sum((kept.vel_ned_mps - U) ** 2) - 1e-9:
                continue
            tr = unicycle_tracks(own_pos, 0.0, 0.55, np.array([(c + math.pi) % (2 * math.pi) - math.pi]),
                                 np.array([f * 0.55]), np.zeros(1), ENV, t)
            assert tr[0, -1, 1] >= 0.0 or track_clearance_m(tr, t, 3.5, [ob])[0] < 3.0
    walled = choose([ob, shore], True)
    assert walled.safe and walled.vel_ned_mps[1] > 0.0              # no clear candidate to port: the other side
