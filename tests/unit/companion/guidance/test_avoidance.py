import math

import numpy as np
import pytest

from companion.guidance.avoidance import avoid, avoid_centralized, avoid_cones, cone_row, constraint_rows
from companion.obstacle import Obstacle

rng = np.random.default_rng(11)


def ob(ident, pos, vel=(0.0, 0.0), R=3.5):
    return Obstacle(ident, np.array(pos, float), np.array(vel, float), R, 2.0)


def test_that_a_free_direction_is_returned_unchanged():
    r = avoid(np.array([0.4, 0.0]), np.zeros(2), 3.5, [ob("a", (0.0, 30.0))], h_s=6.0, margin_m=0.0,
              max_speed_mps=0.55)
    assert r.status == "optimal" and not r.fallback
    assert np.allclose(r.vel_ned_mps, [0.4, 0.0], atol=1e-9) and r.active_constraints == 0


def test_that_head_on_approach_speed_is_limited_to_separation_over_h_by_hand():
    # obstacle 10 m north, discs 3.5 + 3.5 -> Delta = 3; n = (-1, 0); constraint -Vn >= -3/6 -> Vn <= 0.5
    r = avoid(np.array([0.6, 0.0]), np.zeros(2), 3.5, [ob("a", (10.0, 0.0))], h_s=6.0, margin_m=0.0,
              max_speed_mps=2.0)
    assert np.allclose(r.vel_ned_mps, [0.5, 0.0], atol=1e-7) and r.active_constraints == 1


def test_that_an_obstacle_moving_away_allows_a_faster_approach():
    # same geometry, obstacle moving north at 0.2 m/s: n . v_j = -0.2 -> Vn <= 0.5 + 0.2
    r = avoid(np.array([1.0, 0.0]), np.zeros(2), 3.5, [ob("a", (10.0, 0.0), (0.2, 0.0))], h_s=6.0,
              margin_m=0.0, max_speed_mps=2.0)
    assert r.vel_ned_mps[0] == pytest.approx(0.7, abs=1e-7)


OCT = np.array([[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])


def kkt_residuals(V, U, A, lo, vmax):
    """KKT of min ||V - U||^2 s.t. A V >= lo, OCT V <= vmax, with multipliers from NNLS on all rows:
    (stationarity residual, least primal slack, complementarity max |lam_i slack_i|, multipliers)."""
    from scipy.optimize import nnls
    G = np.vstack([A, -OCT])                       # grad of each constraint g_i(V) >= 0
    slack = np.concatenate([A @ V - lo, vmax - OCT @ V])
    act = slack < 1e-6
    lam = np.zeros(len(slack))
    if act.any():
        lam[act], _ = nnls(G[act].T, 2 * (V - U))
    stat = np.linalg.norm(2 * (V - U) - G.T @ lam)
    return stat, slack.min(), np.max(np.abs(lam * slack)), lam, int(act[:len(lo)].sum())


def test_that_the_solution_meets_the_kkt_conditions_on_instances_with_active_constraints():
    n_active = 0
    for _ in range(60):
        U = rng.uniform(0.2, 0.4) * np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a)])
        # one obstacle 7.6-9 m ahead along U (its constraint binds), three more anywhere
        ahead = U / np.hypot(*U) * rng.uniform(7.6, 9.0) + rng.uniform(-1.0, 1.0, 2)
        obstacles = [ob("ahead", ahead, rng.uniform(-0.2, 0.2, 2))]
        obstacles += [ob(str(i), p, rng.uniform(-0.5, 0.5, 2)) for i, p in enumerate(rng.uniform(-15, 15, (3, 2)))
                      if np.hypot(*p) > 8.0]
        r = avoid(U, np.zeros(2), 3.5, obstacles, h_s=6.0, margin_m=0.3, max_speed_mps=0.55)
        if r.fallback:
            continue
        A, lo = constraint_rows(np.zeros(2), 3.5, obstacles, 6.0, 0.3)
        stat, slack, comp, lam, active = kkt_residuals(r.vel_ned_mps, U, A, lo, 0.55)
        assert stat < 1e-6, "stationarity"
        assert slack > -1e-7, "primal feasibility"
        assert comp < 1e-7, "complementarity"
        assert lam.min() >= 0.0, "multiplier sign"
        assert active == r.active_constraints
        n_active += active > 0
        q = avoid(U, np.zeros(2), 3.5, obstacles, h_s=6.0, margin_m=0.3, max_speed_mps=0.55, backend="quadprog")
        assert np.allclose(q.vel_ned_mps, r.vel_ned_mps, atol=1e-6)
    assert n_active >= 45    # the test is about instances where the constraints bite


