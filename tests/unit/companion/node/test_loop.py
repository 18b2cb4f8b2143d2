"""The node's dispatch, mode hand-over, watchdog and outputs, fed real MAVLink messages (packed and
parsed by pymavlink) through an in-memory link, on a fake wall clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

import companion.link  # noqa: F401
from pymavlink.dialects.v20 import all as mavlink

from companion import geodesy
from companion.link.connection import LinkCounters
from companion.node import Node, NodeOptions, mode_text
from companion.node.autopilot_clock import CONFIRM_FRAMES
from companion.settings import load_settings
from companion.vessel import load_vessel
import dataclasses

HOME = geodesy.Home(-35.2950, 149.1250)
AUTO, GUIDED, MANUAL = 10, 15, 0


class MemoryLink:
    """Stands in for companion.link.connection.Link: keeps what the node sends, and has the answer of an
    autopilot without a fence ready for a fence list request (``answers``, fed back by ``sail``)."""

    def __init__(self):
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=196)
        self.sent = []
        self.answers = []
        self.counters = LinkCounters()
        self.signing = None
        self._autopilot = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def send(self, msg):
        m = mavlink.MAVLink(None).decode(bytearray(msg.pack(self.mav)))
        self.sent.append(m)
        if m.get_type() == "MISSION_REQUEST_LIST" and m.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            count = self._autopilot.mission_count_encode(255, 196, 0, mavlink.MAV_MISSION_TYPE_FENCE)
            self.answers.append(mavlink.MAVLink(None).decode(bytearray(count.pack(self._autopilot))))

    def of(self, msg_type):
        return [m for m in self.sent if m.get_type() == msg_type]


class AutopilotMessages:
    """In-memory messages as system ``sysid`` would pack them, parsed back like the node's receiver (no socket:
    tools.companion_bench.FakeAutopilot is the TCP one)."""

    def __init__(self, sysid=1):
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def wire(self, msg):
        return mavlink.MAVLink(None).decode(bytearray(msg.pack(self.mav)))

    def heartbeat(self, mode, armed=True):
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return self.wire(self.mav.heartbeat_encode(11, 3, base, mode, 4))

    def fix(self, t_s, north_m, east_m, vel_ned=(0.0, 0.0), heading_deg=0.0):
        lat, lon = geodesy.ned_to_geodetic(north_m, east_m, HOME)
        return self.wire(self.mav.global_position_int_encode(
            int(t_s * 1000), round(lat * 1e7), round(lon * 1e7), 0, 0, round(vel_ned[0] * 100),
            round(vel_ned[1] * 100), 0, round(heading_deg * 100) % 36000))

    def attitude(self, t_s, heading_deg=0.0):
        return self.wire(self.mav.attitude_encode(int(t_s * 1000), 0.0, 0.0, math.radians(heading_deg), 0, 0, 0))

    def home(self):
        return self.wire(self.mav.home_position_encode(round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7), 0,
                                                       0, 0, 0, [1, 0, 0, 0], 0, 0, 0))

    def mission(self, north_m, east_m, current=1):
        lat, lon = geodesy.ned_to_geodetic(north_m, east_m, HOME)
        item = self.mav.mission_item_int_encode(255, 196, 1, 6, 16, 1, 1, 0, 0, 0, 0, round(lat * 1e7),
                                                round(lon * 1e7), 0)
        return [self.wire(self.mav.mission_current_encode(current, 2, 0, 0)), self.wire(item)]

    def ais(self, mmsi, north_m, east_m, sog_mps=0.0, cog_deg=0.0, half_size_m=2):
        lat, lon = geodesy.ned_to_geodetic(north_m, east_m, HOME)
        flags = 1 | 2 | 4 | 64   # position accuracy high (as sim_bridge sends), COG, SOG, dimensions
        return self.wire(self.mav.ais_vessel_encode(
            mmsi, round(lat * 1e7), round(lon * 1e7), round(cog_deg * 100), round(cog_deg * 100),
            round(sog_mps * 100), 0, 0, 70, half_size_m, half_size_m, half_size_m, half_size_m, b"", b"", 0, flags))


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def make_node(output="guided", guided_always=False, arm=False, **link_over):
    s = load_settings()
    s = dataclasses.replace(s, link=dataclasses.replace(s.link, output=output, guided_always=guided_always,
                                                        arm=arm, **link_over))
    link, clock = MemoryLink(), Clock()
    node = Node(link, s, load_vessel(s.vessel_model), NodeOptions(disc_radius_m=3.5, hull_radius_m=2.0),
                clock=clock, log=lambda text: None)
    return node, link, clock


def boot(node, ap, mode, goal=(30.0, 0.0)):
    node.handle(ap.heartbeat(mode))
    node.handle(ap.home())
    for m in ap.mission(*goal):
        node.handle(m)
    node.tick()                         # the fence list request, answered "none" as an autopilot without one
    _deliver_answers(node)


def _deliver_answers(node):
    answers, node.link.answers = node.link.answers, []
    for m in answers:
        node.handle(m)


def sail(node, ap, clock, t0, t1, pos=(0.0, 0.0), vel=(0.0, 0.0), heading_deg=0.0, rate_hz=10.0,
         extra=lambda t: []):
    """Feed own-ship telemetry at rate_hz of autopilot time, the wall clock keeping pace. A node without a
    clock yet is first given CONFIRM_FRAMES - 1 fixes just before t0 (what the autopilot sent before we
    listened), so that its clock starts at t0 as the fixes' own."""
    if node.autopilot_clock.t_s is None:
        for k in range(CONFIRM_FRAMES - 1, 0, -1):
            node.handle(ap.fix(max(0.0, t0 - 0.01 * k), *pos, vel, heading_deg))
    n = int(round((t1 - t0) * rate_hz))
    for k in range(n):
        t = t0 + k / rate_hz
        clock.t += 1.0 / rate_hz
        for m in extra(t):
            node.handle(m)
        _deliver_answers(node)
        node.handle(ap.attitude(t, heading_deg))
        node.handle(ap.fix(t, *pos, vel, heading_deg))
        node.tick()


