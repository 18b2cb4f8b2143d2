"""The velocity-obstacle QP of :func:`companion.guidance.avoidance.avoid_cones`, compiled (issue 14).

One numba call does what avoid_cones' Python loop does with the ``planar`` QP backend: every
contact's cone half-plane (:func:`~companion.guidance.avoidance.cone_row`, or eq. 9's row for a
stand-on contact), the other edges of the biting contacts, every choice of edges with the same
pruning, each choice's QP (the same compiled planar solver, on the same arrays) and the active
count of the winner. The operations are the Python code's, in its order, with one difference:
``math.hypot`` in CPython and in numba (libm) round 1 ulp apart in about 0.5 % of calls, so a row
may differ by an ulp (and the answer by ~1e-16); wherever a decision is taken on a value that depends
on a hypot (inside the disc, inside the cone, which edge is nearer, coincident centres) and that
value lies within _TIE of its threshold, the kernel hands the whole problem back to the Python loop
(code HAND_BACK). Only an optimal answer is taken from here: an infeasible problem (the max-CPA
fallback) runs the Python loop, the definition.
Tests: tests/unit/companion/guidance/test_cone_kernel.py.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.qp import PRIMAL_TOL, _planar_kernel

HAND_BACK = 3     # status code: a hypot-dependent decision is within _TIE of its threshold
_TIE = 1e-12      # relative: far above 1 ulp of a hypot, far below anything physical
PORT, STARBOARD, NO_SIDE = 0, 1, -1


@numba.njit(cache=True)
def _near(a, b):
    """a and b within _TIE of each other (relative to their size, at least 1)."""
    return abs(a - b) <= _TIE * max(1.0, abs(a), abs(b))


@numba.njit(cache=True)
def _radial_row(own_n, own_e, own_R, pn, pe, vn, ve, Rj, margin_m, h_s, out):
    """Eq. 9's row of one contact (avoidance.constraint_rows) into out[0:3]; returns the distance tie."""
    dn, de = own_n - pn, own_e - pe
    dist = math.hypot(dn, de)
    tie = _near(dist, 1e-9)
    if dist < 1e-9:
        dn, de, dist = 1.0, 0.0, 1.0
    nx, ny = dn / dist, de / dist
    sep = dist - (own_R + Rj) - margin_m
    out[0], out[1], out[2] = nx, ny, nx * vn + ny * ve - sep / h_s
    return tie


@numba.njit(cache=True)
def _row(own_n, own_e, own_R, pn, pe, vn, ve, Rj, Un, Ue, horizon_s, margin_m, h_s, side, leg, radial, out):
    """One contact's half-plane into out[0:2] (a), out[2] (lo); returns (side code, threat, tie).

    radial: eq. 9's row (avoidance.constraint_rows); else avoidance.cone_row's three branches."""
    if radial:
        return NO_SIDE, False, _radial_row(own_n, own_e, own_R, pn, pe, vn, ve, Rj, margin_m, h_s, out)
    px, py = pn - own_n, pe - own_e
    R = own_R + Rj + margin_m
    dist = math.hypot(px, py)
    if _near(dist, R + 1e-9):
        return NO_SIDE, False, True
    if dist <= R + 1e-9:
        # avoidance.constraint_rows of this one contact (own minus contact: the exact negation of px, py)
        return NO_SIDE, True, _radial_row(own_n, own_e, own_R, pn, pe, vn, ve, Rj, margin_m, h_s, out)
    wx, wy = Un - vn, Ue - ve
    cx, cy = wx - px / horizon_s, wy - py / horizon_s
    dot1 = cx * px + cy * py
    if not leg and dot1 < 0.0 and dot1 * dot1 > R * R * (cx * cx + cy * cy):
        n = math.hypot(cx, cy)
        tie = _near(n, 1e-12)
        if n > 1e-12:
            nx, ny = cx / n, cy / n
        else:
            nx, ny = -px / dist, -py / dist
        out[0], out[1] = nx, ny
        out[2] = nx * vn + ny * ve + (nx * (px + R * nx) + ny * (py + R * ny)) / horizon_s
        inside = (cx * cx + cy * cy) < (R / horizon_s) ** 2
        return NO_SIDE, inside, tie
    sin_a, cos_a = R / dist, math.sqrt(dist * dist - R * R) / dist
    ux, uy = px / dist, py / dist
    cross = ux * wy - uy * wx
    along = ux * wx + uy * wy
    hw = math.hypot(wx, wy)
    wscale = max(1.0, hw)
    tie = abs(cross) <= _TIE * wscale or abs(along) <= _TIE * wscale or _near(abs(cross), sin_a * hw)
    inside = along > 0.0 and abs(cross) <= sin_a * hw
    if (inside or leg) and side != NO_SIDE:
        chosen = side
    else:
        chosen = PORT if cross >= 0.0 else STARBOARD
    if chosen == PORT:     # avoidance._rot((ux, uy), cos_a, sin_a), then the outward normal
        dx, dy = cos_a * ux - sin_a * uy, sin_a * ux + cos_a * uy
        nx, ny = -dy, dx
    else:
        s = -sin_a
        dx, dy = cos_a * ux - s * uy, s * ux + cos_a * uy
        nx, ny = dy, -dx
    out[0], out[1], out[2] = nx, ny, nx * vn + ny * ve
    return chosen, inside, tie