def test_that_the_kkt_check_rejects_a_point_that_is_not_optimal():
    # the check itself can fail: V = U on a binding constraint's wrong side is infeasible, and a
    # feasible V off the optimum leaves a stationarity residual
    A, lo = constraint_rows(np.zeros(2), 3.5, [ob("a", (10.0, 0.0))], 6.0, 0.0)   # V_n <= 0.5
    U = np.array([0.6, 0.0])
    assert kkt_residuals(U, U, A, lo, 2.0)[1] < 0.0
    assert kkt_residuals(np.array([0.3, 0.0]), U, A, lo, 2.0)[0] > 0.1


def test_that_an_infeasible_problem_falls_back_to_the_least_violation_and_says_so():
    # boxed in from both sides by obstacles closing fast: no V within the speed limit satisfies both
    obstacles = [ob("n", (7.5, 0.0), (-1.0, 0.0)), ob("s", (-7.5, 0.0), (1.0, 0.0))]
    r = avoid(np.array([0.4, 0.0]), np.zeros(2), 3.5, obstacles, h_s=6.0, margin_m=0.3, max_speed_mps=0.55)
    assert r.fallback and r.status.startswith("fallback")
    assert np.all(np.isfinite(r.vel_ned_mps)) and r.violation_m > 0.0
    # symmetric squeeze: (V - 0.4)^2 + w (s1^2 + s2^2) with s1 - s2 = 2 V gives V = 0.4 / (1 + 2 w), w = 1e4
    assert r.vel_ned_mps[0] == pytest.approx(0.4 / (1 + 2e4), rel=1e-4)


def test_that_a_vessel_inside_a_disc_gets_a_defined_escape():
    r = avoid(np.array([0.4, 0.0]), np.zeros(2), 3.5, [ob("a", (2.0, 0.0))], h_s=6.0, margin_m=0.3,
              max_speed_mps=0.55)
    # Delta = 2 - 7 - 0.3 = -5.3: constraint -Vn >= 5.3/6 is beyond the speed limit -> fallback backs away
    assert r.fallback and r.vel_ned_mps[0] < -0.5


def test_that_the_centralized_form_shares_the_burden_of_a_head_on_pair():
    U = np.array([[0.4, 0.0], [-0.4, 0.0]])
    pos = np.array([[0.0, 0.0], [10.0, 0.0]])
    r = avoid_centralized(U, pos, np.array([3.5, 3.5]), [], h_s=6.0, margin_m=0.0, max_speed_mps=0.55)
    V = r.vel_ned_mps.reshape(2, 2)
    # n.(V1 - V2) >= -3/6, split evenly by symmetry: V1n = 0.25, V2n = -0.25
    assert np.allclose(V, [[0.25, 0.0], [-0.25, 0.0]], atol=1e-7)


def test_that_the_centralized_kkt_holds_against_an_independent_solver():
    for _ in range(30):
        N = 5
        pos = rng.uniform(-20, 20, (N, 2))
        U = rng.uniform(-0.4, 0.4, (N, 2))
        r = avoid_centralized(U, pos, np.full(N, 1.0), [ob("s", (0.0, 0.0), R=1.0)], h_s=6.0, margin_m=0.0,
                              max_speed_mps=0.55)
        q = avoid_centralized(U, pos, np.full(N, 1.0), [ob("s", (0.0, 0.0), R=1.0)], h_s=6.0, margin_m=0.0,
                              max_speed_mps=0.55, backend="quadprog")
        assert r.fallback == q.fallback
        if not r.fallback:
            assert np.allclose(r.vel_ned_mps, q.vel_ned_mps, atol=1e-6)


