"""Link faults over real sockets: the simulator going silent for 5 s behind a pausing TCP proxy, and
a stream full of garbage, bad CRCs, NaN fields, unknown message ids and strangers' system ids."""

from __future__ import annotations

import os
import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import companion.link  # noqa: F401
from pymavlink.dialects.v20 import all as mavlink

from companion import geodesy
from companion.config import CONFIG_DIR, REPO_ROOT
from tests.polling import wait_for
from tools.companion_bench import FakeAutopilot
from tools.sitl import free_base_port, sim_command, spawn, stop_all, wait_listening

pytestmark = pytest.mark.integration
FIXTURES = Path(os.environ["ARDUROVER_FIXTURES"])


class PausingProxy:
    """TCP proxy 127.0.0.1:port -> upstream. While ``paused`` it reads the simulator's bytes and drops
    them (the simulator "stops answering"); the companion's bytes always pass and are parsed, so the
    test sees what the companion sent and when."""

    def __init__(self, upstream_port: int):
        self.upstream_port = upstream_port
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.paused = threading.Event()
        self.stop = threading.Event()
        self.sent: list[tuple[float, object]] = []   # (monotonic time, message) from the companion
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        client, _ = self.server.accept()
        up = socket.create_connection(("127.0.0.1", self.upstream_port))
        client.settimeout(0.02)
        up.settimeout(0.02)
        while not self.stop.is_set():
            try:
                data = up.recv(65536)
                if not data:
                    break
                if not self.paused.is_set():
                    client.sendall(data)
            except socket.timeout:
                pass
            except OSError:
                break
            try:
                data = client.recv(65536)
                if not data:
                    break
                up.sendall(data)
                now = time.monotonic()
                for m in self._parser.parse_buffer(data) or ():
                    self.sent.append((now, m))
            except socket.timeout:
                pass
            except OSError:
                break
        client.close()
        up.close()

    def of(self, msg_type: str) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.sent if m.get_type() == msg_type]


def test_that_the_companion_stops_commanding_while_the_simulator_is_silent_and_resumes_after(tmp_path):
    base = free_base_port(2)
    sim = spawn(sim_command(CONFIG_DIR / "scenarios" / "paper_case1.toml", base, tmp_path / "truth.jsonl", 1.0),
                tmp_path / "sim.log")
    procs = [sim]
    try:
        wait_listening(base, 20.0, sim)
        proxy = PausingProxy(base)
        stats = tmp_path / "craft1.stats.json"
        comp = spawn([sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{proxy.port}",
                      "--target-system", "1", "--guided-always", "--arm", "--stats", str(stats), "--name", "craft1"],
                     tmp_path / "craft1.log")
        procs.insert(0, comp)
        log = tmp_path / "craft1.log"
        targets = lambda: [t for t, _ in proxy.of("SET_POSITION_TARGET_LOCAL_NED")]  # noqa: E731
        assert wait_for(lambda: len(targets()) > 10, 60.0), "no commanding before the fault"
        t_pause = time.monotonic()
        proxy.paused.set()
        assert wait_for(lambda: "no autopilot heartbeat for 2 s" in log.read_text(), 30.0)
        t_lost = time.monotonic()
        time.sleep(3.0)                           # some silence after the loss, for heartbeats to count
        t_resume = time.monotonic()
        proxy.paused.clear()
        assert wait_for(lambda: len([t for t in targets() if t > t_resume]) >= 20
                        and "COLAV link back: commanding resumes" in [m.text for _, m in proxy.of("STATUSTEXT")],
                        60.0), "commanding did not resume"
        assert comp.poll() is None                                      # still alive
        comp.send_signal(signal.SIGTERM)
        comp.wait(timeout=20)
        assert not [t for t in targets() if t_lost + 1.0 < t < t_resume]  # no commands into the silence (1 s: proxy lag)
        heartbeats = [t for t, m in proxy.of("HEARTBEAT") if t_pause < t < t_resume]
        assert len(heartbeats) >= 2                                     # kept its own heartbeat going
        st = json.loads(stats.read_text())
        assert st["link_losses"] == 1 and st["link_ok"]
        proxy.stop.set()
    finally:
        stop_all(procs)


