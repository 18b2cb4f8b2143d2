"""Emergency QP avoidance (paper eq. 8-11): the velocity closest to the desired one that keeps
every disc separation non-negative to first order over the horizon h.

Decentralized (one QP per vessel, V_i in R^2; obstacle j moves at its own velocity v_j):

    min ||V_i - U_i||^2   s.t.   Delta_ij - m + h n_ij . (V_i - v_j) >= 0   for every j,
                                 |V_i| <= v_max (octagon)

where n_ij = (q_i - q_j) / ||q_i - q_j|| = grad_{q_i} Delta_ij and m is a margin in metres.
Centralized (eq. 11 over all N vessels, 2N variables): the pair constraint involves both
V_i and V_j. An infeasible QP never raises: a least-violation slack QP answers instead, and the
result says so (``fallback``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.obstacle import Obstacle
from companion.qp import Backend, solve_qp

# Unit normals of the speed-limit octagon; its inscribed circle has radius v_max.
_OCT = np.array([[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])
_FALLBACK_SLACK_WEIGHT = 1.0e4


@dataclass(frozen=True, slots=True, eq=False)
class AvoidanceResult:
    """V (2,) in NED m/s, the QP status, whether the slack fallback answered, and timing."""

    vel_ned_mps: np.ndarray
    status: str
    fallback: bool
    active_constraints: int
    solve_us: float
    violation_m: float = 0.0   # fallback only: the largest slack used (m of first-order separation)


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
    A = np.vstack([A_obs, _OCT])
    lo = np.concatenate([lo_obs, np.full(8, -np.inf)])
    hi = np.concatenate([np.full(len(obstacles), np.inf), np.full(8, max_speed_mps)])
    H = 2.0 * np.eye(2)
    g = -2.0 * np.asarray(desired_vel_ned_mps, dtype=float)
    res = solve_qp(H, g, A, lo, hi, backend=backend)
    if res.ok:
        active = int(np.sum(A_obs @ res.x - lo_obs < 1e-7)) if len(obstacles) else 0
        return AvoidanceResult(res.x, res.status, False, active, res.solve_us)
    return _least_violation(H, g, A_obs, lo_obs, _OCT, max_speed_mps, backend, res.status, res.solve_us)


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


def _least_violation(H, g, A_obs, lo_obs, oct_rows, vmax, backend, status, spent_us) -> AvoidanceResult:
    """min ||V - U||^2 + w ||s||^2  s.t.  A V + s >= lo, s >= 0, speed octagon: always feasible."""
    n0, k = H.shape[0], A_obs.shape[0]
    Hs = np.zeros((n0 + k, n0 + k))
    Hs[:n0, :n0] = H
    Hs[n0:, n0:] = 2.0 * _FALLBACK_SLACK_WEIGHT * np.eye(k)
    gs = np.concatenate([g, np.zeros(k)])
    A = np.zeros((2 * k + oct_rows.shape[0], n0 + k))
    A[:k, :n0] = A_obs
    A[:k, n0:] = np.eye(k)
    A[k:2 * k, n0:] = np.eye(k)
    A[2 * k:, :n0] = oct_rows
    lo = np.concatenate([lo_obs, np.zeros(k), np.full(oct_rows.shape[0], -np.inf)])
    hi = np.concatenate([np.full(2 * k, np.inf), np.full(oct_rows.shape[0], vmax)])
    res = solve_qp(Hs, gs, A, lo, hi, backend=backend)
    if res.ok:
        return AvoidanceResult(res.x[:n0], f"fallback({status})", True, k, spent_us + res.solve_us,
                               float(res.x[n0:].max(initial=0.0)))
    return AvoidanceResult(np.zeros(n0), f"stop({status},{res.status})", True, k, spent_us + res.solve_us)
