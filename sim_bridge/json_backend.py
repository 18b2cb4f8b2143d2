"""sim_bridge as ArduPilot SITL's ``--model JSON`` physics backend (lock-step over UDP).

One controlled vessel of the scenario is sailed by real ArduRover firmware: each servo
packet steps the shared world (:func:`sim_bridge.world.step_world`) by 1/frame_rate with
the tau its PWM gives (:mod:`sim_bridge.servo_mapping`), and is answered, to the address
it came from, with one JSON state line (:mod:`sim_bridge.ardupilot_json`). The rest of
the scenario keeps moving in the same world and is published as NMEA AIS over TCP
(:mod:`sim_bridge.ais_nmea`). Other controlled vessels have no autopilot here and sail
as traffic at their initial velocity.

What real SITL does, and the answer:
* frame_count + 1: step and reply (the normal case);
* the same frame_count again (SITL resends after 1 s without a reply): the same reply, no step;
* frame_count going back because SITL restarted: the world restarts from the scenario's start.
  A restarted SITL counts from 0 again, after a silence (a new process), maybe from a new port. So
  only a count at most ``RESTART_MAX_FRAME`` after at least ``RESTART_SILENCE_S`` without a packet
  is a restart; any other datagram whose count goes back is stale (counted, no reply, no step):
  one forged datagram must not throw the world back to its start;
* frame_count jumping forward: one step, counted as a gap; but further ahead than ``RESTART_MAX_FRAME``
  only after ``RESTART_SILENCE_S`` without a packet (in lock-step SITL never skips more than a lost
  frame or two while it runs): else it is stale, as above, or one forged datagram would make every
  later real frame look old;
* a datagram from another address than the one being answered: counted (``strangers``), ignored,
  unless it is a restart as above (then that address is answered from then on);
* no packets: the world stays paused (receive timeout loop);
* wrong size or magic: counted and ignored, no reply.

The world only advances on packets, so ArduPilot's own ``--speedup`` sets the pace.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from companion.cli_errors import BAD_INPUT, BadInput, check_port, report_bad_input
from companion.geodesy import DEFAULT_HOME, Home
from companion.scenario import Scenario, load_scenario
from companion.vessel import VesselConfig, VesselModel, load_vessel, state_derivative
from sim_bridge import ais_nmea
from sim_bridge.ardupilot_json import (
    MalformedPacket,
    ServoPacket,
    fdm_fields,
    parse_servo_packet,
    reply_datagram,
)
from sim_bridge.servo_mapping import (
    RudderThrottle,
    channel_table_tau,
    rudder_throttle_tau,
)
from sim_bridge.transponder import traffic_mmsis
from sim_bridge.world import WorldState, ground_ships, initial_world, step_world

log = logging.getLogger("sim_bridge.json")

RESTART_MAX_FRAME = 100     # a restarted SITL's first frames (lock-step: it waits for each reply)
RESTART_SILENCE_S = 0.5     # wall time without a packet before a count back to near 0 is a restart
BOW_SHARE = 1.0    # rudder-bow-throttle: the bow tunnel's share at full rudder (2 N m on Cybership II)
OUTPUT_LAYOUTS = ("rudder-throttle", "rudder-bow-throttle", "channel-table")


@dataclass(frozen=True, eq=False)
class JsonSim:
    """What stays fixed over a run: the vessel ArduPilot sails, its model, the PWM->tau map and the start."""

    vessel_name: str
    model: VesselModel
    tau_of_pwm: Callable[[Sequence[int]], np.ndarray]
    start: WorldState

    @property
    def models(self) -> Mapping[str, VesselModel]:
        return {self.vessel_name: self.model}


@dataclass(frozen=True, slots=True)
class Counters:
    packets: int = 0
    steps: int = 0
    resends: int = 0
    resets: int = 0
    gaps: int = 0
    malformed: int = 0
    stale: int = 0
    strangers: int = 0


@dataclass(frozen=True, slots=True, eq=False)
class Lockstep:
    """Backend memory between packets: the world, the last frame answered and its reply, whom it
    answers (``peer``) and when (wall s) its last packet came."""

    world: WorldState
    last_frame: int | None = None
    last_reply: bytes = b""
    tau_body: np.ndarray | None = None
    counters: Counters = Counters()
    peer: object = None
    last_rx_s: float = -math.inf


def make_sim(scenario: Scenario, vessel_name: str | None = None, outputs: str = "rudder-throttle") -> JsonSim:
    """Build the fixed part of a run; ``vessel_name`` defaults to the first controlled vessel."""
    names = [v.name for v in scenario.controlled]
    name = vessel_name or names[0]
    if name not in names:
        raise ValueError(f"--vessel {name!r} is not a controlled vessel of {scenario.name!r} (controlled: {names})")
    cfg: VesselConfig = load_vessel(next(v for v in scenario.controlled if v.name == name).model)
    if outputs in ("rudder-throttle", "rudder-bow-throttle"):
        layout = RudderThrottle(steer_tunnels=BOW_SHARE if outputs == "rudder-bow-throttle" else 0.0)
        tau_of_pwm = lambda pwm: rudder_throttle_tau(cfg, pwm, layout)
    elif outputs == "channel-table":
        if not cfg.pwm:
            raise ValueError(f"vessel model {cfg.name!r} has no [[pwm]] channel table")
        tau_of_pwm = lambda pwm: channel_table_tau(cfg, pwm)
    else:
        raise ValueError(f"outputs must be one of {OUTPUT_LAYOUTS}, got {outputs!r}")
    w = initial_world(scenario)
    start = replace(w, ships=tuple(s if s.name == name else replace(s, controlled=False) for s in w.ships))
    return JsonSim(name, VesselModel.from_config(cfg), tau_of_pwm, start)


def on_datagram(sim: JsonSim, st: Lockstep, data: bytes, addr: object,
                now_s: float) -> tuple[Lockstep, bytes | None]:
    """Answer one datagram from ``addr`` at wall time ``now_s``: the new backend state and the reply
    (None: malformed, stale or a stranger's; see the module docstring)."""
    c = st.counters
    try:
        pkt = parse_servo_packet(data)
    except MalformedPacket:
        return replace(st, counters=replace(c, malformed=c.malformed + 1)), None
    c = replace(c, packets=c.packets + 1)
    world = st.world
    if st.last_frame is not None:
        restart = (pkt.frame_count < st.last_frame and pkt.frame_count <= RESTART_MAX_FRAME
                   and now_s - st.last_rx_s >= RESTART_SILENCE_S)
        if addr != st.peer and not restart:
            return replace(st, counters=replace(c, strangers=c.strangers + 1)), None
        if pkt.frame_count == st.last_frame:
            return replace(st, counters=replace(c, resends=c.resends + 1), last_rx_s=now_s), st.last_reply
        if restart:
            world, c = sim.start, replace(c, resets=c.resets + 1)
        elif pkt.frame_count < st.last_frame or (pkt.frame_count > st.last_frame + RESTART_MAX_FRAME
                                                  and now_s - st.last_rx_s < RESTART_SILENCE_S):
            return replace(st, counters=replace(c, stale=c.stale + 1)), None
        elif pkt.frame_count > st.last_frame + 1:
            c = replace(c, gaps=c.gaps + 1)
    world, tau, reply = _step(sim, world, pkt)
    return Lockstep(world, pkt.frame_count, reply, tau, replace(c, steps=c.steps + 1), addr, now_s), reply


def state_reply(sim: JsonSim, world: WorldState, tau_body: np.ndarray) -> bytes:
    """The JSON line for the ArduPilot vessel in ``world``, its accelerometer under ``tau_body``."""
    ship = world.ship(sim.vessel_name)
    _, nu_dot = state_derivative(sim.model, ship.eta, ship.nu, tau_body)
    return reply_datagram(fdm_fields(world.t_s, ship.eta, ship.nu, nu_dot))


def _step(sim: JsonSim, world: WorldState, pkt: ServoPacket) -> tuple[WorldState, np.ndarray, bytes]:
    tau = np.asarray(sim.tau_of_pwm(pkt.pwm_us), dtype=float)
    world = step_world(sim.models, world, {sim.vessel_name: tau}, pkt.dt_s)
    return world, tau, state_reply(sim, world, tau)


class AisPublisher:
    """Publishes the traffic of the world every ``period_s`` of sim time; static data (type 5: the dimensions) with
    each of the first ``static_first`` reports, then every ``static_every``-th time.

    ArduRover does not get the type 5 of the connect snapshot or of the first report (its AIS serial port is open
    before AP_AIS reads it): with static data every 15th report only, every companion drew each contact with its
    default 10 m hull for the first 30 s, and in paper Case 1 both boats were taken over at 2.3 s by a static vessel
    11.6 m away ("colregs at 3.0 m") and sailed half a minute of phantom avoidance."""

    def __init__(self, server: ais_nmea.AisTcpServer, mmsis: dict[str, int], home: Home,
                 period_s: float = 2.0, static_every: int = 15, static_first: int = 5):
        self.server, self.mmsis, self.home = server, mmsis, home
        self.period_s, self.static_every, self.static_first = period_s, static_every, static_first
        self._next_t = -math.inf
        self._count = 0

    def update(self, world: WorldState) -> None:
        if world.t_s + 1e-9 < self._next_t - self.period_s:  # world restarted
            self._next_t, self._count = -math.inf, 0
        if world.t_s + 1e-9 < self._next_t:
            return
        static = self._count < self.static_first or self._count % self.static_every == 0
        self.server.broadcast(ais_nmea.world_reports(world, self.mmsis, self.home, static=static))
        self.server.set_snapshot(ais_nmea.world_reports(world, self.mmsis, self.home, static=True))
        self._count += 1
        self._next_t = world.t_s + self.period_s


class JsonBackend:
    """The UDP lock-step loop around :func:`on_datagram`; ``state`` is readable from other threads."""

    def __init__(self, sim: JsonSim, sock: socket.socket, ais: AisPublisher | None = None):
        self.sim, self.sock, self.ais = sim, sock, ais
        self.state = Lockstep(sim.start)
        self.stop = threading.Event()
        if ais is not None:
            ais.update(sim.start)

    def serve(self, recv_timeout_s: float = 0.5) -> None:
        """Answer packets until :attr:`stop` is set; without packets the world stays paused."""
        self.sock.settimeout(recv_timeout_s)
        idle_since = time.monotonic()
        warned = False
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                if not warned and time.monotonic() - idle_since > 5.0:
                    log.info("no servo packets for 5 s; world paused at t = %.3f s", self.state.world.t_s)
                    warned = True
                continue
            except OSError:
                if self.stop.is_set():
                    return
                raise
            idle_since, warned = time.monotonic(), False
            before = self.state.counters
            self.state, reply = on_datagram(self.sim, self.state, data, addr, time.monotonic())
            if reply is None:
                log.debug("ignored %d-byte datagram from %s (malformed, stale or not from SITL)", len(data), addr)
                continue
            self.sock.sendto(reply, addr)
            if self.state.counters.resets != before.resets:
                log.info("frame counter went back to %d: world restarted", self.state.last_frame)
            if self.ais is not None and self.state.counters.steps != before.steps:
                self.ais.update(self.state.world)


def main_json(argv: list[str]) -> int:
    """``python -m sim_bridge SCENARIO.toml --ardupilot-json [options]``; returns the exit code."""
    if "--all-vessels" in argv:
        return main_world(argv)
    p = argparse.ArgumentParser(prog="python -m sim_bridge", description="ArduPilot SITL JSON physics backend")
    p.add_argument("scenario", help="config/scenarios/*.toml")
    p.add_argument("--ardupilot-json", action="store_true", help="this mode (accepted for the shared CLI)")
    p.add_argument("--vessel", help="controlled vessel sailed by ArduPilot (default: the first)")
    p.add_argument("--bind", default="127.0.0.1", help="UDP address to listen on")
    p.add_argument("--port", type=int, default=9002, help="UDP port (ArduPilot: 9002 + 10 x instance; 0 = any)")
    p.add_argument("--ais-port", type=int, help="serve traffic as NMEA AIS on this TCP port (0 = any)")
    p.add_argument("--ais-bind", default="127.0.0.1")
    p.add_argument("--ais-period", type=float, default=2.0, help="AIS report period in sim seconds")
    p.add_argument("--outputs", choices=OUTPUT_LAYOUTS, default="rudder-throttle",
                   help="servo layout: stock SERVO1 steering / SERVO3 throttle, or RCIN passthrough via [[pwm]]")
    p.add_argument("--home", default=",".join(str(x) for x in DEFAULT_HOME),
                   help="LAT,LON,ALT of the NED origin; give ArduPilot the same --home")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="accepted for the shared CLI; in lock-step ArduPilot's own --speedup sets the pace")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    prog = "python -m sim_bridge --ardupilot-json"
    try:
        scenario = load_scenario(args.scenario)
        try:
            lat, lon, alt = (float(x) for x in args.home.split(","))
        except ValueError:
            raise BadInput(f"--home {args.home!r}: expected LAT,LON,ALT in degrees and m") from None
        sim = make_sim(scenario, args.vessel, args.outputs)
        check_port(args.port, "--port")
        if args.ais_port is not None:
            check_port(args.ais_port, "--ais-port")
    except (*BAD_INPUT, ValueError) as exc:  # ValueError: make_sim's --vessel / --outputs checks
        return report_bad_input(prog, exc)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((args.bind, args.port))
    except OSError as exc:
        sock.close()
        return report_bad_input(prog, exc, doing=f"--port: udp {args.bind}:{args.port}")
    server = None
    ais = None
    if args.ais_port is not None:
        try:
            server = ais_nmea.AisTcpServer(args.ais_bind, args.ais_port)
        except OSError as exc:
            sock.close()
            return report_bad_input(prog, exc, doing=f"--ais-port: tcp {args.ais_bind}:{args.ais_port}")
        mmsis = traffic_mmsis(scenario, own=sim.vessel_name)
        ais = AisPublisher(server, mmsis, Home(lat, lon, alt), args.ais_period)
    backend = JsonBackend(sim, sock, ais)
    host, port = sock.getsockname()[:2]
    print(f"sim_bridge: ArduPilot JSON backend for {sim.vessel_name!r} on udp {host}:{port}", flush=True)
    if server is not None:
        ah, ap = server.address
        print(f"sim_bridge: AIS NMEA on tcp {ah}:{ap}, MMSIs {ais.mmsis}", flush=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: backend.stop.set())
    try:
        backend.serve()
    except KeyboardInterrupt:
        pass
    finally:
        c = backend.state.counters
        print(f"sim_bridge: {c.packets} packets, {c.steps} steps, {c.resends} resends, {c.resets} resets, "
              f"{c.gaps} gaps, {c.malformed} malformed, {c.stale} stale, {c.strangers} from strangers; "
              f"t = {backend.state.world.t_s:.3f} s", flush=True)
        sock.close()
        if server is not None:
            server.close()
    return 0



