"""One vessel's whole decision chain as a single pure step function (Algorithm 1, steps 2.1-2.9).

    (own state, obstacles, goal, time, memory) -> (mode, U, V, via-point, tau, thruster commands)

Both drivers call :func:`pilot_step`: the in-process runner (tools/run_scenario.py) and the
MAVLink node (companion/node/). Nothing here knows where its inputs came from.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numba
import numpy as np

from companion.control.allocation import AllocationResult, Allocator
from companion.control.feedback_linearization import via_point
from companion.control.pd_allocation import pd_allocate, pd_allocate_via
from companion.guidance import avoidance as cone_avoidance
from companion.guidance import colregs
from companion.guidance import cone_kernel
from companion.guidance import escape as escape_lookahead
from companion.guidance.avoidance import RULE_DEPARTURE_COST, AvoidanceResult, Side, avoid, avoid_cones
from companion.guidance.risk import HullEnvelope, hull_envelope, time_to_contact_s
from companion.geometry import body_to_ned
from companion.guidance.supervisor import Mode, desired_velocity, select_mode
from companion.obstacle import Obstacle, disc_separation_m
from companion.zones import is_zone_ident
from companion.settings import CompanionSettings
from companion.vessel import VesselConfig, VesselModel
from companion.records import fast_init, fast_new
from companion import exact_hypot
from companion.exact_hypot import hypot


@dataclass(frozen=True, eq=False)
class PilotParams:
    """Everything constant for one vessel: settings, hull, its disc."""

    settings: CompanionSettings
    vessel: VesselConfig
    model: VesselModel
    disc_radius_m: float
    hull_radius_m: float
    cruise_speed_mps: float
    envelope: HullEnvelope
    allocator: Allocator = field(repr=False)

    @property
    def route_clearance_m(self) -> float:
        """How far a route around zones keeps the vessel's centre from them: R + the COLREGs margin."""
        return self.disc_radius_m + self.settings.guidance.margin_colregs_m

    @property
    def waypoint_switch_radius_m(self) -> float:
        """A route corner counts as reached this close: beyond the slowdown distance of U, so the
        vessel never slows for a corner (and never reports "arrived" at one)."""
        return max(self.disc_radius_m, self.cruise_speed_mps * self.settings.guidance.slowdown_time_s)

    @functools.cached_property
    def band_time_s(self) -> float:
        """Edge of the time band (trigger "risk"): hull escape time + risk_lead_s (asked 3-4 times a step: kept)."""
        return self.envelope.escape_time_s + self.settings.guidance.risk_lead_s

    @functools.cached_property
    def via_leads_s(self) -> tuple[float, float]:
        """(near, free): the via point's lead, control.lead_s at omega_near_radps and at omega_free_radps (asked
        every step: kept)."""
        c = self.settings.control
        return c.lead_s(c.omega_near_radps), c.lead_s(c.omega_free_radps)

    @classmethod
    def build(cls, settings: CompanionSettings, vessel: VesselConfig, *, disc_radius_m: float,
              hull_radius_m: float, cruise_speed_mps: float | None = None) -> "PilotParams":
        cruise = settings.guidance.cruise_speed_mps if cruise_speed_mps is None else cruise_speed_mps
        env = hull_envelope(vessel.hydrodynamics, settings.control, settings.guidance.max_speed_mps)
        return cls(settings, vessel, VesselModel.from_config(vessel), disc_radius_m, hull_radius_m,
                   min(cruise, settings.guidance.max_speed_mps), env, Allocator(vessel.actuator, vessel.allocation))


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class PilotMemory:
    """What the pilot carries from one step to the next."""

    mode: Mode = "free"
    azimuth_rad: np.ndarray | None = None
    colregs: colregs.ColregsMemory = field(default_factory=colregs.ColregsMemory)
    sides: Mapping[str, Side] = field(default_factory=dict)      # cone side latched per contact
    announced: frozenset[str] = frozenset()                      # contacts already reported unavoidable
    escape_vel: np.ndarray | None = None                         # look-ahead escape held (2,), None: not escaping
    escape_fast: frozenset[str] = frozenset()                    # contacts the look-ahead counts as faster than us
    allocation: AllocationResult | None = None                   # the last step's: its multiplier starts the next


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class PilotOutput:
    """One step's decision and diagnostics (NED unless stated; body frame for tau)."""

    t_s: float
    mode: Mode
    nearest_id: str | None
    nearest_separation_m: float
    desired_vel_ned_mps: np.ndarray      # U (2,), after the rule layer's bias
    target_vel_ned_mps: np.ndarray       # U (2,) before the rule layer
    chosen_vel_ned_mps: np.ndarray       # V (2,)
    eta_ref: np.ndarray                  # via-point (3,)
    omega_radps: float
    tau_body: np.ndarray                 # saturated generalized force (3,)
    tau_unsat_body: np.ndarray           # before saturation (3,)
    allocation: AllocationResult
    avoidance: AvoidanceResult | None    # None in free navigation
    roles: Mapping[str, str]
    rules: Mapping[str, str] = field(default_factory=dict)   # contact -> the rule that drove the choice
    unavoidable: tuple[str, ...] = ()    # contacts no velocity within our top speed keeps clear of
    messages: tuple[str, ...] = ()       # STATUSTEXT-ready, new this step
    time_to_contact_s: float = math.inf  # least over the contacts (own present or desired velocity)


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class VelocityPlan:
    """Steps 2.2-2.6 of Algorithm 1 for one vessel: the mode and what the QP needs."""

    mode: Mode
    nearest_id: str | None
    nearest_separation_m: float
    target_vel_ned_mps: np.ndarray       # U (2,) toward the target, capped
    desired_vel_ned_mps: np.ndarray      # U' (2,) after the rule layer
    roles: Mapping[str, str]
    colregs_memory: colregs.ColregsMemory
    obstacles: Sequence[Obstacle]        # those within sensing range
    margin_m: float                      # separation the QP keeps in this band
    time_to_contact_s: float = math.inf  # least over the contacts (trigger "risk" only)
    stacked: tuple | None = None         # (pos (k, 2), vel (k, 2), disc radius (k,)) of obstacles, when many
    faster: tuple | None = None          # per obstacle: faster than our top speed (latched), when asked
    bearings: list | None = None         # per obstacle: colregs.relative_bearing_rad from own heading, when fused


