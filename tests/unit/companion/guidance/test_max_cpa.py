"""max_cpa_velocity on arrays against the scalar definition, velocity by velocity (issue 13: its Python
loop of 146 velocities x k contacts made a cycle under a forged-contact attack ~45 ms)."""

import math

import numpy as np
import pytest

from companion.guidance.avoidance import _separation_within_m, max_cpa_velocity
from companion.obstacle import Obstacle
from companion.zones import ZONE_IDENT_PREFIX


def separation_from_m(own, v, ob, radii, t0, t1):
    """Least disc separation over [t0, t1] at constant velocities: the closest approach time clamped to it."""
    r, w = ob.pos_ned_m - own, ob.vel_ned_mps - v
    ww = float(w @ w)
    t = t0 if ww < 1e-12 else min(t1, max(t0, -float(r @ w) / ww))
    return float(np.hypot(*(r + w * t))) - radii


def scalar_max_cpa(U, own, own_R, obstacles, max_speed_mps, horizon_s, apart_later=False, leximin=0):
    """The definition, one velocity and one contact at a time (``apart_later``: ties then to the least separation
    over the horizon's second half, up to 0; it decides only when every velocity overlaps; ``leximin``: then to the
    next worst separations, that many, each to the cm)."""
    cands = [np.zeros(2), np.asarray(U, float)]
    for k in range(48):
        a = 2.0 * math.pi * k / 48
        for f in (1.0, 0.66, 0.33):
            cands.append(f * max_speed_mps * np.array([math.cos(a), math.sin(a)]))
    best, best_key, best_sep = None, None, -math.inf
    for v in cands:
        seps = [(_separation_within_m(own, v, ob, own_R + ob.disc_radius_m, horizon_s),
                 ob.ident.startswith(ZONE_IDENT_PREFIX)) for ob in obstacles]
        later = [d if z else separation_from_m(own, v, ob, own_R + ob.disc_radius_m, 0.5 * horizon_s, horizon_s)
                 for (d, z), ob in zip(seps, obstacles)]
        sep = min((d for d, _ in seps), default=math.inf)
        shore = min((min(d, 0.0) for d, z in seps if z), default=0.0)
        rest = tuple(round(d, 2) for d in sorted(d for d, _ in seps)[1:1 + leximin]) if len(seps) > 1 else ()
        key = (round(shore, 2), round(sep, 2), round(min(min(later, default=math.inf), 0.0), 2) if apart_later else 0.0,
               *rest, -float(np.hypot(*(v - U))))
        if best_key is None or key > best_key:
            best, best_key, best_sep = v, key, sep
    return best, best_sep


@pytest.mark.parametrize("apart_later,leximin", [(False, 0), (True, 0), (False, 3), (True, 3)])
def test_that_the_array_max_cpa_picks_the_same_velocity_as_the_scalar_definition(apart_later, leximin):
    rng = np.random.default_rng(0)
    for _ in range(80):
        obs = []
        for i in range(int(rng.integers(0, 40))):
            zone = rng.random() < 0.15
            pos = rng.uniform(-30, 30, 2) if rng.random() < 0.8 else np.zeros(2)   # some right on us
            vel = np.zeros(2) if (zone or rng.random() < 0.2) else rng.uniform(-3, 3, 2)
            obs.append(Obstacle(ident=(ZONE_IDENT_PREFIX + f"z{i}") if zone else f"mmsi:{i}", pos_ned_m=pos,
                                vel_ned_mps=vel, disc_radius_m=float(rng.uniform(0.5, 20)), hull_radius_m=0.5))
        U = rng.uniform(-1.5, 1.5, 2) if rng.random() < 0.9 else np.zeros(2)
        own = rng.uniform(-2, 2, 2)
        v_max, horizon = float(rng.uniform(0.5, 3)), float(rng.uniform(5, 60))
        want_v, want_sep = scalar_max_cpa(U, own, 1.5, obs, v_max, horizon, apart_later, leximin)
        got_v, got_sep = max_cpa_velocity(U, own, 1.5, obs, max_speed_mps=v_max, horizon_s=horizon,
                                          apart_later=apart_later, leximin=leximin)
        np.testing.assert_array_equal(got_v, want_v)
        assert got_sep == want_sep or abs(got_sep - want_sep) <= 1e-12 * max(1.0, abs(want_sep))  # hypot: 1 ulp