# ---------------------------------------------------------------------------------------------
# Many ArduPilot instances, one world.


@dataclass(frozen=True, slots=True, eq=False)
class Instance:
    """One ArduPilot instance's side of the shared world: its last answered frame and reply, the
    packet it waits on (with the address to answer) and its clock (s of simulated time answered)."""

    last_frame: int | None = None
    last_reply: bytes = b""
    pending: tuple[ServoPacket, object] | None = None
    clock_s: float = 0.0


class WorldLockstep:
    """N ArduPilot instances sail the N controlled vessels of one world, on one clock.

    Pure state machine: :meth:`on_datagram` takes instance ``i``'s datagram and returns the
    ``(instance, reply, address)`` list to send now. An instance is answered only when it is not
    ahead of the others: its packet waits until every instance has one waiting; then the world
    steps by the least dt asked for (every vessel under its own PWM) and each instance whose
    asked-for time is reached gets its reply. A resent frame gets the last reply again; a frame
    counter going back (that instance restarted) is counted, and the world carries on.

    ``held``: until :meth:`release`, the clock runs but nothing moves (the autopilots get their
    EKFs ready, are armed and set to their mode while the traffic waits at the scenario's start);
    ``release_t_s`` is the clock at release, the scenario's t = 0.

    A hull that touches a zone's forbidden side is stopped there for good (``aground``, as in
    sim_bridge's own world), so real firmware sees its boat on land, not sailing through it.
    """

    def __init__(self, scenario: Scenario, outputs: str = "rudder-throttle",
                 vessel_names: Sequence[str] | None = None, held: bool = False):
        names = list(vessel_names or [v.name for v in scenario.controlled])
        self.sims = [make_sim(scenario, n, outputs) for n in names]
        self.names = names
        self.models = {s.vessel_name: s.model for s in self.sims}
        self.world = initial_world(scenario)
        self.instances = [Instance() for _ in names]
        self.counters = Counters()
        self.held = held
        self.release_t_s = None if held else 0.0
        self.zones, self.aground = scenario.zones, {}

    def release(self) -> None:
        if self.held:
            self.held, self.release_t_s = False, self.world.t_s

    @property
    def scenario_t_s(self) -> float | None:
        """Time since release (None while held)."""
        return None if self.release_t_s is None else self.world.t_s - self.release_t_s

    def on_datagram(self, i: int, data: bytes, addr) -> list[tuple[int, bytes, object]]:
        c = self.counters
        try:
            pkt = parse_servo_packet(data)
        except MalformedPacket:
            self.counters = replace(c, malformed=c.malformed + 1)
            return []
        c = replace(c, packets=c.packets + 1)
        inst = self.instances[i]
        if inst.last_frame is not None and pkt.frame_count == inst.last_frame:
            self.counters = replace(c, resends=c.resends + 1)
            return [(i, inst.last_reply, addr)] if inst.last_reply else []
        if inst.last_frame is not None and pkt.frame_count < inst.last_frame:
            c = replace(c, resets=c.resets + 1)
        elif inst.last_frame is not None and pkt.frame_count > inst.last_frame + 1:
            c = replace(c, gaps=c.gaps + 1)
        self.counters = c
        self.instances[i] = replace(inst, pending=(pkt, addr))
        return self._advance()

    def _advance(self) -> list[tuple[int, bytes, object]]:
        out = []
        while all(inst.pending is not None for inst in self.instances):
            targets = [inst.clock_s + inst.pending[0].dt_s for inst in self.instances]
            dt = min(targets) - self.world.t_s
            taus = {sim.vessel_name: np.asarray(sim.tau_of_pwm(inst.pending[0].pwm_us), float)
                    for sim, inst in zip(self.sims, self.instances)}
            if dt > 0.0 and self.held:
                self.world = replace(self.world, t_s=self.world.t_s + dt)
            elif dt > 0.0:
                self.world = step_world(self.models, self.world, taus, dt)
                self.world, self.aground = ground_ships(self.world, self.zones, self.aground)
                self.counters = replace(self.counters, steps=self.counters.steps + 1)
            for k, (sim, inst) in enumerate(zip(self.sims, self.instances)):
                if targets[k] <= self.world.t_s + 1e-9:
                    pkt, addr = inst.pending
                    reply = state_reply(sim, self.world, taus[sim.vessel_name])
                    self.instances[k] = Instance(pkt.frame_count, reply, None, targets[k])
                    out.append((k, reply, addr))
        return out


