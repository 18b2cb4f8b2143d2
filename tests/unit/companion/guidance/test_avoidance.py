import math

import numpy as np
import pytest

from companion.guidance.avoidance import avoid, avoid_centralized, constraint_rows
from companion.obstacle import Obstacle
from companion.qp import solve_qp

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


def test_that_the_solution_meets_the_kkt_conditions_and_agrees_with_quadprog():
    for _ in range(200):
        obstacles = [ob(str(i), rng.uniform(-15, 15, 2), rng.uniform(-0.5, 0.5, 2)) for i in range(5)]
        obstacles = [o for o in obstacles if np.hypot(*o.pos_ned_m) > 7.5]
        U = rng.uniform(-0.4, 0.4, 2)
        r = avoid(U, np.zeros(2), 3.5, obstacles, h_s=6.0, margin_m=0.3, max_speed_mps=0.55)
        if r.fallback:
            continue
        A, lo = constraint_rows(np.zeros(2), 3.5, obstacles, 6.0, 0.3)
        V = r.vel_ned_mps
        assert np.all(A @ V >= lo - 1e-7)
        # stationarity: 2 (V - U) = sum lam_j a_j (obstacles) - sum mu_k o_k (speed rows), lam, mu >= 0
        oct_ = np.array([[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])
        G = np.vstack([A[np.abs(A @ V - lo) < 1e-6], -oct_[np.abs(oct_ @ V - 0.55) < 1e-6]])
        grad = 2 * (V - U)
        if G.shape[0]:
            lam, *_ = np.linalg.lstsq(G.T, grad, rcond=None)
            assert np.linalg.norm(G.T @ lam - grad) < 1e-6 and lam.min() > -1e-7
        else:
            assert np.linalg.norm(grad) < 1e-7
        q = avoid(U, np.zeros(2), 3.5, obstacles, h_s=6.0, margin_m=0.3, max_speed_mps=0.55, backend="quadprog")
        assert np.allclose(q.vel_ned_mps, V, atol=1e-6)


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