def unknown_frame(msgid: int, payload: bytes, sysid: int = 1) -> bytes:
    """A well-formed MAVLink 2 frame of a message id the dialect does not know (CRC without crc_extra)."""
    from pymavlink.generator.mavcrc import x25crc
    header = bytes([0xFD, len(payload), 0, 0, 7, sysid, 1, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
    crc = x25crc(header[1:] + payload)
    return header + payload + bytes([crc.crc & 0xFF, crc.crc >> 8])


def test_that_malformed_input_is_counted_and_ignored_while_the_companion_keeps_commanding(tmp_path):
    ap = FakeAutopilot(sysid=1)
    stranger = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    stats = tmp_path / "c.stats.json"
    goal = geodesy.ned_to_geodetic(100.0, 0.0, geodesy.DEFAULT_HOME)
    comp = subprocess.Popen([sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{ap.port}",
                             "--target-system", "1", "--guided-always", f"--goal={goal[0]},{goal[1]}",
                             "--stats", str(stats)], cwd=REPO_ROOT, stderr=(tmp_path / "c.log").open("wb"))
    sent = {"nan_attitude": 0, "bad_fix": 0, "stranger": 0, "unknown": 0, "bad_crc": 0}
    try:
        ap.accept()
        console = (FIXTURES / "motorboat_guided_ais_serial0_rx_first4096.bin").read_bytes() \
            if FIXTURES.exists() else b"\n\nInit ArduRover V4.7.0-dev\n"
        ap.send_raw(console)              # SITL's console text, real frames and a truncated last frame
        ap.send(ap.heartbeat())
        ap.send(ap.home())
        # the capture is of a booting autopilot (GPS_RAW_INT fix 0, EKF not ready); this one has a fix now
        ap.send(ap.mav.gps_raw_int_encode(0, 3, 0, 0, 0, 0, 0, 0, 0, 12))
        ap.send(ap.mav.ekf_status_report_encode(831, 0, 0, 0, 0, 0))
        t = 1.0
        for k in range(60):
            ap.send(ap.heartbeat()) if k % 10 == 0 else None
            if k % 3 == 0:
                ap.send_raw(bytes(range(256))[k:k + 40])                       # garbage
                bad = bytearray(ap.fix(t, 0.0, 0.0).pack(ap.mav))
                bad[-1] ^= 0xFF
                ap.send_raw(bytes(bad))                                          # bad CRC
                sent["bad_crc"] += 1
                ap.send(ap.mav.attitude_encode(int(t * 1000), 0, 0, math.nan, 0, 0, 0))
                sent["nan_attitude"] += 1
                ap.send(ap.mav.global_position_int_encode(int(t * 1000), 95 * 10**7, 0, 0, 0, 0, 0, 0, 0))
                sent["bad_fix"] += 1
                ap.send_raw(stranger.sys_status_encode(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(stranger))
                sent["stranger"] += 1
                ap.send_raw(unknown_frame(0xABCDE, b"\x01\x02\x03\x04"))
                sent["unknown"] += 1
            ap.send(ap.attitude(t))
            ap.send(ap.fix(t, 0.0, 0.0))
            t += 0.1
            time.sleep(0.05)
            ap.poll()
        time.sleep(0.3)
        ap.poll()
        assert comp.poll() is None
        comp.send_signal(signal.SIGTERM)
        comp.wait(timeout=10)
    finally:
        if comp.poll() is None:
            comp.kill()
        ap.close()
    targets = [m for m in ap.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(targets) >= 50                         # 60 good fixes at 10 Hz of autopilot time
    assert all(m.vx > 0 and abs(m.vy) < 1e-6 for m in targets[5:])   # still heading for the goal (north)
    st = json.loads(stats.read_text())
    c = st["counters"]
    assert c["rejected.ATTITUDE.yaw"] == sent["nan_attitude"]
    assert c["rejected.GLOBAL_POSITION_INT.lat"] == sent["bad_fix"]
    assert c["unexpected_sysid"] == sent["stranger"]
    assert st["link"]["unknown_type"] == sent["unknown"]
    assert st["link"]["bad_data"] >= sent["bad_crc"]            # garbage, bad CRCs and console text
    assert st["link"]["io_errors"] == 0
