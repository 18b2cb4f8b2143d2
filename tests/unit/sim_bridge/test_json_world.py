"""Many ArduPilot instances, one world (sim_bridge.json_backend.WorldLockstep): clocks kept together,
resends, the hold before the scenario's t = 0, and the physics checked against companion.vessel."""

from __future__ import annotations

import numpy as np
import pytest

from companion.scenario import load_scenario
from companion.vessel import VesselModel, load_vessel, rk4_step
from sim_bridge.ardupilot_json import pack_servo_packet, parse_reply
from sim_bridge.json_backend import WorldLockstep, truth_row

SCENARIO = """
name = "two-boats"
duration_s = 60.0

[[vessel]]
name = "a"
position_m = [0.0, 0.0]
heading_deg = 0.0
target_m = [50.0, 0.0]
disc_radius_m = 3.5
hull_radius_m = 2.0

[[vessel]]
name = "b"
position_m = [0.0, 20.0]
heading_deg = 90.0
target_m = [0.0, 70.0]
disc_radius_m = 3.5
hull_radius_m = 2.0

[[vessel]]
name = "ship"
controlled = false
position_m = [100.0, 0.0]
heading_deg = 180.0
speed_mps = 1.0
disc_radius_m = 5.0
hull_radius_m = 3.0
"""
IDLE = [1500, 0, 1500] + [0] * 13
AHEAD = [1500, 0, 2000] + [0] * 13   # full throttle, rudder amidships


@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "two.toml"
    p.write_text(SCENARIO)
    return load_scenario(p)


def pkt(frame: int, pwm=IDLE, rate: int = 200) -> bytes:
    return pack_servo_packet(rate, frame, pwm)


def test_an_instance_ahead_of_the_others_waits_for_them(scenario):
    lock = WorldLockstep(scenario)
    assert lock.on_datagram(0, pkt(1), "A") == []          # b has not asked yet: a waits
    assert lock.on_datagram(0, pkt(1), "A") == []          # a's resend while waiting: still nothing
    out = lock.on_datagram(1, pkt(1), "B")
    assert [(k, addr) for k, _, addr in out] == [(0, "A"), (1, "B")]
    stamps = [parse_reply(reply)[0]["timestamp"] for _, reply, _ in out]
    assert stamps == [pytest.approx(1 / 200)] * 2          # one clock for both
    assert lock.world.t_s == pytest.approx(1 / 200)


def test_a_resent_frame_gets_the_same_reply_and_no_step(scenario):
    lock = WorldLockstep(scenario)
    lock.on_datagram(0, pkt(1), "A")
    first = {k: r for k, r, _ in lock.on_datagram(1, pkt(1), "B")}
    again = lock.on_datagram(1, pkt(1), "B")
    assert again == [(1, first[1], "B")]
    assert lock.world.t_s == pytest.approx(1 / 200) and lock.counters.resends == 1


def test_the_slower_frame_rate_is_answered_when_the_world_reaches_its_time(scenario):
    lock = WorldLockstep(scenario)
    lock.on_datagram(0, pkt(1, rate=100), "A")             # a asks for 10 ms
    out = lock.on_datagram(1, pkt(1, rate=200), "B")       # b for 5 ms: only b is answered
    assert [k for k, _, _ in out] == [1]
    out = lock.on_datagram(1, pkt(2, rate=200), "B")       # b's next 5 ms reach a's 10 ms
    assert sorted(k for k, _, _ in out) == [0, 1]
    assert lock.world.t_s == pytest.approx(0.01)


def test_nothing_moves_while_held_and_the_scenario_starts_at_release(scenario):
    lock = WorldLockstep(scenario, held=True)
    for f in range(1, 201):                                # 1 s at full throttle, held
        lock.on_datagram(0, pkt(f, AHEAD), "A")
        lock.on_datagram(1, pkt(f, AHEAD), "B")
    assert lock.world.t_s == pytest.approx(1.0) and lock.scenario_t_s is None
    assert lock.world.ship("ship").eta[0] == 100.0 and lock.world.ship("a").eta[0] == 0.0
    lock.release()
    for f in range(201, 401):
        lock.on_datagram(0, pkt(f, AHEAD), "A")
        lock.on_datagram(1, pkt(f, IDLE), "B")
    assert lock.scenario_t_s == pytest.approx(1.0)
    assert lock.world.ship("ship").eta[0] == pytest.approx(99.0)      # 1 m/s south for 1 s
    assert lock.world.ship("b").eta[:2].tolist() == pytest.approx([0.0, 20.0])
    assert truth_row(lock.world, lock.release_t_s)["t_s"] == pytest.approx(1.0)


def test_each_vessel_moves_as_companion_vessel_says_under_its_own_pwm(scenario):
    """Vessel a at full throttle: both aft azimuths at 0 deg push 2 N each (hand: tau = [4, 0, 0])."""
    lock = WorldLockstep(scenario)
    for f in range(1, 401):
        lock.on_datagram(0, pkt(f, AHEAD), "A")
        lock.on_datagram(1, pkt(f, IDLE), "B")
    model = VesselModel.from_config(load_vessel("cybership2"))
    eta, nu = np.zeros(3), np.zeros(3)
    for _ in range(400):
        eta, nu = rk4_step(model, eta, nu, np.array([4.0, 0.0, 0.0]), 1 / 200)
    assert lock.world.ship("a").eta == pytest.approx(eta, abs=1e-9)
    assert lock.world.ship("a").nu[0] > 0.1


ZONE = """
[[zone]]
kind = "exclusion"
polygon_m = [[6.0, -8.0], [30.0, -8.0], [30.0, 8.0], [6.0, 8.0]]
"""


def test_a_hull_that_touches_an_exclusion_zone_is_stopped_there_for_good(tmp_path):
    """Vessel a sails north at full throttle at a shore 6 m ahead; its hull (r = 2 m) touches when
    its centre reaches 4 m north (hand), and it stays there under full throttle."""
    p = tmp_path / "shore.toml"
    p.write_text(SCENARIO.replace("target_m = [50.0, 0.0]", "target_m = [-50.0, 0.0]") + ZONE)
    lock = WorldLockstep(load_scenario(p))
    for f in range(1, 200 * 30 + 1):                        # 30 s
        lock.on_datagram(0, pkt(f, AHEAD), "A")
        lock.on_datagram(1, pkt(f, IDLE), "B")
    a = lock.world.ship("a")
    assert set(lock.aground) == {"a"}
    assert 3.99 <= a.eta[0] <= 4.01 and a.nu.tolist() == [0.0, 0.0, 0.0]
    p.with_name("free.toml").write_text(SCENARIO.replace("target_m = [50.0, 0.0]", "target_m = [-50.0, 0.0]"))
    free = WorldLockstep(load_scenario(p.with_name("free.toml")))
    for f in range(1, 200 * 30 + 1):
        free.on_datagram(0, pkt(f, AHEAD), "A")
        free.on_datagram(1, pkt(f, IDLE), "B")
    assert free.world.ship("a").eta[0] > 6.0 and not free.aground  # without the shore it sails on
