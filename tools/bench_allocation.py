"""Time `companion.control.allocation.allocate` on a realistic tau sequence; prints JSON.

    .venv/bin/python -m tools.bench_allocation [--n 5000] [--backend daqp]

The sequence is closed loop: Cybership II (config/vessels/cybership2.toml) driven by the PD
feedback-linearization controller (eq. 4, saturated at +-tau_max) around a 12 m square of
waypoints at 10 Hz, the allocated T(theta) f applied to the plant, azimuths warm-started from
the previous call as the companion does. Timing is wall time of each allocate call and,
since other processes share the cores, also this thread's CPU time (which excludes
preemption).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from companion.control.allocation import allocate
from companion.control.feedback_linearization import ControlSettings, pd_feedback_linearization
from companion.vessel import VesselModel, load_vessel, rk4_step

WAYPOINTS_NED_M = ((12.0, 0.0), (12.0, 12.0), (0.0, 12.0), (0.0, 0.0))
DT_S = 0.1
ARRIVE_M = 0.5


def bench_allocation(n: int, backend: str = "daqp", warm_forces: bool = True) -> dict:
    """Run n control steps; return timing (us) and allocation quality figures.

    ``warm_forces`` passes the previous forces back (``force_prev_n``) as well as the azimuths.
    """
    vc = load_vessel("cybership2")
    model = VesselModel.from_config(vc)
    ctrl = ControlSettings()
    acts, alloc = vc.actuator, vc.allocation
    eta, nu = np.zeros(3), np.zeros(3)
    az = np.zeros(len(acts))
    force = np.zeros(len(acts))
    wp = 0
    wall_us, cpu_us, qp_us, iters, resid = [], [], [], [], []
    statuses: dict[str, int] = {}
    max_turn_deg = 0.0
    for _ in range(n):
        tn, te = WAYPOINTS_NED_M[wp]
        if math.hypot(tn - eta[0], te - eta[1]) < ARRIVE_M:
            wp = (wp + 1) % len(WAYPOINTS_NED_M)
            tn, te = WAYPOINTS_NED_M[wp]
        eta_ref = np.array([tn, te, math.atan2(te - eta[1], tn - eta[0])])
        tau, _ = pd_feedback_linearization(model, eta, nu, eta_ref, ctrl.omega_near_radps, ctrl)
        c0, t0 = time.thread_time_ns(), time.perf_counter()
        res = allocate(acts, alloc, tau, az, backend=backend, force_prev_n=force if warm_forces else None)
        wall_us.append((time.perf_counter() - t0) * 1e6)
        cpu_us.append((time.thread_time_ns() - c0) * 1e-3)
        qp_us.append(res.solve_us)
        iters.append(res.iterations)
        resid.append(float(np.linalg.norm(res.residual)))
        statuses[res.status] = statuses.get(res.status, 0) + 1
        max_turn_deg = max(max_turn_deg, float(np.degrees(np.max(np.abs(res.azimuth_rad - az)))))
        az, force = res.azimuth_rad, res.force_n
        eta, nu = rk4_step(model, eta, nu, res.tau_achieved, DT_S)
    w = np.asarray(wall_us)
    r = np.asarray(resid)
    return {
        "n": n,
        "backend": backend,
        "warm_forces": warm_forces,
        "allocate_median_us": round(float(np.median(w)), 1),
        "allocate_p99_us": round(float(np.percentile(w, 99)), 1),
        "allocate_max_us": round(float(w.max()), 1),
        "allocate_cpu_median_us": round(float(np.median(cpu_us)), 1),
        "allocate_cpu_p99_us": round(float(np.percentile(cpu_us, 99)), 1),
        "qp_total_median_us": round(float(np.median(qp_us)), 1),
        "iterations_mean": round(float(np.mean(iters)), 2),
        "residual_norm_median": float(np.median(r)),
        "fraction_residual_above_1e-6": round(float(np.mean(r > 1e-6)), 4),
        "max_turn_per_call_deg": round(max_turn_deg, 6),
        "statuses": statuses,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_allocation", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--backend", default="daqp")
    ap.add_argument("--cold-forces", action="store_true", help="pass only the previous azimuths")
    args = ap.parse_args(argv)
    print(json.dumps(bench_allocation(args.n, args.backend, warm_forces=not args.cold_forces), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
