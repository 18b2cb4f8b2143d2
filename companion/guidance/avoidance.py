"""Emergency QP avoidance (paper eq. 8-11): the velocity closest to the desired one that keeps
every disc separation non-negative to first order over the horizon h.

Decentralized (one QP per vessel, V_i in R^2; obstacle j moves at its own velocity v_j):

    min ||V_i - U_i||^2   s.t.   Delta_ij - m + h n_ij . (V_i - v_j) >= 0   for every j,
                                 |V_i| <= v_max (octagon)

where n_ij = (q_i - q_j) / ||q_i - q_j|| = grad_{q_i} Delta_ij and m is a margin in metres.
Centralized (eq. 11 over all N vessels, 2N variables): the pair constraint involves both
V_i and V_j. An infeasible QP never raises: a least-violation slack QP answers instead, and the
result says so (``fallback``). Shore first (issue 12): in that fallback the zone rows (static
zones' edges, companion.zones) are met first, as far as they can be on their own, and only the
traffic rows give; ``shore_first`` says when traffic had to give for it.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numba
import numpy as np

from companion.guidance import cone_kernel
from companion.obstacle import Obstacle
from companion.qp import Backend, solve_qp
from companion.zones import is_zone_ident
from companion.records import fast_init

# Unit normals of the speed-limit octagon; its inscribed circle has radius v_max.
_OCT = np.array([[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])
_FALLBACK_SLACK_WEIGHT = 1.0e4
_H = 2.0 * np.eye(2)      # Hessian of ||V - U||^2


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class AvoidanceResult:
    """V (2,) in NED m/s, the QP status, whether the slack fallback answered, and timing."""

    vel_ned_mps: np.ndarray
    status: str
    fallback: bool
    active_constraints: int
    solve_us: float
    violation_m: float = 0.0   # fallback only: the largest slack used (m of first-order separation)
    shore_first: str | None = None   # fallback only: a traffic contact left unmet to keep clear of a zone


def constraint_rows(own_pos_ned_m: np.ndarray, own_disc_radius_m: float, obstacles: Sequence[Obstacle],
                    h_s: float, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows (A (k, 2), lo (k,)) of A V >= lo for the decentralized eq. 10."""
    k = len(obstacles)
    A = np.empty((k, 2))
    lo = np.empty(k)
    for i, ob in enumerate(obstacles):
        dn = own_pos_ned_m[0] - ob.pos_ned_m[0]
        de = own_pos_ned_m[1] - ob.pos_ned_m[1]
        dist = math.hypot(dn, de)
        if dist < 1e-9:  # coincident centres: any direction is as good; pick north, deterministic
            dn, de, dist = 1.0, 0.0, 1.0
        nx, ny = dn / dist, de / dist
        sep = dist - (own_disc_radius_m + ob.disc_radius_m) - margin_m
        A[i] = (nx, ny)
        lo[i] = nx * ob.vel_ned_mps[0] + ny * ob.vel_ned_mps[1] - sep / h_s
    return A, lo


def avoid(desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray, own_disc_radius_m: float,
          obstacles: Sequence[Obstacle], *, h_s: float, margin_m: float, max_speed_mps: float,
          backend: Backend = "daqp") -> AvoidanceResult:
    """Decentralized eq. 11 for one vessel."""
    A_obs, lo_obs = constraint_rows(own_pos_ned_m, own_disc_radius_m, obstacles, h_s, margin_m)
    k = len(obstacles)
    A, lo, hi = np.empty((k + 8, 2)), np.empty(k + 8), np.empty(k + 8)   # one allocation each, no stacking
    A[:k], A[k:] = A_obs, _OCT
    lo[:k], lo[k:] = lo_obs, -np.inf
    hi[:k], hi[k:] = np.inf, max_speed_mps
    H = _H.copy()           # a solver may factor H in place
    g = -2.0 * np.asarray(desired_vel_ned_mps, dtype=float)
    res = solve_qp(H, g, A, lo, hi, backend=backend)
    if res.ok:
        active = int(np.count_nonzero(A_obs @ res.x - lo_obs < 1e-7)) if len(obstacles) else 0
        return AvoidanceResult(res.x, res.status, False, active, res.solve_us)
    zone = np.array([is_zone_ident(ob.ident) for ob in obstacles], dtype=bool)
    if zone.any() and not zone.all():
        return _shore_first(H, g, A_obs, lo_obs, zone, [ob.ident for ob in obstacles], max_speed_mps, backend,
                            res.status, res.solve_us)
    return _least_violation(H, g, A_obs, lo_obs, _OCT, max_speed_mps, backend, res.status, res.solve_us)


def _shore_first(H, g, A_obs, lo_obs, zone, idents, vmax, backend, status, spent_us) -> AvoidanceResult:
    """Least violation, zones before traffic (lexicographic): the zone rows' least violation on their
    own (zero where they can all be met) becomes a hard bound, then the traffic rows get the slack."""
    first = _least_violation(H, g, A_obs[zone], lo_obs[zone], _OCT, vmax, backend, status, spent_us)
    if first.status.startswith("stop"):
        return _least_violation(H, g, A_obs, lo_obs, _OCT, vmax, backend, status, first.solve_us)
    zone_slack = np.maximum(0.0, lo_obs[zone] - A_obs[zone] @ first.vel_ned_mps)
    hard_A = np.vstack([A_obs[zone], _OCT])
    hard_lo = np.concatenate([lo_obs[zone] - zone_slack - 1e-9, np.full(8, -np.inf)])
    hard_hi = np.concatenate([np.full(int(zone.sum()), np.inf), np.full(8, vmax)])
    second = _least_violation(H, g, A_obs[~zone], lo_obs[~zone], np.zeros((0, 2)), vmax, backend, status,
                              first.solve_us, hard=(hard_A, hard_lo, hard_hi))
    if second.status.startswith("stop"):
        return first
    traffic_slack = np.maximum(0.0, lo_obs[~zone] - A_obs[~zone] @ second.vel_ned_mps)
    worst = int(np.argmax(traffic_slack))
    given = [i for i, z in zip(idents, zone) if not z][worst] if traffic_slack[worst] > 1e-6 else None
    return replace(second, active_constraints=len(idents),
                   violation_m=float(max(traffic_slack.max(initial=0.0), zone_slack.max(initial=0.0))),
                   shore_first=given)


