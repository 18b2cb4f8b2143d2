"""Thrust allocation (paper eq. 6-7), solved exactly by a convex split over force signs.

The paper's problem is

    min_{f, theta}  J = sum_i p_i |f_i|^(3/2) + theta' Q theta
    s.t.            T(theta) f = tau,  f_min <= f <= f_max,  theta_min <= theta <= theta_max

and is non-convex because T(theta) f is bilinear. It is linear in each azimuth thruster's
force vector F_i = f_i [cos theta_i, sin theta_i] (body frame), since T_i(theta) f_i = B_i F_i
(`companion.actuators.force_map`). For a sign s_i of f_i the reachable F_i is the wedge
s_i [theta_min, theta_max] intersected with the disc |F_i| <= f_max (or -f_min for s_i < 0):
convex. So eq. 7 splits into 2^r convex problems, r = number of azimuths, one per sign
pattern; each is solved once to its global optimum and the best is returned.

The cost on F (the convex problem's objective):
- the power term p_i |f_i|^(3/2) = p_i |F_i|^(3/2) is convex in F and kept **exactly**;
- theta' Q theta (Q = q I) is a function of direction only, which no convex function of F is,
  so it gets a **convex stand-in**: 2 q (1 - cos theta_i) |f_i| / f_ref,i, which is
  2 q (|F_i| - s_i F_i,x) / f_ref,i (a norm minus a linear term: convex). It equals
  q theta^2 (1 - theta^2 / 12 + ...) at the load |f| = f_ref (1/8 of the largest force
  magnitude, LOAD_REF_FRACTION), grows with the load above it and fades below it, where the
  azimuth matters little. `allocation_cost` gives the paper's J; measured against J's own
  brute-force optimum, this allocation's J is 3 % higher on average, 0.9 % at the median and
  17 % at worst (small tau, where the paper's azimuth term dominates its force term).
- the unmet generalized force e = tau - T(theta) f costs w |e|^2, w = ``slack_weight``: an
  unattainable tau gets the least-squares compromise (to O(1/w)), an attainable one is met to
  O(lambda / w), lambda ~ 1 N the multiplier of tau (1e-9 N at the default w = 1e9).

Each convex problem is solved through its dual, a concave function of the multiplier lambda
(3,) of tau = sum_i B_i F_i + e: for a given lambda every thruster's best F is closed-form
(the angle of a 2-vector clamped into the wedge, then a magnitude), so the dual, its gradient
tau - B x(lambda) - lambda / 2w and its generalized Hessian are a few flops per thruster.
A damped Newton ascent on lambda converges in a handful of steps; the duality gap is zero
(the problem is convex and the slack makes it always feasible), so x(lambda*) is the
problem's global optimum, and the best of the 2^r is eq. 7's (with the stand-in) global
optimum over the turn-limited azimuth box. There is no line search on a non-convex merit,
no linearization and no escape heuristic.

The kernel is compiled with numba (`cache=True`): in CPython the same arithmetic takes
milliseconds (`tools.bench` times both), against the few microseconds of one avoidance QP
that the pilot's budget is counted in.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from companion.actuators import Actuator, AllocationSettings, force_map, thrust_direction
from companion.records import fast_init

#: f_ref of the azimuth stand-in as a fraction of the largest force magnitude. Measured on 60
#: random attainable tau for Cybership II against a brute-force optimum of the paper's J
#: (tests/unit/companion/control/test_allocation.py): the paper-J excess is mean / median / max
#: 8.5 / 0.9 / 69 % at 1, 3.4 / 0.5 / 31 % at 1/4, 3.0 / 0.9 / 17 % at 1/8.
LOAD_REF_FRACTION = 0.125
#: Dual Newton stops when every component of the dual gradient (the unmet part of tau, N or N m,
#: beyond the slack) is below this: far below what a thruster resolves.
DUAL_TOL = 1.0e-12
#: Newton steps per sign pattern and slack rung at most.
MAX_NEWTON = 60
#: Slack weight of the exact pass (1/N^2): tau is met to ~lambda / 2w, rounding level.
EXACT_WEIGHT = 1.0e12
#: In the exact pass, a multiplier past this (N^(1/2)) means tau is out of the pattern's reach:
#: the price of thrust at full force is 1.5 p sqrt(f_max) ~ 2 for Cybership II.
MAX_MULTIPLIER = 1.0e4
#: Rungs below the slack weight (x10 each) of the ladder that retries a failed least-squares
#: ascent (seen for tau far out of reach; none on the paper Case 2 inputs).
LS_RUNGS = 2


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class AllocationResult:
    """One allocation; p = number of actuators.

    force_n (p,) N, within each force range; azimuth_rad (p,) rad, 0 for tunnel/fixed;
    tau_achieved (3,) = T(theta) f [N, N, N m]; residual (3,) = tau_cmd - tau_achieved;
    status "optimal" or "failed" (non-finite input, or a Newton ascent that did not converge);
    iterations = Newton steps over all sign patterns; solve_us = wall time of the solve.
    """

    force_n: np.ndarray
    azimuth_rad: np.ndarray
    tau_achieved: np.ndarray
    residual: np.ndarray
    status: str
    iterations: int
    solve_us: float
    multiplier: np.ndarray | None = None   # (3,) the best pattern's multiplier of tau (the next call's warm start)
    sign_pattern: int = -1                 # its force signs, bit i set: azimuth i pulls (-1: none)


def allocation_cost(actuators: tuple[Actuator, ...], settings: AllocationSettings, force_n: np.ndarray,
                    azimuth_rad: np.ndarray) -> float:
    """The paper's J of eq. 7 for actuator-ordered force_n and azimuth_rad (p,): sum p_i |f_i|^1.5 + q theta'theta."""
    f = np.asarray(force_n, dtype=float)
    az = np.asarray(azimuth_rad, dtype=float)[[a.rotatable for a in actuators]]
    weight = np.array([a.force_weight for a in actuators], dtype=float)
    return float(weight @ np.abs(f) ** 1.5 + settings.azimuth_weight * (az @ az))


def standin_cost(actuators: tuple[Actuator, ...], settings: AllocationSettings, force_n: np.ndarray,
                 azimuth_rad: np.ndarray) -> float:
    """The cost this allocation minimises (module doc): J with 2 q (1 - cos theta) |f| / f_ref for theta'Q theta."""
    J = 0.0
    for a, f, th in zip(actuators, np.asarray(force_n, float), np.asarray(azimuth_rad, float)):
        J += a.force_weight * abs(f) ** 1.5
        if a.rotatable:
            J += 2.0 * settings.azimuth_weight * (1.0 - math.cos(th)) * abs(f) / _load_ref_n(a)
    return J


