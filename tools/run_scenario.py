"""Run a scenario in-process: every controlled vessel runs its own pilot; write summary.json,
the paper's figures and a rerun recording.

    python -m tools.run_scenario config/scenarios/paper_case1.toml --out runs/case1

Exit codes: 0 ran (see summary.json for the verdict), 2 bad input (nothing ran).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from companion.cli_errors import BAD_INPUT, check_output_dir, report_bad_input
from companion.config import ConfigError
from companion.guidance.avoidance import avoid_centralized
from companion.guidance.route import RouteState, follow_route
from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, PilotOutput, PilotParams, pilot_step, plan_velocity
from companion.records import fast_new
from companion.scenario import Scenario, load_scenario
from companion.settings import CompanionSettings, load_settings
from companion.vessel import load_vessel
from companion.zones import zone_obstacles
from sim_bridge.world import WorldState, ground_ships, initial_world, models_for, step_world
from tools import summary as summary_schema
from tools.summary import PilotFigures, passed  # noqa: F401  (passed: THE criterion, re-exported for callers)

DT_CONTROL_S = 0.1       # 10 Hz, the companion's rate over MAVLink
PHYSICS_SUBSTEPS = 2     # RK4 at 20 Hz
SETTLE_AFTER_ARRIVAL_S = 2.0


@dataclass
class RunResult:
    """The whole history of a run, enough for the summary, the figures and the recording."""

    scenario: Scenario
    settings: CompanionSettings
    t_s: list[float] = field(default_factory=list)
    eta: dict[str, list[np.ndarray]] = field(default_factory=dict)           # every vessel, (3,) per step
    vel_ned: dict[str, list[np.ndarray]] = field(default_factory=dict)       # every vessel, (2,) per step
    outputs: dict[str, list[PilotOutput]] = field(default_factory=dict)      # controlled vessels
    arrival_time_s: dict[str, float] = field(default_factory=dict)
    shared_qp: list[tuple[float, bool]] = field(default_factory=list)  # centralized: (solve_us, fallback) per step
    route_length_m: dict[str, float] = field(default_factory=dict)     # with zones: each vessel's first planned route
    aground: dict[str, np.ndarray] = field(default_factory=dict)        # name -> eta where it touched a zone
    # with a perception model: the contacts each controlled vessel had a track of, per control step (as t_s)
    tracked: dict[str, list[tuple[str, ...]]] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.scenario.vessel]

    def array(self, name: str) -> np.ndarray:
        """(T, 3) eta history of one vessel."""
        return np.asarray(self.eta[name])

    def separations(self, hull: bool = False) -> dict[tuple[str, str], np.ndarray]:
        """Disc (or hull) separation (T,) of every pair that includes a controlled vessel."""
        vs = self.scenario.vessel
        out = {}
        for i, a in enumerate(vs):
            for b in vs[i + 1:]:
                if not (a.controlled or b.controlled):
                    continue
                ra = a.hull_radius_m if hull else a.disc_radius_m
                rb = b.hull_radius_m if hull else b.disc_radius_m
                d = np.hypot(*(self.array(a.name)[:, :2] - self.array(b.name)[:, :2]).T)
                out[(a.name, b.name)] = d - ra - rb
        return out


def obstacles_for(world: WorldState, own: str | None) -> list[Obstacle]:
    """Every other vessel as seen with perfect knowledge (true position and velocity); own None: every vessel."""
    return [_new_obstacle(s.name, s.eta[:2].copy(), s.vel_ned_mps, s.disc_radius_m, s.hull_radius_m)
            for s in world.ships if s.name != own]


_new_obstacle = fast_new(Obstacle)   # (every vessel at every step: records.fast_new)


def run(scenario: Scenario, settings: CompanionSettings, *, dt_control_s: float = DT_CONTROL_S,
        progress: Callable[[float], None] | None = None, perception=None) -> RunResult:
    """Simulate until every controlled vessel has arrived (plus a short settle) or duration_s.

    ``perception``: an object with ``obstacles(world, own, t_s) -> list[Obstacle]`` (e.g.
    tools.perception.NoisyAis) used instead of perfect knowledge (:func:`obstacles_for`).

    The objects alive before the run are frozen out of the cyclic garbage collector while it runs (gc.freeze,
    undone after): the history a run keeps grows the collector's oldest generation, and its one full pass a
    run or two then traversed the whole process as well (numba's objects: ~70 ms of a ~700 ms paper Case 2
    run). A caller's own frozen objects are left as they are (nothing is frozen then).
    """
    freeze = gc.get_freeze_count() == 0
    if freeze:
        gc.freeze()
    try:
        return _run(scenario, settings, dt_control_s=dt_control_s, progress=progress, perception=perception)
    finally:
        if freeze:
            gc.unfreeze()


def _run(scenario: Scenario, settings: CompanionSettings, *, dt_control_s: float,
         progress: Callable[[float], None] | None, perception) -> RunResult:
    """:func:`run`'s simulation."""
    see = obstacles_for if perception is None else (lambda w, own: perception.obstacles(w, own, w.t_s))
    hulls = {m: load_vessel(m) for m in dict.fromkeys(v.model for v in scenario.controlled)}   # each file read once
    models = models_for(scenario, hulls)
    params = {v.name: PilotParams.build(settings, hulls[v.model], disc_radius_m=v.disc_radius_m,
                                        hull_radius_m=v.hull_radius_m, cruise_speed_mps=v.cruise_speed_mps)
              for v in scenario.controlled}
    goals = {v.name: np.array(v.target_m, dtype=float) for v in scenario.controlled}
    memory = {name: PilotMemory() for name in params}
    world = initial_world(scenario)
    own_index = {name: [s.name for s in world.ships].index(name) for name in params}   # the world keeps its order
    res = RunResult(scenario, settings, eta={n: [] for n in [v.name for v in scenario.vessel]},
                    vel_ned={v.name: [] for v in scenario.vessel}, outputs={n: [] for n in params})
    centralized = settings.guidance.form == "centralized"
    zones, g = scenario.zones, settings.guidance
    routes: dict[str, RouteState | None] = {name: None for name in params}
    dt_phys = dt_control_s / PHYSICS_SUBSTEPS
    n_steps = int(math.ceil(scenario.duration_s / dt_control_s))
    all_arrived_at = None
    t0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = world.t_s
        everyone = obstacles_for(world, None) if perception is None else None
        for i, s in enumerate(world.ships):
            res.eta[s.name].append(s.eta.copy())
            res.vel_ned[s.name].append(s.vel_ned_mps if everyone is None else everyone[i].vel_ned_mps)  # the same
        res.t_s.append(t)
        if k == n_steps or (all_arrived_at is not None and t - all_arrived_at >= SETTLE_AFTER_ARRIVAL_S):
            break
        if perception is None:   # every ship as an obstacle once per step, each vessel's list without itself
            seen = {name: everyone[:i] + everyone[i + 1:] for name, i in own_index.items()}   # (names are unique)
        else:
            seen = {name: see(world, name) for name in params}  # once per vessel and step (perception is stateful)
            for name, obs in seen.items():
                res.tracked.setdefault(name, []).append(tuple(o.ident for o in obs))
        heading_for = goals
        if zones:  # the route's next corner is the pilot's goal; every zone edge near is an obstacle
            heading_for = {}
            for name, p in params.items():
                pos = world.ship(name).eta[:2]
                routes[name], heading_for[name] = follow_route(
                    routes[name], zones, pos, goals[name], clearance_m_=p.route_clearance_m,
                    switch_radius_m=p.waypoint_switch_radius_m)
                if routes[name] is not None:
                    res.route_length_m.setdefault(name, routes[name].route.length_m)
                seen[name] = list(seen[name]) + zone_obstacles(zones, pos, p.disc_radius_m, g.sensing_range_m)
        plans, overrides = {}, {}
        if centralized:
            plans, overrides, central = _centralized_velocities(params, memory, world, heading_for, t, seen)
            res.shared_qp.append((central.solve_us, bool(central.fallback)))
        taus = {}
        for name, p in params.items():
            ship = world.ships[own_index[name]]   # (world.ship(name) without its search)
            out, memory[name] = pilot_step(p, memory[name], ship.eta, ship.nu, seen[name], heading_for[name], t,
                                           overrides.get(name), plan=plans.get(name))
            res.outputs[name].append(out)
            taus[name] = out.allocation.tau_achieved
            if out.mode == "arrived" and name not in res.arrival_time_s:
                res.arrival_time_s[name] = t
        if all_arrived_at is None and len(res.arrival_time_s) == len(params):
            all_arrived_at = t
        if zones:
            for _ in range(PHYSICS_SUBSTEPS):
                world = step_world(models, world, taus, dt_phys)
                world, res.aground = ground_ships(world, zones, res.aground)
        else:   # nothing to run aground on: the substeps in one call (the same numbers as one call each)
            world = step_world(models, world, taus, dt_phys, substeps=PHYSICS_SUBSTEPS)
        if progress is not None and k % 50 == 0:
            progress(t)
    res.wall_s = time.perf_counter() - t0
    return res


