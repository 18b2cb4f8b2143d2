"""A scenario on ArduRover SITL's own boat physics (``--model motorboat``) with virtual traffic.

    python -m tools.sitl config/scenarios/traffic/motorboat_crossing.toml --out DIR --ardupilot --model motorboat

The scenario's one controlled vessel is ArduRover's simulated motorboat (its physics, not ours); every
other vessel is traffic, served by ``sim_bridge --traffic-only`` as NMEA AIS into SERIAL5 on the
autopilot's clock (read on SERIAL2), starting when the boat enters AUTO. The companion runs on SERIAL1 with
config/companion_motorboat.toml; this tool is the GCS on SERIAL0 (mission, arm, AUTO), and asks only for
what it records: SIMSTATE (the simulator's true position and yaw), GLOBAL_POSITION_INT (the autopilot's
clock) and EKF_STATUS_REPORT, never AIS_VESSEL (config/ardupilot/boat.parm: AP_AIS sends each update on
one channel only). summary.json is tools.summary's, from that truth: own boat from SIMSTATE, traffic from
sim_bridge's traffic truth, both on the autopilot's clock and shifted to the scenario's t = 0.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from companion.config import CONFIG_DIR, REPO_ROOT
from companion.geodesy import DEFAULT_HOME, Home, geodetic_to_ned
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import ardupilot as ap

MOTORBOAT_PARMS = (ap.PARM_DIR / "boat.parm", ap.PARM_DIR / "motorboat.parm")
MOTORBOAT_CONFIG = CONFIG_DIR / "companion_motorboat.toml"
SIMSTATE, GLOBAL_POSITION_INT = 164, 33
ROW_DT_S = 0.1
SETTLE_AFTER_ARRIVAL_S = 2.0


class TruthGcs(ap.Gcs):
    """The GCS, also recording SITL's true own state: (boot s, north m, east m, yaw rad) per SIMSTATE."""

    def __init__(self, port: int, target_system: int, home: Home):
        super().__init__(port, target_system)
        self.home = home
        self.boot_s = 0.0
        self.own: list[tuple[float, float, float, float]] = []

    def _on(self, msg) -> None:
        t = msg.get_type()
        if t == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == self.ts:
            self.boot_s = msg.time_boot_ms * 1e-3
        elif t == "SIMSTATE" and msg.get_srcSystem() == self.ts and (msg.lat or msg.lng):
            n, e = geodetic_to_ned(msg.lat * 1e-7, msg.lng * 1e-7, self.home)
            if not self.own or self.boot_s > self.own[-1][0]:
                self.own.append((self.boot_s, float(n), float(e), float(msg.yaw)))
        else:
            super()._on(msg)

    def request(self, msg_id: int, rate_hz: float) -> None:
        self.m.mav.command_long_send(self.ts, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     msg_id, 1e6 / rate_hz, 0, 0, 0, 0, 0)


def read_traffic_truth(path: Path) -> tuple[dict | None, list[dict]]:
    if not path.exists():
        return None, []
    lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    head = lines[0] if lines and "clock_s" not in lines[0] else None
    return head, [r for r in lines if "clock_s" in r]


def _interp(ts: list[float], vals: np.ndarray, t: float) -> np.ndarray:
    """Linear interpolation of rows ``vals`` (K, d) at time ``t`` (clamped to the ends)."""
    k = min(max(bisect.bisect_right(ts, t) - 1, 0), len(ts) - 2)
    t0, t1 = ts[k], ts[k + 1]
    a = min(max((t - t0) / (t1 - t0), 0.0), 1.0) if t1 > t0 else 0.0
    return vals[k] + a * (vals[k + 1] - vals[k])


def truth_rows(scenario, own_name: str, own: list[tuple[float, float, float, float]], traffic: list[dict],
               duration_s: float) -> list[dict]:
    """Rows in tools.sitl's truth layout (t_s, ships: {name: {eta, vel_ned}}) every ROW_DT_S of scenario time,
    from the own samples (boot s, n, e, yaw) and the traffic rounds (clock_s = boot s, t_s, ships: {name: eta})."""
    if len(own) < 2 or len(traffic) < 2:
        return []
    t0_clock = traffic[0]["clock_s"] - traffic[0]["t_s"]            # boot time of the scenario's t = 0
    own_t = [o[0] - t0_clock for o in own]
    own_v = np.array([[o[1], o[2], math.cos(o[3]), math.sin(o[3])] for o in own])
    tr_t = [r["t_s"] for r in traffic]
    others = [v.name for v in scenario.vessel if v.name != own_name]
    tr_v = {n: np.array([r["ships"][n] for r in traffic], float) for n in others}
    rows = []
    t_end = min(own_t[-1], duration_s)
    for k in range(int(max(0.0, t_end) / ROW_DT_S) + 1):
        t = k * ROW_DT_S
        if t < own_t[0]:
            continue
        ships = {}
        a, b = _interp(own_t, own_v, t), _interp(own_t, own_v, t + ROW_DT_S)
        ships[own_name] = {"eta": [float(a[0]), float(a[1]), math.atan2(a[3], a[2])],
                           "vel_ned": [float((b[0] - a[0]) / ROW_DT_S), float((b[1] - a[1]) / ROW_DT_S)]}
        for n in others:
            p, q = _interp(tr_t, tr_v[n], t), _interp(tr_t, tr_v[n], t + ROW_DT_S)
            ships[n] = {"eta": [float(x) for x in p[:3]],
                        "vel_ned": [float((q[0] - p[0]) / ROW_DT_S), float((q[1] - p[1]) / ROW_DT_S)]}
        rows.append({"t_s": round(t, 3), "ships": ships})
    return rows


