"""Constrained nonlinear thrust allocation (paper eq. 6-7) by sequential linearization.

    min_{f, theta}  sum_i p_i |f_i|^(3/2) + theta' Q theta
    s.t.            T(theta) f = tau,  f_min <= f <= f_max,  theta_min <= theta <= theta_max

T(theta) f is bilinear, so the problem is non-convex. As in Johansen & Fossen (2013), each
call linearizes around the current iterate (theta_k, f_k), starting at the previous
azimuths, and solves ONE QP per step through `companion.qp.solve_qp` in
x = [f (p), dtheta (r), s+ (3), s- (3)], r = number of azimuth thrusters:

    T(theta_k) f + dT/dtheta(theta_k) diag(f_k) dtheta + s+ - s- = tau    (first order in dtheta)

with f inside its range and theta_k + dtheta inside the azimuth range AND within
``max_azimuth_step_deg`` of the previous call's azimuth (the turn-rate limit of one call;
it also keeps every linearization local). Each step is accepted by a backtracking line
search on the true merit  J(f, theta) + w |e|^2 + rho |e|_1,  e = tau - T(theta) f, so the
non-convexity cannot make a call worse than where it started.

Slack: the unmet part of tau costs w |s|^2 + rho |s|_1 with w = ``slack_weight`` and
rho = w * SLACK_KNEE_N. The L1 part is an exact penalty: when tau is attainable and the
multiplier of the tau equality is below rho (here it is O(1) N against rho = 1e3), the slack
is exactly zero rather than lambda / 2w. When tau is unattainable the L2 part dominates above
the knee and the result is the least-squares compromise; the L1 part moves the residual
norm only by O(rho^2 / w^2 |e|). The reported residual is the true nonlinear one, never the
linearized slack.

Force cost model: |f|^(3/2) is not C^2 at 0 (its curvature 3/4 |f|^(-1/2) is unbounded), so
no Taylor model exists there. With u = f^2 it is u^(3/4), concave in u, so its tangent at
u_0 = max(|f_k|, e)^2 is a global upper bound:

    |f|^(3/2) <= 1/4 |f_0|^(3/2) + 3/4 |f_0|^(-1/2) f^2,   |f_0| = max(|f_k|, e)

convex and quadratic in f, equal in value and slope to |f|^(3/2) at f = +-f_0. Minimising it
is a majorize-minimize (iteratively reweighted least squares) step, so at fixed azimuths
it never increases the true cost. The floor e (1 % of the largest force bound) caps the
curvature of near-idle thrusters and keeps H well conditioned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.actuators import Actuator, AllocationSettings
from companion.qp import Backend, solve_qp

#: |f| floor of the |f|^(3/2) model, as a fraction of the largest force bound (module doc).
FORCE_FLOOR_FRACTION = 0.01
#: Where the slack's L1 (exact) and L2 (least-squares) parts are equal, N or N m.
SLACK_KNEE_N = 1.0e-3
#: Step damping on dtheta, 1/rad^2: keeps H positive definite when Q = 0 and damps the
#: Gauss-Newton step; it penalises the step only, so it does not move a converged point.
AZIMUTH_STEP_DAMPING = 1.0e-3
#: The line search gives up below this fraction of the QP step (four halvings).
MIN_STEP_FRACTION = 0.0625
#: A force this close to its bound (N) takes no share of the second-order correction.
FORCE_ROOM_N = 1.0e-9
#: Tikhonov term of the correction's 3x3 normal equations, (N/N)^2: keeps them solvable when
#: fewer than three independent columns have room. It scales the correction by about
#: 1 - 1e-6 (columns are ~1), harmless since the correction is itself second order.
RESTORE_REGULARIZATION = 1.0e-6
#: A step smaller than this in every force (N) and azimuth (rad) ends the call: 1 uN and
#: 1 urad are far below what a thruster resolves, and the tau residual is restored exactly
#: after every accepted step regardless.
CONVERGED_STEP = 1.0e-6


@dataclass(frozen=True, slots=True, eq=False)
class AllocationResult:
    """One allocation; p = number of actuators.

    force_n (p,) N, within each force range; azimuth_rad (p,) rad, 0 for tunnel/fixed;
    tau_achieved (3,) = T(theta) f [N, N, N m]; residual (3,) = tau_cmd - tau_achieved;
    status "optimal" or the QP status of the last failed step; iterations = QPs solved;
    solve_us = total QP time, microseconds.
    """

    force_n: np.ndarray
    azimuth_rad: np.ndarray
    tau_achieved: np.ndarray
    residual: np.ndarray
    status: str
    iterations: int
    solve_us: float


@dataclass(frozen=True, slots=True, eq=False)
class _Layout:
    """Constant data of one actuator tuple, azimuths first (internal order, see `order`)."""

    p: int
    r: int
    order: np.ndarray          # (p,) actuator index of each internal slot
    lx: np.ndarray             # (r,) m
    ly: np.ndarray             # (r,) m
    T_fixed: np.ndarray        # (3, p) tunnel/fixed columns, zeros in the azimuth slots
    f_lo: np.ndarray           # (p,) N
    f_hi: np.ndarray
    weight: np.ndarray         # (p,) p_i
    az_lo: np.ndarray          # (r,) rad
    az_hi: np.ndarray
    force_floor_n: float
    f_lo_room: np.ndarray      # (p,) f_lo + FORCE_ROOM_N
    f_hi_room: np.ndarray
    all_free: np.ndarray       # (p,) True
    A: np.ndarray              # (m, n) constraint template; rows 0-2 are filled per step
    lo: np.ndarray             # (m,) templates
    hi: np.ndarray


_LAYOUTS: dict[int, tuple[tuple[Actuator, ...], _Layout]] = {}


def _layout(actuators: tuple[Actuator, ...]) -> _Layout:
    # Keyed on identity (the entry holds the tuple, so its id cannot be reused), with an
    # equality fallback: hashing a tuple of dataclasses costs microseconds on every call.
    hit = _LAYOUTS.get(id(actuators))
    if hit is not None and hit[0] is actuators:
        return hit[1]
    lay = next((lay for acts, lay in _LAYOUTS.values() if acts == actuators), None) or _build_layout(actuators)
    if len(_LAYOUTS) >= 64:       # a handful of hulls per process; never grow without bound
        _LAYOUTS.clear()
    _LAYOUTS[id(actuators)] = (actuators, lay)
    return lay


def _build_layout(actuators: tuple[Actuator, ...]) -> _Layout:
    if not actuators:
        raise ValueError("allocation needs at least one actuator")
    order = [i for i, a in enumerate(actuators) if a.rotatable] + [i for i, a in enumerate(actuators) if not a.rotatable]
    acts = [actuators[i] for i in order]
    p = len(acts)
    r = sum(a.rotatable for a in acts)
    T_fixed = np.zeros((3, p))
    for j, a in enumerate(acts):
        lx, ly = a.position_m
        if a.kind == "tunnel":
            T_fixed[:, j] = (0.0, 1.0, lx)
        elif a.kind == "fixed":
            T_fixed[:, j] = (1.0, 0.0, -ly)
    f_lo = np.array([a.force_range_n[0] for a in acts], dtype=float)
    f_hi = np.array([a.force_range_n[1] for a in acts], dtype=float)
    n = p + r + 6
    m = 3 + p + r + 6
    A = np.zeros((m, n))
    A[0:3, p + r:p + r + 3] = np.eye(3)
    A[0:3, p + r + 3:] = -np.eye(3)
    A[3:, :] = np.eye(n)[: p + r + 6]
    lo = np.zeros(m)
    hi = np.full(m, np.inf)
    lo[3:3 + p], hi[3:3 + p] = f_lo, f_hi
    return _Layout(
        p=p, r=r, order=np.array(order, dtype=int),
        lx=np.array([a.position_m[0] for a in acts[:r]], dtype=float),
        ly=np.array([a.position_m[1] for a in acts[:r]], dtype=float),
        T_fixed=T_fixed, f_lo=f_lo, f_hi=f_hi,
        weight=np.array([a.force_weight for a in acts], dtype=float),
        az_lo=np.array([a.azimuth_range_rad[0] for a in acts[:r]], dtype=float),
        az_hi=np.array([a.azimuth_range_rad[1] for a in acts[:r]], dtype=float),
        force_floor_n=FORCE_FLOOR_FRACTION * float(np.max(np.maximum(np.abs(f_lo), np.abs(f_hi)))),
        f_lo_room=f_lo + FORCE_ROOM_N, f_hi_room=f_hi - FORCE_ROOM_N, all_free=np.ones(p, dtype=bool), A=A, lo=lo, hi=hi,
    )


def _columns(lay: _Layout, T: np.ndarray, c: np.ndarray, s: np.ndarray) -> None:
    """Fill the azimuth columns of T(theta) (3, p), eq. 6, from cos and sin (r,)."""
    r = lay.r
    T[0, :r] = c
    T[1, :r] = s
    T[2, :r] = lay.lx * s - lay.ly * c


def _merit(lay: _Layout, tau: np.ndarray, q: float, w: float, rho: float, f: np.ndarray, az: np.ndarray,
           T: np.ndarray) -> float:
    """J(f, theta) + w |e|^2 + rho |e|_1, e = tau - T(theta) f: what the line search decreases."""
    e0, e1, e2 = (tau - T @ f).tolist()
    return float(lay.weight @ np.abs(f) ** 1.5 + q * (az @ az)) + w * (e0 * e0 + e1 * e1 + e2 * e2) \
        + rho * (abs(e0) + abs(e1) + abs(e2))


def _restore(lay: _Layout, T: np.ndarray, tau: np.ndarray, f: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
    """f plus the least-norm force change, over the unsaturated thrusters, that makes T f = tau.

    The second-order correction of the SQP step (Nocedal & Wright 18.3): at fixed azimuths
    tau is linear in f, so the curvature error of a turn is removed exactly by the forces
    that have room, instead of being paid for in the merit (the Maratos effect). The result
    is clipped to the force ranges. ``free`` (p,) overrides which thrusters take a share.
    """
    e = tau - T @ f
    if free is None:
        free = (f > lay.f_lo_room) & (f < lay.f_hi_room)
    Tf = T * free                                   # saturated columns take no share
    return np.minimum(np.maximum(f + Tf.T @ _solve3(Tf @ Tf.T, e), lay.f_lo), lay.f_hi)


def _solve3(M: np.ndarray, e: np.ndarray) -> np.ndarray:
    """(M + eps I)^-1 e for a symmetric PSD 3x3 M, by Cramer's rule (numpy's solve costs ~10x more)."""
    (a, b, c), (_, d, f_), (_, _, g) = M.tolist()
    a += RESTORE_REGULARIZATION
    d += RESTORE_REGULARIZATION
    g += RESTORE_REGULARIZATION
    c00, c01, c02 = d * g - f_ * f_, c * f_ - b * g, b * f_ - c * d
    c11, c12, c22 = a * g - c * c, b * c - a * f_, a * d - b * b
    inv = 1.0 / (a * c00 + b * c01 + c * c02)
    x, y, z = e.tolist()
    return np.array(((c00 * x + c01 * y + c02 * z) * inv,
                     (c01 * x + c11 * y + c12 * z) * inv,
                     (c02 * x + c12 * y + c22 * z) * inv))


def allocation_cost(actuators: tuple[Actuator, ...], settings: AllocationSettings, force_n: np.ndarray,
                    azimuth_rad: np.ndarray) -> float:
    """J of eq. 7 for actuator-ordered force_n and azimuth_rad (p,): sum p_i |f_i|^1.5 + theta' Q theta."""
    f = np.asarray(force_n, dtype=float)
    az = np.asarray(azimuth_rad, dtype=float)[[a.rotatable for a in actuators]]
    weight = np.array([a.force_weight for a in actuators], dtype=float)
    return float(weight @ np.abs(f) ** 1.5 + settings.azimuth_weight * (az @ az))


