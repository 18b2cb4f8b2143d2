"""Attack a running process over its real socket with malformed and adversarial frames; prints one JSON line.

    python -m tools.fuzz --target companion|sim_bridge|json|pilot --frames N --seed S [--transport tcp|udp]

- ``companion``: ``python -m companion`` against a fake ArduRover (TCP server, or UDP with
  ``--transport udp``: the companion listens with ``udpin:``) that streams a normal boat's
  telemetry and 20 AIS contacts all along. Two runs of the same process: a baseline without the
  attack, then one with it. Cycle times are the companion's own (``cycle_us`` of ``--stats``);
  rejections are its counters (link, tracker and node).
- ``sim_bridge``: the built-in simulator (paper Case 1) with the attack on vessel 1's TCP endpoint
  while a second, clean client asks for ATTITUDE at 10 Hz; the "cycle" is the interval between the
  ATTITUDE messages that client receives (its median is 100 ms / speedup when nothing stalls).
- ``pilot``: no process: ``--frames`` pilot steps in this one, each on a full track table
  (``max_tracks``) of adversarial contacts (on our hull, converging at up to 60 m/s, discs up to a
  460 m ship's), against tools.bench's benign two-contact step: the bound on one cycle's pilot work.
- ``json``: ``sim_bridge --ardupilot-json`` (UDP), driven in lock-step like ArduPilot SITL by valid
  servo packets interleaved with the attack; the "cycle" is each valid packet's reply time.

Frames are random bytes, truncated and oversized frames, frames with a flipped byte (bad CRC) and
frames with a valid CRC whose fields are adversarial: NaN and inf, lat/lon out of range,
time_boot_ms going backwards, sysid collisions with the autopilot, 10^4 distinct MMSIs, contacts
inside our hull, hull lengths 0 and the largest AIS can say (131 km; the field cannot hold 1e6 m).
A crash (the process exiting during the attack) ends the attack and is reported with the tail of
its log; the exit code is then 1.
RSS (kB, /proc) is read after warm-up and at the end of the attack.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Sequence

import companion.link  # noqa: F401  (MAVLINK20=1 before pymavlink)
from pymavlink.dialects.v20 import all as mavlink

from companion import geodesy
from companion.config import CONFIG_DIR, REPO_ROOT
from companion.qp import percentile_us
from tools.companion_bench import FakeAutopilot, contact_ring
from tools.sitl import free_port

HOME = geodesy.DEFAULT_HOME
AUTOPILOT_SYSID = 1
N_MMSIS = 10_000
INT32 = 2**31 - 1
LEGIT_CONTACTS = 20


# ------------------------------------------------------------------ frames
def _int32(x: float) -> int:
    return max(-INT32, min(INT32, int(x)))


class FrameMaker:
    """Adversarial MAVLink 2 frames (bytes), each tagged with its kind."""

    KINDS = ("ais", "ais", "ais", "position", "attitude", "local", "home", "heartbeat", "mission")

    def __init__(self, rng: random.Random, kinds: Sequence[str] | None = None):
        self.rng = rng
        self.kinds = tuple(kinds) if kinds else self.KINDS
        self.encoders = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2, 3, 42, 255)}
        self.mav = self.encoders[AUTOPILOT_SYSID]

    def pack(self, msg, sysid: int = AUTOPILOT_SYSID) -> bytes:
        return msg.pack(self.encoders[sysid])

    def weird_float(self) -> float:
        return self.rng.choice([math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, 5e-324])

    def latlon(self) -> tuple[int, int]:
        r = self.rng.random()
        if r < 0.3:   # out of range
            return _int32(self.rng.choice([1, -1]) * self.rng.uniform(90.0001e7, 214.7e7)), \
                _int32(self.rng.uniform(-214.7e7, 214.7e7))
        if r < 0.5:   # exactly on our hull (our own position is the origin)
            return round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7)
        lat, lon = geodesy.ned_to_geodetic(self.rng.uniform(-200, 200), self.rng.uniform(-200, 200), HOME)
        return round(lat * 1e7), round(lon * 1e7)

    def ais(self) -> bytes:
        rng = self.rng
        lat, lon = self.latlon()
        size = rng.choice([0, 0, 1, 65535, rng.randrange(0, 256)])
        side = rng.choice([0, 255, rng.randrange(0, 256)])
        # mostly plausible fields around one adversarial one, so that most reports reach the track table
        flags = rng.choice([2 | 4 | 64, 2 | 4 | 64, 0, rng.randrange(0, 65536)])
        msg = self.mav.ais_vessel_encode(
            rng.randrange(1, N_MMSIS + 1), lat, lon, rng.randrange(0, 36000), rng.choice([36000, rng.randrange(0, 36000)]),
            rng.choice([0, 65535, rng.randrange(0, 400)]), rng.randrange(-128, 128), rng.randrange(0, 256),
            rng.randrange(0, 256), size, rng.choice([0, 65535, size]), side, side, b"FUZZ", b"FUZZ",
            rng.choice([0, 0, 0, 1, 5, 255, 65535]), flags)
        return self.pack(msg, rng.choice([AUTOPILOT_SYSID, AUTOPILOT_SYSID, AUTOPILOT_SYSID, 255, 42]))

    def position(self) -> bytes:
        rng = self.rng
        lat, lon = self.latlon()
        t_ms = rng.choice([0, 1, rng.randrange(0, 2**32)])   # backwards, rebooted, or far ahead
        msg = self.mav.global_position_int_encode(t_ms, lat, lon, _int32(rng.uniform(-1e9, 1e9)), 0,
                                                  rng.randrange(-32768, 32768), rng.randrange(-32768, 32768), 0,
                                                  rng.choice([65535, rng.randrange(0, 65536)]))
        return self.pack(msg, rng.choice([AUTOPILOT_SYSID, 2, 3]))   # 2, 3: peers (or collisions)

    def attitude(self) -> bytes:
        t_ms = self.rng.choice([0, self.rng.randrange(0, 2**32)])
        msg = self.mav.attitude_encode(t_ms, self.weird_float(), self.weird_float(), self.weird_float(),
                                       self.weird_float(), self.weird_float(), self.weird_float())
        return self.pack(msg)

    def local(self) -> bytes:
        w = self.weird_float
        return self.pack(self.mav.local_position_ned_encode(self.rng.randrange(0, 2**32), w(), w(), w(), w(), w(), w()))

    def home(self) -> bytes:
        lat, lon = self.latlon()
        w = self.weird_float
        return self.pack(self.mav.home_position_encode(lat, lon, 0, w(), w(), w(), [w(), w(), w(), w()], w(), w(), w()))

    def heartbeat(self) -> bytes:
        rng = self.rng
        msg = self.mav.heartbeat_encode(rng.randrange(0, 256), rng.randrange(0, 256), rng.randrange(0, 256),
                                        rng.choice([0, 4, 10, 15, 2**32 - 1]), rng.randrange(0, 256))
        return self.pack(msg, rng.choice([AUTOPILOT_SYSID, AUTOPILOT_SYSID, 2, 255]))  # collisions with sysid 1

    def mission(self) -> bytes:
        lat, lon = self.latlon()
        rng = self.rng
        if rng.random() < 0.5:
            return self.pack(self.mav.mission_current_encode(rng.randrange(0, 65536), rng.randrange(0, 65536),
                                                             rng.randrange(0, 256), rng.randrange(0, 256)))
        return self.pack(self.mav.mission_item_int_encode(255, 196, rng.randrange(0, 65536), 6, 16, 1, 1,
                                                          self.weird_float(), 0, 0, self.weird_float(), lat, lon,
                                                          self.weird_float()))

    def gcs_command(self) -> bytes:
        """What a ground station may send to an autopilot (for sim_bridge)."""
        rng, w = self.rng, self.weird_float
        kind = rng.randrange(6)
        m = self.encoders[255]
        if kind == 0:
            msg = m.set_position_target_local_ned_encode(0, 1, 1, rng.choice([1, 7, 8, 9, 0, 255]),
                                                         rng.randrange(0, 65536), w(), w(), w(), w(), w(), w(),
                                                         w(), w(), w(), w(), w())
        elif kind == 1:
            msg = m.command_long_encode(1, 1, rng.choice([11, 176, 400, 511, 512, 410, rng.randrange(0, 65536)]),
                                        rng.randrange(0, 256), w(), w(), w(), w(), w(), w(), w())
        elif kind == 2:
            msg = m.rc_channels_override_encode(1, 1, *[rng.choice([0, 65535, 65534, rng.randrange(0, 65536)])
                                                        for _ in range(18)])
        elif kind == 3:
            msg = m.set_mode_encode(1, rng.randrange(0, 256), rng.choice([0, 4, 10, 15, 16, 2**32 - 1]))
        elif kind == 4:
            lat, lon = self.latlon()
            msg = m.set_position_target_global_int_encode(0, 1, 1, rng.choice([5, 6, 11]), rng.randrange(0, 65536),
                                                          lat, lon, w(), w(), w(), w(), w(), w(), w(), w(), w())
        else:
            return self.mission()
        return msg.pack(m)

    def valid_adversarial(self, gcs: bool) -> tuple[str, bytes]:
        if gcs and self.rng.random() < 0.7:
            return "gcs_command", self.gcs_command()
        kind = self.rng.choice(self.kinds)
        return f"valid_{kind}", getattr(self, kind)()

    def frame(self, gcs: bool = False) -> tuple[str, bytes]:
        r = self.rng.random()
        if r < 0.15:
            return "random_bytes", self.rng.randbytes(self.rng.randrange(1, 300))
        kind, good = self.valid_adversarial(gcs)
        if r < 0.25:
            return "truncated", good[: self.rng.randrange(1, len(good))]
        if r < 0.32:   # a header claiming 255 payload bytes, then garbage; or a frame with junk glued on
            junk = self.rng.randbytes(self.rng.randrange(256, 2000))
            return "oversized", (bytes([0xFD, 255]) + junk) if self.rng.random() < 0.5 else good + junk
        if r < 0.42:
            b = bytearray(good)
            i = self.rng.randrange(1, len(b))
            b[i] ^= 1 << self.rng.randrange(8)
            return "bad_crc", bytes(b)
        return kind, good


def make_frames(n: int, seed: int, gcs: bool = False, kinds: Sequence[str] | None = None) -> list[tuple[str, bytes]]:
    fm = FrameMaker(random.Random(seed), kinds)
    return [fm.frame(gcs) for _ in range(n)]


def servo_frames(n: int, seed: int) -> list[tuple[str, bytes]]:
    """Adversarial ArduPilot JSON servo datagrams (40 or 72 bytes, magic 18458 / 29569)."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        r = rng.random()
        if r < 0.2:
            out.append(("random_bytes", rng.randbytes(rng.randrange(0, 200))))
            continue
        wide = rng.random() < 0.3
        n_pwm = 32 if wide else 16
        frame_rate = rng.choice([0, 1, 65535, 1200, rng.randrange(0, 65536)])
        frame_count = rng.choice([0, 1, 2**32 - 1, rng.randrange(0, 2**32)])
        pwm = [rng.choice([0, 65535, 1000, 2000, rng.randrange(0, 65536)]) for _ in range(n_pwm)]
        pkt = struct.pack(f"<HHI{n_pwm}H", 29569 if wide else 18458, frame_rate, frame_count, *pwm)
        if r < 0.35:
            out.append(("truncated", pkt[: rng.randrange(0, len(pkt))]))
        elif r < 0.45:
            out.append(("oversized", pkt + rng.randbytes(rng.randrange(1, 1200))))
        elif r < 0.55:
            out.append(("wrong_magic", struct.pack("<H", rng.randrange(0, 65536)) + pkt[2:]))
        else:
            out.append(("valid_adversarial", pkt))
    return out


