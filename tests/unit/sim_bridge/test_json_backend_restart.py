"""The JSON backend takes only a real SITL restart as a reset (fuzz finding: any smaller frame count did)."""

from __future__ import annotations

import pytest

from companion.scenario import load_scenario
from sim_bridge.ardupilot_json import pack_servo_packet
from sim_bridge.json_backend import RESTART_SILENCE_S, Lockstep, make_sim, on_datagram

PWM = (1500, 0, 1900) + (0,) * 13


@pytest.fixture(scope="module")
def sim():
    return make_sim(load_scenario("config/scenarios/paper_case1.toml"))


def sail(sim, st, frames, addr="sitl", t0=0.0):
    for k in frames:
        st, reply = on_datagram(sim, st, pack_servo_packet(1200, k, PWM), addr, t0 + k * 1e-3)
        assert reply is not None
    return st


def test_that_a_count_going_back_without_a_silence_is_stale_and_moves_nothing(sim):
    st = sail(sim, Lockstep(sim.start), range(1, 200))
    t_before = st.world.t_s
    for k in (0, 1, 150, 198):                                  # back, right after the last packet
        st, reply = on_datagram(sim, st, pack_servo_packet(1200, k, PWM), "sitl", 0.2)
        assert reply is None
    assert (st.counters.stale, st.counters.resets) == (4, 0) and st.world.t_s == t_before
    st = sail(sim, st, [200], t0=0.0)                           # SITL's next frame: one step on
    assert st.world.t_s == pytest.approx(t_before + 1 / 1200)


def test_that_a_stranger_is_ignored_and_a_restart_after_a_silence_resets_the_world(sim):
    st = sail(sim, Lockstep(sim.start), range(1, 200))
    st, reply = on_datagram(sim, st, pack_servo_packet(1200, 200, PWM), "fuzzer", 0.2)
    assert reply is None and st.counters.strangers == 1 and st.last_frame == 199
    quiet_until = 0.199 + RESTART_SILENCE_S
    st, reply = on_datagram(sim, st, pack_servo_packet(1200, 250, PWM), "sitl", quiet_until + 1.0)
    assert reply is not None and st.counters.resets == 0        # a count ahead after a pause is a gap, not a restart
    st, reply = on_datagram(sim, st, pack_servo_packet(1200, 0, PWM), "new-sitl", quiet_until + 2.0)
    assert reply is not None and st.counters.resets == 1 and st.peer == "new-sitl"
    assert st.world.t_s == pytest.approx(1 / 1200)             # from the scenario's start
    st, reply = on_datagram(sim, st, pack_servo_packet(1200, 1, PWM), "sitl", quiet_until + 2.001)
    assert reply is None and st.counters.strangers == 2          # the old port is a stranger now


def test_that_a_count_far_ahead_is_stale_and_does_not_lock_out_the_real_sitl(sim):
    st = sail(sim, Lockstep(sim.start), range(1, 50))
    st, reply = on_datagram(sim, st, pack_servo_packet(1200, 2**32 - 1, PWM), "sitl", 0.05)
    assert reply is None and st.counters.stale == 1 and st.last_frame == 49
    st = sail(sim, st, [50, 51])                                 # the real frames go on being answered
    st, reply = on_datagram(sim, st, pack_servo_packet(1200, 60, PWM), "sitl", 0.06)
    assert reply is not None and st.counters.gaps == 1           # a small skip is a gap, stepped once
