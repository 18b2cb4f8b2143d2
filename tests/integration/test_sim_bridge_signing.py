"""MAVLink 2 signing between the companion and sim_bridge, both real processes over loopback TCP:
with the same key the companion takes the boat into GUIDED and drives it; a client without the
key, or with a wrong one, is not answered and cannot change the mode; both sides count it all."""

from __future__ import annotations

import json
import re
import socket
import sys
import time

import pytest

import companion.link  # noqa: F401
from pymavlink.dialects.v20 import all as mavlink

from companion.config import CONFIG_DIR
from companion.link.signing import load_key, timestamp_now
from tests.polling import wait_for
from tools.sitl import free_base_port, sim_command, spawn, stop_all, wait_listening

pytestmark = pytest.mark.integration
GUIDED, MANUAL = 15, 0


class Client:
    """A raw TCP MAVLink client as system 200, signing with ``key`` (None: unsigned)."""

    def __init__(self, port: int, key: bytes | None):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.timestamp = timestamp_now()
            self.mav.signing.sign_outgoing = True
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list = []

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.mav))

    def listen(self, seconds: float) -> list:
        end, out = time.monotonic() + seconds, []
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            out += [m for m in self.parser.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]
        self.received += out
        return out

    def command(self, cmd: int, *params: float) -> list:
        """Send COMMAND_LONG to system 1; the COMMAND_ACKs for it within 3 s."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        return [m for m in self.listen(3.0) if m.get_type() == "COMMAND_ACK" and m.command == cmd]


def test_that_a_signed_companion_drives_a_signed_sim_bridge_and_unsigned_or_wrongly_signed_clients_are_ignored(
        tmp_path):
    key_file, wrong_file = tmp_path / "signing.key", tmp_path / "wrong.key"
    key_file.write_text("correct horse battery staple\n")
    wrong_file.write_text("not the key\n")
    for f in (key_file, wrong_file):
        f.chmod(0o600)
    key, wrong = load_key(key_file), load_key(wrong_file)
    base = free_base_port(2)
    sim = spawn(sim_command(CONFIG_DIR / "scenarios" / "paper_case1.toml", base, tmp_path / "truth.jsonl", 2.0,
                            extra=("--signing-key", str(key_file))), tmp_path / "sim.log")
    procs = [sim]
    stats, log = tmp_path / "craft1.stats.json", tmp_path / "craft1.log"
    try:
        wait_listening(base, 30.0, sim)
        comp = spawn([sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{base}", "--target-system", "1",
                      "--guided-always", "--arm", "--signing-key", str(key_file), "--stats", str(stats),
                      "--name", "craft1"], log)
        procs.insert(0, comp)
        assert wait_for(lambda: log.exists() and f"-> {GUIDED}" in log.read_text(), 90.0, poll_s=0.1), \
            "the signed companion's mode change was not taken"
        unsigned, wrong_key, right_key = Client(base, None), Client(base, wrong), Client(base, key)
        cap = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
        assert unsigned.command(cap, 1) == []                            # not answered
        assert wrong_key.command(cap, 1) == []
        assert [a.result for a in right_key.command(cap, 1)] == [mavlink.MAV_RESULT_ACCEPTED]
        # an unsigned client tries to take the helm: MANUAL, then disarm; nothing changes
        unsigned.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL)
        unsigned.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        beats = [m for m in right_key.listen(2.0) if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
        assert beats and all(m.custom_mode == GUIDED and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                             for m in beats)
        assert all(m.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED for m in beats)   # signed
        for c in (unsigned, wrong_key, right_key):
            c.sock.close()
    finally:
        stop_all(procs)
    st = json.loads(stats.read_text())
    assert st["signing"]["good"] > 100 and st["signing"]["bad_signature"] == st["signing"]["unsigned"] == 0
    assert st["commands_sent"] > 20
    line = re.search(r"craft1: signing: (\d+) good, (\d+) bad signature, (\d+) replayed, (\d+) unsigned refused",
                     (tmp_path / "sim.log").read_text())
    assert line, (tmp_path / "sim.log").read_text()[-1000:]
    good, bad, replayed, unsigned_n = map(int, line.groups())
    assert good > 100 and bad >= 1 and unsigned_n >= 3 and replayed == 0
    truth = [json.loads(x) for x in (tmp_path / "truth.jsonl").read_text().splitlines()[1:] if '"ships"' in x]
    first, last = truth[0]["ships"]["craft1"]["eta"], truth[-1]["ships"]["craft1"]["eta"]
    assert abs(last[0] - first[0]) + abs(last[1] - first[1]) > 0.5   # the companion's setpoints moved it
