"""The compiled twins of guidance code give the same numbers as the Python they stand in for.

The Python functions are the definitions (readable, tested by the rule tests); the numba kernels
are their hot-path copies. Equality is exact (==), not approximate: a 1-ulp difference in hypot is
handed back to Python by the kernel (a tie), so no decision differs.
"""

import math

import numpy as np

from companion.guidance import colregs
from companion.guidance.colregs import ColregsSettings, _alteration_rad, _alteration_rad_python, _clears_code


def _grid(settings):
    lo, hi, step = (math.radians(a) for a in (settings.min_alteration_deg, settings.max_alteration_deg,
                                              settings.alteration_step_deg))
    return lo, hi, step, int(math.floor((hi - lo) / step + 1e-9))


def test_that_the_compiled_alteration_search_equals_the_python_one_on_random_encounters():
    rng = np.random.default_rng(11)
    settings = ColregsSettings()
    lo, hi, step, n = _grid(settings)
    seen = set()
    for _ in range(3000):
        U = rng.uniform(-0.5, 0.5, 2)
        own = rng.uniform(-5, 5, 2)
        other = own + rng.uniform(-40, 40, 2)
        vel = rng.uniform(-1.2, 1.2, 2)
        radii = rng.uniform(4.0, 9.0)
        side = int(rng.choice([-1, 1]))
        astern = bool(rng.integers(2))
        got = _alteration_rad(settings, U, own, other, vel, radii, side, astern)
        want = _alteration_rad_python(settings, U, own, other, vel, radii, side, astern, lo, hi, step, n)
        assert got == want
        seen.add("min" if abs(want) == lo else "max" if abs(want) == hi else "refined")
    assert seen == {"min", "max", "refined"}  # the three exits of the search were all exercised


def test_that_a_clearance_tie_is_handed_back_to_python():
    settings = ColregsSettings()
    # own at rest, the other 10 m north and exactly radii + clearance east, crossing westward: the CPA
    # clearance is risk_clearance_m to the bit
    radii = 7.0
    e0 = radii + settings.risk_clearance_m
    assert _clears_code(0.0, 0.0, 0.0, 10.0, e0, 0.0, 0.0, 10.0, e0, -1.0, 0.0, radii, False,
                        settings.risk_tcpa_s, settings.risk_clearance_m) == -1
    assert _clears_code(0.0, 0.0, 0.0, 10.0, e0 + 0.01, 0.0, 0.0, 10.0, e0 + 0.01, -1.0, 0.0, radii, False,
                        settings.risk_tcpa_s, settings.risk_clearance_m) == 1
    assert _clears_code(0.0, 0.0, 0.0, 10.0, e0 - 0.01, 0.0, 0.0, 10.0, e0 - 0.01, -1.0, 0.0, radii, False,
                        settings.risk_tcpa_s, settings.risk_clearance_m) == 0
    lo, hi, step, n = _grid(settings)
    U, own, other, vel = np.zeros(2), np.zeros(2), np.array([10.0, e0]), np.array([-1.0, 0.0])
    assert colregs._alteration_search(0.0, 0.0, 0.0, 0.0, 10.0, e0, -1.0, 0.0, radii, 1, False, lo, hi, step, n,
                                      settings.risk_tcpa_s, settings.risk_clearance_m, 6)[1] is False
    assert _alteration_rad(settings, U, own, other, vel, radii, 1, False) == _alteration_rad_python(
        settings, U, own, other, vel, radii, 1, False, lo, hi, step, n)


def _stack(obs):
    return (np.array([ob.pos_ned_m for ob in obs], dtype=float).reshape(-1, 2),
            np.array([ob.vel_ned_mps for ob in obs], dtype=float).reshape(-1, 2),
            np.array([ob.disc_radius_m for ob in obs], dtype=float))