def avoid_centralized(desired_vel_ned_mps: np.ndarray, pos_ned_m: np.ndarray, disc_radius_m: np.ndarray,
                      static_obstacles: Sequence[Obstacle], *, h_s: float, margin_m: float,
                      max_speed_mps: float, pair_range_m: float = math.inf,
                      backend: Backend = "daqp") -> AvoidanceResult:
    """Centralized eq. 11 over N vessels: U (N, 2), q (N, 2), R (N,) -> V (N, 2) flattened to (2N,).

    ``static_obstacles`` (non-cooperating: traffic or static) constrain every vessel with their own
    velocity, as in the decentralized form. Pairs farther than ``pair_range_m`` are left out.
    """
    N = pos_ned_m.shape[0]
    rows, lo = [], []
    for i in range(N):
        for j in range(i + 1, N):
            d = pos_ned_m[i] - pos_ned_m[j]
            dist = float(np.hypot(*d))
            if dist - disc_radius_m[i] - disc_radius_m[j] > pair_range_m:
                continue
            nvec = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
            row = np.zeros(2 * N)
            row[2 * i:2 * i + 2] = nvec
            row[2 * j:2 * j + 2] = -nvec
            rows.append(row)
            lo.append(-(dist - disc_radius_m[i] - disc_radius_m[j] - margin_m) / h_s)
        if static_obstacles:
            A_i, lo_i = constraint_rows(pos_ned_m[i], float(disc_radius_m[i]), static_obstacles, h_s, margin_m)
            for a, l in zip(A_i, lo_i):
                row = np.zeros(2 * N)
                row[2 * i:2 * i + 2] = a
                rows.append(row)
                lo.append(l)
    k = len(rows)
    oct_rows = np.zeros((8 * N, 2 * N))
    for i in range(N):
        oct_rows[8 * i:8 * i + 8, 2 * i:2 * i + 2] = _OCT
    A_obs = np.array(rows).reshape(k, 2 * N)
    A = np.vstack([A_obs, oct_rows])
    lo_obs = np.array(lo)
    lo_all = np.concatenate([lo_obs, np.full(8 * N, -np.inf)])
    hi_all = np.concatenate([np.full(k, np.inf), np.full(8 * N, max_speed_mps)])
    H = 2.0 * np.eye(2 * N)
    g = -2.0 * np.asarray(desired_vel_ned_mps, dtype=float).reshape(-1)
    res = solve_qp(H, g, A, lo_all, hi_all, backend=backend)
    if res.ok:
        active = int(np.sum(A_obs @ res.x - lo_obs < 1e-7)) if k else 0
        return AvoidanceResult(res.x, res.status, False, active, res.solve_us)
    return _least_violation(H, g, A_obs, lo_obs, oct_rows, max_speed_mps, backend, res.status, res.solve_us)


