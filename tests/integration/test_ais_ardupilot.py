"""Issue 16 on the real ArduRover firmware: a ground station that asks for all streams starves the
companion's AIS_VESSEL; the companion's direct NMEA input (``--ais``) does not care.

Set-up, as on a boat: ArduRover SITL with its own boat physics (``--model motorboat``) sails a mission
400 m north at 3 m/s; a ship crosses from starboard on a collision course
(config/scenarios/traffic/motorboat_crossing.toml, served by ``sim_bridge --traffic-only`` on the
autopilot's clock, starting at AUTO). The traffic goes as NMEA into SERIAL5 (AIS_TYPE 1); this test is
the ground station on SERIAL0 (all streams at 10 Hz, mission upload, arm, AUTO); the companion is on
SERIAL1 with config/companion_motorboat.toml.

- with ``--ais`` at the same NMEA feed: the ship is tracked from its first report to the end, the
  companion takes over, passes, and hands AUTO back;
- without: the starvation warning appears (STATUSTEXT and stats), and AUTO is not handed back while
  the ship is near (true disc separation within the COLREGs band).

Figures (contact tracked time, takeovers and hand-backs, least true distance) are printed and written
to ``ais_ardupilot_<case>.json`` in the test's temp directory.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion.geodesy import Home, geodetic_to_ned, ned_to_geodetic  # noqa: E402
from tools.sitl import free_port  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("ARDUROVER") or REPO.parent / "shared" / "ardupilot" / "bin" / "ardurover")
DEFAULT_PARAMS = BIN.parent.parent / "default_params"
SCENARIO = REPO / "config" / "scenarios" / "traffic" / "motorboat_crossing.toml"
CONFIG = REPO / "config" / "companion_motorboat.toml"
HOME = Home(-35.2950, 149.1250, 0.0)
SHIP_MMSI = 503000101
OWN_HULL_M, OWN_DISC_M, SHIP_HULL_M, SHIP_DISC_M = 3.0, 8.0, 10.0, 15.0   # scenario and command line
D_CR_M = 50.0                                                            # companion_motorboat.toml
GOAL_NORTH_M = 400.0
SPEEDUP = 8
AUTO, GUIDED, HOLD = 10, 15, 4

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not BIN.is_file(), reason=f"real ArduRover SITL binary not found at {BIN} (set ARDUROVER)"),
]

BOAT_PARM = """SERIAL5_PROTOCOL 40
AIS_TYPE 1
CRUISE_SPEED 3
WP_SPEED 3
CRUISE_THROTTLE 9
"""


def _instance_free(i: int) -> bool:
    for off in (0, 2, 3):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", 5760 + 10 * i + off))
            except OSError:
                return False
    return True


class Gcs:
    """The ground station on SERIAL0: all streams, mission, arm, AUTO; it records what it sees."""

    def __init__(self, port: int):
        deadline = time.monotonic() + 60
        while True:
            try:
                self.m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                                                    autoreconnect=False)
                break
            except OSError:
                assert time.monotonic() < deadline, "SITL SERIAL0 never opened"
                time.sleep(0.2)
        self.mode: int | None = None
        self.armed = False
        self.boot_s = 0.0
        self.own: list[tuple[float, float, float]] = []      # (boot s, north, east) of the autopilot's fix
        self.modes: list[tuple[float, int]] = []             # (boot s, custom_mode) at each change
        self.texts: list[tuple[float, str]] = []
        self.ais_vessel = 0
        self.ekf_ok = False
        self.reached: set[int] = set()
        self.companion_seen = False     # a HEARTBEAT of the companion (MAV_COMP_ID_OBSTACLE_AVOIDANCE), routed here
        self._next_hb = 0.0

    def pump(self, timeout_s: float = 0.05) -> list:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.m.mav.heartbeat_send(6, 8, 0, 0, 4)
        out = []
        msg = self.m.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None:
            out.append(msg)
            self._on(msg)
            msg = self.m.recv_match(blocking=False)
        return out

    def _on(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
            mode = int(msg.custom_mode)
            self.armed = bool(msg.base_mode & 128)
            if mode != self.mode:
                self.modes.append((self.boot_s, mode))
                self.mode = mode
        elif t == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == 1:
            self.boot_s = msg.time_boot_ms * 1e-3
            if msg.lat or msg.lon:
                n, e = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, HOME)
                self.own.append((self.boot_s, n, e))
        elif t == "HEARTBEAT" and msg.get_srcComponent() == mavutil.mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE:
            self.companion_seen = True
        elif t == "STATUSTEXT":
            self.texts.append((self.boot_s, msg.text))
        elif t == "AIS_VESSEL":
            self.ais_vessel += 1
        elif t == "EKF_STATUS_REPORT":
            self.ekf_ok = (msg.flags & 0x18) == 0x18
        elif t == "MISSION_ITEM_REACHED":
            self.reached.add(int(msg.seq))

    def until(self, pred, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.pump()

    def all_streams(self) -> None:
        self.m.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)

    def upload_mission(self, north_m: float) -> None:
        lat, lon = ned_to_geodetic(north_m, 0.0, HOME)
        items = [(HOME.lat_deg, HOME.lon_deg), (lat, lon)]
        deadline = time.monotonic() + 60
        self.m.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            assert time.monotonic() < deadline, "mission upload timed out"
            msg = self.m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                                    timeout=2.0)
            if msg is None:
                self.m.mav.mission_count_send(1, 1, len(items), 0)
                continue
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == 0, f"mission refused: {msg}"
                return
            la, lo = items[msg.seq]
            self.m.mav.mission_item_int_send(1, 1, msg.seq, 6 if msg.seq else 0, 16, 0, 1, 0, 0, 0, 0,
                                             round(la * 1e7), round(lo * 1e7), 0, 0)

    def arm_and_auto(self) -> None:
        deadline = time.monotonic() + 60
        last = -math.inf
        while not (self.armed and self.mode == AUTO):
            assert time.monotonic() < deadline, f"could not arm in AUTO: {self.texts[-5:]}"
            if time.monotonic() - last > 1.0:
                last = time.monotonic()
                if not self.armed:
                    self.m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                if self.mode != AUTO:
                    self.m.mav.command_long_send(1, 1, 176, 0, 1, AUTO, 0, 0, 0, 0, 0)
            self.pump()

    def close(self) -> None:
        self.m.close()


def _ship_track(truth: Path) -> tuple[list[float], list[tuple[float, float]]]:
    rows = [json.loads(line) for line in truth.read_text().splitlines()[1:]]
    return [r["clock_s"] for r in rows], [tuple(r["ships"]["ship"][:2]) for r in rows]


def _ship_at(times, positions, t: float) -> tuple[float, float] | None:
    """The ship's true position at boot time t: constant velocity between report rounds."""
    k = bisect.bisect_right(times, t) - 1
    if k < 0:
        return None
    if k + 1 >= len(times):
        k = len(times) - 2
        if k < 0:
            return positions[0]
    t0, t1 = times[k], times[k + 1]
    (n0, e0), (n1, e1) = positions[k], positions[k + 1]
    a = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    return n0 + a * (n1 - n0), e0 + a * (e1 - e0)


