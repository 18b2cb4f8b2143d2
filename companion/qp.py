"""The one QP function behind avoidance (eq. 11) and allocation (eq. 7).

    minimize 0.5 x' H x + g' x   subject to   lo <= A x <= hi

Rows with ``lo == hi`` are equalities; infinite bounds are allowed. Three well-kept
backends: ``daqp`` (default: fastest and exact on these small dense problems, see
``tools/bench.py`` and the README), ``quadprog`` (independent cross-check) and ``proxsuite``
(the project's named solver, run with a duality-gap check because its default tolerances
return wrong answers here, see docs/libraries.md). The status is checked on every
solve; a failed solve is reported as such, never returned as if it were optimal.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import daqp
import numpy as np
import quadprog

Backend = Literal["daqp", "quadprog", "proxsuite"]
BACKENDS: tuple[Backend, ...] = ("daqp", "quadprog", "proxsuite")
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
    H = np.ascontiguousarray(H, dtype=float)
    g = np.ascontiguousarray(g, dtype=float)
    n = g.shape[0]
    if A is None:
        A, lo, hi = np.zeros((0, n)), np.zeros(0), np.zeros(0)
    A = np.ascontiguousarray(A, dtype=float)
    lo = np.full(A.shape[0], -np.inf) if lo is None else np.asarray(lo, dtype=float)
    hi = np.full(A.shape[0], np.inf) if hi is None else np.asarray(hi, dtype=float)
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


def _daqp(H, g, A, lo, hi):
    m = A.shape[0]
    sense = np.zeros(m, dtype=np.int32)
    sense[lo == hi] = 5
    # daqp wants finite-or-inf float bounds; it treats +-1e30 and inf alike.
    x, _fval, exitflag, _info = daqp.solve(H, g, A, np.ascontiguousarray(hi), np.ascontiguousarray(lo), sense,
                                           primal_tol=1e-9)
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


_SOLVERS = {"daqp": _daqp, "quadprog": _quadprog, "proxsuite": _proxsuite}


def percentile_us(samples: list[float], q: float) -> float:
    """q-th percentile of microsecond samples; 0.0 for none (for summaries)."""
    if not samples:
        return 0.0
    return float(np.percentile(np.asarray(samples), q))


__all__ = ["BACKENDS", "Backend", "QpResult", "solve_qp", "percentile_us"]
