"""companion.pilot's direct cone path (_cones_direct) against the general path it short-cuts (_grown_discs,
avoid_cones, avoidance._avoid_cones_compiled): every step is taken with DIRECT_CONES on and off from the same
memory, and outputs and memories must agree to the bit (the same kernel on the same arrays)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from companion import pilot
from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, pilot_step
from tests.pilot_cases import bits, pilot_params


def _same_avoidance(a, b):
    assert (a is None) == (b is None)
    if a is None:
        return
    assert (a.status, a.fallback, a.active_constraints, a.shore_first) == (b.status, b.fallback,
                                                                          b.active_constraints, b.shore_first)
    assert bits([a.violation_m]) == bits([b.violation_m])
    assert bits(a.vel_ned_mps) == bits(b.vel_ned_mps)


def _same(a, b, ma, mb):
    assert (a.mode, a.nearest_id, a.roles, a.rules, a.unavoidable, a.messages) == (
        b.mode, b.nearest_id, b.roles, b.rules, b.unavoidable, b.messages)
    assert list(a.rules) == list(b.rules)
    for f in ("desired_vel_ned_mps", "target_vel_ned_mps", "chosen_vel_ned_mps", "eta_ref", "tau_body",
              "tau_unsat_body"):
        assert bits(getattr(a, f)) == bits(getattr(b, f)), f
    _same_avoidance(a.avoidance, b.avoidance)
    assert list(ma.sides.items()) == list(mb.sides.items())       # latched sides, in the same order
    assert (ma.mode, ma.announced, ma.escape_fast) == (mb.mode, mb.announced, mb.escape_fast)
    assert bits(ma.azimuth_rad) == bits(mb.azimuth_rad)
    assert (ma.escape_vel is None) == (mb.escape_vel is None)
    if ma.escape_vel is not None:
        assert bits(ma.escape_vel) == bits(mb.escape_vel)


def _scene(rng, k):
    """k contacts converging on the origin from all round (some crossing, head-on, overtaking, faster), some with
    growing discs, a few zones and one repeated ident now and then."""
    obs = []
    for i in range(k):
        r, a = rng.uniform(8.0, 45.0), rng.uniform(-math.pi, math.pi)
        p = np.array([r * math.cos(a), r * math.sin(a)])
        speed = float(rng.choice([0.0, 0.2, 0.3, 0.45, 0.7]))
        c = math.atan2(-p[1], -p[0]) + rng.uniform(-0.6, 0.6)
        ident = f"zone:{i}" if rng.random() < 0.04 else f"mmsi:{300000000 + i}"
        growth = float(rng.choice([0.0, 0.0, 0.05, 0.3]))
        obs.append(Obstacle(ident, p, np.array([speed * math.cos(c), speed * math.sin(c)]), rng.uniform(2.5, 5.0),
                            2.0, 0.0, growth))
    if k >= 2 and rng.random() < 0.05:
        obs[1] = replace(obs[1], ident=obs[0].ident)
    return obs


@pytest.mark.parametrize("guidance", [{}, {"max_cpa_apart_later": True}, {"sensing_range_m": 25.0}])
def test_that_the_direct_cone_path_is_the_general_path_to_the_bit(monkeypatch, guidance):
    params = pilot_params(**guidance)
    rng = np.random.default_rng(1414 + len(str(guidance)))
    seen = {"direct": 0, "handed back": 0, "departed": 0, "stand on": 0, "grown": 0, "latched": 0}
    real = pilot._cones_direct

    def spy(*args):
        out = real(*args)
        seen["direct" if out is not None else "handed back"] += 1
        return out

    monkeypatch.setattr(pilot, "_cones_direct", spy)
    for case in range(40):
        k = int(rng.choice([1, 1, 2, 2, 3, 4, 6, 11, 12, 15]))
        obs0 = _scene(rng, k)
        eta = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
        goal = np.array([60.0 * math.cos(eta[2]), 60.0 * math.sin(eta[2])])
        nu = np.array([0.3, 0.0, 0.0])
        mem = PilotMemory()
        for i in range(60):
            obs = [Obstacle(o.ident, o.pos_ned_m + 1.0 * i * o.vel_ned_mps, o.vel_ned_mps, o.disc_radius_m, 2.0, 0.0,
                            o.disc_growth_mps) for o in obs0]
            t = 0.5 * i
            monkeypatch.setattr(pilot, "DIRECT_CONES", False)
            want, want_mem = pilot_step(params, mem, eta, nu, obs, goal, t)
            monkeypatch.setattr(pilot, "DIRECT_CONES", True)
            got, got_mem = pilot_step(params, mem, eta, nu, obs, goal, t)
            _same(got, want, got_mem, want_mem)
            seen["departed"] += any(r.startswith("2(b): departure") for r in want.rules.values())
            seen["stand on"] += any(r.startswith("17(a)(i)") for r in want.rules.values())
            seen["grown"] += want.avoidance is not None and any(o.disc_growth_mps > 0 for o in obs)
            seen["latched"] += bool(mem.sides) and want.avoidance is not None
            mem = want_mem
            if i % 7 == 3 and obs:   # a latch held as None (not what the pilot writes; the filter must still agree)
                mem = replace(mem, sides={**mem.sides, obs[-1].ident: None})
            eta = eta + 1.0 * np.array([want.chosen_vel_ned_mps[0], want.chosen_vel_ned_mps[1], 0.0])
            eta[2] = math.atan2(want.chosen_vel_ned_mps[1], want.chosen_vel_ned_mps[0]) \
                if np.hypot(*want.chosen_vel_ned_mps) > 0.05 else eta[2]
    assert seen["direct"] > 300 and min(seen.values()) > 0, seen


def test_that_the_general_path_runs_where_the_direct_one_does_not_apply(monkeypatch):
    """Another QP backend, the compiled cones off, 12 contacts or more, DIRECT_CONES off: _cones_direct is not asked."""
    def refuse(*a, **k):
        raise AssertionError("the direct cone path ran")

    obs = [Obstacle("a", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 3.5, 2.0),
           Obstacle("b", np.array([4.0, 9.0]), np.array([0.0, -0.3]), 3.5, 2.0)]
    many = [Obstacle(f"m{i}", np.array([9.0 + 3 * i, 1.0 + i]), np.array([-0.3, 0.0]), 3.5, 2.0) for i in range(12)]
    eta, nu, goal = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]), np.array([30.0, 0.0])
    monkeypatch.setattr(pilot, "_cones_direct", refuse)
    for params, contacts in ((pilot_params(qp_backend="daqp"), obs), (pilot_params(), many)):
        out, _m = pilot_step(params, PilotMemory(), eta, nu, contacts, goal, 0.0)
        assert out.avoidance is not None
    monkeypatch.setattr(pilot, "DIRECT_CONES", False)
    assert pilot_step(pilot_params(), PilotMemory(), eta, nu, obs, goal, 0.0)[0].avoidance is not None
    monkeypatch.setattr(pilot, "DIRECT_CONES", True)
    from companion.guidance import avoidance
    monkeypatch.setattr(avoidance, "COMPILED_CONES", False)
    assert pilot_step(pilot_params(), PilotMemory(), eta, nu, obs, goal, 0.0)[0].avoidance is not None
    monkeypatch.setattr(avoidance, "COMPILED_CONES", True)
    with pytest.raises(AssertionError, match="direct cone path ran"):
        pilot_step(pilot_params(), PilotMemory(), eta, nu, obs, goal, 0.0)
