"""The one QP function behind avoidance (eq. 11) and allocation (eq. 7).

    minimize 0.5 x' H x + g' x   subject to   lo <= A x <= hi

Rows with ``lo == hi`` are equalities; infinite bounds are allowed. Backends: ``planar``
(exact for two variables, the decentralized avoidance QP: the incremental algorithm of
RVO2's ``linearProgram2``, compiled; a problem of more variables goes to daqp), and three
well-kept solvers: ``daqp`` (fastest and exact on these small dense problems, see
``tools/bench.py`` and the README), ``quadprog`` (independent cross-check) and ``proxsuite``
(the project's named solver, run with a duality-gap check because its default tolerances
return wrong answers here, see docs/libraries.md). The status is checked on every
solve; a failed solve is reported as such, never returned as if it were optimal.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import daqp
import numba
import numpy as np
import quadprog

Backend = Literal["planar", "daqp", "quadprog", "proxsuite"]
BACKENDS: tuple[Backend, ...] = ("planar", "daqp", "quadprog", "proxsuite")
Status = Literal["optimal", "infeasible", "failed"]


@dataclass(frozen=True, slots=True)
class QpResult:
    """x (n,), the solver's status and the wall time of the solve call in microseconds."""

    x: np.ndarray
    status: Status
    solve_us: float
    backend: str

    @property
    def ok(self) -> bool:
        return self.status == "optimal"


def solve_qp(H: np.ndarray, g: np.ndarray, A: np.ndarray | None = None, lo: np.ndarray | None = None,
             hi: np.ndarray | None = None, *, backend: Backend = "daqp") -> QpResult:
    """Solve the QP above. H (n, n) positive definite, g (n,), A (m, n), lo and hi (m,)."""
    if (backend == "planar" and type(A) is np.ndarray and type(g) is np.ndarray and type(H) is np.ndarray
            and type(lo) is np.ndarray and type(hi) is np.ndarray and g.shape == (2,) and A.ndim == 2
            and A.shape[1] == 2 and A.shape[0] == lo.shape[0] == hi.shape[0] and H.shape == (2, 2)):
        # the avoidance QPs' path, many per step: the arrays as given (numba checks their types), no copies
        x = np.empty(2)
        t0 = time.perf_counter()
        code = _planar_kernel(H, g, A, lo, hi, PRIMAL_TOL, x)
        us = (time.perf_counter() - t0) * 1e6
        if code == 0 and not (math.isfinite(x[0]) and math.isfinite(x[1])):
            code = 2
        return QpResult(x, _PLANAR_STATUS[code], us, "planar")
    H = np.ascontiguousarray(H, dtype=float)
    g = np.ascontiguousarray(g, dtype=float)
    n = g.shape[0]
    if A is None:
        A, lo, hi = np.zeros((0, n)), np.zeros(0), np.zeros(0)
    A = np.ascontiguousarray(A, dtype=float)
    lo = np.full(A.shape[0], -np.inf) if lo is None else np.asarray(lo, dtype=float)
    hi = np.full(A.shape[0], np.inf) if hi is None else np.asarray(hi, dtype=float)
    if backend == "planar" and n != 2:
        backend = "daqp"     # planar solves two variables only (documented above)
    t0 = time.perf_counter()
    try:
        x, status = _SOLVERS[backend](H, g, A, lo, hi)
    except KeyError:
        raise ValueError(f"unknown QP backend {backend!r}; expected one of {BACKENDS}") from None
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        x, status = np.full(n, np.nan), "failed"
    us = (time.perf_counter() - t0) * 1e6
    if status == "optimal" and not np.isfinite(x).all():
        status = "failed"
    return QpResult(x, status, us, backend)


PRIMAL_TOL = 1e-9   # a row holds if A x >= lo - PRIMAL_TOL (and <= hi + PRIMAL_TOL): daqp's primal_tol below


_PLANAR_STATUS: tuple[Status, ...] = ("optimal", "infeasible", "failed")


def _planar(H, g, A, lo, hi):
    x = np.empty(2)
    return x, _PLANAR_STATUS[_planar_kernel(H, g, A, lo, hi, PRIMAL_TOL, x)]


