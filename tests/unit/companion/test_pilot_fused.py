"""companion.pilot's fused plan screen (_plan_screen, on exact_hypot) against the Python code it replaces.

Every scene is stepped with FUSED_PLAN on and off from the same memory, and the plans and outputs must agree to
the bit: the kernel is the Python's operations in their order with CPython's own hypot, so nothing may round apart.
"""

import math

import numpy as np
import pytest

from companion import exact_hypot, pilot
from companion.guidance import colregs
from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, pilot_step, plan_velocity
from tests.pilot_cases import bits, pilot_params

pytestmark = pytest.mark.skipif(not exact_hypot.EXACT, reason="this interpreter's math.hypot is not CPython 3.11's")


def _scene(rng, k, reach):
    obs = []
    for i in range(k):
        r = reach * rng.uniform(0.05, 1.6) if rng.random() > 0.1 else rng.uniform(0.0, 6.0)   # a few overlapping
        a = rng.uniform(-math.pi, math.pi)
        speed = rng.choice([0.0, 0.02, 0.05, rng.uniform(0.1, 0.9), rng.uniform(0.45, 0.65)])
        c = rng.uniform(-math.pi, math.pi)
        ident = f"zone:{i}" if rng.random() < 0.05 else f"mmsi:{300000000 + i}"
        obs.append(Obstacle(ident, np.array([r * math.cos(a), r * math.sin(a)]),
                            np.array([speed * math.cos(c), speed * math.sin(c)]), rng.uniform(0.5, 6.0), 2.0))
    return obs


def _same_plan(a, b, pos=None, heading=0.0):
    assert (a.mode, a.nearest_id, a.roles, a.margin_m, a.faster) == (b.mode, b.nearest_id, b.roles, b.margin_m, b.faster)
    assert [ob.ident for ob in a.obstacles] == [ob.ident for ob in b.obstacles]
    assert bits([a.nearest_separation_m, a.time_to_contact_s]) == bits([b.nearest_separation_m, b.time_to_contact_s])
    assert bits(a.target_vel_ned_mps) == bits(b.target_vel_ned_mps)
    assert bits(a.desired_vel_ned_mps) == bits(b.desired_vel_ned_mps)
    ca, cb = a.colregs_memory.contacts, b.colregs_memory.contacts
    assert list(ca) == list(cb)
    for i in ca:
        assert (ca[i].role, ca[i].acting, bits([ca[i].since_s, ca[i].dcpa_at_start_m])) == (
            cb[i].role, cb[i].acting, bits([cb[i].since_s, cb[i].dcpa_at_start_m]))
        assert (ca[i].slow_since_s, ca[i].slow_vel_ned_mps) == (cb[i].slow_since_s, cb[i].slow_vel_ned_mps)
    if a.bearings is not None:   # the fused plan's relative bearings: colregs.relative_bearing_rad's
        want = [colregs.relative_bearing_rad(pos, heading, ob.pos_ned_m) for ob in a.obstacles]
        assert bits(a.bearings) == bits(want)
        assert all(b == b for b in a.bearings)
    assert (a.stacked is None) == (b.stacked is None)
    if a.stacked is not None:
        for x, y in zip(a.stacked, b.stacked):
            assert bits(x) == bits(y)


def _same_out(a, b):
    assert (a.mode, a.nearest_id, a.roles, a.rules, a.unavoidable, a.messages) == (
        b.mode, b.nearest_id, b.roles, b.rules, b.unavoidable, b.messages)
    for f in ("desired_vel_ned_mps", "target_vel_ned_mps", "chosen_vel_ned_mps", "eta_ref", "tau_body",
              "tau_unsat_body"):
        assert bits(getattr(a, f)) == bits(getattr(b, f)), f
    assert bits([a.nearest_separation_m, a.time_to_contact_s]) == bits([b.nearest_separation_m, b.time_to_contact_s])


HOLD = {"colregs": {"stopped_role_hold_s": 30.0}}   # the role hold (the default): contacts slowed below static keep roles
NO_HOLD = {"colregs": {"stopped_role_hold_s": 0.0}}  # without it (the paper's layer): they lose them at once


@pytest.mark.parametrize("guidance", [{}, {"trigger": "distance"}, {"method": "paper"}, {"sensing_range_m": 25.0}, HOLD,
                                      NO_HOLD],
                         ids=["default", "distance_trigger", "paper", "range_25", "role_hold", "no_role_hold"])
