"""The ArduRover emulation: against the real captures, and its GUIDED, RC override, mission and AUTO logic."""

from __future__ import annotations

import math
import os
import socket
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.geodesy import DEFAULT_HOME, geodetic_to_ned  # noqa: E402
from companion.vessel import VesselModel, load_vessel, rk4_step, wrap_pi  # noqa: E402
from sim_bridge import autopilot as ap  # noqa: E402
from sim_bridge.mavlink_endpoint import DEFAULT_INTERVALS_S, Client, Endpoint, GeoBatch, ShipView  # noqa: E402

FIXTURES = Path(os.environ["ARDUROVER_FIXTURES"])
GUIDED_TLOG = FIXTURES / "motorboat_guided_ais.tlog"
MANUAL_TLOG = FIXTURES / "motorboat_manual_rc_override.tlog"
VESSEL = load_vessel("cybership2")
MODEL = VesselModel.from_config(VESSEL)
DT = 0.02


@pytest.fixture(scope="module")
def guided_capture(capture) -> list:
    return capture(GUIDED_TLOG.name)


@pytest.fixture(scope="module")
def manual_capture(capture) -> list:
    return capture(MANUAL_TLOG.name)


def params(**kw) -> ap.AutopilotParams:
    base = dict(sysid=1, vessel=VESSEL, target_ned_m=(20.0, 10.0), boot_s=0.0, ekf_ready_s=0.0)
    base.update(kw)
    return ap.AutopilotParams(**base)


class FakeClient:
    """Collects what an Endpoint sends to one client."""

    def __init__(self):
        self.sent = []
        self.closed = False
        self.intervals_s = {}
        self.next_due_s = {}

    def send(self, msg, sysid=None):
        self.sent.append(msg)

    def close(self):
        self.closed = True

    def of(self, mtype):
        return [m for m in self.sent if m.get_type() == mtype]


def from_gcs(msg, sysid=255, compid=190):
    """A message as the endpoint would decode it from a GCS (packed and parsed, so src ids are set)."""
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    dec = mavlink.MAVLink(None)
    return dec.parse_buffer(msg.pack(enc))[0]


@pytest.fixture
def endpoint():
    ep = Endpoint("craft1", params(), "127.0.0.1", 0)
    ep.state = ap.AutopilotState(mode=ap.Mode.MANUAL)
    yield ep
    ep.close()


def view_of(eta, nu, t_s=12.345) -> ShipView:
    c, s = math.cos(eta[2]), math.sin(eta[2])
    vel = np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1]])
    return ShipView(t_s, np.asarray(eta, float), np.asarray(nu, float), vel, GeoBatch([eta[0]], [eta[1]], DEFAULT_HOME))


def sail(p, st, eta, nu, t0, t1, on_step=None):
    """Run autopilot + hull from t0 to t1; returns (st, eta, nu, texts)."""
    texts = []
    t = t0
    while t < t1 - 1e-9:
        if on_step:
            st = on_step(st, eta, t)
        st, out = ap.step(p, st, eta, nu, t, DT)
        texts += out.texts
        eta, nu = rk4_step(MODEL, eta, nu, out.tau_body, DT)
        t += DT
    return st, eta, nu, texts


# ---------------------------------------------------------------- the captures

def test_heartbeat_base_mode_and_status_match_the_capture_for_every_mode_and_arming_seen(guided_capture,
                                                                                            manual_capture):
    seen = {}
    for m in guided_capture + manual_capture:
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
            armed = bool(m.base_mode & 0x80)
            seen[(m.custom_mode, armed)] = (m.base_mode, m.system_status, m.type, m.autopilot)
    assert {(0, False), (0, True), (15, False), (15, True), (16, False)} <= set(seen)
    for (custom, armed), (base, status, mtype, autopilot) in seen.items():
        st = ap.AutopilotState(mode=ap.Mode(custom), armed=armed)
        assert ap.heartbeat_fields(st) == (base, custom, status)
        assert (mtype, autopilot) == (11, 3)