def test_that_guided_always_streams_the_pilots_velocity_toward_the_mission_item_at_the_control_rate():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, MANUAL, goal=(30.0, 0.0))
    sail(node, ap, clock, 1.0, 3.0, rate_hz=50.0)   # telemetry at 50 Hz, control at 10 Hz
    targets = link.of("SET_POSITION_TARGET_LOCAL_NED")
    assert len(targets) == pytest.approx(20, abs=1)
    assert all(t.type_mask == 3527 and t.coordinate_frame == 1 for t in targets)
    v = np.array([[t.vx, t.vy] for t in targets[-5:]])
    np.testing.assert_allclose(v[:, 1], 0.0, atol=1e-6)          # due north, the goal's direction
    assert np.all(v[:, 0] > 0.1)
    modes = [m for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes and modes[0].param2 == GUIDED
    assert len(modes) <= 3                                       # retried once per second, not per cycle


def test_that_a_contact_ahead_takes_over_from_auto_and_hands_back_once_clear():
    node, link, clock = make_node(guided_always=False)
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(60.0, 0.0))
    sail(node, ap, clock, 1.0, 2.0)
    assert not link.of("SET_POSITION_TARGET_LOCAL_NED")        # free navigation: AUTO drives
    # a static vessel 16 m ahead. Its first report starts a track with the default 3 m position
    # sigma, so its disc is 2 (r of 4 m x 4 m) + 1.5 (delta) + 2 * 3 (k sigma) = 9.5 m and the disc
    # separation 16 - 3.5 - 9.5 = 3.0 m, inside the COLREGs band (1.5, 10]
    sail(node, ap, clock, 2.0, 3.0, extra=lambda t: [ap.ais(235012345, 16.0, 0.0)])
    modes = [m.param2 for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes == [GUIDED]
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= 9
    texts = [m.text for m in link.of("STATUSTEXT")]
    assert texts[0] == "COLAV colregs: MMSI 235012345 at 3.0 m"
    sep = link.of("NAMED_VALUE_FLOAT")[-1]
    assert sep.name == "COLAV_SEP" and 3.0 <= sep.value < 16.0 - 3.5 - 3.5   # sigma shrinks with reports
    node.handle(ap.heartbeat(GUIDED))
    # the contact moves away (its track follows it): back to free navigation, hand back AUTO
    sail(node, ap, clock, 3.0, 5.0, extra=lambda t: [ap.ais(235012345, 12.0, 40.0 + 10 * t)])
    modes = [m.param2 for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes[-1] == AUTO
    node.handle(ap.heartbeat(AUTO))
    n_targets = len(link.of("SET_POSITION_TARGET_LOCAL_NED"))
    sail(node, ap, clock, 5.0, 6.0, extra=lambda t: [ap.ais(235012345, 12.0, 40.0 + 10 * t)])
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) == n_targets
    assert node.resume_mode is None


def test_that_an_operator_in_manual_keeps_control_even_near_a_contact():
    node, link, clock = make_node(guided_always=False)
    ap = AutopilotMessages()
    boot(node, ap, MANUAL, goal=(60.0, 0.0))
    sail(node, ap, clock, 1.0, 2.0, extra=lambda t: [ap.ais(235012345, 12.0, 0.0)])
    assert not link.of("SET_POSITION_TARGET_LOCAL_NED")
    assert not [m for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]


def test_that_commanding_stops_two_seconds_after_the_last_heartbeat_and_resumes_when_it_returns():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    sail(node, ap, clock, 1.0, 1.5)
    assert node.link_ok
    sent_before = len(link.of("SET_POSITION_TARGET_LOCAL_NED"))
    sail(node, ap, clock, 1.5, 4.0)  # telemetry continues, heartbeats do not: 2.5 s of wall time
    during = len(link.of("SET_POSITION_TARGET_LOCAL_NED")) - sent_before
    assert not node.link_ok and node.watchdog.losses == 1
    # the last heartbeat came at boot, 0.5 s of wall time before this stretch: 1.5 s more commanded
    assert 14 <= during <= 16
    quiet = len(link.of("SET_POSITION_TARGET_LOCAL_NED"))
    sail(node, ap, clock, 4.0, 5.0)
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) == quiet
    node.handle(ap.heartbeat(GUIDED))
    assert node.link_ok
    sail(node, ap, clock, 5.0, 6.0)
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= quiet + 9
    assert any("link back" in m.text for m in link.of("STATUSTEXT"))
    asked = [m for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    # 7 intervals at boot (telemetry, AIS_VESSEL, SYSTEM_TIME, GPS_RAW_INT, EKF_STATUS_REPORT), 7 again when it came back
    assert len(asked) == 14


def test_that_actuators_output_sends_the_allocation_as_pwm_in_manual():
    node, link, clock = make_node(output="actuators", arm=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED, goal=(30.0, 0.0))
    node.handle(ap.heartbeat(GUIDED, armed=False))
    sail(node, ap, clock, 1.0, 3.0)
    cmds = link.of("COMMAND_LONG")
    assert [m.param2 for m in cmds if m.command == mavlink.MAV_CMD_DO_SET_MODE][0] == MANUAL
    assert [m.param1 for m in cmds if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM][0] == 1.0
    rc = link.of("RC_CHANNELS_OVERRIDE")
    assert len(rc) == pytest.approx(20, abs=1)
    # the last override carries the last allocation through cybership2.toml's [[pwm]] table, by hand:
    # forces on ch1/3/5 (stbd, port, tunnel): 1100-1500-1900 us for -2..2 N, 10 us deadband around trim;
    # azimuths on ch2/4 (stbd, port): 1100-1500-1900 us for -35..35 deg, no deadband
    alloc = node.last_output.allocation
    names = [a.name for a in node.vessel.actuator]
    f = {n: float(alloc.force_n[i]) for i, n in enumerate(names)}
    az = {n: math.degrees(float(alloc.azimuth_rad[i])) for i, n in enumerate(names)}

    def force_pwm(f_n):
        if f_n == 0.0:
            return 1500
        return round(1500 + math.copysign(10 + 390 * min(abs(f_n) / 2.0, 1.0), f_n))

    expected = {1: force_pwm(f["stbd_azimuth"]), 2: round(1500 + 400 * az["stbd_azimuth"] / 35.0),
                3: force_pwm(f["port_azimuth"]), 4: round(1500 + 400 * az["port_azimuth"] / 35.0),
                5: force_pwm(f["bow_tunnel"])}
    last = rc[-1]
    assert {i: getattr(last, f"chan{i}_raw") for i in range(1, 6)} == pytest.approx(expected, abs=1)
    # goal dead ahead: both azimuths push forward (> trim + deadband), channels 6-18 untouched
    assert last.chan1_raw > 1510 and last.chan3_raw > 1510
    assert all(getattr(last, f"chan{i}_raw") == 65535 for i in range(6, 19))


def test_that_other_systems_bad_fields_and_fixes_without_gnss_are_counted_not_used():
    node, link, clock = make_node(guided_always=True)
    ap, stranger = AutopilotMessages(1), AutopilotMessages(42)
    boot(node, ap, GUIDED)
    node.handle(stranger.attitude(1.0))                      # not a peer position: unexpected
    nan_att = ap.wire(ap.mav.attitude_encode(1000, 0.0, 0.0, float("nan"), 0, 0, 0))
    node.handle(nan_att)
    node.handle(ap.wire(ap.mav.global_position_int_encode(1000, 0, 0, 0, 0, 0, 0, 0, 0)))  # no fix yet
    c = node.stats.counters
    assert c["unexpected_sysid"] == 1
    assert c["rejected.ATTITUDE.yaw"] == 1
    assert c["rejected.GLOBAL_POSITION_INT.lat/lon"] == 1
    assert node.own.fix is None and node.own.attitude is None


def test_that_a_peers_position_becomes_a_track_and_silent_contacts_expire():
    node, link, clock = make_node(guided_always=True)
    ap, peer = AutopilotMessages(1), AutopilotMessages(2)
    boot(node, ap, GUIDED)
    sail(node, ap, clock, 1.0, 2.0, extra=lambda t: [peer.fix(t, 20.0, 5.0, (0.0, -0.5), 270.0),
                                                   ap.ais(235012345, -50.0, 0.0)])
    obs = {o.ident: o for o in node.tracker.obstacles_at(node.t_s)}
    assert set(obs) == {"sysid:2", "mmsi:235012345"}
    np.testing.assert_allclose(obs["sysid:2"].pos_ned_m, [20.0, 5.0 - 0.5 * 0.0], atol=0.3)
    np.testing.assert_allclose(obs["sysid:2"].vel_ned_mps, [0.0, -0.5], atol=0.05)
    assert obs["mmsi:235012345"].hull_radius_m == 2.0          # 4 m x 4 m: r = max(4, 4) / 2
    expiry = node.settings.tracking.expiry_s
    sail(node, ap, clock, 2.0, 2.0 + expiry + 0.5, rate_hz=2.0,
         extra=lambda t: [peer.fix(t, 20.0, 5.0 - 0.5 * (t - 1.9), (0.0, -0.5), 270.0)])
    assert node.tracker.idents == ["sysid:2"]


def test_that_mode_text_names_the_contact_and_its_separation():
    class Out:
        mode, nearest_id, nearest_separation_m = "emergency", "mmsi:235012345", 3.21
    assert mode_text(Out()) == "COLAV emergency: MMSI 235012345 at 3.2 m"


def test_that_a_lost_gps_fix_stops_commanding_says_so_and_resumes_when_it_is_back():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    gps = lambda fix_type: lambda t: [ap.wire(ap.mav.gps_raw_int_encode(int(t * 1e6), fix_type, 0, 0, 0, 0, 0, 0, 0, 12))]  # noqa: E731
    sail(node, ap, clock, 1.0, 2.0, extra=gps(3))
    n0 = len(link.of("SET_POSITION_TARGET_LOCAL_NED"))
    assert n0 >= 9
    sail(node, ap, clock, 2.0, 3.0, extra=gps(1))                # heartbeat-free stretch is short: link stays up
    node.handle(ap.heartbeat(GUIDED))
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) == n0
    assert node.stats.counters["position_lost"] == 1 and node.stats.counters["no_position"] >= 9
    assert "COLAV position lost: GPS fix type 1" in [m.text for m in link.of("STATUSTEXT")]
    sail(node, ap, clock, 3.0, 4.0, extra=gps(3))
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= n0 + 9
    assert "COLAV position back: commanding resumes" in [m.text for m in link.of("STATUSTEXT")]
    assert node.stats_dict()["position_ok"]