# the three records built every step, built as their classes build them at a third of the cost (records.fast_new)
_new_memory, _new_output, _new_plan = fast_new(PilotMemory), fast_new(PilotOutput), fast_new(VelocityPlan)


def stack_obstacles(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos_ned_m (k, 2), vel_ned_mps (k, 2), disc_radius_m (k,)) of the obstacles, for the array screens."""
    k = len(obstacles)
    if k < VECTOR_MIN_CONTACTS:     # a few: row by row into preallocated arrays (half the time of the lists)
        P, V, R = np.empty((k, 2)), np.empty((k, 2)), np.empty(k)
        for i, ob in enumerate(obstacles):
            P[i], V[i], R[i] = ob.pos_ned_m, ob.vel_ned_mps, ob.disc_radius_m
        return P, V, R
    return (np.array([ob.pos_ned_m for ob in obstacles], dtype=float).reshape(-1, 2),
            np.array([ob.vel_ned_mps for ob in obstacles], dtype=float).reshape(-1, 2),
            np.array([ob.disc_radius_m for ob in obstacles], dtype=float))


def plan_velocity(params: PilotParams, memory: PilotMemory, eta: np.ndarray, vel_ned_mps: np.ndarray,
                  obstacles: Sequence[Obstacle], goal_ned_m: np.ndarray, t_s: float) -> VelocityPlan:
    """Mode (with hysteresis), U, the rule layer's U' and the obstacles in range."""
    g = params.settings.guidance
    pos = eta[:2]
    heading = float(eta[2])
    many = len(obstacles) >= SCREEN_MIN_CONTACTS
    stacked = screened = bearings = None
    risk = g.trigger == "risk"
    vo = g.method == "velocity_obstacle"
    if obstacles and FUSED_PLAN:
        in_range, nid, d, stacked, dist_target, U, ttc, slower, screened, bearings = _plan_screen_fused(
            params, pos, vel_ned_mps, obstacles, goal_ned_m, vo, heading)
    elif many:
        in_range, nid, d, stacked = _in_range_many(params, pos, obstacles)
    else:
        in_range, nid, d = [], None, math.inf
        pn, pe, own_R, rng, hypot = pos[0], pos[1], params.disc_radius_m, g.sensing_range_m, math.hypot
        for ob in obstacles:  # one pass: range filter and nearest, each separation computed once
            q = ob.pos_ned_m   # disc_separation_m's operations, inline (a call per contact cost ~0.2 us)
            sep = hypot(pn - q[0], pe - q[1]) - (own_R + ob.disc_radius_m)
            if sep <= rng:
                in_range.append(ob)
                if sep < d:
                    nid, d = ob.ident, sep
        if in_range:   # for the compiled time to contact and cone QP (cheaper than their scalar loops from 2 on)
            stacked = stack_obstacles(in_range)
    if screened is None:
        dist_target = math.hypot(goal_ned_m[0] - pos[0], goal_ned_m[1] - pos[1])
        U = desired_velocity(pos, goal_ned_m, params.cruise_speed_mps, g.slowdown_time_s)
    ttc_band = math.inf     # what the time band compares (a contact faster than us: scaled, below)
    faster = None          # per contact in range: _faster_mask (asked again by the look-ahead)
    if not (risk and in_range):
        ttc = math.inf
    else:   # min over in_range of time_to_contact_s at both velocities, compiled (fused: computed already)
        if screened is None:
            ttc = _least_time_to_contact_many(params, pos, (vel_ned_mps, U), stacked)
        ttc_band = ttc
        # A contact faster than our top speed enters the band at the look-ahead's horizon (two band times),
        # not one: with two of them converging the escape set closed before either was 25 s away, and the
        # look-ahead, asked at 25 s, had 0.5 m of clearance left (fast-30-00086). Same latch as the look-ahead.
        P, Vj, Rj = stacked
        faster = _faster_mask(g, in_range, Vj, memory.escape_fast, None if screened is None else screened[0])
        if any(faster):
            fast = np.array(faster)
            ttc_fast = _least_time_to_contact_many(params, pos, (vel_ned_mps, U), (P[fast], Vj[fast], Rj[fast]))
            ttc_band = min(ttc, ttc_fast / ESCAPE_HORIZON_BANDS)
    mode = select_mode(g, memory.mode, d, dist_target, ttc_band, params.band_time_s)
    # The velocity-obstacle method judges risk on the planned motion U: once it has slowed behind a
    # slow vessel, its own velocity shows no risk and it would never take the overtaking role.
    if screened is None:
        slower = vo and math.hypot(vel_ned_mps[0], vel_ned_mps[1]) < math.hypot(U[0], U[1])
    risk_vel = U if slower else vel_ned_mps
    if screened is not None:   # (the same call, its arguments positional)
        roles, cmem = colregs.assess_screened(params.settings.colregs, memory.colregs, pos, risk_vel, heading,
                                              in_range, t_s, params.disc_radius_m,
                                              params.band_time_s if risk else 0.0,
                                              g.max_speed_mps if risk else math.inf, stacked, screened)
    else:
        roles, cmem = colregs.assess(params.settings.colregs, memory.colregs, pos, risk_vel, heading,
                                     in_range, t_s, own_disc_radius_m=params.disc_radius_m,
                                     act_time_s=params.band_time_s if risk else 0.0,
                                     own_max_speed_mps=g.max_speed_mps if risk else math.inf, stacked=stacked,
                                     screened=screened)
    U_biased = U
    if mode in ("colregs", "emergency"):
        # the same planned motion judges whether a contact is past: two slowed vessels side by side move
        # nearly tangentially, and on their measured velocities the sign of tcpa followed every wobble,
        # toggling the bias each step (a cooperating pair eroded 0.35 m of separation that way, fast-3-00851)
        U_biased = colregs.manoeuvre(params.settings.colregs, U, pos, risk_vel, heading, in_range, roles,
                                     own_disc_radius_m=params.disc_radius_m,
                                     slacken_for_port_crossers=vo, stacked=stacked)
    margin = g.margin_emergency_m if mode == "emergency" else g.margin_colregs_m
    return _new_plan(mode, nid, d, U, U_biased, roles, cmem, in_range, margin, ttc, stacked, faster, bearings)


# From this many contacts on, the per-contact loops of a step run over numpy arrays. Same results: the
# arithmetic is the scalar code's, operation for operation; only hypot may round 1 ulp apart between
# numpy and math, so every decision taken on a hypot (in range, nearest) is re-taken by the scalar
# code wherever the array value lies within _TIE of the threshold.
VECTOR_MIN_CONTACTS = 12
# The range screen's own threshold: one disc separation per contact in Python is cheaper than its ~12 numpy
# calls up to about 60 contacts (same answers by construction; 15 vs 25 us at 20 contacts, session 12).
SCREEN_MIN_CONTACTS = 40
_TIE = 1e-9


def _in_range_many(params: PilotParams, pos: np.ndarray, obstacles: Sequence[Obstacle]):
    """(in range, nearest ident, its separation) as the scalar loop of plan_velocity gives them, and the
    stacked arrays of those in range."""
    P, V, R = stack_obstacles(obstacles)
    sep = np.hypot(pos[0] - P[:, 0], pos[1] - P[:, 1]) - (params.disc_radius_m + R)
    rng = params.settings.guidance.sensing_range_m
    tie = _TIE * max(1.0, abs(rng))
    inside = sep <= rng - tie
    for i in np.flatnonzero(np.abs(sep - rng) < tie):  # at the range edge: the scalar separation decides
        inside[i] = disc_separation_m(pos, params.disc_radius_m, obstacles[i].pos_ned_m,
                                      obstacles[i].disc_radius_m) <= rng
    idx = np.flatnonzero(inside)
    if not len(idx):
        return [], None, math.inf, None
    in_range = [obstacles[i] for i in idx]
    low = sep[idx].min()
    nid, d = None, math.inf
    for i in idx[sep[idx] <= low + _TIE * max(1.0, abs(low))]:  # every candidate for the least, in list order
        s_i = disc_separation_m(pos, params.disc_radius_m, obstacles[i].pos_ned_m, obstacles[i].disc_radius_m)
        if s_i < d:
            nid, d = obstacles[i].ident, s_i
    return in_range, nid, d, (P[idx], V[idx], R[idx])


# plan_velocity's per-contact arithmetic in one compiled call (_plan_screen), whatever the count: the range screen
# and the nearest, U, the time to contact, each contact's speed and its CPA on the velocity that judges risk. Bit
# for bit only with CPython's own hypot (exact_hypot); where this interpreter's is another, the code above it
# (the scalar loop, or _in_range_many's arrays from SCREEN_MIN_CONTACTS on).
FUSED_PLAN = exact_hypot.EXACT
FUSED_VIA = exact_hypot.EXACT   # pilot_step's via point inside the PD law and allocation's call (pd_allocate_via)


def _plan_screen_fused(params: PilotParams, pos: np.ndarray, vel_ned_mps: np.ndarray, obstacles: Sequence[Obstacle],
                       goal_ned_m: np.ndarray, vo: bool, heading_rad: float):
    """(in range, nearest ident, its separation, stacked arrays of those in range, distance to the goal, U,
    least time to contact over those in range, U judges risk, (speeds, separations, dcpa, tcpa) of those in
    range as lists, their relative bearings from heading_rad): what plan_velocity's Python computes (and
    _avoid_cones' relative bearings), from one :func:`_plan_screen` call."""
    g = params.settings.guidance
    P, V, R = stack_obstacles(obstacles)
    k = len(obstacles)
    out = np.empty((6, k))
    (pn, pe), (vn, ve) = np.asarray(pos, float).tolist(), np.asarray(vel_ned_mps, float).tolist()
    gn, ge = float(goal_ned_m[0]), float(goal_ned_m[1])
    near, d, dist_target, u0, u1, ttc, slower, n_in = _plan_screen(
        P, V, R, float(params.disc_radius_m), pn, pe, vn, ve, gn, ge, float(g.sensing_range_m),
        float(params.cruise_speed_mps), float(g.slowdown_time_s), vo, heading_rad, out)
    U = np.empty(2)   # (filled: cheaper than np.array of a list)
    U[0], U[1] = u0, u1
    if n_in == 0:
        return [], None, math.inf, None, dist_target, U, ttc, slower, ([], [], [], []), []
    inside, speeds, seps, dcpa, tcpa, bearings = out.tolist()
    nid = obstacles[near].ident if near >= 0 else None   # (none nearer than inf: an infinite range and separation)
    if n_in == k:
        return (list(obstacles), nid, d, (P, V, R), dist_target, U, ttc, slower,
                (speeds, seps, dcpa, tcpa), bearings)
    idx = [i for i, f in enumerate(inside) if f]
    stacked = (P[idx], V[idx], R[idx])
    return ([obstacles[i] for i in idx], nid, d, stacked, dist_target, U, ttc, slower,
            ([speeds[i] for i in idx], [seps[i] for i in idx], [dcpa[i] for i in idx], [tcpa[i] for i in idx]),
            [bearings[i] for i in idx])


