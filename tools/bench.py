"""Performance figures as one JSON object of medians and p99s (microseconds unless named).

    python -m tools.bench [--quick] [--out FILE.json]

Keys: qp_us.<backend>.<k>.{median,p99} (decentralized eq. 11 with k obstacle rows),
centralized_us.<backend>.<N>.{median,p99}, allocation_us.{median,p99} (one call on the inputs
the pilot gave it in paper Case 2, warm-started from the replay's previous call as the pilot does), allocation_random_walk_us (a random walk of mostly
saturated tau, the hard end), step_us.{median,p99} (one vessel's whole pilot step),
realtime_factor_case2, and, when their tools are present, companion_cycle_us.<contacts>.{median,p99}
(this thread's CPU time of one control cycle of the node's code in this process, tools.companion_bench.
cycles_in_process; ``over_mavlink``: the companion as its own process) and recorder_log_cycle_us.{median,p99}.

``previous`` holds the same figures for the previous code path (the SQP allocation,
`companion.control.allocation_sqp`, in the pilot, one RK4 call per vessel in the world, and daqp for the
avoidance QPs, which runs avoid_cones' Python loop), measured in the same run; ``step_daqp_us`` is the
new step with daqp instead of the planar QP and its compiled cone loop;
``allocation_uncompiled_us`` is the new allocation run by CPython (NUMBA_DISABLE_JIT=1)
instead of numba: why it is compiled. ``allocation_us.cpu`` is the same calls' thread CPU time (its p99 leaves out preemption by
other processes). ``ratios`` divides by one daqp avoidance QP at k = 20 (median), the
unit of issue 14's goals, and gives new / previous speed-ups. Run it on a quiet machine:
the figures are wall-clock.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.control import allocation, allocation_sqp
from companion.guidance.avoidance import avoid, avoid_centralized
from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, PilotParams, pilot_step
from companion.qp import BACKENDS
from companion.scenario import load_scenario
from companion.settings import load_settings
from companion.vessel import load_vessel


def _stats(samples_us: list[float]) -> dict:
    a = np.asarray(samples_us)
    return {"median": round(float(np.median(a)), 2), "p99": round(float(np.percentile(a, 99)), 2)}




def random_obstacles(rng, k: int) -> list[Obstacle]:
    """k obstacles around the origin, outside the own disc, mostly nearby (half of them active)."""
    obs = []
    while len(obs) < k:
        p = rng.uniform(-25, 25, 2)
        if np.hypot(*p) > 8.0:
            obs.append(Obstacle(str(len(obs)), p, rng.uniform(-0.4, 0.4, 2), 3.5, 2.0))
    return obs


def bench_qp(n: int, rng) -> dict:
    out = {}
    for backend in BACKENDS:
        out[backend] = {}
        for k in (1, 5, 20, 100):
            if backend == "proxsuite" and k == 100:
                # one of ten random k = 100 instances took 119 s here (tight tolerances + duality-gap check)
                out[backend][str(k)] = "skipped: single solves of minutes seen"
                continue
            n_cases = 50 if backend == "proxsuite" else min(n, 200)
            cases = [(rng.uniform(-0.4, 0.4, 2), random_obstacles(rng, k)) for _ in range(n_cases)]
            # timing the solver call alone: the QP as the pilot builds it, solve_us measured inside
            samples = []
            reps = 1 if backend == "proxsuite" else max(1, n // len(cases))
            for U, obs in cases:
                for _ in range(reps):
                    samples.append(avoid(U, np.zeros(2), 3.5, obs, h_s=6.0, margin_m=0.3, max_speed_mps=0.55,
                                         backend=backend).solve_us)
            out[backend][str(k)] = _stats(samples)
    return out


def bench_centralized(n: int, rng) -> dict:
    out = {}
    for backend in BACKENDS:
        if backend == "planar":
            continue    # 2N variables: solve_qp hands them to daqp
        out[backend] = {}
        for N in (4, 20):
            samples = []
            count = n if N == 4 else max(5, n // 20)
            for _ in range(min(count, 20) if backend == "proxsuite" else count):
                pos = rng.uniform(-20, 20, (N, 2))
                U = rng.uniform(-0.4, 0.4, (N, 2))
                samples.append(avoid_centralized(U, pos, np.full(N, 1.0), [], h_s=6.0, margin_m=0.3,
                                                 max_speed_mps=0.55, backend=backend).solve_us)
            out[backend][str(N)] = _stats(samples)
    return out


class PreviousAllocator:
    """The previous allocation (SQP, its own slack weight of 1e6) behind the Allocator interface."""

    def __init__(self, actuators, settings):
        self.actuators, self.settings = actuators, replace(settings, slack_weight=1.0e6)

    def allocate(self, tau_body, azimuth_prev_rad, warm=None):
        return allocation_sqp.allocate(self.actuators, self.settings, tau_body, azimuth_prev_rad)   # no warm start


@contextlib.contextmanager
def previous_code_path():
    """Run the pilot and the in-process world as the previous code did (for side-by-side figures)."""
    import tools.run_scenario as run_scenario
    from companion import pilot
    from sim_bridge import world
    saved = pilot.Allocator, run_scenario.step_world
    pilot.Allocator = PreviousAllocator
    run_scenario.step_world = getattr(world, "step_world_previous", world.step_world)
    try:
        yield
    finally:
        pilot.Allocator, run_scenario.step_world = saved


def bench_allocation(n: int, rng, make=allocation.Allocator) -> dict:
    vc = load_vessel("cybership2")
    alloc = make(vc.actuator, vc.allocation)
    az = np.zeros(len(vc.actuator))
    taus = np.cumsum(rng.normal(0, 0.15, (n, 3)), axis=0).clip(-2, 2)  # a slowly varying command
    samples, r = [], None
    for tau in taus:
        t0 = time.perf_counter()
        r = alloc.allocate(tau, az, warm=r)     # as the pilot calls it: from its previous call's result
        samples.append((time.perf_counter() - t0) * 1e6)
        az = r.azimuth_rad
    return _stats(samples)


_UNCOMPILED = """
import json, time, numpy as np
from companion.control.allocation import Allocator
from companion.vessel import load_vessel
vc = load_vessel("cybership2")
alloc = Allocator(vc.actuator, vc.allocation)
out = []
for tau in np.random.default_rng(5).uniform(-2.0, 2.0, (%d, 3)):
    t0 = time.perf_counter()
    alloc.allocate(tau, np.zeros(3))
    out.append((time.perf_counter() - t0) * 1e6)