def allocate(actuators: tuple[Actuator, ...], settings: AllocationSettings, tau_body: np.ndarray,
             azimuth_prev_rad: np.ndarray, *, backend: Backend = "daqp",
             force_prev_n: np.ndarray | None = None) -> AllocationResult:
    """Forces and azimuths for tau_body (3,) [X N, Y N, N N m] (eq. 7), from azimuth_prev_rad (p,).

    Pure: the memory is the previous azimuths (actuator order) and, optionally, the previous
    forces ``force_prev_n`` (p,), which start the |f|^(3/2) model where the last call left it
    (fewer steps in steady state; without them the start is the clipped pseudo-inverse).
    Never raises on numbers: a failed QP step returns the last accepted iterate (if the first
    step fails, the previous azimuths with corrected least-squares forces) with ``status``
    set to the QP's.
    """
    lay = _layout(actuators)
    p, r = lay.p, lay.r
    tau = np.asarray(tau_body, dtype=float)
    prev_all = np.asarray(azimuth_prev_rad, dtype=float)
    if tau.shape != (3,) or prev_all.shape != (p,):
        raise ValueError(f"tau_body must be (3,) and azimuth_prev_rad ({p},), got {tau.shape} and {prev_all.shape}")
    prev = prev_all[lay.order[:r]]
    if not math.isfinite(sum(tau.tolist()) + sum(prev.tolist())):
        az = np.minimum(np.maximum(np.nan_to_num(prev), lay.az_lo), lay.az_hi)
        return _result(lay, np.nan_to_num(tau), np.zeros(p), az, "failed", 0, 0.0)

    # Reachable azimuths this call: the range intersected with the turn limit. A previous
    # azimuth outside the range (it should not be) is walked back by one step.
    step = math.radians(settings.max_azimuth_step_deg)
    reach_lo = np.maximum(lay.az_lo, prev - step)
    reach_hi = np.minimum(lay.az_hi, prev + step)
    if r and (reach_lo > reach_hi).any():
        back = np.where(prev > lay.az_hi, prev - step, prev + step)
        stuck = reach_lo > reach_hi
        reach_lo = np.where(stuck, back, reach_lo)
        reach_hi = np.where(stuck, back, reach_hi)

    q, w = settings.azimuth_weight, settings.slack_weight
    rho = w * SLACK_KNEE_N
    n = p + r + 6
    A, lo, hi = lay.A.copy(), lay.lo.copy(), lay.hi.copy()
    lo[0:3] = tau
    hi[0:3] = tau
    H = np.zeros((n, n))
    diag = H.reshape(-1)[:: n + 1]          # a writable view of H's diagonal
    diag[p:p + r] = 2.0 * (q + AZIMUTH_STEP_DAMPING)
    diag[p + r:] = 2.0 * w
    g = np.zeros(n)
    g[p + r:] = rho
    lx, ly, f_lo, f_hi = lay.lx, lay.ly, lay.f_lo, lay.f_hi
    weight_15 = 1.5 * lay.weight

    az = np.minimum(np.maximum(prev, reach_lo), reach_hi)
    T = lay.T_fixed.copy()
    c, s = np.cos(az), np.sin(az)
    _columns(lay, T, c, s)
    if force_prev_n is None or not math.isfinite(sum(np.asarray(force_prev_n, dtype=float).tolist())):
        # Least-norm forces (pseudo-inverse), clipped, then corrected over the unclipped ones.
        f = _restore(lay, T, tau, _restore(lay, T, tau, np.zeros(p), lay.all_free))
    else:
        f = _restore(lay, T, tau, np.minimum(np.maximum(np.asarray(force_prev_n, dtype=float)[lay.order], f_lo), f_hi))
    phi = _merit(lay, tau, q, w, rho, f, az, T)
    status, solve_us, iterations = "optimal", 0.0, 0
    for _ in range(settings.iterations):
        diag[0:p] = weight_15 / np.sqrt(np.maximum(np.abs(f), lay.force_floor_n))   # 2 * 3/4 p_i |f_0|^-1/2
        g[p:p + r] = (2.0 * q) * az
        A[0:3, 0:p] = T
        fr = f[:r]
        A[0, p:p + r] = -s * fr                       # dT_i/dtheta_i * f_i
        A[1, p:p + r] = c * fr
        A[2, p:p + r] = (lx * c + ly * s) * fr
        lo[3 + p:3 + p + r] = reach_lo - az
        hi[3 + p:3 + p + r] = reach_hi - az
        res = solve_qp(H, g, A, lo, hi, backend=backend)
        iterations += 1
        solve_us += res.solve_us
        if not res.ok:
            status = res.status
            break
        x = res.x
        df = np.minimum(np.maximum(x[0:p], f_lo), f_hi) - f
        daz = np.minimum(np.maximum(az + x[p:p + r], reach_lo), reach_hi) - az
        size = max(map(abs, df.tolist() + daz.tolist()))
        alpha = 1.0
        while alpha * size >= CONVERGED_STEP:         # backtracking on the true merit
            az_try = az + alpha * daz
            c_try, s_try = np.cos(az_try), np.sin(az_try)
            _columns(lay, T, c_try, s_try)
            f_try = _restore(lay, T, tau, f + alpha * df)
            phi_try = _merit(lay, tau, q, w, rho, f_try, az_try, T)
            if phi_try <= phi:
                break
            alpha *= 0.5
            if alpha < MIN_STEP_FRACTION:
                alpha = 0.0
        if alpha * size < CONVERGED_STEP:             # converged, or no descent along the step
            _columns(lay, T, c, s)
            break
        f, az, phi, c, s = f_try, az_try, phi_try, c_try, s_try
    return _result(lay, tau, f, az, status, iterations, solve_us, T)


def _result(lay: _Layout, tau: np.ndarray, f: np.ndarray, az: np.ndarray, status: str, iterations: int,
            solve_us: float, T: np.ndarray | None = None) -> AllocationResult:
    if T is None:
        T = lay.T_fixed.copy()
        _columns(lay, T, np.cos(az), np.sin(az))
    achieved = T @ f
    force = np.empty(lay.p)
    force[lay.order] = f
    azimuth = np.zeros(lay.p)
    azimuth[lay.order[:lay.r]] = az
    return AllocationResult(force_n=force, azimuth_rad=azimuth, tau_achieved=achieved, residual=tau - achieved,
                            status=status, iterations=iterations, solve_us=solve_us)


__all__ = ["AllocationResult", "allocate", "allocation_cost"]
