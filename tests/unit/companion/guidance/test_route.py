"""The route planner against hand-computed shortest paths and a dense clearance check."""

import math

import numpy as np
import pytest

from companion.guidance.route import next_waypoint_index, plan_route
from companion.zones import circle_zone, clearance_m, polygon_zone


def _min_clearance_along(route, zones, step_m=0.01):
    w = route.waypoints_ned_m
    pts = np.concatenate([a + np.linspace(0, 1, max(2, int(np.hypot(*(b - a)) / step_m)))[:, None] * (b - a)
                          for a, b in zip(w[:-1], w[1:])])
    return min(clearance_m(z, p) for z in zones for p in pts[::5])


def test_that_a_clear_line_is_the_route():
    r = plan_route([0, 0], [30, 40], [polygon_zone("exclusion", [[100, 100], [110, 100], [110, 110]])], 2.0)
    assert r.found and len(r.waypoints_ned_m) == 2 and r.length_m == pytest.approx(50.0)


def test_that_the_route_around_a_square_is_near_the_exact_shortest_path():
    """Exact: tangent (11 m) + arc (36.87 deg at 2 m) on each side of a 10 m edge offset by c = 2 m."""
    zone = polygon_zone("exclusion", [[0, 0], [10, 0], [10, 10], [0, 10]])
    r = plan_route([-10, 5], [20, 5], [zone], 2.0)
    tangent = math.sqrt(125 - 4)
    tangent_point_rad = math.atan2(5, -10) + math.acos(2 / math.sqrt(125)) - 2 * math.pi   # -126.87 deg
    arc = 2.0 * (math.radians(-90.0) - tangent_point_rad)
    exact = 2 * (tangent + arc) + 10.0
    assert tangent == pytest.approx(11.0) and arc == pytest.approx(2 * math.radians(36.8699), rel=1e-4)
    assert r.found
    assert exact - 1e-6 <= r.length_m <= exact * 1.03
    assert _min_clearance_along(r, [zone]) >= 2.0 - 1e-3


def test_that_a_gap_narrower_than_the_clearance_is_not_taken():
    west = polygon_zone("exclusion", [[0, -20], [10, -20], [10, -1.5], [0, -1.5]])
    east = polygon_zone("exclusion", [[0, 1.5], [10, 1.5], [10, 20], [0, 20]])
    r = plan_route([-10, 0], [20, 0], [west, east], 2.0)        # gap 3 m < 2 x 2 m
    assert r.found and r.length_m > 50   # around a block: about 2 x 22.3 + 10
    assert _min_clearance_along(r, [west, east]) >= 2.0 - 1e-3
    wide = plan_route([-10, 0], [20, 0], [west, east], 1.4)     # 3 m > 2 x 1.4 m: straight through
    assert wide.length_m == pytest.approx(30.0)


def test_that_a_concave_bay_does_not_trap_the_route():
    bay = polygon_zone("exclusion", [[0, 0], [20, 0], [20, 20], [15, 20], [15, 5], [5, 5], [5, 20], [0, 20]])
    start, goal = [10, 15], [10, -10]       # inside the U's opening, target behind its bottom
    r = plan_route(start, goal, [bay], 1.5)
    assert r.found and _min_clearance_along(r, [bay]) >= 1.5 - 1e-3
    assert r.length_m > 25 + 10   # it must leave the bay first


def test_that_an_inclusion_channel_route_turns_its_inner_corner():
    channel = polygon_zone("inclusion", [[0, 0], [30, 0], [30, 30], [20, 30], [20, 10], [0, 10]])  # an L
    r = plan_route([5, 5], [25, 25], [channel], 2.0)
    assert r.found and len(r.waypoints_ned_m) > 2
    assert _min_clearance_along(r, [channel]) >= 2.0 - 1e-3


def test_that_ring_nodes_route_around_a_buoy_and_a_goal_in_land_is_not_found():
    buoy = circle_zone("exclusion", [10, 0], 3.0)
    r = plan_route([0, 0], [20, 0], [buoy], 1.0)
    assert r.found and _min_clearance_along(r, [buoy]) >= 1.0 - 1e-3
    assert 20.0 < r.length_m < 20.0 + 2 * (4.0 * (math.pi / 2) - 4.0) + 3.0
    assert not plan_route([0, 0], [10, 0], [buoy], 1.0).found


def test_that_the_waypoint_advances_when_reached_or_passed():
    zone = polygon_zone("exclusion", [[0, 0], [10, 0], [10, 10], [0, 10]])
    r = plan_route([-10, 5], [20, 5], [zone], 2.0)
    w = r.waypoints_ned_m
    assert next_waypoint_index(r, w[0], 1, 0.5) == 1
    assert next_waypoint_index(r, w[1], 1, 0.5) == 2
    assert next_waypoint_index(r, w[-1] + 100, 1, 0.5) == len(w) - 1