def test_that_inside_a_disc_the_tie_goes_to_the_velocity_apart_again_over_the_second_half():
    # fast-8-01505: the tracked disc came up around us, 1 m of overlap now, the contact closing at 0.3 m/s.
    # Every velocity that opens the range scores the present's -1 m; of those the nearest U' (0.36 m/s,
    # 30 deg off the contact's course) opens it at a few cm/s and is still 0.4 m inside 12.5 s on, while
    # the truth closes. The answer ([guidance] max_cpa_apart_later): the nearest U' of those apart over the
    # horizon's second half (Rule 2(b)).
    ob = Obstacle("mmsi:1", np.array([-6.0, 0.0]), np.array([0.3, 0.0]), 3.5, 2.0)
    U, v_max, horizon = np.array([-0.4, 0.0]), 0.55, 25.0
    V, sep = max_cpa_velocity(U, np.zeros(2), 3.5, [ob], max_speed_mps=v_max, horizon_s=horizon, apart_later=True)
    assert sep == pytest.approx(-1.0)
    assert separation_from_m(np.zeros(2), V, ob, 7.0, 12.5, 25.0) >= 0.0
    slow = 0.66 * v_max * np.array([math.cos(math.pi / 6), math.sin(math.pi / 6)])    # what the default tie takes
    assert _separation_within_m(np.zeros(2), slow, ob, 7.0, horizon) == pytest.approx(-1.0)
    assert separation_from_m(np.zeros(2), slow, ob, 7.0, 12.5, 25.0) < -0.3
    old, old_sep = max_cpa_velocity(U, np.zeros(2), 3.5, [ob], max_speed_mps=v_max, horizon_s=horizon)
    assert old_sep == pytest.approx(-1.0) and np.allclose(np.abs(old), np.abs(slow))   # off: the nearest U' of the ties
    # and it is the nearest U' among the candidates that tie now and are apart later (enumerated)
    apart = []
    for k in range(48):
        for f in (1.0, 0.66, 0.33):
            v = f * v_max * np.array([math.cos(2 * math.pi * k / 48), math.sin(2 * math.pi * k / 48)])
            if round(_separation_within_m(np.zeros(2), v, ob, 7.0, horizon), 2) == -1.0 and \
                    separation_from_m(np.zeros(2), v, ob, 7.0, 12.5, 25.0) >= 0.0:
                apart.append(float(np.hypot(*(v - U))))
    assert float(np.hypot(*(V - U))) == pytest.approx(min(apart))


def test_that_the_fallback_over_own_discs_ranks_one_contact_as_its_enlarged_disc_does():
    # a 1.1 m/s overtaker 9.5 m astern with an uncertainty margin (sigma 0.5 m, k = 2): no velocity keeps its disc
    # clear. Against one contact the own disc only shifts every separation by k sigma = 1 m: the same answer, and the
    # reported violation is that of the own disc (1 m less)
    from companion.guidance.avoidance import avoid_cones, nominal_discs
    ob = Obstacle("mmsi:1", np.array([-9.5, 0.0]), np.array([1.1, 0.0]), 3.5 + 2.0 * 0.5, 2.0, 0.5)
    args = (np.array([0.4, 0.0]), np.zeros(2), 3.5, [ob])
    kw = dict(sides={}, horizon_s=25.0, h_s=6.0, margin_m=1.0, max_speed_mps=0.55)
    enlarged, own = avoid_cones(*args, **kw), avoid_cones(*args, **kw, fallback_sigma_factor=2.0)
    assert enlarged.result.fallback and own.result.fallback
    np.testing.assert_allclose(own.result.vel_ned_mps, enlarged.result.vel_ned_mps)
    assert own.result.violation_m == pytest.approx(enlarged.result.violation_m - 1.0)
    (nominal,) = nominal_discs([ob], 2.0)
    assert nominal.disc_radius_m == pytest.approx(3.5) and nominal.pos_sigma_m == 0.0
    zone = Obstacle(ZONE_IDENT_PREFIX + "a:0", np.array([10.0, 0.0]), np.zeros(2), 0.0, 0.0)
    assert nominal_discs([zone], 2.0)[0] is zone                  # no margin: passed through
