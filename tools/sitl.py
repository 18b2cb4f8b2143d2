"""Software in the loop over real sockets: sim_bridge plus one companion process per controlled vessel.

    python -m tools.sitl config/scenarios/paper_case1.toml --out runs/sitl1 [--speedup K]
        [--output guided|actuators] [--via-mavproxy] [--no-record] [--viewer ADDR] [--hold]

Every process is its own OS process (and process group) talking MAVLink over loopback TCP on free
ports. The run ends when every controlled vessel has come within the arrival radius of its target
(plus a short settle), when the simulator's duration is over, or on Ctrl-C / a failure; then all
are stopped (SIGTERM, then SIGKILL). ``summary.json`` has the schema of tools.run_scenario: the
separations and paths from the simulator's ground truth, arrivals, extremes, mode times and QP
timings from the stats file each companion writes at exit; an added ``sitl`` key holds the
companions' link counters, the shared rerun ``recording_id`` and the ``recordings`` written
(names in the out dir: world.rrd from the simulator's truth, <vessel>.rrd from each companion;
open them together as one encounter with ``rerun OUT/*.rrd``, review with ``python -m tools.review
OUT/*.rrd``). ``--via-mavproxy`` puts one MAVProxy per vessel between the simulator and the companion
(``--master tcp:`` the vessel's endpoint, ``--out udpout:`` the companion's ``udpin:``), as on a boat
where MAVProxy is the router. ``--viewer ADDR`` (e.g. 9876, after starting ``rerun``) streams every
process to that running viewer too, as one live recording. Exit codes: 0 ran (see summary.json), 1 a process failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.config import CONFIG_DIR, REPO_ROOT, ConfigError, resolve
from companion.scenario import Scenario, load_scenario
from companion.settings import CompanionSettings, load_settings
from tools.run_scenario import RunResult
from tools.summary import PilotFigures, passed, summarize, truth_steps

SETTLE_AFTER_ARRIVAL_S = 2.0   # simulated
STOP_GRACE_S = 5.0             # wall: SIGTERM, then SIGKILL
DEMO_SPEEDUP = 8.0
WORLD_RECORDING = "world.rrd"
UDP_OFFSET = 5                 # companion i listens for its MAVProxy on udp P + 10 i + 5
HOLD_ALLOWANCE_WALL_S = 30.0   # hold=True: companions' start-up allowed for (wall), added to the duration


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port the OS has free now (TCP by default, UDP with SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int, kind: int = socket.SOCK_STREAM) -> bool:
    """True if ``port`` on loopback can be bound (TCP by default, UDP with SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def udp_port_free(port: int) -> bool:
    return port_free(port, socket.SOCK_DGRAM)


def free_base_port(n_vessels: int, tries: int = 200) -> int:
    """A base port P with tcp P + 10 i, udp P + 10 i + 5 (i < n) and tcp P + 1000 all free."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(tries):
        p = rng.randrange(20_000, 50_000, 10)
        if all(port_free(p + 10 * i) and udp_port_free(p + 10 * i + UDP_OFFSET) for i in range(n_vessels)) \
                and port_free(p + 1000):
            return p
    raise RuntimeError("no free block of loopback ports")


class _StopRequest:
    """SIGINT / SIGTERM as KeyboardInterrupt, held back while :func:`spawn` starts a process and while a run
    stops its processes (:func:`stops_held`).

    A stop taken inside ``subprocess.Popen`` (after the fork, before it returns) lost the child, which
    outlived the run. Blocking the signals there instead is inherited by the child (the mask survives exec),
    which then ignores the SIGTERM that should stop it; so the handler only notes the signal while held, and it
    is raised once the hold ends (the child in its caller's list, the clean-up done)."""

    def __init__(self) -> None:
        self.holding = 0
        self.pending: int | None = None

    def handler(self, signum: int, frame) -> None:
        if self.holding:
            self.pending = signum
            return
        raise KeyboardInterrupt

    def raise_pending(self) -> None:
        if self.pending is not None and not self.holding:
            self.pending = None
            raise KeyboardInterrupt


_STOP = _StopRequest()


@contextlib.contextmanager
def stops_held():
    """A block that a stop signal does not cut short: noted inside, raised as KeyboardInterrupt after it. A
    run's clean-up runs so: a second Ctrl-C or SIGTERM in it used to abort it and leave sim_bridge and an
    ArduRover running (SITL ignores SIGTERM while it waits for JSON physics), with "all processes stopped" said."""
    _STOP.holding += 1
    try:
        yield
    finally:
        _STOP.holding -= 1
    _STOP.raise_pending()


def install_stop_handlers() -> None:
    """SIGINT and SIGTERM raise KeyboardInterrupt (so a run's ``finally`` stops everything it started),
    deferred past any :func:`spawn` under way. Main thread only, as every signal handler."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _STOP.handler)


def spawn(cmd: Sequence[str], log_path: Path, cwd: Path = REPO_ROOT, env: dict[str, str] | None = None, *,
          into: list[subprocess.Popen] | None = None) -> subprocess.Popen:
    """Start a process in its own process group, stdout and stderr to ``log_path``; ``env`` is added
    to this process's environment. ``into``: the caller's list of what it must stop, appended to before a
    stop signal taken meanwhile is raised (with :func:`install_stop_handlers`)."""
    with stops_held():
        log = log_path.open("wb")
        try:
            p = subprocess.Popen(list(cmd), stdout=log, stderr=subprocess.STDOUT, cwd=cwd, stdin=subprocess.DEVNULL,
                                 start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
            if into is not None:
                into.append(p)
        finally:
            log.close()
    return p


def stop_all(procs: Sequence[subprocess.Popen], grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM every process group, wait up to ``grace_s``, then SIGKILL what is left."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()


def wait_listening(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"simulator exited with {proc.returncode} before listening")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"nothing listening on 127.0.0.1:{port} after {timeout_s:g} s")


def sim_command(scenario_path: Path, base_port: int, truth: Path, speedup: float,
                extra: Sequence[str] = ()) -> list[str]:
    return [sys.executable, "-m", "sim_bridge", str(scenario_path), "--base-port", str(base_port),
            "--speedup", f"{speedup:g}", "--truth", str(truth), *extra]


def companion_command(connect: str, vessel_index: int, vessel, output: str, stats: Path,
                      config: Path | None = None, extra: Sequence[str] = ()) -> list[str]:
    """The companion for controlled vessel ``vessel_index`` (system id index + 1)."""
    cmd = [sys.executable, "-m", "companion", "--connect", connect, "--target-system", str(vessel_index + 1),
           "--output", output, "--arm", "--name", vessel.name, "--stats", str(stats),
           "--disc-radius-m", f"{vessel.disc_radius_m:g}", "--hull-radius-m", f"{vessel.hull_radius_m:g}"]
    if output == "guided":
        cmd.append("--guided-always")  # sim_bridge starts in MANUAL: drive the whole way in GUIDED
    if config is not None:
        cmd += ["--config", str(config)]
    return cmd + list(extra)


def mavproxy_script() -> Path | None:
    """MAVProxy's mavproxy.py: beside this interpreter (the venv's bin) first, else on PATH."""
    here = Path(sys.executable).parent / "mavproxy.py"
    if here.is_file():
        return here
    found = shutil.which("mavproxy.py")
    return Path(found) if found else None


def mavproxy_command(script: Path, master_port: int, out_port: int, state_dir: Path) -> list[str]:
    """MAVProxy as a bare router: no modules (no parameter or mission download of its own), no
    stream-rate requests (the companion sets its own), no logs (``--no-state``; the state dir
    only keeps anything it might still write out of the repository)."""
    return [str(script), "--master", f"tcp:127.0.0.1:{master_port}", "--out", f"udpout:127.0.0.1:{out_port}",
            "--daemon", "--non-interactive", "--nowait", "--no-state", "--state-basedir", str(state_dir),
            "--default-modules", "", "--streamrate", "-1"]


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a live process so far (Linux /proc), None where unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class TruthReader:
    """Reads the simulator's ground-truth JSONL as it grows."""

    def __init__(self, path: Path):
        self.path = path
        self.header: dict | None = None
        self.released_t_s: float | None = None   # sim_bridge --hold-until-commanded: when the ships moved
        self.rows: list[dict] = []
        self._pos = 0
        self._partial = ""

    def read(self) -> list[dict]:
        if not self.path.exists():
            return []
        with self.path.open() as fh:
            fh.seek(self._pos)
            text = fh.read()
            self._pos = fh.tell()
        lines = (self._partial + text).split("\n")
        self._partial = lines.pop()
        new = []
        for line in lines:
            if not line.strip():
                continue
            obj = json.loads(line)
            if "released_t_s" in obj:
                self.released_t_s = float(obj["released_t_s"])
            elif self.header is None and "t_s" not in obj:
                self.header = obj
            else:
                new.append(obj)
        self.rows.extend(new)
        return new


def arrivals(scenario: Scenario, rows: Sequence[dict], radius_m: float) -> dict[str, float]:
    """First simulated time each controlled vessel is within ``radius_m`` of its target (truth)."""
    out: dict[str, float] = {}
    for row in rows:
        for v in scenario.controlled:
            if v.name in out:
                continue
            eta = row["ships"][v.name]["eta"]
            if math.hypot(eta[0] - v.target_m[0], eta[1] - v.target_m[1]) < radius_m:
                out[v.name] = row["t_s"]
    return out


def run_result(scenario: Scenario, settings: CompanionSettings, rows: Sequence[dict],
               stats: Mapping[str, dict | None] | None = None, wall_s: float = 0.0) -> RunResult:
    """The truth as a :class:`tools.run_scenario.RunResult`: per-step modes from each companion's mode
    changes (``stats``), roles from the rule layer on the truth (:func:`tools.summary.truth_steps`),
    arrivals from the truth."""
    res = RunResult(scenario, settings, eta={v.name: [] for v in scenario.vessel},
                    vel_ned={v.name: [] for v in scenario.vessel}, wall_s=wall_s)
    for row in rows:
        res.t_s.append(float(row["t_s"]))
        for v in scenario.vessel:
            s = row["ships"][v.name]
            res.eta[v.name].append(np.array(s["eta"], dtype=float))
            res.vel_ned[v.name].append(np.array(s["vel_ned"], dtype=float))
    res.arrival_time_s = arrivals(scenario, rows, settings.guidance.arrival_radius_m)
    res.outputs = {v.name: truth_steps(res, v.name, ((stats or {}).get(v.name) or {}).get("mode_changes", ()))
                   for v in scenario.controlled}
    return res


def summarize_sitl(scenario: Scenario, settings: CompanionSettings, rows: Sequence[dict],
                   stats: dict[str, dict | None], wall_s: float, *, speedup: float, output: str) -> dict:
    """:func:`tools.summary.summarize` from the truth and the companions' stats files, plus a ``sitl`` key."""
    res = run_result(scenario, settings, rows, stats, wall_s)
    pilots = {v.name: PilotFigures.from_stats(stats.get(v.name), res.arrival_time_s.get(v.name))
              for v in scenario.controlled}
    summary = summarize(res, pilots, form=settings.guidance.form)
    summary["sitl"] = {
        "speedup": speedup, "output": output,
        "companions": {name: None if st is None else {
            k: st.get(k) for k in ("cycle_us", "commands_sent", "link_losses", "counters", "link", "tracker",
                                   "mode_changes")} for name, st in stats.items()},
    }
    return summary


def delays_from_release(colav: Mapping, released_t_s: float | None) -> dict:
    """``colav`` with each route's ``delay_s`` counted from the ships' release (sim_bridge
    ``--hold-until-commanded``): while held nothing moves, so the hold is the companions' start-up,
    not a detour (a start-up of 245 s of simulated time under load read as a 313 s delay)."""
    if not released_t_s:
        return dict(colav)
    routes = {name: {**r, "delay_s": None if r.get("delay_s") is None else r["delay_s"] - released_t_s}
              for name, r in colav.get("routes", {}).items()}
    return {**colav, "routes": routes}


def check_form(settings: CompanionSettings) -> None:
    """The companion process runs the decentralized form by nature (each vessel solves its own eq. 11
    from what it hears); refuse ``centralized`` rather than silently run something else."""
    if settings.guidance.form != "decentralized":
        raise ConfigError("companion settings", "guidance.form",
                          "'decentralized': companion processes solve one QP per vessel; run the centralized form "
                          "in-process with `python -m tools.run_scenario --centralized`", settings.guidance.form)


def read_stats(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_sitl(scenario_path: Path, out_dir: Path, *, speedup: float = 10.0, output: str = "guided",
             config: Path | None = None, duration_s: float | None = None, quiet: bool = False,
             record: bool = True, via_mavproxy: bool = False, viewer: str | None = None,
             hold: bool = False) -> dict:
    """Run the scenario over sockets; write and return summary.json's object.

    ``hold``: sim_bridge holds every ship at its initial state until every companion has armed its
    vessel and commands it (``--hold-until-commanded``), so the scenario's t = 0 is met under control
    whatever the companions' start-up takes; the simulated duration grows by HOLD_ALLOWANCE_WALL_S of
    wall time and summary ``sitl.released_t_s`` says when the ships moved (times in the summary,
    arrivals included, count from the simulator's start, hold included; the routes' delays count from
    the release: :func:`delays_from_release`).

    ``record``: every process writes a rerun recording into ``out_dir`` under one recording id;
    ``viewer``: each also streams it to the rerun viewer at that address (companion.recorder.viewer_url).
    ``via_mavproxy``: each companion talks to its autopilot through a MAVProxy process.
    """
    # Children run in REPO_ROOT: hand them absolute paths, so relative ones mean the caller's directory.
    scenario_path, out_dir = resolve(scenario_path).resolve(), Path(out_dir).resolve()
    config = resolve(config).resolve() if config else None
    scenario = load_scenario(scenario_path)
    settings = load_settings(config) if config else load_settings()
    check_form(settings)
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = out_dir / "truth.jsonl"
    truth.unlink(missing_ok=True)
    duration = (duration_s or scenario.duration_s) + (HOLD_ALLOWANCE_WALL_S * speedup if hold else 0.0)
    script = mavproxy_script() if via_mavproxy else None
    if via_mavproxy and script is None:
        raise RuntimeError("--via-mavproxy: mavproxy.py is neither beside the interpreter nor on PATH")
    base = free_base_port(len(scenario.controlled))
    procs: list[subprocess.Popen] = []
    stats_paths = {v.name: out_dir / f"{v.name}.stats.json" for v in scenario.controlled}
    recordings = {None: out_dir / WORLD_RECORDING, **{v.name: out_dir / f"{v.name}.rrd" for v in scenario.controlled}}
    recording_id = str(uuid.uuid4()) if record else None
    for p in [*stats_paths.values(), *recordings.values()]:
        p.unlink(missing_ok=True)
    reader = TruthReader(truth)
    wall_limit = duration / speedup * 2.0 + 30.0
    t0 = time.monotonic()
    failed = None
    companions: list[subprocess.Popen] = []
    routers: dict[str, subprocess.Popen] = {}
    router_cpu: dict[str, float | None] = {}
    started: list[subprocess.Popen] = []   # everything spawned, whatever an interrupt left out of the lists above
    try:
        sim_extra = ["--duration", f"{duration:g}"] + (["--hold-until-commanded"] if hold else [])
        if record:
            sim_extra += ["--viewer", viewer] if viewer else []
            sim_extra += ["--record", str(recordings[None]), "--recording-id", recording_id,
                          "--arrival-radius-m", f"{settings.guidance.arrival_radius_m:g}"]
        sim = spawn(sim_command(scenario_path, base, truth, speedup, sim_extra), out_dir / "sim_bridge.log",
                    into=started)
        procs.append(sim)
        for i in range(len(scenario.controlled)):
            wait_listening(base + 10 * i, 20.0, sim)
        for i, v in enumerate(scenario.controlled):   # zones: sim_bridge serves them as the fence
            extra = ["--duration", f"{wall_limit + 10:g}"]
            if record:
                extra += ["--record", str(recordings[v.name]), "--recording-id", recording_id]
                extra += ["--viewer", viewer] if viewer else []
            # Through MAVProxy the companion listens (udpin) and hears the autopilot's traffic first,
            # which gives pymavlink the address to answer; it is started before its router.
            connect = (f"udpin:127.0.0.1:{base + 10 * i + UDP_OFFSET}" if via_mavproxy
                       else f"tcp:127.0.0.1:{base + 10 * i}")
            companions.append(spawn(companion_command(connect, i, v, output, stats_paths[v.name], config, extra),
                                    out_dir / f"{v.name}.log", into=started))
            procs.append(companions[-1])
            if via_mavproxy:
                state = out_dir / f"mavproxy-{v.name}"
                state.mkdir(exist_ok=True)
                # HOME too: MAVProxy makes ~/.mavproxy and runs ~/.mavinit.scr; keep both inside the run
                routers[v.name] = spawn(mavproxy_command(script, base + 10 * i, base + 10 * i + UDP_OFFSET, state),
                                        out_dir / f"mavproxy-{v.name}.log", cwd=state, env={"HOME": str(state)},
                                        into=started)
                procs.append(routers[v.name])
        all_in_at = None
        while True:
            reader.read()
            arr = arrivals(scenario, reader.rows, settings.guidance.arrival_radius_m)
            t_sim = reader.rows[-1]["t_s"] if reader.rows else 0.0
            if all_in_at is None and len(arr) == len(scenario.controlled):
                all_in_at = max(arr.values())
            if all_in_at is not None and t_sim - all_in_at >= SETTLE_AFTER_ARRIVAL_S:
                break
            if sim.poll() is not None:
                break  # the simulator's duration is over
            dead = [p for p in procs[1:] if p.poll() is not None]
            if dead:
                who = "MAVProxy" if dead[0] in routers.values() else "companion"
                failed = f"{who} exited with {dead[0].returncode} (see {out_dir}/*.log)"
                break
            if time.monotonic() - t0 > wall_limit:
                failed = f"wall-clock limit {wall_limit:.0f} s reached at simulated {t_sim:.1f} s"
                break
            time.sleep(0.1)
    finally:
        with stops_held():
            router_cpu = {name: cpu_seconds(p.pid) for name, p in routers.items()}
            # companions first (they write their stats and recordings while the link is up), then the routers
            stop_all([*companions, *routers.values(), *procs[:1]])
            stop_all([p for p in started if p.poll() is None])
    wall = time.monotonic() - t0
    reader.read()
    stats = {name: read_stats(p) for name, p in stats_paths.items()}
    summary = summarize_sitl(scenario, settings, reader.rows, stats, wall, speedup=speedup, output=output)
    summary["sitl"]["recording_id"] = recording_id
    summary["sitl"]["recordings"] = [p.name for p in recordings.values() if p.exists()] if record else []
    summary["sitl"]["via_mavproxy"] = via_mavproxy
    if hold:
        summary["sitl"]["released_t_s"] = reader.released_t_s
        summary["colav"] = delays_from_release(summary["colav"], reader.released_t_s)
    if via_mavproxy:
        summary["sitl"]["mavproxy"] = {name: {"cpu_s": router_cpu.get(name), "script": str(script)}
                                       for name in routers}
    if failed:
        summary["sitl"]["failure"] = failed
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not quiet:
        verdict = "PASS" if passed(summary) else "FAIL"
        via = ", via MAVProxy" if via_mavproxy else ""
        print(f"{scenario.name} over MAVLink ({output}, {speedup:g}x{via}): {verdict} min separation "
              f"{summary['min_separation_m']:.3f} m, collisions {summary['collisions']}, sim "
              f"{summary['sim_time_s']:.1f} s in {wall:.1f} s -> {out_dir / 'summary.json'}"
              + (f" [{failed}]" if failed else ""))
    return summary


ARDUPILOT_MODEL = "cybership2_damped"        # the hull real ArduRover sails (config/ardupilot/README.md)
ARDUPILOT_CONFIG = REPO_ROOT / "config" / "ardupilot" / "companion.toml"              # guided output
ARDUPILOT_ACTUATORS_CONFIG = REPO_ROOT / "config" / "ardupilot" / "companion_actuators.toml"
ARDUPILOT_SETUP_S = 120.0                     # wall: EKF ready, mission, arm, mode, per run
ARDUPILOT_STALL_S = 60.0                      # wall: simulated time not advancing this long ends the run
AIS_PORT_BLOCK = range(20100, 20900, 10)      # this tool's NMEA servers (vessel i at P + i)


def _listen_free(port: int) -> bool:
    """A TCP server (SO_REUSEADDR, as socket.create_server) could listen on ``port``: TIME_WAIT left by
    the previous run's connections does not count as taken."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def ais_port_for(first_instance: int, n: int) -> int:
    """Vessel i's NMEA server at P + i, P fixed by the first SITL instance (-I 0..79): two runs on different
    instance ranges never race for a port."""
    p = AIS_PORT_BLOCK.start + 10 * first_instance
    if p + n > AIS_PORT_BLOCK.stop or not all(_listen_free(p + i) for i in range(n)):
        raise RuntimeError(f"AIS ports {p}..{p + n - 1} for -I {first_instance} are taken or outside "
                           f"{AIS_PORT_BLOCK.start}..{AIS_PORT_BLOCK.stop - 1}")
    return p


def cross_track_m(pos_ned_m: np.ndarray, start_ned_m: np.ndarray, target_ned_m: np.ndarray) -> np.ndarray:
    """Distance (T,) of each position (T, 2) from the line start -> target (m, unsigned)."""
    d = np.asarray(target_ned_m, float) - np.asarray(start_ned_m, float)
    n = np.hypot(*d)
    r = np.asarray(pos_ned_m, float) - start_ned_m
    return np.abs(r[:, 0] * d[1] - r[:, 1] * d[0]) / n if n > 1e-9 else np.hypot(r[:, 0], r[:, 1])


def free_legs(res: RunResult, name: str, target_m, modes: Sequence[tuple[float, str]]) -> list[dict]:
    """The AUTO stretches of one vessel (from the autopilot's mode timeline ``modes`` (t_s, mode)) until
    arrival: for each, the largest cross-track error from the line its start -> the target."""
    t = np.asarray(res.t_s, float)
    if not len(t):
        return []
    eta = np.asarray(res.eta[name], float)
    arrive = res.arrival_time_s.get(name, math.inf)
    bounds = [(t0, modes[k + 1][0] if k + 1 < len(modes) else math.inf) for k, (t0, m) in enumerate(modes)
              if m == "AUTO"]
    legs = []
    for t0, t1 in bounds:
        sel = (t >= t0) & (t < min(t1, arrive))
        if sel.sum() < 2:
            continue
        pos = eta[sel, :2]
        xte = cross_track_m(pos, pos[0], np.asarray(target_m, float))
        legs.append({"from_s": float(t[sel][0]), "to_s": float(t[sel][-1]), "max_xte_m": float(xte.max()),
                     "length_m": float(np.hypot(*(pos[-1] - pos[0])))})
    return legs


def run_ardupilot(scenario_path: Path, out_dir: Path, *, binary: Path, speedup: float = 10.0, output: str = "guided",
                  config: Path | None = None, duration_s: float | None = None, quiet: bool = False,
                  first_instance: int = 0, model: str | None = ARDUPILOT_MODEL, companions: bool = True,
                  extra_parms: Sequence[Path] = (), record: bool = False, keep_logs: bool = False,
                  start_mode: str | None = None, on_step: Callable[[float], None] | None = None) -> dict:
    """Real ArduRover SITL for every controlled vessel (``-I first_instance + i``), sim_bridge as the JSON
    physics of all of them in one world, traffic as NMEA AIS into each SERIAL5, one companion per vessel
    on SERIAL1 (``companions=False``: ArduRover alone, for tuning); this tool is the GCS on SERIAL0 and
    uploads the target as the mission and the scenario's zones as the fence. ``extra_parms``: ArduRover
    parameter files loaded after ours (e.g. config/ardupilot/oa_dijkstra.parm, its own planner).
    ``record``: each companion writes ``<vessel>.rrd`` (what it perceived, on its autopilot's clock).
    ``keep_logs``: copy each instance's dataflash log to ``out_dir/ardurover-<vessel>.BIN`` before its temp
    dir goes (tools.ardupilot_tune). ``start_mode`` (default AUTO, MANUAL for actuators) and ``on_step(t_s)``,
    called about every 0.1 s of simulated time from the release on: a bench that commands the autopilot itself
    (tools.ardupilot_guided sends GUIDED velocity targets).
    The run ends SETTLE_AFTER_ARRIVAL_S after every vessel's arrival by truth, once no companion holds its boat
    in GUIDED (guided output), or at the duration.
    Writes and returns summary.json's object (:func:`tools.summary.summarize`, from sim_bridge's truth)."""
    import shutil as _shutil
    import tempfile

    from companion.geodesy import DEFAULT_HOME
    from tools import ardupilot as ap

    scenario = load_scenario(scenario_path)
    config = config or (ARDUPILOT_ACTUATORS_CONFIG if output == "actuators" else ARDUPILOT_CONFIG)
    settings = load_settings(config)
    check_form(settings)
    if model:
        scenario = replace(scenario, vessel=tuple(replace(v, model=model) if v.controlled else v for v in scenario.vessel))
    ctrl = list(scenario.controlled)
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = out_dir / "truth.jsonl"
    truth.unlink(missing_ok=True)
    stats_paths = {v.name: out_dir / f"{v.name}.stats.json" for v in ctrl}
    for p in stats_paths.values():
        p.unlink(missing_ok=True)
    duration = duration_s or scenario.duration_s
    home = DEFAULT_HOME
    ais_port = ais_port_for(first_instance, len(ctrl))
    ports = [ap.InstancePorts(first_instance + i) for i in range(len(ctrl))]
    for pt in ports:
        if not (port_free(pt.serial0) and port_free(pt.serial1) and udp_port_free(pt.json_udp)):
            raise RuntimeError(f"ArduRover instance -I {pt.instance}: port {pt.serial0}/{pt.serial1}/udp {pt.json_udp} "
                               "is taken (another SITL running?)")
    # A sped-up SITL only reaches its --speedup when the machine has the CPU (lock-step with sim_bridge): on a
    # loaded 2-core machine Case 2 ran at 0.5x of real time. So a run is cut when its simulated time stops
    # advancing (ARDUPILOT_STALL_S), and only past 0.5x of real time overall.
    wall_limit = ARDUPILOT_SETUP_S + duration * 2.0 + 30.0
    t0 = time.monotonic()
    procs: list[subprocess.Popen] = []
    comps: list[subprocess.Popen] = []
    rovers: list[subprocess.Popen] = []
    gcs: list = []
    tmp_dirs: list[str] = []
    modes: dict[str, list[tuple[float, str]]] = {v.name: [] for v in ctrl}
    failed = None
    reader = TruthReader(truth)
    names = {n: k for k, n in ap.ROVER_MODES.items()}
    fence_readback: dict[str, dict] = {}
    started: list[subprocess.Popen] = []   # everything spawned, whatever an interrupt left out of the lists above
    try:
        sim_cmd = [sys.executable, "-m", "sim_bridge", str(scenario_path), "--ardupilot-json", "--all-vessels",
                   "--instance", str(first_instance), "--ais-port", str(ais_port), "--held", "--truth", str(truth),
                   "--outputs", ap.PHYSICS_LAYOUTS[output],
                   f"--home={home.lat_deg},{home.lon_deg},{home.alt_m}"]
        if model:
            sim_cmd += ["--model", model]
        sim = spawn(sim_cmd, out_dir / "sim_bridge.log", into=started)
        procs.append(sim)
        for i in range(len(ctrl)):
            wait_listening(ais_port + i, 30.0, sim)   # tcpclient serial ports connect once, at boot
        for i, (v, pt) in enumerate(zip(ctrl, ports)):
            tmp = tempfile.mkdtemp(prefix=f"usv-colav-ardurover-I{pt.instance}-")
            tmp_dirs.append(tmp)
            cmd = ap.ardurover_command(binary, pt.instance, i + 1, home, v.heading_rad * 180.0 / math.pi, speedup,
                                       output, ais_port + i, extra_parms)
            rovers.append(spawn(cmd, out_dir / f"ardurover-{v.name}.log", cwd=Path(tmp), into=started))
            procs.append(rovers[-1])
        gcs = [ap.Gcs(pt.serial0, i + 1) for i, pt in enumerate(ports)]
        if companions:
            for i, (v, pt) in enumerate(zip(ctrl, ports)):
                cmd = [sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{pt.serial1}",
                       "--target-system", str(i + 1), "--output", output, "--name", v.name,
                       "--stats", str(stats_paths[v.name]), "--disc-radius-m", f"{v.disc_radius_m:g}",
                       "--hull-radius-m", f"{v.hull_radius_m:g}", "--config", str(config),
                       "--duration", f"{wall_limit + 10:g}"]
                if record:
                    cmd += ["--record", str(out_dir / f"{v.name}.rrd")]
                comps.append(spawn(cmd, out_dir / f"{v.name}.log", into=started))
                procs.append(comps[-1])
        for g in gcs:
            g.wait("heartbeat", lambda g=g: g.mode is not None, 60.0)
            g.request_ekf_status()
            g.request_clock()
        for g, v in zip(gcs, ctrl):
            g.upload_mission([ap.mission_latlon(v.target_m, home)])
            if scenario.zones:   # before EKF ready: the companions' first fence download comes after the origin
                fence_readback[v.name] = upload_fence_checked(g, scenario.zones, home)
        for g in gcs:
            g.wait("EKF ready", lambda g=g: (g.ekf_flags & ap.EKF_READY) == ap.EKF_READY
                   and not g.ekf_flags & ap.EKF_CONST_POS, ARDUPILOT_SETUP_S)
        if companions:   # a companion still compiling its kernels (tens of s on a fresh copy) would miss the start
            for g in gcs:
                g.wait("companion HEARTBEAT", lambda g=g: g.companion_seen, ARDUPILOT_SETUP_S)
        for g in gcs:
            g.arm()
        for g in gcs:
            g.wait("armed", lambda g=g: g.armed, 30.0)
        start_mode = start_mode or ("AUTO" if output == "guided" else "MANUAL")
        for g in gcs:
            g.set_mode(start_mode)
        for g in gcs:
            g.wait(start_mode, lambda g=g: g.mode == ap.ROVER_MODES[start_mode], 30.0)
        os.kill(sim.pid, signal.SIGUSR1)   # the scenario's t = 0: traffic starts moving
        all_in_at = None
        arr: dict[str, float] = {}
        progress = (-1.0, time.monotonic())   # (simulated time, wall clock when it was reached)
        while True:
            for name, t_in in arrivals(scenario, reader.read(), settings.guidance.arrival_radius_m).items():
                arr.setdefault(name, t_in)
            t_sim = reader.rows[-1]["t_s"] if reader.rows else 0.0
            if t_sim > progress[0]:
                progress = (t_sim, time.monotonic())
            elif time.monotonic() - progress[1] > ARDUPILOT_STALL_S:
                failed = f"simulated time stalled at {t_sim:.1f} s for {ARDUPILOT_STALL_S:g} s of wall clock"
                break
            if on_step is not None:
                on_step(t_sim)
            for g, v in zip(gcs, ctrl):
                g.poll()
                m = names.get(g.mode, str(g.mode))
                if not modes[v.name] or modes[v.name][-1][1] != m:
                    modes[v.name].append((t_sim, m))
            if all_in_at is None and len(arr) == len(ctrl):
                all_in_at = max(arr.values())
            avoiding = companions and output == "guided" and any(modes[v.name][-1][1] == "GUIDED" for v in ctrl)
            if all_in_at is not None and t_sim - all_in_at >= SETTLE_AFTER_ARRIVAL_S and not avoiding:
                break   # an arrived boat the companion took over again (goal reopened) is let finish and hand back
            if t_sim >= duration:
                break
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                who = "sim_bridge" if dead[0] is sim else "ArduRover" if dead[0] in rovers else "companion"
                failed = f"{who} exited with {dead[0].returncode} (see {out_dir}/*.log)"
                break
            if time.monotonic() - t0 > wall_limit:
                failed = f"wall-clock limit {wall_limit:.0f} s reached at simulated {t_sim:.1f} s"
                break
            time.sleep(0.05 if on_step is None else 0.1 / speedup)
    except RuntimeError as exc:
        failed = str(exc)
    finally:
        with stops_held():
            stop_all(comps)
            for g in gcs:
                g.close()
            stop_all([*rovers, *procs[:1]])
            stop_all([p for p in started if p.poll() is None])
            if keep_logs:
                for v, tmp in zip(ctrl, tmp_dirs):
                    logs = sorted(Path(tmp).glob("logs/*.BIN"), key=lambda f: f.stat().st_mtime)
                    if logs:
                        _shutil.copy(logs[-1], out_dir / f"ardurover-{v.name}.BIN")
            for tmp in tmp_dirs:
                _shutil.rmtree(tmp, ignore_errors=True)
    wall = time.monotonic() - t0
    reader.read()
    release = (reader.header or {}).get("release_t_s", 0.0) or 0.0
    stats = {name: read_stats(p) for name, p in stats_paths.items()}
    for st in stats.values():   # the companions' clock is the autopilot's: shift to the scenario's t = 0
        if st and st.get("mode_changes"):
            st["mode_changes"] = [(t - release, m, txt) for t, m, txt in st["mode_changes"]]
    summary = summarize_sitl(scenario, settings, reader.rows, stats, wall, speedup=speedup, output=output)
    res = run_result(scenario, settings, reader.rows)
    takeovers = {n: sum(1 for a, b in itertools.pairwise(ms) if a[1] == "AUTO" and b[1] == "GUIDED") for n, ms in modes.items()}
    handbacks = {n: sum(1 for a, b in itertools.pairwise(ms) if a[1] == "GUIDED" and b[1] == "AUTO") for n, ms in modes.items()}
    summary["sitl"]["ardupilot"] = {
        "binary": str(binary), "instances": [pt.instance for pt in ports], "model": model,
        "parm_files": [str(p.relative_to(REPO_ROOT)) if p.is_relative_to(REPO_ROOT) else str(p)
                       for p in [*ap.parm_files(output), *extra_parms]],
        "release_t_s": release, "modes": modes, "takeovers": takeovers, "handbacks": handbacks,
        "free_legs": {v.name: free_legs(res, v.name, v.target_m, modes[v.name]) for v in ctrl},
        "texts": {v.name: g.texts[-20:] for v, g in zip(ctrl, gcs)},
        "companion_lag_s": {v.name: lag_figures(g.companion_lag_s) for v, g in zip(ctrl, gcs)},
        "fence": fence_readback,
    }
    if failed:
        summary["sitl"]["failure"] = failed
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not quiet:
        print(ardupilot_line(summary, out_dir))
    return summary


def lag_figures(lags_s: Sequence[float]) -> dict | None:
    """Median, p99 and max of how far (s of autopilot time) a companion's acted-on fix trailed the autopilot's
    clock, from COLAV_SEP stamps against SYSTEM_TIME at 10 Hz (so within 0.1 s); None without samples."""
    if not lags_s:
        return None
    a = np.asarray(lags_s, float)
    return {"n": int(a.size), "median_s": float(np.median(a)), "p99_s": float(np.percentile(a, 99)),
            "max_s": float(a.max())}


def upload_fence_checked(gcs, zones, home) -> dict:
    """Upload ``zones`` as ``gcs``'s autopilot's fence, download it back and compare, item by item.

    Returns {"items": n, "read_back": n, "commands_equal": bool, "max_error_m": float}: the firmware
    stores lat/lon in degE7 (about 1 cm), param1 (vertex count, radius) as it came."""
    from companion.link.fence import FenceItem, fence_from_zones, zones_from_fence
    from companion.zones import Zone
    sent = fence_from_zones(zones, home)
    gcs.upload_fence(sent)
    got = [FenceItem(m.seq, m.command, m.param1, m.x / 1e7, m.y / 1e7) for m in gcs.download(1)]
    same = [(a.command, a.param1) for a in sent] == [(b.command, b.param1) for b in got]
    err = float("inf")
    if same:
        def pts(z: Zone) -> np.ndarray:
            return np.atleast_2d(z.center_ned_m) if z.is_circle else z.vertices_ned_m
        back = zones_from_fence(got, home)
        err = max(float(np.max(np.hypot(*(pts(a) - pts(b)).T))) for a, b in zip(zones, back))
    return {"items": len(sent), "read_back": len(got), "commands_equal": same, "max_error_m": err}


def ardupilot_line(summary: dict, out_dir: Path) -> str:
    a = summary["sitl"]["ardupilot"]
    arr = ", ".join(f"{n} {v['arrival_time_s']:.1f} s" if v.get("arrival_time_s") is not None else f"{n} not arrived"
                    for n, v in summary["vessels"].items() if v["controlled"])
    xte = max((leg["max_xte_m"] for legs in a["free_legs"].values() for leg in legs), default=float("nan"))
    verdict = "PASS" if passed(summary) else "FAIL"
    lag = ", ".join(f"{v['p99_s']:.2f}" for v in (a.get("companion_lag_s") or {}).values() if v) or "-"
    return (f"{summary['scenario']} on ArduRover ({summary['sitl']['output']}, {summary['sitl']['speedup']:g}x): "
            f"{verdict} min separation {summary['min_separation_m']:.3f} m; arrivals {arr}; max XTE on free legs "
            f"{xte:.2f} m; takeovers {sum(a['takeovers'].values())}, hand-backs {sum(a['handbacks'].values())}; "
            f"wall {summary['wall_time_s']:.0f} s; companion lag p99 {lag} s -> {out_dir / 'summary.json'}"
            + (f" [{summary['sitl']['failure']}]" if summary["sitl"].get("failure") else ""))


def recordings_hint(out_dir: Path, summary: dict) -> str:
    """Where a run's recordings are and how to open and review them."""
    names = summary["sitl"].get("recordings") or []
    if not names:
        return f"no recordings in {out_dir}"
    return (f"recordings ({', '.join(names)}; recording id {summary['sitl']['recording_id']}) in {out_dir}: "
            f"open them as one encounter with `rerun {out_dir}/*.rrd`, review with "
            f"`python -m tools.review {out_dir}/*.rrd`")


def demo(out_dir: Path) -> bool:
    """Paper Case 2 with four companion processes over MAVLink; prints where the results are."""
    scenario = CONFIG_DIR / "scenarios" / "paper_case2.toml"
    summary = run_sitl(scenario, Path(out_dir), speedup=DEMO_SPEEDUP, output="guided")
    ok = passed(summary)
    print(f"SITL demo results (summary.json, truth.jsonl, per-companion logs and stats): {out_dir}")
    print(recordings_hint(Path(out_dir), summary))
    return ok


def main(argv: Sequence[str] | None = None) -> int:
    install_stop_handlers()   # SIGTERM as Ctrl-C: a plain kill left the run's processes running
    ap = argparse.ArgumentParser(prog="python -m tools.sitl", description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--speedup", type=float, default=10.0, help="simulated seconds per wall second")
    ap.add_argument("--output", choices=("guided", "actuators"), default="guided")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--via-mavproxy", action="store_true", help="route each companion's link through MAVProxy")
    ap.add_argument("--no-record", action="store_true", help="write no rerun recordings")
    ap.add_argument("--hold", action="store_true",
                    help="ships wait at their initial states until every companion commands its vessel")
    ap.add_argument("--ardupilot", nargs="?", const="", metavar="BIN",
                    help="real ArduRover SITL firmware as every vessel's autopilot (BIN, else $ARDUROVER, else "
                         "../shared/ardupilot/bin/ardurover)")
    ap.add_argument("--instance", type=int, default=0, help="--ardupilot: SITL -I of the first vessel")
    ap.add_argument("--model", default=ARDUPILOT_MODEL,
                    help="--ardupilot: config/vessels/NAME.toml of every controlled vessel (default %(default)s), "
                         "or motorboat: ArduRover SITL's own boat physics (tools.ardupilot_motorboat)")
    ap.add_argument("--no-companion", action="store_true", help="--ardupilot: ArduRover alone (tuning)")
    ap.add_argument("--parm", type=Path, action="append", default=[], metavar="FILE.parm",
                    help="--ardupilot: an ArduRover parameter file loaded after ours (repeatable), e.g. "
                         "config/ardupilot/oa_dijkstra.parm for its own planner around the fence")
    ap.add_argument("--viewer", default=None, metavar="ADDR",
                    help="also stream every process to a running rerun viewer (PORT, HOST:PORT or rerun+http URL)")
    args = ap.parse_args(argv)
    if args.speedup <= 0:
        ap.error("--speedup must be > 0")
    if args.viewer is not None:
        from companion.recorder import viewer_url
        try:
            if args.no_record:
                raise ValueError("--viewer streams the recordings: drop --no-record")
            viewer_url(args.viewer)
        except ValueError as exc:
            ap.error(str(exc))
    try:
        load_scenario(args.scenario)
        check_form(load_settings(args.config) if args.config else load_settings())
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.ardupilot is not None:
        from tools.ardupilot import find_binary, no_binary_message
        binary = find_binary(args.ardupilot or None)
        if binary is None:
            print(no_binary_message(args.ardupilot), file=sys.stderr)
            return 2
        try:
            if args.model == "motorboat":   # ArduRover's own boat physics, traffic from sim_bridge --traffic-only
                from tools.ardupilot_motorboat import run_motorboat
                summary = run_motorboat(args.scenario, args.out, binary=binary, speedup=args.speedup,
                                        config=args.config, instance=args.instance, duration_s=args.duration,
                                        companion=not args.no_companion)
                return 1 if "failure" in summary["sitl"] else 0
            summary = run_ardupilot(args.scenario, args.out, binary=binary, speedup=args.speedup, output=args.output,
                                    config=args.config, duration_s=args.duration, first_instance=args.instance,
                                    model=args.model, companions=not args.no_companion, record=not args.no_record,
                                    extra_parms=[resolve(p).resolve() for p in args.parm])
        except KeyboardInterrupt:
            print("interrupted: all processes stopped", file=sys.stderr)
            return 1
        return 1 if "failure" in summary["sitl"] else 0
    try:
        summary = run_sitl(args.scenario, args.out, speedup=args.speedup, output=args.output, config=args.config,
                           duration_s=args.duration, record=not args.no_record, via_mavproxy=args.via_mavproxy,
                           viewer=args.viewer, hold=args.hold)
    except KeyboardInterrupt:
        print("interrupted: all processes stopped", file=sys.stderr)
        return 1
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(recordings_hint(args.out, summary))
    return 1 if "failure" in summary["sitl"] else 0


if __name__ == "__main__":
    sys.exit(main())
