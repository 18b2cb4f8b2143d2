"""sim_bridge as SITL's JSON physics backend over loopback UDP, with a stand-in for ArduPilot's side.

The stand-in sends real captured servo packets, then packets with throttle and rudder up,
one at a time in lock-step, and checks the states that come back against stepping
companion.vessel directly with the tau the stock rudder/throttle mapping gives by hand.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pyais import decode

from companion.geodesy import Home
from companion.scenario import load_scenario
from companion.vessel import VesselModel, load_vessel, rk4_step
from sim_bridge.ais_nmea import AisTcpServer
from sim_bridge.transponder import derived_mmsi, traffic_mmsis
from sim_bridge.ardupilot_json import pack_servo_packet, parse_reply
from sim_bridge.json_backend import AisPublisher, JsonBackend, make_sim

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
HOME = Home(-35.2950, 149.1250, 556.0)

SCENARIO = """
name = "json-backend-test"
duration_s = 60.0

[[vessel]]
name = "own"
position_m = [5.0, -3.0]
heading_deg = 30.0
target_m = [100.0, 0.0]
disc_radius_m = 3.5
hull_radius_m = 2.0

[[vessel]]
name = "ferry"
controlled = false
position_m = [100.0, 50.0]
heading_deg = 270.0
speed_mps = 1.5
disc_radius_m = 3.5
hull_radius_m = 2.0
mmsi = 244123456

[[vessel]]
name = "buoy"
controlled = false
position_m = [-20.0, 10.0]
disc_radius_m = 2.0
hull_radius_m = 1.0
"""


def _fixture(name: str) -> Path:
    return Path(os.environ["ARDUROVER_FIXTURES"], name)


def _captured(name: str) -> list[bytes]:
    blob = _fixture(name).read_bytes()
    return [blob[i:i + 40] for i in range(0, len(blob), 40)]


def hand_tau(pwm) -> np.ndarray:
    """Cybership II, stock outputs: s = (servo1-1500)/500, t = (servo3-1500)/500; both aft
    azimuths (x = -0.25) at -35 s deg with 2 t N each (a 0 us output is 0)."""
    s = 0.0 if pwm[0] == 0 else max(-1.0, min(1.0, (pwm[0] - 1500) / 500))
    t = 0.0 if pwm[2] == 0 else max(-1.0, min(1.0, (pwm[2] - 1500) / 500))
    a, f = -math.radians(35.0) * s, 2.0 * t
    return 2 * f * np.array([math.cos(a), math.sin(a), -0.25 * math.sin(a)])


class StandIn:
    """ArduPilot's side: sends one packet, waits for the reply (lock-step)."""

    def __init__(self, addr):
        self.addr = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)

    def exchange(self, pkt: bytes) -> tuple[bytes, dict]:
        self.sock.sendto(pkt, self.addr)
        data, src = self.sock.recvfrom(4096)
        assert src == self.addr
        objs = parse_reply(data)
        assert len(objs) == 1
        return data, objs[0]

    def no_reply(self, pkt: bytes, wait_s: float = 0.3) -> bool:
        self.sock.sendto(pkt, self.addr)
        self.sock.settimeout(wait_s)
        try:
            self.sock.recvfrom(4096)
            return False
        except (TimeoutError, socket.timeout):
            return True
        finally:
            self.sock.settimeout(2.0)


