"""Performance figures as one JSON object of medians and p99s (microseconds unless named).

    python -m tools.bench [--quick] [--out FILE.json]

Keys: qp_us.<backend>.<k>.{median,p99} (decentralized eq. 11 with k obstacle rows),
centralized_us.<backend>.<N>.{median,p99}, allocation_us.{median,p99} (one call on the inputs
the pilot gave it in paper Case 2), allocation_random_walk_us (a random walk of mostly
saturated tau, the hard end), step_us.{median,p99}
(one vessel's whole pilot step), realtime_factor_case2, and, when their tools are present,
companion_cycle_us.<contacts>.{median,p99} and recorder_log_cycle_us.{median,p99}.
Run it on a quiet machine: the figures are wall-clock.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from companion.control.allocation import allocate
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


def bench_allocation(n: int, rng) -> dict:
    vc = load_vessel("cybership2")
    az = np.zeros(len(vc.actuator))
    taus = np.cumsum(rng.normal(0, 0.15, (n, 3)), axis=0).clip(-2, 2)  # a slowly varying command
    samples = []
    for tau in taus:
        t0 = time.perf_counter()
        r = allocate(vc.actuator, vc.allocation, tau, az)
        samples.append((time.perf_counter() - t0) * 1e6)
        az = r.azimuth_rad
    return _stats(samples)


def bench_step(n: int, rng) -> dict:
    settings = load_settings()
    p = PilotParams.build(settings, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    mem = PilotMemory()
    obs = [Obstacle("a", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 3.5, 2.0),
           Obstacle("b", np.array([4.0, 9.0]), np.array([0.0, -0.3]), 3.5, 2.0)]
    samples = []
    eta, nu, goal = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]), np.array([30.0, 0.0])
    for i in range(n):
        t0 = time.perf_counter()
        _out, mem = pilot_step(p, mem, eta, nu, obs, goal, i * 0.1)
        samples.append((time.perf_counter() - t0) * 1e6)
    return _stats(samples)


def case2() -> tuple[float, dict]:
    """Real-time factor of paper Case 2, and one allocation call timed on the exact inputs the
    pilot gave it there (each vessel's tau and previous azimuths, replayed in order)."""
    from tools.run_scenario import run
    res = run(load_scenario("config/scenarios/paper_case2.toml"), load_settings())
    vc = load_vessel("cybership2")
    samples = []
    for outs in res.outputs.values():
        az = np.zeros(len(vc.actuator))
        for o in outs:
            t0 = time.perf_counter()
            allocate(vc.actuator, vc.allocation, o.tau_body, az)
            samples.append((time.perf_counter() - t0) * 1e6)
            az = o.allocation.azimuth_rad
    return round(res.t_s[-1] / res.wall_s, 1), _stats(samples)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (about 1 minute)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    n = 1000 if args.quick else 5000
    rng = np.random.default_rng(2024)
    result = {
        "qp_us": bench_qp(n, rng),
        "centralized_us": bench_centralized(n // 5, rng),
        "allocation_random_walk_us": bench_allocation(n, rng),
        "step_us": bench_step(n, rng),
    }
    result["realtime_factor_case2"], result["allocation_us"] = case2()
    try:
        from tools import companion_bench
        result["companion_cycle_us"] = companion_bench.measure(quick=args.quick)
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