def test_that_following_a_route_walks_its_corners_and_replans_when_pushed_off():
    from companion.guidance.route import follow_route

    zone = polygon_zone("exclusion", [[0, 0], [10, 0], [10, 10], [0, 10]])
    st, wp = follow_route(None, [zone], [-10, 5], [20, 5], clearance_m_=2.0, switch_radius_m=1.0)
    first = st.route.waypoints_ned_m[1]
    assert np.allclose(wp, first) and st.replans == 0
    st2, wp2 = follow_route(st, [zone], first, [20, 5], clearance_m_=2.0, switch_radius_m=1.0)
    assert st2.index == 2 and np.allclose(wp2, st.route.waypoints_ned_m[2])
    # Pushed to the far side of the square: the old leg crosses the land, so it plans again from there.
    st3, wp3 = follow_route(st2, [zone], [5, 13], [20, 5], clearance_m_=2.0, switch_radius_m=1.0)
    assert st3.replans == 1 and np.allclose(st3.route.waypoints_ned_m[0], [5, 13])
    # A new goal plans a new route.
    st4, _ = follow_route(st3, [zone], [5, 13], [30, 30], clearance_m_=2.0, switch_radius_m=1.0)
    assert np.allclose(st4.route.waypoints_ned_m[-1], [30, 30])


def test_that_cutting_a_rounded_corner_within_the_switch_radius_does_not_replan():
    # The concave bay's headland (as tools.sitl ran it): in reach of the first arc corner the
    # waypoint moves to the next one, whose leg cuts the arc's chord (4.38 m of 4.5 m); that
    # replanned every control step (~0.1 s each over MAVLink, the autopilot left on a stale course).
    from companion.guidance.route import follow_route

    bay = polygon_zone("exclusion", [[15, -20], [45, -20], [45, 20], [15, 20], [15, 12], [37, 12], [37, -12],
                                     [15, -12]])
    goal = np.array([60.0, 0.0])
    st, wp = follow_route(None, [bay], [0, 1], goal, clearance_m_=4.5, switch_radius_m=3.5)
    assert np.allclose(wp, [10.5, 21.2], atol=0.1)
    for pos in ([9.21, 17.97], [9.25, 18.04], [9.30, 18.15]):
        st, wp = follow_route(st, [bay], pos, goal, clearance_m_=4.5, switch_radius_m=3.5)
    assert st.index == 2 and st.replans == 0


def test_that_a_vessel_pushed_along_the_shore_inside_the_clearance_does_not_replan_every_few_steps():
    # Pushed round a square at 3 m (the route keeps 4.5 m), 0.04 m a step, past several arc corners:
    # measured against the full clearance this replanned 114 times in 800 steps (~0.1 s each); each
    # leg is now held to the clearance it had when accepted.
    from companion.guidance.route import follow_route, leg_clearance_m

    zone = polygon_zone("exclusion", [[0, 0], [10, 0], [10, 10], [0, 10]])
    goal = np.array([20.0, 5.0])
    st, _ = follow_route(None, [zone], [-10, 5], goal, clearance_m_=4.5, switch_radius_m=3.5)
    path = [(n, -3.0) for n in np.arange(-3.0, 13.0, 0.04)] + [(13.0, e) for e in np.arange(-3.0, 13.0, 0.04)]
    indices = set()
    for p in path:
        st, wp = follow_route(st, [zone], p, goal, clearance_m_=4.5, switch_radius_m=3.5)
        indices.add(st.index)
        # never a leg that loses more than a quarter of the vessel's own 3 m
        assert leg_clearance_m(p, wp, [zone]) >= 0.75 * 3.0 - 1e-6
    assert st.replans <= 2 and len(indices) >= 3          # it walked its corners


def test_that_a_leg_accepted_near_the_shore_replans_when_it_loses_a_quarter_of_that():
    from companion.guidance.route import follow_route, leg_clearance_m

    wall = polygon_zone("exclusion", [[-50, 2], [50, 2], [50, 40], [-50, 40]])    # shore at e = 2
    goal = np.array([30.0, 0.0])
    st, wp = follow_route(None, [wall], [0, 0], goal, clearance_m_=4.5, switch_radius_m=3.5)
    assert st.replans == 0 and st.leg_clearance_m == pytest.approx(2.0)           # accepted at its own 2 m
    assert leg_clearance_m([1, 0.4], wp, [wall]) == pytest.approx(1.6)
    st, _ = follow_route(st, [wall], [1, 0.4], goal, clearance_m_=4.5, switch_radius_m=3.5)
    assert st.replans == 0                                                        # 1.6 m of 2: kept
    st, _ = follow_route(st, [wall], [2, 0.9], goal, clearance_m_=4.5, switch_radius_m=3.5)
    assert st.replans == 1                                                        # 1.1 m < 1.5 m: planned again


def test_that_leg_clearance_is_the_distance_to_the_nearest_boundary_and_zero_across_land():
    from companion.guidance.route import leg_clearance_m
    from companion.zones import circle_zone

    square = polygon_zone("exclusion", [[0, 0], [10, 0], [10, 10], [0, 10]])
    buoy = circle_zone("exclusion", [30, 0], 2.0)
    assert leg_clearance_m([-5, -3], [15, -3], [square]) == pytest.approx(3.0)    # parallel to the south edge
    assert leg_clearance_m([-5, 5], [15, 5], [square]) == 0.0                      # through it
    assert leg_clearance_m([25, -5], [35, -5], [buoy]) == pytest.approx(3.0)       # 5 m from the centre, r 2
    assert leg_clearance_m([25, -1], [35, -1], [buoy]) == 0.0
    assert leg_clearance_m([0, 0], [1, 1], []) == float("inf")
