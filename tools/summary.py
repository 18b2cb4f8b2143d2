"""The ONE summary.json of a run and the ONE pass criterion, shared by every driver.

Drivers: :mod:`tools.run_scenario` (in-process pilots), :mod:`tools.sitl` (companion processes
over MAVLink, with sim_bridge or real ArduRover firmware as the autopilot) and
:mod:`tools.campaign`. Each hands :func:`summarize` the same two things:

* the *truth*: a run history with ``scenario``, ``settings``, ``t_s`` (T,), ``eta`` {name: (T, 3)},
  ``vel_ned`` {name: (T, 2)}, ``outputs`` {name: per-step objects with ``mode``, ``roles`` and
  ``nearest_id``} and ``wall_s`` (a :class:`tools.run_scenario.RunResult`). Separations, paths,
  encounters and COLREGs verdicts come from it and only from it;
* per controlled vessel, the pilot's :class:`PilotFigures` (arrival, extremes, mode times, QP and
  allocation timings), built from the in-process :class:`companion.pilot.PilotOutput` list
  (:meth:`PilotFigures.from_outputs`) or from a companion's stats file
  (:meth:`PilotFigures.from_stats`).

A driver with no per-step pilot outputs (a companion process) gets its per-step modes from the
companion's mode changes and its COLREGs roles from the rule layer applied to the truth
(:func:`truth_steps`), so ``encounters`` and ``colregs`` exist for every driver.

Schema (keys may only be added): scenario, sim_time_s, min_separation_m, min_hull_gap_m,
collisions, vessels {name: {controlled, path_length_m, [arrived, arrival_time_s, max_abs_tau,
max_abs_force_n, max_abs_azimuth_deg, max_allocation_residual, time_in_mode_s, time_arrived_s]}},
qp {solves, median_us, p99_us, fallbacks, backend, form}, allocation {calls, median_us, p99_us},
wall_time_s, realtime_factor, encounters, colregs, colav {routes, rule_8, messages}, escapability
{label, vessel, inner_best_m, outer_best_m, vessels {name: {label, inner_best_m, outer_best_m}},
perception_limited, late_tracks [{vessel, contact, overlap_t_s, first_tracked_t_s, inner_best_m}]}
(tools.encounters.colav_summary; the run's label from every controlled vessel's), groundings, min_zone_clearance_m
(None without zones; per vessel also min_zone_clearance_m, grounded and, where the driver planned one,
route_length_m). A driver may add its own key (``sitl``).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.guidance import colregs
from companion.guidance.supervisor import MODES
from companion.obstacle import Obstacle
from companion.qp import percentile_us
from companion.zones import min_clearance_m
from tools.encounters import colav_summary, encounter_metrics

JUDGED_MODES = ("free", "colregs", "emergency")


@dataclass(frozen=True)
class PilotFigures:
    """What one controlled vessel's pilot did over a run (the pilot-side half of a vessel entry)."""

    arrived: bool = False
    arrival_time_s: float | None = None
    max_abs_tau: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_abs_force_n: float = 0.0
    max_abs_azimuth_deg: float = 0.0
    max_allocation_residual: float = 0.0
    time_in_mode_s: Mapping[str, float] = field(default_factory=lambda: {m: 0.0 for m in JUDGED_MODES})
    time_arrived_s: float = 0.0
    qp_us: Sequence[float] = ()
    alloc_us: Sequence[float] = ()
    qp_fallbacks: int = 0
    qp_solves: int | None = None      # None: len(qp_us); a companion's stats give exact counts beside
    alloc_calls: int | None = None    # their bounded samples (companion/node/node_stats.py)

    @classmethod
    def from_outputs(cls, outputs: Sequence, t_s: Sequence[float], arrival_time_s: float | None) -> PilotFigures:
        """From in-process PilotOutputs (one per control step at ``t_s[k]``)."""
        dt = np.diff(np.asarray(t_s[:len(outputs) + 1], float)) if len(outputs) else np.zeros(0)
        time_in = {m: 0.0 for m in MODES}
        for o, d in zip(outputs, dt):
            time_in[o.mode] += float(d)
        tau = np.array([o.tau_body for o in outputs]).reshape(-1, 3)
        force = np.array([o.allocation.force_n for o in outputs]).reshape(len(outputs), -1)
        az = np.array([o.allocation.azimuth_rad for o in outputs]).reshape(len(outputs), -1)
        qp_pairs = [(o.avoidance.solve_us, bool(o.avoidance.fallback)) for o in outputs if o.avoidance is not None]
        return cls(
            arrived=arrival_time_s is not None, arrival_time_s=arrival_time_s,
            max_abs_tau=tuple(np.abs(tau).max(axis=0).tolist()) if len(tau) else (0.0, 0.0, 0.0),
            max_abs_force_n=float(np.abs(force).max()) if force.size else 0.0,
            max_abs_azimuth_deg=float(np.degrees(np.abs(az).max())) if az.size else 0.0,
            max_allocation_residual=float(max((np.abs(o.allocation.residual).max() for o in outputs), default=0.0)),
            time_in_mode_s={m: time_in[m] for m in JUDGED_MODES}, time_arrived_s=time_in["arrived"],
            qp_us=[us for us, _ in qp_pairs], alloc_us=[o.allocation.solve_us for o in outputs],
            qp_fallbacks=sum(fb for _, fb in qp_pairs))

    @classmethod
    def from_stats(cls, stats: Mapping | None, arrival_time_s: float | None = None) -> PilotFigures:
        """From a companion's stats file (companion/node/); ``arrival_time_s`` from the truth wins
        over the companion's own (which is on the autopilot's clock)."""
        st = stats or {}
        arrival = arrival_time_s if arrival_time_s is not None else st.get("arrival_time_s")
        return cls(
            arrived=arrival is not None or bool(st.get("arrived", False)), arrival_time_s=arrival,
            max_abs_tau=tuple(st.get("max_abs_tau", (0.0, 0.0, 0.0))),
            max_abs_force_n=st.get("max_abs_force_n", 0.0), max_abs_azimuth_deg=st.get("max_abs_azimuth_deg", 0.0),
            max_allocation_residual=st.get("max_allocation_residual", 0.0),
            time_in_mode_s=dict(st.get("time_in_mode_s", {m: 0.0 for m in JUDGED_MODES})),
            time_arrived_s=st.get("time_arrived_s", 0.0), qp_us=list(st.get("qp_us", [])),
            alloc_us=list(st.get("alloc_us", [])), qp_fallbacks=int(st.get("qp_fallbacks", 0)),
            qp_solves=st.get("qp_solves"), alloc_calls=st.get("alloc_calls"))

    def entry(self) -> dict:
        return {"arrived": self.arrived, "arrival_time_s": self.arrival_time_s, "max_abs_tau": list(self.max_abs_tau),
                "max_abs_force_n": self.max_abs_force_n, "max_abs_azimuth_deg": self.max_abs_azimuth_deg,
                "max_allocation_residual": self.max_allocation_residual,
                "time_in_mode_s": dict(self.time_in_mode_s), "time_arrived_s": self.time_arrived_s}


