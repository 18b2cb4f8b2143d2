"""Per-encounter metrics of a run: role taken, CPA, manoeuvre, and whether the pass followed the rules.

An *encounter* is an ordered pair (controlled vessel, contact); a contact is any other vessel
that came within ``d_CR + hysteresis`` (disc separation, m) of it, or toward which it took a
role. For each, from the true trajectories of the run:

- ``first_role``: the first role other than none (the rule layer latches it), ``roles``: all of them.
- CPA: the step of least centre distance; ``cpa_separation_m`` (disc separation, eq. 8) and
  ``cpa_distance_m`` (centre to centre) there, ``cpa_time_s``. ``passed``: the range opened
  again after it (the CPA is not the last sample).
- ``manoeuvre_start_s``: the first step in the colregs or emergency mode with a manoeuvring role
  toward the contact or the contact the nearest; ``max_course_change_deg``: the largest
  change of course over ground (signed, + starboard) from then until the CPA, relative to the
  course at that start.
- ``passing_side``: the side of own hull the contact is on at the CPA ("port" if its bearing
  relative to own heading is negative). ``own_astern``: own vessel is abaft the contact's beam
  at the CPA, ``(q_own - q_other) . [cos psi_other, sin psi_other] < 0``: for straight-line
  motion that is "own crosses the other's track behind her" (the sign of the relative
  position on the relative-velocity line at the CPA fixes which vessel crosses first).

Rule 8 (``rule_8``, for encounters where own took a manoeuvring role: give-way, head-on,
overtaking, or stand-on acting under Rule 17): the action was readily apparent, a course change
of at least RULE_8_MIN_COURSE_CHANGE_DEG, and early, begun at least RULE_8_EARLY_S before the CPA.
``rules``: the rule numbers the pilot gave for its choices toward the contact (PilotOutput.rules).

Per controlled vessel (:func:`route_metrics`), against the undisturbed route (the straight line
from start to target at the vessel's cruise speed, slowing over the last slowdown_time_s as the
pilot does): ``path_ratio`` (path length to arrival / route length), ``delay_s`` (arrival time
minus the undisturbed time), ``max_course_change_deg`` (largest course over ground off the route
bearing, before arrival).

Compliance, judged on the first role (and only for passed encounters):
head_on (rule 14) -> port to port, ``passing_side == "port"``; give_way (rules 15-16, the crosser
is on own starboard side) -> pass astern, ``own_astern``; overtaking (rule 13) -> keep out of the
way on either side, disc separation stays >= 0. Stand-on and overtaken roles are not judged.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from companion.guidance.colregs import MANOEUVRING_ROLES
from companion.geometry import wrap_pi

JUDGED_ROLES = ("head_on", "give_way", "overtaking")
RULE_8_ROLES = ("head_on", "give_way", "overtaking", "stand_on_acting")
RULE_8_MIN_COURSE_CHANGE_DEG = 30.0   # a common reading of "readily apparent" (Rule 8(b))
RULE_8_EARLY_S = 20.0                 # "in ample time" (8(a)): 2x the hull's escape time (companion.guidance.risk)
MIN_COURSE_SPEED_MPS = 0.05   # below this the course over ground is noise: the heading stands in


def course_rad(eta: np.ndarray, vel_ned_mps: np.ndarray) -> np.ndarray:
    """Course over ground (T,) rad from vel (T, 2); the heading eta[:, 2] (T, 3) where slower than
    MIN_COURSE_SPEED_MPS."""
    vel = np.asarray(vel_ned_mps, float).reshape(-1, 2)
    cog = np.arctan2(vel[:, 1], vel[:, 0])
    slow = np.hypot(vel[:, 0], vel[:, 1]) < MIN_COURSE_SPEED_MPS
    return np.where(slow, np.asarray(eta, float)[:, 2], cog)


def passing_side(own_eta: np.ndarray, other_pos_ned_m: np.ndarray) -> str:
    """"port" or "starboard": the side of own hull (eta (3,): n, e, heading) the other (2,) is on."""
    r = np.asarray(other_pos_ned_m, float) - own_eta[:2]
    rel = wrap_pi(math.atan2(r[1], r[0]) - own_eta[2])
    return "port" if rel < 0.0 else "starboard"


def own_astern(own_pos_ned_m: np.ndarray, other_eta: np.ndarray) -> bool:
    """Own vessel (2,) is abaft the other's beam (eta (3,)): it passes behind her."""
    r = np.asarray(own_pos_ned_m, float) - other_eta[:2]
    return float(r[0] * math.cos(other_eta[2]) + r[1] * math.sin(other_eta[2])) < 0.0