@numba.njit(cache=True)
def _plan_screen(P, V, R, own_R, pn, pe, vn, ve, gn, ge, rng, cruise, slowdown, vo, heading, out):  # pragma: no cover
    """plan_velocity's operations in their order, exact_hypot.hypot for math.hypot: the range screen and the
    nearest (its loop), the distance to the goal and U (supervisor.desired_velocity), the least time to contact
    over those in range at both velocities (_least_ttc), whether U judges risk (slower than U, velocity
    obstacles), and per contact into out (6, k): in range (1.0), speed (ob.speed_mps), disc separation, dcpa and
    tcpa on the velocity that judges risk (colregs.assess: its _cpa_xy), bearing relative to heading
    (colregs.relative_bearing_rad: atan2 and fmod are libm's in both). Returns (index of the nearest in range,
    its separation, distance to the goal, U north, U east, time to contact, U judges risk, how many in range)."""
    k = P.shape[0]
    near, d, n_in = -1, math.inf, 0
    for i in range(k):
        sep = hypot(pn - P[i, 0], pe - P[i, 1]) - (own_R + R[i])
        inside = sep <= rng
        out[0, i] = 1.0 if inside else 0.0
        out[1, i] = hypot(V[i, 0], V[i, 1])
        out[2, i] = sep
        # geometry.wrap_pi (fmod is exact, whoever computes it; a NaN, where math.fmod raises too, goes to Python)
        a = np.fmod(math.atan2(P[i, 1] - pe, P[i, 0] - pn) - heading + math.pi, 2.0 * math.pi)
        if a <= 0.0:
            a += 2.0 * math.pi
        out[5, i] = a - math.pi
        if inside:
            n_in += 1
            if sep < d:
                near, d = i, sep
    dn, de = gn - pn, ge - pe
    dist = hypot(dn, de)
    u0, u1 = 0.0, 0.0
    if not dist < 1e-9:
        v = dist / slowdown
        speed = v if v < cruise else cruise          # min(cruise, dist / slowdown)
        u0, u1 = dn / dist * speed, de / dist * speed
    slower = vo and hypot(vn, ve) < hypot(u0, u1)
    rvn, rve = (u0, u1) if slower else (vn, ve)
    best = math.inf
    done = False
    for i in range(k):
        if out[0, i] == 0.0:
            continue
        rx, ry = P[i, 0] - pn, P[i, 1] - pe          # colregs._cpa_xy(own, risk velocity, contact)
        vx, vy = V[i, 0] - rvn, V[i, 1] - rve
        vv = vx * vx + vy * vy
        tcpa = 0.0 if vv < 1e-12 else -(rx * vx + ry * vy) / vv
        t = 0.0 if 0.0 > tcpa else tcpa              # max(tcpa, 0.0)
        out[3, i] = hypot(rx + vx * t, ry + vy * t)
        out[4, i] = tcpa
        if done:
            continue
        radius = own_R + R[i]                          # _least_ttc's body, contact by contact
        c = rx * rx + ry * ry - radius * radius
        if c <= 0.0:
            best, done = 0.0, True
            continue
        for m in range(2):
            wx = V[i, 0] - (vn if m == 0 else u0)
            wy = V[i, 1] - (ve if m == 0 else u1)
            a = wx * wx + wy * wy
            b = rx * wx + ry * wy
            if a < 1e-12 or b >= 0.0:
                continue
            disc = b * b - a * c
            if disc < 0.0:
                continue
            tt = (-b - math.sqrt(disc)) / a
            if tt < best:
                best = tt
    return near, d, dist, u0, u1, best, slower, n_in