@dataclass(frozen=True, slots=True)
class TruthStep:
    """A control step as seen from outside the pilot: the mode, the roles toward each contact, the nearest."""

    mode: str
    roles: Mapping[str, str]
    nearest_id: str | None


def truth_steps(res, name: str, mode_changes: Sequence[Sequence] = ()) -> list[TruthStep]:
    """One :class:`TruthStep` per truth sample of controlled vessel ``name``.

    ``mode_changes``: the companion's ``(t_s, mode, text)`` list (its clock is the autopilot's,
    which the JSON physics and sim_bridge keep on the truth's clock); before the first change the
    mode is ``free``. Roles: :func:`companion.guidance.colregs.assess` on the true states and the
    scenario's discs, the same rule layer the pilot runs on its (tracked) picture.
    """
    vessels = {v.name: v for v in res.scenario.vessel}
    own = vessels[name]
    times = [float(c[0]) for c in mode_changes]
    memory = colregs.ColregsMemory()
    out = []
    for k, t in enumerate(res.t_s):
        i = bisect.bisect_right(times, t)
        mode = mode_changes[i - 1][1] if i else "free"
        eta = res.eta[name][k]
        obs = [Obstacle(o, np.asarray(res.eta[o][k][:2], float), np.asarray(res.vel_ned[o][k], float),
                        vessels[o].disc_radius_m, vessels[o].hull_radius_m) for o in vessels if o != name]
        roles, memory = colregs.assess(res.settings.colregs, memory, np.asarray(eta[:2], float),
                                       np.asarray(res.vel_ned[name][k], float), float(eta[2]), obs, float(t),
                                       own_disc_radius_m=own.disc_radius_m)
        seps = [(math.hypot(*(ob.pos_ned_m - eta[:2])) - ob.disc_radius_m, ob.ident) for ob in obs]
        out.append(TruthStep(mode, dict(roles), min(seps)[1] if seps else None))
    return out


