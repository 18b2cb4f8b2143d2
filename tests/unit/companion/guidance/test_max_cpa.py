"""max_cpa_velocity on arrays against the scalar definition, velocity by velocity (issue 13: its Python
loop of 146 velocities x k contacts made a cycle under a forged-contact attack ~45 ms)."""

import math

import numpy as np

from companion.guidance.avoidance import _separation_within_m, max_cpa_velocity
from companion.obstacle import Obstacle
from companion.zones import ZONE_IDENT_PREFIX


def scalar_max_cpa(U, own, own_R, obstacles, max_speed_mps, horizon_s):
    """The definition, one velocity and one contact at a time."""
    cands = [np.zeros(2), np.asarray(U, float)]
    for k in range(48):
        a = 2.0 * math.pi * k / 48
        for f in (1.0, 0.66, 0.33):
            cands.append(f * max_speed_mps * np.array([math.cos(a), math.sin(a)]))
    best, best_key, best_sep = None, None, -math.inf
    for v in cands:
        seps = [(_separation_within_m(own, v, ob, own_R + ob.disc_radius_m, horizon_s),
                 ob.ident.startswith(ZONE_IDENT_PREFIX)) for ob in obstacles]
        sep = min((d for d, _ in seps), default=math.inf)
        shore = min((min(d, 0.0) for d, z in seps if z), default=0.0)
        key = (round(shore, 2), round(sep, 2), -float(np.hypot(*(v - U))))
        if best_key is None or key > best_key:
            best, best_key, best_sep = v, key, sep
    return best, best_sep


def test_that_the_array_max_cpa_picks_the_same_velocity_as_the_scalar_definition():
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
        want_v, want_sep = scalar_max_cpa(U, own, 1.5, obs, v_max, horizon)
        got_v, got_sep = max_cpa_velocity(U, own, 1.5, obs, max_speed_mps=v_max, horizon_s=horizon)
        np.testing.assert_array_equal(got_v, want_v)
        assert got_sep == want_sep or abs(got_sep - want_sep) <= 1e-12 * max(1.0, abs(want_sep))  # hypot: 1 ulp