def _least_time_to_contact_many(params: PilotParams, pos: np.ndarray, own_vels, stacked) -> float:
    """min over obstacles (stacked arrays) and own velocities (2,) of risk.time_to_contact_s (compiled, same operations)."""
    P, Vj, Rj = stacked
    asf = np.asarray
    (v1n, v1e), (v2n, v2e) = asf(own_vels[0], float).tolist(), asf(own_vels[1], float).tolist()   # plain floats
    pn, pe = asf(pos, float).tolist()
    return _least_ttc(P, Vj, Rj, float(params.disc_radius_m), pn, pe, v1n, v1e, v2n, v2e)


@numba.njit(cache=True)
def _least_ttc(P, Vj, Rj, own_R, pn, pe, v1n, v1e, v2n, v2e):  # pragma: no cover (compiled)
    """risk.time_to_contact_s for every obstacle and both own velocities, its operations in its order; the least."""
    best = math.inf
    for i in range(P.shape[0]):
        radius = own_R + Rj[i]
        px, py = P[i, 0] - pn, P[i, 1] - pe
        c = px * px + py * py - radius * radius
        if c <= 0.0:
            return 0.0
        for k in range(2):
            vx = Vj[i, 0] - (v1n if k == 0 else v2n)
            vy = Vj[i, 1] - (v1e if k == 0 else v2e)
            a = vx * vx + vy * vy
            b = px * vx + py * vy
            if a < 1e-12 or b >= 0.0:
                continue
            disc = b * b - a * c
            if disc < 0.0:
                continue
            t = (-b - math.sqrt(disc)) / a
            if t < best:
                best = t
    return best