def truth_header(scenario: Scenario, home: Home) -> dict:
    """The first line of a truth JSONL file (the layout of sim_bridge's own ``--truth``)."""
    vessels = {v.name: {"disc_radius_m": v.disc_radius_m, "hull_radius_m": v.hull_radius_m,
                        "controlled": v.controlled, "target": list(v.target_m) if v.target_m is not None else None}
               for v in scenario.vessel}
    return {"scenario": scenario.name, "vessels": vessels,
            "home": {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m}}


def truth_row(world: WorldState, t0_s: float = 0.0) -> dict:
    """One truth line; ``t0_s`` is subtracted from the world's clock (the scenario's t = 0)."""
    return {"t_s": round(world.t_s - t0_s, 6), "ships": {
        s.name: {"eta": [round(float(x), 6) for x in s.eta], "nu": [round(float(x), 6) for x in s.nu],
                 "vel_ned": [round(float(x), 6) for x in s.vel_ned_mps]} for s in world.ships}}


def serve_world(lock: WorldLockstep, socks: Sequence[socket.socket], stop: threading.Event,
                on_step: Callable[[WorldState], None] = lambda w: None) -> None:
    """Answer the instances' datagrams (socket i is instance i) until ``stop`` is set."""
    import selectors
    sel = selectors.DefaultSelector()
    for i, s in enumerate(socks):
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, i)
    while not stop.is_set():
        for key, _ in sel.select(timeout=0.5):
            i = key.data
            while True:
                try:
                    data, addr = socks[i].recvfrom(2048)
                except (BlockingIOError, InterruptedError):
                    break
                t_before = lock.world.t_s
                for k, reply, to in lock.on_datagram(i, data, addr):
                    socks[k].sendto(reply, to)
                if lock.world.t_s != t_before:
                    on_step(lock.world)
    sel.close()


