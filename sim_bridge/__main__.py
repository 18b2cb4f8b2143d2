"""``python -m sim_bridge SCENARIO.toml``: the scenario's world behind ArduRover-like MAVLink endpoints.

Controlled vessel i (scenario order among controlled vessels) is a MAVLink 2 TCP server
at 127.0.0.1:(P + 10 i), system id i + 1, component 1; traffic goes out as NMEA !AIVDM
on TCP 127.0.0.1:(P + 1000) and as AIS_VESSEL on every endpoint. Physics runs at 50 Hz of
simulated time, which advances at ``--speedup`` x the wall clock. ``--truth`` writes one
JSON line per 0.1 s simulated; ``--record FILE.rrd [--recording-id ID]`` records the same 0.1 s
samples (/world, /separations, autopilot texts and truth arrivals as /world/events) with
companion.recorder.LiveRecorder. The run ends at ``--duration`` (simulated) or on
SIGINT/SIGTERM, with the truth file flushed and exit code 0.

``--hold-until-commanded``: the ships stay at their initial states (positions and speeds, traffic
included, no AIS sent) until every controlled vessel is armed and commanded (GUIDED with a target,
or MANUAL with RC overrides); the clock runs meanwhile, so the autopilots boot and the companions
connect. A scenario's t = 0 assumes its vessels under control already: an encounter staged for the
first minute is otherwise met by a hull still drifting while its companion starts (seconds of wall
time on a loaded machine, tens of simulated seconds at a high ``--speedup``). The release time is
printed and written to the truth file as a ``{"released_t_s": T}`` line.

``--ardupilot-json`` hands the whole command line to :func:`sim_bridge.json_backend.main_json`;
``--traffic-only`` to :func:`sim_bridge.traffic_only.main_traffic_only` (the traffic alone, as NMEA
AIS, for an autopilot with its own physics such as SITL's ``--model motorboat``).
"""

from __future__ import annotations

import argparse
import json
import math
import selectors
import signal
import sys
import time
from pathlib import Path

from companion.cli_errors import BAD_INPUT, check_port, check_writable, report_bad_input
from companion.geodesy import DEFAULT_HOME
from companion.link.fence import fence_from_zones
from companion.scenario import Scenario, load_scenario
from companion.vessel import load_vessel
from sim_bridge import ais_nmea
from sim_bridge import autopilot as ap
from sim_bridge.mavlink_endpoint import Endpoint, GeoBatch, ShipView, global_position_int_msg
from sim_bridge.traffic import AisSettings, due_reports, initial_schedule
from sim_bridge.transponder import traffic_mmsis
from sim_bridge.world import WorldState, ground_ships, initial_world, models_for, step_world

PROG = "python -m sim_bridge"
PHYSICS_DT_S = 0.02
TRUTH_EVERY = 5  # physics steps per truth line: 0.1 s simulated
MAX_CATCH_UP_STEPS = 50  # beyond this the simulator falls behind the wall clock instead of bursting
PEER_INTERVAL_S = 0.2  # relayed GLOBAL_POSITION_INT of each other vessel: 5 Hz


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sim_bridge", description=__doc__.splitlines()[0])
    p.add_argument("scenario", help="config/scenarios/*.toml")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall-clock second")
    p.add_argument("--base-port", type=int, default=5760, help="vessel i at P + 10 i, NMEA AIS at P + 1000")
    p.add_argument("--truth", type=Path, help="JSONL file of the true world every 0.1 s simulated")
    p.add_argument("--duration", type=float, help="simulated seconds to run (default: the scenario's duration_s)")
    p.add_argument("--ais-interval-s", type=float, default=2.0, help="AIS report period per traffic vessel")
    p.add_argument("--ais-noise-m", type=float, default=0.0, help="1-sigma AIS position noise per axis")
    p.add_argument("--ais-dropout", type=float, default=0.0, help="probability an AIS report is lost")
    p.add_argument("--seed", type=int, default=0, help="seed of AIS noise and drop-out")
    p.add_argument("--gcs-sysid", type=int, default=255, help="MAV_GCS_SYSID: who may send RC overrides")
    p.add_argument("--record", type=Path, help="rerun recording (.rrd) of the true world every 0.1 s simulated")
    p.add_argument("--recording-id", help="rerun recording id (share it with the companions' recordings)")
    p.add_argument("--viewer", metavar="ADDR",
                   help="with --record, also stream to a running rerun viewer (PORT, HOST:PORT or rerun+http URL)")
    p.add_argument("--arrival-radius-m", type=float, default=0.5,
                   help="a recorded arrival event when a controlled vessel is this close to its target")
    p.add_argument("--ekf-ready-s", type=float, default=3.0, help="simulated time until the EKF uses GPS")
    p.add_argument("--signing-key", type=Path, default=None,
                   help="MAVLink 2 signing key file (as the companion's; chmod 600): sign all, refuse unsigned")
    p.add_argument("--allow-unsigned", action="store_true", help="with a key, accept unsigned frames too (counted)")
    p.add_argument("--hold-until-commanded", action="store_true",
                   help="hold every ship at its initial state until every controlled vessel is armed and commanded")
    a = p.parse_args(argv)
    if a.speedup <= 0 or not 0.0 <= a.ais_dropout <= 1.0 or a.ais_interval_s <= 0 or a.ais_noise_m < 0:
        p.error("--speedup and --ais-interval-s must be > 0, --ais-noise-m >= 0, --ais-dropout in [0, 1]")
    if a.viewer is not None:
        from companion.recorder import viewer_url
        try:
            if a.record is None:
                raise ValueError("--viewer needs --record FILE.rrd")
            viewer_url(a.viewer)
        except ValueError as exc:
            p.error(str(exc))
    return a


