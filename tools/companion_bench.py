"""The companion's cycle: its CPU cost in-process (what tools.bench reports) and over MAVLink; prints JSON.

    python -m tools.companion_bench [--contacts 1 20 200] [--seconds 20] [--speedup 5]

A fake autopilot in this script is a TCP server (ArduRover-like HEARTBEAT in GUIDED, armed)
feeding own-ship GLOBAL_POSITION_INT + ATTITUDE at 10 Hz of autopilot time and N AIS_VESSEL
contacts, each reported every 2 s of autopilot time, on rings 15-55 m around the boat.

- :func:`cycles_in_process` (tools.bench's ``companion_cycle_us``): the node's code in this process over a
  real Link on loopback TCP, one receive pass per control cycle, timed in this thread's CPU time with
  nothing else inside it: reading and parsing that cycle's messages, dispatch, decoding, tracking (the
  reports' Kalman updates, every contact's prediction), the pilot step, the command's encoding and send.
  Issue 14's goals are ratios of these medians from one run: the 20-contact cycle over one pilot step
  (``tools.bench``'s step, 2 contacts, its CPU time in this process just before; goal <= 2) and the
  200-contact cycle over the 20-contact one (goal <= 4). Beside them: the node's own pilot step on the
  cycle's 20 contacts (``step_in_cycle_cpu``), and the cycle over it (what the node adds).
- :func:`bench_one` (this script's ``results``, tools.bench's ``over_mavlink``): the companion as a separate
  process (``python -m companion``, guided_always), autopilot time ``--speedup`` x the wall clock.
  ``cycle_us`` is its stats file's wall time of one control step (expire + predict tracks, pilot_step,
  encode and send; not the decoding); ``latency_us`` the wall time from this script sending a
  GLOBAL_POSITION_INT to receiving the velocity target stamped with its time_boot_ms. Wall times of a paced
  process on a shared machine: preemption and cold caches after each pause are in them
  (``paced_step_us``: the 20-contact pilot step called once per cycle period, as the companion calls it).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import companion.link  # noqa: F401  (MAVLINK20=1)
from pymavlink.dialects.v20 import all as mavlink

from companion import geodesy
from companion.config import REPO_ROOT
from companion.qp import percentile_us

HOME = geodesy.DEFAULT_HOME
AIS_PERIOD_S = 2.0
START_TIMEOUT_S = 300.0   # the companion's start-up (its kernels from numba's cache) on a loaded machine: minutes


class FakeAutopilot:
    """A one-client TCP MAVLink server speaking as ArduRover system ``sysid``."""

    def __init__(self, sysid: int = 1, port: int = 0):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.sock: socket.socket | None = None
        self.received: list = []

    def accept(self, timeout_s: float = 60.0) -> None:
        self.server.settimeout(timeout_s)
        self.sock, _ = self.server.accept()
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.mav))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def poll(self) -> list:
        """Messages the companion sent since the last poll."""
        out = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                break
            for m in self.parser.parse_buffer(data) or ():
                if m.get_type() != "BAD_DATA":
                    out.append(m)
        self.received.extend(out)
        self.answer_fence_list(out)
        return out

    def answer_fence_list(self, msgs) -> None:
        """Answer a fence list request as ArduRover without a fence does (MISSION_COUNT 0): the companion
        waits for that answer before it steers."""
        for m in msgs:
            if m.get_type() == "MISSION_REQUEST_LIST" and m.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
                self.send(self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                        mavlink.MAV_MISSION_TYPE_FENCE))

    # -- ArduRover-like messages ----------------------------------------------------------
    def heartbeat(self, mode: int = 15, armed: bool = True):
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         base, mode, mavlink.MAV_STATE_ACTIVE)

    def fix(self, t_s: float, north_m: float, east_m: float, vel_ned=(0.0, 0.0), heading_deg: float = 0.0):
        lat, lon = geodesy.ned_to_geodetic(north_m, east_m, HOME)
        return self.mav.global_position_int_encode(int(round(t_s * 1000)), round(lat * 1e7), round(lon * 1e7), 0, 0,
                                                   round(vel_ned[0] * 100), round(vel_ned[1] * 100), 0,
                                                   round(heading_deg * 100) % 36000)

    def attitude(self, t_s: float, heading_deg: float = 0.0):
        return self.mav.attitude_encode(int(round(t_s * 1000)), 0.0, 0.0, math.radians(heading_deg), 0.0, 0.0, 0.0)

    def home(self):
        return self.mav.home_position_encode(round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7), 0, 0, 0, 0,
                                             [1, 0, 0, 0], 0, 0, 0)

    def ais(self, mmsi: int, north_m: float, east_m: float, sog_mps: float = 0.0, cog_deg: float = 0.0,
            half_size_m: int = 2):
        lat, lon = geodesy.ned_to_geodetic(north_m, east_m, HOME)
        return self.mav.ais_vessel_encode(mmsi, round(lat * 1e7), round(lon * 1e7), round(cog_deg * 100) % 36000,
                                          round(cog_deg * 100) % 36000, round(sog_mps * 100), 0, 0, 70, half_size_m,
                                          half_size_m, half_size_m, half_size_m, b"", b"", 0, 2 | 4 | 64)

    def close(self) -> None:
        for s in (self.sock, self.server):
            if s is not None:
                s.close()


def contact_ring(n: int) -> list[tuple[float, float]]:
    """N contact positions on rings 15-55 m from the origin (NED m)."""
    out = []
    for k in range(n):
        r = 15.0 + 40.0 * ((k * 0.618034) % 1.0)
        a = 2 * math.pi * k / max(n, 1)
        out.append((r * math.cos(a), r * math.sin(a)))
    return out


def bench_one(n_contacts: int, seconds: float, speedup: float, workdir: Path) -> dict:
    ap = FakeAutopilot()
    stats = workdir / f"bench_{n_contacts}.json"
    goal_lat, goal_lon = geodesy.ned_to_geodetic(100.0, 0.0, HOME)
    config = workdir / f"companion_{n_contacts}.toml"    # the default settings, the track table sized to hold them all
    config.write_text(re.sub(r"(?m)^max_tracks = \d+", f"max_tracks = {max(32, n_contacts)}",
                             (REPO_ROOT / "config" / "companion.toml").read_text()))
    proc = subprocess.Popen([sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{ap.port}",
                             "--config", str(config), "--target-system", "1", "--guided-always", f"--goal={goal_lat},{goal_lon}",
                             "--stats", str(stats), "--duration", f"{seconds + 20:g}", "--name", f"bench{n_contacts}"],
                            cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=(workdir / f"bench_{n_contacts}.log").open("wb"))
    latency_us: list[float] = []
    try:
        ap.accept(START_TIMEOUT_S)
        ap.send(ap.heartbeat())
        ap.send(ap.home())
        ring = contact_ring(n_contacts)
        sent_at: dict[int, float] = {}
        dt_wall = 0.1 / speedup
        t_s, k = 1.0, 0
        next_hb = time.monotonic()
        give_up = next_hb + START_TIMEOUT_S
        start = None     # the timed window opens at the companion's first command: its start-up is not in it
        while start is None or time.monotonic() - start < seconds:
            now = time.monotonic()
            if start is None and now > give_up:
                raise TimeoutError(f"the companion sent no command in {START_TIMEOUT_S:g} s")
            if now >= next_hb:
                next_hb = now + 1.0
                ap.send(ap.heartbeat())
            # AIS: each contact every AIS_PERIOD_S of autopilot time, spread over the period
            per_tick = n_contacts * 0.1 / AIS_PERIOD_S
            first = int(k * per_tick) % max(n_contacts, 1)
            count = int((k + 1) * per_tick) - int(k * per_tick)
            for j in range(count):
                i = (first + j) % n_contacts
                n0, e0 = ring[i]
                ap.send(ap.ais(300_000_000 + i, n0 + 0.2 * t_s, e0, sog_mps=0.2, cog_deg=0.0))
            ap.send(ap.attitude(t_s))
            sent_at[int(round(t_s * 1000))] = time.perf_counter()
            ap.send(ap.fix(t_s, 0.0, 0.0))
            deadline = now + dt_wall
            while time.monotonic() < deadline:
                for m in ap.poll():
                    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.time_boot_ms in sent_at:
                        sent = sent_at.pop(m.time_boot_ms)
                        if start is None:
                            start = time.monotonic()
                        else:
                            latency_us.append((time.perf_counter() - sent) * 1e6)
                time.sleep(0.0002)
            t_s += 0.1
            k += 1
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        ap.close()
    st = json.loads(stats.read_text())
    tracker = st["tracker"]
    return {"contacts": n_contacts, "cycles": st["cycle_us"]["n"],
            "cycle_us": {"median": st["cycle_us"]["median"], "p99": st["cycle_us"]["p99"]},
            "latency_us": {"median": percentile_us(latency_us, 50), "p99": percentile_us(latency_us, 99),
                           "n": len(latency_us)},
            "qp_solves": st["qp_solves"], "tracks_accepted": tracker["accepted"]}


GOALS = {"cycle_20_over_pilot_step": 2.0, "cycle_200_over_cycle_20": 4.0}


class _Clock:
    """A wall clock the bench advances (the node's heartbeats, watchdog and retries then run per cycle, not per
    wall second: the same work on a fast machine and a slow one)."""

    def __init__(self, t_s: float = 1000.0):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def cycles_in_process(n_contacts: int, cycles: int = 300, warm: int = 50, *, own_speed_mps: float = 0.0,
                      sent: list | None = None, profile=None) -> dict:
    """The CPU cost of one control cycle of the real node code, in this process: :meth:`Node.serve` over a real
    :class:`Link` (loopback TCP to a :class:`FakeAutopilot` in this process), one pass per 0.1 s of autopilot
    time. Each cycle's bytes (the AIS_VESSEL reports due, as in :func:`bench_one`; ATTITUDE; GLOBAL_POSITION_INT;
    a HEARTBEAT every tenth) are written to the socket and readable before the pass is timed, so a pass is: read
    and parse them, dispatch, decode, track (Kalman update of the reports, prediction of every contact), the
    pilot step, the command's encoding and send, the wall-clock duties. No sleeps and no waits are inside it.

    Returns {"cpu", "wall"}: {"median", "p99"} (us, this thread's CPU time and wall time per pass),
    "steps" (passes that sent a command: all of them), "tracks", "mode" (the pilot's at the end). ``sent``, if
    given, receives every message the node sent (parsed), for comparisons of behaviour; ``profile``, a
    cProfile.Profile enabled around the timed passes only."""
    import dataclasses
    import select

    import numpy as np

    from companion.link.connection import Link
    from companion.node import Node, NodeOptions
    from companion.settings import load_settings
    from companion.vessel import load_vessel

    settings = load_settings()
    settings = dataclasses.replace(settings, link=dataclasses.replace(settings.link, guided_always=True),
                                   tracking=dataclasses.replace(settings.tracking, max_tracks=max(32, n_contacts)))
    ap = FakeAutopilot()
    clock = _Clock()
    link = Link(f"tcp:127.0.0.1:{ap.port}", clock=clock)
    ap.accept()
    node = Node(link, settings, load_vessel(settings.vessel_model),
                NodeOptions(disc_radius_m=3.5, hull_radius_m=2.0, target_system=1,
                            goal_latlon_deg=geodesy.ned_to_geodetic(100.0, 0.0, HOME), name="bench"),
                clock=clock, log=lambda text: None)
    ring = contact_ring(n_contacts)
    per_tick = n_contacts * 0.1 / AIS_PERIOD_S
    cpu, wall, steps = [], [], 0
    try:
        ap.send(ap.home())
        for k in range(warm + cycles):
            t_s = 1.0 + 0.1 * k
            data = [ap.heartbeat().pack(ap.mav)] if k % 10 == 0 else []
            first = int(k * per_tick) % max(n_contacts, 1)
            for j in range(int((k + 1) * per_tick) - int(k * per_tick)):
                i = (first + j) % n_contacts
                n0, e0 = ring[i]
                data.append(ap.ais(300_000_000 + i, n0 + 0.2 * t_s, e0, sog_mps=0.2, cog_deg=0.0).pack(ap.mav))
            north = own_speed_mps * (t_s - 1.0)
            data += [ap.attitude(t_s).pack(ap.mav), ap.fix(t_s, north, 0.0, (own_speed_mps, 0.0)).pack(ap.mav)]
            ap.send_raw(b"".join(data))
            select.select([link.fileno()], [], [], 5.0)   # loopback: every byte of the cycle is there by now
            clock.t_s += 0.1
            before = node.output.commands_sent
            if k >= warm and profile is not None:
                profile.enable()
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            node.serve()
            c1, w1 = time.thread_time_ns(), time.perf_counter_ns()
            if k >= warm and profile is not None:
                profile.disable()
            if k >= warm:
                cpu.append((c1 - c0) * 1e-3)
                wall.append((w1 - w0) * 1e-3)
                steps += node.output.commands_sent > before
            got = ap.poll()
            if sent is not None:
                sent.extend(got)
        step_cpu = _step_in_cycle_cpu(node)
    finally:
        link.close()
        ap.close()
    return {"contacts": n_contacts, "cycles": cycles, "cpu": _stats(cpu), "wall": _stats(wall), "steps": steps,
            "tracks": len(node.tracker), "mode": node.memory.mode, "step_cpu": _stats(step_cpu)}


def _stats(samples) -> dict:
    import numpy as np
    return {"median": round(float(np.median(samples)), 1), "p99": round(float(np.percentile(samples, 99)), 1)}


def _step_in_cycle_cpu(node, n: int = 200) -> list[float]:
    """This thread's CPU time (us) of the node's own pilot step on its last cycle's inputs (every contact it
    tracks, predicted to that cycle), called back to back from the same memory: the step inside the cycle."""
    from companion.pilot import pilot_step
    eta, nu = node.own.state()
    obstacles, goal, memory = node.tracker.obstacles_at(node.t_s), node.goal_ned_m(), node.memory
    out = []
    for _ in range(n):
        c0 = time.thread_time_ns()
        pilot_step(node.params, memory, eta, nu, obstacles, goal, node.t_s)
        out.append((time.thread_time_ns() - c0) * 1e-3)
    return out


def pilot_step_us(n: int = 1000) -> dict:
    """One vessel's pilot step in this process (tools.bench's own measurement), median/p99 us."""
    import numpy as np
    from tools.bench import bench_step
    return bench_step(n, np.random.default_rng(2024))


def paced_step_us(n_contacts: int = 20, pause_s: float = 0.02, n: int = 150) -> dict:
    """The pilot step with ``n_contacts`` still contacts on :func:`contact_ring`, called once every ``pause_s``
    (the companion's cycle at the default speedup) instead of back to back: median/p99 us, wall and this
    thread's CPU. Between cycles the other processes run and the step starts with cold caches; on a loaded
    2-core machine that costs it several times the hot loop's figure, in CPU time as well (not preemption)."""
    import numpy as np

    from companion.obstacle import Obstacle
    from companion.pilot import PilotMemory, PilotParams, pilot_step
    from companion.settings import load_settings
    from companion.vessel import load_vessel
    params = PilotParams.build(load_settings(), load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    obstacles = [Obstacle(f"mmsi:{i}", np.array(ne), np.array([0.2, 0.0]), 5.0, 2.0)
                 for i, ne in enumerate(contact_ring(n_contacts))]
    eta, nu, goal = np.zeros(3), np.array([0.3, 0.0, 0.0]), np.array([100.0, 0.0])
    memory, wall, cpu = PilotMemory(), [], []
    for i in range(n):
        time.sleep(pause_s)
        c0, t0 = time.thread_time_ns(), time.perf_counter()
        _out, memory = pilot_step(params, memory, eta, nu, obstacles, goal, i * 0.1)
        wall.append((time.perf_counter() - t0) * 1e6)
        cpu.append((time.thread_time_ns() - c0) * 1e-3)
    return {"contacts": n_contacts, "pause_s": pause_s, "median": round(percentile_us(wall, 50), 1),
            "p99": round(percentile_us(wall, 99), 1), "cpu_median": round(percentile_us(cpu, 50), 1)}


def ratios(pilot: dict, cycles: dict[int, dict]) -> dict:
    """The goal ratios of medians (None where a contact count was not run). ``pilot`` and each of ``cycles``:
    {"median", ...} in the same unit (tools.bench: this thread's CPU time)."""
    c20, c200 = cycles.get(20), cycles.get(200)
    out = {"cycle_20_over_pilot_step": round(c20["median"] / pilot["median"], 2) if c20 else None,
           "cycle_200_over_cycle_20": round(c200["median"] / c20["median"], 2) if c20 and c200 else None}
    out["goals"] = GOALS
    out["met"] = {k: v is not None and v <= GOALS[k] for k, v in out.items() if k in GOALS}
    return out


def measure(quick: bool = False) -> dict:
    """The tools.bench figures: the CPU cost of one control cycle of the node's code in this process per AIS
    contact count (:func:`cycles_in_process`) and the goal ratios over the pilot step's CPU time (tools.bench's
    step, this process, just before), and beside them ``over_mavlink``: the companion as its own process over
    loopback MAVLink, paced (the stats file's cycle wall time, which leaves out the decoding)."""
    from companion.kernels import compile_kernels
    compile_kernels()
    pilot = pilot_step_us(300 if quick else 1000)
    out: dict = {}
    for n in (1, 20, 200):
        r = cycles_in_process(n, 200 if quick else 1000)
        out[str(n)] = {**r["cpu"], "wall": r["wall"], "step_in_cycle_cpu": r["step_cpu"], "mode": r["mode"]}
    out["pilot_step_us"] = pilot
    out["ratios"] = ratios(pilot["cpu"], {int(k): v for k, v in out.items() if k.isdigit()})
    c20 = out["20"]
    out["ratios"]["cycle_20_over_its_own_step"] = round(c20["median"] / c20["step_in_cycle_cpu"]["median"], 2)
    # beside the goals: the cycle's fixed cost (one contact), over the same step
    out["ratios"]["cycle_1_over_pilot_step"] = round(out["1"]["median"] / pilot["cpu"]["median"], 2)
    out["ratios"]["step_20_contacts_over_pilot_step"] = round(c20["step_in_cycle_cpu"]["median"]
                                                              / pilot["cpu"]["median"], 2)
    with tempfile.TemporaryDirectory() as tmp:
        mav: dict = {}
        for n in (1, 20, 200):
            r = bench_one(n, 6.0 if quick else 20.0, 5.0, Path(tmp))
            mav[str(n)] = {"median": round(r["cycle_us"]["median"], 1), "p99": round(r["cycle_us"]["p99"], 1)}
    out["over_mavlink"] = mav
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.companion_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--contacts", type=int, nargs="+", default=[1, 20, 200])
    ap.add_argument("--seconds", type=float, default=20.0, help="wall seconds per contact count")
    ap.add_argument("--speedup", type=float, default=5.0, help="autopilot seconds per wall second")
    args = ap.parse_args(argv)
    pilot = pilot_step_us()
    paced = paced_step_us(20, 0.1 / args.speedup)
    with tempfile.TemporaryDirectory() as tmp:
        results = [bench_one(n, args.seconds, args.speedup, Path(tmp)) for n in args.contacts]
    cycles = {r["contacts"]: r["cycle_us"] for r in results}
    out = ratios(pilot, cycles)    # wall over wall, as the stats file gives the cycle
    if 20 in cycles:    # beside the goal: what of the cycle is the node's own, against a step paced like the cycle
        out["cycle_20_over_paced_step_20"] = round(cycles[20]["median"] / paced["median"], 2)
    print(json.dumps({"pilot_step_us": pilot, "paced_step_us": paced, "ratios": out, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