def test_that_fixes_stopping_while_heartbeats_go_on_is_a_lost_position():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    sail(node, ap, clock, 1.0, 2.0)
    for _ in range(8):                                          # 4 s of heartbeats, no fixes
        clock.t += 0.5
        node.handle(ap.heartbeat(GUIDED))
        node.tick()
    assert node.link_ok and node.position_problem == "no GLOBAL_POSITION_INT for 3 s"
    assert node.stats.counters["position_lost"] == 1
    assert node.stats_dict()["position_ok"] is False


def test_that_an_autopilot_reboot_restarts_the_time_base_and_commanding_goes_on():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED, goal=(60.0, 0.0))
    sail(node, ap, clock, 50.0, 52.0, extra=lambda t: [ap.ais(235012345, 16.0, 0.0)])
    assert node.tracker.idents == ["mmsi:235012345"]
    seps_before = len(link.of("NAMED_VALUE_FLOAT"))
    node.handle(ap.heartbeat(GUIDED))
    accepted = node.tracker.counters.accepted
    sail(node, ap, clock, 0.2, 0.6)                             # time_boot_ms back near 0: four fixes, a candidate
    assert node.stats.counters.get("autopilot_reboots", 0) == 0 and node.tracker.idents == ["mmsi:235012345"]
    sail(node, ap, clock, 0.6, 0.7)                             # the fifth in a row, none of the old clock: a reboot
    assert node.stats.counters["autopilot_reboots"] == 1 and node.tracker.idents == []
    assert "COLAV autopilot rebooted: tracks cleared" in [m.text for m in link.of("STATUSTEXT")]
    for m in ap.mission(60.0, 0.0):                             # the mission is read again
        node.handle(m)
    n0 = len(link.of("SET_POSITION_TARGET_LOCAL_NED"))
    sail(node, ap, clock, 0.7, 2.0, extra=lambda t: [ap.ais(235012345, 16.0, 0.0)])
    targets = link.of("SET_POSITION_TARGET_LOCAL_NED")[n0:]
    assert len(targets) >= 12 and all(t.time_boot_ms < 2100 for t in targets)
    assert len(link.of("NAMED_VALUE_FLOAT")) > seps_before      # COLAV_SEP on the new clock at once
    d = node.stats_dict()
    assert d["time_in_mode_s"]["free"] + d["time_in_mode_s"]["colregs"] == pytest.approx(1.9 + 1.3, abs=0.3)
    # the tracker's counters go on across the reboot (before: a new tracker, the old counts lost)
    assert d["tracker"]["accepted"] >= accepted + 13 and d["tracker"]["cleared"] == 1


