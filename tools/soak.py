"""Soak: hours of simulated time of sim_bridge + the companion with traffic arriving and leaving; prints JSON.

    python -m tools.soak --hours 6 --speedup 20 [--ships 120] [--out DIR]

The scenario (written to DIR/soak.toml) has our boat sailing north towards a goal it does not reach
in the run, and ``--ships`` traffic ships at 1 m/s, one meeting us every ``hours * 3600 / ships`` s,
in turn: head-on down our route and overtaking up it from behind (both within 15 m of the route:
they meet us in the COLREGs band wherever we are, however much avoidance slowed us), and crossing
from east or west, aimed at where we should be then (miss distance -30..30 m, if we are on time).
Each comes into range, is tracked, meets us and leaves; the track table (cap 32) keeps the most
threatening of the whole fleet, so contacts enter and leave it all the time.

sim_bridge and the companion are separate processes; a TCP proxy between them times, for each fix
(GLOBAL_POSITION_INT, by its time_boot_ms), how long until the companion's command stamped with it
passes: the companion's response time (receive, control step, send), per simulated hour: median
and p99. Each simulated hour also samples RSS (kB) of both processes and the size of the
companion's rerun recording. At the end: the companion's stats counters, the recording's size per
simulated hour, and sim_bridge's exit lines.
"""

from __future__ import annotations

import argparse
import json
import random
import select
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

import companion.link  # noqa: F401  (MAVLINK20=1 before pymavlink)
from pymavlink.dialects.v20 import all as mavlink

from companion.qp import percentile_us
from tools.fuzz import rss_kb
from tools.sitl import free_base_port, spawn, stop_all, wait_listening

OWN_SPEED_MPS = 0.4          # the companion's cruise speed (config/companion.toml): where our boat will be
TRAFFIC_SPEED_MPS = 1.0


KINDS = ("head_on", "crossing", "overtaking")
LATERAL_OFFSET_M = 15.0      # head-on and overtaking ships pass within this of our route: inside the COLREGs band
CROSSING_MISS_M = 30.0


