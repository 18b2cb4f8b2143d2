"""tools.run_scenario.run: paper Case 2 to the bit as the numerics of e330b91 ran it, and the collector's freeze."""

import gc
import zlib

import numpy as np
import pytest

from companion import exact_hypot
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools.run_scenario import run

# crc32 over paper Case 2's whole history (every vessel's eta and velocity, every pilot output's floats as bits and
# its mode, roles, rules, messages, allocation and avoidance status) as e330b91 ran it on the project's machine
# (x86-64, CPython 3.11, its numpy and libm): the speed cuts since are to the bit (issue 14)
CASE2_DIGEST = (2333308312, 1652)


def _digest(res) -> tuple[int, int]:
    h = 0
    for name in sorted(res.eta):
        h = zlib.crc32(np.asarray(res.eta[name], np.float64).tobytes(), h)
        h = zlib.crc32(np.asarray(res.vel_ned[name], np.float64).tobytes(), h)
    for name in sorted(res.outputs):
        for o in res.outputs[name]:
            a = o.allocation
            floats = np.concatenate([o.desired_vel_ned_mps, o.target_vel_ned_mps, o.chosen_vel_ned_mps, o.eta_ref,
                                     o.tau_body, o.tau_unsat_body, a.force_n, a.azimuth_rad, a.tau_achieved,
                                     a.residual, a.multiplier,
                                     [o.nearest_separation_m, o.omega_radps, o.time_to_contact_s]])
            h = zlib.crc32(floats.astype(np.float64).tobytes(), h)
            v = o.avoidance
            h = zlib.crc32(repr((o.mode, o.nearest_id, dict(o.roles), dict(o.rules), o.unavoidable, o.messages,
                                 a.status, a.iterations, a.sign_pattern,
                                 None if v is None else (v.status, v.fallback, v.active_constraints, v.violation_m,
                                                         v.vel_ned_mps.tolist()))).encode(), h)
    return h, len(res.t_s)


@pytest.mark.skipif(not exact_hypot.EXACT, reason="another interpreter's hypot: not the pinned platform's numerics")
def test_that_paper_case2_runs_to_the_bit_as_before_the_speed_cuts():
    assert _digest(run(load_scenario("config/scenarios/paper_case2.toml"), load_settings())) == CASE2_DIGEST


def test_that_the_run_freezes_the_heap_before_it_for_its_length_only_and_leaves_a_callers_freeze():
    scenario, settings = load_scenario("config/scenarios/head_on.toml"), load_settings()
    seen = []
    assert gc.get_freeze_count() == 0
    run(scenario, settings, progress=lambda t: seen.append(gc.get_freeze_count()))
    assert seen and min(seen) > 0 and gc.get_freeze_count() == 0
    gc.freeze()   # a caller's own: neither added to nor undone
    try:
        mine = gc.get_freeze_count()
        seen.clear()
        run(scenario, settings, progress=lambda t: seen.append(gc.get_freeze_count()))
        # (the count is of live frozen objects: some die meanwhile, none are added)
        assert seen and max(seen) <= mine and 0 < gc.get_freeze_count() <= mine
    finally:
        gc.unfreeze()