# -- velocity obstacles -------------------------------------------------------------------------
def test_that_the_cone_edge_is_the_tangent_by_hand():
    # static contact 10 m north, discs 2.5 + 2.5: half-angle asin(5/10) = 30 deg. The clockwise
    # (contact passes to port) edge has outward normal (-sin 30, cos 30); U = (0.4, 0) projects
    # onto it at (0.4 - 0.1, 0.2 cos 30) = (0.3, 0.1732): 30 deg to starboard.
    c = ob("a", (10.0, 0.0), R=2.5)
    row = cone_row(np.zeros(2), 2.5, c, np.array([0.4, 0.0]), horizon_s=100.0, margin_m=0.0, h_s=6.0)
    assert row.side == "port" and row.threat
    assert np.allclose(row.a, [-0.5, math.sqrt(3) / 2]) and row.lo == pytest.approx(0.0)
    r = avoid_cones(np.array([0.4, 0.0]), np.zeros(2), 2.5, [c], sides={}, horizon_s=100.0, h_s=6.0,
                    margin_m=0.0, max_speed_mps=0.55)
    assert np.allclose(r.result.vel_ned_mps, [0.3, 0.1 * math.sqrt(3)], atol=1e-7)
    r = avoid_cones(np.array([0.4, 0.0]), np.zeros(2), 2.5, [c], sides={"a": "starboard"}, horizon_s=100.0,
                    h_s=6.0, margin_m=0.0, max_speed_mps=0.55)
    assert np.allclose(r.result.vel_ned_mps, [0.3, -0.1 * math.sqrt(3)], atol=1e-7)


def test_that_a_contact_beyond_the_horizon_does_not_bite():
    # 100 m ahead, horizon 25 s: only velocities reaching it within 25 s (>= 3.8 m/s) are cut off
    c = ob("far", (100.0, 0.0), R=2.5)
    row = cone_row(np.zeros(2), 2.5, c, np.array([0.4, 0.0]), horizon_s=25.0, margin_m=0.0, h_s=6.0)
    assert row.side is None and not row.threat
    assert np.allclose(row.a, [-1.0, 0.0]) and row.lo == pytest.approx(-(100.0 - 5.0) / 25.0)


def separation_over_time(V, contact, radii, t_end=60.0):
    t = np.linspace(0.0, t_end, 6001)[:, None]
    return float(np.min(np.hypot(*(contact.pos_ned_m + contact.vel_ned_mps * t - V * t).T)) - radii)


def test_that_the_cone_sees_the_sideways_escape_from_a_faster_overtaking_contact_and_eq_9_does_not():
    # issue 10: contact 14 m dead astern at 0.9 m/s, own 0.4 m/s north, |V| <= 0.55. Eq. 9 is met by
    # V = U (its radial bound is n.V >= 0.9 - 6/6) and the contact runs over us; the cone edge
    # asks for a sideways velocity that, held, keeps the discs apart.
    c = ob("fast", (-14.0, 0.0), (0.9, 0.0))
    U = np.array([0.4, 0.0])
    paper = avoid(U, np.zeros(2), 3.5, [c], h_s=6.0, margin_m=1.0, max_speed_mps=0.55)
    assert np.allclose(paper.vel_ned_mps, U) and separation_over_time(U, c, 7.0) < -6.0
    cone = avoid_cones(U, np.zeros(2), 3.5, [c], sides={}, horizon_s=25.0, h_s=6.0, margin_m=1.0,
                       max_speed_mps=0.55)
    V = cone.result.vel_ned_mps
    assert not cone.result.fallback and abs(V[1]) > 0.2 and np.hypot(*V) <= 0.55 / math.cos(math.pi / 8) + 1e-9  # octagon
    assert separation_over_time(V, c, 7.0) >= 1.0 - 1e-6       # the margin, to the cone's edge