def test_that_forged_fixes_with_an_old_time_from_the_autopilots_sysid_wipe_nothing():
    # The fuzz finding: one GLOBAL_POSITION_INT from sysid 1 claiming time_boot_ms 0 was a "reboot".
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED, goal=(60.0, 0.0))
    forged = [0.0, 0.001, 4.0e6, 1.0, 1.1, 1.2, 1.3]           # even four consistent ones in a row
    k = iter(range(10**6))

    def attack(t):
        return [ap.heartbeat(GUIDED), ap.ais(235012345, 16.0, 0.0)] + [
            ap.fix(forged[next(k) % len(forged)], 500.0, 500.0) for _ in range(4)]
    sail(node, ap, clock, 49.0, 50.0, extra=lambda t: [ap.ais(235012345, 16.0, 0.0)])   # the clock is known
    sail(node, ap, clock, 50.0, 55.0, extra=attack)
    assert node.stats.counters.get("autopilot_reboots", 0) == 0
    assert node.tracker.idents == ["mmsi:235012345"] and node.mission.goal_latlon_deg(None) is not None
    assert node.t_s == pytest.approx(54.9)
    clock_stats = node.stats_dict()["autopilot_clock"]
    assert clock_stats["candidate_frames"] == 200 and clock_stats["candidates_refuted"] >= 45
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= 45   # commanding went on at 10 Hz
    # and none of them was steered by the forged position 700 m away (own ship stays at the origin)
    assert all(abs(m.vx) < 3.0 for m in link.of("SET_POSITION_TARGET_LOCAL_NED"))