def test_telemetry_has_the_captures_units_and_scalings(guided_capture, endpoint):
    # capture: pairs of GLOBAL_POSITION_INT / LOCAL_POSITION_NED / ATTITUDE with one time_boot_ms
    by_t = {}
    for m in guided_capture:
        if m.get_type() in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE"):
            by_t.setdefault(m.time_boot_ms, {})[m.get_type()] = m
    moving = [d for d in by_t.values() if len(d) == 3 and abs(d["LOCAL_POSITION_NED"].vx) > 1.0]
    assert len(moving) > 50

    def relations(g, lpn, att):
        return (g.vx - 100 * lpn.vx, g.vy - 100 * lpn.vy,                      # cm/s vs m/s
                wrap_pi(math.radians(g.hdg / 100) - att.yaw))                  # cdeg vs rad

    for d in moving:
        dvx, dvy, dpsi = relations(d["GLOBAL_POSITION_INT"], d["LOCAL_POSITION_NED"], d["ATTITUDE"])
        assert abs(dvx) <= 1.0 and abs(dvy) <= 1.0 and abs(dpsi) < math.radians(0.5)

    eta, nu = [5.0, -3.0, math.radians(250.0)], [1.5, 0.1, 0.05]
    endpoint._view = view_of(eta, nu)
    g = endpoint._build(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 12.345)
    lpn = endpoint._build(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 12.345)
    att = endpoint._build(mavlink.MAVLINK_MSG_ID_ATTITUDE, 12.345)
    dvx, dvy, dpsi = relations(g, lpn, att)
    assert abs(dvx) <= 0.5 and abs(dvy) <= 0.5 and abs(dpsi) < math.radians(0.01)
    assert 0 <= g.hdg < 36000 and g.time_boot_ms == lpn.time_boot_ms == att.time_boot_ms == 12345
    n, e = geodetic_to_ned(g.lat * 1e-7, g.lon * 1e-7)
    assert (n, e) == pytest.approx((5.0, -3.0), abs=0.02)  # degE7 is ~1 cm
    assert (lpn.x, lpn.y) == pytest.approx((5.0, -3.0))
    assert att.yaw == pytest.approx(wrap_pi(math.radians(250.0))) and att.yawspeed == pytest.approx(0.05)
    assert g.alt == g.relative_alt == 0  # mm, on the water at home altitude 0 m


def test_servo_output_raw_follows_the_captures_layout_in_guided(guided_capture):
    caps = [m for m in guided_capture if m.get_type() == "SERVO_OUTPUT_RAW"]
    for m in caps:
        others = [getattr(m, f"servo{i}_raw") for i in (2, *range(4, 17))]
        assert others == [0] * 14 and 1000 <= m.servo1_raw <= 2000 and 1000 <= m.servo3_raw <= 2000
    p = params()
    st = ap.AutopilotState(mode=ap.Mode.GUIDED, armed=False)
    st, _ = ap.step(p, st, np.zeros(3), np.zeros(3), 0.0, DT)
    assert st.servo_us[0] == st.servo_us[2] == 1500  # disarmed at trim, like the capture before arming
    st = ap.AutopilotState(mode=ap.Mode.GUIDED, armed=True)
    st = ap.set_position_target_local_ned(p, st, 1, 3527, (0, 0, 0), (0.3, 0.3, 0), 0, 0, np.zeros(3), 0.0)
    st, out = ap.step(p, st, np.zeros(3), np.zeros(3), 0.0, DT)
    assert [st.servo_us[i] for i in (1, *range(3, 16))] == [0] * 14
    # right turn and forward thrust: steering and throttle above trim, as in the capture's turn east
    assert st.servo_us[0] > 1500 and st.servo_us[2] > 1500
    assert st.servo_us[0] == round(1500 + 500 * out.tau_body[2] / 2.0)


def test_command_acks_match_the_capture(guided_capture, endpoint):
    cap = {m.command: m for m in guided_capture if m.get_type() == "COMMAND_ACK"}
    c = FakeClient()
    endpoint.clients.append(c)  # STATUSTEXT goes to every client
    t = 5.0
    endpoint.handle(c, from_gcs(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 33, 100000, 0, 0, 0, 0, 0)), t)
    endpoint.handle(c, from_gcs(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)), t)
    endpoint.handle(c, from_gcs(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), t)
    ours = {m.command: m for m in c.of("COMMAND_ACK")}
    for cmd in (511, 176, 400):
        for f in ("command", "result", "progress", "result_param2", "target_system", "target_component"):
            assert getattr(ours[cmd], f) == getattr(cap[cmd], f), (cmd, f)
    assert endpoint.state.mode == ap.Mode.GUIDED and endpoint.state.armed
    assert [t.text for t in c.of("STATUSTEXT")] == ["Throttle armed"]
    cap_text = [m for m in guided_capture if m.get_type() == "STATUSTEXT" and m.text == "Throttle armed"][0]
    assert c.of("STATUSTEXT")[0].severity == cap_text.severity
    assert c.intervals_s[33] == pytest.approx(0.1)