@pytest.fixture
def backend(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    sim = make_sim(scenario, "own", "rudder-throttle")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    server = AisTcpServer("127.0.0.1", 0)
    ais = AisPublisher(server, traffic_mmsis(scenario, own="own"), HOME, period_s=2.0)
    be = JsonBackend(sim, sock, ais)
    thread = threading.Thread(target=be.serve, kwargs={"recv_timeout_s": 0.1}, daemon=True)
    thread.start()
    yield be, sock.getsockname(), server
    be.stop.set()
    thread.join(timeout=2.0)
    sock.close()
    server.close()
    assert not thread.is_alive()


def test_captured_then_changed_pwm_sails_the_vessel_as_the_model_says(backend):
    be, addr, server = backend
    ais_client = socket.create_connection(server.address)
    ardupilot = StandIn(addr)
    model = VesselModel.from_config(load_vessel("cybership2"))
    eta, nu = np.array([5.0, -3.0, math.radians(30.0)]), np.zeros(3)
    dt = 1 / 1200

    boot = _captured("json_servo_packets.bin")[:200]
    guided = _captured("json_servo_packets_guided_52400-54399.bin")
    throttle_up = [pack_servo_packet(1200, 54400 + k, (1600, 0, 1800) + (0,) * 13) for k in range(2400)]
    n_steps = 0
    states = []
    for pkt in boot + guided + throttle_up:
        pwm = [int(x) for x in np.frombuffer(pkt[8:], dtype="<u2")]
        eta, nu = rk4_step(model, eta, nu, hand_tau(pwm), dt)
        n_steps += 1
        if n_steps == len(boot) + 1:
            time.sleep(0.6)   # the two capture windows are 52200 frames apart: only after a silence is that a gap
        raw, state = ardupilot.exchange(pkt)
        states.append(state)
        if n_steps == 1:
            assert raw.startswith(b"\n{") and raw.endswith(b"}\n") and b": " not in raw
            assert state["imu"]["accel_body"] == [0.0, 0.0, -9.80665]
            assert state["position"] == [5.0, -3.0, 0.0]
    assert state["timestamp"] == pytest.approx(n_steps * dt, abs=1e-8)
    assert state["position"][:2] == pytest.approx(eta[:2], abs=2e-6)
    assert state["attitude"][2] == pytest.approx(eta[2], abs=2e-6)
    assert state["imu"]["gyro"][2] == pytest.approx(nu[2], abs=2e-6)
    c, s = math.cos(eta[2]), math.sin(eta[2])
    assert state["velocity"][:2] == pytest.approx([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1]], abs=2e-6)
    # physically: right rudder and throttle up turned the boat to starboard and sped it up
    assert nu[2] > 0.05 and eta[2] > math.radians(30.0) + 0.05 and nu[0] > 0.1
    # the accelerometer agrees with the NED velocity replies differentiated over 24 frames, seen in the body
    k = 24
    a_ned = (np.array(states[-1]["velocity"][:2]) - np.array(states[-1 - k]["velocity"][:2])) / (k * dt)
    psi = 0.5 * (states[-1]["attitude"][2] + states[-1 - k]["attitude"][2])
    a_body = [math.cos(psi) * a_ned[0] + math.sin(psi) * a_ned[1], -math.sin(psi) * a_ned[0] + math.cos(psi) * a_ned[1]]
    accel = 0.5 * (np.array(states[-1]["imu"]["accel_body"]) + np.array(states[-1 - k]["imu"]["accel_body"]))
    assert accel[:2] == pytest.approx(a_body, abs=2e-4)
    assert accel[2] == -9.80665
    c = be.state.counters
    assert (c.packets, c.steps, c.gaps, c.resends, c.resets, c.malformed) == (n_steps, n_steps, 1, 0, 0, 0)

    # the traffic kept moving in the same world and came out as AIS over TCP
    world_t = state["timestamp"]
    ais_client.settimeout(0.5)
    buf = b""
    while True:
        try:
            chunk = ais_client.recv(65536)
        except (TimeoutError, socket.timeout):
            break
        if not chunk:
            break
        buf += chunk
    ais_client.close()
    lines = [ln for ln in buf.decode().split("\r\n") if ln]
    singles = [decode(ln) for ln in lines if ln.startswith("!AIVDM,1,1,")]
    ferry = [m for m in singles if m.mmsi == 244123456]
    buoy = [m for m in singles if m.mmsi == derived_mmsi("buoy")]
    assert len(ferry) == 1 + int(world_t // 2.0) and buoy  # the snapshot at t = 0, then every 2 s
    easts = []
    for m in ferry:
        n, e, _ = pymap3d.geodetic2ned(m.lat, m.lon, HOME.alt_m, HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
        assert n == pytest.approx(100.0, abs=0.2)
        assert m.heading == 270 and m.speed == pytest.approx(1.5 / 0.514444, abs=0.05 + 1e-9)
        easts.append(e)
    assert easts[0] == pytest.approx(50.0, abs=0.2)
    assert np.diff(easts) == pytest.approx(-1.5 * 2.0, abs=0.3)          # one report per 2 s of sim time
    assert 50.0 - easts[-1] <= 1.5 * world_t + 0.2
    statics = [decode(*lines[i:i + 2]) for i, ln in enumerate(lines) if ln.startswith("!AIVDM,2,1,")]
    assert {m.mmsi for m in statics} >= {244123456, derived_mmsi("buoy")}
    assert all(m.msg_type == 5 for m in statics)


def test_resends_pauses_resets_and_junk_are_handled_like_real_sitl(backend):
    be, addr, _ = backend
    ardupilot = StandIn(addr)
    pwm = (1500, 0, 1900) + (0,) * 13
    for k in range(600):
        raw, state = ardupilot.exchange(pack_servo_packet(1200, k, pwm))
    assert state["velocity"][0] > 0.0

    # SITL resends the same frame after a pause: the same answer, no step
    time.sleep(0.5)  # several receive timeouts: the world stays paused
    again, state2 = ardupilot.exchange(pack_servo_packet(1200, 599, pwm))
    assert again == raw and be.state.counters.resends == 1

    # junk and wrong magic: no reply, counted
    assert ardupilot.no_reply(b"hello")
    assert ardupilot.no_reply(b"\x00" * 40)
    assert ardupilot.no_reply(pack_servo_packet(1200, 600, (1500,) * 32)[:40])  # 32-channel magic, 40 bytes
    assert be.state.counters.malformed == 3

    # the next frame continues from where it stopped, one step later
    _, state3 = ardupilot.exchange(pack_servo_packet(1200, 600, pwm))
    assert state3["timestamp"] == pytest.approx(state["timestamp"] + 1 / 1200, abs=1e-8)
    assert state3["position"][0] >= state["position"][0]

    # a count back to 0 with no silence before it (a forged or stale datagram, the fuzz finding), or from
    # another socket: no reply, no step, counted; the world carries on
    assert ardupilot.no_reply(pack_servo_packet(1200, 0, pwm))
    assert StandIn(addr).no_reply(pack_servo_packet(1200, 601, pwm))
    assert (be.state.counters.resets, be.state.counters.stale, be.state.counters.strangers) == (0, 1, 1)
    _, state3b = ardupilot.exchange(pack_servo_packet(1200, 601, pwm))
    assert state3b["timestamp"] == pytest.approx(state3["timestamp"] + 1 / 1200, abs=1e-8)

    # SITL restarted (a new process: a silence, then counting from 0, here from a new port): the world
    # restarts from the scenario's start
    time.sleep(0.6)
    ardupilot = StandIn(addr)
    _, state4 = ardupilot.exchange(pack_servo_packet(1200, 0, (1500, 0, 1500) + (0,) * 13))
    assert be.state.counters.resets == 1
    assert state4["timestamp"] == pytest.approx(1 / 1200, abs=1e-8)
    assert state4["position"] == [5.0, -3.0, 0.0]
    assert state4["velocity"] == [0.0, 0.0, 0.0]

    # the 32-channel variant is answered too
    _, state5 = ardupilot.exchange(pack_servo_packet(1200, 1, (1500, 0, 1500) + (0,) * 29))
    assert state5["timestamp"] == pytest.approx(2 / 1200, abs=1e-8)


def test_main_json_runs_as_a_process_answers_captured_packets_and_exits_on_sigterm(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO)
    code = "import sys; from sim_bridge.json_backend import main_json; sys.exit(main_json(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, str(path), "--ardupilot-json", "--vessel", "own",
                             "--port", "0", "--ais-port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        udp = re.search(r"on udp ([\d.]+):(\d+)", proc.stdout.readline())
        tcp = re.search(r"on tcp ([\d.]+):(\d+)", proc.stdout.readline())
        assert udp and tcp, proc.stderr.read()
        ais = socket.create_connection((tcp.group(1), int(tcp.group(2))), timeout=2.0)
        first = ais.recv(4096).decode()
        assert "!AIVDM" in first
        ardupilot = StandIn((udp.group(1), int(udp.group(2))))
        for pkt in _captured("json_servo_packets.bin")[:50]:
            _, state = ardupilot.exchange(pkt)
        assert state["timestamp"] == pytest.approx(50 / 1200, abs=1e-8)
        ais.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=5.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "50 packets, 50 steps" in out


def test_main_json_refuses_a_vessel_that_is_not_controlled(tmp_path, capsys):
    from sim_bridge.json_backend import main_json
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO)
    assert main_json([str(path), "--ardupilot-json", "--vessel", "ferry", "--port", "0"]) == 2
    assert "not a controlled vessel" in capsys.readouterr().err


class _Collect:
    """Stands in for AisTcpServer: keeps each broadcast's message types."""

    def __init__(self):
        self.broadcasts = []

    def broadcast(self, lines):
        self.broadcasts.append(sorted({decode(*group).msg_type for group in _groups(lines)}))

    def set_snapshot(self, lines):
        pass


def _groups(lines):
    """NMEA lines grouped into messages (a type 5 is two fragments)."""
    out, part = [], []
    for line in lines:
        part.append(line)
        if line.split(",")[1] == line.split(",")[2]:   # fragment count == fragment number: the last one
            out.append(part)
            part = []
    return out


def test_that_static_data_goes_with_each_of_the_first_five_reports_then_every_fifteenth(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    sim = make_sim(scenario, "own", "rudder-throttle")
    server = _Collect()
    ais = AisPublisher(server, traffic_mmsis(scenario, own="own"), HOME, period_s=2.0)
    for k in range(32):
        ais.update(dataclasses.replace(sim.start, t_s=2.0 * k))
    with_static = [k for k, types in enumerate(server.broadcasts) if 5 in types]
    assert with_static == [0, 1, 2, 3, 4, 15, 30]
    assert all(1 in types for types in server.broadcasts)