def compliant(first_role: str | None, *, passed: bool, side: str, astern: bool, min_separation_m: float) -> bool | None:
    """The verdict for one encounter (see the module docstring); None: not judged."""
    if first_role not in JUDGED_ROLES or not passed:
        return None
    if first_role == "head_on":
        return side == "port"
    if first_role == "give_way":
        return astern
    return min_separation_m >= 0.0


def encounter(t_s: np.ndarray, own_eta: np.ndarray, own_vel: np.ndarray, other_eta: np.ndarray,
              radii_sum_m: float, modes: Sequence[str], roles: Sequence[str], nearest: Sequence[bool]) -> dict:
    """Metrics of one encounter from arrays: t_s (T,), eta (T, 3), own_vel (T, 2); modes,
    roles (toward this contact) and nearest (this contact the nearest) per control step (K <= T)."""
    t_s = np.asarray(t_s, float)
    own_eta, other_eta = np.asarray(own_eta, float), np.asarray(other_eta, float)
    dist = np.hypot(*(own_eta[:, :2] - other_eta[:, :2]).T)
    k_cpa = int(np.argmin(dist))
    seen = [r for r in roles if r != "none"]
    first = seen[0] if seen else None
    k_man = next((k for k, (m, r, n) in enumerate(zip(modes, roles, nearest))
                  if m in ("colregs", "emergency") and (r in MANOEUVRING_ROLES or n)), None)
    max_change = 0.0
    if k_man is not None and k_man <= k_cpa:
        cog = course_rad(own_eta[k_man:k_cpa + 1], np.asarray(own_vel, float)[k_man:k_cpa + 1])
        change = np.array([wrap_pi(c - cog[0]) for c in cog])
        max_change = float(np.degrees(change[np.argmax(np.abs(change))]))
    passed = k_cpa < len(dist) - 1
    rule_8 = None
    if any(r in RULE_8_ROLES for r in seen) and passed:
        early = k_man is not None and float(t_s[k_cpa]) - float(t_s[k_man]) >= RULE_8_EARLY_S
        rule_8 = bool(early and abs(max_change) >= RULE_8_MIN_COURSE_CHANGE_DEG)
    side = passing_side(own_eta[k_cpa], other_eta[k_cpa, :2])
    astern = own_astern(own_eta[k_cpa, :2], other_eta[k_cpa])
    min_sep = float(dist.min() - radii_sum_m)
    return {
        "first_role": first,
        "roles": sorted(set(seen)),
        "cpa_separation_m": min_sep,
        "cpa_distance_m": float(dist[k_cpa]),
        "cpa_time_s": float(t_s[k_cpa]),
        "passed": passed,
        "manoeuvre_start_s": None if k_man is None else float(t_s[k_man]),
        "max_course_change_deg": max_change,
        "passing_side": side,
        "own_astern": astern,
        "compliant": compliant(first, passed=passed, side=side, astern=astern, min_separation_m=min_sep),
        "rule_8": rule_8,
    }


def encounter_metrics(res) -> tuple[list[dict], dict]:
    """(encounters, colregs aggregate) of a tools.run_scenario.RunResult; see the module docstring."""
    g = res.settings.guidance
    band_m = g.d_cr_m + g.hysteresis_m
    vessels = {v.name: v for v in res.scenario.vessel}
    t_s = np.asarray(res.t_s, float)
    out = []
    for own in res.scenario.controlled:
        outs = res.outputs.get(own.name, [])
        own_eta = res.array(own.name)
        for other in res.scenario.vessel:
            if other.name == own.name:
                continue
            roles = [o.roles.get(other.name, "none") for o in outs]
            other_eta = res.array(other.name)
            radii = own.disc_radius_m + vessels[other.name].disc_radius_m
            sep = np.hypot(*(own_eta[:, :2] - other_eta[:, :2]).T) - radii
            if not (len(sep) and sep.min() <= band_m) and all(r == "none" for r in roles):
                continue
            e = encounter(t_s, own_eta, np.asarray(res.vel_ned[own.name]), other_eta, radii,
                          [o.mode for o in outs], roles, [o.nearest_id == other.name for o in outs])
            rules = sorted({r.split(":")[0] for o in outs for r in [getattr(o, "rules", {}).get(other.name)] if r})
            out.append({"vessel": own.name, "contact": other.name, "contact_controlled": other.controlled, **e,
                        "rules": rules})
    return out, aggregate(out)


def aggregate(encounters: Sequence[Mapping]) -> dict:
    """Per judged role and over all: {"judged": n, "compliant": k, "rate": k / n or None}."""
    agg = {}
    for role in (*JUDGED_ROLES, "all"):
        verdicts = [e["compliant"] for e in encounters
                    if e["compliant"] is not None and (role == "all" or e["first_role"] == role)]
        agg[role] = rate_entry(len(verdicts), sum(bool(v) for v in verdicts))
    return agg


def rate_entry(judged: int, ok: int) -> dict:
    return {"judged": judged, "compliant": ok, "rate": (ok / judged) if judged else None}