def test_the_guided_timeout_text_is_the_captures_and_the_boat_brakes_to_a_stop_in_guided(guided_capture):
    cap = [m.text for m in guided_capture if m.get_type() == "STATUSTEXT" and m.severity == 4]
    assert ap.GUIDED_TIMEOUT_TEXT in cap
    p = params()
    st = ap.AutopilotState(mode=ap.Mode.GUIDED, armed=True)
    eta, nu = np.zeros(3), np.array([0.4, 0.0, 0.0])
    st = ap.set_position_target_local_ned(p, st, 1, 3527, (0, 0, 0), (0.4, 0.0, 0), 0, 0, eta, 0.0)
    st, eta, nu, texts = sail(p, st, eta, nu, 0.0, 2.98)
    assert texts == [] and not st.guided_stopped and nu[0] > 0.35  # still sailing at 2.98 s
    st, eta, nu, texts = sail(p, st, eta, nu, 2.98, 3.02)
    assert texts == [(4, ap.GUIDED_TIMEOUT_TEXT)] and st.mode == ap.Mode.GUIDED
    st, eta, nu, texts = sail(p, st, eta, nu, 3.02, 20.0)
    assert texts == [] and abs(nu[0]) < 0.02 and st.mode == ap.Mode.GUIDED


# ---------------------------------------------------------------- GUIDED targets

@pytest.mark.parametrize("course_deg, speed", [(90.0, 0.4), (-135.0, 0.3), (180.0, 0.5)])
def test_a_held_velocity_target_converges_to_its_course_and_speed(course_deg, speed):
    p = params()
    st = ap.AutopilotState(mode=ap.Mode.GUIDED, armed=True)
    v = speed * np.array([math.cos(math.radians(course_deg)), math.sin(math.radians(course_deg))])

    def stream(st, eta, t):  # 5 Hz, like the capture's GCS
        if abs(t / 0.2 - round(t / 0.2)) < 1e-6:
            st = ap.set_position_target_local_ned(p, st, 1, 3527, (0, 0, 0), (v[0], v[1], 0), 0, 0, eta, t)
        return st

    st, eta, nu, texts = sail(p, st, np.zeros(3), np.zeros(3), 0.0, 40.0, stream)
    c, s = math.cos(eta[2]), math.sin(eta[2])
    vel = np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1]])
    assert math.degrees(abs(wrap_pi(math.atan2(vel[1], vel[0]) - math.radians(course_deg)))) < 2.0
    assert np.hypot(*vel) == pytest.approx(speed, abs=0.01)
    assert texts == []


def test_targets_are_ignored_outside_guided_or_with_acceleration_not_masked():
    p = params()
    st = ap.AutopilotState(mode=ap.Mode.GUIDED, armed=True)
    assert ap.set_position_target_local_ned(p, st, 1, 3527 & ~(1 << 6), (0, 0, 0), (1, 0, 0), 0, 0,
                                            np.zeros(3), 0.0).guided is None
    manual = ap.AutopilotState(mode=ap.Mode.MANUAL, armed=True)
    assert ap.set_position_target_local_ned(p, manual, 1, 3527, (0, 0, 0), (1, 0, 0), 0, 0,
                                            np.zeros(3), 0.0) == manual


def test_body_frame_velocity_is_turned_by_the_heading_and_clamped_to_the_speed_limit():
    p = params(speed_max_mps=0.5)
    st = ap.AutopilotState(mode=ap.Mode.GUIDED, armed=True)
    eta = np.array([0.0, 0.0, math.radians(30.0)])
    st = ap.set_position_target_local_ned(p, st, ap.FRAME_BODY_NED, 3527, (0, 0, 0), (0.0, 2.0, 0), 0, 0, eta, 0.0)
    assert st.guided.heading_rad == pytest.approx(math.radians(120.0))
    assert st.guided.speed_mps == pytest.approx(0.5)


