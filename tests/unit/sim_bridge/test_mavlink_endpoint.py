"""The endpoint survives a message whose handling fails, and counts and reports it."""

from __future__ import annotations

import os
import select
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.vessel import load_vessel  # noqa: E402
from sim_bridge import autopilot as ap  # noqa: E402
from sim_bridge.mavlink_endpoint import Endpoint  # noqa: E402


def test_that_a_failing_handler_is_counted_by_message_and_exception_and_the_next_message_still_works(
        monkeypatch, capsys):
    params = ap.AutopilotParams(sysid=1, vessel=load_vessel("cybership2"), target_ned_m=(10.0, 0.0))
    ep = Endpoint("craft1", params, "127.0.0.1", 0)
    gcs = socket.create_connection(("127.0.0.1", ep.port), timeout=30)
    try:
        deadline = time.monotonic() + 30
        client = None
        while client is None:
            assert time.monotonic() < deadline
            client = ep.accept()

        def broken(*_a, **_k):
            raise ValueError("boom")

        monkeypatch.setattr(ap, "set_mode", broken)
        enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        bad = enc.set_mode_encode(1, 1, 4).pack(enc)
        good = enc.param_request_read_encode(1, 1, b"MAV_SYSID", -1).pack(enc)
        gcs.sendall(bad + bad + good)
        parser, replies = mavlink.MAVLink(None), []
        deadline = time.monotonic() + 30
        while sum(ep.errors.values()) < 2 or not any(m.get_type() == "PARAM_VALUE" for m in replies):
            assert time.monotonic() < deadline, (ep.errors, replies)
            if select.select([client.sock], [], [], 0.1)[0]:
                ep.on_readable(client, 10.0)
                client.flush()
            if select.select([gcs], [], [], 0.1)[0]:
                replies += parser.parse_buffer(gcs.recv(65536)) or []
        assert ep.errors == {"SET_MODE: ValueError": 2}                   # the PARAM_VALUE after them came back
        assert "SET_MODE: ValueError (boom)" in capsys.readouterr().err   # said once, then counted
    finally:
        gcs.close()
        ep.close()


def test_that_servo_output_raw_still_packs_after_71_minutes_its_uint32_microseconds_wrap():
    # the soak crashed sim_bridge at 1.19 h simulated: time_usec is uint32 (ArduPilot's micros() wraps too)
    params = ap.AutopilotParams(sysid=1, vessel=load_vessel("cybership2"), target_ned_m=(10.0, 0.0))
    ep = Endpoint("craft1", params, "127.0.0.1", 0)
    try:
        t_s = 2**32 / 1e6 + 10.0                                   # 10 s past the wrap
        ep._view = object()                                        # a vessel is being served (not read here)
        msg = ep._build(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, t_s)
        msg.pack(mavlink.MAVLink(None))
        assert msg.time_usec == int(t_s * 1e6) - 2**32
    finally:
        ep.close()
