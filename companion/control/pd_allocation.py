"""The pilot step's control stage in one compiled call: the PD law of eq. 4 and the allocation of eq. 6-7.

:func:`pd_allocate` gives what :func:`~companion.control.feedback_linearization.pd_feedback_linearization`
(no reference derivatives, no environmental force) followed by :meth:`Allocator.allocate
<companion.control.allocation.Allocator.allocate>` of its saturated tau give, to the bit: its kernel calls
their two kernels in turn (numba without fastmath rounds each operation as written, whatever the caller), and
skips one kernel dispatch and the two Python wrappers' argument handling (~2 us of a ~60 us step).
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from companion.control.allocation import _NO_WARM, AllocationResult, Allocator, _allocate_packed
from companion.control.feedback_linearization import _ZERO3, ControlSettings, _pd_fl, pd_feedback_linearization, via_point
from companion.exact_hypot import hypot
from companion.records import fast_new
from companion.vessel import VesselModel


def pd_allocate(model: VesselModel, eta: np.ndarray, nu: np.ndarray, eta_ref: np.ndarray, omega_radps: float,
                settings: ControlSettings, allocator: Allocator, azimuth_prev_rad: np.ndarray,
                warm: AllocationResult | None = None) -> tuple[np.ndarray, np.ndarray, AllocationResult]:
    """(tau_sat (3,), tau_unsat (3,), allocation of tau_sat): eq. 4 at eta (3,), nu (3,) toward eta_ref (3,),
    then eq. 6-7 from azimuth_prev_rad (p,) with the previous result ``warm``. An allocator that is not an
    :class:`Allocator` (the benchmark's previous one) is called as itself. The allocation's solve_us is the
    compiled call's wall time (the PD law is a fraction of a microsecond of it)."""
    if not isinstance(allocator, Allocator):
        tau, tau_unsat = pd_feedback_linearization(model, eta, nu, eta_ref, omega_radps, settings)
        return tau, tau_unsat, allocator.allocate(tau, azimuth_prev_rad, warm=warm)
    t0 = time.perf_counter()
    prev, start, pattern = _warm_start(allocator, azimuth_prev_rad, warm)
    lim = settings.tau_max
    out, ok, iterations, pattern = _pd_allocate(
        model.coeffs, model.M, eta, nu, eta_ref, float(omega_radps), float(settings.zeta), float(lim[0]),
        float(lim[1]), float(lim[2]), _ZERO3, prev, start, pattern, *allocator._packed)
    return _unpack(allocator, out, ok, iterations, pattern, t0)


def pd_allocate_via(model: VesselModel, eta: np.ndarray, nu: np.ndarray, vel_ned_mps: np.ndarray, lead_s: float,
                    heading_hold_radius_m: float, omega_radps: float, settings: ControlSettings, allocator: Allocator,
                    azimuth_prev_rad: np.ndarray, warm: AllocationResult | None = None):
    """(eta_ref (3,), tau_sat, tau_unsat, allocation): feedback_linearization.via_point(eta, vel_ned_mps, lead_s,
    heading_hold_radius_m), then :func:`pd_allocate` toward it, in one compiled call: the via point's operations
    in its order with CPython's own hypot (exact_hypot; callers use this only where exact_hypot.EXACT holds)."""
    if not isinstance(allocator, Allocator):
        eta_ref = via_point(eta, vel_ned_mps, lead_s, heading_hold_radius_m)
        return (eta_ref, *pd_allocate(model, eta, nu, eta_ref, omega_radps, settings, allocator, azimuth_prev_rad,
                                      warm=warm))
    t0 = time.perf_counter()
    p = allocator.p
    prev = np.asarray(azimuth_prev_rad, dtype=float)    # _warm_start and _unpack inline (two calls a step fewer)
    if prev.shape != (p,):
        raise ValueError(f"azimuth_prev_rad must be ({p},), got {prev.shape}")
    if warm is None or warm.sign_pattern < 0:
        start, pattern = _NO_WARM, -1
    else:
        start, pattern = warm.multiplier, warm.sign_pattern
    lim = settings.tau_max
    eta_ref = np.empty(3)
    out = np.empty(15 + 2 * p)    # tau_sat, tau_unsat, then _allocate_packed's out (2 p + 9)
    vn, ve = np.asarray(vel_ned_mps, float).tolist()
    ok, iterations, pattern = _pd_allocate_via_into(
        out, model.coeffs, model.M, eta, nu, vn, ve, float(lead_s), float(heading_hold_radius_m), eta_ref,
        float(omega_radps), float(settings.zeta), float(lim[0]), float(lim[1]), float(lim[2]), _ZERO3, prev, start,
        pattern, *allocator._packed)
    alloc = _new_result(out[6:6 + p], out[6 + p:6 + 2 * p], out[6 + 2 * p:9 + 2 * p], out[9 + 2 * p:12 + 2 * p],
                        "optimal" if ok else "failed", iterations, (time.perf_counter() - t0) * 1e6,
                        out[12 + 2 * p:], pattern)
    return eta_ref, out[:3], out[3:6], alloc


_new_result = fast_new(AllocationResult)   # (every pilot step: records.fast_new)


def _warm_start(allocator: Allocator, azimuth_prev_rad, warm):
    prev = np.asarray(azimuth_prev_rad, dtype=float)
    if prev.shape != (allocator.p,):
        raise ValueError(f"azimuth_prev_rad must be ({allocator.p},), got {prev.shape}")
    if warm is None or warm.sign_pattern < 0:
        return prev, _NO_WARM, -1
    return prev, warm.multiplier, warm.sign_pattern


def _unpack(allocator: Allocator, out, ok, iterations, pattern, t0):
    p = allocator.p
    alloc = AllocationResult(out[6:6 + p], out[6 + p:6 + 2 * p], out[6 + 2 * p:9 + 2 * p], out[9 + 2 * p:12 + 2 * p],
                             "optimal" if ok else "failed", iterations, (time.perf_counter() - t0) * 1e6,
                             out[12 + 2 * p:], pattern)
    return out[:3], out[3:6], alloc


@numba.njit(cache=True)
def _pd_allocate(coeffs, M, eta, nu, eta_ref, omega, zeta, lim0, lim1, lim2, zero3, prev, warm, warm_pattern, idx,
                 flat, r, m):  # pragma: no cover (compiled)
    """_pd_fl (zero3 for the three missing inputs), then _allocate_packed of its tau_sat: (out, ok, Newton steps,
    pattern), out = [tau_sat (3), tau_unsat (3), then _allocate_packed's out] in one array."""
    out = np.empty(15 + 2 * (r + m))
    ok, steps, pattern = _pd_allocate_into(out, coeffs, M, eta, nu, eta_ref, omega, zeta, lim0, lim1, lim2, zero3,
                                           prev, warm, warm_pattern, idx, flat, r, m)
    return out, ok, steps, pattern


@numba.njit(cache=True)
def _pd_allocate_into(out, coeffs, M, eta, nu, eta_ref, omega, zeta, lim0, lim1, lim2, zero3, prev, warm, warm_pattern,
                      idx, flat, r, m):  # pragma: no cover (compiled)
    """_pd_allocate with its out written into ``out`` (15 + 2 p,): (ok, Newton steps, pattern). numba boxes a
    returned array for ~0.5-1 us, more than the caller's np.empty."""
    pd = _pd_fl(coeffs, M, eta, nu, eta_ref, omega, zeta, lim0, lim1, lim2, zero3, zero3, zero3)
    tau = np.empty(3)
    tau[0], tau[1], tau[2] = pd[0], pd[1], pd[2]
    alloc, ok, steps, pattern = _allocate_packed(tau, prev, warm, warm_pattern, idx, flat, r, m)
    out[:6] = pd
    out[6:] = alloc
    return ok, steps, pattern


@numba.njit(cache=True)
def _pd_allocate_via(coeffs, M, eta, nu, vn, ve, lead, hold, eta_ref, omega, zeta, lim0, lim1, lim2, zero3, prev, warm,
                     warm_pattern, idx, flat, r, m):  # pragma: no cover (compiled)
    """feedback_linearization.via_point into eta_ref (3,) (exact_hypot.hypot for math.hypot; atan2 is libm's in
    both), then _pd_allocate toward it."""
    out = np.empty(15 + 2 * (r + m))
    ok, steps, pattern = _pd_allocate_via_into(out, coeffs, M, eta, nu, vn, ve, lead, hold, eta_ref, omega, zeta, lim0,
                                               lim1, lim2, zero3, prev, warm, warm_pattern, idx, flat, r, m)
    return out, ok, steps, pattern


@numba.njit(cache=True)
def _pd_allocate_via_into(out, coeffs, M, eta, nu, vn, ve, lead, hold, eta_ref, omega, zeta, lim0, lim1, lim2, zero3,
                          prev, warm, warm_pattern, idx, flat, r, m):  # pragma: no cover (compiled)
    """_pd_allocate_via with its out written into ``out`` (as _pd_allocate_into): (ok, Newton steps, pattern)."""
    dn, de = lead * vn, lead * ve
    if hypot(dn, de) < hold:
        heading = eta[2]
    else:
        heading = math.atan2(de, dn)
    eta_ref[0], eta_ref[1], eta_ref[2] = eta[0] + dn, eta[1] + de, heading
    return _pd_allocate_into(out, coeffs, M, eta, nu, eta_ref, omega, zeta, lim0, lim1, lim2, zero3, prev, warm,
                             warm_pattern, idx, flat, r, m)


__all__ = ["pd_allocate", "pd_allocate_via"]