print(json.dumps(out))
"""


def bench_allocation_uncompiled(n: int = 20) -> dict:
    """The new allocation run by CPython (NUMBA_DISABLE_JIT=1, a child process), a few calls: why it is compiled."""
    import os
    import subprocess
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    done = subprocess.run([sys.executable, "-c", _UNCOMPILED % n], env=env, capture_output=True, text=True,
                          check=True, timeout=600)
    return _stats(json.loads(done.stdout.strip().splitlines()[-1]))


PREVIOUS_QP_BACKEND = "daqp"    # the avoidance QPs' backend before the planar one (issue 14)


def with_qp_backend(settings, backend: str):
    """The settings with another avoidance QP backend."""
    return replace(settings, guidance=replace(settings.guidance, qp_backend=backend))


def bench_step(n: int, rng, settings=None) -> dict:
    settings = load_settings() if settings is None else settings
    p = PilotParams.build(settings, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    mem = PilotMemory()
    obs = [Obstacle("a", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 3.5, 2.0),
           Obstacle("b", np.array([4.0, 9.0]), np.array([0.0, -0.3]), 3.5, 2.0)]
    samples, cpu = [], []
    eta, nu, goal = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]), np.array([30.0, 0.0])
    for i in range(n):
        c0, t0 = time.thread_time_ns(), time.perf_counter()
        _out, mem = pilot_step(p, mem, eta, nu, obs, goal, i * 0.1)
        samples.append((time.perf_counter() - t0) * 1e6)
        cpu.append((time.thread_time_ns() - c0) * 1e-3)
    return {**_stats(samples), "cpu": _stats(cpu)}   # cpu: this thread's CPU time (the companion cycle's unit)


def case2(make=allocation.Allocator, settings=None, passes: int = 1) -> tuple[dict, dict]:
    """Real-time factor of paper Case 2 ({wall, cpu}: simulated seconds per wall second, and per
    second of this thread's CPU time, which a loaded machine's preemption does not inflate), and one
    allocation call timed on the exact inputs the pilot gave it there (each vessel's tau and
    previous azimuths, replayed in order). With ``passes`` > 1 the replay is repeated (the same calls: the
    allocator keeps no state) and ``cpu_best_of_<passes>`` is each call's least thread CPU time over the passes: the
    call's own cost, less what other processes' cache evictions add to it on a shared machine (the other
    figures are the first pass's)."""
    from tools.run_scenario import run
    c0 = time.thread_time()
    res = run(load_scenario("config/scenarios/paper_case2.toml"), load_settings() if settings is None else settings)
    cpu_s = time.thread_time() - c0
    vc = load_vessel("cybership2")
    alloc = make(vc.actuator, vc.allocation)
    samples, cpu, best = [], [], None
    for _ in range(passes):
        this = []
        for outs in res.outputs.values():
            az, warm = np.zeros(len(vc.actuator)), None
            for o in outs:
                c0, t0 = time.thread_time_ns(), time.perf_counter()
                warm = alloc.allocate(o.tau_body, az, warm=warm)    # warm-started from the replay's previous call
                wall_us, cpu_us = (time.perf_counter() - t0) * 1e6, (time.thread_time_ns() - c0) * 1e-3
                this.append(cpu_us)
                if best is None:
                    samples.append(wall_us)
                    cpu.append(cpu_us)
                az = o.allocation.azimuth_rad
        best = this if best is None else [min(a, b) for a, b in zip(best, this)]
    # this thread's CPU time as well: on a shared machine the wall-clock p99 is mostly preemption
    rtf = {"wall": round(res.t_s[-1] / res.wall_s, 1), "cpu": round(res.t_s[-1] / cpu_s, 1)}
    out = {**_stats(samples), "cpu": _stats(cpu)}
    if passes > 1:
        out[f"cpu_best_of_{passes}"] = _stats(best)
    return rtf, out


def ratios(result: dict) -> dict:
    """Issue 14's goals as ratios of this run's own figures."""
    qp = result["qp_us"]["daqp"]["20"]["median"]
    prev = result["previous"]
    return {
        "unit_qp_daqp_k20_median_us": qp,
        "planar_qp_k20_median_us": result["qp_us"]["planar"]["20"]["median"],   # the QP the step now uses
        "step_daqp_median_over_qp": round(result["step_daqp_us"]["median"] / qp, 2),
        "allocation_median_over_qp": round(result["allocation_us"]["median"] / qp, 2),
        "allocation_p99_over_qp": round(result["allocation_us"]["p99"] / qp, 2),
        "allocation_cpu_p99_over_qp": round(result["allocation_us"]["cpu"]["p99"] / qp, 2),
        # beside the goal: each call's least CPU time over three replays (what the machine's load adds, left out)
        "allocation_cpu_best_of_3_p99_over_qp": round(result["allocation_us"]["cpu_best_of_3"]["p99"] / qp, 2),
        "allocation_random_walk_median_over_qp": round(result["allocation_random_walk_us"]["median"] / qp, 2),
        "allocation_random_walk_p99_over_qp": round(result["allocation_random_walk_us"]["p99"] / qp, 2),
        "step_median_over_qp": round(result["step_us"]["median"] / qp, 2),
        "previous_allocation_median_over_qp": round(prev["allocation_us"]["median"] / qp, 2),
        "previous_step_median_over_qp": round(prev["step_us"]["median"] / qp, 2),
        "realtime_factor_over_previous": round(result["realtime_factor_case2"]["wall"]
                                               / prev["realtime_factor_case2"]["wall"], 2),
        "realtime_factor_cpu_over_previous": round(result["realtime_factor_case2"]["cpu"]
                                                   / prev["realtime_factor_case2"]["cpu"], 2),
        "realtime_factor_case2": result["realtime_factor_case2"],   # absolute, beside the ratio
        "allocation_speedup_over_previous": round(prev["allocation_us"]["median"] / result["allocation_us"]["median"], 1),
        "uncompiled_allocation_median_over_qp": round(result["allocation_uncompiled_us"]["median"] / qp, 1),
    }


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel before anything is timed: a first call's
    compile would otherwise land inside one figure (the world's RK4 inside the real-time factor)."""
    from sim_bridge.world import initial_world, models_for, step_world, step_world_previous
    from tools.run_scenario import obstacles_for
    scenario = load_scenario("config/scenarios/paper_case2.toml")
    models, world = models_for(scenario), initial_world(scenario)
    step_world(models, world, {}, 0.05)
    step_world_previous(models, world, {}, 0.05)
    bench_step(3, np.random.default_rng(0))
    p = PilotParams.build(load_settings(), load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    ship = world.ships[0]
    many = [replace(ob, ident=f"{ob.ident}.{i}") for i in range(5) for ob in obstacles_for(world, ship.name)]
    pilot_step(p, PilotMemory(), ship.eta, ship.nu, many, np.array([0.0, 0.0]), 0.0)   # 15: the array screens


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (about 1 minute)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    n = 1000 if args.quick else 5000
    warm_up()
    rng = np.random.default_rng(2024)
    result = {
        "qp_us": bench_qp(n, rng),
        "centralized_us": bench_centralized(n // 5, rng),
        "allocation_random_walk_us": bench_allocation(n, np.random.default_rng(7)),
        "step_us": bench_step(n, rng),
        "step_daqp_us": bench_step(n, np.random.default_rng(2024), with_qp_backend(load_settings(), "daqp")),
    }
    result["realtime_factor_case2"], result["allocation_us"] = case2(passes=3)
    result["allocation_uncompiled_us"] = bench_allocation_uncompiled()
    prev = {"allocation_random_walk_us": bench_allocation(n, np.random.default_rng(7), PreviousAllocator)}
    previous = with_qp_backend(load_settings(), PREVIOUS_QP_BACKEND)
    with previous_code_path():
        prev["step_us"] = bench_step(n, np.random.default_rng(2024), previous)
        prev["realtime_factor_case2"], prev["allocation_us"] = case2(PreviousAllocator, previous)
    result["previous"] = prev
    result["ratios"] = ratios(result)
    try:
        from tools import companion_bench
        result["companion_cycle_us"] = companion_bench.measure(quick=args.quick)
        for key, value in result["companion_cycle_us"]["ratios"].items():
            if key not in ("goals", "met"):
                result["ratios"][key] = value
    except ImportError:
        pass
    try:
        from tools import bench_recorder
        result["recorder_log_cycle_us"] = bench_recorder.measure(quick=args.quick)
    except ImportError:
        pass
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
