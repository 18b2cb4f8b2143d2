"""The SITL JSON protocol against real ArduRover captures (fixtures/ardurover, README section 3)."""

from __future__ import annotations

import json
import math
import os
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.ardupilot_json import (
    GRAVITY_MPS2, MAGIC_16, MAGIC_32, MalformedPacket, fdm_fields, pack_servo_packet, parse_reply,
    parse_servo_packet, reply_datagram, specific_force_body,
)


FIX = Path(os.environ["ARDUROVER_FIXTURES"])
BOOT = FIX / "json_servo_packets.bin"
GUIDED = FIX / "json_servo_packets_guided_52400-54399.bin"


def packets(path: Path) -> list:
    blob = path.read_bytes()
    assert len(blob) % 40 == 0
    return [parse_servo_packet(blob[i:i + 40]) for i in range(0, len(blob), 40)]


def fixture_objects(path: Path) -> list[dict]:
    return parse_reply(path.read_bytes())


def test_the_boot_capture_parses_as_2000_packets_at_1200_hz_counting_from_zero():
    pk = packets(BOOT)
    assert len(pk) == 2000
    assert {p.magic for p in pk} == {18458}
    assert {p.frame_rate_hz for p in pk} == {1200}
    assert [p.frame_count for p in pk] == list(range(0, 2000))
    assert {p.pwm_us for p in pk} == {(1500, 1500, 1500, 1500) + (1000,) * 12}
    assert pk[0].dt_s == pytest.approx(1 / 1200)


def test_the_guided_window_shows_the_first_pwm_change_at_frame_53001():
    pk = packets(GUIDED)
    by_frame = {p.frame_count: p.pwm_us for p in pk}
    assert [p.frame_count for p in pk] == list(range(52400, 54400))
    assert by_frame[53000] == (1500, 0, 1500) + (0,) * 13
    assert by_frame[53001][:3] == (1517, 0, 1502)
    assert by_frame[53025][0] == 1533 and by_frame[53025][2] == 1503
    assert by_frame[53049][0] == 1535 and by_frame[53049][2] == 1505
    assert by_frame[53289][0] == 1465
    assert by_frame[54393][0] == 1469 and by_frame[54393][2] == 1629
    ch1 = [p.pwm_us[0] for p in pk]
    ch3 = [p.pwm_us[2] for p in pk]
    assert (min(ch1), max(ch1), min(ch3), max(ch3)) == (1465, 1535, 1500, 1629)
    assert len({p.pwm_us for p in pk}) == 60
    changes = [p.frame_count for a, p in zip(pk, pk[1:]) if a.pwm_us != p.pwm_us]
    assert changes[0] == 53001
    assert all((f - 53001) % 24 == 0 for f in changes)  # 1200 Hz physics / 50 Hz loop


def test_the_parser_reads_the_raw_bytes_little_endian():
    raw = BOOT.read_bytes()[40 * 7:40 * 8]
    magic, rate, count = struct.unpack("<HHI", raw[:8])
    assert raw[:2] == bytes([18458 & 0xFF, 18458 >> 8])
    p = parse_servo_packet(raw)
    assert (p.magic, p.frame_rate_hz, p.frame_count) == (magic, rate, count) == (18458, 1200, 7)


def test_a_32_channel_packet_round_trips_and_a_16_channel_one_too():
    pwm32 = tuple(range(1000, 1032))
    raw = pack_servo_packet(400, 123456, pwm32)
    assert len(raw) == 72
    p = parse_servo_packet(raw)
    assert (p.magic, p.frame_rate_hz, p.frame_count, p.pwm_us) == (MAGIC_32, 400, 123456, pwm32)
    raw16 = BOOT.read_bytes()[:40]
    p16 = parse_servo_packet(raw16)
    assert pack_servo_packet(p16.frame_rate_hz, p16.frame_count, p16.pwm_us) == raw16
    assert p16.magic == MAGIC_16