class Bridge:
    """The world, one :class:`Endpoint` per controlled vessel, the AIS feeds and the truth file."""

    def __init__(self, scenario: Scenario, args: argparse.Namespace):
        self.scenario = scenario
        self.models = models_for(scenario)
        self.world: WorldState = initial_world(scenario)
        self.home = DEFAULT_HOME
        self.zones, self.aground = scenario.zones, {}
        self.speedup = args.speedup
        self.duration_s = args.duration if args.duration is not None else scenario.duration_s
        self.ais_settings = AisSettings(interval_s=args.ais_interval_s, noise_m=args.ais_noise_m,
                                        dropout=args.ais_dropout, seed=args.seed)
        self.mmsis = traffic_mmsis(scenario)
        self.schedule = initial_schedule(scenario)
        self.sel = selectors.DefaultSelector()
        self.endpoints: list[Endpoint] = []
        for i, v in enumerate(scenario.controlled):
            params = ap.AutopilotParams(sysid=i + 1, gcs_sysid=args.gcs_sysid, vessel=load_vessel(v.model),
                                        target_ned_m=tuple(v.target_m), home=self.home,
                                        ekf_ready_s=args.ekf_ready_s)
            ep = Endpoint(v.name, params, "127.0.0.1", args.base_port + 10 * i,
                          fence=fence_from_zones(scenario.zones, self.home),   # the zones as its fence
                          signing_key=getattr(args, "signing_key_bytes", None), allow_unsigned=args.allow_unsigned)
            ep.on_client_change = self._client_change(ep)
            self.sel.register(ep.listen, selectors.EVENT_READ, (ep, None))
            self.endpoints.append(ep)
        self.nmea = ais_nmea.AisTcpServer("127.0.0.1", args.base_port + 1000)
        self.nmea_home = self.home
        self._nmea_next_t = 0.0
        self._nmea_count = 0
        self._next_peer_t = 0.0
        self.truth = open(args.truth, "w", buffering=1 << 16) if args.truth else None
        self.recorder = None
        if args.record:
            from companion.recorder import LiveRecorder  # rerun only when recording
            ctrl = [v.name for v in scenario.controlled]
            self.recorder = LiveRecorder(args.record, app_id="usv_companion", recording_id=args.recording_id,
                                         vessel_name=None, controlled=ctrl, fleet=ctrl, viewer=args.viewer)
        self.arrival_radius_m = args.arrival_radius_m
        self._arrived: set[str] = set()
        self.stop = False
        self.steps = 0
        self.released_t_s: float | None = None if args.hold_until_commanded else 0.0

    def _client_change(self, ep: Endpoint):
        def cb(c, added: bool) -> None:
            if added:
                self.sel.register(c.sock, selectors.EVENT_READ, (ep, c))
            else:
                try:
                    self.sel.unregister(c.sock)
                except (KeyError, ValueError):
                    pass
        return cb

    # ------------------------------------------------------------ truth
    def write_header(self) -> None:
        if self.truth is None:
            return
        vessels = {}
        ctrl = [v.name for v in self.scenario.controlled]
        for v in self.scenario.vessel:
            info = {"disc_radius_m": v.disc_radius_m, "hull_radius_m": v.hull_radius_m, "controlled": v.controlled,
                    "target": list(v.target_m) if v.target_m is not None else None}
            if v.controlled:
                info.update(sysid=ctrl.index(v.name) + 1, port_offset=10 * ctrl.index(v.name))
            else:
                info["mmsi"] = self.mmsis[v.name]
            vessels[v.name] = info
        home = {"lat_deg": self.home.lat_deg, "lon_deg": self.home.lon_deg, "alt_m": self.home.alt_m}
        self.truth.write(json.dumps({"scenario": self.scenario.name, "vessels": vessels, "home": home}) + "\n")

    def write_truth(self) -> None:
        """One truth sample to the JSONL file and the recording: the same rounded numbers in both, so a
        review of the recording and a summary of the file agree to the last bit."""
        t_s = round(self.world.t_s, 6)
        etas = {s.name: [round(float(x), 6) for x in s.eta] for s in self.world.ships}
        if self.truth is not None:
            ships = {s.name: {"eta": etas[s.name], "nu": [round(float(x), 6) for x in s.nu],
                              "vel_ned": [round(float(x), 6) for x in s.vel_ned_mps]} for s in self.world.ships}
            self.truth.write(json.dumps({"t_s": t_s, "ships": ships}) + "\n")
        if self.recorder is not None:
            self.recorder.log_world(t_s, [(s.name, etas[s.name], s.disc_radius_m, s.hull_radius_m)
                                          for s in self.world.ships])
            for v in self.scenario.controlled:
                e = etas[v.name]
                if v.name not in self._arrived and v.target_m is not None and \
                        math.hypot(e[0] - v.target_m[0], e[1] - v.target_m[1]) < self.arrival_radius_m:
                    self._arrived.add(v.name)
                    self.recorder.log_event(t_s, "INFO", f"{v.name} within {self.arrival_radius_m:g} m of its "
                                            "target (truth)", kind="arrival")

    # ------------------------------------------------------------ simulation
    def physics_step(self) -> None:
        t = self.world.t_s
        taus, outputs = {}, []
        for ep in self.endpoints:
            s = self.world.ship(ep.name)
            ep.state, out = ap.step(ep.params, ep.state, s.eta, s.nu, t, PHYSICS_DT_S)
            taus[ep.name] = out.tau_body
            outputs.append(out)
        if self.released_t_s is None and all(ap.commanded(ep.state) for ep in self.endpoints):
            self.released_t_s = t
            print(f"sim_bridge: every vessel armed and commanded at t = {t:.2f} s: the ships move", flush=True)
            if self.truth is not None:
                self.truth.write(json.dumps({"released_t_s": round(t, 6)}) + "\n")
        if self.released_t_s is None:   # --hold-until-commanded: the clock runs, the ships wait
            self.world = WorldState(t + PHYSICS_DT_S, self.world.ships)
        else:
            self.world = step_world(self.models, self.world, taus, PHYSICS_DT_S)
            self.world, self.aground = ground_ships(self.world, self.zones, self.aground)   # a hull on land stops
        self.steps += 1
        if (self.truth is not None or self.recorder is not None) and self.steps % TRUTH_EVERY == 0:
            self.write_truth()
        if self.recorder is not None:
            for ep, out in zip(self.endpoints, outputs):
                for severity, text in out.texts:
                    level = "ERROR" if severity <= 3 else "WARN" if severity == 4 else "INFO"
                    self.recorder.log_event(t, level, f"{ep.name}: {text}", kind="autopilot")
        self._telemetry(outputs)

    def _telemetry(self, outputs: list[ap.StepOutput]) -> None:
        w, t = self.world, self.world.t_s
        ships = [w.ship(ep.name) for ep in self.endpoints]
        geo = GeoBatch([s.eta[0] for s in ships], [s.eta[1] for s in ships], self.home)
        views = [ShipView(t, s.eta, s.nu, s.vel_ned_mps, geo, i) for i, s in enumerate(ships)]
        peers_due = len(self.endpoints) > 1 and t + 1e-9 >= self._next_peer_t
        if peers_due:
            self._next_peer_t = max(self._next_peer_t + PEER_INTERVAL_S, t)
            gpis = [(ep.sysid, global_position_int_msg(v, ep.params.home.alt_m)) for ep, v in zip(self.endpoints, views)]
        reports = []
        if self.released_t_s is not None:   # held ships send no AIS (a moving report of a ship standing still)
            self.schedule, reports = due_reports(self.ais_settings, self.schedule, w, self.mmsis, self.home)
        for i, ep in enumerate(self.endpoints):
            peers = [g for j, g in enumerate(gpis) if j != i] if peers_due else []
            ep.tick(views[i], peers, reports, outputs[i].texts, outputs[i].mode_changed)
        if self.mmsis and self.released_t_s is not None and t + 1e-9 >= self._nmea_next_t:
            static = self._nmea_count % 15 == 0
            self.nmea.broadcast(ais_nmea.world_reports(w, self.mmsis, self.nmea_home, static=static))
            self.nmea.set_snapshot(ais_nmea.world_reports(w, self.mmsis, self.nmea_home, static=True))
            self._nmea_count += 1
            self._nmea_next_t += self.ais_settings.interval_s

    def _io(self, timeout_s: float) -> None:
        for key, _ in self.sel.select(timeout_s):
            ep, client = key.data
            if client is None:
                ep.accept()
            else:
                ep.on_readable(client, self.world.t_s)
        for ep in self.endpoints:
            for c in list(ep.clients):
                c.flush()
                if c.closed:
                    ep.drop(c)

    def run(self) -> None:
        self.write_header()
        wall0 = time.monotonic()
        sim0 = 0.0
        while not self.stop and self.world.t_s + 1e-9 < self.duration_s:
            target = sim0 + (time.monotonic() - wall0) * self.speedup
            n = 0
            while self.world.t_s + PHYSICS_DT_S <= target + 1e-9 and self.world.t_s + 1e-9 < self.duration_s:
                self.physics_step()
                n += 1
                if n >= MAX_CATCH_UP_STEPS:  # too slow for this speed-up: let simulated time lag, never burst
                    wall0, sim0 = time.monotonic(), self.world.t_s
                    break
            wait = (self.world.t_s + PHYSICS_DT_S - (sim0 + (time.monotonic() - wall0) * self.speedup)) / self.speedup
            self._io(max(0.0, wait))

    def close(self) -> None:
        if self.truth is not None:
            self.truth.flush()
            self.truth.close()
        if self.recorder is not None:
            self.recorder.close()  # after the loop: every sample in the truth file is in the recording too
        for ep in self.endpoints:
            ep.close()
        self.nmea.close()
        self.sel.close()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--ardupilot-json" in argv:
        from sim_bridge.json_backend import main_json
        return main_json(argv)
    if "--traffic-only" in argv:
        from sim_bridge.traffic_only import main_traffic_only
        return main_traffic_only(argv)
    args = parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        check_port(args.base_port, "--base-port")
        check_writable(args.truth, "--truth")
        check_writable(args.record, "--record")
        if args.signing_key is not None:
            from companion.link.signing import load_key
            args.signing_key_bytes = load_key(args.signing_key)
    except (*BAD_INPUT, ValueError) as exc:   # ValueError: KeyFileError (unreadable, empty, readable by others)
        return report_bad_input(PROG, exc)
    try:
        bridge = Bridge(scenario, args)
    except BAD_INPUT as exc:
        return report_bad_input(PROG, exc, doing=f"listening on the ports of --base-port {args.base_port}")

    def on_signal(*_):
        bridge.stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    ports = ", ".join(f"{ep.name} sysid {ep.sysid} tcp:127.0.0.1:{ep.port}" for ep in bridge.endpoints)
    print(f"sim_bridge: {scenario.name} at x{args.speedup:g}: {ports}; AIS NMEA tcp:127.0.0.1:{bridge.nmea.address[1]}",
          flush=True)
    cpu0 = time.process_time()
    try:
        bridge.run()
    finally:
        bridge.close()
    cpu = time.process_time() - cpu0
    t = bridge.world.t_s
    for ep in bridge.endpoints:
        if ep.signing_key is not None:
            sg = ep.signing
            print(f"sim_bridge: {ep.name}: signing: {sg.good} good, {sg.bad_signature} bad signature, "
                  f"{sg.replayed} replayed, {sg.unsigned} unsigned refused, {sg.unsigned_accepted} unsigned accepted",
                  flush=True)
        if ep.errors:
            failed = ", ".join(f"{k} x{n}" for k, n in sorted(ep.errors.items()))
            print(f"sim_bridge: {ep.name}: messages that failed in handling: {failed}", flush=True)
    print(f"sim_bridge: stopped at t = {t:.2f} s simulated; CPU {cpu:.2f} s "
          f"({1000.0 * cpu / max(t, 1e-9):.1f} ms per simulated s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