def _load_ref_n(actuator: Actuator) -> float:
    """f_ref of the azimuth stand-in (module doc), N."""
    return LOAD_REF_FRACTION * max(map(abs, actuator.force_range_n))


class Allocator:
    """Eq. 7 for one hull: everything constant is built here once, `allocate` only solves.

    Internal order: azimuths first (r of them), then tunnel and fixed thrusters (m).
    """

    def __init__(self, actuators: tuple[Actuator, ...], settings: AllocationSettings):
        if not actuators:
            raise ValueError("allocation needs at least one actuator")
        az = [i for i, a in enumerate(actuators) if a.rotatable]
        fx = [i for i, a in enumerate(actuators) if not a.rotatable]
        for i in az:
            lo, hi = actuators[i].azimuth_range_deg
            if hi - lo >= 180.0:
                # each sign's wedge must be convex; split such a thruster into two configs
                raise ValueError(f"actuator {actuators[i].name!r}: the exact allocation needs an azimuth range "
                                 f"narrower than 180 deg, got {actuators[i].azimuth_range_deg}")
        self.actuators, self.settings = actuators, settings
        self.p, self.r = len(actuators), len(az)
        self._az_index = np.array(az, dtype=np.int64)
        self._fixed_index = np.array(fx, dtype=np.int64)
        acts_az = [actuators[i] for i in az]
        acts_fx = [actuators[i] for i in fx]
        self._B = np.array([force_map(a) for a in acts_az]).reshape(self.r, 3, 2)
        self._t = np.array([force_map(a) @ thrust_direction(a, 0.0) for a in acts_fx]).reshape(len(fx), 3)
        self._w_az = np.array([a.force_weight for a in acts_az], dtype=float)
        self._w_fx = np.array([a.force_weight for a in acts_fx], dtype=float)
        self._f_pos = np.array([max(a.force_range_n[1], 0.0) for a in acts_az], dtype=float)
        self._f_neg = np.array([max(-a.force_range_n[0], 0.0) for a in acts_az], dtype=float)
        self._kappa = np.array([settings.azimuth_weight / _load_ref_n(a) for a in acts_az])
        self._fx_lo = np.array([a.force_range_n[0] for a in acts_fx], dtype=float)
        self._fx_hi = np.array([a.force_range_n[1] for a in acts_fx], dtype=float)
        self._az_lo = np.array([a.azimuth_range_rad[0] for a in acts_az], dtype=float)
        self._az_hi = np.array([a.azimuth_range_rad[1] for a in acts_az], dtype=float)
        self._step = math.radians(settings.max_azimuth_step_deg)
        # Start of every Newton ascent: the multiplier that prices the clipped least-norm forces
        # at zero azimuth, lambda0 = pinv(T0') c0 with c0 = dJ/df there.
        T0 = np.hstack([self._B[:, :, 0].T, self._t.T]) if self.p else np.zeros((3, 0))
        self._T0_pinv = np.linalg.pinv(T0)              # (p, 3) internal order
        self._T0t_pinv = np.linalg.pinv(T0.T)           # (3, p)
        self._lo_all = np.concatenate([-self._f_neg, self._fx_lo])
        self._hi_all = np.concatenate([self._f_pos, self._fx_hi])
        self._w_all = np.concatenate([self._w_az, self._w_fx])
        self._kernel_args = (
            self._az_index, self._fixed_index, self._az_lo, self._az_hi, self._step, self._T0_pinv, self._T0t_pinv,
            self._lo_all, self._hi_all, self._w_all, self._B, self._w_az, self._f_pos, self._f_neg, self._kappa,
            self._t, self._w_fx, self._fx_lo, self._fx_hi, 0.5 / settings.slack_weight, self._cost_bound())
        # the same constants packed into one int and one float array: numba checks the type of every
        # argument on every call, some 0.2 us each, and _allocate has 23 (tests: the packed call is exact)
        self._packed = (np.concatenate([self._az_index, self._fixed_index]).astype(np.int64),
                        np.concatenate([np.ravel(a) for a in (
                            self._az_lo, self._az_hi, self._T0_pinv, self._T0t_pinv, self._lo_all, self._hi_all,
                            self._w_all, self._B, self._w_az, self._f_pos, self._f_neg, self._kappa, self._t,
                            self._w_fx, self._fx_lo, self._fx_hi,
                            np.array([self._step, 0.5 / settings.slack_weight, self._cost_bound()]))]).astype(float),
                        self.r, len(fx))

    def _cost_bound(self) -> float:
        """An upper bound on the cost of any allocation within the bounds (every force at its largest
        magnitude, every azimuth at its largest angle): an exact-pass dual above it cannot reach tau."""
        J = 0.0
        for a in self.actuators:
            f = max(map(abs, a.force_range_n))
            J += a.force_weight * f ** 1.5
            if a.rotatable:
                J += 2.0 * self.settings.azimuth_weight * (1.0 - math.cos(max(map(abs, a.azimuth_range_rad)))) \
                    * f / _load_ref_n(a)
        return J

    def allocate(self, tau_body: np.ndarray, azimuth_prev_rad: np.ndarray,
                 warm: AllocationResult | None = None) -> AllocationResult:
        """Forces and azimuths for tau_body (3,) [X N, Y N, N N m], each azimuth within
        ``max_azimuth_step_deg`` of azimuth_prev_rad (p,, actuator order) and within its range.

        ``warm``: the previous call's result (the pilot's last step): its multiplier and sign pattern start the
        ascents, which for a slowly varying tau then need a step or two (the answer is the same optimum, to the
        dual tolerance). Never raises on numbers: non-finite input gives zero forces and status "failed".
        """
        t0 = time.perf_counter()
        tau = np.asarray(tau_body, dtype=float)
        prev = np.asarray(azimuth_prev_rad, dtype=float)
        if tau.shape != (3,) or prev.shape != (self.p,):
            raise ValueError(f"tau_body must be (3,) and azimuth_prev_rad ({self.p},), got {tau.shape} and {prev.shape}")
        if warm is None or warm.sign_pattern < 0:
            start, pattern = _NO_WARM, -1
        else:
            start, pattern = warm.multiplier, warm.sign_pattern
        out, ok, iterations, pattern = _allocate_packed(tau, prev, start, pattern, *self._packed)
        p = self.p
        return AllocationResult(out[:p], out[p:2 * p], out[2 * p:2 * p + 3], out[2 * p + 3:2 * p + 6],
                                "optimal" if ok else "failed", iterations, (time.perf_counter() - t0) * 1e6,
                                out[2 * p + 6:], pattern)


