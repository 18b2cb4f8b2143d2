"""tools.soak's scenario: loadable (no overlapping starts), and its traffic meets our route all along the run."""

from __future__ import annotations

import math

from companion.scenario import load_scenario
from tools.soak import OWN_SPEED_MPS, TRAFFIC_SPEED_MPS, soak_scenario


def test_that_the_six_hour_soak_scenario_loads_and_its_ships_cross_our_route_all_along(tmp_path):
    path = tmp_path / "soak.toml"
    path.write_text(soak_scenario(6.0, 120, seed=1))
    sc = load_scenario(path)
    ships = [v for v in sc.vessel if not v.controlled]
    assert len(sc.controlled) == 1 and len(ships) == 120 and sc.duration_s >= 6 * 3600
    own = sc.controlled[0]
    assert own.target_m[0] > OWN_SPEED_MPS * 6 * 3600          # not reached within the run: it sails throughout
    # each ship reaches our route (east = 0) at |east| / speed; those times spread over the whole run
    t_cross = sorted(abs(v.position_m[1]) / TRAFFIC_SPEED_MPS for v in ships)
    assert t_cross[0] < 300 and t_cross[-1] > 6 * 3600 - 400
    assert max(b - a for a, b in zip(t_cross, t_cross[1:])) < 2 * 180 + 1   # one every ~3 min, never a long lull
    for v in ships:                                             # heading for the route, at the traffic speed
        assert math.copysign(1.0, v.position_m[1]) == (1.0 if v.heading_deg == 270.0 else -1.0)
