"""Shore first (issue 12): where no velocity keeps clear of both a zone and traffic, the fallback keeps
clear of the zone and gives up on the traffic, and says so once.

Geometry, by hand: own disc R = 1 m at the origin; an exclusion zone whose nearest edge is the line
e = +3 (clearance c = 3 m); a contact (disc 1 m) 4 m to the west closing eastward at 4 m/s. With
margin m = 0.5 m and h = 1 s, eq. 9 gives
    zone:    -V_e >= -(c - R - m) / h        ->  V_e <= 1.5 m/s
    traffic:  V_e >= 4 - (4 - 2 - 0.5) / h   ->  V_e >= 2.5 m/s
which cannot both hold. Equal slack weights would meet them halfway (V_e ~ 2.0, 0.5 m into the
zone's margin); shore first keeps V_e = 1.5 exactly and leaves the contact 1.0 m short.
"""

from dataclasses import replace

import numpy as np
import pytest

from companion.guidance.avoidance import avoid, avoid_cones, max_cpa_velocity, min_separation_within_m
from companion.obstacle import Obstacle
from companion.pilot import SHORE_FIRST, PilotMemory, PilotParams, pilot_step
from companion.settings import load_settings
from companion.vessel import load_vessel
from companion.zones import polygon_zone, zone_obstacles

OWN = np.zeros(2)
LAND = polygon_zone("exclusion", [[-50.0, 3.0], [50.0, 3.0], [50.0, 60.0], [-50.0, 60.0]], "quay")
TRAFFIC = Obstacle("mmsi:235012345", np.array([0.0, -4.0]), np.array([0.0, 4.0]), 1.0, 0.5)


def shore() -> list[Obstacle]:
    obs = zone_obstacles([LAND], OWN, 1.0, 20.0)
    assert len(obs) == 1 and obs[0].ident.startswith("zone:")
    return obs


def test_that_the_least_violation_fallback_keeps_the_zone_row_and_gives_up_the_traffic_row():
    res = avoid(np.array([1.0, 0.0]), OWN, 1.0, [*shore(), TRAFFIC], h_s=1.0, margin_m=0.5, max_speed_mps=5.0)
    assert res.fallback
    assert res.vel_ned_mps[1] == pytest.approx(1.5, abs=1e-5)      # the zone row met exactly: V_e <= 1.5
    assert res.vel_ned_mps[0] == pytest.approx(1.0, abs=1e-4)      # the free north component untouched
    assert res.shore_first == "mmsi:235012345"
    assert res.violation_m == pytest.approx(1.0, abs=1e-4)          # the traffic row short by 2.5 - 1.5


def test_that_without_a_conflict_nothing_is_given_up():
    slow = replace(TRAFFIC, vel_ned_mps=np.array([0.0, 2.0]))       # traffic: V_e >= 0.5, zone: V_e <= 1.5
    res = avoid(np.array([1.0, 0.0]), OWN, 1.0, [*shore(), slow], h_s=1.0, margin_m=0.5, max_speed_mps=5.0)
    assert not res.fallback and res.shore_first is None
    assert 0.5 - 1e-6 <= res.vel_ned_mps[1] <= 1.5 + 1e-6


def test_that_the_velocity_obstacle_escape_does_not_run_aground_to_flee_traffic():
    # A contact from the south-west closing at 4 m/s against our 1 m/s: no velocity leaves its cone
    # (the max-CPA fallback). Its best escapes are north-west and south-east; we want east, so
    # without the shore the escape is south-east, into the quay.
    zone = shore()
    fast = Obstacle("mmsi:235012345", np.array([-3.0, -3.0]), np.array([2.83, 2.83]), 1.0, 0.5)
    U = np.array([0.0, 1.0])
    res = avoid_cones(U, OWN, 1.0, [*zone, fast], sides={}, horizon_s=10.0, h_s=1.0, margin_m=0.5,
                      max_speed_mps=1.0).result
    assert res.fallback and res.shore_first == "mmsi:235012345"

    def zone_sep(v):   # by hand: the quay's edge e = 3, c - R = 2 m, closing at V_e for 10 s
        return 2.0 - 10.0 * max(0.0, v[1])

    blind, _ = max_cpa_velocity(U, OWN, 1.0, [fast], max_speed_mps=1.0, horizon_s=10.0)
    assert blind[1] > 0.3 and zone_sep(blind) < 0.0                  # the shore-blind escape runs aground
    assert zone_sep(res.vel_ned_mps) >= 0.0 and res.vel_ned_mps[0] > 0.0   # ours goes the other way, clear
    assert min_separation_within_m(OWN, res.vel_ned_mps, fast, 2.0, 10.0) < 0.0   # and leaves the contact short


def test_that_the_pilot_says_shore_first_once_per_episode():
    s = load_settings()
    s = replace(s, guidance=replace(s.guidance, method="paper", trigger="distance"))
    params = PilotParams.build(s, load_vessel("cybership2"), disc_radius_m=1.0, hull_radius_m=0.5)
    memory, texts = PilotMemory(), []
    for k in range(3):
        out, memory = pilot_step(params, memory, np.zeros(3), np.zeros(3), [*shore(), TRAFFIC], np.array([40.0, 0.0]),
                                 0.1 * k)
        texts.append(out.messages)
    assert out.avoidance is not None and out.avoidance.shore_first == "mmsi:235012345"
    assert texts[0] == ("shore first: not clear of MMSI 235012345",) and texts[1] == texts[2] == ()
    assert SHORE_FIRST in memory.announced
    out, memory = pilot_step(params, memory, np.zeros(3), np.zeros(3), [], np.array([40.0, 0.0]), 0.4)
    assert SHORE_FIRST not in memory.announced                      # the episode is over: said again next time