def run_encounter(tmp: Path, instance: int, with_ais: bool, gcs_all_streams_after_s: float | None = None) -> dict:
    """One run; the GCS asks for all streams from the start, or only ``gcs_all_streams_after_s`` after AUTO
    (before that just the fix and EKF status it needs, so the companion gets AIS_VESSEL until then)."""
    (tmp / "boat-ais.parm").write_text(BOAT_PARM)
    ais_port = free_port()
    base = 5760 + 10 * instance
    logs = {n: open(tmp / f"{n}.log", "w") for n in ("bridge", "sitl", "companion")}
    env = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}
    procs = []
    gcs = None
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "sim_bridge", str(SCENARIO), "--traffic-only",
             f"--home={HOME.lat_deg},{HOME.lon_deg}", "--ais-port", str(ais_port),
             "--clock-from", f"tcp:127.0.0.1:{base + 3}", "--start", "auto", "--truth", str(tmp / "truth.jsonl")],
            cwd=REPO, env=env, stdout=logs["bridge"], stderr=subprocess.STDOUT))
        deadline = time.monotonic() + 30
        while True:                                    # SITL's tcpclient connects once: the server first
            try:
                socket.create_connection(("127.0.0.1", ais_port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "traffic server never came up"
                time.sleep(0.1)
        procs.append(subprocess.Popen(
            [str(BIN), "--model", "motorboat", "--speedup", str(SPEEDUP), "-I", str(instance),
             f"--home={HOME.lat_deg},{HOME.lon_deg},0,0", "-w",
             "--defaults", ",".join(str(p) for p in (DEFAULT_PARAMS / "rover.parm", DEFAULT_PARAMS / "motorboat.parm",
                                                    tmp / "boat-ais.parm")),
             f"--serial5=tcpclient:127.0.0.1:{ais_port}"],
            cwd=tmp, stdout=logs["sitl"], stderr=subprocess.STDOUT))
        gcs = Gcs(base)
        late = gcs_all_streams_after_s is not None
        if late:
            for msg_id, hz in ((33, 10.0), (193, 2.0), (0, 1.0)):   # GLOBAL_POSITION_INT, EKF_STATUS_REPORT, HEARTBEAT
                gcs.m.mav.command_long_send(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        else:
            gcs.all_streams()
        cmd = [sys.executable, "-m", "companion", "--connect", f"tcp:127.0.0.1:{base + 2}", "--config", str(CONFIG),
               "--disc-radius-m", str(OWN_DISC_M), "--hull-radius-m", str(OWN_HULL_M), "--name", "boat",
               "--stats", str(tmp / "stats.json")]
        if with_ais:
            cmd += ["--ais", f"tcp:127.0.0.1:{ais_port}"]
        companion = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=logs["companion"], stderr=subprocess.STDOUT)
        procs.append(companion)
        gcs.until(lambda: gcs.ekf_ok, 120, "the EKF")
        # The scenario starts at AUTO: not before the companion is up. Its start (imports, kernels) took 20-26 s
        # of wall clock on a loaded machine, 160-210 s of this 8x autopilot's time: the encounter was over (or
        # half over: a takeover at 15 m, -18 m) before it first heard the ship, the AIS_VESSEL starvation warning
        # beside it a symptom. It sends HEARTBEAT only once its kernels are ready and its link is up.
        gcs.until(lambda: gcs.companion_seen, 180, "the companion's HEARTBEAT")
        gcs.upload_mission(GOAL_NORTH_M)
        if not late:
            gcs.all_streams()
        gcs.arm_and_auto()
        t_auto = gcs.boot_s
        if late:
            gcs.until(lambda: gcs.boot_s > t_auto + gcs_all_streams_after_s, 120, "the GCS's late start")
            gcs.all_streams()
        # sail until the waypoint is reached, or 200 s of autopilot time after AUTO
        gcs.until(lambda: 1 in gcs.reached or gcs.boot_s > t_auto + 200, 300, "the mission's end")
        companion.send_signal(signal.SIGTERM)
        companion.wait(timeout=30)
    finally:
        if gcs is not None:
            gcs.close()
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()
    stats = json.loads((tmp / "stats.json").read_text())
    times, ship = _ship_track(tmp / "truth.jsonl")
    dist = []
    for t, n, e in gcs.own:
        s = _ship_at(times, ship, t)
        if s is not None and t >= times[0]:
            dist.append((t, math.hypot(n - s[0], e - s[1])))
    least_t, least = min(dist, key=lambda x: x[1])
    changes = gcs.modes
    takeovers = [t for (t0, a), (t, b) in zip(changes, changes[1:]) if a == AUTO and b == GUIDED]
    handbacks = [t for (t0, a), (t, b) in zip(changes, changes[1:]) if a == GUIDED and b == AUTO]
    sep_at = {t: d - OWN_DISC_M - SHIP_DISC_M for t, d in dist}
    near_handbacks = [t for t in handbacks
                      if (d := min(((abs(tt - t), s) for tt, s in sep_at.items()), default=(0, math.inf))[1]) <= D_CR_M]
    ident = f"mmsi:{SHIP_MMSI}"
    figures = {
        "case": ("with --ais" if with_ais else "AIS_VESSEL only")
        + (f", GCS all streams from AUTO + {gcs_all_streams_after_s:g} s" if gcs_all_streams_after_s else
           ", GCS all streams from the start"),
        "least_true_distance_m": round(least, 1), "at_boot_s": round(least_t, 1),
        "least_true_disc_separation_m": round(least - OWN_DISC_M - SHIP_DISC_M, 1),
        "takeovers": len(takeovers), "handbacks": len(handbacks), "handbacks_while_near": len(near_handbacks),
        "contact_tracked_s": round(stats["ais"]["tracked_s"].get(ident, 0.0), 1),
        "ship_reported_s": round(min(times[-1], stats["last_control_s"] or 0.0) - times[0], 1),
        "contact_lost": stats["ais"]["lost"].get(ident, 0),
        "starvation": stats["ais"]["starvation"],
        "gcs_ais_vessel": gcs.ais_vessel,
        "companion_ais_vessel": stats["link"]["received"].get("AIS_VESSEL", 0),
        "duplicates": stats["ais"]["duplicates"],
        "reached": 1 in gcs.reached, "texts": [x for _, x in gcs.texts if x.startswith("COLAV")],
    }
    (tmp / "ais_ardupilot.json").write_text(json.dumps(figures, indent=1))
    print(json.dumps(figures, indent=1))
    return figures


def _instance(first: int) -> int:
    for i in range(first, 30):
        if _instance_free(i):
            return i
    pytest.skip("no free SITL instance in 20..29")


def test_that_with_direct_ais_the_ship_is_tracked_throughout_and_the_encounter_passes(tmp_path):
    f = run_encounter(tmp_path, _instance(20), with_ais=True)
    assert f["least_true_disc_separation_m"] >= 0.0, f
    assert f["takeovers"] >= 1 and f["handbacks"] == f["takeovers"], f
    assert f["contact_lost"] == 0, f
    # tracked from its first report to the end of the run, within a couple of report periods
    assert f["contact_tracked_s"] >= f["ship_reported_s"] - 6.0, f
    assert f["reached"], f


@pytest.mark.slow   # AP_AIS splits updates between the GCS and the companion as it pleases: in two loaded
                    # clean-clone rehearsals the companion was thinned, not starved (0 events); passes alone
def test_that_without_direct_ais_a_starved_contact_is_reported_and_held_and_auto_not_handed_back_while_near(
        tmp_path):
    """The issue's sequence: the companion tracks the ship from AIS_VESSEL, then a GCS asks for all streams."""
    f = run_encounter(tmp_path, _instance(21), with_ais=False, gcs_all_streams_after_s=20.0)
    assert f["companion_ais_vessel"] >= 1, f                   # it had the ship before the GCS took the feed
    assert f["starvation"]["events"] >= 1, f
    assert "COLAV AIS_VESSEL starved: MMSI 503000101" in f["texts"], f
    assert f["handbacks_while_near"] == 0, f


@pytest.mark.slow
def test_that_without_direct_ais_and_a_gcs_from_the_start_the_companion_says_what_it_misses(tmp_path):
    """The GCS asks first from the start: if it wins every AIS update the companion never has a contact, so
    all it can say is that AIS_VESSEL is quiet while the autopilot has AIS (the encounter is then not
    avoided); if it wins only some, the silences are reported; if it wins none (the companion, up before the
    traffic starts, asks AIS_VESSEL at 10 Hz too: 0 of 74 to the GCS in one run), there is nothing to miss."""
    f = run_encounter(tmp_path, _instance(22), with_ais=False)
    # Which channel wins each update varies from run to run (0 of 71 in one run, 25 of 77 in another).
    if f["companion_ais_vessel"] == 0:     # nothing to miss: only the quiet notice can be said
        assert f["gcs_ais_vessel"] > 0, f
        assert f["starvation"]["quiet_events"] >= 1, f
        assert any(t.startswith("COLAV no AIS_VESSEL in 60 s") for t in f["texts"]), f
    elif f["gcs_ais_vessel"] == 0:         # the companion had every update: nothing said, the encounter passed
        assert f["starvation"]["events"] == 0 and f["starvation"]["quiet_events"] == 0, f
        assert f["least_true_disc_separation_m"] >= 0.0 and f["handbacks"] == f["takeovers"], f
    else:                                  # a thinned feed: its silences are reported, no hand-back while near
        assert f["starvation"]["events"] >= 1, f
        assert f["handbacks_while_near"] == 0, f