_NO_WARM = np.zeros(3)


@functools.lru_cache(maxsize=16)
def allocator(actuators: tuple[Actuator, ...], settings: AllocationSettings) -> Allocator:
    """The Allocator of a hull (a small bounded cache: a handful of hulls per process)."""
    return Allocator(actuators, settings)


def allocate(actuators: tuple[Actuator, ...], settings: AllocationSettings, tau_body: np.ndarray,
             azimuth_prev_rad: np.ndarray) -> AllocationResult:
    """`Allocator.allocate` for a hull given by its actuators and settings (cached Allocator)."""
    return allocator(actuators, settings).allocate(tau_body, azimuth_prev_rad)


# --- the compiled kernel ------------------------------------------------------------------------
# Plain loops over small arrays: numba compiles them to a few microseconds for Cybership II.

@numba.njit(cache=True)
def _wedge_angle(d0, d1, lo, hi):
    """The angle in [lo, hi] (hi - lo < pi) whose direction maximises d . u(theta); interior flag."""
    if d0 == 0.0 and d1 == 0.0:
        return min(max(0.0, lo), hi), False
    g = math.atan2(d1, d0)
    # place g in [lo, lo + 2 pi)
    g = lo + (g - lo) % (2.0 * math.pi)
    if g <= hi:
        return g, True
    # outside: the nearer end in direction (larger cosine of the gap)
    if math.cos(g - hi) >= math.cos(g - lo - 2.0 * math.pi):
        return hi, False
    return lo, False