@pytest.mark.parametrize("data", [
    b"",
    b"\x1aH",
    struct.pack("<HHI16H", 12345, 1200, 0, *([1500] * 16)),        # wrong magic
    struct.pack("<HHI32H", MAGIC_16, 1200, 0, *([1500] * 32)),     # 16-channel magic, 72 bytes
    struct.pack("<HHI16H", MAGIC_32, 1200, 0, *([1500] * 16)),     # 32-channel magic, 40 bytes
    struct.pack("<HHI16H", MAGIC_16, 1200, 0, *([1500] * 16)) + b"\n",
    struct.pack("<HHI16H", MAGIC_16, 0, 0, *([1500] * 16)),        # zero frame rate: no time step
])
def test_malformed_datagrams_are_rejected(data):
    with pytest.raises(MalformedPacket):
        parse_servo_packet(data)


def _structure(obj):
    """Keys and list lengths, recursively: what ArduPilot's parser depends on."""
    if isinstance(obj, dict):
        return {k: _structure(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return ("list", len(obj))
    return type(obj).__name__


def test_our_reply_has_the_keys_and_structure_of_the_accepted_replies():
    ours = parse_reply(reply_datagram(fdm_fields(1.5, np.array([3.0, -2.0, 0.7]), np.array([1.0, 0.1, 0.2]),
                                                 np.array([0.3, 0.0, -0.1]))))
    assert len(ours) == 1
    for path in (FIX / "json_replies.jsonl", FIX / "json_replies_guided_52400-54399.jsonl"):
        theirs = fixture_objects(path)
        assert len(theirs) == 2000
        assert {json.dumps(_structure(o), sort_keys=True) for o in theirs} == {
            json.dumps(_structure(ours[0]), sort_keys=True)}


def test_our_reply_is_framed_like_the_captured_datagrams():
    captured = (FIX / "json_replies.jsonl").read_bytes()
    first = captured[:captured.index(b"\n", 1) + 1]  # one datagram: "\n{...}\n"
    ours = reply_datagram(fdm_fields(0.5, np.zeros(3), np.zeros(3), np.zeros(3)))
    for d in (first, ours):
        assert d.startswith(b"\n{") and d.endswith(b"}\n") and d.count(b"\n") == 2
        assert b": " not in d and b", " not in d
    # replies alternate blank and JSON lines: every datagram is "\n" + line + "\n"
    lines = captured.split(b"\n")
    assert lines[0] == b"" and all(lines[i] == b"" for i in range(0, len(lines) - 1, 2))


def test_at_rest_our_reply_carries_the_values_of_the_captured_at_rest_reply():
    theirs = fixture_objects(FIX / "json_replies.jsonl")[0]
    ours = fdm_fields(theirs["timestamp"], np.zeros(3), np.zeros(3), np.zeros(3))
    assert ours["imu"] == theirs["imu"] == {"gyro": [0.0, 0.0, 0.0], "accel_body": [0.0, 0.0, -9.80665]}
    assert {k: ours[k] for k in ("position", "attitude", "velocity")} == \
           {k: theirs[k] for k in ("position", "attitude", "velocity")}
    assert theirs["timestamp"] == pytest.approx(1 / 1200, abs=1e-6)


def _sim_json_parse(datagram: bytes) -> dict[str, list[float]]:
    """A Python rendering of SIM_JSON.cpp's parse: NULs for newlines, the text between the
    last two NULs, strstr for the section then the key, skip the key and ':', sscanf "[%f, %f, %f]"."""
    buf = datagram.replace(b"\n", b"\0")
    p2 = buf.rindex(b"\0")
    p1 = buf.rindex(b"\0", 0, p2)
    text = buf[p1 + 1:p2].decode()
    table = [("timestamp", None), ("imu", "gyro"), ("imu", "accel_body"), ("position", None),
             ("attitude", None), ("velocity", None)]
    out = {}
    for section, key in table:
        p = text.index(f'"{section}"')
        if key is not None:
            p = text.index(f'"{key}"', p + len(section) + 3)
            name = key
        else:
            name = section
        p += len(name) + 3  # the two quotes and the ':'
        rest = text[p:]
        if name == "timestamp":
            out[name] = [float(re.match(r"[-+0-9.eE]+", rest).group())]
        else:
            m = re.match(r"\[\s*([-+0-9.eE]+),\s*([-+0-9.eE]+),\s*([-+0-9.eE]+)\]", rest)
            assert m, f"sscanf would fail on {rest[:30]!r}"
            out[name] = [float(x) for x in m.groups()]
    return out


def test_sim_json_style_parsing_recovers_every_field_we_send():
    eta, nu, nu_dot = np.array([12.5, -3.25, -2.9]), np.array([1.2, -0.05, 0.3]), np.array([0.1, 0.02, -0.01])
    parsed = _sim_json_parse(reply_datagram(fdm_fields(42.123456789, eta, nu, nu_dot)))
    c, s = math.cos(eta[2]), math.sin(eta[2])
    assert parsed["timestamp"] == [pytest.approx(42.123456789, abs=1e-9)]
    assert parsed["gyro"] == pytest.approx([0.0, 0.0, 0.3], abs=1e-6)
    assert parsed["position"] == pytest.approx([12.5, -3.25, 0.0], abs=1e-6)
    assert parsed["attitude"] == pytest.approx([0.0, 0.0, -2.9], abs=1e-6)
    assert parsed["velocity"] == pytest.approx([c * 1.2 + s * 0.05, s * 1.2 - c * 0.05, 0.0], abs=1e-6)
    assert parsed["accel_body"][2] == pytest.approx(-GRAVITY_MPS2)


def test_the_same_parsing_accepts_the_captured_replies():
    captured = (FIX / "json_replies_guided_52400-54399.jsonl").read_bytes()
    first = captured[:captured.index(b"\n", 1) + 1]
    assert _sim_json_parse(first)["accel_body"] == [0.0, 0.0, -9.80665]


def test_specific_force_at_rest_is_minus_g_on_z():
    assert specific_force_body(np.zeros(3), np.zeros(3)).tolist() == [0.0, 0.0, -GRAVITY_MPS2]


def test_specific_force_equals_the_derivative_of_ned_velocity_seen_in_the_body():
    """Finite differences of R(psi(t)) [u(t), v(t)] against the closed form, along a curved, accelerating path."""
    def state(t):
        psi = 0.3 + 0.4 * t + 0.05 * t * t
        u, v = 1.0 + 0.2 * t, -0.1 + 0.03 * t * t
        return psi, np.array([u, v, 0.4 + 0.1 * t]), np.array([0.2, 0.06 * t, 0.1])

    t, h = 1.3, 1e-5
    def v_ned(tt):
        psi, nu, _ = state(tt)
        return np.array([math.cos(psi) * nu[0] - math.sin(psi) * nu[1], math.sin(psi) * nu[0] + math.cos(psi) * nu[1]])
    a_ned = (v_ned(t + h) - v_ned(t - h)) / (2 * h)
    psi, nu, nu_dot = state(t)
    a_body = np.array([math.cos(psi) * a_ned[0] + math.sin(psi) * a_ned[1], -math.sin(psi) * a_ned[0] + math.cos(psi) * a_ned[1]])
    f = specific_force_body(nu, nu_dot)
    assert f[:2] == pytest.approx(a_body, abs=1e-7)


def test_a_steady_starboard_turn_reads_centripetal_acceleration_to_starboard():
    f = specific_force_body(np.array([2.0, 0.0, 0.25]), np.zeros(3))
    assert f[0] == pytest.approx(0.0) and f[1] == pytest.approx(2.0 * 0.25)  # u r, towards the turn centre