@numba.njit(cache=True)
def _floor2(a0, a1, lo, Un, Ue):
    """avoid_cones.row_floor2: squared distance from U' to the half-plane, 1e-8 short."""
    v = lo - (a0 * Un + a1 * Ue) - 1e-8
    return v * v / (a0 * a0 + a1 * a1) if v > 0.0 else 0.0


@numba.njit(cache=True)
def cone_qp(P, Vj, Rj, radial, asked, dep_cost, own_n, own_e, own_R, Un, Ue, horizon_s, h_s, margin_m,
            max_speed_mps, max_choices, octagon, x, side_out, changed_out, threat_out):  # pragma: no cover
    """avoid_cones' rows, choices of edges and QPs for k contacts (stacked arrays, in list order).

    radial (k,) bool, asked (k,) side code asked for (NO_SIDE: none), dep_cost (k,) the departure cost
    of each contact. Fills x (2,) (the winner's V), side_out (k,) the kept side codes, changed_out (k,)
    (the winner took another edge than the first row), threat_out (k,) (the first rows' threat flags).
    Returns (status code of the answer: 0 optimal, 1 infeasible, 2 failed, HAND_BACK; active rows).
    """
    k = P.shape[0]
    A = np.empty((k + 8, 2))
    lo = np.empty(k + 8)
    hi = np.empty(k + 8)
    row = np.empty(3)
    for i in range(k):
        sd, threat, tie = _row(own_n, own_e, own_R, P[i, 0], P[i, 1], Vj[i, 0], Vj[i, 1], Rj[i], Un, Ue, horizon_s,
                               margin_m, h_s, asked[i], False, radial[i], row)
        if tie:
            return HAND_BACK, 0
        A[i, 0], A[i, 1], lo[i], hi[i] = row[0], row[1], row[2], math.inf
        side_out[i], threat_out[i], changed_out[i] = sd, threat, False
    for j in range(8):
        A[k + j, 0], A[k + j, 1], lo[k + j], hi[k + j] = octagon[j, 0], octagon[j, 1], -math.inf, max_speed_mps
    # the biting contacts (threat, not radial; the first max_choices) and their options:
    # option 0 is the row itself (cost 0), then the legs of the other sides (avoid_cones' opts)
    bite = np.empty(max_choices, dtype=np.int64)
    n_opt = np.ones(max_choices, dtype=np.int64)
    opt = np.empty((max_choices, 3, 3))       # a0, a1, lo of each option
    opt_side = np.empty((max_choices, 3), dtype=np.int64)
    opt_cost = np.zeros((max_choices, 3))
    nb = 0
    for i in range(k):
        if nb == max_choices:
            break
        if not threat_out[i] or radial[i]:
            continue
        bite[nb] = i
        opt[nb, 0, 0], opt[nb, 0, 1], opt[nb, 0, 2] = A[i, 0], A[i, 1], lo[i]
        opt_side[nb, 0] = side_out[i]
        m = 1
        for sd in (PORT, STARBOARD):
            if sd == side_out[i]:
                continue
            lsd, _t, tie = _row(own_n, own_e, own_R, P[i, 0], P[i, 1], Vj[i, 0], Vj[i, 1], Rj[i], Un, Ue,
                                horizon_s, margin_m, h_s, sd, True, False, row)
            if tie:
                return HAND_BACK, 0
            if lsd == NO_SIDE or lsd == side_out[i]:
                continue
            if (asked[i] != NO_SIDE and lsd != asked[i]) or (asked[i] == NO_SIDE and side_out[i] != NO_SIDE):
                opt_cost[nb, m] = dep_cost[i]
            else:
                opt_cost[nb, m] = 0.0
            opt[nb, m, 0], opt[nb, m, 1], opt[nb, m, 2] = row[0], row[1], row[2]
            opt_side[nb, m] = lsd
            m += 1
        n_opt[nb] = m
        nb += 1
    rest_floor2 = 0.0
    any_choice = False
    for b in range(nb):
        if n_opt[b] > 1:
            any_choice = True
    if any_choice:
        for i in range(k):
            is_biting = False
            for b in range(nb):
                if bite[b] == i:
                    is_biting = True
            if not is_biting:
                rest_floor2 = max(rest_floor2, _floor2(A[i, 0], A[i, 1], lo[i], Un, Ue))
    H = np.empty((2, 2))
    H[0, 0], H[0, 1], H[1, 0], H[1, 1] = 2.0, 0.0, 0.0, 2.0
    g = np.empty(2)
    g[0], g[1] = -2.0 * Un, -2.0 * Ue
    xt = np.empty(2)
    combo = np.zeros(max_choices, dtype=np.int64)
    best_combo = np.zeros(max_choices, dtype=np.int64)
    have_best = False
    best_cost = 0.0
    n_combos = 1
    for b in range(nb):
        n_combos *= n_opt[b]
    A_t = A.copy()
    lo_t = lo.copy()
    for c in range(n_combos):
        # itertools.product order: the last contact's option varies fastest
        r = c
        for b in range(nb - 1, -1, -1):
            combo[b] = r % n_opt[b]
            r //= n_opt[b]
        cost0 = 0.0
        for b in range(nb):
            cost0 += opt_cost[b, combo[b]]
        if have_best:
            if cost0 >= best_cost - 1e-12:
                continue
            f2 = -math.inf
            for b in range(nb):
                o = combo[b]
                f2 = max(f2, _floor2(opt[b, o, 0], opt[b, o, 1], opt[b, o, 2], Un, Ue))
            if cost0 + max(rest_floor2, f2) >= best_cost - 1e-12:
                continue
        for b in range(nb):
            i, o = bite[b], combo[b]
            A_t[i, 0], A_t[i, 1], lo_t[i] = opt[b, o, 0], opt[b, o, 1], opt[b, o, 2]
        code = _planar_kernel(H, g, A_t, lo_t, hi, PRIMAL_TOL, xt)
        if code != 0 or not (math.isfinite(xt[0]) and math.isfinite(xt[1])):
            continue
        dn, de = xt[0] - Un, xt[1] - Ue
        cost = (dn * dn + de * de) + cost0
        if not have_best or cost < best_cost - 1e-12:
            have_best, best_cost = True, cost
            x[0], x[1] = xt[0], xt[1]
            for b in range(nb):
                best_combo[b] = combo[b]
    if have_best:
        for b in range(nb):
            i, o = bite[b], best_combo[b]
            A_t[i, 0], A_t[i, 1], lo_t[i] = opt[b, o, 0], opt[b, o, 1], opt[b, o, 2]
            if o != 0:
                changed_out[i], side_out[i] = True, opt_side[b, o]
        status = 0
    else:
        A_t[:, :] = A
        lo_t[:] = lo
        status = _planar_kernel(H, g, A_t, lo_t, hi, PRIMAL_TOL, x)
        if status == 0 and not (math.isfinite(x[0]) and math.isfinite(x[1])):
            status = 2
    active = 0
    if status == 0:
        for i in range(k):
            if A_t[i, 0] * x[0] + A_t[i, 1] * x[1] - lo_t[i] < 1e-7:
                active += 1
    return status, active