# ---------------------------------------------------------------- RC overrides

def test_rc_overrides_are_taken_only_from_the_gcs_sysid():
    p = params(gcs_sysid=255)
    st = ap.rc_override(p, ap.AutopilotState(), 1, (1900,) * 18, 0.0)
    assert ap.rc_channels_us(p, st, 0.0) == (1500,) * 18
    st = ap.rc_override(p, st, 255, (1900,) + (65535,) * 17, 0.0)
    assert ap.rc_channels_us(p, st, 0.0) == (1900,) + (1500,) * 17


def test_an_override_expires_after_rc_override_time_per_channel():
    p = params()
    st = ap.rc_override(p, ap.AutopilotState(), 255, (1600, 65535, 1800) + (65535,) * 15, 10.0)
    st = ap.rc_override(p, st, 255, (65535, 65535, 1700) + (65535,) * 15, 11.0)  # ch3 refreshed, ch1 kept
    assert ap.rc_channels_us(p, st, 12.99)[:3] == (1600, 1500, 1700)
    assert ap.rc_channels_us(p, st, 13.0)[:3] == (1500, 1500, 1700)  # ch1: 3.0 s after 10.0
    assert ap.rc_channels_us(p, st, 14.0)[:3] == (1500, 1500, 1500)


def test_zero_releases_channels_1_to_8_and_uint16_max_minus_1_releases_9_to_18():
    p = params()
    st = ap.rc_override(p, ap.AutopilotState(), 255, (1600,) * 18, 0.0)
    st = ap.rc_override(p, st, 255, (0,) + (65535,) * 7 + (0,) + (65534,) + (65535,) * 8, 0.5)
    rc = ap.rc_channels_us(p, st, 1.0)
    assert rc[0] == 1500 and rc[1] == 1600  # ch1 released, ch2 kept
    assert rc[8] == 1600 and rc[9] == 1500  # ch9: 0 ignored; ch10: 65534 released


def test_manual_passes_the_rc_channels_through_the_pwm_table_to_the_thrusters():
    p = params()
    st = ap.AutopilotState(mode=ap.Mode.MANUAL, armed=True)
    # ch1 stbd azimuth force, ch3 port azimuth force: 1900 us is +2 N (table max), azimuths at trim (0 deg)
    st = ap.rc_override(p, st, 255, (1900, 1500, 1900) + (65535,) * 15, 0.0)
    st, out = ap.step(p, st, np.zeros(3), np.zeros(3), 0.1, DT)
    # stbd at (-0.25, 0.25): (1, 0, -0.25) f; port at (-0.25, -0.25): (1, 0, 0.25) f
    np.testing.assert_allclose(out.tau_body, [4.0, 0.0, 0.0], atol=1e-12)
    assert st.servo_us[:5] == (1900, 1500, 1900, 1500, 1500)
    st = ap.rc_override(p, st, 255, (1900, 1500, 0) + (65535,) * 15, 0.2)
    st, out = ap.step(p, st, np.zeros(3), np.zeros(3), 0.3, DT)
    np.testing.assert_allclose(out.tau_body, [2.0, 0.0, -0.5], atol=1e-12)
    # after the expiry every channel is back at trim: no force
    st, out = ap.step(p, st, np.zeros(3), np.zeros(3), 3.3, DT)
    np.testing.assert_allclose(out.tau_body, np.zeros(3), atol=1e-12)


def test_disarmed_the_boat_gets_no_force_whatever_the_mode_or_rc():
    p = params()
    for mode in (ap.Mode.MANUAL, ap.Mode.GUIDED, ap.Mode.AUTO, ap.Mode.HOLD):
        st = ap.rc_override(p, ap.AutopilotState(mode=mode), 255, (1900,) * 18, 0.0)
        _, out = ap.step(p, st, np.zeros(3), np.zeros(3), 0.1, DT)
        assert not out.tau_body.any()


# ---------------------------------------------------------------- modes, arming, mission