def run_motorboat(scenario_path: Path, out_dir: Path, *, binary: Path, speedup: float = 8.0,
                  config: Path | None = None, instance: int = 0, duration_s: float | None = None,
                  quiet: bool = False, companion: bool = True) -> dict:
    """One run; writes and returns summary.json's object (the schema of every driver, plus ``sitl.ardupilot``)."""
    from tools.sitl import (ais_port_for, free_legs, port_free, read_stats, run_result, spawn, stop_all,
                            stops_held, summarize_sitl, wait_listening)

    scenario = load_scenario(scenario_path)
    config = config or MOTORBOAT_CONFIG
    settings = load_settings(config)
    ctrl = list(scenario.controlled)
    if len(ctrl) != 1:
        raise ValueError(f"{scenario_path}: --model motorboat sails one controlled vessel (ArduRover's own "
                         f"boat), the scenario has {len(ctrl)}")
    own = ctrl[0]
    duration = duration_s or scenario.duration_s
    home = DEFAULT_HOME
    pt = ap.InstancePorts(instance)
    serial2 = pt.serial1 + 1
    if not all(port_free(p) for p in (pt.serial0, pt.serial1, serial2)):
        raise RuntimeError(f"ArduRover instance -I {instance}: port {pt.serial0}/{pt.serial1}/{serial2} is taken")
    ais_port = ais_port_for(instance, 1)
    out_dir.mkdir(parents=True, exist_ok=True)
    traffic_truth = out_dir / "traffic_truth.jsonl"
    stats_path = out_dir / f"{own.name}.stats.json"
    for p in (traffic_truth, stats_path):
        p.unlink(missing_ok=True)
    wall_limit = 120.0 + duration / speedup * 3.0 + 30.0
    t0 = time.monotonic()
    procs, gcs, failed = [], None, None
    tmp = tempfile.mkdtemp(prefix=f"usv-colav-motorboat-I{instance}-")
    modes: list[tuple[float, str]] = []
    names = {n: k for k, n in ap.ROVER_MODES.items()}
    t_auto = None
    try:
        spawn([sys.executable, "-m", "sim_bridge", str(scenario_path), "--traffic-only",
               f"--home={home.lat_deg},{home.lon_deg}", "--ais-port", str(ais_port),
               "--clock-from", f"tcp:127.0.0.1:{serial2}", "--start", "auto",
               "--truth", str(traffic_truth)], out_dir / "sim_bridge.log", into=procs)
        wait_listening(ais_port, 30.0, procs[0])          # SITL's tcpclient connects once, at boot
        cmd = [str(binary), "--model", "motorboat", "--speedup", f"{speedup:g}", "-I", str(instance),
               f"--home={home.lat_deg:.8f},{home.lon_deg:.8f},{home.alt_m:g},{math.degrees(own.heading_rad) % 360:g}",
               "-w", "--sysid", "1", "--defaults", ",".join(str(p) for p in MOTORBOAT_PARMS),
               f"--serial5=tcpclient:127.0.0.1:{ais_port}"]
        spawn(cmd, out_dir / f"ardurover-{own.name}.log", cwd=Path(tmp), into=procs)
        gcs = TruthGcs(pt.serial0, 1, home)
        if companion:
            spawn([sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{pt.serial1}",
                   "--target-system", "1", "--output", "guided", "--name", own.name,
                   "--stats", str(stats_path), "--disc-radius-m", f"{own.disc_radius_m:g}",
                   "--hull-radius-m", f"{own.hull_radius_m:g}", "--config", str(config),
                   "--duration", f"{wall_limit + 10:g}"], out_dir / f"{own.name}.log", into=procs)
        gcs.wait("heartbeat", lambda: gcs.mode is not None, 60.0)
        gcs.request_ekf_status()
        gcs.request(GLOBAL_POSITION_INT, 10.0)
        gcs.request(SIMSTATE, 10.0)
        gcs.upload_mission([ap.mission_latlon(own.target_m, home)])
        gcs.wait("EKF ready", lambda: (gcs.ekf_flags & ap.EKF_READY) == ap.EKF_READY
                 and not gcs.ekf_flags & ap.EKF_CONST_POS, 120.0)
        if companion:   # the traffic starts at AUTO: a companion still starting (tens of s loaded) would miss it
            gcs.wait("companion HEARTBEAT", lambda: gcs.companion_seen, 120.0)
        gcs.arm()
        gcs.wait("armed", lambda: gcs.armed, 30.0)
        gcs.set_mode("AUTO")
        gcs.wait("AUTO", lambda: gcs.mode == ap.ROVER_MODES["AUTO"], 30.0)
        t_auto = gcs.boot_s
        arrived_at = None
        while True:
            gcs.poll(0.05)
            t_rel = gcs.boot_s - t_auto
            m = names.get(gcs.mode, str(gcs.mode))
            if not modes or modes[-1][1] != m:
                modes.append((gcs.boot_s, m))
            if gcs.own and arrived_at is None and math.hypot(gcs.own[-1][1] - own.target_m[0], gcs.own[-1][2]
                                                              - own.target_m[1]) < settings.guidance.arrival_radius_m:
                arrived_at = t_rel
            if arrived_at is not None and t_rel - arrived_at >= SETTLE_AFTER_ARRIVAL_S:
                break
            if t_rel >= duration:
                break
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                who = {0: "sim_bridge", 1: "ArduRover"}.get(procs.index(dead[0]), "companion")
                failed = f"{who} exited with {dead[0].returncode} (see {out_dir}/*.log)"
                break
            if time.monotonic() - t0 > wall_limit:
                failed = f"wall-clock limit {wall_limit:.0f} s reached at {t_rel:.1f} s after AUTO"
                break
    except RuntimeError as exc:
        failed = str(exc)
    finally:
        with stops_held():
            if gcs is not None:
                gcs.close()
            stop_all(list(reversed(procs)))
            shutil.rmtree(tmp, ignore_errors=True)
    wall = time.monotonic() - t0
    _, traffic = read_traffic_truth(traffic_truth)
    rows = truth_rows(scenario, own.name, gcs.own if gcs else [], traffic, duration)
    (out_dir / "truth.jsonl").write_text("".join(json.dumps(r) + "\n" for r in [
        {"scenario": scenario.name, "vessels": {v.name: {"disc_radius_m": v.disc_radius_m,
                                                         "hull_radius_m": v.hull_radius_m,
                                                         "controlled": v.controlled} for v in scenario.vessel},
         "home": {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m},
         "own_truth": "SITL SIMSTATE", "traffic_truth": traffic_truth.name}, *rows]))
    t0_clock = traffic[0]["clock_s"] - traffic[0]["t_s"] if traffic else (t_auto or 0.0)
    stats = {own.name: read_stats(stats_path)}
    st = stats[own.name]
    if st and st.get("mode_changes"):   # the companion's clock is the autopilot's: shift to the scenario's t = 0
        st["mode_changes"] = [(t - t0_clock, mo, txt) for t, mo, txt in st["mode_changes"]]
    if not rows:
        failed = failed or "no truth recorded (no SIMSTATE or no traffic report)"
    summary = summarize_sitl(scenario, settings, rows, stats, wall, speedup=speedup, output="guided") if rows else {
        "sitl": {"speedup": speedup, "output": "guided"}}
    modes_rel = [(round(t - t0_clock, 2), mo) for t, mo in modes]
    takeovers = sum(1 for a, b in itertools.pairwise(modes_rel) if a[1] == "AUTO" and b[1] == "GUIDED")
    handbacks = sum(1 for a, b in itertools.pairwise(modes_rel) if a[1] == "GUIDED" and b[1] == "AUTO")
    summary["sitl"]["ardupilot"] = {
        "binary": str(binary), "instances": [instance], "model": "motorboat (ArduPilot SITL physics)",
        "parm_files": [str(p.relative_to(REPO_ROOT)) for p in MOTORBOAT_PARMS], "modes": {own.name: modes_rel},
        "takeovers": {own.name: takeovers}, "handbacks": {own.name: handbacks},
        "free_legs": {own.name: free_legs(run_result(scenario, settings, rows), own.name, own.target_m, modes_rel)}
        if rows else {}, "texts": {own.name: gcs.texts[-20:] if gcs else []},
    }
    if failed:
        summary["sitl"]["failure"] = failed
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not quiet:
        print(f"motorboat: min disc separation {summary.get('min_separation_m', float('nan')):.2f} m, "
              f"takeovers {takeovers}, hand-backs {handbacks}, wall {wall:.0f} s" + (f"; FAILED: {failed}" if failed
                                                                                    else ""))
    return summary


if __name__ == "__main__":   # python -m tools.ardupilot_motorboat SCENARIO OUT (tools.sitl --model motorboat is the CLI)
    b = ap.find_binary()
    if b is None:
        sys.exit(ap.no_binary_message())
    s = run_motorboat(Path(sys.argv[1]), Path(sys.argv[2]), binary=b, instance=int(os.environ.get("SITL_I", "0")))
    sys.exit(0 if "failure" not in s["sitl"] else 1)