def pilot_step(params: PilotParams, memory: PilotMemory, eta: np.ndarray, nu: np.ndarray,
               obstacles: Sequence[Obstacle], goal_ned_m: np.ndarray, t_s: float,
               chosen_vel_override: np.ndarray | None = None,
               plan: VelocityPlan | None = None) -> tuple[PilotOutput, PilotMemory]:
    """One control step for one vessel.

    eta (3,) [north_m, east_m, heading_rad], nu (3,) body [u, v, r]; obstacles predicted to t_s;
    goal_ned_m (2,). ``chosen_vel_override`` (2,) replaces the decentralized QP's V (the
    centralized form solves all vessels at once and passes each its V, with the ``plan`` it
    made for that vessel from these same inputs).
    """
    s = params.settings
    g = s.guidance
    heading = float(eta[2])
    vel = body_to_ned(nu, heading)
    if plan is None:
        plan = plan_velocity(params, memory, eta, vel, obstacles, goal_ned_m, t_s)

    near = plan.nearest_separation_m <= g.d_cr_m + g.hysteresis_m or plan.mode in ("colregs", "emergency")
    avoidance, rules, unavoidable, sides = None, {}, (), memory.sides
    escape_vel, escape_fast = None, frozenset()
    if chosen_vel_override is not None:
        V = np.asarray(chosen_vel_override, dtype=float)
    elif near and g.method == "velocity_obstacle":
        avoidance, rules, unavoidable, sides = _avoid_cones(params, memory, plan, eta[:2], heading)
        # (a plan whose mask has no faster contact: _escape_faster's first answer, without the call)
        if plan.mode in ("colregs", "emergency") and (plan.faster is None or any(plan.faster)):
            avoidance, rules, unavoidable, escape_vel, escape_fast = _escape_faster(
                params, memory, plan, eta, vel, avoidance, rules, unavoidable)
        V = avoidance.vel_ned_mps
    elif near:
        avoidance = avoid(plan.desired_vel_ned_mps, eta[:2], params.disc_radius_m, plan.obstacles, h_s=g.h_s,
                          margin_m=plan.margin_m, max_speed_mps=g.max_speed_mps, backend=g.qp_backend)
        V = avoidance.vel_ned_mps
    else:
        V = plan.desired_vel_ned_mps
    messages = tuple(unavoidable_text(ob, g.max_speed_mps, eta[:2], V) for ob in plan.obstacles
                     if ob.ident in unavoidable and ob.ident not in memory.announced) if unavoidable else ()
    announced = frozenset(unavoidable)
    if memory.announced:
        announced |= memory.announced & {ob.ident for ob in plan.obstacles}
    shore_first = avoidance.shore_first if avoidance is not None else None
    if shore_first is not None:   # said once per episode: the shore kept clear, this contact not
        if SHORE_FIRST not in memory.announced:
            messages += (shore_first_text(shore_first),)
        announced |= {SHORE_FIRST}

    omega = s.control.omega_near_radps if near else s.control.omega_free_radps
    lead = params.via_leads_s[0 if near else 1]
    az_prev = memory.azimuth_rad if memory.azimuth_rad is not None else np.zeros(len(params.vessel.actuator))
    if FUSED_VIA:   # the via point, eq. 4, then eq. 6-7: one compiled call (the via point's hypot: CPython's)
        eta_ref, tau, tau_unsat, alloc = pd_allocate_via(params.model, eta, nu, V, lead,
                                                         s.control.heading_hold_radius_m, omega, s.control,
                                                         params.allocator, az_prev, warm=memory.allocation)
    else:
        eta_ref = via_point(eta, V, lead, s.control.heading_hold_radius_m)
        tau, tau_unsat, alloc = pd_allocate(params.model, eta, nu, eta_ref, omega, s.control, params.allocator,
                                            az_prev, warm=memory.allocation)    # eq. 4, then eq. 6-7: one compiled call
    out = _new_output(t_s, plan.mode, plan.nearest_id, plan.nearest_separation_m, plan.desired_vel_ned_mps,
                      plan.target_vel_ned_mps, V, eta_ref, omega, tau, tau_unsat, alloc, avoidance, plan.roles,
                      rules, tuple(unavoidable), messages, plan.time_to_contact_s)
    return out, _new_memory(plan.mode, alloc.azimuth_rad, plan.colregs_memory, sides, announced, escape_vel,
                            escape_fast, alloc)


# The look-ahead escape (companion/guidance/escape.py): the hull as the pilot drives it, a nominal
# envelope between the escapability oracle's inner (certain) and outer ones.
ESCAPE_HORIZON_BANDS = 2.0      # look-ahead horizon, in band times (50 s for Cybership II)
ESCAPE_CLEARANCE_M = 3.0        # disc separation the escape keeps over that horizon (AIS noise grows the disc 2-3 m)
ESCAPE_TRIGGER_M = 1.0          # the look-ahead answers when the cone's answer keeps less from a faster contact
ESCAPE_RELEASE_M = 1.0          # ... and hands back once the cone's answer keeps this much more than the clearance
ESCAPE_HOLD_COST = 0.05         # (m/s)^2 of credit for the escape held, and it stays acceptable down to
ESCAPE_HOLD_CLEARANCE_M = 1.0   # this much less clearance: a commitment (slow escapes toggled course each 2 s)
ESCAPE_TERMINAL_BANDS = 2.0     # a clear escape ends out of the faster contacts' path: stopped there, clear this long
ESCAPE_MAX_CPA_HOLD_M = 0.3     # without a clear candidate, the escape held stays within this of the largest clearance
                                # (1 m kept a course to the end 1 m worse than the best: fast-4-01775, fast-20-00121)
ESCAPE_FAST_HYSTERESIS_MPS = 0.1  # a contact once faster than our top speed stays so down to this much below it:
                                  # AIS speed noise (~0.05 m/s, 1 sigma) of a contact near our top speed switched
                                  # the look-ahead on and off, each switch a new course (fast-4-00930)
_ESCAPE_RULE = "17(b)/2(b): look-ahead escape from a vessel faster than our top speed"


def escape_envelope(params: PilotParams) -> escape_lookahead.Envelope:
    env = params.envelope
    return escape_lookahead.Envelope(turn_rate_radps=0.3, accel_mps2=0.75 * env.surge_accel_mps2,
                                     top_speed_mps=params.settings.guidance.max_speed_mps, lag_s=1.5)