def _centralized_velocities(params, memory, world: WorldState, goals, t: float, seen):
    """Eq. 11 over all controlled vessels at once; traffic constrains each with its own velocity.

    Returns (plans, V) per vessel name and the QP's AvoidanceResult (its timing and fallback flag go
    into the summary); the plans go back into pilot_step, not computed twice."""
    names = list(params)
    g = next(iter(params.values())).settings.guidance
    U, pos, radii, plans = [], [], [], {}
    for name in names:
        ship = world.ship(name)
        plan = plans[name] = plan_velocity(params[name], memory[name], ship.eta, ship.vel_ned_mps,
                                           seen[name], goals[name], t)
        U.append(plan.desired_vel_ned_mps)
        pos.append(ship.eta[:2])
        radii.append(params[name].disc_radius_m)
    traffic = [Obstacle(s.name, s.eta[:2].copy(), s.vel_ned_mps, s.disc_radius_m, s.hull_radius_m)
               for s in world.ships if not s.controlled]
    r = avoid_centralized(np.array(U), np.array(pos), np.array(radii), traffic, h_s=g.h_s,
                          margin_m=g.margin_emergency_m, max_speed_mps=g.max_speed_mps,
                          pair_range_m=g.d_cr_m + g.hysteresis_m, backend=g.qp_backend)
    V = r.vel_ned_mps.reshape(-1, 2)
    return plans, {name: V[i] for i, name in enumerate(names)}, r