def test_arming_needs_the_ekf_unless_forced():
    p = params(ekf_ready_s=10.0)
    st = ap.AutopilotState(mode=ap.Mode.MANUAL)
    st2, result, texts = ap.arm_disarm(p, st, True, False, 5.0)
    assert result == ap.Result.FAILED and not st2.armed and texts
    _, result, _ = ap.arm_disarm(p, st, True, True, 5.0)
    assert result == ap.Result.ACCEPTED
    st3, result, texts = ap.arm_disarm(p, st, True, False, 10.0)
    assert result == ap.Result.ACCEPTED and st3.armed and texts == ((6, "Throttle armed"),)


def test_unknown_modes_fail_and_boot_ends_in_manual():
    p = params(boot_s=2.0)
    st = ap.AutopilotState()
    assert ap.set_mode(p, st, 15, 1.0)[1] == ap.Result.TEMPORARILY_REJECTED
    st, texts = ap.boot(p, st, 2.0)
    assert st.mode == ap.Mode.MANUAL and texts == ((6, "ArduPilot Ready"),)
    assert ap.set_mode(p, st, 99, 2.5)[1] == ap.Result.FAILED
    assert ap.set_mode(p, st, 4, 2.5)[0].mode == ap.Mode.HOLD


def test_auto_sails_to_the_mission_target_and_holds_within_the_waypoint_radius():
    p = params(target_ned_m=(6.0, 4.0))
    st = ap.AutopilotState(mode=ap.Mode.AUTO, armed=True)
    eta, nu, t, texts = np.zeros(3), np.zeros(3), 0.0, []
    while st.mode == ap.Mode.AUTO and t < 60.0:
        st, out = ap.step(p, st, eta, nu, t, DT)
        texts += out.texts
        if st.mode == ap.Mode.AUTO:
            eta, nu = rk4_step(MODEL, eta, nu, out.tau_body, DT)
            t += DT
    assert st.mode == ap.Mode.HOLD and st.mission_complete and ap.mission_current(st)[2] == 5
    assert math.hypot(eta[0] - 6.0, eta[1] - 4.0) <= 0.5
    assert (6, "Mission Complete") in texts
    st, eta, nu, _ = sail(p, st, eta, nu, t, t + 40.0)
    assert st.mode == ap.Mode.HOLD and abs(nu[0]) < 0.01 and math.hypot(nu[0], nu[1]) < 0.03  # stopped


def test_the_mission_protocol_gives_home_and_the_target(endpoint):
    c = FakeClient()
    endpoint.handle(c, from_gcs(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 1.0)
    assert c.of("MISSION_COUNT")[0].count == 2 and c.of("MISSION_COUNT")[0].target_system == 255
    for seq in (0, 1):
        endpoint.handle(c, from_gcs(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0)), 1.0)
    home, wp = c.of("MISSION_ITEM_INT")
    assert (home.seq, home.frame, home.command) == (0, mavlink.MAV_FRAME_GLOBAL_INT, 16)
    assert (home.x, home.y) == (round(DEFAULT_HOME.lat_deg * 1e7), round(DEFAULT_HOME.lon_deg * 1e7))
    assert (wp.seq, wp.frame, wp.command) == (1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16)
    assert geodetic_to_ned(wp.x * 1e-7, wp.y * 1e-7) == pytest.approx((20.0, 10.0), abs=0.02)
    endpoint.handle(c, from_gcs(mavlink.MAVLink_mission_request_int_message(1, 1, 2, 0)), 1.0)
    assert c.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_set_message_interval_is_honoured_and_minus_one_stops_a_stream(endpoint):
    a, b = socket.socketpair()
    try:
        c = Client(a, 1)
        endpoint.handle(c, from_gcs(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 30, 250000, 0, 0, 0, 0, 0)), 0.0)
        endpoint.handle(c, from_gcs(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 1, -1, 0, 0, 0, 0, 0)), 0.0)
        sent = {30: 0, 1: 0, 33: 0}
        t = 0.0
        while t < 10.0 - 1e-9:
            for mid in sent:
                sent[mid] += c.due(mid, t)
            t += DT
        assert sent == {30: 40, 1: 0, 33: 10}  # 4 Hz asked, off, default 1 Hz
        assert DEFAULT_INTERVALS_S[mavlink.MAVLINK_MSG_ID_AIS_VESSEL] is None  # only when asked (MAV1_ADSB 0)
    finally:
        a.close()
        b.close()