def undisturbed_time_s(route_m: float, cruise_mps: float, slowdown_time_s: float, arrival_radius_m: float) -> float:
    """Time (s) to run ``route_m`` at |U| = min(cruise, distance / slowdown_time) until within the
    arrival radius (companion.guidance.supervisor.desired_velocity), starting at cruise speed."""
    knee = cruise_mps * slowdown_time_s            # distance below which the speed decays
    if route_m <= arrival_radius_m:
        return 0.0
    if route_m <= knee:
        return slowdown_time_s * math.log(route_m / arrival_radius_m)
    return (route_m - knee) / cruise_mps + slowdown_time_s * math.log(knee / max(arrival_radius_m, 1e-9))


def route_metrics(res) -> dict:
    """{vessel: {route_m, path_ratio, delay_s, max_course_change_deg}} of every controlled vessel."""
    g = res.settings.guidance
    t_s = np.asarray(res.t_s, float)
    out = {}
    for v in res.scenario.controlled:
        eta = res.array(v.name)
        start, goal = np.asarray(v.position_m, float), np.asarray(v.target_m, float)
        route = float(np.hypot(*(goal - start)))
        arrival = res.arrival_time_s.get(v.name)
        k_end = len(eta) if arrival is None else int(np.searchsorted(t_s, arrival)) + 1
        path = float(np.sum(np.hypot(*np.diff(eta[:k_end, :2], axis=0).T))) if k_end > 1 else 0.0
        cruise = min(v.cruise_speed_mps or g.cruise_speed_mps, g.max_speed_mps)
        bearing = math.atan2(goal[1] - start[1], goal[0] - start[0])
        vel = np.asarray(res.vel_ned[v.name], float)[:k_end]
        moving = np.hypot(vel[:, 0], vel[:, 1]) >= MIN_COURSE_SPEED_MPS
        cog = np.arctan2(vel[moving, 1], vel[moving, 0])
        off = np.abs([wrap_pi(c - bearing) for c in cog]) if len(cog) else np.zeros(1)
        t0 = undisturbed_time_s(route, cruise, g.slowdown_time_s, g.arrival_radius_m)
        out[v.name] = {
            "route_m": route,
            "path_ratio": path / route if route > 0 else None,
            "delay_s": None if arrival is None else float(arrival) - t0,
            "max_course_change_deg": float(np.degrees(np.max(off))),
        }
    return out


def rule_8_entry(encounters: Sequence[Mapping]) -> dict:
    """{"judged", "compliant", "rate"} of the Rule 8 verdicts."""
    verdicts = [e["rule_8"] for e in encounters if e.get("rule_8") is not None]
    return rate_entry(len(verdicts), sum(bool(v) for v in verdicts))


def colav_summary(res, encounters: Sequence[Mapping]) -> dict:
    """The summary's issue-10 keys: ``colav`` (route metrics per vessel, Rule 8 aggregate, the pilots'
    no-safe-velocity messages) and ``escapability``: tools.escapability's label of every controlled
    vessel (``vessels``) and the run's label (``label``, ``vessel``: whose label decided it, with its
    ``inner_best_m`` / ``outer_best_m``; tools.escapability.run_label); with a perception model, the
    overlaps a vessel had no track in time for (``late_tracks``) and whether they are all the run's
    escapable overlaps (``perception_limited``: reported apart; tools.escapability.perception_limited)."""
    from tools.escapability import late_tracks, perception_limited, run_label, scenario_verdicts
    messages = [{"t_s": float(o.t_s), "vessel": name, "text": m}
                for name, outs in res.outputs.items() for o in outs for m in getattr(o, "messages", ())]
    verdicts = scenario_verdicts(res.scenario, res.settings)
    seps = {pair: float(s.min()) for pair, s in res.separations().items()}
    label, who = run_label(verdicts, seps)
    v = verdicts[who]
    late = late_tracks(res, res.settings)
    return {
        "colav": {"routes": route_metrics(res), "rule_8": rule_8_entry(encounters), "messages": messages},
        "escapability": {"label": label, "vessel": who, "inner_best_m": v.inner_best_m, "outer_best_m": v.outer_best_m,
                         "vessels": {n: {"label": x.label, "inner_best_m": x.inner_best_m,
                                         "outer_best_m": x.outer_best_m} for n, x in verdicts.items()},
                         "perception_limited": perception_limited(verdicts, seps, {(x.vessel, x.contact) for x in late}),
                         "late_tracks": [{"vessel": x.vessel, "contact": x.contact, "overlap_t_s": x.overlap_t_s,
                                          "first_tracked_t_s": x.first_tracked_t_s,
                                          "inner_best_m": None if math.isinf(x.inner_best_m) else x.inner_best_m}
                                         for x in late]},
    }