def _faster_mask(g, obstacles: Sequence[Obstacle], vel_ned_mps: np.ndarray, latched: frozenset[str],
                 speeds: list | None = None) -> tuple:
    """Per obstacle: a contact (not a zone) faster than our top speed, its speed from vel_ned_mps (k, 2) (or
    ``speeds``, the same hypots computed already); one counted so last step (latched) stays so down to
    ESCAPE_FAST_HYSTERESIS_MPS below it. The early band and the look-ahead ask the same question (the band's
    answer is kept in VelocityPlan.faster)."""
    top = g.max_speed_mps
    low = top - ESCAPE_FAST_HYSTERESIS_MPS
    if speeds is None:
        speeds = [math.hypot(vn, ve) for vn, ve in vel_ned_mps.tolist()]
    if not speeds or max(speeds) <= low:   # none above even the latched bound (most steps): all False, untested
        return (False,) * len(speeds)      # (max answers NaN only for a NaN first: then the test below decides)
    # the speed test first: most contacts are slower, and the zone test is skipped for them
    return tuple([s > (low if ob.ident in latched else top) and not is_zone_ident(ob.ident)
                  for ob, s in zip(obstacles, speeds)])


def _escape_faster(params: PilotParams, memory: PilotMemory, plan: VelocityPlan, eta: np.ndarray, vel: np.ndarray,
                   cone: AvoidanceResult, rules: dict, unavoidable: tuple):
    """Rule 17(b) against a contact faster than our top speed: if the cone's answer (clear for the band
    time) is infeasible, or is caught by a faster contact within the look-ahead horizon, or an escape is
    held, the look-ahead's velocity answers. (avoidance, rules, unavoidable, escape held, contacts counted
    faster: latched with ESCAPE_FAST_HYSTERESIS_MPS)."""
    g = params.settings.guidance
    mask = plan.faster if plan.faster is not None else _faster_mask(
        g, plan.obstacles, np.array([ob.vel_ned_mps for ob in plan.obstacles]).reshape(-1, 2), memory.escape_fast)
    if not any(mask):   # (most steps: no contact faster than our top speed)
        return cone, rules, unavoidable, None, frozenset()
    fast = [ob for ob, f in zip(plan.obstacles, mask) if f]
    fast_ids = frozenset(ob.ident for ob in fast)
    env = escape_envelope(params)
    horizon = ESCAPE_HORIZON_BANDS * params.band_time_s
    heading = float(eta[2])
    t = np.arange(0.0, horizon + 1e-9, escape_lookahead.STEP_S)

    def clear_of(V, obs):
        s = min(float(math.hypot(V[0], V[1])), env.top_speed_mps)
        c = math.atan2(V[1], V[0]) if s > 1e-9 else heading
        change = (c - heading + math.pi) % (2.0 * math.pi) - math.pi
        tr = escape_lookahead.unicycle_tracks(eta[:2], heading, float(math.hypot(vel[0], vel[1])),
                                              np.array([change]), np.array([s]), np.zeros(1), env, t)
        return float(escape_lookahead.track_clearance_m(tr, t, params.disc_radius_m, obs)[0])

    held = memory.escape_vel is not None
    if not cone.fallback:
        c_fast = clear_of(cone.vel_ned_mps, fast)
        if c_fast >= (ESCAPE_CLEARANCE_M + ESCAPE_RELEASE_M if held else ESCAPE_TRIGGER_M):
            return cone, rules, unavoidable, None, fast_ids
    choice = escape_lookahead.escape_velocity(plan.desired_vel_ned_mps, eta[:2], heading, vel, params.disc_radius_m,
                                              plan.obstacles, env=env, horizon_s=horizon,
                                              clearance_m=ESCAPE_CLEARANCE_M, previous=memory.escape_vel,
                                              hold_cost=ESCAPE_HOLD_COST, hold_clearance_m=ESCAPE_HOLD_CLEARANCE_M,
                                              hold_max_cpa_m=ESCAPE_MAX_CPA_HOLD_M,
                                              terminal_s=ESCAPE_TERMINAL_BANDS * params.band_time_s
                                              if g.escape_out_of_path else 0.0,
                                              terminal_obstacles=fast, apart_later=g.max_cpa_apart_later,
                                              keep_side=g.escape_keeps_side,
                                              target_vel_ned_mps=plan.target_vel_ned_mps)
    rules = dict(rules)
    for ob in fast:
        rules[ob.ident] = f"{_ESCAPE_RULE} ({rules.get(ob.ident, _NO_ROLE_RULE)})"
    unav = () if choice.safe else tuple(ob.ident for ob in plan.obstacles
                                        if not is_zone_ident(ob.ident) and clear_of(choice.vel_ned_mps, [ob]) < 0.0)
    for ident in unav:
        rules[ident] = "2(b): no safe velocity, largest CPA over the look-ahead"
    result = replace(cone, vel_ned_mps=choice.vel_ned_mps,
                     status=f"escape({'clear' if choice.safe else 'max_cpa'},{cone.status})",
                     fallback=choice.clearance_m < 0.0, violation_m=max(0.0, -choice.clearance_m))
    return result, rules, unav, choice.vel_ned_mps, fast_ids


