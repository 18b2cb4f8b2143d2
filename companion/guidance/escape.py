"""Look-ahead escape from traffic faster than our top speed (issue 10; Rules 17(b) and 2(b)).

The truncated collision cone (companion.guidance.avoidance.avoid_cones) keeps a velocity clear
for the band time only (25 s for Cybership II). Against a contact faster than our top speed that
admits running ahead on its track: clear for 25 s, caught afterwards, when no velocity is left.
The look-ahead scores a finite set of candidate manoeuvres over a longer horizon, as the
scenario-based MPC of Johansen, Perez and Cristofaro (2016, IEEE T-ITS 17(12)) does, against the
constant-velocity prediction of every contact:

    candidate c: turn at ``turn_rate_radps`` (after ``lag_s``) from our heading onto course psi_c,
                 change speed at ``accel_mps2`` to s_c, then hold it (a unicycle, as the
                 escapability oracle tools/escapability.py models the hull)
    clearance_c = min over t in [0, horizon] and contacts j of the disc separation (eq. 8)
                  (a zone edge: the half-plane it stands for)

The answer is the candidate velocity s_c (cos psi_c, sin psi_c) of least |V_c - U'|^2 among those
whose clearance is at least ``clearance_m`` and, with ``terminal_s`` > 0 ([guidance] escape_out_of_path, off by
default) and where any is, that end out of the faster contacts' path (``terminal_obstacles``: stopped where the
track ends, clear of each for ``terminal_s`` more; Rule 17(b)) (the previous answer gets ``hold_cost`` of credit and
``hold_clearance_m`` of slack: no toggling between near-equal manoeuvres); if none is, the one of largest clearance (max CPA
over the whole horizon and with the turn it takes, which the band-time max-CPA search lacks), or the previous answer
while its clearance is within ``hold_clearance_m`` of the largest (under AIS noise near-equal courses on either side
of a contact otherwise swapped with each report). With ``apart_later`` ([guidance] max_cpa_apart_later, off by
default) and every candidate overlapping, ties in that largest clearance go first to the candidate clear again over
the horizon's second half, and the hold must stay within its slack there too.
numpy, with the tracks and the contacts' clearances compiled bit for bit where :data:`COMPILED` (issue 14:
companion/guidance/escape_kernel.py); the pilot (companion/pilot.py) decides when to ask.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.guidance import escape_kernel
from companion.obstacle import Obstacle
from companion.zones import is_zone_ident


@dataclass(frozen=True, slots=True)
class Envelope:
    """A unicycle envelope: turn rate (rad/s), acceleration (m/s^2, speeding up and slowing down), top
    speed (m/s), and a lag (s) before any manoeuvre takes effect (the controller's response)."""

    turn_rate_radps: float
    accel_mps2: float
    top_speed_mps: float
    lag_s: float = 0.0


def unicycle_tracks(pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float, course_change_rad: np.ndarray,
                    target_speed_mps: np.ndarray, delay_s: np.ndarray, env: Envelope,
                    t_s: np.ndarray) -> np.ndarray:
    """Own positions (M, K, 2) at times t_s (K,) (t_s[0] = 0, uniform steps) of M manoeuvres, each
    (course_change_rad (M,), target_speed_mps (M,), delay_s (M,)): hold for delay + lag, then turn by
    the course change (the short way, its sign) at the envelope's rate and change speed at its rate.
    Compiled (companion/guidance/escape_kernel.py) where :data:`COMPILED`, :func:`_unicycle_tracks_numpy`'s bits."""
    if COMPILED:
        P = np.asarray(course_change_rad, float).ravel()
        S = np.asarray(target_speed_mps, float).ravel()
        D = np.asarray(delay_s, float).ravel()
        t = np.asarray(t_s, float)
        pos = np.asarray(pos_ned_m, float)
        if len(P) == len(S) == len(D) and t.ndim == 1 and pos.shape == (2,):
            dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
            out = np.empty((len(P), len(t), 2))
            escape_kernel.tracks(float(pos[0]), float(pos[1]), float(heading_rad), float(speed_mps), P, S, D,
                                 float(env.turn_rate_radps), float(env.accel_mps2), float(env.lag_s), t, dt, out)
            return out
    return _unicycle_tracks_numpy(pos_ned_m, heading_rad, speed_mps, course_change_rad, target_speed_mps, delay_s,
                                  env, t_s)


def _unicycle_tracks_numpy(pos_ned_m: np.ndarray, heading_rad: float, speed_mps: float,
                           course_change_rad: np.ndarray, target_speed_mps: np.ndarray, delay_s: np.ndarray,
                           env: Envelope, t_s: np.ndarray) -> np.ndarray:
    """:func:`unicycle_tracks` in numpy (the reference the kernel reproduces, and the fallback)."""
    dt = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 0.0
    P = np.asarray(course_change_rad, float).reshape(-1, 1)
    S = np.asarray(target_speed_mps, float).reshape(-1, 1)
    D = np.asarray(delay_s, float).reshape(-1, 1)
    tm = np.clip(t_s[None, :] - D - env.lag_s, 0.0, None)       # manoeuvre time (0 while delayed)
    psi = heading_rad + np.sign(P) * np.minimum(env.turn_rate_radps * tm, np.abs(P))
    u = speed_mps + np.sign(S - speed_mps) * np.minimum(env.accel_mps2 * tm, np.abs(S - speed_mps))
    vel = np.stack([u * np.cos(psi), u * np.sin(psi)], axis=-1)     # (M, K, 2)
    pos = np.empty_like(vel)
    pos[:, 0] = pos_ned_m
    pos[:, 1:] = pos_ned_m + np.cumsum(0.5 * (vel[:, 1:] + vel[:, :-1]) * dt, axis=1)
    return pos


def track_clearance_m(tracks: np.ndarray, t_s: np.ndarray, own_disc_radius_m: float,
                obstacles: Sequence[Obstacle]) -> np.ndarray:
    """Least disc separation (M,) of each own track (M, K, 2) over the times t_s (K,) and the obstacles
    (constant velocity from t = 0); a zone edge (companion.zones) counts as its half-plane."""
    return track_clearances_m(tracks, t_s, own_disc_radius_m, obstacles, from_index=None)[0]


def track_clearances_m(tracks: np.ndarray, t_s: np.ndarray, own_disc_radius_m: float, obstacles: Sequence[Obstacle],
                       from_index: int | None = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """(:func:`track_clearance_m`, the same least over the times t_s[from_index:] only), each (M,); the second
    None with ``from_index`` None (not asked: no second pass over the separations). The contacts compiled
    (companion/guidance/escape_kernel.py) where :data:`COMPILED`, :func:`_track_clearances_numpy`'s bits."""
    K = len(t_s)
    if COMPILED and tracks.ndim == 3 and tracks.shape[1:] == (K, 2) and K > 0 \
            and (from_index is None or 0 <= from_index < K):
        zones = [ob for ob in obstacles if is_zone_ident(ob.ident)]
        contacts = [ob for ob in obstacles if not is_zone_ident(ob.ident)]
        if zones:
            worst, later = _track_clearances_numpy(tracks, t_s, own_disc_radius_m, zones, from_index)
        else:
            worst = np.full(tracks.shape[0], np.inf)
            later = None if from_index is None else np.full(tracks.shape[0], np.inf)
        if contacts:
            escape_kernel.clearances(np.asarray(tracks, float), np.asarray(t_s, float), float(own_disc_radius_m),
                                     np.array([ob.pos_ned_m for ob in contacts], float).reshape(-1, 2),
                                     np.array([ob.vel_ned_mps for ob in contacts], float).reshape(-1, 2),
                                     np.array([ob.disc_radius_m for ob in contacts], float),
                                     -1 if from_index is None else int(from_index), worst,
                                     worst if later is None else later)
        return worst, later
    return _track_clearances_numpy(tracks, t_s, own_disc_radius_m, obstacles, from_index)


def _track_clearances_numpy(tracks: np.ndarray, t_s: np.ndarray, own_disc_radius_m: float,
                            obstacles: Sequence[Obstacle], from_index: int | None = 0
                            ) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`track_clearances_m` in numpy (the reference the kernel reproduces, and the fallback)."""
    worst = np.full(tracks.shape[0], np.inf)
    later = None if from_index is None else np.full(tracks.shape[0], np.inf)
    for ob in obstacles:
        radii = own_disc_radius_m + ob.disc_radius_m
        if is_zone_ident(ob.ident):
            d0 = tracks[0, 0] - ob.pos_ned_m
            dist = math.hypot(d0[0], d0[1])
            n = d0 / dist if dist > 1e-9 else np.array([1.0, 0.0])
            sep = (tracks - ob.pos_ned_m) @ n - radii                      # (M, K)
        else:
            traj = ob.pos_ned_m + ob.vel_ned_mps * t_s[:, None]            # (K, 2)
            rel = tracks - traj[None]
            sep = np.hypot(rel[..., 0], rel[..., 1]) - radii
        worst = np.minimum(worst, sep.min(axis=1))
        if later is not None:
            later = np.minimum(later, sep[:, from_index:].min(axis=1))
    return worst, later


def _kernels_agree(scenes: int = 6, seed: int = 1417) -> bool:
    """The compiled tracks and clearances give the numpy code's bits on random look-ahead scenes (the
    escape's 147 candidates over 101 times, contacts near and far, with and without delays and the later half)."""
    rng = np.random.default_rng(seed)
    for i in range(scenes):
        env = Envelope(float(rng.uniform(0.1, 0.5)), float(rng.uniform(0.05, 0.3)), float(rng.uniform(0.3, 1.0)),
                       float(rng.choice([0.0, 1.5])))
        m = int(rng.integers(1, 160))
        t = np.arange(0.0, 50.0 + 1e-9, 0.5)
        P = rng.uniform(-math.pi, math.pi, m)
        P[rng.random(m) < 0.1] = 0.0
        S = rng.choice([0.0, env.top_speed_mps * 0.33, env.top_speed_mps], m)
        D = np.zeros(m) if i % 2 else rng.uniform(0.0, 20.0, m)
        args = (rng.normal(0.0, 30.0, 2), float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(0.0, 1.0)),
                P, S, D, env, t)
        want = _unicycle_tracks_numpy(*args)
        got = np.empty_like(want)
        escape_kernel.tracks(float(args[0][0]), float(args[0][1]), args[1], args[2], P, S, D, env.turn_rate_radps,
                             env.accel_mps2, env.lag_s, t, 0.5, got)
        if not np.array_equal(want.view(np.int64), got.view(np.int64)):
            return False
        obs = [Obstacle(f"c{j}", rng.normal(0.0, 40.0, 2), rng.normal(0.0, 1.5, 2), float(rng.uniform(2.0, 9.0)),
                        1.0) for j in range(int(rng.integers(1, 5)))]
        for f in (None, len(t) // 2):
            w0, l0 = _track_clearances_numpy(want, t, 3.5, obs, f)
            w = np.full(m, np.inf)
            lt = np.full(m, np.inf)
            escape_kernel.clearances(want, t, 3.5, np.array([o.pos_ned_m for o in obs]),
                                     np.array([o.vel_ned_mps for o in obs]), np.array([o.disc_radius_m for o in obs]),
                                     -1 if f is None else f, w, lt)
            if not np.array_equal(w0.view(np.int64), w.view(np.int64)) or \
                    (f is not None and not np.array_equal(l0.view(np.int64), lt.view(np.int64))):
                return False
    return True


#: the kernels answer (numpy's trig and hypot are libm's here, and the kernels reproduce the numpy code)
COMPILED = escape_kernel.libm_agrees() and _kernels_agree()


COURSE_STEP_DEG = 7.5
SPEED_FRACTIONS = (0.33, 0.66, 1.0)   # of the top speed; and a stop
STEP_S = 0.5


@dataclass(frozen=True, slots=True)
class EscapeChoice:
    """The look-ahead's velocity (2,) NED m/s and its clearance (m) over the horizon."""

    vel_ned_mps: np.ndarray
    clearance_m: float
    safe: bool          # clearance >= the clearance asked for


def _track_offset_m(ob: Obstacle, points_ned_m: np.ndarray) -> np.ndarray | None:
    """Signed distance (m) of each point (P, 2) from the line of a contact's track now (positive to its starboard);
    None for a zone edge or a contact at rest (no track)."""
    vn, ve = float(ob.vel_ned_mps[0]), float(ob.vel_ned_mps[1])
    speed = math.hypot(vn, ve)
    if is_zone_ident(ob.ident) or speed < 1e-9:
        return None
    return (vn * (points_ned_m[:, 1] - ob.pos_ned_m[1]) - ve * (points_ned_m[:, 0] - ob.pos_ned_m[0])) / speed


def escape_velocity(desired_vel_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray, heading_rad: float,
                    own_vel_ned_mps: np.ndarray, own_disc_radius_m: float, obstacles: Sequence[Obstacle], *,
                    env: Envelope, horizon_s: float, clearance_m: float, previous: np.ndarray | None = None,
                    hold_cost: float = 0.01, hold_clearance_m: float = 0.0,
                    hold_max_cpa_m: float | None = None, terminal_s: float = 0.0,
                    terminal_obstacles: Sequence[Obstacle] = (), apart_later: bool = False,
                    keep_side: bool = False, target_vel_ned_mps: np.ndarray | None = None) -> EscapeChoice:
    """The look-ahead's choice (module docstring). desired U' (2,), own position (2,), heading (rad),
    velocity (2,) NED; ``previous`` (2,): the last answer (gets ``hold_cost`` (m/s)^2 of credit, and stays
    acceptable down to ``hold_clearance_m`` less clearance: a commitment, not a new choice each step).
    ``apart_later`` ([guidance] max_cpa_apart_later) and ``terminal_s`` > 0 ([guidance] escape_out_of_path): session
    14's two fixes, off by default (module docstring). ``keep_side`` ([guidance] escape_keeps_side): where the
    escape held ends out of a ``terminal_obstacles`` contact's path and ``target_vel_ned_mps`` (U; default U')
    leads across that contact's track, only candidates ending on our side of it are taken while one is clear."""
    U = np.asarray(desired_vel_ned_mps, float)
    speed = float(math.hypot(own_vel_ned_mps[0], own_vel_ned_mps[1]))
    courses = np.radians(np.arange(0.0, 360.0, COURSE_STEP_DEG))
    fr = np.array(SPEED_FRACTIONS) * env.top_speed_mps
    C, S = [heading_rad], [0.0]            # after the grid (each course at every speed fraction): a stop,
    extra = [U] + ([np.asarray(previous, float)] if previous is not None else [])
    for v in extra:                        # U' and the last answer as they are (capped at the top speed)
        s = min(float(math.hypot(v[0], v[1])), env.top_speed_mps)
        C.append(math.atan2(v[1], v[0]) if s > 1e-9 else heading_rad)
        S.append(s)
    C = np.concatenate([np.repeat(courses, len(fr)), np.array(C, float)])
    S = np.concatenate([np.tile(fr, len(courses)), np.array(S, float)])
    change = (C - heading_rad + math.pi) % (2.0 * math.pi) - math.pi
    t = np.arange(0.0, horizon_s + 1e-9, STEP_S)
    tracks = unicycle_tracks(np.asarray(own_pos_ned_m, float), heading_rad, speed, change, S, np.zeros(len(C)),
                             env, t)
    clear, later = track_clearances_m(tracks, t, own_disc_radius_m, obstacles,
                                      from_index=len(t) // 2 if apart_later else None)
    # without a clear candidate: a tie in the least clearance (it is now: the tracked disc came up around us)
    # goes to the candidate clear again over the horizon's second half (up to the clearance asked), not to the
    # cheapest, which held a near-stop while the contact closed (fast-8-01415, Rule 2(b))
    # (only when the largest clearance is an overlap: elsewhere the ties go to the cheapest, as before; fast-5-01346
    # lost its arrival with the tie-break everywhere)
    later = (np.round(np.minimum(later, clearance_m), 2) if apart_later and round(float(clear.max()), 2) < 0.0
             else np.zeros(len(C)))
    V = np.stack([S * np.cos(C), S * np.sin(C)], axis=-1)
    cost = np.sum((V - U) ** 2, axis=1)
    safe = clear >= clearance_m
    out_of_path = None
    if terminal_s > 0.0 and terminal_obstacles:
        # out of its path at the end (Rule 17(b)): stopped where the manoeuvre ends, still clear of each faster
        # contact over terminal_s more. Running ahead of a contact about as fast as us on its own track keeps
        # the clearance over the horizon only, and was held for 200 s (fast-5-01425, fast-8-02171: no arrival)
        tt = np.arange(0.0, terminal_s + 1e-9, STEP_S)
        moved = [Obstacle(ob.ident, ob.pos_ned_m + ob.vel_ned_mps * horizon_s, ob.vel_ned_mps, ob.disc_radius_m,
                          ob.hull_radius_m) for ob in terminal_obstacles if not is_zone_ident(ob.ident)]
        out_of_path = track_clearance_m(np.repeat(tracks[:, -1:], len(tt), axis=1), tt, own_disc_radius_m,
                                        moved) >= 0.0
        if (safe & out_of_path).any():
            safe &= out_of_path
        else:
            out_of_path = None
    if previous is not None:
        cost[-1] -= hold_cost
        safe[-1] = clear[-1] >= clearance_m - hold_clearance_m and (out_of_path is None or out_of_path[-1])
    if keep_side and previous is not None and safe.any():
        # Rule 15 read with 17(b) and 8(a): a track we must cross to go where U (toward the target, before the rule
        # layer) leads is crossed astern of a faster contact, not tried ahead of it and backed out of (fast-10-00275:
        # five changes of side in 27 s). Where the escape held ends out of its path (both discs off its line, now)
        # and U leads across, the candidates ending across are out while one on our side is clear.
        U_target = U if target_vel_ned_mps is None else np.asarray(target_vel_ned_mps, float)
        points = np.vstack([tracks[:, -1], np.asarray(own_pos_ned_m, float) + U_target * horizon_s])
        keep = np.ones(len(C), dtype=bool)
        for ob in terminal_obstacles:
            off = _track_offset_m(ob, points)   # each candidate's end, then U's lead
            if off is None:
                continue
            held, lead = off[-2], off[-1]
            if abs(held) >= own_disc_radius_m + ob.disc_radius_m and (lead > 0.0) != (held > 0.0):
                keep &= (off[:-1] > 0.0) == (held > 0.0)
        if (safe & keep).any():
            safe &= keep
    if safe.any():
        i = int(np.flatnonzero(safe)[np.argmin(cost[safe])])
    elif previous is not None and clear[-1] >= clear.max() - (slack := hold_clearance_m if hold_max_cpa_m is None
                                                                 else hold_max_cpa_m) \
            and later[-1] >= later.max() - slack:
        i = len(C) - 1                     # the escape held, while within the slack of the largest clearance:
        # near-equal max-CPA courses on either side of a contact swapped with each AIS report (fast-4-00451)
    else:                                  # largest clearance (1 cm ties), then clear again later, then the cheapest
        key = np.round(clear, 2)
        best = np.flatnonzero(key == key.max())
        best = best[later[best] == later[best].max()]
        i = int(best[np.argmin(cost[best])])
    return EscapeChoice(V[i], float(clear[i]), bool(safe[i]))