def summarize(res, pilots: Mapping[str, PilotFigures], *, form: str = "decentralized",
              shared_qp: Sequence[tuple[float, bool]] = ()) -> dict:
    """The summary.json object of a run: truth ``res`` and each controlled vessel's ``pilots`` entry;
    ``shared_qp``: (solve_us, fallback) of QPs solved for all vessels at once (the centralized form)."""
    seps, hulls = (res.separations(), res.separations(hull=True)) if res.t_s else ({}, {})
    zones = res.scenario.zones
    vessels = {}
    for v in res.scenario.vessel:
        eta = np.asarray(res.eta[v.name], float).reshape(-1, 3)
        path = float(np.sum(np.hypot(*np.diff(eta[:, :2], axis=0).T))) if len(eta) > 1 else 0.0
        entry = {"controlled": v.controlled, "path_length_m": path}
        if v.controlled:
            entry.update(pilots.get(v.name, PilotFigures()).entry())
        if zones:
            clear = np.array([min_clearance_m(zones, q) for q in eta[:, :2]]) if len(eta) else np.array([np.inf])
            entry["min_zone_clearance_m"] = float(clear.min() - v.disc_radius_m)
            entry["grounded"] = bool(clear.min() < v.hull_radius_m)
            if v.name in getattr(res, "route_length_m", {}):
                entry["route_length_m"] = res.route_length_m[v.name]
        vessels[v.name] = entry
    qp_us = [x for p in pilots.values() for x in p.qp_us] + [us for us, _ in shared_qp]
    alloc_us = [x for p in pilots.values() for x in p.alloc_us]
    encounters, compliance = encounter_metrics(res) if res.t_s else ([], {})
    sim_time = float(res.t_s[-1]) if res.t_s else 0.0
    return {
        "scenario": res.scenario.name,
        "sim_time_s": sim_time,
        "min_separation_m": min((float(s.min()) for s in seps.values()), default=math.inf),
        "min_hull_gap_m": min((float(s.min()) for s in hulls.values()), default=math.inf),
        "collisions": sum(1 for s in hulls.values() if s.min() < 0.0),
        "vessels": vessels,
        "qp": {"solves": sum(len(p.qp_us) if p.qp_solves is None else p.qp_solves for p in pilots.values())
                         + len(shared_qp), "median_us": percentile_us(qp_us, 50), "p99_us": percentile_us(qp_us, 99),
               "fallbacks": sum(p.qp_fallbacks for p in pilots.values()) + sum(bool(fb) for _, fb in shared_qp),
               "backend": res.settings.guidance.qp_backend, "form": form},
        "allocation": {"calls": sum(len(p.alloc_us) if p.alloc_calls is None else p.alloc_calls
                                    for p in pilots.values()), "median_us": percentile_us(alloc_us, 50),
                       "p99_us": percentile_us(alloc_us, 99)},
        "wall_time_s": res.wall_s,
        "realtime_factor": sim_time / res.wall_s if res.wall_s > 0 else 0.0,
        "encounters": encounters,
        "colregs": compliance,
        **(colav_summary(res, encounters) if res.t_s else {}),   # issue 10: route, Rule 8, escapability
        # Static zones: a grounding is a hull touching the forbidden side (sim_bridge stops it there);
        # the disc-zone separation of controlled vessels must stay >= 0 like eq. 8's disc separation.
        "groundings": sum(1 for e in vessels.values() if e.get("grounded")),
        "min_zone_clearance_m": min((e["min_zone_clearance_m"] for e in vessels.values()
                                     if e["controlled"] and "min_zone_clearance_m" in e), default=None),
    }


def passed(summary: Mapping) -> bool:
    """THE pass criterion of a run: no disc overlap (min disc separation >= 0, eq. 8, by truth), no hull
    collision, every controlled vessel arrived, no grounding and no disc-zone overlap, and the driver
    reported no failure."""
    return (summary["min_separation_m"] >= 0.0 and summary["collisions"] == 0
            and all(v["arrived"] for v in summary["vessels"].values() if v["controlled"])
            and summary.get("groundings", 0) == 0
            and (summary.get("min_zone_clearance_m") is None or summary["min_zone_clearance_m"] >= 0.0)
            and not (summary.get("sitl") or {}).get("failure"))