def _rule_side(role: str, contact: colregs.ContactMemory | None, ob: Obstacle,
               max_speed_mps: float) -> tuple[Side | None, bool, str]:
    """(side asked for, stand on with eq. 9 only, the rule behind it) toward one contact."""
    base = contact.role if contact is not None else "none"
    acting = contact is not None and contact.acting
    if base == "head_on":
        return "port", False, "14: head-on, alter to starboard"
    if base == "give_way":
        return "port", False, "15/16: give way, pass astern"
    if base in ("stand_on", "overtaken") and not acting:
        return None, True, "17(a)(i): stand on"
    if base == "overtaken":
        if ob.speed_mps > max_speed_mps:
            return None, False, "17(a)(ii): overtaken by a vessel faster than our top speed, out of its path"
        return None, False, "17(a)(ii): overtaken, overtaking vessel not keeping out of the way"
    if base == "stand_on":
        return "starboard", False, "17(a)(ii)/(c), 8(e): give-way vessel not acting, slacken and let it pass ahead"
    if base == "overtaking":
        return None, False, "13: overtaking, keep out of the way"
    return None, False, _NO_ROLE_RULE


_NO_ROLE_RULE = "2(b)/8: no role, nearer cone edge"


GROWTH_LEAD_CAP_M = 0.7    # most the cone QP adds to a track's disc for its growth over h_s (m)


def _grown_discs(obstacles: Sequence[Obstacle], stacked, h_s: float):
    """Each obstacle's disc as it will be h_s later, R + h_s dR/dt: (grow, stacked arrays with the grown radii),
    grow(ob, i) the obstacle i with its grown disc (avoid_cones builds one only where it reads it: at 200
    contacts ~70 % are provably redundant there), or (None, stacked) where nothing grows.

    A track's disc grows with its uncertainty until the next report (0.1-0.3 m/s under AIS noise).
    Eq. 9's row reads Delta + h dDelta/dt >= m with dDelta/dt = n . (V - v_j) - dR_j/dt, so its
    first-order form on the grown disc is exact; the cone's legs take the same disc. Without it the
    QP held the disc of now while it grew ~2 m between reports of a contact passing 1-3 m off for
    40 s, and the perceived separation sank to -0.8 m (fast-5-01998: -0.02 m true). The added radius is
    capped at GROWTH_LEAD_CAP_M: a report is due within 2-10 s, and a stopped vessel's track grew 0.5 m/s
    (+3 m), which walled off our target 10.7 m from it (fast-31-00050, no arrival); 1 m cost fast-31-00272
    its arrival (250 s beside slow traffic: late), 0.5 m left fast-5-03070 +0.008 m. Known positions
    (growth 0) are passed through untouched.
    """
    if not any(ob.disc_growth_mps > 0.0 for ob in obstacles):
        return None, stacked
    # each grown Obstacle built by its (fast_init) constructor, not dataclasses.replace (~2 us a contact), and the
    # stacked arrays from the caller's: the same positions and velocities, new radii
    radii = _grown_radii(obstacles, h_s)

    def grow(ob: Obstacle, i: int) -> Obstacle:
        if not ob.disc_growth_mps > 0.0:
            return ob
        return Obstacle(ob.ident, ob.pos_ned_m, ob.vel_ned_mps, radii[i], ob.hull_radius_m, ob.pos_sigma_m,
                        ob.disc_growth_mps)

    P, V, _R = stack_obstacles(obstacles) if stacked is None else stacked
    return grow, (P, V, np.array(radii, dtype=float))


def _grown_radii(obstacles: Sequence[Obstacle], h_s: float) -> list[float]:
    """Each obstacle's disc radius h_s later, R + min(h_s dR/dt, GROWTH_LEAD_CAP_M) (m; :func:`_grown_discs`)."""
    cap = GROWTH_LEAD_CAP_M
    return [ob.disc_radius_m + min(h_s * ob.disc_growth_mps, cap) if ob.disc_growth_mps > 0.0 else ob.disc_radius_m
            for ob in obstacles]


def _departure_rule(rule: str) -> str:
    """The rule text of a contact whose cone side departed from the one its rule asked for."""
    return "2(b): departure from the rules' side (" + rule.split(":")[0] + ")"


def _avoid_cones(params: PilotParams, memory: PilotMemory, plan: VelocityPlan, pos: np.ndarray, heading_rad: float):
    """The velocity-obstacle QP with the rules' sides; (result, rules, unavoidable, latched sides)."""
    g = params.settings.guidance
    asked, radial, rules, cost = {}, set(), {}, {}
    contacts = plan.colregs_memory.contacts
    latched, roles, top = memory.sides.get, plan.roles.get, g.max_speed_mps
    bearing = plan.bearings    # (the fused plan's relative bearings, aligned with plan.obstacles)
    for j, ob in enumerate(plan.obstacles):
        contact = contacts.get(ob.ident)
        if contact is None:  # no role held (most contacts when there are many): what _rule_side gives then
            asked[ob.ident], rules[ob.ident] = latched(ob.ident), _NO_ROLE_RULE
            continue
        side, stand_on, rule = _rule_side(roles(ob.ident, "none"), contact, ob, top)
        if side is not None and abs(bearing[j] if bearing is not None and bearing[j] == bearing[j] else
                                    colregs.relative_bearing_rad(pos, heading_rad, ob.pos_ned_m)) > math.pi / 2:
            side, rule = None, rule + " (contact abaft the beam: nearer edge)"
        if stand_on:
            radial.add(ob.ident)
        if side is not None:
            asked[ob.ident], cost[ob.ident] = side, RULE_DEPARTURE_COST
        else:
            asked[ob.ident] = latched(ob.ident)
        rules[ob.ident] = rule
    k = len(plan.obstacles)
    if (DIRECT_CONES and g.qp_backend == "planar" and cone_avoidance.COMPILED_CONES and plan.stacked is not None
            and 0 < k < cone_avoidance.VECTOR_MIN_CONTACTS and len(rules) == k):   # (len(rules): idents unique)
        direct = _cones_direct(params, memory, plan, pos, asked, radial, rules, cost)
        if direct is not None:
            return direct
    grow, stacked = _grown_discs(plan.obstacles, plan.stacked, g.h_s)
    cone = avoid_cones(plan.desired_vel_ned_mps, pos, params.disc_radius_m, plan.obstacles, sides=asked,
                       radial=frozenset(radial), departure_cost=cost, horizon_s=params.band_time_s, h_s=g.h_s,
                       margin_m=plan.margin_m, max_speed_mps=g.max_speed_mps, backend=g.qp_backend,
                       stacked=stacked, grow=grow, max_cpa_apart_later=g.max_cpa_apart_later,
                       fallback_sigma_factor=params.settings.tracking.disc_sigma_factor
                       if g.relax_uncertainty_margin else None, max_cpa_weighs_all=g.max_cpa_weighs_all)
    for ident in cone.departed:
        if ident in cost:
            rules[ident] = _departure_rule(rules[ident])
    for ident in cone.unavoidable:
        rules[ident] = "2(b): no safe velocity, largest CPA"
    # latched: a held contact's, an asked one's, or one latched before (cone.sides names only plan.obstacles)
    sides = {i: sd for i, sd in cone.sides.items() if i in contacts or asked.get(i) is not None or i in memory.sides}
    return cone.result, rules, cone.unavoidable, sides


