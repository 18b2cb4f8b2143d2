"""sim_bridge serves the scenario's zones as the autopilot's fence (mission protocol, MISSION_TYPE_FENCE)
over a real socket, item by item as ArduRover stores them. The companions reading their zones from
there: tests/integration/test_zones_over_mavlink.py."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion.geodesy import DEFAULT_HOME  # noqa: E402
from companion.link.fence import FenceItem, fence_from_zones, zones_from_fence  # noqa: E402
from companion.scenario import load_scenario  # noqa: E402
from tools.sitl import free_base_port, spawn, stop_all, wait_listening  # noqa: E402

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "config" / "scenarios" / "buoyed_channel.toml"   # an inclusion polygon and three buoys
FENCE = 1


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("bridge")
    base = free_base_port(2)
    proc = spawn([sys.executable, "-m", "sim_bridge", str(SCENARIO), "--speedup", "1", "--base-port", str(base),
                  "--duration", "600"], tmp_path / "sim_bridge.log")
    try:
        wait_listening(base, 20.0, proc)
        yield base
    finally:
        stop_all([proc])


def recv(m, mtype: str, timeout_s: float = 5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = m.recv_match(type=mtype, blocking=True, timeout=0.2)
        if msg is not None:
            return msg
    raise AssertionError(f"no {mtype} within {timeout_s} s")


def test_that_a_ground_station_downloads_the_zones_as_fence_items_like_ardurover_stores_them(bridge):
    zones = load_scenario(SCENARIO).zones
    want = fence_from_zones(zones, DEFAULT_HOME)
    # 4 vertices of the channel (5001, param1 = 4), then three buoys (5004, param1 = radius)
    assert [it.command for it in want] == [5001] * 4 + [5004] * 3
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{bridge}", source_system=255, source_component=190,
                                   autoreconnect=False)
    try:
        m.mav.mission_request_list_send(1, 1, FENCE)
        count = recv(m, "MISSION_COUNT")
        assert (count.count, count.mission_type) == (len(want), FENCE)
        got = []
        for seq in range(count.count):
            m.mav.mission_request_int_send(1, 1, seq, FENCE)
            it = recv(m, "MISSION_ITEM_INT")
            assert (it.seq, it.mission_type, it.frame) == (seq, FENCE, 0)   # frame 0: MAV_FRAME_GLOBAL, as ArduRover
            got.append(FenceItem(it.seq, it.command, it.param1, it.x / 1e7, it.y / 1e7))
        m.mav.mission_request_int_send(1, 1, count.count, FENCE)
        ack = recv(m, "MISSION_ACK")
        assert (ack.type, ack.mission_type) == (mavlink_invalid_sequence(), FENCE)
        # The mission is still the scenario's own one waypoint (plus home).
        m.mav.mission_request_list_send(1, 1, 0)
        assert recv(m, "MISSION_COUNT").count == 2
    finally:
        m.close()
    assert [(g.seq, g.command, g.param1) for g in got] == [(w.seq, w.command, w.param1) for w in want]
    back = zones_from_fence(got, DEFAULT_HOME)
    assert [z.kind for z in back] == [z.kind for z in zones]
    for b, z in zip(back, zones):   # degE7 is ~1 cm: the geometry comes back to the centimetre
        if z.is_circle:
            assert np.allclose(b.center_ned_m, z.center_ned_m, atol=0.02) and b.radius_m == z.radius_m
        else:
            assert np.allclose(b.vertices_ned_m, z.vertices_ned_m, atol=0.02)


def mavlink_invalid_sequence() -> int:
    from pymavlink.dialects.v20 import ardupilotmega
    return ardupilotmega.MAV_MISSION_INVALID_SEQUENCE