def soak_scenario(hours: float, ships: int, seed: int) -> str:
    """The scenario TOML (see the module docstring)."""
    rng = random.Random(seed)
    duration = hours * 3600.0
    lines = [f'name = "soak-{hours:g}h"', f"duration_s = {duration + 60.0:.0f}",
             'description = "tools.soak: our boat sails north, traffic meets it all the time"', "",
             "[[vessel]]", 'name = "own"', "position_m = [0.0, 0.0]", "heading_deg = 0.0",
             f"target_m = [{OWN_SPEED_MPS * duration * 2 + 1000:.0f}.0, 0.0]", "disc_radius_m = 3.5",
             "hull_radius_m = 2.0"]
    period = duration / ships
    v, u = OWN_SPEED_MPS, TRAFFIC_SPEED_MPS
    for k in range(ships):
        t_meet = 60.0 + period * (k + rng.random() * 0.5)
        kind = KINDS[k % len(KINDS)]
        if kind == "head_on":       # down our route: meets us wherever we are, whatever our speed
            north, east, heading = (v + u) * t_meet, rng.uniform(-LATERAL_OFFSET_M, LATERAL_OFFSET_M), 180.0
        elif kind == "overtaking":  # up our route from behind, faster than us: catches up whatever our speed
            north, east, heading = (v - u) * t_meet, rng.uniform(-LATERAL_OFFSET_M, LATERAL_OFFSET_M), 0.0
        else:                       # across it, aimed at where we should be then (a miss if we are late or early)
            side = 1.0 if (k // len(KINDS)) % 2 == 0 else -1.0
            north = v * t_meet + rng.uniform(-CROSSING_MISS_M, CROSSING_MISS_M)
            east, heading = side * u * t_meet, 270.0 if side > 0 else 90.0
        lines += ["", "[[vessel]]", f'name = "ship{k:03d}"', "controlled = false",
                  f"position_m = [{north:.1f}, {east:.1f}]", f"heading_deg = {heading}",
                  f"speed_mps = {u}", "disc_radius_m = 3.5", "hull_radius_m = 2.0"]
    return "\n".join(lines) + "\n"


class TimingProxy:
    """TCP proxy companion <-> sim_bridge that times each fix until the command stamped with it."""

    def __init__(self, upstream_port: int):
        self.upstream_port = upstream_port
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.stop = threading.Event()
        self._down, self._up = mavlink.MAVLink(None), mavlink.MAVLink(None)
        self._down.robust_parsing = self._up.robust_parsing = True
        self.fix_wall: dict[int, float] = {}           # time_boot_ms -> wall s it passed (pruned)
        self.latency_us: dict[int, list[float]] = {}   # simulated hour -> response times
        self.last_fix_ms = 0
        self.commands = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        client, _ = self.server.accept()
        up = socket.create_connection(("127.0.0.1", self.upstream_port))
        for s in (client, up):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while not self.stop.is_set():
            ready, _, _ = select.select([client, up], [], [], 0.2)
            for s in ready:
                try:
                    data = s.recv(65536)
                except OSError:
                    return
                if not data:
                    return
                now = time.monotonic()
                if s is up:
                    client.sendall(data)
                    for m in self._down.parse_buffer(data) or ():
                        if m.get_type() == "GLOBAL_POSITION_INT":
                            self.fix_wall[m.time_boot_ms] = now
                            self.last_fix_ms = max(self.last_fix_ms, m.time_boot_ms)
                else:
                    up.sendall(data)
                    for m in self._up.parse_buffer(data) or ():
                        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                            self.commands += 1
                            t0 = self.fix_wall.pop(m.time_boot_ms, None)
                            if t0 is not None:
                                hour = int(m.time_boot_ms // 3_600_000)
                                self.latency_us.setdefault(hour, []).append((now - t0) * 1e6)
            if len(self.fix_wall) > 2000:    # fixes no command answered (e.g. telemetry faster than control)
                cut = self.last_fix_ms - 60_000
                self.fix_wall = {k: v for k, v in self.fix_wall.items() if k > cut}


def _summary(xs: Sequence[float]) -> dict:
    return {"n": len(xs), "median_us": round(percentile_us(xs, 50), 1) if xs else None,
            "p99_us": round(percentile_us(xs, 99), 1) if xs else None}


def run_soak(hours: float, speedup: float, ships: int, out: Path, seed: int = 1,
             timeout_factor: float = 3.0, record_run: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    scen = out / "soak.toml"
    scen.write_text(soak_scenario(hours, ships, seed))
    base = free_base_port(1)
    sim = spawn([sys.executable, "-m", "sim_bridge", str(scen), "--base-port", str(base), "--speedup", f"{speedup:g}",
                 "--duration", f"{hours * 3600.0 + 30.0:.0f}"], out / "sim.log")
    procs = [sim]
    record, stats = out / "own.rrd", out / "own.stats.json"

    def recorded() -> int:   # every segment of the live recording (companion.recorder.segment_path)
        return sum(p.stat().st_size for p in out.glob("own*.rrd"))
    hourly: list[dict] = []
    t_wall0 = time.monotonic()
    try:
        wait_listening(base, 60.0, sim)
        proxy = TimingProxy(base)
        comp = spawn([sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{proxy.port}",
                      "--target-system", "1", "--guided-always", "--arm", "--name", "own", "--stats", str(stats),
                      *(["--record", str(record)] if record_run else [])], out / "own.log")
        procs.insert(0, comp)
        deadline = t_wall0 + timeout_factor * hours * 3600.0 / speedup + 120.0
        next_hour = 0
        while time.monotonic() < deadline and sim.poll() is None and comp.poll() is None:
            sim_h = proxy.last_fix_ms / 3_600_000
            if sim_h >= next_hour and proxy.commands >= 100:    # hour 0: once the companion is commanding
                hourly.append({"sim_hour": next_hour, "wall_s": round(time.monotonic() - t_wall0, 1),
                               "rss_kb_companion": rss_kb(comp.pid), "rss_kb_sim_bridge": rss_kb(sim.pid),
                               "recording_bytes": recorded(), "commands": proxy.commands})
                print(f"soak: simulated hour {next_hour} of {hours:g} at {hourly[-1]['wall_s']:.0f} s wall: "
                      f"companion RSS {hourly[-1]['rss_kb_companion']} kB", file=sys.stderr, flush=True)
                next_hour += 1
            if sim_h >= hours:
                break
            time.sleep(1.0)
        end = {"sim_hour": round(proxy.last_fix_ms / 3_600_000, 3), "wall_s": round(time.monotonic() - t_wall0, 1),
               "rss_kb_companion": rss_kb(comp.pid), "rss_kb_sim_bridge": rss_kb(sim.pid),
               "recording_bytes": recorded(), "commands": proxy.commands}
        alive = comp.poll() is None and sim.poll() is None
    finally:
        stop_all(procs)
    proxy.stop.set()
    st = json.loads(stats.read_text()) if stats.exists() else {}
    sim_lines = [ln for ln in (out / "sim.log").read_text(errors="replace").splitlines() if ln.startswith("sim_bridge:")]
    sim_hours = max(end["sim_hour"], 1e-9)
    return {
        "hours_asked": hours, "sim_hours": end["sim_hour"], "speedup": speedup, "ships": ships,
        "alive_to_the_end": alive, "wall_s": end["wall_s"],
        "response_us_per_hour": {str(h): _summary(v) for h, v in sorted(proxy.latency_us.items())},
        "hourly": hourly, "end": end,
        "rss_kb_companion": [hourly[0]["rss_kb_companion"] if hourly else None, end["rss_kb_companion"]],
        "rss_kb_sim_bridge": [hourly[0]["rss_kb_sim_bridge"] if hourly else None, end["rss_kb_sim_bridge"]],
        "recording_bytes": recorded() if record_run else None,
        "recording_files": len(list(out.glob("own*.rrd"))),
        "recording_bytes_per_sim_hour": round(recorded() / sim_hours),
        "companion": {k: st.get(k) for k in ("cycle_us", "cycle_us_per_hour", "time_in_mode_s", "time_in_mode_s_per_hour", "min_separation_seen_m", "commands_sent",
                                             "link_losses", "tracker", "autopilot_clock", "counters",
                                             "mode_changes_dropped")},
        "companion_mode_changes": len(st.get("mode_changes", [])),
        "sim_bridge": sim_lines[-3:],
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=6.0, help="simulated hours")
    ap.add_argument("--speedup", type=float, default=20.0, help="sim_bridge --speedup")
    ap.add_argument("--ships", type=int, default=None, help="traffic ships (default 20 per simulated hour)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="keep the scenario, logs, stats and recording here")
    ap.add_argument("--no-record", action="store_true", help="run the companion without --record")
    a = ap.parse_args(argv)
    if a.hours <= 0 or a.speedup <= 0:
        ap.error("--hours and --speedup must be > 0")
    ships = a.ships or max(2, int(round(20 * a.hours)))
    if a.out is not None:
        res = run_soak(a.hours, a.speedup, ships, a.out, a.seed, record_run=not a.no_record)
    else:
        with tempfile.TemporaryDirectory(prefix="soak_") as tmp:
            res = run_soak(a.hours, a.speedup, ships, Path(tmp), a.seed, record_run=not a.no_record)
    print(json.dumps(res))
    return 0 if res["alive_to_the_end"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