@numba.njit(cache=True)
def _evaluate(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w,
              f_az, th, f_fx, grad, hess):
    """Dual value at lam (3,) of one sign pattern; fills the primal x(lam), gradient and -Hessian.

    f_az (r,) signed forces and th (r,) azimuths, f_fx (m,) fixed forces; grad (3,) = tau - B x -
    lam / 2w; hess (3, 3) = sum B_i J_i B_i' + I / 2w (positive semidefinite plus the slack term).
    """
    value = lam[0] * tau[0] + lam[1] * tau[1] + lam[2] * tau[2] \
        - 0.5 * inv_2w * (lam[0] * lam[0] + lam[1] * lam[1] + lam[2] * lam[2])
    for k in range(3):
        grad[k] = tau[k] - inv_2w * lam[k]
        for j in range(3):
            hess[k, j] = inv_2w if k == j else 0.0
    for i in range(B.shape[0]):
        s = signs[i]
        # c = B_i' lam: the price of thrust in the body frame; d adds the stand-in's linear part
        c0 = B[i, 0, 0] * lam[0] + B[i, 1, 0] * lam[1] + B[i, 2, 0] * lam[2]
        c1 = B[i, 0, 1] * lam[0] + B[i, 1, 1] * lam[1] + B[i, 2, 1] * lam[2]
        k2 = 2.0 * kappa[i]
        d0, d1 = s * c0 + k2, s * c1
        ang, interior = _wedge_angle(d0, d1, lo[i], hi[i])
        u0, u1 = math.cos(ang), math.sin(ang)
        a = d0 * u0 + d1 * u1 - k2
        R = f_pos[i] if s > 0 else f_neg[i]
        p = w_az[i]
        rho, drho, clipped = 0.0, 0.0, False
        if a > 0.0 and R > 0.0:
            rho = (2.0 * a / (3.0 * p)) ** 2
            drho = 8.0 * a / (9.0 * p * p)
            if rho >= R:
                rho, drho, clipped = R, 0.0, True
        else:
            ang = min(max(0.0, lo[i]), hi[i])      # no thrust: the azimuth nearest zero
        th[i] = ang
        f_az[i] = s * rho
        value += p * rho ** 1.5 - a * rho
        F0, F1 = s * rho * u0, s * rho * u1
        # dF/dc (2x2): radial part drho u u', tangential rho (I - u u') / |d| where the angle is free
        J00 = drho * u0 * u0
        J01 = drho * u0 * u1
        J11 = drho * u1 * u1
        if interior and rho > 0.0:
            tang = rho / math.sqrt(d0 * d0 + d1 * d1)
            J00 += tang * (1.0 - u0 * u0)
            J01 -= tang * u0 * u1
            J11 += tang * (1.0 - u1 * u1)
        for k in range(3):
            grad[k] -= B[i, k, 0] * F0 + B[i, k, 1] * F1
            bk0 = B[i, k, 0] * J00 + B[i, k, 1] * J01
            bk1 = B[i, k, 0] * J01 + B[i, k, 1] * J11
            for j in range(3):
                hess[k, j] += bk0 * B[i, j, 0] + bk1 * B[i, j, 1]
        _ = clipped
    for i in range(t.shape[0]):
        c = t[i, 0] * lam[0] + t[i, 1] * lam[1] + t[i, 2] * lam[2]
        p = w_fx[i]
        f = 4.0 / (9.0 * p * p) * c * abs(c)
        df = 8.0 / (9.0 * p * p) * abs(c)
        if f >= fx_hi[i]:
            f, df = fx_hi[i], 0.0
        elif f <= fx_lo[i]:
            f, df = fx_lo[i], 0.0
        f_fx[i] = f
        value += p * abs(f) ** 1.5 - c * f
        for k in range(3):
            grad[k] -= t[i, k] * f
            for j in range(3):
                hess[k, j] += df * t[i, k] * t[i, j]
    return value