def test_that_a_system_time_off_our_clock_is_not_believed():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    sail(node, ap, clock, 50.0, 51.0)
    node.handle(ap.wire(ap.mav.system_time_encode(1_700_000_000_000_000, 50_950)))
    node.handle(ap.wire(ap.mav.system_time_encode(1_800_000_000_000_000, 0)))       # forged: boot time 0
    assert node.stats.counters["system_time_off_clock"] == 1
    assert node.ais.utc_s(51.0) == pytest.approx(1_700_000_000.05)


def test_that_ais_dimensions_beyond_the_largest_ship_are_clamped_and_counted():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    lat, lon = geodesy.ned_to_geodetic(900.0, 0.0, HOME)
    big = ap.wire(ap.mav.ais_vessel_encode(235012345, round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 70,
                                           400, 400, 30, 30, b"", b"", 0, 2 | 4 | 64))   # bow 400 + stern 400
    sail(node, ap, clock, 50.0, 50.5, extra=lambda t: [big])
    assert node.stats.counters["ais_dimensions_clamped"] == 4     # 5 sent, the first before our first fix
    (ob,) = node.tracker.obstacles_at(50.5)
    assert ob.hull_radius_m == pytest.approx(230.0)        # 800 m long said, 460 m taken


def test_that_an_exception_in_the_pilot_is_counted_as_such_logged_once_and_commanding_resumes_after(monkeypatch):
    import companion.node.loop as loop
    logs = []
    node, link, clock = make_node(guided_always=True)
    node.log = logs.append
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    real = loop.pilot_step
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if 5 <= calls["n"] < 15:
            raise FloatingPointError("injected")
        return real(*args, **kwargs)

    monkeypatch.setattr(loop, "pilot_step", flaky)
    sail(node, ap, clock, 1.0, 3.0)
    c = node.stats.counters
    assert c["pilot_error"] == 10 and not any(k.startswith("error.") for k in c)
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) == 20 - 10
    assert sum("Traceback" in text for text in logs) == 1 and "FloatingPointError: injected" in "".join(logs)
    assert [m.text for m in link.of("STATUSTEXT")].count("COLAV pilot error: commanding stopped") == 1


# -- direct AIS (--ais) beside AIS_VESSEL -----------------------------------------------------------
class ListInput:
    """Stands in for companion.link.ais_input.AisInput: hands out queued NMEA lines."""

    url = "test:queue"

    def __init__(self):
        self.lines, self.counters = [], {}

    def poll(self):
        out, self.lines = self.lines, []
        return out

    def close(self):
        pass


def _nmea_type1(mmsi, north_m, east_m, second, sog_kn=5.0, cog_deg=90.0):
    from pyais import encode_dict
    lat, lon = geodesy.ned_to_geodetic(north_m, east_m, HOME)
    return encode_dict({"msg_type": 1, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": sog_kn, "course": cog_deg,
                        "heading": int(cog_deg), "second": second}, talker_id="AI", sentence_type="VDM",
                       radio_channel="A")


def test_that_a_ship_heard_directly_and_relayed_by_the_autopilot_is_one_track_fed_by_the_direct_feed():
    s = load_settings()
    link, clock, feed = MemoryLink(), Clock(), ListInput()
    node = Node(link, s, load_vessel(s.vessel_model), NodeOptions(disc_radius_m=3.5, hull_radius_m=2.0),
                clock=clock, log=lambda text: None, ais_inputs=[feed])
    ap = AutopilotMessages()
    boot(node, ap, AUTO)
    unix0 = 1_699_999_980                                  # a whole minute: UTC second = boot second
    sail(node, ap, clock, 0.0, 10.1, extra=lambda t: [ap.wire(ap.mav.system_time_encode(
        int((unix0 + t) * 1e6), int(t * 1000)))] if abs(t % 1.0) < 1e-6 else [])
    assert node.t_s == pytest.approx(10.0)
    feed.lines = _nmea_type1(235000001, 40.0, 20.0, second=8)    # fix in UTC second 8, heard at 10.0
    node.poll_ais()
    for m in (ap.ais(235000001, 40.0, 20.0), ap.ais(235000002, -30.0, 5.0)):   # relayed too, and another ship
        node.handle(m)
    assert node.tracker.idents == ["mmsi:235000001", "mmsi:235000002"]
    t_fix, x, _ = node.tracker.state("mmsi:235000001")
    assert t_fix == pytest.approx(10.0 - 1.5)                   # age by the UTC second: 10.0 - 8.5
    assert x[3] == pytest.approx(5.0 * 1852 / 3600, abs=1e-6)   # east at 5 kn, from the direct report
    stats = node.stats_dict()
    assert stats["counters"]["ais_duplicate.mavlink"] == 1
    assert stats["ais"]["duplicates"] == {"mavlink": 1}
    assert stats["ais"]["contacts"]["dated_by_utc_second"] == 1
    assert stats["tracker"]["accepted"] == 2