def _least_violation(H, g, A_obs, lo_obs, oct_rows, vmax, backend, status, spent_us,
                     hard: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> AvoidanceResult:
    """min ||V - U||^2 + w ||s||^2  s.t.  A V + s >= lo, s >= 0, speed octagon: always feasible.
    ``hard`` (A_h, lo_h, hi_h): more rows lo_h <= A_h V <= hi_h kept without slack (feasible by the caller)."""
    n0, k = H.shape[0], A_obs.shape[0]
    Hs = np.zeros((n0 + k, n0 + k))
    Hs[:n0, :n0] = H
    Hs[n0:, n0:] = 2.0 * _FALLBACK_SLACK_WEIGHT * np.eye(k)
    gs = np.concatenate([g, np.zeros(k)])
    nh = 0 if hard is None else hard[0].shape[0]
    A = np.zeros((2 * k + oct_rows.shape[0] + nh, n0 + k))
    A[:k, :n0] = A_obs
    A[:k, n0:] = np.eye(k)
    A[k:2 * k, n0:] = np.eye(k)
    A[2 * k:2 * k + oct_rows.shape[0], :n0] = oct_rows
    lo = np.concatenate([lo_obs, np.zeros(k), np.full(oct_rows.shape[0], -np.inf)])
    hi = np.concatenate([np.full(2 * k, np.inf), np.full(oct_rows.shape[0], vmax)])
    if hard is not None:
        A[2 * k + oct_rows.shape[0]:, :n0] = hard[0]
        lo, hi = np.concatenate([lo, hard[1]]), np.concatenate([hi, hard[2]])
    res = solve_qp(Hs, gs, A, lo, hi, backend=backend)
    if res.ok:
        return AvoidanceResult(res.x[:n0], f"fallback({status})", True, k, spent_us + res.solve_us,
                               float(res.x[n0:].max(initial=0.0)))
    return AvoidanceResult(np.zeros(n0), f"stop({status},{res.status})", True, k, spent_us + res.solve_us)


# -- velocity obstacles (issue 10) ------------------------------------------------------------
# Eq. 9 keeps only the radial component of the relative velocity: against a contact closing
# faster than our top speed it has no solution although a sideways escape exists. The
# collision cone sees that escape. For contact j (p = q_j - q_i, R = R_i + R_j + m) own velocity
# V collides within the horizon tau if the relative velocity w = V - v_j points into the cone
# of half-angle asin(R / |p|) around p and reaches the disc p / tau of radius R / tau (the
# truncated cone). Its complement is not convex; the QP gets one half-plane of it:
#
#   leg of the chosen side:    n_side . (V - v_j) >= 0               (n_side: outward leg normal)
#   cut-off disc (far in time): n . (V - v_j) >= n . (p + R n) / tau  (n: from p / tau toward w_ref)
#
# linearized at the desired relative velocity w_ref = U' - v_j, as ORCA does (van den Berg et al.
# 2011, full responsibility: traffic may not act). The side is the rules' choice when w_ref is
# inside the cone, else the nearer edge. Side "port": w turned clockwise of p, the contact passes
# left of own track relative to it; for a contact forward of the beam (the only ones the rules
# give a side) that is own port side, what a turn to starboard gives (rules 14, 16, 17(c)).

Side = str  # "port" | "starboard": the side of own hull the contact passes on


@dataclass(frozen=True, slots=True)
class ConeRow:
    """One contact's half-plane a . V >= lo, the side it keeps (None: cut-off or inside) and
    whether own desired velocity was inside the cone (the constraint bites)."""

    ident: str
    a: np.ndarray
    lo: float
    side: Side | None
    threat: bool


def _rot(vec: tuple[float, float], c: float, s: float) -> tuple[float, float]:
    """Turn clockwise (to starboard, NED) by the angle of cosine c, sine s."""
    return c * vec[0] - s * vec[1], s * vec[0] + c * vec[1]


def cone_row(own_pos_ned_m: np.ndarray, own_disc_radius_m: float, ob: Obstacle, desired_vel_ned_mps: np.ndarray,
             *, horizon_s: float, margin_m: float, h_s: float, side: Side | None = None,
             leg: bool = False) -> ConeRow:
    """The half-plane of one contact's truncated collision cone (see above).

    ``side``: the side the rules ask for, used when the desired velocity is inside the cone;
    None: the nearer edge. ``leg``: a leg even where the cut-off disc is nearer (the cut-off's
    half-plane asks to outrun the contact, which a faster one makes infeasible). Inside the
    inflated disc already: eq. 9's radial row (move apart).
    """
    px, py = ob.pos_ned_m[0] - own_pos_ned_m[0], ob.pos_ned_m[1] - own_pos_ned_m[1]
    R = own_disc_radius_m + ob.disc_radius_m + margin_m
    dist = math.hypot(px, py)
    vj = ob.vel_ned_mps
    if dist <= R + 1e-9:
        A, lo = constraint_rows(own_pos_ned_m, own_disc_radius_m, [ob], h_s, margin_m)
        return ConeRow(ob.ident, A[0], float(lo[0]), None, True)
    wx, wy = desired_vel_ned_mps[0] - vj[0], desired_vel_ned_mps[1] - vj[1]
    cx, cy = wx - px / horizon_s, wy - py / horizon_s          # w_ref from the cut-off disc's centre
    dot1 = cx * px + cy * py
    if not leg and dot1 < 0.0 and dot1 * dot1 > R * R * (cx * cx + cy * cy):
        n = math.hypot(cx, cy)
        nx, ny = (cx / n, cy / n) if n > 1e-12 else (-px / dist, -py / dist)
        lo = nx * vj[0] + ny * vj[1] + (nx * (px + R * nx) + ny * (py + R * ny)) / horizon_s
        inside = (cx * cx + cy * cy) < (R / horizon_s) ** 2
        return ConeRow(ob.ident, np.array([nx, ny]), lo, None, inside)
    sin_a, cos_a = R / dist, math.sqrt(dist * dist - R * R) / dist
    ux, uy = px / dist, py / dist
    cross = ux * wy - uy * wx                                   # > 0: w clockwise of p
    along = ux * wx + uy * wy
    inside = along > 0.0 and abs(cross) <= sin_a * math.hypot(wx, wy)
    chosen = side if ((inside or leg) and side is not None) else ("port" if cross >= 0.0 else "starboard")
    if chosen == "port":     # clockwise leg, outward normal turned a further 90 deg clockwise
        dx, dy = _rot((ux, uy), cos_a, sin_a)
        nx, ny = -dy, dx
    else:
        dx, dy = _rot((ux, uy), cos_a, -sin_a)
        nx, ny = dy, -dx
    return ConeRow(ob.ident, np.array([nx, ny]), nx * vj[0] + ny * vj[1], chosen, inside)


def min_separation_within_m(own_pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, ob: Obstacle, radii_m: float,
                            horizon_s: float) -> float:
    """Least disc separation (m) over [0, horizon] at constant velocities (own vel (2,))."""
    rx, ry = ob.pos_ned_m[0] - own_pos_ned_m[0], ob.pos_ned_m[1] - own_pos_ned_m[1]
    vx, vy = ob.vel_ned_mps[0] - vel_ned_mps[0], ob.vel_ned_mps[1] - vel_ned_mps[1]
    vv = vx * vx + vy * vy
    t = 0.0 if vv < 1e-12 else min(horizon_s, max(0.0, -(rx * vx + ry * vy) / vv))
    return math.hypot(rx + vx * t, ry + vy * t) - radii_m


def _separation_within_m(own_pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, ob: Obstacle, radii_m: float,
                         horizon_s: float) -> float:
    """:func:`min_separation_within_m`, but a zone edge is the half-plane it stands for (its obstacle is
    a point on the edge's normal: sailing past that point is not sailing past the shore)."""
    if not is_zone_ident(ob.ident):
        return min_separation_within_m(own_pos_ned_m, vel_ned_mps, ob, radii_m, horizon_s)
    d = np.asarray(own_pos_ned_m, float) - ob.pos_ned_m
    dist = math.hypot(d[0], d[1])
    n = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
    return dist - radii_m + horizon_s * min(0.0, float(n @ vel_ned_mps))


VECTOR_MIN_CONTACTS = 12       # from this many contacts on, avoid_cones screens out redundant ones on arrays
_OCT_VERTEX = 1.0 / math.cos(math.pi / 8.0)   # the speed octagon's vertices lie at v_max times this
_REDUNDANT_SLACK_MPS = 1e-6    # a screened-out row holds with this much to spare everywhere in the octagon


def redundant_cutoffs(desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray, own_disc_radius_m: float,
                      obstacles: Sequence[Obstacle], *, radial: frozenset[str], horizon_s: float, margin_m: float,
                      max_speed_mps: float, stacked=None) -> np.ndarray:
    """Mask (k,) of the contacts :func:`avoid_cones` may leave out: exactly the same answer without them.

    A contact is left out only if its :func:`cone_row` is, for certain, the cut-off half-plane
    n . V >= lo (the branch ``dot1 < 0 and dot1^2 > R^2 |c|^2``, not ``inside``, centres apart) and
    every V of the speed octagon satisfies it with _REDUNDANT_SLACK_MPS to spare:
    min over the octagon of n . V >= -v_max / cos(pi/8) (|n| = 1, the octagon inside the circle
    through its vertices), so ``-v_max / cos(pi/8) >= lo + slack`` suffices. Then (1) the QP's feasible
    set is the same with or without the row, hence the same unique optimum and the same feasibility;
    (2) the row is not active (its slack exceeds the 1e-7 the active count uses, the solver's primal
    tolerance being 1e-9); (3) it has no side and is no threat, so it is never one of the biting
    choices, never in the sides kept, and never among the threats of the max-CPA fallback (which
    falls back to every contact, these included, as before). Physically: at any speed we can reach,
    the range to that contact cannot close to its disc within the horizon. The branch tests are the
    same float operations as cone_row's; the one hypot (centres apart) is screened _TIE_MPS wide.
    ``stacked``: (pos (k, 2), vel (k, 2), disc radius (k,)) of the obstacles if the caller has them.
    """
    if stacked is None:
        stacked = (np.array([ob.pos_ned_m for ob in obstacles], dtype=float),
                   np.array([ob.vel_ned_mps for ob in obstacles], dtype=float),
                   np.array([ob.disc_radius_m for ob in obstacles], dtype=float))
    P, Vj, Rj = stacked
    far = _redundant_cutoff_kernel(P, Vj, Rj, float(own_disc_radius_m), float(own_pos_ned_m[0]),
                                   float(own_pos_ned_m[1]), float(desired_vel_ned_mps[0]),
                                   float(desired_vel_ned_mps[1]), float(horizon_s), float(margin_m),
                                   float(max_speed_mps))
    if radial:
        far &= np.array([ob.ident not in radial for ob in obstacles])
    return far


_TIE_MPS = 1e-9


@numba.njit(cache=True)
def _redundant_cutoff_kernel(P, Vj, Rj, own_R, own_n, own_e, Un, Ue, horizon_s, margin_m,
                             max_speed_mps):  # pragma: no cover (compiled)
    """The screen of :func:`redundant_cutoffs`, contact by contact (cone_row's operations in its order)."""
    k = P.shape[0]
    far = np.zeros(k, dtype=np.bool_)
    floor = -max_speed_mps * _OCT_VERTEX * (1.0 + 1e-12)
    for i in range(k):
        R = own_R + Rj[i] + margin_m
        px, py = P[i, 0] - own_n, P[i, 1] - own_e
        dist = math.hypot(px, py)
        if not dist > R + 1e-9 + _TIE_MPS * max(1.0, dist):
            continue
        wx, wy = Un - Vj[i, 0], Ue - Vj[i, 1]
        cx, cy = wx - px / horizon_s, wy - py / horizon_s
        dot1 = cx * px + cy * py
        cc = cx * cx + cy * cy
        if not (dot1 < 0.0 and dot1 * dot1 > R * R * cc):
            continue
        if not cc >= (R / horizon_s) ** 2 * (1.0 + 1e-12) + 1e-300:   # not inside (and |c| > 1e-12)
            continue
        n = math.sqrt(cc)
        nx, ny = cx / n, cy / n
        lo = nx * Vj[i, 0] + ny * Vj[i, 1] + (nx * (px + R * nx) + ny * (py + R * ny)) / horizon_s
        far[i] = floor >= lo + _REDUNDANT_SLACK_MPS
    return far


MAX_SIDE_CHOICES = 3            # 3^3 QPs of two variables at most
DEFAULT_DEPARTURE_COST = 0.01   # (m/s)^2: hysteresis of a latched edge (0.1 m/s of |V - U'|)
RULE_DEPARTURE_COST = 0.04      # (m/s)^2: leaving the rules' side (0.2 m/s of |V - U'|)
_ESCAPE_DIRECTIONS = 48
_ESCAPE_SPEEDS = (1.0, 0.66, 0.33)


_ESCAPE_COS = np.array([math.cos(2.0 * math.pi * k / _ESCAPE_DIRECTIONS) for k in range(_ESCAPE_DIRECTIONS)])
_ESCAPE_SIN = np.array([math.sin(2.0 * math.pi * k / _ESCAPE_DIRECTIONS) for k in range(_ESCAPE_DIRECTIONS)])


def _escape_candidates(desired_vel_ned_mps: np.ndarray, max_speed_mps: float) -> np.ndarray:
    """(2 + 48 * 3, 2) velocities max_cpa_velocity weighs: stop, the desired one, then 48 headings at 3 speeds."""
    f = np.array([s * max_speed_mps for s in _ESCAPE_SPEEDS])
    ring = np.stack([np.outer(_ESCAPE_COS, f), np.outer(_ESCAPE_SIN, f)], axis=-1).reshape(-1, 2)
    return np.vstack([np.zeros((1, 2)), np.asarray(desired_vel_ned_mps, float)[None, :], ring])


def separations_within_m(own_pos_ned_m: np.ndarray, vels_ned_mps: np.ndarray, obstacles: Sequence[Obstacle],
                         own_disc_radius_m: float, horizon_s: float,
                         from_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_separation_within_m` for C own velocities (C, 2) and k obstacles at once: (C, k) m, and
    the mask (k,) of zone edges. Same operations as the scalar functions, in their order (numpy arrays
    instead of a Python loop: the max-CPA fallback weighs 146 velocities against every contact).
    ``from_s``: the least over [from_s, horizon] only (a ship's; a zone edge's least is at the horizon)."""
    k = len(obstacles)
    V = np.asarray(vels_ned_mps, float)
    zone = np.array([is_zone_ident(ob.ident) for ob in obstacles], dtype=bool)
    out = np.empty((V.shape[0], k))
    if not k:
        return out, zone
    P = np.array([ob.pos_ned_m for ob in obstacles], dtype=float)
    radii = own_disc_radius_m + np.array([ob.disc_radius_m for ob in obstacles], dtype=float)
    own = np.asarray(own_pos_ned_m, float)
    ships = ~zone
    if ships.any():
        Vj = np.array([ob.vel_ned_mps for ob, z in zip(obstacles, zone) if not z], dtype=float)
        rx, ry = P[ships, 0] - own[0], P[ships, 1] - own[1]
        vx, vy = Vj[:, 0][None, :] - V[:, 0][:, None], Vj[:, 1][None, :] - V[:, 1][:, None]
        vv = vx * vx + vy * vy
        moving = ~(vv < 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(moving, np.minimum(horizon_s, np.maximum(from_s, -(rx * vx + ry * vy) / np.where(moving, vv, 1.0))),
                         from_s)
        out[:, ships] = np.hypot(rx + vx * t, ry + vy * t) - radii[ships]
    if zone.any():
        d = own[None, :] - P[zone]
        dist = np.hypot(d[:, 0], d[:, 1])
        n = np.where((dist > 1e-9)[:, None], d / np.where(dist > 1e-9, dist, 1.0)[:, None], np.array([1.0, 0.0]))
        out[:, zone] = dist - radii[zone] + horizon_s * np.minimum(
            0.0, V[:, 0][:, None] * n[:, 0][None, :] + V[:, 1][:, None] * n[:, 1][None, :])
    return out, zone


def max_cpa_velocity(desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray, own_disc_radius_m: float,
                     obstacles: Sequence[Obstacle], *, max_speed_mps: float, horizon_s: float,
                     apart_later: bool = False, leximin: int = 0) -> tuple[np.ndarray, float]:
    """When no velocity keeps every disc apart: the velocity (2,) within the speed limit whose
    least disc separation over the horizon (worst contact) is largest, and that separation (m).
    Shore first: a velocity that keeps clear of every zone edge (companion.zones) beats one that
    does not, whatever the traffic; among those the least zone overlap wins, then the worst contact.
    Ties (within 1 cm) go to the velocity nearest the desired one; with ``apart_later`` ([guidance]
    max_cpa_apart_later, default off) and the largest separation an overlap, first to the velocity that is apart
    again over the horizon's second half (its least separation there, up to 0). The tie is the rule when the least
    separation is now (the discs already overlap, or the tracked disc came up around us):
    every velocity that does not close further scores it, and the nearest U' among them may open the range
    at a few cm/s while the contact's truth closes (fast-8-01415, 01505; Rule 2(b): the action that best aids
    to avoid collision opens the range). Cost: one (146, k) array pass (:func:`separations_within_m`; two with
    ``apart_later``), not 146 k Python calls (~45 ms at 30 contacts)."""
    U = np.asarray(desired_vel_ned_mps, float)
    cands = _escape_candidates(U, max_speed_mps)
    seps, zone = separations_within_m(own_pos_ned_m, cands, obstacles, own_disc_radius_m, horizon_s)
    sep_min = seps.min(axis=1, initial=math.inf)
    sep_c = sep_min.tolist()
    # only when every velocity overlaps: elsewhere the nearest U' of the ties is the answer, as before
    if apart_later and round(float(sep_min.max(initial=-math.inf)), 2) < 0.0:
        later, _ = separations_within_m(own_pos_ned_m, cands, obstacles, own_disc_radius_m, horizon_s,
                                        from_s=0.5 * horizon_s)
        later_c = np.minimum(later.min(axis=1, initial=math.inf), 0.0).tolist()
    else:
        later_c = [0.0] * len(cands)
    shore_c = np.minimum(seps[:, zone], 0.0).min(axis=1, initial=0.0).tolist()
    dist_c = np.hypot(cands[:, 0] - U[0], cands[:, 1] - U[1]).tolist()
    if leximin and seps.shape[1] > 1:
        # ties in the worst separation go to the next worst, up to ``leximin`` contacts (lexicographic max-min)
        rest_c = np.round(np.sort(seps, axis=1)[:, 1:1 + leximin], 2).tolist()
    else:
        rest_c = [()] * len(cands)
    best, best_key, best_sep = 0, None, -math.inf
    for c, (sep, lat, shore, dist, rest) in enumerate(zip(sep_c, later_c, shore_c, dist_c, rest_c)):
        key = (round(shore, 2), round(sep, 2), round(lat, 2), *rest, -dist)
        if best_key is None or key > best_key:
            best, best_key, best_sep = c, key, sep
    return cands[best].copy(), best_sep


def nominal_discs(obstacles: Sequence[Obstacle], sigma_factor: float) -> list[Obstacle]:
    """Each track's own disc, R_j = disc_radius_m - k pos_sigma_m at its mean position, without the uncertainty
    margin k sigma the tracker adds (companion.tracking; the pilot's growth over h_s, where the disc was grown,
    stays); an obstacle without one (truth, zones) as it is.

    Why the max-CPA fallback weighs these: the margin is a probability bound (86 % at k = 2) that grows with a
    track's age (q t^3 / 3). Where no velocity keeps every enlarged disc clear, ranking velocities by their worst
    enlarged separation put a track unheard for 34 s (R + 16 m around a mean 3-9 m off) above a fresh contact at its
    true range, and ran from the one into the other (fast-13-07156). Against one contact the ranking is the same
    (a constant shift); between contacts the mean positions are the best estimate of which is nearer."""
    return [Obstacle(ob.ident, ob.pos_ned_m, ob.vel_ned_mps, ob.disc_radius_m - sigma_factor * ob.pos_sigma_m,
                     ob.hull_radius_m) if ob.pos_sigma_m > 0.0 else ob for ob in obstacles]


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class ConeAvoidance:
    """The velocity-obstacle answer: the QP result, each contact's kept side, the contacts for
    which the rules' side was given up (Rule 2(b)), and those no velocity keeps clear of."""

    result: AvoidanceResult
    sides: dict[str, Side]
    departed: tuple[str, ...]
    unavoidable: tuple[str, ...]


MAX_CPA_LEXIMIN = 3   # with max_cpa_weighs_all: ties in the worst separation go to the next worst, to this many
COMPILED_CONES = True    # avoid_cones with the planar backend: the compiled twin of its loop (cone_kernel)
_SIDE_NAMES: tuple[Side, Side] = ("port", "starboard")
_SIDE_CODES = {None: cone_kernel.NO_SIDE, "port": cone_kernel.PORT, "starboard": cone_kernel.STARBOARD}


def _avoid_cones_compiled(U, own_pos_ned_m, own_disc_radius_m, obstacles, sides, radial, departure_cost,
                          horizon_s, h_s, margin_m, max_speed_mps, stacked) -> ConeAvoidance | None:
    """avoid_cones' answer from companion.guidance.cone_kernel when it is optimal; None: run the Python loop
    (no velocity left, or a decision within rounding of its threshold)."""
    k = len(obstacles)
    if stacked is None:
        stacked = (np.array([ob.pos_ned_m for ob in obstacles], dtype=float).reshape(-1, 2),
                   np.array([ob.vel_ned_mps for ob in obstacles], dtype=float).reshape(-1, 2),
                   np.array([ob.disc_radius_m for ob in obstacles], dtype=float))
    codes, get_side = _SIDE_CODES, sides.get
    idents = [ob.ident for ob in obstacles]
    asked_sides = [get_side(i) for i in idents]
    asked = np.array([codes[sd] for sd in asked_sides], dtype=np.int64)
    is_radial = np.array([i in radial for i in idents], dtype=np.bool_) if radial else np.zeros(k, np.bool_)
    get_cost, default = departure_cost.get, DEFAULT_DEPARTURE_COST
    cost = np.array([get_cost(i, default) for i in idents], dtype=float)
    x = np.empty(2)
    side_out, changed, threat = np.empty(k, np.int64), np.empty(k, np.bool_), np.empty(k, np.bool_)
    (own_n, own_e), (Un, Ue) = np.asarray(own_pos_ned_m, float).tolist(), U.tolist()   # plain floats, same values
    t0 = time.perf_counter()
    status, active = cone_kernel.cone_qp(
        stacked[0], stacked[1], stacked[2], is_radial, asked, cost, own_n, own_e, float(own_disc_radius_m), Un, Ue,
        float(horizon_s), float(h_s), float(margin_m), float(max_speed_mps), MAX_SIDE_CHOICES, _OCT, x, side_out,
        changed, threat)
    us = (time.perf_counter() - t0) * 1e6
    if status != 0:
        return None
    names = _SIDE_NAMES
    sides_kept, departed = {}, []
    # plain ints and bools (tolist): no numpy scalar per contact
    for ident, sd, c, ch in zip(idents, asked_sides, side_out.tolist(), changed.tolist()):
        if c >= 0:
            sides_kept[ident] = names[c]
        if ch and sd is not None and names[c] != sd:
            departed.append(ident)
    return ConeAvoidance(AvoidanceResult(x, "optimal", False, active, us), sides_kept, tuple(departed), ())


class _Grown:
    """Every obstacle as avoid_cones' ``grow`` gives it, built when the max-CPA fallback asks (zones and other
    obstacles that do not grow are passed through by ``grow`` itself, the same objects)."""

    def __init__(self, obstacles: Sequence[Obstacle], grow: Callable[[Obstacle, int], Obstacle]):
        self.obstacles, self.grow = obstacles, grow

    def all(self) -> list[Obstacle]:
        return [self.grow(ob, i) for i, ob in enumerate(self.obstacles)]


def avoid_cones(desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray, own_disc_radius_m: float,
                obstacles: Sequence[Obstacle], *, sides: dict[str, Side | None], radial: frozenset[str] = frozenset(),
                departure_cost: dict[str, float] | None = None, horizon_s: float, h_s: float, margin_m: float,
                max_speed_mps: float,
                backend: Backend = "daqp", stacked=None,
                grow: Callable[[Obstacle, int], Obstacle] | None = None,
                max_cpa_apart_later: bool = False, fallback_sigma_factor: float | None = None,
                max_cpa_weighs_all: bool = False) -> ConeAvoidance:
    """min ||V - U'||^2 subject to one cone half-plane per contact and the speed octagon.

    ``sides``: the side asked for per contact (None or missing: the nearer edge); ``radial``:
    contacts that get eq. 9's row instead (a stand-on vessel keeps course and speed);
    ``departure_cost`` ((m/s)^2 per contact, default DEFAULT_DEPARTURE_COST): what taking the other
    edge of a biting contact adds to ||V - U'||^2. If no choice of edges leaves a velocity, the velocity of the largest worst-case separation (max_cpa_velocity) answers,
    ``fallback`` set, and ``unavoidable`` names the contacts it cannot keep clear of.
    ``grow`` (obstacle, its index) -> the obstacle as the QP is to see it (the pilot's grown discs, whose radii
    ``stacked`` then holds): the same answer as for the list of grown obstacles, each built only where it is
    read (not for the redundant contacts below, unless the max-CPA fallback takes every contact).
    ``fallback_sigma_factor`` k ([guidance] relax_uncertainty_margin): the max-CPA fallback weighs each track's own
    disc, R_j = disc_radius_m - k pos_sigma_m at its mean position (:func:`nominal_discs`), not the disc enlarged
    by its uncertainty; None: the enlarged discs, as the QP sees them. ``max_cpa_weighs_all`` ([guidance]
    max_cpa_weighs_all): the fallback weighs every contact, not only those whose cone bites U', and a tie in the
    worst separation goes to the next worst (up to MAX_CPA_LEXIMIN contacts) before the nearest U'.
    """
    U = np.asarray(desired_vel_ned_mps, float)
    departure_cost = departure_cost or {}
    if grow is not None and stacked is None:
        raise ValueError("grow needs the stacked arrays of the grown obstacles")
    everyone = obstacles
    kept = None      # indices of the contacts left in (None: all)
    if len(obstacles) >= VECTOR_MIN_CONTACTS:
        far = redundant_cutoffs(U, own_pos_ned_m, own_disc_radius_m, obstacles, radial=radial, horizon_s=horizon_s,
                                margin_m=margin_m, max_speed_mps=max_speed_mps, stacked=stacked)
        if far.any():
            kept = np.flatnonzero(~far).tolist()
            obstacles = [obstacles[i] for i in kept]
    if backend == "planar" and COMPILED_CONES:
        # the compiled loop reads the contacts' idents and the stacked arrays only: the grown obstacles (same
        # idents; the stacked radii are theirs) are built below, where it hands back
        if stacked is not None and kept is not None:
            stacked = (stacked[0][kept], stacked[1][kept], stacked[2][kept])   # the rows of the kept, as restacked
        elif kept is not None:
            stacked = None
        fast = _avoid_cones_compiled(U, own_pos_ned_m, own_disc_radius_m, obstacles, sides, radial, departure_cost,
                                     horizon_s, h_s, margin_m, max_speed_mps, stacked)
        if fast is not None:
            return fast
    if grow is not None:
        obstacles = [grow(ob, i) for ob, i in zip(obstacles, range(len(obstacles)) if kept is None else kept)]
        everyone = obstacles if kept is None else _Grown(everyone, grow)
    rows: list[ConeRow] = []
    for ob in obstacles:
        if ob.ident in radial:
            A, lo = constraint_rows(own_pos_ned_m, own_disc_radius_m, [ob], h_s, margin_m)
            rows.append(ConeRow(ob.ident, A[0], float(lo[0]), None, False))
        else:
            rows.append(cone_row(own_pos_ned_m, own_disc_radius_m, ob, U, horizon_s=horizon_s, margin_m=margin_m,
                                 h_s=h_s, side=sides.get(ob.ident)))
    spent = 0.0
    k = len(rows)
    # A, lo, hi built once; each choice of edges below overwrites only its biting rows
    A_base, lo_base, hi_base = np.empty((k + 8, 2)), np.empty(k + 8), np.empty(k + 8)
    for i, r in enumerate(rows):
        A_base[i] = r.a
        lo_base[i] = r.lo
    A_base[k:], lo_base[k:] = _OCT, -np.inf
    hi_base[:k], hi_base[k:] = np.inf, max_speed_mps
    g = -2.0 * U

    def solve(changed: dict[int, ConeRow]):
        nonlocal spent
        A, lo = A_base, lo_base
        if changed:
            A, lo = A_base.copy(), lo_base.copy()
            for i, r in changed.items():
                A[i] = r.a
                lo[i] = r.lo
        res = solve_qp(_H.copy(), g, A, lo, hi_base, backend=backend)
        spent += res.solve_us
        return res, A, lo

    def active_rows(res, A, lo) -> int:
        return int(np.count_nonzero(A[:k] @ res.x - lo[:k] < 1e-7)) if (res.ok and k) else 0

    # Every contact that bites (at most MAX_SIDE_CHOICES, in list order) offers its other half-
    # planes too: the other leg, or both legs where the cut-off disc was nearer. The least cost
    # wins; a leg other than the one asked for costs ``departure_cost`` more (so the rules' side
    # is kept unless it is much worse: Rule 2(b) departs from it only then).
    biting = [i for i, r in enumerate(rows) if r.threat and obstacles[i].ident not in radial][:MAX_SIDE_CHOICES]
    options = []
    for i in biting:
        ob, r = obstacles[i], rows[i]
        asked = sides.get(ob.ident)
        # (a leg asked for keeps that side: cone_row(leg=True, side=sd).side is sd, so r's own side is skipped)
        legs = [cone_row(own_pos_ned_m, own_disc_radius_m, ob, U, horizon_s=horizon_s, margin_m=margin_m,
                         h_s=h_s, side=sd, leg=True) for sd in ("port", "starboard") if sd != r.side]
        opts = [(r, 0.0)] + [(lg, departure_cost.get(ob.ident, DEFAULT_DEPARTURE_COST)
                              if (asked is not None and lg.side != asked) or (asked is None and r.side is not None)
                              else 0.0)
                             for lg in legs if lg.side is not None and lg.side != r.side]
        options.append(opts)
    # A choice is skipped (not solved) only where it provably cannot win: its cost is cost0 + ||V - U'||^2,
    # and ||V - U'||^2 is at least the squared distance from U' to each of its half-planes (V lies in all
    # of them, to the solver's primal tolerance 1e-9: the distance is taken 1e-8 short of the plane).
    def row_floor2(r: ConeRow) -> float:
        v = r.lo - (r.a[0] * U[0] + r.a[1] * U[1]) - 1e-8
        return v * v / (r.a[0] * r.a[0] + r.a[1] * r.a[1]) if v > 0.0 else 0.0

    rest_floor2 = 0.0
    if any(len(o) > 1 for o in options):
        if k > 16:
            viol = lo_base[:k] - A_base[:k] @ U - 1e-8
            floor2 = np.where(viol > 0.0, viol * viol / np.einsum("ij,ij->i", A_base[:k], A_base[:k]), 0.0)
            floor2[biting] = 0.0
            rest_floor2 = float(floor2.max(initial=0.0))
        else:
            rest_floor2 = max((row_floor2(r) for i, r in enumerate(rows) if i not in biting), default=0.0)

    best = None
    for combo in itertools.product(*options):
        cost0 = 0.0
        for _row, c in combo:
            cost0 += c
        if best is not None and (cost0 >= best[0] - 1e-12 or cost0 + max(
                rest_floor2, max(row_floor2(row) for row, _c in combo)) >= best[0] - 1e-12):
            continue
        changed = {i: row for i, (row, _c) in zip(biting, combo) if row is not rows[i]}
        res_t, A_t, lo_t = solve(changed)
        if not res_t.ok:
            continue
        dn, de = res_t.x[0] - U[0], res_t.x[1] - U[1]
        cost = float(dn * dn + de * de) + cost0
        if best is None or cost < best[0] - 1e-12:
            best = (cost, res_t, A_t, lo_t, changed)
    departed: tuple[str, ...] = ()
    if best is not None:
        _, res, A_t, lo_t, changed = best
        active = active_rows(res, A_t, lo_t)
        t_rows = list(rows)
        for i, row in changed.items():
            t_rows[i] = row
        departed = tuple(a.ident for a, b in zip(rows, t_rows)
                         if a is not b and sides.get(a.ident) is not None and b.side != sides.get(a.ident))
        rows = t_rows
    else:
        res, A_t, lo_t = solve({})
        active = active_rows(res, A_t, lo_t)
    sides_kept = {r.ident: r.side for r in rows if r.side is not None}
    if res.ok:
        return ConeAvoidance(AvoidanceResult(res.x, res.status, False, active, spent), sides_kept, departed, ())
    threats = [ob for ob, r in zip(obstacles, rows) if r.threat or ob.ident in radial]
    if isinstance(everyone, _Grown):
        everyone = everyone.all()
    considered = list(everyone) if max_cpa_weighs_all else (threats or list(everyone))
    # the shore counts whether its cone bites or not: the escape must not run aground
    considered = considered + [ob for ob in everyone if is_zone_ident(ob.ident) and ob not in considered]
    if fallback_sigma_factor is not None:
        considered = nominal_discs(considered, fallback_sigma_factor)
    V, sep = max_cpa_velocity(U, own_pos_ned_m, own_disc_radius_m, considered,
                              max_speed_mps=max_speed_mps, horizon_s=horizon_s, apart_later=max_cpa_apart_later,
                              leximin=MAX_CPA_LEXIMIN if max_cpa_weighs_all else 0)
    worst = [ob.ident for ob in considered
             if _separation_within_m(own_pos_ned_m, V, ob, own_disc_radius_m + ob.disc_radius_m, horizon_s) < 0.0]
    shore = any(is_zone_ident(ob.ident) for ob in considered)
    given = next((i for i in worst if not is_zone_ident(i)), None) if shore else None
    return ConeAvoidance(AvoidanceResult(V, f"max_cpa({res.status})", True, len(everyone), spent, max(0.0, -sep),
                                         shore_first=given),
                         sides_kept, departed, tuple(worst))
