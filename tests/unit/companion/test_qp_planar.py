"""The exact 2-variable QP (backend "planar") against hand solutions, the KKT conditions, daqp and quadprog."""

import numpy as np
import pytest

from companion.guidance.avoidance import avoid, avoid_cones
from companion.obstacle import Obstacle
from companion.qp import solve_qp

rng = np.random.default_rng(11)


def random_2d(m, two_sided=0.3, feasible=True, free=0.1):
    """H (2, 2) positive definite, g (2,), m rows around a point x0 (feasible: x0 meets every row)."""
    L = rng.normal(size=(2, 2))
    H = L @ L.T + 0.1 * np.eye(2) if rng.uniform() < 0.5 else 2.0 * np.eye(2)
    g = rng.normal(size=2) * 2.0
    A = rng.normal(size=(m, 2))
    x0 = rng.normal(size=2) * 0.5
    lo = A @ x0 - (rng.uniform(0, 1, m) if feasible else rng.uniform(-0.5, 1, m))
    hi = np.where(rng.uniform(size=m) < two_sided, A @ x0 + rng.uniform(0, 1, m), np.inf)
    lo = np.where(rng.uniform(size=m) < free, -np.inf, lo)
    return H, g, A, lo, hi


def kkt(H, g, A, lo, hi, x, tol=1e-7):
    """(largest row violation, stationarity residual, least multiplier) at x, multipliers by least squares."""
    viol = max(np.max(lo - A @ x, initial=0.0), np.max(A @ x - hi, initial=0.0))
    act_lo, act_hi = np.abs(A @ x - lo) < tol, np.abs(A @ x - hi) < tol
    G = np.vstack([A[act_lo], -A[act_hi]])
    grad = H @ x + g
    if G.shape[0] == 0:
        return viol, float(np.linalg.norm(grad)), 0.0
    lam, *_ = np.linalg.lstsq(G.T, grad, rcond=None)
    return viol, float(np.linalg.norm(G.T @ lam - grad)), float(lam.min())


def test_hand_solutions():
    H, g = 2.0 * np.eye(2), np.array([-2.0, -2.0])          # min |x - (1, 1)|^2
    r = solve_qp(H, g, np.array([[1.0, 1.0]]), np.array([-np.inf]), np.array([1.0]), backend="planar")
    assert r.ok and r.backend == "planar" and np.allclose(r.x, [0.5, 0.5], atol=1e-15)   # one row: projection
    r = solve_qp(H, g, np.eye(2), np.full(2, -np.inf), np.zeros(2), backend="planar")
    assert r.ok and np.allclose(r.x, [0.0, 0.0], atol=1e-15)                              # a vertex of two rows
    r = solve_qp(H, g, np.eye(2), np.full(2, -np.inf), np.full(2, 5.0), backend="planar")
    assert r.ok and np.array_equal(r.x, [1.0, 1.0])                                       # unconstrained
    r = solve_qp(H, g, np.array([[1.0, 1.0]]), np.array([1.0]), np.array([1.0]), backend="planar")
    assert r.ok and np.allclose(r.x, [0.5, 0.5], atol=1e-15)                              # an equality
    # a second row cuts the first projection off: the answer is their vertex, not either projection
    A = np.array([[0.0, 1.0], [1.0, -1.0]])
    r = solve_qp(H, np.array([0.0, 0.0]), A, np.array([1.0, 0.0]), np.full(2, np.inf), backend="planar")
    assert r.ok and np.allclose(r.x, [1.0, 1.0], atol=1e-15)


def test_kkt_conditions_and_daqp_on_random_feasible_qps():
    for _ in range(2000):
        H, g, A, lo, hi = random_2d(int(rng.integers(0, 30)))
        r = solve_qp(H, g, A, lo, hi, backend="planar")
        assert r.ok
        viol, stat, lam_min = kkt(H, g, A, lo, hi, r.x)
        assert viol < 1e-9 and stat < 1e-8 and lam_min > -1e-8
        d = solve_qp(H, g, A, lo, hi, backend="daqp")
        assert d.ok and np.max(np.abs(d.x - r.x)) < 1e-9


def test_infeasible_problems_are_found_as_quadprog_finds_them():
    seen = 0
    for _ in range(2000):
        H, g, A, lo, hi = random_2d(int(rng.integers(2, 30)), two_sided=0.0, feasible=False, free=0.0)
        r = solve_qp(H, g, A, lo, hi, backend="planar")
        q = solve_qp(H, g, A, lo, hi, backend="quadprog")
        assert r.status == q.status
        if r.ok:
            assert np.max(np.abs(r.x - q.x)) < 1e-7
        else:
            seen += 1
            assert r.status == "infeasible"
    assert seen > 200     # the sample does test infeasibility


def test_parallel_rows_and_a_zero_row():
    H, g = 2.0 * np.eye(2), np.zeros(2)
    A = np.array([[1.0, 0.0], [1.0, 0.0]])
    inf = np.full(2, np.inf)
    assert solve_qp(H, g, A, np.array([1.0, 2.0]), inf, backend="planar").x == pytest.approx([2.0, 0.0], abs=1e-15)
    assert solve_qp(H, g, A, np.array([1.0, -np.inf]), np.array([np.inf, 0.0]), backend="planar").status == "infeasible"
    zero_row = np.zeros((1, 2))
    assert solve_qp(H, g, zero_row, np.array([1.0]), np.array([np.inf]), backend="planar").status == "infeasible"
    assert solve_qp(H, g, zero_row, np.array([-1.0]), np.array([np.inf]), backend="planar").ok


def test_more_variables_go_to_daqp_and_an_indefinite_hessian_fails():
    r = solve_qp(2.0 * np.eye(3), np.ones(3), backend="planar")
    assert r.ok and r.backend == "daqp" and np.allclose(r.x, -0.5)
    assert solve_qp(np.diag([1.0, -1.0]), np.zeros(2), backend="planar").status == "failed"


def _scene(k):
    obs = []
    while len(obs) < k:
        p = rng.uniform(-25, 25, 2)
        if np.hypot(*p) > 8.0:
            obs.append(Obstacle(str(len(obs)), p, rng.uniform(-0.6, 0.6, 2), 3.5, 2.0))
    return obs


def test_avoidance_answers_are_daqps():
    """Eq. 11 and the velocity-obstacle QP (every choice of edges) on random scenes: the same answer either way."""
    for _ in range(400):
        U, obs = rng.uniform(-0.5, 0.5, 2), _scene(int(rng.integers(1, 25)))
        a, b = (avoid(U, np.zeros(2), 3.5, obs, h_s=6.0, margin_m=0.3, max_speed_mps=0.55, backend=be)
                for be in ("daqp", "planar"))
        assert (a.status, a.fallback, a.active_constraints) == (b.status, b.fallback, b.active_constraints)
        assert np.max(np.abs(a.vel_ned_mps - b.vel_ned_mps)) < 1e-9
        sides = {ob.ident: ("port", "starboard", None)[i % 3] for i, ob in enumerate(obs)}
        c, d = (avoid_cones(U, np.zeros(2), 3.5, obs, sides=sides, horizon_s=25.0, h_s=6.0, margin_m=0.3,
                            max_speed_mps=0.55, backend=be) for be in ("daqp", "planar"))
        assert (c.result.status, c.result.active_constraints, c.sides, c.departed, c.unavoidable) == \
            (d.result.status, d.result.active_constraints, d.sides, d.departed, d.unavoidable)
        assert np.max(np.abs(c.result.vel_ned_mps - d.result.vel_ned_mps)) < 1e-9