# -- AIS starvation and contacts lost mid-encounter (issue 16) ---------------------------------------
def _ais_type(ap, value):
    return ap.wire(ap.mav.param_value_encode(b"AIS_TYPE", float(value), mavlink.MAV_PARAM_TYPE_INT8, 900, 17))


def _set_modes(link):
    return [m.param2 for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]


def _heartbeat_each_second(ap, mode, more=lambda t: []):
    return lambda t: ([ap.heartbeat(mode)] if abs(t - round(t)) < 1e-6 else []) + more(t)


def test_that_a_silent_ship_in_the_band_is_held_the_takeover_kept_and_the_starvation_said_once():
    node, link, clock = make_node()
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(60.0, 0.0))
    assert [m.param_id for m in link.of("PARAM_REQUEST_READ")] == ["AIS_TYPE"]   # asked on boot's wall-clock tick
    node.handle(_ais_type(ap, 1))
    sail(node, ap, clock, 1.0, 3.0, extra=lambda t: [ap.ais(235012345, 16.0, 0.0)])   # static, 16 m ahead
    assert set(_set_modes(link)) == {GUIDED}                   # taken over (asked again each second)
    node.handle(ap.heartbeat(GUIDED))
    # AIS_VESSEL stops (a ground station takes the updates): 47 s of silence, the ship still there
    sail(node, ap, clock, 3.0, 50.0, rate_hz=2.0, extra=_heartbeat_each_second(ap, GUIDED))
    texts = [m.text for m in link.of("STATUSTEXT")]
    assert texts.count("COLAV AIS_VESSEL starved: MMSI 235012345") == 1
    assert texts.count("COLAV MMSI 235012345 lost in band: holding") == 1
    assert node.tracker.idents == ["mmsi:235012345"]            # not dropped after expiry_s (30 s)
    assert AUTO not in _set_modes(link)                         # no hand-back while it is held
    assert node.last_output.mode != "free"
    stats = node.stats_dict()["ais"]
    assert stats["starvation"]["events"] == 1 and stats["starvation"]["active"]
    assert 36.0 <= stats["starvation"]["seconds"] <= 38.0      # from 10 s after the last report (2.9 s) to 50 s
    assert stats["lost"] == {"mmsi:235012345": 1} and stats["ais_type"] == 1
    # it never reappears and a static prediction never clears: dropped after lost_hold_max_s (120 s), handed back
    sail(node, ap, clock, 50.0, 126.0, rate_hz=2.0, extra=_heartbeat_each_second(ap, GUIDED))
    assert node.tracker.idents == [] and _set_modes(link)[-1] == AUTO


def test_that_a_silent_ship_predicted_clear_lets_the_takeover_end():
    node, link, clock = make_node()
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(60.0, 0.0))
    node.handle(_ais_type(ap, 1))
    sail(node, ap, clock, 1.0, 3.0, extra=lambda t: [ap.ais(235012346, 14.0, -2.0 + 1.0 * t, sog_mps=1.0,
                                                             cog_deg=90.0)])
    assert set(_set_modes(link)) == {GUIDED}                   # taken over (asked again each second)
    node.handle(ap.heartbeat(GUIDED))
    sail(node, ap, clock, 3.0, 40.0, rate_hz=2.0, extra=_heartbeat_each_second(ap, GUIDED))
    # its prediction sails east at 1 m/s and leaves the band long before the uncertainty could hold it
    assert _set_modes(link)[-1] == AUTO
    handed_back = [t for t, mode, _ in node.stats.mode_changes if mode == "free"][-1]
    assert 3.0 < handed_back < 33.0                              # while it was silent, before expiry
    texts = [m.text for m in link.of("STATUSTEXT")]
    assert not any("lost in band" in x for x in texts)         # it was clear of the band when it expired


def test_that_no_starvation_is_said_when_the_autopilot_has_no_ais():
    node, link, clock = make_node()
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(60.0, 0.0))
    node.handle(_ais_type(ap, 0))
    sail(node, ap, clock, 1.0, 3.0, extra=lambda t: [ap.ais(235012347, 16.0, 0.0)])
    sail(node, ap, clock, 3.0, 20.0, rate_hz=2.0, extra=_heartbeat_each_second(ap, GUIDED))
    assert not any("starved" in m.text for m in link.of("STATUSTEXT"))
    assert node.stats_dict()["ais"]["starvation"]["events"] == 0