def test_that_no_safe_velocity_is_reported_with_the_largest_cpa():
    # 9 m astern at 1.1 m/s: sin(a) = 8/9 > 0.55/1.1, no velocity within the speed limit escapes
    c = ob("mmsi:1", (-9.0, 0.0), (1.1, 0.0))
    U = np.array([0.4, 0.0])
    r = avoid_cones(U, np.zeros(2), 3.5, [c], sides={}, horizon_s=25.0, h_s=6.0, margin_m=1.0,
                    max_speed_mps=0.55)
    assert r.result.fallback and r.unavoidable == ("mmsi:1",)
    V = r.result.vel_ned_mps
    # the answer is a beam-ish velocity at full speed; no candidate on a 5 deg grid does better
    best = max(separation_over_time(0.55 * np.array([math.cos(a), math.sin(a)]), c, 7.0, 25.0)
               for a in np.radians(np.arange(0, 360, 5)))
    assert separation_over_time(V, c, 7.0, 25.0) >= best - 0.05
    assert abs(V[1]) > 0.4


def test_that_growing_discs_on_demand_gives_the_answer_of_the_grown_obstacles_list():
    """avoid_cones(obstacles, grow=...) with the grown radii stacked == avoid_cones on the list of grown obstacles
    (given those arrays, and stacking them itself), field for field (the solve time aside), from 2 to 60 contacts (the redundant screen from 12 on), with zones
    (not grown), some contacts not grown, the rules' sides and radial rows, crowded scenes down to the max-CPA
    fallback; and grow is called for fewer obstacles than there are where the screen leaves contacts out."""
    from companion.pilot import stack_obstacles
    rng = np.random.default_rng(10)
    fallbacks = saved = 0
    for trial in range(300):
        k = int(rng.integers(2, 60))
        spread = 40.0 if trial % 4 else 12.0
        obs = []
        for i in range(k):
            ident = f"zone:{i}" if i % 9 == 4 else f"mmsi:{i}"
            vel = np.zeros(2) if ident.startswith("zone:") else rng.normal(0.0, 0.4, 2)
            growth = 0.0 if ident.startswith("zone:") or i % 5 == 0 else float(rng.uniform(0.0, 0.5))
            obs.append(Obstacle(ident, rng.uniform(-spread, spread, 2), vel, float(rng.uniform(2.0, 6.0)), 1.0,
                                0.5, growth))
        h_s = 6.0
        radii = [ob.disc_radius_m + min(h_s * ob.disc_growth_mps, 0.7) if ob.disc_growth_mps > 0.0
                 else ob.disc_radius_m for ob in obs]
        grown = [Obstacle(ob.ident, ob.pos_ned_m, ob.vel_ned_mps, r, ob.hull_radius_m, ob.pos_sigma_m,
                          ob.disc_growth_mps) if ob.disc_growth_mps > 0.0 else ob for ob, r in zip(obs, radii)]
        P, V, _ = stack_obstacles(obs)
        stacked = (P, V, np.array(radii))
        calls = []

        def grow(ob, i):
            calls.append(i)
            return grown[i]

        U = rng.normal(0.0, 0.4, 2)
        kw = dict(sides={f"mmsi:{i}": rng.choice(["port", "starboard"]) for i in range(0, k, 3)},
                  radial=frozenset(f"mmsi:{i}" for i in range(1, k, 7)), horizon_s=25.0, h_s=h_s, margin_m=0.5,
                  max_speed_mps=0.5, backend="planar")
        want = avoid_cones(U, np.zeros(2), 3.5, grown, stacked=stacked, **kw)
        # and without the caller's arrays: avoid_cones stacks the grown list itself (the kept contacts' rows too)
        alone = avoid_cones(U, np.zeros(2), 3.5, grown, **kw)
        got = avoid_cones(U, np.zeros(2), 3.5, obs, stacked=stacked, grow=grow, **kw)
        for ref in (want, alone):
            for f in ("status", "fallback", "active_constraints", "violation_m", "shore_first"):
                assert getattr(got.result, f) == getattr(ref.result, f), (trial, f)
            assert got.result.vel_ned_mps.tobytes() == ref.result.vel_ned_mps.tobytes()
            assert (got.sides, got.departed, got.unavoidable) == (ref.sides, ref.departed, ref.unavoidable)
        fallbacks += want.result.fallback
        saved += len(set(calls)) < k
    assert fallbacks > 5 and saved > 50