@numba.njit(cache=True)
def _planar_kernel(H, g, A, lo, hi, tol, x):  # pragma: no cover (compiled; tests/unit/companion/test_qp_planar.py)
    """Exact 2-variable QP: x (2,) filled, returns 0 optimal, 1 infeasible, 2 failed (H not positive definite).

    With H = c L L' (L = [[1, 0], [l10, l11]]) and y = L' x the objective is c |y - y0|^2 / 2 + const,
    y0 = -L^-1 g / c, and a row a . x >= b is n . y >= b with n = L^-1 a. The incremental algorithm
    (de Berg et al., Computational Geometry, ch. 4; RVO2's linearProgram2): y starts at y0; each half-plane in turn that
    the current y violates (by more than tol) moves y to the nearest point of its boundary line that
    meets every earlier half-plane (an interval of the line). This is exact: when the optimum over
    the first i - 1 half-planes violates half-plane i, the optimum over the first i lies on its line
    (strict convexity). Worst case O(m^2) for m rows; a row already met costs one dot product.
    """
    # H = c L L' with L = [[1, 0], [l10, l11]]: for H = c I (the avoidance QP) L = I exactly, no rounding
    c = H[0, 0]
    if not (c > 0.0):
        return 2
    l10 = 0.5 * (H[0, 1] + H[1, 0]) / c
    d11 = H[1, 1] / c - l10 * l10
    if not (d11 > 0.0):
        return 2
    l11 = math.sqrt(d11)
    m = A.shape[0]
    # half-planes N[j] . y >= C[j] (a finite hi is -a . x >= -hi)
    N = np.empty((2 * m, 2))
    C = np.empty(2 * m)
    q = 0
    for i in range(m):
        n0 = A[i, 0]
        n1 = (A[i, 1] - l10 * n0) / l11
        if lo[i] > -math.inf:
            N[q, 0], N[q, 1], C[q] = n0, n1, lo[i]
            q += 1
        if hi[i] < math.inf:
            N[q, 0], N[q, 1], C[q] = -n0, -n1, -hi[i]
            q += 1
    z0 = -g[0] / c
    y0 = np.array([z0, (-g[1] / c - l10 * z0) / l11])     # -L^-1 g / c
    y = y0.copy()
    for i in range(q):
        n0, n1 = N[i, 0], N[i, 1]
        if n0 * y[0] + n1 * y[1] >= C[i] - tol:
            continue
        nn = n0 * n0 + n1 * n1
        if not (nn > 0.0):      # 0 . y >= C[i] > tol: no y meets it
            return 1
        norm = math.sqrt(nn)
        p0, p1 = n0 * C[i] / nn, n1 * C[i] / nn        # the line's point nearest the origin
        d0, d1 = -n1 / norm, n0 / norm                  # its unit direction
        t_lo, t_hi = -math.inf, math.inf
        for j in range(i):
            den = N[j, 0] * d0 + N[j, 1] * d1
            num = C[j] - (N[j, 0] * p0 + N[j, 1] * p1)
            if abs(den) <= 1e-15 * math.sqrt(N[j, 0] * N[j, 0] + N[j, 1] * N[j, 1]):
                if num > tol:    # parallel and on the wrong side everywhere along the line
                    return 1
                continue
            if den > 0.0:
                t_lo = max(t_lo, num / den)
            else:
                t_hi = min(t_hi, num / den)
        if t_lo > t_hi:
            if (t_lo - t_hi) > tol:       # the earlier half-planes leave no point of this line
                return 1
            t = 0.5 * (t_lo + t_hi)       # empty by rounding only (touching rows): their common point
        else:
            t = min(max(d0 * (y0[0] - p0) + d1 * (y0[1] - p1), t_lo), t_hi)
        y[0], y[1] = p0 + t * d0, p1 + t * d1
    x[1] = y[1] / l11
    x[0] = y[0] - l10 * x[1]
    return 0


def _daqp(H, g, A, lo, hi):
    m = A.shape[0]
    sense = np.zeros(m, dtype=np.int32)
    sense[lo == hi] = 5
    # daqp wants finite-or-inf float bounds; it treats +-1e30 and inf alike.
    x, _fval, exitflag, _info = daqp.solve(H, g, A, np.ascontiguousarray(hi), np.ascontiguousarray(lo), sense,
                                           primal_tol=PRIMAL_TOL)
    if exitflag >= 1:
        return np.asarray(x), "optimal"
    return np.asarray(x), "infeasible" if exitflag in (-1, -2) else "failed"


def _quadprog(H, g, A, lo, hi):
    eq = lo == hi
    lo_rows = ~eq & np.isfinite(lo)
    hi_rows = ~eq & np.isfinite(hi)
    C = np.vstack([A[eq], A[lo_rows], -A[hi_rows]])
    b = np.concatenate([lo[eq], lo[lo_rows], -hi[hi_rows]])
    if C.shape[0] == 0:
        C, b = np.zeros((0, g.shape[0])), np.zeros(0)
    try:
        x = quadprog.solve_qp(H, -g, C.T.copy(), b, int(eq.sum()))[0]
    except ValueError as exc:
        if "constraints are inconsistent" in str(exc):
            return np.full(g.shape[0], np.nan), "infeasible"
        raise
    return np.asarray(x), "optimal"


def _proxsuite(H, g, A, lo, hi):
    import proxsuite  # heavy import, only when chosen

    n = g.shape[0]
    eq = lo == hi
    ineq = ~eq
    n_eq, n_in = int(eq.sum()), int(ineq.sum())
    qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
    qp.settings.eps_abs = 1e-9
    qp.settings.eps_rel = 0.0
    qp.settings.check_duality_gap = True
    qp.settings.eps_duality_gap_abs = 1e-9
    qp.settings.eps_duality_gap_rel = 0.0
    qp.settings.max_iter = 10_000
    qp.settings.verbose = False
    big = 1e20
    qp.init(H, g, A[eq] if n_eq else None, lo[eq] if n_eq else None,
            A[ineq] if n_in else None,
            np.clip(lo[ineq], -big, big) if n_in else None,
            np.clip(hi[ineq], -big, big) if n_in else None)
    qp.solve()
    status = qp.results.info.status
    x = np.array(qp.results.x)
    if status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
        return x, "optimal"
    if status in (proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE,):
        return x, "infeasible"
    return x, "failed"


_SOLVERS = {"planar": _planar, "daqp": _daqp, "quadprog": _quadprog, "proxsuite": _proxsuite}


def percentile_us(samples: list[float], q: float) -> float:
    """q-th percentile of microsecond samples; 0.0 for none (for summaries)."""
    if not samples:
        return 0.0
    return float(np.percentile(np.asarray(samples), q))


__all__ = ["BACKENDS", "Backend", "QpResult", "solve_qp", "percentile_us"]