def test_that_a_lost_ship_heard_again_is_said_reacquired_and_the_starvation_over():
    node, link, clock = make_node()
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(60.0, 0.0))
    node.handle(_ais_type(ap, 1))
    sail(node, ap, clock, 1.0, 3.0, extra=lambda t: [ap.ais(235012348, 16.0, 0.0)])
    sail(node, ap, clock, 3.0, 40.0, rate_hz=2.0, extra=_heartbeat_each_second(ap, GUIDED))
    sail(node, ap, clock, 40.0, 42.0, rate_hz=2.0,
         extra=_heartbeat_each_second(ap, GUIDED, lambda t: [ap.ais(235012348, 16.0, 0.0)]))
    texts = [m.text for m in link.of("STATUSTEXT")]
    assert texts.index("COLAV MMSI 235012348 lost in band: holding") < texts.index("COLAV MMSI 235012348 reacquired")
    assert texts.index("COLAV AIS_VESSEL starved: MMSI 235012348") < texts.index("COLAV AIS_VESSEL back")
    assert not node.stats_dict()["ais"]["starvation"]["active"]


def test_that_ais_reports_placed_on_our_own_hull_never_become_tracks_and_commanding_goes_on():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    # our hull is 2 m in radius; one forged ship on our position, one 1 m off it, one real ship 60 m east
    sail(node, ap, clock, 10.0, 12.0, pos=(5.0, 0.0),
         extra=lambda t: [ap.ais(235000001, 5.0, 0.0), ap.ais(235000002, 5.0, 1.0), ap.ais(235000003, 5.0, 60.0)])
    assert node.tracker.idents == ["mmsi:235000003"]
    # every report after our first control step is refused (the first ones arrive before we know where we are)
    assert node.tracker.counters.implausible_inside_hull >= 2 * 18
    assert node.stats_dict()["tracker"]["implausible_inside_hull"] == node.tracker.counters.implausible_inside_hull
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= 18


def _with_guided_turn(**turn_over):
    s = load_settings()
    s = dataclasses.replace(s, link=dataclasses.replace(s.link, guided_always=True),
                            guided_turn=dataclasses.replace(s.guided_turn, **turn_over))
    link, clock = MemoryLink(), Clock()
    node = Node(link, s, load_vessel(s.vessel_model), NodeOptions(disc_radius_m=3.5, hull_radius_m=2.0),
                clock=clock, log=lambda text: None)
    return node, link, clock


@pytest.mark.parametrize("enabled", [False, True])
def test_that_with_guided_turn_a_goal_behind_is_asked_90_deg_off_the_bow_at_the_turn_speed(enabled):
    # heading north, the goal 30 m south: the pilot's velocity is due south, 180 deg off the bow. With [guided_turn]
    # (no contact: the shorter way; at exactly 180 deg, starboard) the target is 90 deg to starboard = due east at
    # turn_speed_mps; without it, the pilot's velocity as it is.
    node, link, clock = _with_guided_turn(enabled=enabled, turn_speed_mps=0.1)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED, goal=(-30.0, 0.0))
    sail(node, ap, clock, 1.0, 2.0)
    last = link.of("SET_POSITION_TARGET_LOCAL_NED")[-1]
    if enabled:
        assert (last.vx, last.vy) == pytest.approx((0.0, 0.1), abs=1e-6)
        assert node.stats.counters["guided_turn_steps"] == 1
    else:
        assert last.vx < -0.1 and last.vy == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("reopen_m", [0.0, 3.0])