# ------------------------------------------------------------------ processes
def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def spawn(cmd: Sequence[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(list(cmd), cwd=REPO_ROOT, stdout=log.open("wb"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _summary(samples: Sequence[float]) -> dict:
    return {"median": round(percentile_us(samples, 50), 1), "p99": round(percentile_us(samples, 99), 1),
            "n": len(samples)}


# ------------------------------------------------------------------ target: companion
STALL_S = 10.0   # a peer that reads nothing for this long is stalled: the rest of that write is dropped


class PatientAutopilot(FakeAutopilot):
    """The TCP fake autopilot, writing without blocking: when the companion stops reading, the time spent
    waiting is summed and a write that cannot go out within STALL_S is dropped and counted as a stall."""

    waited_s = 0.0
    stalls = 0

    def send(self, msg) -> None:
        self.send_raw(msg.pack(self.mav))

    def send_raw(self, data: bytes) -> None:
        view, deadline = memoryview(data), time.monotonic() + STALL_S
        while view:
            try:
                view = view[self.sock.send(view):]
            except (BlockingIOError, InterruptedError):
                if time.monotonic() > deadline:
                    self.stalls += 1
                    return
                t = time.monotonic()
                select.select([], [self.sock], [], 0.05)
                self.waited_s += time.monotonic() - t


class UdpAutopilot(FakeAutopilot):
    """The fake autopilot over UDP: sends to the companion's udpin port, reads its replies."""

    def __init__(self, companion_port: int, sysid: int = AUTOPILOT_SYSID):  # noqa: D107 - no TCP server here
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.server = None
        self.dest = ("127.0.0.1", companion_port)
        self.received: list = []

    def accept(self, timeout_s: float = 10.0) -> None:
        pass

    def send(self, msg) -> None:
        self.send_raw(msg.pack(self.mav))

    def send_raw(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.dest)
        except (ConnectionRefusedError, BlockingIOError):
            pass   # the companion not up yet, or its buffer full: a lost datagram, as on a radio

    def poll(self) -> list:
        out = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            for m in self.parser.parse_buffer(data) or ():
                if m.get_type() != "BAD_DATA":
                    out.append(m)
        self.answer_fence_list(out)
        return out


class CompanionSession:
    """One companion process and the fake autopilot feeding it a normal boat's life at 10 Hz."""

    def __init__(self, transport: str, workdir: Path, tag: str, profile: Path | None = None):
        self.transport, self.tag = transport, tag
        self.stats_path = workdir / f"companion_{tag}.json"
        self.log = workdir / f"companion_{tag}.log"
        if transport == "tcp":
            self.ap = PatientAutopilot(sysid=AUTOPILOT_SYSID)
            url = f"tcp:127.0.0.1:{self.ap.port}"
        else:
            port = free_port(socket.SOCK_DGRAM)
            self.ap = UdpAutopilot(port)
            url = f"udpin:127.0.0.1:{port}"
        goal_lat, goal_lon = geodesy.ned_to_geodetic(100.0, 0.0, HOME)
        prof = ["-m", "cProfile", "-o", str(profile)] if profile else []
        self.proc = spawn([sys.executable, *prof, "-m", "companion", "--connect", url, "--target-system", "1",
                           "--guided-always", f"--goal={goal_lat},{goal_lon}", "--stats", str(self.stats_path),
                           "--name", f"fuzz_{tag}"], self.log)
        self.ap.accept(timeout_s=180.0)  # a loaded machine can take a minute to start it
        self.t_s, self.k, self.next_hb = 1.0, 0, 0.0
        self.ring = contact_ring(LEGIT_CONTACTS)
        self.ap.send(self.ap.heartbeat())
        self.ap.send(self.ap.home())
        deadline = time.monotonic() + 180.0   # up and talking (over UDP nothing else says it started)
        while not self.ap.poll():
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"the companion did not start: {self.log.read_text(errors='replace')[-400:]}")
            self.ap.send(self.ap.heartbeat())
            time.sleep(0.2)

    def tick(self) -> None:
        """One 0.1 s tick of autopilot time: heartbeat (1 Hz), 1 of the 20 contacts, attitude and fix."""
        now = time.monotonic()
        if now >= self.next_hb:
            self.next_hb = now + 1.0
            self.ap.send(self.ap.heartbeat())
        i = self.k % LEGIT_CONTACTS
        n0, e0 = self.ring[i]
        self.ap.send(self.ap.ais(300_000_000 + i, n0, e0, sog_mps=0.2))
        self.ap.send(self.ap.attitude(self.t_s))
        self.ap.send(self.ap.fix(self.t_s, 0.0, 0.0))
        self.ap.poll()
        self.ap.received.clear()
        self.t_s += 0.1
        self.k += 1

    def run_for(self, seconds: float, attack: Callable[[float], None] | None = None) -> None:
        end = time.monotonic() + seconds
        next_tick = time.monotonic()
        while time.monotonic() < end:
            if time.monotonic() >= next_tick:
                self.tick()
                next_tick += 0.1
            if attack is not None:
                attack(min(next_tick, end))
            else:
                time.sleep(max(0.0, min(next_tick, end) - time.monotonic()))

    def close(self) -> dict:
        stop(self.proc)
        self.ap.close() if self.transport == "tcp" else self.ap.sock.close()
        try:
            return json.loads(self.stats_path.read_text())
        except (OSError, ValueError):
            return {}


def _rejections(st: dict) -> dict:
    """Every counter of the stats file that says input was refused or could not be used."""
    out: dict[str, int] = {}
    link = st.get("link", {})
    for k in ("bad_data", "unknown_type", "io_errors"):
        if link.get(k):
            out[f"link.{k}"] = link[k]
    for k, v in (st.get("tracker") or {}).items():
        if v and k != "accepted" and isinstance(v, int):
            out[f"tracker.{k}"] = v
    for k, v in (st.get("counters") or {}).items():
        if v and isinstance(v, int) and any(w in k for w in ("reject", "error", "bad", "drop", "unusable",
                                                              "unexpected", "invalid", "ignored", "stale")):
            out[k] = v
    return dict(sorted(out.items()))


def fuzz_companion(frames: list[tuple[str, bytes]], transport: str, baseline_s: float, workdir: Path,
                   rate_hz: float, profile: Path | None = None) -> dict:
    base = CompanionSession(transport, workdir, "baseline")
    try:
        base.run_for(baseline_s)
    finally:
        st_base = base.close()

    sess = CompanionSession(transport, workdir, "attack", profile)
    crashes, sent, kinds = [], 0, Counter()
    rss_start = rss_end = None
    try:
        sess.run_for(3.0)   # warm up: tracks, takeover, caches
        rss_start = rss_kb(sess.proc.pid)
        t0 = time.monotonic()

        def attack(until: float) -> None:
            nonlocal sent, sess
            while time.monotonic() < until and sent < len(frames):
                due = int((time.monotonic() - t0) * rate_hz)
                if sent >= due:
                    time.sleep(0.001)
                    continue
                chunk = frames[sent:min(due, sent + 200)]
                try:
                    if transport == "tcp":
                        sess.ap.send_raw(b"".join(f for _, f in chunk))
                    else:
                        for _, f in chunk:
                            sess.ap.send_raw(f)
                except OSError as exc:   # the companion went away
                    crashes.append({"after_frames": sent, "error": str(exc), "exit": sess.proc.poll(),
                                    "log_tail": sess.log.read_text(errors="replace")[-400:]})
                    return
                kinds.update(k for k, _ in chunk)
                sent += len(chunk)
            if sess.proc.poll() is not None:
                crashes.append({"after_frames": sent, "exit": sess.proc.returncode,
                                "log_tail": sess.log.read_text(errors="replace")[-400:]})

        while sent < len(frames) and not crashes:
            sess.run_for(0.5, attack)
        sess.run_for(2.0)   # the process must still be serving afterwards
        alive = sess.proc.poll() is None
        rss_end = rss_kb(sess.proc.pid)
        attack_s = time.monotonic() - t0
    finally:
        st = sess.close()
    return {
        "target": "companion", "transport": transport, "frames_sent": sent, "frames_by_kind": dict(sorted(kinds.items())),
        "attack_s": round(attack_s, 1), "crashes": len(crashes), "crash_details": crashes, "alive_after": alive,
        "rejections": _rejections(st),
        "cycle_us_before": st_base.get("cycle_us"), "cycle_us_during": st.get("cycle_us"),
        "tracks": st.get("tracker"), "rss_kb_start": rss_start, "rss_kb_end": rss_end,
        "companion_not_reading": {"waited_s": round(getattr(sess.ap, "waited_s", 0.0), 1),
                                  "stalled_writes": getattr(sess.ap, "stalls", 0)},
    }


# ------------------------------------------------------------------ target: sim_bridge (TCP endpoint)
def fuzz_sim_bridge(frames: list[tuple[str, bytes]], baseline_s: float, workdir: Path, rate_hz: float,
                    speedup: float = 1.0) -> dict:
    from tools.sitl import free_base_port, wait_listening
    base_port = free_base_port(2)
    log = workdir / "sim_bridge.log"
    proc = spawn([sys.executable, "-m", "sim_bridge", str(CONFIG_DIR / "scenarios" / "paper_case1.toml"),
                  "--base-port", str(base_port), "--speedup", f"{speedup:g}", "--duration", "100000"], log)
    gcs = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    crashes, sent, kinds = [], 0, Counter()
    try:
        wait_listening(base_port, timeout_s=60)
        monitor = socket.create_connection(("127.0.0.1", base_port), timeout=10)
        monitor.setblocking(False)
        monitor.sendall(gcs.command_long_encode(1, 1, 511, 0, 30, 100_000, 0, 0, 0, 0, 0).pack(gcs))  # ATTITUDE 10 Hz
        arrivals: list[float] = []

        def watch(seconds: float, during: Callable[[], None] | None = None) -> list[float]:
            got, end = [], time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    data = monitor.recv(65536)
                except OSError:   # nothing yet, or the bridge is gone (the caller looks at the process)
                    data = b""
                now = time.monotonic()
                for m in parser.parse_buffer(data) or ():
                    if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1:
                        got.append(now)
                if during is not None:
                    during()
                else:
                    time.sleep(0.002)
            return got

        watch(2.0)
        arrivals = watch(baseline_s)
        before = [1e6 * (b - a) for a, b in zip(arrivals, arrivals[1:])]
        rss_start = rss_kb(proc.pid)
        attacker = socket.create_connection(("127.0.0.1", base_port), timeout=10)
        attacker.setblocking(False)
        t0 = time.monotonic()

        def attack() -> None:
            nonlocal sent, attacker
            due = min(len(frames), int((time.monotonic() - t0) * rate_hz))
            if sent >= due:
                time.sleep(0.001)
                return
            chunk = frames[sent:min(due, sent + 200)]
            try:
                attacker.sendall(b"".join(f for _, f in chunk))
            except (BlockingIOError, InterruptedError):
                return   # its receive buffer is full: try again, nothing counted as sent
            except OSError:   # the bridge hung up on us (allowed: a misbehaving client), reconnect
                attacker.close()
                if proc.poll() is not None:
                    return   # died: counted as a crash by the loop
                attacker = socket.create_connection(("127.0.0.1", base_port), timeout=10)
                attacker.setblocking(False)
                kinds["reconnects"] += 1
                return
            try:
                attacker.recv(1 << 20)   # drain what it answers, so it never has to drop us for not reading
            except (BlockingIOError, InterruptedError, OSError):
                pass
            kinds.update(k for k, _ in chunk)
            sent += len(chunk)

        during_arrivals: list[float] = []
        while sent < len(frames):
            during_arrivals += watch(0.5, attack)
            if proc.poll() is not None:
                crashes.append({"after_frames": sent, "exit": proc.returncode,
                                "log_tail": log.read_text(errors="replace")[-600:]})
                break
        attack_s = time.monotonic() - t0
        during = [1e6 * (b - a) for a, b in zip(during_arrivals, during_arrivals[1:])]
        watch(1.0)
        alive = proc.poll() is None
        rss_end = rss_kb(proc.pid)
        attacker.close()
        monitor.close()
    finally:
        stop(proc)
    tail = log.read_text(errors="replace").splitlines()
    failed = [line for line in tail if "failed in handling" in line or "counted from now on" in line]
    return {
        "target": "sim_bridge", "transport": "tcp", "frames_sent": sent, "frames_by_kind": dict(sorted(kinds.items())),
        "attack_s": round(attack_s, 1), "crashes": len(crashes), "crash_details": crashes, "alive_after": alive,
        "rejections": {"handler_errors": failed},
        "cycle_us_before": _summary(before), "cycle_us_during": _summary(during),
        "cycle": "interval between ATTITUDE messages a clean client asked for at 10 Hz",
        "rss_kb_start": rss_start, "rss_kb_end": rss_end,
    }


# ------------------------------------------------------------------ target: json (UDP, lock-step)
def fuzz_json(frames: list[tuple[str, bytes]], baseline_s: float, workdir: Path) -> dict:
    port = free_port(socket.SOCK_DGRAM)
    log = workdir / "json_backend.log"
    proc = spawn([sys.executable, "-m", "sim_bridge", str(CONFIG_DIR / "scenarios" / "paper_case1.toml"),
                  "--ardupilot-json", "--port", str(port)], log)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    frame_count = [0]
    crashes, sent, kinds = [], 0, Counter()

    def valid_step() -> float | None:
        """One lock-step servo packet (1200 Hz frame rate, neutral PWM); its reply time in us, None if none."""
        frame_count[0] += 1
        pkt = struct.pack("<HHI16H", 18458, 1200, frame_count[0], *([1500] * 16))
        t = time.perf_counter()
        sock.sendto(pkt, ("127.0.0.1", port))
        try:
            while True:
                data = sock.recv(65536)
                if data.startswith(b"\n{") or data.startswith(b"{"):
                    return 1e6 * (time.perf_counter() - t)
        except (socket.timeout, ConnectionRefusedError):
            return None

    try:
        end = time.monotonic() + 60
        while valid_step() is None:   # until the backend answers
            if time.monotonic() > end or proc.poll() is not None:
                raise RuntimeError(f"the JSON backend did not answer: {log.read_text(errors='replace')[-400:]}")
        before, t_end = [], time.monotonic() + baseline_s
        while time.monotonic() < t_end:
            if (us := valid_step()) is not None:
                before.append(us)
        rss_start = rss_kb(proc.pid)
        during, lost = [], 0
        t0 = time.monotonic()
        sock.settimeout(0.0)
        for kind, f in frames:
            try:
                sock.sendto(f, ("127.0.0.1", port))
            except (BlockingIOError, ConnectionRefusedError):
                continue
            kinds[kind] += 1
            sent += 1
            if sent % 5 == 0:   # keep SITL's lock-step going between attack datagrams
                sock.settimeout(0.5)
                us = valid_step()
                sock.settimeout(0.0)
                if us is None:
                    lost += 1
                    if proc.poll() is not None:
                        crashes.append({"after_frames": sent, "exit": proc.returncode,
                                        "log_tail": log.read_text(errors="replace")[-600:]})
                        break
                else:
                    during.append(us)
        attack_s = time.monotonic() - t0
        sock.settimeout(0.5)
        alive = proc.poll() is None and valid_step() is not None
        rss_end = rss_kb(proc.pid)
    finally:
        stop(proc)
        sock.close()
    counters = [line for line in log.read_text(errors="replace").splitlines() if "packets" in line and "steps" in line]
    return {
        "target": "json", "transport": "udp", "frames_sent": sent, "frames_by_kind": dict(sorted(kinds.items())),
        "attack_s": round(attack_s, 1), "crashes": len(crashes), "crash_details": crashes, "alive_after": alive,
        "rejections": {"backend_counters": counters[-1] if counters else None, "valid_packets_unanswered": lost},
        "cycle_us_before": _summary(before), "cycle_us_during": _summary(during),
        "cycle": "reply time of a valid lock-step servo packet",
        "rss_kb_start": rss_start, "rss_kb_end": rss_end,
    }


# ------------------------------------------------------------------ target: pilot (in-process)
def adversarial_obstacles(rng: random.Random, n: int, memory_ids: Sequence[str] = ()) -> list:
    """n contacts as a full track table under attack could hold them: on and around our hull (own ship at
    the origin), converging from every side at up to 60 m/s (the decoder's limit), discs from 1 m to a
    460 m ship's; some keep their ident from the last step (remembered roles), the rest are new."""
    import numpy as np
    from companion.obstacle import Obstacle
    out = []
    for i in range(n):
        r = rng.random()
        dist = 0.0 if r < 0.3 else rng.uniform(0.0, 5.0) if r < 0.6 else rng.uniform(5.0, 300.0)
        a = rng.uniform(0.0, 2.0 * math.pi)
        pos = np.array([dist * math.cos(a), dist * math.sin(a)])
        speed = rng.choice([0.0, rng.uniform(0.0, 3.0), rng.uniform(0.0, 60.0)])
        b = a + math.pi + rng.uniform(-0.5, 0.5)    # mostly towards us
        vel = np.array([speed * math.cos(b), speed * math.sin(b)])
        disc = rng.choice([1.0, 3.5, rng.uniform(1.0, 30.0), rng.uniform(30.0, 240.0)])
        ident = memory_ids[i] if i < len(memory_ids) and rng.random() < 0.7 else f"mmsi:{rng.randrange(1, N_MMSIS)}"
        out.append(Obstacle(ident, pos, vel, disc, 0.5 * disc))
    return out


def fuzz_pilot(steps: int, seed: int) -> dict:
    """One vessel's pilot_step on table-full adversarial inputs (max_tracks contacts), interleaved step by
    step with the same step on tools.bench's benign two-contact encounter, in this process: wall-clock
    and this thread's CPU time (which a loaded machine's preemption does not inflate)."""
    import numpy as np
    from companion.obstacle import Obstacle
    from companion.pilot import PilotMemory, PilotParams, pilot_step
    from companion.settings import load_settings
    from companion.vessel import load_vessel

    settings = load_settings()
    n = settings.tracking.max_tracks
    p = PilotParams.build(settings, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    rng = random.Random(seed)
    eta, nu, goal = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]), np.array([30.0, 0.0])
    benign_obs = [Obstacle("a", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 3.5, 2.0),   # tools.bench's step
                  Obstacle("b", np.array([4.0, 9.0]), np.array([0.0, -0.3]), 3.5, 2.0)]
    mems = {"benign": PilotMemory(), "attack": PilotMemory()}
    wall: dict[str, list[float]] = {"benign": [], "attack": []}
    cpu: dict[str, list[float]] = {"benign": [], "attack": []}
    modes, crashes, ids = Counter(), [], []
    for i in range(steps):
        obs = adversarial_obstacles(rng, n, ids)
        ids = [ob.ident for ob in obs]
        for tag, o in (("benign", benign_obs), ("attack", obs)):
            c0, t0 = time.thread_time_ns(), time.perf_counter()
            try:
                out, mems[tag] = pilot_step(p, mems[tag], eta, nu, o, goal, i * 0.1)
            except Exception as exc:  # noqa: BLE001 - reported, the fuzz goes on
                crashes.append(f"{tag}: {exc!r}")
                mems[tag] = PilotMemory()
                continue
            wall[tag].append((time.perf_counter() - t0) * 1e6)
            cpu[tag].append((time.thread_time_ns() - c0) * 1e-3)
            if tag == "attack":
                modes[out.mode] += 1
    res = {tag: {**_summary(wall[tag]), "max": round(max(wall[tag], default=0.0), 1), "cpu": _summary(cpu[tag])}
           for tag in wall}
    ratio = {
        "wall": round(res["attack"]["p99"] / res["benign"]["p99"], 2) if res["benign"]["p99"] else None,
        "cpu": round(res["attack"]["cpu"]["p99"] / res["benign"]["cpu"]["p99"], 2) if res["benign"]["cpu"]["p99"] else None}
    return {"target": "pilot", "contacts": n, "steps": steps, "crashes": len(crashes), "crash_details": crashes[:5],
            "alive_after": True, "modes": dict(modes), "cycle_us_before": res["benign"], "cycle_us_during": res["attack"],
            "cycle": "one pilot_step in this process, interleaved: before = tools.bench's two-contact step, during = "
                     f"{n} adversarial contacts (the full track table)", "p99_ratio": ratio}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--target", choices=("companion", "sim_bridge", "json", "pilot"), required=True)
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--transport", choices=("tcp", "udp"), default="tcp", help="companion only (sim_bridge: tcp, json: udp)")
    ap.add_argument("--rate", type=float, default=3000.0, help="attack frames per second (companion, sim_bridge)")
    ap.add_argument("--baseline-s", type=float, default=15.0, help="seconds of normal traffic measured before")
    ap.add_argument("--kinds", default=None,
                    help="comma list of the valid frame kinds to use (default all: " + ",".join(sorted(set(FrameMaker.KINDS)))
                    + "); e.g. ais to flood the track table without the forged reboots that clear it")
    ap.add_argument("--profile", type=Path, default=None,
                    help="companion only: run the attacked companion under cProfile and write its stats to this file")
    ap.add_argument("--keep", type=Path, default=None, help="keep the logs and stats in this directory")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.rate <= 0 or args.baseline_s <= 0:
        ap.error("--frames >= 1, --rate > 0 and --baseline-s > 0")
    kinds = args.kinds.split(",") if args.kinds else None
    if kinds and not set(kinds) <= set(FrameMaker.KINDS):
        ap.error(f"--kinds: choose from {sorted(set(FrameMaker.KINDS))}")
    with tempfile.TemporaryDirectory() as tmp:
        workdir = args.keep or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        if args.target == "pilot":
            res = fuzz_pilot(args.frames, args.seed)
        elif args.target == "companion":
            res = fuzz_companion(make_frames(args.frames, args.seed, kinds=kinds), args.transport, args.baseline_s,
                                 workdir, args.rate, args.profile)
        elif args.target == "sim_bridge":
            res = fuzz_sim_bridge(make_frames(args.frames, args.seed, gcs=True, kinds=kinds), args.baseline_s, workdir,
                                  args.rate)
        else:
            res = fuzz_json(servo_frames(args.frames, args.seed), args.baseline_s, workdir)
    res["seed"], res["kinds"] = args.seed, kinds or "all"
    print(json.dumps(res))
    return 0 if res["crashes"] == 0 and res["alive_after"] else 1


if __name__ == "__main__":
    sys.exit(main())
