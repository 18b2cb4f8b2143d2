"""Compile every numba kernel of the companion's control step once, before the first fix.

numba compiles a kernel at its first call, or loads it from its cache (``cache=True``, beside the source in
``__pycache__``). Left to itself, the first call of a guidance kernel comes at the first encounter: on a fresh
copy with no cache the 6-hour soak's first emergency step took 49.6 s of wall time on a loaded machine, a control
step stalled while a contact closed. ``python -m companion`` therefore calls :func:`compile_kernels` at start-up
(about 1 s from the cache, tens of seconds the first time), and the test session does the same.
"""

from __future__ import annotations

import importlib
import pkgutil
import time

import numpy as np


def compile_kernels() -> float:
    """Compile (or load) every kernel the pilot step, the allocation and the vessel model call; seconds taken."""
    t0 = time.perf_counter()
    from companion.control.allocation import allocate, allocator
    from companion.control.feedback_linearization import ControlSettings, pd_feedback_linearization
    from companion.control.pd_allocation import pd_allocate, pd_allocate_via
    from companion.guidance.avoidance import _OCT, avoid_cones, redundant_cutoffs
    from companion.guidance.cone_kernel import cone_qp_packed
    from companion.guidance.colregs import _alteration_search, _manoeuvre_turn, _manoeuvre_turn_into, _risk_screen
    from companion.obstacle import Obstacle
    from companion.exact_hypot import hypot
    from companion.pilot import _least_ttc, _plan_screen
    from companion.qp import solve_qp
    from companion.tracking import Report, Tracker, TrackingSettings, _predicted_discs, cog_sog_velocity
    from companion.vessel import (VesselModel, coriolis_damping_force, load_vessel, rk4_many, rk4_many_into, rk4_step,
                                  state_derivative)

    vc = load_vessel("cybership2")
    allocate(vc.actuator, vc.allocation, np.array([1.0, 0.2, 0.1]), np.zeros(len(vc.actuator)))
    model = VesselModel.from_config(vc)
    z = np.zeros(3)
    rk4_step(model, z, z, z, 0.05)
    state_derivative(model, z, z, z)
    coriolis_damping_force(model, z)
    pd_feedback_linearization(model, z, z, z, 1.0, ControlSettings())
    pd_allocate(model, z, z, z, 1.0, ControlSettings(), allocator(vc.actuator, vc.allocation),
                np.zeros(len(vc.actuator)))   # the pilot's one call of eq. 4 and eq. 6-7
    pd_allocate_via(model, z, z, z[:2], 0.5, 0.02, 1.0, ControlSettings(), allocator(vc.actuator, vc.allocation),
                    np.zeros(len(vc.actuator)))   # ... with the via point, where exact_hypot holds
    rk4_many(model.coeffs[None], model.M_inv[None], z[None], z[None], z[None], z[None], 0.05)
    rk4_many_into(model.coeffs[None], model.M_inv[None], z[None], z[None], z[None], z[None], 0.05, z[None].copy(),
                  z[None].copy())   # (the world's call)
    for side, astern in ((1, True), (-1, False)):
        _alteration_search(0.3, 0.0, 0.0, 0.0, 10.0, 3.0, -0.3, 0.0, 7.0, side, astern, 0.5, 1.5, 0.09, 11, 60.0, 3.0, 6)
    P, V, R = np.ones((2, 2)), np.zeros((2, 2)), np.ones(2)
    _risk_screen(P, V, R, 1.0, 0.0, 0.0, 0.1, 0.0, 60.0, 3.0, 0.05)
    _manoeuvre_turn(0.3, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, P, V, R, np.ones(2, dtype=np.int64), 1.0, True, 0.26, 1.0,
                     0.09, 8, 60.0, 3.0, 6)
    _manoeuvre_turn_into(np.empty(2), 0.3, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, P, V, R, np.ones(2, dtype=np.int64), 1.0, True,
                         0.26, 1.0, 0.09, 8, 60.0, 3.0, 6)   # (manoeuvre's call)
    _least_ttc(P, V, R, 1.0, 0.0, 0.0, 0.1, 0.0, 0.2, 0.0)
    hypot(3.0, 4.0)
    _plan_screen(P, V, R, 1.0, 0.0, 0.0, 0.1, 0.0, 9.0, 0.0, 100.0, 0.3, 10.0, True, 0.2, np.empty((6, 2)))
    redundant_cutoffs(np.zeros(2), np.zeros(2), 1.0, [], radial=frozenset(), horizon_s=25.0, margin_m=1.0,
                      max_speed_mps=0.5, stacked=(P, V, R))
    near = Obstacle("w", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 1.0, 0.5)
    avoid_cones(np.array([0.3, 0.0]), np.zeros(2), 1.0, [near], sides={}, horizon_s=25.0, h_s=6.0, margin_m=0.3,
                max_speed_mps=0.5, backend="planar")   # the planar QP and the compiled cone QP
    cone_qp_packed(P, V, R, np.array([-1.0, -1.0, 0.01, 0.01, 0.0, 0.0]), 0.0, 0.0, 1.0, 0.3, 0.0, 25.0, 6.0, 0.3, 0.5,
                   3, _OCT, np.empty(2), np.empty(6, np.int64))   # ... as the pilot calls it (pilot._cones_direct)
    solve_qp(np.eye(2), np.zeros(2), np.eye(2), -np.ones(2), np.ones(2), backend="planar")   # the pilot's own QPs
    _predicted_discs(np.zeros((1, 4)), np.zeros((1, 16)), np.zeros(1), np.zeros(1), 0.01, 2.0)   # the node's tracks, each cycle
    tracker = Tracker(TrackingSettings())     # each report's compiled Kalman gate and update (_gate_update)
    vel, cov = cog_sog_velocity(0.5, 0.3, 0.05, 0.1)
    for t_s, v in ((0.0, vel), (1.0, vel), (2.0, None)):
        tracker.update(Report("w", t_s, np.array([20.0 + 0.3 * t_s, 0.0]), v, 5.0, 2.0,
                              vel_cov_ned_mps2=None if v is None else cov))
    return time.perf_counter() - t0


def signatures() -> dict[str, frozenset[str]]:
    """The compiled signatures of every numba kernel of the companion package, by ``module.name``."""
    import companion
    from numba.core.registry import CPUDispatcher

    out = {}
    for info in pkgutil.walk_packages(companion.__path__, "companion."):
        if info.name.endswith("__main__"):
            continue
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == info.name:
                out[f"{info.name}.{name}"] = frozenset(map(str, obj.signatures))
    return out