def test_that_a_boat_drifted_off_its_goal_after_arriving_avoids_again_only_with_reopen_goal(reopen_m):
    node, link, clock = make_node(guided_always=False, reopen_goal_m=reopen_m)
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(30.0, 0.0))
    hb = [ap.heartbeat(AUTO)]
    sail(node, ap, clock, 1.0, 2.0, pos=(29.8, 0.0), extra=lambda t: hb)             # within the arrival radius
    assert node.memory.mode == "arrived"
    sail(node, ap, clock, 2.0, 3.0, pos=(26.5, 0.0), extra=lambda t: hb)             # loitered / coasted 3.5 m off it, nobody near
    assert node.memory.mode == "arrived"
    # a static vessel 16 m off: disc separation 3.0 m on its first report (see the takeover test above), in the
    # above reopen_separation_m (default 1.5 m): a parked boat does not start a dance with its neighbours
    sail(node, ap, clock, 3.0, 4.0, pos=(26.5, 0.0), extra=lambda t: [*hb, ap.ais(235012345, 42.5, 0.0)])
    assert node.memory.mode == "arrived"
    # 14 m off: 14 - 3.5 - 9.5 = 1.0 m <= 1.5 m: the goal is open again (with reopen_goal_m) and the node takes over
    sail(node, ap, clock, 4.0, 5.0, pos=(26.5, 0.0), extra=lambda t: [*hb, ap.ais(235012346, 26.5, 14.0)])
    assert (node.memory.mode == "arrived") == (reopen_m == 0.0)
    modes = [m.param2 for m in link.of("COMMAND_LONG") if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes == ([GUIDED] if reopen_m else [])
    assert node.stats.counters.get("goal_reopened", 0) == (1 if reopen_m else 0)



def test_that_a_forged_first_fix_sets_neither_the_clock_nor_our_position():
    node, link, clock = make_node(guided_always=True)
    ap = AutopilotMessages()
    boot(node, ap, GUIDED)
    node.handle(ap.fix(4000.0, 500.0, 500.0))          # before the real autopilot's first: a forged one
    assert node.t_s is None and node.own.fix is None
    for k in range(CONFIRM_FRAMES):
        node.handle(ap.fix(20.0 + 0.1 * k, 1.0, 0.0))
    assert node.t_s == pytest.approx(20.0 + 0.1 * (CONFIRM_FRAMES - 1))
    assert node.own.to_ned(node.own.fix.lat_deg, node.own.fix.lon_deg) == pytest.approx((1.0, 0.0), abs=0.01)
    assert node.stats_dict()["autopilot_clock"]["start_series_dropped"] == 1
    assert node.stats.counters.get("autopilot_reboots", 0) == 0
    assert len(link.of("SET_POSITION_TARGET_LOCAL_NED")) == 1   # commanding from the fifth real fix on


@pytest.mark.parametrize("approach_m", [0.0, 5.0])
def test_that_with_final_approach_an_unconstrained_last_stretch_is_the_autopilots_waypoint_until_a_contact_binds(
        approach_m):
    # GUIDED (taken over), the goal 4 m north, a static vessel 16 m east: disc separation 3.0 m on its first report
    # (see the takeover test above), in the COLREGs band, abeam and clear of the way north, so V = U.
    node, link, clock = make_node(guided_always=False, final_approach_m=approach_m)
    ap = AutopilotMessages()
    boot(node, ap, AUTO, goal=(30.0, 0.0))
    contact = ap.ais(235012345, 26.0, 16.0)
    sail(node, ap, clock, 1.0, 1.5, pos=(26.0, 0.0), extra=lambda t: [ap.heartbeat(AUTO), contact])
    assert node.memory.mode == "colregs"
    n_vel = len(link.of("SET_POSITION_TARGET_LOCAL_NED"))
    sail(node, ap, clock, 1.5, 3.0, pos=(26.0, 0.0), extra=lambda t: [ap.heartbeat(GUIDED), contact])
    out = node.last_output
    assert np.hypot(*(out.chosen_vel_ned_mps - out.desired_vel_ned_mps)) < 1e-6 and out.chosen_vel_ned_mps[0] > 0.3
    targets = link.of("SET_POSITION_TARGET_GLOBAL_INT")
    if approach_m == 0.0:
        assert not targets and len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= n_vel + 14
        return
    # once, then again after command_retry_s (1 s) while the autopilot has not reported it: 1.5 s of GUIDED -> 2
    lat, lon = geodesy.ned_to_geodetic(30.0, 0.0, HOME)
    assert len(targets) == 2 and len(link.of("SET_POSITION_TARGET_LOCAL_NED")) == n_vel
    assert all(t.type_mask == 3576 and t.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
               and (t.lat_int, t.lon_int) == (round(lat * 1e7), round(lon * 1e7)) for t in targets)
    assert node.stats.counters["final_approaches"] == 1
    reported = ap.wire(ap.mav.position_target_global_int_encode(3000, 6, 3576, round(lat * 1e7), round(lon * 1e7),
                                                                0, 0, 0, 0, 0, 0, 0, 0, 0))
    node.handle(reported)
    sail(node, ap, clock, 3.0, 5.0, pos=(26.0, 0.0), extra=lambda t: [ap.heartbeat(GUIDED), contact])
    assert len(link.of("SET_POSITION_TARGET_GLOBAL_INT")) == 2        # reported: not sent again
    # the vessel moves to dead ahead, 9 m off: the pilot's velocity departs from U -> velocity targets at once
    ahead = ap.ais(235012345, 35.0, 0.0)
    sail(node, ap, clock, 5.0, 6.0, pos=(26.0, 0.0), extra=lambda t: [ap.heartbeat(GUIDED), ahead])
    assert not node.approach and len(link.of("SET_POSITION_TARGET_LOCAL_NED")) >= n_vel + 5


def test_that_the_loops_allclose_is_numpys_on_random_near_far_and_non_finite_points():
    from companion.node.loop import _allclose
    rng = np.random.default_rng(4)
    special = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e-9]
    for _ in range(3000):
        b = rng.normal(size=2) * rng.choice([1e-9, 1.0, 1e4])
        a = b + rng.normal(size=2) * rng.choice([0.0, 1e-9, 1e-6, 1e-5, 1e-3]) * np.abs(b)
        for v in (a, b):
            if rng.random() < 0.2:
                v[rng.integers(2)] = rng.choice(special)
        assert _allclose(a, b) == np.allclose(a, b), (a, b)