def summarize(res: RunResult) -> dict:
    """The summary.json object of an in-process run (:func:`tools.summary.summarize`)."""
    pilots = {name: PilotFigures.from_outputs(outs, res.t_s, res.arrival_time_s.get(name))
              for name, outs in res.outputs.items()}
    return summary_schema.summarize(res, pilots, form=res.settings.guidance.form, shared_qp=res.shared_qp)


def write_outputs(res: RunResult, out_dir: Path, *, figures: bool = True, recording: bool = True) -> dict:
    """Write summary.json, the figures and the recording into ``out_dir``; return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(res)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        from tools import plots
        plots.write_figures(res, out_dir)
    if recording:
        from companion import recorder
        recorder.record_run(res, out_dir / "recording.rrd")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.run_scenario", description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path, help="config/scenarios/*.toml")
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument("--config", type=Path, default=None, help="companion settings (default config/companion.toml)")
    ap.add_argument("--centralized", action="store_true", help="solve eq. 11 for all vessels at once")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-recording", action="store_true")
    args = ap.parse_args(argv)
    try:
        check_output_dir(args.out, "--out")
    except BAD_INPUT as exc:
        return report_bad_input(ap.prog, exc)
    try:
        scenario = load_scenario(args.scenario)
        settings = load_settings(args.config) if args.config else load_settings()
        for v in scenario.vessel:
            load_vessel(v.model)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.centralized:
        from dataclasses import replace
        settings = replace(settings, guidance=replace(settings.guidance, form="centralized"))
    res = run(scenario, settings)
    summary = write_outputs(res, args.out, figures=not args.no_figures, recording=not args.no_recording)
    verdict = "PASS" if passed(summary) else "FAIL"
    print(f"{scenario.name}: {verdict} min separation {summary['min_separation_m']:.3f} m, "
          f"collisions {summary['collisions']}, sim {summary['sim_time_s']:.1f} s in {res.wall_s:.2f} s "
          f"({summary['realtime_factor']:.0f}x) -> {args.out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
