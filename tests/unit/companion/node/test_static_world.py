"""The node's static world: fence download over the mission protocol, hazards, and steering."""

import json

import numpy as np
from pymavlink.dialects.v20 import all as mavlink

from companion.geodesy import Home
from companion.hazards import zones_to_geojson
from companion.link.fence import fence_from_zones
from companion.node.static_world import StaticWorld
from companion.zones import polygon_zone

HOME = Home(-35.2950, 149.1250, 0.0)
BAY = polygon_zone("exclusion", [[15, -20], [45, -20], [45, 20], [15, 20], [15, 12], [37, 12], [37, -12], [15, -12]], "bay")


class _Mav(mavlink.MAVLink):
    def __init__(self):
        super().__init__(None, srcSystem=255, srcComponent=196)


def test_that_the_fence_is_downloaded_with_the_mission_protocol_and_steers_round_it():
    logs = []
    w = StaticWorld(None, log=logs.append, poll_s=30.0)
    mav = _Mav()
    assert w.fence_request(0.0, mav, 1) is None            # no origin yet
    w.set_home(HOME)
    ask = w.fence_request(0.0, mav, 1)
    assert ask.get_type() == "MISSION_REQUEST_LIST" and ask.mission_type == mavlink.MAV_MISSION_TYPE_FENCE
    items = fence_from_zones([BAY], HOME)
    w.on_count(len(items))
    for it in items:
        req = w.fence_request(0.1, mav, 1)
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == it.seq and req.mission_type == 1
        w.on_item(mav.mission_item_int_encode(255, 196, it.seq, 0, it.command, 0, 1, it.param1, 0, 0, 0,
                                              int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)), 0, 1))
    ack = w.fence_request(0.2, mav, 1)
    assert ack.get_type() == "MISSION_ACK" and ack.mission_type == 1
    assert len(w.zones) == 1 and np.allclose(w.zones[0].vertices_ned_m, BAY.vertices_ned_m, atol=0.01)
    assert w.fence_request(1.0, mav, 1) is None and w.fence_request(30.3, mav, 1).get_type() == "MISSION_REQUEST_LIST"
    wp, shore = w.steer(np.array([0.0, 1.0]), np.array([60.0, 0.0]), 3.5, 4.5, 3.5, 60.0)
    assert abs(wp[1]) > 15 and len(shore) == 8              # a corner of the route, and all eight edges near
    assert w.counters["fence_downloads"] == 1 and "fence: 1 zones" in logs[-1]


def test_that_hazards_are_read_once_the_origin_is_known(tmp_path):
    p = tmp_path / "h.geojson"
    p.write_text(json.dumps(zones_to_geojson([BAY], HOME)), encoding="utf-8")
    w = StaticWorld(p, log=lambda t: None, fence=False)
    assert w.zones == ()
    w.set_home(HOME)
    assert len(w.zones) == 1 and w.fence_request(0.0, _Mav(), 1) is None
    wp, shore = w.steer(np.array([0.0, 1.0]), np.array([-30.0, 0.0]), 3.5, 4.5, 3.5, 5.0)
    assert np.allclose(wp, [-30.0, 0.0]) and len(shore) == 0   # clear line, nothing within 5 m


def test_that_the_node_waits_for_the_first_fence_answer_and_a_fence_it_has_but_not_beyond_the_retries():
    mav = _Mav()
    w = StaticWorld(None, log=lambda t: None)
    assert not w.reading_fence                       # no origin yet: nothing to read against
    w.set_home(HOME)
    assert w.reading_fence                           # origin known, the list request not out yet: wait
    w.fence_request(0.0, mav, 1)
    assert w.reading_fence                           # asked, no answer yet: wait (steering first was the gap)
    items = fence_from_zones([BAY], HOME)
    w.on_count(len(items))
    assert w.reading_fence                           # it has one: wait for it
    for it in items:
        w.fence_request(0.1, mav, 1)
        w.on_item(mav.mission_item_int_encode(255, 196, it.seq, 0, it.command, 0, 1, it.param1, 0, 0, 0,
                                              int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)), 0, 1))
    assert not w.reading_fence                       # all items in
    w.fence_request(0.2, mav, 1)                     # the ack
    assert len(w.zones) == 1 and not w.reading_fence
    # A re-read (every 30 s) keeps the zones it has: no waiting then.
    w.fence_request(31.0, mav, 1)
    assert not w.reading_fence
    w.on_count(len(items))
    assert not w.reading_fence
    # An empty fence: nothing to wait for, then or at the next poll.
    e = StaticWorld(None, log=lambda t: None)
    e.set_home(HOME)
    e.fence_request(0.0, mav, 1)
    e.on_count(0)
    assert not e.reading_fence
    e.fence_request(0.1, mav, 1)                     # the ack
    e.fence_request(31.0, mav, 1)
    assert not e.reading_fence
    # A fence whose items never come: the download fails after its retries and the wait ends.
    f = StaticWorld(None, log=lambda t: None)
    f.set_home(HOME)
    f.fence_request(0.0, mav, 1)
    f.on_count(3)
    assert f.reading_fence
    for k in range(1, 20):
        f.fence_request(2.0 * k, mav, 1)
    assert not f.reading_fence and f.counters["fence_failures"] == 1
    # An autopilot that never answers the list: waited for 6 requests 1.5 s apart (about 9 s), then not,
    # and not again at the next poll.
    n = StaticWorld(None, log=lambda t: None)
    n.set_home(HOME)
    waited = [t for t in np.arange(0.0, 40.0, 0.1) if (n.fence_request(t, mav, 1), n.reading_fence)[1]]
    assert 8.9 <= max(waited) <= 9.1 and n.counters["fence_failures"] >= 1