@numba.njit(cache=True)
def _primal(tau, f_az, th, f_fx, B, w_az, kappa, t, w_fx, inv_2w):
    """Primal objective: stand-in cost + w |tau - T(theta) f|^2."""
    e0, e1, e2 = tau[0], tau[1], tau[2]
    J = 0.0
    for i in range(B.shape[0]):
        F0, F1 = f_az[i] * math.cos(th[i]), f_az[i] * math.sin(th[i])
        e0 -= B[i, 0, 0] * F0 + B[i, 0, 1] * F1
        e1 -= B[i, 1, 0] * F0 + B[i, 1, 1] * F1
        e2 -= B[i, 2, 0] * F0 + B[i, 2, 1] * F1
        J += w_az[i] * abs(f_az[i]) ** 1.5 + 2.0 * kappa[i] * (1.0 - math.cos(th[i])) * abs(f_az[i])
    for i in range(t.shape[0]):
        e0 -= t[i, 0] * f_fx[i]
        e1 -= t[i, 1] * f_fx[i]
        e2 -= t[i, 2] * f_fx[i]
        J += w_fx[i] * abs(f_fx[i]) ** 1.5
    return J + (e0 * e0 + e1 * e1 + e2 * e2) / (2.0 * inv_2w)


@numba.njit(cache=True)
def _small(grad, lam, inv_2w, factor=1.0):
    """Dual gradient at rounding level: DUAL_TOL, plus what doubles resolve of B' lam when
    lam is large (lam ~ 2w e for a tau far out of reach)."""
    scale = max(abs(lam[0]), abs(lam[1]), abs(lam[2]))
    return max(abs(grad[0]), abs(grad[1]), abs(grad[2])) <= factor * (DUAL_TOL + 1.0e-14 * scale)


