import numpy as np
import pytest

from companion.qp import BACKENDS, solve_qp

rng = np.random.default_rng(3)


def random_feasible_qp(n, m):
    L = rng.normal(size=(n, n))
    H = L @ L.T + n * np.eye(n)
    g = rng.normal(size=n)
    A = rng.normal(size=(m, n))
    x0 = rng.normal(size=n)           # a known feasible point
    lo = A @ x0 - rng.uniform(0, 1, m)
    hi = np.where(rng.uniform(size=m) < 0.5, A @ x0 + rng.uniform(0, 1, m), np.inf)
    return H, g, A, lo, hi


def kkt_residual(H, g, A, lo, hi, x, tol=1e-6):
    """Stationarity with non-negative multipliers on the active rows, found by least squares."""
    act_lo = np.abs(A @ x - lo) < tol
    act_hi = np.abs(A @ x - hi) < tol
    G = np.vstack([A[act_lo], -A[act_hi]])
    grad = H @ x + g
    if G.shape[0] == 0:
        return np.linalg.norm(grad), 0.0
    lam, *_ = np.linalg.lstsq(G.T, grad, rcond=None)
    return np.linalg.norm(G.T @ lam - grad), float(lam.min())


@pytest.mark.parametrize("backend", BACKENDS)
def test_that_each_backend_meets_the_kkt_conditions_on_random_qps(backend):
    for _ in range(40):
        H, g, A, lo, hi = random_feasible_qp(4, 10)
        r = solve_qp(H, g, A, lo, hi, backend=backend)
        assert r.ok
        assert np.all(A @ r.x >= lo - 1e-7) and np.all(A @ r.x <= hi + 1e-7)
        stat, lam_min = kkt_residual(H, g, A, lo, hi, r.x)
        assert stat < 1e-5 and lam_min > -1e-6


def test_that_the_backends_agree_with_each_other():
    assert len(BACKENDS) == 4      # planar, daqp, quadprog, proxsuite: every one compared with the first
    for _ in range(40):
        H, g, A, lo, hi = random_feasible_qp(2, 20)
        xs = [solve_qp(H, g, A, lo, hi, backend=b).x for b in BACKENDS]
        for b, x in zip(BACKENDS[1:], xs[1:]):
            assert np.allclose(xs[0], x, atol=1e-6 if b == "daqp" else 1e-5), b


@pytest.mark.parametrize("backend", BACKENDS)
def test_that_equalities_hold(backend):
    H, g = 2 * np.eye(2), np.array([-2.0, 0.0])
    r = solve_qp(H, g, np.array([[1.0, 1.0]]), np.array([1.0]), np.array([1.0]), backend=backend)
    # min (x-1)^2 + y^2 on x + y = 1 -> (1, 0)
    assert r.ok and np.allclose(r.x, [1.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_that_an_infeasible_qp_is_not_reported_optimal(backend):
    A = np.array([[1.0, 0.0], [1.0, 0.0]])
    r = solve_qp(np.eye(2), np.zeros(2), A, np.array([1.0, -np.inf]), np.array([np.inf, 0.0]), backend=backend)
    assert not r.ok


def test_that_an_unknown_backend_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown QP backend 'cvx'"):
        solve_qp(np.eye(1), np.zeros(1), backend="cvx")