def _random_manoeuvre_scene(rng):
    from companion.obstacle import Obstacle
    own = rng.uniform(-5, 5, 2)
    own_vel = rng.uniform(-0.5, 0.5, 2)
    obs, roles = [], {}
    for j in range(int(rng.integers(1, 8))):
        vel = rng.uniform(-1.0, 1.0, 2)
        if rng.random() < 0.2:   # moving nearly as own: the stalled / running-alongside branch of _past
            vel = own_vel + rng.normal(0, 0.03, 2)
        obs.append(Obstacle(f"c{j}", own + rng.uniform(-40, 40, 2), vel, rng.uniform(2.0, 5.0), 1.5))
        roles[f"c{j}"] = str(rng.choice(["none", "head_on", "give_way", "stand_on", "stand_on_acting", "overtaking",
                                         "overtaken"]))
    if rng.random() < 0.1:
        own_vel = rng.normal(0, 0.005, 2)          # near rest: own speed below the running speed
    return own, own_vel, float(rng.uniform(-4, 4)), rng.uniform(-0.5, 0.5, 2), obs, roles, bool(rng.integers(2))


def test_that_the_compiled_manoeuvre_loop_equals_the_python_one_on_random_scenes(monkeypatch):
    rng = np.random.default_rng(12)
    settings = ColregsSettings()
    kept, statuses = 0, set()
    for _ in range(2000):
        own, own_vel, heading, U, obs, roles, slacken = _random_manoeuvre_scene(rng)
        args = (settings, U, own, own_vel, heading, obs, roles)
        kw = dict(own_disc_radius_m=3.5, slacken_for_port_crossers=slacken)
        with monkeypatch.context() as m:
            m.setattr(colregs, "COMPILED_MANOEUVRE", False)
            want = colregs.manoeuvre(*args, **kw)
        got = colregs.manoeuvre(*args, **kw, stacked=_stack(obs))
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype and got.shape == want.shape
        codes = np.array([colregs._MANOEUVRE_CODE.get(roles[ob.ident], 0) for ob in obs], dtype=np.int64)
        lo, hi, step, n = _grid(settings)
        turned, status = colregs._manoeuvre_turn(*U, *own, *own_vel, heading, *_stack(obs), codes, 3.5, slacken, lo,
                                                 hi, step, n, settings.risk_tcpa_s, settings.risk_clearance_m,
                                                 colregs._REFINE_ITERATIONS)
        if status >= 0:
            np.testing.assert_array_equal(turned, want)
        turn = U[0] * turned[1] - U[1] * turned[0]    # > 0: U turned clockwise (to starboard)
        statuses.add(status if status != 1 else ("starboard" if turn > 0 else "port"))
        kept += status != -1
    assert statuses >= {0, "starboard", "port"}   # no request, a starboard and a port (overtaking) answer
    assert kept >= 1990                          # the kernel's own answer nearly always (ties are rare)


def test_that_a_past_speed_tie_is_handed_back_to_the_python_loop(monkeypatch):
    from companion.obstacle import Obstacle
    settings = ColregsSettings()
    # relative speed exactly _PAST_RELATIVE_SPEED_MPS (0.03, 0.04 -> 0.05): numba's hypot may round it apart
    own_vel = np.array([0.3, 0.0])
    ob = Obstacle("c", np.array([20.0, 0.5]), own_vel + np.array([-0.03, -0.04]), 3.5, 2.0)
    lo, hi, step, n = _grid(settings)
    P, V, R = _stack([ob])
    assert colregs._manoeuvre_turn(0.3, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, P, V, R, np.array([3]), 3.5, True, lo, hi,
                                    step, n, settings.risk_tcpa_s, settings.risk_clearance_m, 6)[1] == -1
    with monkeypatch.context() as m:
        m.setattr(colregs, "COMPILED_MANOEUVRE", False)
        want = colregs.manoeuvre(settings, np.array([0.3, 0.0]), np.zeros(2), own_vel, 0.0, [ob], {"c": "head_on"})
    got = colregs.manoeuvre(settings, np.array([0.3, 0.0]), np.zeros(2), own_vel, 0.0, [ob], {"c": "head_on"},
                            stacked=(P, V, R))
    np.testing.assert_array_equal(got, want)