def test_that_the_fused_plan_is_the_python_plan_to_the_bit_on_random_scenes(monkeypatch, guidance):
    params = pilot_params(**guidance)
    g = params.settings.guidance
    rng = np.random.default_rng(140 + len(str(guidance)))
    fused_used = slow_held = 0
    for case in range(120):
        k = int(rng.choice([0, 1, 2, 3, 5, 8, 13, 20, 39, 40, 75, 200]))
        obs = _scene(rng, k, g.sensing_range_m)
        eta = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)])
        vel = rng.uniform(-0.6, 0.6, 2) * (0.0 if case % 17 == 0 else 1.0)
        goal = eta[:2] + (rng.uniform(-80, 80, 2) if case % 13 else rng.uniform(-1e-10, 1e-10, 2))
        mem = PilotMemory()
        for step in range(3):    # the second and third steps from the first one's memory (roles held, latches)
            t = 0.1 * step
            monkeypatch.setattr(pilot, "FUSED_PLAN", False)
            want = plan_velocity(params, mem, eta, vel, obs, goal, t)
            monkeypatch.setattr(pilot, "FUSED_PLAN", True)
            got = plan_velocity(params, mem, eta, vel, obs, goal, t)
            _same_plan(got, want, eta[:2], float(eta[2]))
            fused_used += bool(obs)
            assert (got.bearings is not None) == bool(obs) and want.bearings is None
            mem = PilotMemory(want.mode, None, want.colregs_memory, {}, frozenset(), None,
                              frozenset(ob.ident for ob, f in zip(want.obstacles, want.faster or ()) if f))
            for ob in obs:   # everyone moves on a little
                ob.pos_ned_m[:] = ob.pos_ned_m + 0.5 * ob.vel_ned_mps
            if guidance is HOLD or guidance is NO_HOLD:
                # every other contact reads nearly stopped from the second step on, then again
                for ob in obs[::2]:
                    ob.vel_ned_mps[:] = ob.vel_ned_mps * (0.02 if step == 0 else 0.5)
                slow_held += sum(c.slow_since_s is not None for c in want.colregs_memory.contacts.values())
    assert fused_used > 200
    assert guidance is not HOLD or slow_held > 20   # the hold's memory was compared, not only its absence


def test_that_whole_steps_agree_to_the_bit_along_an_encounter(monkeypatch):
    params = pilot_params()
    obs0 = [Obstacle("a", np.array([45.0, 2.0]), np.array([-0.3, 0.0]), 3.5, 2.0),
            Obstacle("b", np.array([30.0, 40.0]), np.array([0.0, -0.3]), 3.5, 2.0),
            Obstacle("c", np.array([-40.0, 0.5]), np.array([0.6, 0.0]), 3.5, 2.0)]   # faster than us, from astern
    outs = {}
    for fused in (False, True):
        monkeypatch.setattr(pilot, "FUSED_PLAN", fused)
        mem = PilotMemory()
        eta, nu, goal = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]), np.array([60.0, 0.0])
        seq = []
        for i in range(900):
            obs = [Obstacle(o.ident, o.pos_ned_m + 0.1 * i * o.vel_ned_mps, o.vel_ned_mps, 3.5, 2.0) for o in obs0]
            out, mem = pilot_step(params, mem, eta, nu, obs, goal, 0.1 * i)
            seq.append(out)
            eta = eta + 0.1 * np.array([out.chosen_vel_ned_mps[0], out.chosen_vel_ned_mps[1], 0.0])
        outs[fused] = seq
    modes = {o.mode for o in outs[True]}
    assert {"colregs", "free"} <= modes, modes
    assert any(o.avoidance is not None for o in outs[True])
    for a, b in zip(outs[True], outs[False]):
        _same_out(a, b)


def test_that_the_python_plan_runs_where_the_hypot_check_failed(monkeypatch):
    """FUSED_PLAN false (exact_hypot.EXACT false at import): _plan_screen is not called and the answer is the same."""
    params = pilot_params()
    obs = [Obstacle("a", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 3.5, 2.0)]
    eta, vel, goal = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0]), np.array([30.0, 0.0])
    want = plan_velocity(params, PilotMemory(), eta, vel, obs, goal, 0.0)

    def refuse(*a, **k):
        raise AssertionError("the fused screen ran without the hypot check")

    monkeypatch.setattr(pilot, "FUSED_PLAN", False)
    monkeypatch.setattr(pilot, "_plan_screen_fused", refuse)
    _same_plan(plan_velocity(params, PilotMemory(), eta, vel, obs, goal, 0.0), want)
    monkeypatch.setattr(pilot, "FUSED_PLAN", True)
    with pytest.raises(AssertionError, match="fused screen ran"):
        plan_velocity(params, PilotMemory(), eta, vel, obs, goal, 0.0)


def test_that_the_module_takes_the_fused_path_only_when_the_check_passed():
    assert pilot.FUSED_PLAN is exact_hypot.EXACT