@numba.njit(cache=True)
def cone_qp_packed(P, Vj, Rj, per, own_n, own_e, own_R, Un, Ue, horizon_s, h_s, margin_m, max_speed_mps, max_choices,
                   octagon, x, flags):  # pragma: no cover
    """:func:`cone_qp` with its per-contact inputs and outputs packed (two arrays instead of six: each costs the
    caller a numpy call). per (3k,) float: the side codes asked (k), the departure costs (k), radial (k, nonzero:
    true); flags (3k,) int, filled: the kept side codes (k), changed (k, 0/1), threat (k, 0/1), as cone_qp's
    side_out, changed_out and threat_out (left unset where it hands back early). Returns cone_qp's (status, active)."""
    k = P.shape[0]
    asked = np.empty(k, dtype=np.int64)
    radial = np.empty(k, dtype=np.bool_)
    dep_cost = np.empty(k)
    for i in range(k):
        asked[i] = int(per[i])
        dep_cost[i] = per[k + i]
        radial[i] = per[2 * k + i] != 0.0
    side_out = np.zeros(k, dtype=np.int64)
    changed = np.zeros(k, dtype=np.bool_)
    threat = np.zeros(k, dtype=np.bool_)
    status, active = cone_qp(P, Vj, Rj, radial, asked, dep_cost, own_n, own_e, own_R, Un, Ue, horizon_s, h_s, margin_m,
                             max_speed_mps, max_choices, octagon, x, side_out, changed, threat)
    for i in range(k):
        flags[i] = side_out[i]
        flags[k + i] = 1 if changed[i] else 0
        flags[2 * k + i] = 1 if threat[i] else 0
    return status, active