def main_world(argv: list[str]) -> int:
    """``python -m sim_bridge SCENARIO --ardupilot-json --all-vessels [options]``: JSON physics of one
    ArduPilot instance per controlled vessel, in one world; returns the exit code."""
    p = argparse.ArgumentParser(prog="python -m sim_bridge", description="ArduPilot SITL JSON physics, many instances")
    p.add_argument("scenario")
    p.add_argument("--ardupilot-json", action="store_true")
    p.add_argument("--all-vessels", action="store_true", help="this mode: every controlled vessel has an instance")
    p.add_argument("--instance", type=int, default=0, help="ArduPilot -I of the first vessel; vessel i is -I first+i")
    p.add_argument("--port", type=int, default=9002, help="JSON UDP port of instance 0 (instance I: port + 10 I)")
    p.add_argument("--ais-port", type=int, help="vessel i's NMEA AIS server on tcp ais-port + i")
    p.add_argument("--ais-period", type=float, default=2.0, help="AIS report period in sim seconds")
    p.add_argument("--outputs", choices=OUTPUT_LAYOUTS, default="rudder-throttle")
    p.add_argument("--model", help="vessel model (config/vessels/NAME.toml) for every controlled vessel")
    p.add_argument("--home", default=",".join(str(x) for x in DEFAULT_HOME), help="LAT,LON,ALT of the NED origin")
    p.add_argument("--truth", help="JSONL of the true world every 0.1 s simulated")
    p.add_argument("--held", action="store_true",
                   help="nothing moves until SIGUSR1 (the clock runs: EKFs get ready, boats are armed)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
        if args.model:
            scenario = replace(scenario, vessel=tuple(replace(v, model=args.model) if v.controlled else v
                                                      for v in scenario.vessel))
        lock = WorldLockstep(scenario, args.outputs, held=args.held)
        lat, lon, alt = (float(x) for x in args.home.split(","))
    except ValueError as exc:
        print(f"sim_bridge: {exc}", file=sys.stderr)
        return 2
    home = Home(lat, lon, alt)
    socks = []
    for i in range(len(lock.names)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", args.port + 10 * (args.instance + i)))
        socks.append(s)
    publishers = []
    if args.ais_port is not None:
        for i, name in enumerate(lock.names):
            server = ais_nmea.AisTcpServer("127.0.0.1", args.ais_port + i)
            publishers.append(AisPublisher(server, traffic_mmsis(scenario, own=name), home, args.ais_period))
            publishers[-1].update(lock.world)
    # Line-buffered: tools.sitl reads the truth as it grows to see arrivals and the scenario's end (a 64 kB
    # buffer held ~65 simulated seconds of a one-vessel run back); 10 lines a simulated second cost nothing.
    truth = open(args.truth, "w", buffering=1) if args.truth else None
    next_truth = [0.0]

    def on_step(world: WorldState) -> None:
        t = lock.scenario_t_s
        if t is None:
            return
        for pub in publishers:
            pub.update(replace(world, t_s=t))
        if truth is not None and t + 1e-9 >= next_truth[0]:
            if next_truth[0] == 0.0:
                truth.write(json.dumps({**truth_header(scenario, home), "release_t_s": lock.release_t_s}) + "\n")
            truth.write(json.dumps(truth_row(world, lock.release_t_s)) + "\n")
            next_truth[0] += 0.1

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: lock.release())
    print(f"sim_bridge: JSON physics for {lock.names} on udp "
          f"{[s.getsockname()[1] for s in socks]}" + (f", AIS tcp {args.ais_port}+i" if publishers else ""), flush=True)
    try:
        serve_world(lock, socks, stop, on_step)
    except KeyboardInterrupt:
        pass
    finally:
        c = lock.counters
        print(f"sim_bridge: {c.packets} packets, {c.steps} steps, {c.resends} resends, {c.resets} resets, "
              f"{c.gaps} gaps, {c.malformed} malformed; t = {lock.world.t_s:.3f} s", flush=True)
        if truth is not None:
            truth.close()
        for s in socks:
            s.close()
        for pub in publishers:
            pub.server.close()
    return 0

if __name__ == "__main__":  # pragma: no cover - the lead wires this into sim_bridge.__main__
    raise SystemExit(main_json(sys.argv[1:]))
