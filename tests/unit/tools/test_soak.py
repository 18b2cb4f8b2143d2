"""tools.soak's scenario: loadable (no overlapping starts), and its traffic meets our route all along the run."""

from __future__ import annotations

import math

from companion.scenario import load_scenario
from tools.soak import OWN_SPEED_MPS, TRAFFIC_SPEED_MPS, soak_scenario


def _meeting(v, own_speed_mps):
    """(time s, distance m) of a ship's closest approach to our nominal track (north at own_speed from 0)."""
    h = math.radians(v.heading_deg)
    rel_p = [v.position_m[0], v.position_m[1]]
    rel_v = [v.speed_mps * math.cos(h) - own_speed_mps, v.speed_mps * math.sin(h)]
    t = max(0.0, -(rel_p[0] * rel_v[0] + rel_p[1] * rel_v[1]) / (rel_v[0] ** 2 + rel_v[1] ** 2))
    return t, math.hypot(rel_p[0] + rel_v[0] * t, rel_p[1] + rel_v[1] * t)


def test_that_the_six_hour_soak_scenario_loads_and_its_ships_meet_us_all_along(tmp_path):
    path = tmp_path / "soak.toml"
    path.write_text(soak_scenario(6.0, 120, seed=1))
    sc = load_scenario(path)
    ships = [v for v in sc.vessel if not v.controlled]
    assert len(sc.controlled) == 1 and len(ships) == 120 and sc.duration_s >= 6 * 3600
    own = sc.controlled[0]
    assert own.target_m[0] > OWN_SPEED_MPS * 6 * 3600          # not reached within the run: it sails throughout
    meets = sorted(_meeting(v, OWN_SPEED_MPS) for v in ships)
    t_meet = [t for t, _ in meets]
    assert t_meet[0] < 300 and t_meet[-1] > 6 * 3600 - 400
    assert max(b - a for a, b in zip(t_meet, t_meet[1:])) < 2 * 180 + 1   # one every ~3 min, never a long lull
    assert all(d <= 30.0 + 1e-6 for _, d in meets)               # all within 30 m of us if we keep our speed
    # two thirds pass within 15 m of us even if avoidance has slowed us to half speed (head-on, overtaking)
    slow = [_meeting(v, 0.5 * OWN_SPEED_MPS)[1] for v in ships]
    assert sum(d <= 15.0 + 1e-6 for d in slow) >= 80
    assert {v.heading_deg for v in ships} == {0.0, 90.0, 180.0, 270.0}