@numba.njit(cache=True)
def _solve_spd3(H, mu, b, x):
    """x = (H + mu I)^-1 b for symmetric positive definite H (3, 3), by Cholesky.

    Written out because a LAPACK call costs more than these few flops.
    """
    a00 = H[0, 0] + mu
    a11 = H[1, 1] + mu
    a22 = H[2, 2] + mu
    l00 = math.sqrt(a00)
    l10 = H[1, 0] / l00
    l20 = H[2, 0] / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l21 = (H[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    x[2] = y2 / l22
    x[1] = (y1 - l21 * x[2]) / l11
    x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00


@numba.njit(cache=True)
def _ascend(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w, bound,
            f_az, th, f_fx, work, lam_max):
    """Maximise one sign pattern's dual from lam (3,) (updated in place); x(lam) left in f_az, th, f_fx.

    Levenberg-damped Newton: the dual's curvature vanishes along the columns of saturated or idle
    thrusters, where an undamped step is O(w) long; mu grows on a rejected step and shrinks on an
    accepted one. Stops early once the dual value reaches ``bound`` (this pattern cannot beat
    the best one found), and unconverged once |lam| passes ``lam_max``. Returns (value, converged,
    pruned, steps).
    """
    grad, hess, g2, h2, step, trial = work[0], work[1:4], work[4], work[5:8], work[8], work[9]
    value = _evaluate(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w,
                      f_az, th, f_fx, grad, hess)
    radius = 1.0 + max(abs(lam[0]), abs(lam[1]), abs(lam[2]))
    steps = 0
    for _ in range(MAX_NEWTON):
        if value >= bound:
            return value, False, True, steps
        if _small(grad, lam, inv_2w):
            return value, True, False, steps
        if max(abs(lam[0]), abs(lam[1]), abs(lam[2])) > lam_max:
            return value, False, False, steps
        steps += 1
        _solve_spd3(hess, 0.0, grad, step)
        length = math.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
        shrink = min(1.0, radius / length)
        slope = shrink * (grad[0] * step[0] + grad[1] * step[1] + grad[2] * step[2])
        for j in range(3):
            trial[j] = lam[j] + shrink * step[j]
        v = _evaluate(trial, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w,
                      f_az, th, f_fx, g2, h2)
        ok = v >= value + 1.0e-4 * slope
        if not ok and abs(v - value) <= 1.0e-13 * (1.0 + abs(value)):
            # flat to rounding (value ~ w |e|^2 far out of reach): let the gradient decide
            ok = g2[0] * g2[0] + g2[1] * g2[1] + g2[2] * g2[2] < grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2]
        if ok:
            lam[:] = trial
            value = v
            grad[:] = g2
            hess[:, :] = h2
            if shrink == 1.0:
                radius = max(radius, 2.0 * length)
            else:
                radius *= 2.0
        else:
            radius = 0.25 * shrink * length
            if radius < 1.0e-15 * (1.0 + max(abs(lam[0]), abs(lam[1]), abs(lam[2]))):
                break
    # x at the last accepted multiplier (a rejected trial left its own)
    value = _evaluate(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w,
                      f_az, th, f_fx, grad, hess)
    return value, _small(grad, lam, inv_2w, 1.0e3), False, steps


@numba.njit(cache=True)
def _allocate_packed(tau, prev, warm, warm_pattern, idx, flat, r, m):  # pragma: no cover (compiled)
    """_allocate with its constants unpacked from Allocator._packed (views, same values), and the residual
    tau - achieved: (out, ok, Newton steps, pattern), out = [force (p), azimuth (p), achieved (3), residual (3),
    multiplier (3)] in one array (numba boxes each array it returns, ~0.4 us apiece)."""
    (az_index, fixed_index, az_lo, az_hi, turn, T0_pinv, T0t_pinv, lo_all, hi_all, w_all, B, w_az, f_pos, f_neg,
     kappa, t, w_fx, fx_lo, fx_hi, inv_2w, cost_bound) = _unpack(idx, flat, r, m)
    force, azimuth, achieved, ok, steps, lam, pattern = _allocate(
        tau, prev, az_index, fixed_index, az_lo, az_hi, turn, T0_pinv, T0t_pinv, lo_all, hi_all, w_all, B, w_az,
        f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w, cost_bound, warm, warm_pattern)
    p = r + m
    out = np.empty(2 * p + 9)
    out[:p] = force
    out[p:2 * p] = azimuth
    out[2 * p:2 * p + 3] = achieved
    out[2 * p + 3:2 * p + 6] = tau - achieved
    out[2 * p + 6:] = lam
    return out, ok, steps, pattern


@numba.njit(cache=True)
def _unpack(idx, flat, r, m):  # pragma: no cover (compiled)
    """Allocator._packed back into _allocate's 21 constants (Allocator._kernel_args' order), as views."""
    p = r + m
    o = 0
    az_lo = flat[o:o + r]
    o += r
    az_hi = flat[o:o + r]
    o += r
    T0_pinv = np.ascontiguousarray(flat[o:o + 3 * p]).reshape((p, 3))
    o += 3 * p
    T0t_pinv = np.ascontiguousarray(flat[o:o + 3 * p]).reshape((3, p))
    o += 3 * p
    lo_all = flat[o:o + p]
    o += p
    hi_all = flat[o:o + p]
    o += p
    w_all = flat[o:o + p]
    o += p
    B = np.ascontiguousarray(flat[o:o + 6 * r]).reshape((r, 3, 2))
    o += 6 * r
    w_az = flat[o:o + r]
    o += r
    f_pos = flat[o:o + r]
    o += r
    f_neg = flat[o:o + r]
    o += r
    kappa = flat[o:o + r]
    o += r
    t = np.ascontiguousarray(flat[o:o + 3 * m]).reshape((m, 3))
    o += 3 * m
    w_fx = flat[o:o + m]
    o += m
    fx_lo = flat[o:o + m]
    o += m
    fx_hi = flat[o:o + m]
    o += m
    return (idx[:r], idx[r:], az_lo, az_hi, flat[o], T0_pinv, T0t_pinv, lo_all, hi_all, w_all,
            B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, flat[o + 1], flat[o + 2])


@numba.njit(cache=True)
def _allocate(tau, prev, az_index, fixed_index, az_lo, az_hi, turn, T0_pinv, T0t_pinv, lo_all, hi_all, w_all,
              B, w_az, f_pos, f_neg, kappa, t, w_fx, fx_lo, fx_hi, inv_2w, cost_bound, warm, warm_pattern):
    """The whole call: this call's wedges, the start, the 2^r ascents, the best pattern, outputs
    in actuator order. ``warm`` (3,), ``warm_pattern`` (>= 0; -1: none): a previous call's best multiplier and
    sign pattern, the start and the first pattern instead of the clipped least-norm ones. Returns (force (p,),
    azimuth (p,), achieved tau (3,), ok, Newton steps, the best multiplier (3,), its pattern (-1: none))."""
    r, m = B.shape[0], t.shape[0]
    p = r + m
    force, azimuth, achieved = np.zeros(p), np.zeros(p), np.zeros(3)
    lo, hi = np.empty(r), np.empty(r)
    finite = np.isfinite(tau[0]) and np.isfinite(tau[1]) and np.isfinite(tau[2])
    for i in range(r):
        a = prev[az_index[i]]
        finite = finite and np.isfinite(a)
        lo[i] = max(az_lo[i], a - turn)
        hi[i] = min(az_hi[i], a + turn)
        if lo[i] > hi[i]:
            # an azimuth outside its range (it should not be) is walked back by one step
            lo[i] = hi[i] = a - turn if a > az_hi[i] else a + turn
    if not finite:
        for i in range(r):
            a = prev[az_index[i]]
            azimuth[az_index[i]] = min(max(a if np.isfinite(a) else 0.0, az_lo[i]), az_hi[i])
        return force, azimuth, achieved, False, 0, np.zeros(3), -1
    # start: the multiplier that prices the clipped least-norm forces at zero azimuth
    # (lam0 = pinv(T0') dJ/df), and first the sign pattern of those forces
    lam0 = np.zeros(3)
    first = 0
    for i in range(p):
        f0 = T0_pinv[i, 0] * tau[0] + T0_pinv[i, 1] * tau[1] + T0_pinv[i, 2] * tau[2]
        f = min(max(f0, lo_all[i]), hi_all[i])
        c0 = 1.5 * w_all[i] * math.copysign(math.sqrt(abs(f)), f)
        for k in range(3):
            lam0[k] += T0t_pinv[k, i] * c0
        if i < r and f0 < 0.0:
            first |= 1 << i
    init = lam0.copy()
    warmed = warm_pattern >= 0 and warm_pattern < 2 ** r and np.isfinite(warm[0]) and np.isfinite(warm[1]) \
        and np.isfinite(warm[2])
    if warmed:
        init[:] = warm
        first = warm_pattern
    best_pattern = -1
    best = np.inf
    best_az, best_th, best_fx = np.zeros(r), np.zeros(r), np.zeros(m)
    f_az, th, f_fx = np.zeros(r), np.zeros(r), np.zeros(m)
    work = np.zeros((10, 3))
    signs, lam = np.ones(r), np.empty(3)
    ok, steps = True, 0
    # Pass 0 meets tau exactly (w = EXACT_WEIGHT): a pattern that cannot reach tau has an
    # unbounded dual and is dropped once its multiplier passes MAX_MULTIPLIER. Only if no
    # pattern reaches tau, pass 1 finds the least-squares compromise at the slack weight.
    start = np.empty(3)
    for stage in range(2):
        inv = 0.5 / EXACT_WEIGHT if stage == 0 else inv_2w
        # every pattern starts from the best pattern's multiplier so far (lam0 until there is
        # one): there its dual value is often already past the best optimum, pruning it at once
        start[:] = init
        for k in range(2 ** r):
            pattern = first ^ k
            usable = True
            for i in range(r):
                signs[i] = -1.0 if (pattern >> i) & 1 else 1.0
                if (signs[i] > 0.0 and f_pos[i] <= 0.0) or (signs[i] < 0.0 and f_neg[i] <= 0.0):
                    usable = False
            if not usable:
                continue
            lam[:] = start
            if stage == 0:
                # a dual value above the cost of every allocation within the bounds means tau is
                # out of this pattern's reach (weak duality), as does a multiplier running off
                _v, converged, pruned, n = _ascend(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t, w_fx,
                                                   fx_lo, fx_hi, inv, min(best, cost_bound), f_az, th, f_fx, work,
                                                   MAX_MULTIPLIER)
                steps += n
                if not converged and not pruned and warmed:
                    # a warm start far from this pattern's optimum (a least-squares multiplier, a jump of
                    # tau) can run off before it gets there: that says nothing about reach; from the cold start
                    lam[:] = lam0
                    _v, converged, pruned, n = _ascend(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t,
                                                       w_fx, fx_lo, fx_hi, inv, min(best, cost_bound), f_az, th,
                                                       f_fx, work, MAX_MULTIPLIER)
                    steps += n
            else:
                # Out of reach: the least-squares compromise at the slack weight; where that
                # ascent fails (seen for tau far out of reach), again up a ladder of weights (x10 a
                # rung, lam x10 to follow), whose lower rungs have smoother duals. Each rung's dual
                # value is a lower bound on the last rung's optimum (J + w |e|^2 grows with w), so
                # pruning stays valid on every rung.
                for ladder in (0, LS_RUNGS):
                    lam[:] = start if ladder == 0 else lam0
                    for rung in range(ladder, -1, -1):
                        _v, converged, pruned, n = _ascend(lam, tau, signs, lo, hi, B, w_az, f_pos, f_neg, kappa, t,
                                                           w_fx, fx_lo, fx_hi, inv * 10.0 ** rung, best, f_az, th,
                                                           f_fx, work, np.inf)
                        steps += n
                        if pruned or rung == 0:
                            break
                        for j in range(3):
                            lam[j] *= 10.0
                    if converged or pruned:
                        break
            if pruned:
                continue
            if stage == 0 and not converged:
                continue              # out of this pattern's reach
            ok = ok and converged
            J = _primal(tau, f_az, th, f_fx, B, w_az, kappa, t, w_fx, inv)
            if J < best:
                best = J
                best_pattern = pattern
                start[:] = lam
                best_az[:] = f_az
                best_th[:] = th
                best_fx[:] = f_fx
        if best < np.inf:
            break
    for i in range(r):
        force[az_index[i]] = best_az[i]
        azimuth[az_index[i]] = best_th[i]
        F0, F1 = best_az[i] * math.cos(best_th[i]), best_az[i] * math.sin(best_th[i])
        for k in range(3):
            achieved[k] += B[i, k, 0] * F0 + B[i, k, 1] * F1
    for i in range(m):
        force[fixed_index[i]] = best_fx[i]
        for k in range(3):
            achieved[k] += t[i, k] * best_fx[i]
    return force, azimuth, achieved, ok, steps, start.copy(), best_pattern


__all__ = ["AllocationResult", "Allocator", "allocate", "allocation_cost", "allocator", "standin_cost"]
