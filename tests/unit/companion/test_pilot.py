import math

import numpy as np
import pytest

from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, PilotParams, nearest, pilot_step
from companion.settings import load_settings
from companion.vessel import load_vessel

SETTINGS = load_settings()
PARAMS = PilotParams.build(SETTINGS, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
GOAL = np.array([40.0, 0.0])


def obstacle(pos, vel=(0.0, 0.0)):
    return Obstacle("x", np.array(pos, float), np.array(vel, float), 3.5, 2.0)


def test_that_free_water_gives_the_capped_direction_to_the_target():
    out, mem = pilot_step(PARAMS, PilotMemory(), np.zeros(3), np.zeros(3), [], GOAL, 0.0)
    assert out.mode == "free" and out.avoidance is None
    assert np.allclose(out.chosen_vel_ned_mps, [SETTINGS.guidance.cruise_speed_mps, 0.0])
    assert out.omega_radps == SETTINGS.control.omega_free_radps
    assert mem.mode == "free" and mem.azimuth_rad.shape == (3,)


def test_that_an_obstacle_in_the_band_engages_the_qp_and_slows_the_approach():
    ob = obstacle((10.0, 0.0))             # Delta = 3 m: COLREGs band; static, so no role
    out, _ = pilot_step(PARAMS, PilotMemory(), np.zeros(3), np.zeros(3), [ob], GOAL, 0.0)
    assert out.mode == "colregs" and out.avoidance is not None and out.avoidance.status == "optimal"
    g = SETTINGS.guidance
    assert out.chosen_vel_ned_mps[0] <= (3.0 - g.margin_colregs_m) / g.h_s + 1e-9
    assert out.omega_radps == SETTINGS.control.omega_near_radps


def test_that_the_emergency_band_uses_the_small_margin():
    ob = obstacle((8.0, 0.0))              # Delta = 1 m <= sigma
    out, _ = pilot_step(PARAMS, PilotMemory(), np.zeros(3), np.zeros(3), [ob], GOAL, 0.0)
    g = SETTINGS.guidance
    assert out.mode == "emergency"
    assert out.chosen_vel_ned_mps[0] == pytest.approx((1.0 - g.margin_emergency_m) / g.h_s, abs=1e-7)


def test_that_commands_stay_within_the_actuator_limits_and_match_the_allocation():
    out, _ = pilot_step(PARAMS, PilotMemory(), np.array([0.0, 0.0, math.pi]), np.array([0.3, 0.1, 0.2]),
                        [obstacle((9.0, 2.0), (-0.3, 0.0))], GOAL, 0.0)
    assert np.all(np.abs(out.tau_body) <= 2.0 + 1e-12)
    assert np.all(np.abs(out.allocation.force_n) <= 2.0 + 1e-9)
    assert np.all(np.abs(out.allocation.azimuth_rad) <= math.radians(35) + 1e-9)
    assert np.allclose(out.allocation.tau_achieved + out.allocation.residual, out.tau_body, atol=1e-9)


def test_that_the_step_does_not_mutate_its_inputs():
    eta, nu = np.array([1.0, 2.0, 0.3]), np.array([0.2, 0.0, 0.01])
    ob = obstacle((9.0, 2.0), (-0.3, 0.0))
    copies = eta.copy(), nu.copy(), ob.pos_ned_m.copy()
    pilot_step(PARAMS, PilotMemory(), eta, nu, [ob], GOAL, 0.0)
    assert np.array_equal(eta, copies[0]) and np.array_equal(nu, copies[1]) and np.array_equal(ob.pos_ned_m, copies[2])


def test_that_arrival_is_reported_within_epsilon():
    out, mem = pilot_step(PARAMS, PilotMemory(), np.array([39.7, 0.0, 0.0]), np.zeros(3), [], GOAL, 0.0)
    assert out.mode == "arrived" and mem.mode == "arrived"


def test_that_nearest_picks_the_least_disc_separation():
    obs = [Obstacle("a", np.array([20.0, 0.0]), np.zeros(2), 3.5, 2.0),
           Obstacle("b", np.array([0.0, 15.0]), np.zeros(2), 8.0, 2.0)]
    assert nearest(np.zeros(2), 3.5, obs) == ("b", pytest.approx(15.0 - 11.5))
    assert nearest(np.zeros(2), 3.5, []) == (None, math.inf)
