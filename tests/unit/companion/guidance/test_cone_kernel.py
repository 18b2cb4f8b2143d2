"""The compiled velocity-obstacle QP (companion.guidance.cone_kernel) against avoid_cones' Python loop."""

import math

import numpy as np
import pytest

from companion.guidance import avoidance as av
from companion.guidance import cone_kernel
from companion.obstacle import Obstacle

rng = np.random.default_rng(23)


def _scene(k, spread=25.0):
    obs = []
    while len(obs) < k:
        p = rng.uniform(-spread, spread, 2)
        if np.hypot(*p) > 2.0:
            obs.append(Obstacle(f"c{len(obs)}", p, rng.uniform(-0.9, 0.9, 2), 3.5, 2.0))
    return obs


def _both(U, obs, monkeypatch, **kw):
    kw = {"horizon_s": 25.0, "h_s": 6.0, "margin_m": 0.3, "max_speed_mps": 0.55, "backend": "planar", **kw}
    compiled = av.avoid_cones(U, np.zeros(2), 3.5, obs, **kw)
    with monkeypatch.context() as m:
        m.setattr(av, "COMPILED_CONES", False)
        python = av.avoid_cones(U, np.zeros(2), 3.5, obs, **kw)
    return compiled, python


def _same(a, b):
    assert (a.result.status, a.result.fallback, a.result.active_constraints, a.sides, a.departed, a.unavoidable) == \
        (b.result.status, b.result.fallback, b.result.active_constraints, b.sides, b.departed, b.unavoidable)
    assert np.max(np.abs(a.result.vel_ned_mps - b.result.vel_ned_mps)) < 1e-14


def test_random_scenes_give_the_python_loops_answer(monkeypatch):
    """Sides asked, stand-on (radial) contacts, departure costs, biting contacts with up to 3 choices each."""
    kinds = {"optimal": 0, "fallback": 0, "changed edge": 0, "departed": 0}
    for trial in range(1000):
        obs = _scene(int(rng.integers(0, 8)) if trial % 4 else int(rng.integers(8, 30)))
        U = rng.uniform(-0.55, 0.55, 2)
        sides = {ob.ident: ("port", "starboard", None)[int(rng.integers(0, 3))] for ob in obs}
        radial = frozenset(ob.ident for ob in obs if rng.uniform() < 0.15)
        cost = {ob.ident: float(rng.choice([0.0, 0.01, 0.04])) for ob in obs if rng.uniform() < 0.5}
        a, b = _both(U, obs, monkeypatch, sides=sides, radial=radial, departure_cost=cost,
                     margin_m=float(rng.choice([0.3, 1.0])))
        _same(a, b)
        kinds["fallback" if b.result.fallback else "optimal"] += 1
        kinds["changed edge"] += any(b.sides.get(i) not in (None, sd) for i, sd in sides.items())
        kinds["departed"] += bool(b.departed)
    assert min(kinds.values()) > 20, kinds      # every branch of the choice was exercised


def test_the_kernel_answers_most_problems_itself(monkeypatch):
    """Not a test that the Python loop agrees with itself: the kernel's own answer is taken (no hand-back)."""
    calls = []
    real = cone_kernel.cone_qp

    def spy(*args):
        out = real(*args)
        calls.append(out[0])
        return out

    monkeypatch.setattr(cone_kernel, "cone_qp", spy)
    for _ in range(200):
        obs = _scene(int(rng.integers(1, 6)))
        av.avoid_cones(rng.uniform(-0.5, 0.5, 2), np.zeros(2), 3.5, obs, sides={}, horizon_s=25.0, h_s=6.0,
                       margin_m=0.3, max_speed_mps=0.55, backend="planar")
    assert len(calls) == 200 and calls.count(0) > 100 and cone_kernel.HAND_BACK not in calls


@pytest.mark.parametrize("offset", [0.0, 1e-13, -1e-13])
def test_a_contact_on_the_disc_edge_is_handed_back(monkeypatch, offset):
    """dist = R + 1e-9 (the disc test's threshold) to within rounding: the Python loop decides."""
    R = 3.5 + 3.5 + 0.3
    d = R + 1e-9 + offset
    ob = Obstacle("edge", np.array([d * math.cos(0.3), d * math.sin(0.3)]), np.array([-0.2, 0.0]), 3.5, 2.0)
    out = np.empty(3)
    _sd, _threat, tie = cone_kernel._row(0.0, 0.0, 3.5, ob.pos_ned_m[0], ob.pos_ned_m[1], -0.2, 0.0, 3.5, 0.3, 0.0,
                                         25.0, 0.3, 6.0, cone_kernel.NO_SIDE, False, False, out)
    assert tie
    a, b = _both(np.array([0.3, 0.0]), [ob], monkeypatch, sides={})
    _same(a, b)


def test_other_backends_run_the_python_loop(monkeypatch):
    monkeypatch.setattr(cone_kernel, "cone_qp", None)     # would raise if called
    obs = _scene(3)
    r = av.avoid_cones(np.array([0.3, 0.1]), np.zeros(2), 3.5, obs, sides={}, horizon_s=25.0, h_s=6.0, margin_m=0.3,
                       max_speed_mps=0.55, backend="daqp")
    assert r.result.status in ("optimal",) or r.result.fallback


def test_the_packed_kernel_is_cone_qp_to_the_bit():
    """cone_qp_packed (the pilot's call: per-contact inputs and outputs in two arrays) against cone_qp on random
    problems: the same status, active count, V (bits), kept sides, changed edges and threat flags."""
    seen = {0: 0, 1: 0, "changed": 0, "radial": 0}
    for trial in range(1500):
        obs = _scene(int(rng.integers(1, 12)), spread=float(rng.choice([12.0, 25.0])))
        k = len(obs)
        P = np.array([ob.pos_ned_m for ob in obs])
        V = np.array([ob.vel_ned_mps for ob in obs])
        R = rng.uniform(2.0, 5.0, k)
        asked = rng.integers(-1, 2, k).astype(np.int64)
        cost = rng.choice([0.0, 0.01, 0.04], k)
        radial = rng.uniform(size=k) < 0.15
        U = rng.uniform(-0.55, 0.55, 2)
        own = rng.uniform(-1.0, 1.0, 2)
        args = (own[0], own[1], 3.5, U[0], U[1], 25.0, 6.0, float(rng.choice([0.3, 1.0])), 0.55,
                av.MAX_SIDE_CHOICES, av._OCT)
        x, side, changed, threat = np.empty(2), np.empty(k, np.int64), np.empty(k, np.bool_), np.empty(k, np.bool_)
        want = cone_kernel.cone_qp(P, V, R, radial, asked, cost, *args, x, side, changed, threat)
        per = np.concatenate([asked.astype(float), cost, radial.astype(float)])
        x2, flags = np.empty(2), np.empty(3 * k, np.int64)
        got = cone_kernel.cone_qp_packed(P, V, R, per, *args, x2, flags)
        assert got == want
        seen[want[0] if want[0] in seen else 1] += 1
        if want[0] == 0:
            assert x2.view(np.int64).tolist() == x.view(np.int64).tolist()
            assert flags[:k].tolist() == side.tolist()
            assert flags[k:2 * k].tolist() == changed.astype(int).tolist()
            assert flags[2 * k:].tolist() == threat.astype(int).tolist()
            seen["changed"] += bool(changed.any())
            seen["radial"] += bool(radial.any())
    assert min(seen.values()) > 5, seen