# _avoid_cones with the planar backend and fewer than avoidance.VECTOR_MIN_CONTACTS contacts (unique idents): the
# compiled cone QP called here (cone_kernel.cone_qp_packed: cone_qp on packed arrays), what _grown_discs, avoid_cones
# and avoidance._avoid_cones_compiled do before and after it done in one pass (the same values, the same kernel, the
# same records). Where the kernel does not answer (no velocity left, a tie), the general path below runs from scratch.
DIRECT_CONES = True
_SIDE_CODE = {None: cone_kernel.NO_SIDE, "port": cone_kernel.PORT, "starboard": cone_kernel.STARBOARD}
_SIDE_NAME = ("port", "starboard")
_new_avoidance = fast_new(AvoidanceResult)


def _cones_direct(params: PilotParams, memory: PilotMemory, plan: VelocityPlan, pos: np.ndarray, asked: dict,
                  radial: set, rules: dict, cost: dict):
    """_avoid_cones' (result, rules, unavoidable, latched sides) after its rules loop (asked, radial, rules, cost),
    from one cone_kernel.cone_qp_packed call; None where it does not answer (status not optimal). ``rules`` is
    updated."""
    g = params.settings.guidance
    h_s, code, default = g.h_s, _SIDE_CODE, cone_avoidance.DEFAULT_DEPARTURE_COST
    obstacles = plan.obstacles
    k = len(obstacles)
    idents, sides_asked = list(asked), list(asked.values())   # (asked: one key per obstacle, in their order)
    P, V, R = plan.stacked
    if any([ob.disc_growth_mps > 0.0 for ob in obstacles]):   # _grown_discs' radii
        R = np.array(_grown_radii(obstacles, h_s), dtype=float)
    # avoidance._avoid_cones_compiled's arrays in one: side codes, departure costs, radial flags
    per = np.array([code[sd] for sd in sides_asked] + ([cost.get(i, default) for i in idents] if cost else [default] * k)
                   + ([1.0 if i in radial else 0.0 for i in idents] if radial else [0.0] * k), dtype=float)
    x, flags = np.empty(2), np.empty(3 * k, np.int64)
    (own_n, own_e) = np.asarray(pos, float).tolist()
    Un, Ue = np.asarray(plan.desired_vel_ned_mps, float).tolist()
    t0 = time.perf_counter()
    status, active = cone_kernel.cone_qp_packed(
        P, V, R, per, own_n, own_e, float(params.disc_radius_m), Un, Ue, float(params.band_time_s), float(h_s),
        float(plan.margin_m), float(g.max_speed_mps), cone_avoidance.MAX_SIDE_CHOICES, cone_avoidance._OCT, x, flags)
    us = (time.perf_counter() - t0) * 1e6
    if status != 0:
        return None
    names, contacts, held = _SIDE_NAME, plan.colregs_memory.contacts, memory.sides
    sides = {}
    f = flags.tolist()
    for ident, sd, c, ch in zip(idents, sides_asked, f[:k], f[k:2 * k]):
        if c >= 0 and (ident in contacts or sd is not None or ident in held):   # _avoid_cones' latched sides
            sides[ident] = names[c]
        if ch and sd is not None and names[c] != sd and ident in cost:         # departed from the rules' side
            rules[ident] = _departure_rule(rules[ident])
    return _new_avoidance(x, "optimal", False, active, us), rules, (), sides


def contact_label(ident: str) -> str:
    """``mmsi:235012345`` -> ``MMSI 235012345``, ``sysid:2`` -> ``sysid 2``, a name stays."""
    kind, _, rest = ident.partition(":")
    return f"{'MMSI' if kind == 'mmsi' else kind} {rest}" if rest else ident


SHORE_FIRST = "shore-first"   # in PilotMemory.announced while the fallback keeps the shore before traffic


def shore_first_text(ident: str) -> str:
    """The STATUSTEXT-ready line when the fallback keeps clear of the shore (zones) and gives up
    on a contact, e.g. ``shore first: not clear of MMSI 235012345`` (at most 50 characters)."""
    return f"shore first: not clear of {contact_label(ident)}"[:50]


def unavoidable_text(ob: Obstacle, max_speed_mps: float, own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray) -> str:
    """The STATUSTEXT-ready line for a contact no velocity keeps clear of, e.g.
    ``cannot clear MMSI 235012345: faster than top speed`` (50 characters: one STATUSTEXT)."""
    r = ob.pos_ned_m - own_pos_ned_m
    closing = float(r @ (ob.vel_ned_mps - own_vel_ned_mps)) < 0.0
    why = "faster than top speed" if ob.speed_mps > max_speed_mps and closing else "no safe velocity"
    return f"cannot clear {contact_label(ob.ident)}: {why}"
