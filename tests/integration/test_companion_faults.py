"""Start-up and autopilot faults, each against a real companion process over a real TCP socket
(issue 9 item 5): started before the autopilot, an autopilot reboot, GPS lost while heartbeats go
on, and an exception inside the pilot step. The fake autopilot is tools.companion_bench's ArduRover-
like TCP server; every assertion waits on events and counts, with generous timeouts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import companion.link  # noqa: F401
from pymavlink.dialects.v20 import all as mavlink

from companion import geodesy
from tests.polling import wait_for
from tools.companion_bench import FakeAutopilot
from tools.sitl import free_port, spawn, stop_all

pytestmark = pytest.mark.integration
GOAL = geodesy.ned_to_geodetic(100.0, 0.0, geodesy.DEFAULT_HOME)
INJECT_PILOT_ERRORS = """
import sys
import companion.node.loop as loop
real, calls = loop.pilot_step, [0]
def flaky(*args, **kwargs):
    calls[0] += 1
    if 10 <= calls[0] < 30:
        raise FloatingPointError("injected fault")
    return real(*args, **kwargs)
loop.pilot_step = flaky
from companion.__main__ import main
sys.exit(main(sys.argv[1:]))
"""


def start_companion(tmp_path: Path, port: int, *, inject: str | None = None, guided_always: bool = True,
                    extra: tuple[str, ...] = ()) -> subprocess.Popen:
    args = ["--connect", f"tcp:127.0.0.1:{port}", "--target-system", "1", *(["--guided-always"] * guided_always),
            f"--goal={GOAL[0]},{GOAL[1]}", "--stats", str(tmp_path / "stats.json"), *extra]
    cmd = [sys.executable, "-c", inject, *args] if inject else [sys.executable, "-m", "companion", *args]
    return spawn(cmd, tmp_path / "companion.log")


class Autopilot(FakeAutopilot):
    """The fake autopilot, driven at 10 Hz of its own clock, 4x the wall clock."""

    def __init__(self, port: int = 0):
        super().__init__(port=port)
        self.t_s = 1.0
        self._next_hb = 0.0
        self.mode = 15                      # GUIDED; DO_SET_MODE from the companion is obeyed
        self._seen = 0
        self.mission: dict[int, tuple[float, float]] | None = None   # seq -> (north, east) m; None: no mission
        self.mission_seq = 1

    def heartbeat(self, mode: int | None = None, armed: bool = True):
        return super().heartbeat(self.mode if mode is None else mode, armed)

    def obey(self) -> None:
        """Take the companion's DO_SET_MODE, and say so in a HEARTBEAT, as ArduRover does; answer its
        mission requests when there is a mission."""
        for m in self.received[self._seen:]:
            if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.mode = int(m.param2)
                self.send(self.heartbeat())
            elif self.mission is not None and m.get_type() == "MISSION_REQUEST_LIST" and m.mission_type == 0:
                self.send(self.mav.mission_count_encode(255, 196, len(self.mission) + 1, 0))
            elif self.mission is not None and m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") \
                    and m.seq in self.mission:
                lat, lon = geodesy.ned_to_geodetic(*self.mission[m.seq], geodesy.DEFAULT_HOME)
                self.send(self.mav.mission_item_int_encode(255, 196, m.seq, 6, 16, int(m.seq == self.mission_seq), 1,
                                                           0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0))
        self._seen = len(self.received)

    def boot(self) -> None:
        self.accept(timeout_s=60.0)
        self.send(self.heartbeat())
        self.send(self.home())

    def sail(self, seconds: float, gps_fix_type: int | None = None, fixes: bool = True, rate_hz: float = 10.0,
             extra=lambda: [], obey: bool = False) -> None:
        """``seconds`` of autopilot time: heartbeats at 1 Hz wall, ATTITUDE + GLOBAL_POSITION_INT at
        ``rate_hz``, ``extra()`` messages every 0.1 s; the autopilot clock runs 4x the wall clock."""
        every = max(1, int(round(10.0 / rate_hz)))
        for k in range(int(round(seconds * 10))):
            now = time.monotonic()
            if now >= self._next_hb:
                self._next_hb = now + 1.0
                self.send(self.heartbeat())
            if gps_fix_type is not None:
                self.send(self.mav.gps_raw_int_encode(int(self.t_s * 1e6), gps_fix_type, 0, 0, 0, 0, 0, 0, 0, 12))
            for m in extra():
                self.send(m)
            if self.mission is not None and k % 5 == 0:            # MISSION_CURRENT at 2 Hz, as streamed
                self.send(self.mav.mission_current_encode(self.mission_seq, len(self.mission), 0, 0))
            if fixes and k % every == 0:
                self.send(self.attitude(self.t_s))
                self.send(self.fix(self.t_s, 0.0, 0.0))
            self.t_s += 0.1
            time.sleep(0.025)
            self.poll()
            if obey:
                self.obey()

    def sail_until(self, cond, timeout_s: float, **sail_kw) -> bool:
        """Sail in 0.5 s chunks of autopilot time until ``cond()`` (the companion may start slowly here)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.sail(0.5, **sail_kw)
            if cond():
                return True
        return bool(cond())

    def of(self, msg_type: str, since: int = 0) -> list:
        return [m for m in self.received[since:] if m.get_type() == msg_type]

    def texts(self) -> list[str]:
        return [m.text for m in self.of("STATUSTEXT")]


def finish(comp: subprocess.Popen, ap: Autopilot, tmp_path: Path) -> tuple[dict, str]:
    """Stop the companion (SIGTERM); its stats and log."""
    stop_all([comp])
    ap.close()
    return json.loads((tmp_path / "stats.json").read_text()), (tmp_path / "companion.log").read_text()


def test_that_a_companion_started_before_the_autopilot_retries_with_backoff_says_so_and_connects(tmp_path):
    port = free_port()
    comp = start_companion(tmp_path, port)
    log = tmp_path / "companion.log"
    ap = None
    try:
        assert wait_for(lambda: log.read_text().count("Connection refused") >= 2, 60.0), log.read_text()
        assert comp.poll() is None                                  # it waits; it does not exit
        ap = Autopilot(port)
        ap.boot()
        ap.sail(1.5)
        assert wait_for(lambda: (ap.poll() or True) and len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 5, 30.0)
    finally:
        if ap is None:
            stop_all([comp])
        else:
            st, text = finish(comp, ap, tmp_path)
    assert "retrying in 0.5 s" in text and "retrying in 1 s" in text and f"connected to tcp:127.0.0.1:{port}" in text
    assert st["link"]["connect_failures"] >= 2 and st["link"]["connects"] == 1


def test_that_an_autopilot_reboot_restarts_the_time_base_and_commanding_resumes(tmp_path):
    ap = Autopilot()
    comp = start_companion(tmp_path, ap.port)
    try:
        ap.boot()
        ap.t_s = 500.0
        assert ap.sail_until(lambda: len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 10, 30.0)   # the fence answer first
        before = len(ap.received)
        ap.t_s = 0.1                                                 # rebooted: time_boot_ms from 0
        ap.sail(2.5)
        new_clock = lambda: [m for m in ap.of("SET_POSITION_TARGET_LOCAL_NED", before) if m.time_boot_ms < 3000]  # noqa: E731
        assert wait_for(lambda: (ap.poll() or True) and len(new_clock()) >= 15, 30.0)
        intervals = [m for m in ap.of("COMMAND_LONG", before) if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    finally:
        st, text = finish(comp, ap, tmp_path)
    assert len(intervals) >= 6                                       # streams asked for again
    assert "COLAV autopilot rebooted: tracks cleared" in ap.texts() and "reboot" in text
    assert st["counters"]["autopilot_reboots"] == 1 and st["link_losses"] == 0


def test_that_a_lost_gps_fix_stops_commanding_and_is_reported_in_statustext_and_stats(tmp_path):
    ap = Autopilot()
    comp = start_companion(tmp_path, ap.port)
    try:
        ap.boot()
        assert ap.sail_until(lambda: len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 10, 30.0, gps_fix_type=3)
        lost_ms = round(ap.t_s * 1000)
        ap.sail(2.5, gps_fix_type=1)                                  # heartbeats and fixes go on
        back_ms = round(ap.t_s * 1000)
        ap.sail(2.0, gps_fix_type=3)
        assert wait_for(lambda: (ap.poll() or True) and "COLAV position back: commanding resumes" in ap.texts(), 30.0)
        assert wait_for(lambda: (ap.poll() or True) and len([m for m in ap.of("SET_POSITION_TARGET_LOCAL_NED")
                                                             if m.time_boot_ms >= back_ms]) >= 5, 30.0)
        targets = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    finally:
        st, text = finish(comp, ap, tmp_path)
    assert not [m for m in targets if lost_ms <= m.time_boot_ms < back_ms]   # none for a fix without GPS
    assert "COLAV position lost: GPS fix type 1" in ap.texts()
    assert st["counters"]["position_lost"] == 1 and st["counters"]["no_position"] >= 15 and st["position_ok"]
    assert st["link_losses"] == 0 and "own position lost (GPS fix type 1)" in text


def test_that_an_exception_in_the_pilot_step_is_counted_as_a_pilot_error_not_a_decode_error(tmp_path):
    ap = Autopilot()
    comp = start_companion(tmp_path, ap.port, inject=INJECT_PILOT_ERRORS)   # pilot steps 10-29 raise
    try:
        ap.boot()
        assert ap.sail_until(lambda: len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 25, 60.0)
    finally:
        st, text = finish(comp, ap, tmp_path)
    c = st["counters"]
    assert c["pilot_error"] == 20 and not [k for k in c if k.startswith("error.")]
    assert text.count("Traceback") == 1 and "FloatingPointError: injected fault" in text
    assert ap.texts().count("COLAV pilot error: commanding stopped") == 1


# -- issue 13 item 3: the faults that touch the companion ------------------------------------------
def test_that_an_operator_choosing_hold_in_the_middle_of_a_takeover_is_never_overridden(tmp_path):
    ap = Autopilot()
    ap.mode = 10                                               # AUTO: the mission drives
    comp = start_companion(tmp_path, ap.port, guided_always=False)
    contact = lambda: [ap.ais(235012345, 16.0, 0.0)]           # noqa: E731  static, 16 m ahead: colregs band
    try:
        ap.boot()
        assert ap.sail_until(lambda: ap.mode == 15, 60.0, extra=contact, obey=True), "no take-over"
        ap.sail(1.0, extra=contact, obey=True)
        ap.mode = 4                                            # the operator: HOLD, the contact still ahead
        ap.send(ap.heartbeat())
        hold_ms, seen = round(ap.t_s * 1000), len(ap.received)
        ap.sail(4.0, extra=contact, obey=True)
        assert wait_for(lambda: (ap.poll() or True) and "COLAV operator mode 4: not commanding" in ap.texts(), 30.0)
        ap.sail(2.0, extra=contact, obey=True)
    finally:
        st, text = finish(comp, ap, tmp_path)
    late = [m for m in ap.of("SET_POSITION_TARGET_LOCAL_NED") if m.time_boot_ms > hold_ms + 500]
    modes = [m.param2 for m in ap.of("COMMAND_LONG", seen) if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert ap.mode == 4 and modes == [] and late == []         # HOLD kept: no mode request, no setpoint
    assert st["counters"]["operator_took_over"] == 1 and st["counters"]["no_takeover_in_operator_mode"] >= 20


def test_that_telemetry_at_1_hz_keeps_a_command_per_fix_going_and_is_said(tmp_path):
    ap = Autopilot()
    comp = start_companion(tmp_path, ap.port)
    try:
        ap.boot()
        ap.sail(15.0, rate_hz=1.0)      # the clock is confirmed by the 5th fix (autopilot_clock): 11 commands
        assert wait_for(lambda: (ap.poll() or True) and len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 10, 30.0)
    finally:
        st, text = finish(comp, ap, tmp_path)
    targets = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    assert {m.time_boot_ms % 1000 for m in targets} == {0}      # one per 1 Hz fix, stamped with its time
    assert all(m.vx > 0.05 and abs(m.vy) < 1e-6 for m in targets[2:])   # still heading for the goal
    assert "COLAV telemetry slow: fix gap 1.0 s" in ap.texts()
    assert st["position_ok"] and st["link_losses"] == 0 and st["counters"]["telemetry_gaps"] >= 9


WALL_CLOCK_JUMP = """
import sys, threading, time
real_time, t0 = time.time, time.monotonic()
time.time = lambda: real_time() + (-3600.0 if time.monotonic() - t0 > 4.0 else 0.0)   # back 1 h after 4 s
from companion.__main__ import main
sys.exit(main(sys.argv[1:]))
"""


def test_that_a_wall_clock_jump_changes_nothing_on_a_signed_link(tmp_path):
    import hashlib
    key = hashlib.sha256(b"wall clock jump").digest()
    key_file = tmp_path / "k.key"
    key_file.write_bytes(key)
    os.chmod(key_file, 0o600)
    ap = Autopilot()
    for mav in (ap.mav, ap.parser):                            # the autopilot signs, and checks what it gets
        mav.signing.secret_key = key
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    ap.mav.signing.sign_outgoing = True
    comp = start_companion(tmp_path, ap.port, inject=WALL_CLOCK_JUMP, extra=("--signing-key", str(key_file)))
    try:
        ap.boot()
        ap.sail(4.0)
        assert wait_for(lambda: (ap.poll() or True) and len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 10, 30.0)
        before = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))
        ap.sail(30.0)                                          # the child's clock jumps back in here (7.5 s wall)
    finally:
        st, text = finish(comp, ap, tmp_path)
    targets = ap.of("SET_POSITION_TARGET_LOCAL_NED")
    assert before >= 10 and len(targets) - before >= 100        # commanding never paused
    assert ap.parser.signing.badsig_count == 0 and ap.parser.signing.reject_count == 0
    assert st["link_losses"] == 0 and st["signing"]["good"] > 100 and st["signing"]["replayed"] == 0


def ardurover_binary() -> Path | None:
    """$ARDUROVER, else ../shared/ardupilot/bin/ardurover beside the repository (as in CI)."""
    from companion.config import REPO_ROOT
    env = os.environ.get("ARDUROVER")
    path = Path(env) if env else REPO_ROOT.parent / "shared" / "ardupilot" / "bin" / "ardurover"
    return path if path.is_file() else None


def test_that_a_companion_started_before_real_ardurover_sitl_waits_and_then_hears_it(tmp_path):
    binary = ardurover_binary()
    if binary is None:
        pytest.skip("real ArduRover SITL not found: set ARDUROVER or put it at ../shared/ardupilot/bin/ardurover")
    instance = 30                                         # the node helper's -I block (30..39)
    port = 5760 + 10 * instance                           # SERIAL0; SITL waits for a client here
    params = binary.parent.parent / "default_params"
    comp = start_companion(tmp_path, port)
    log = tmp_path / "companion.log"
    procs = [comp]
    try:
        assert wait_for(lambda: "Connection refused" in log.read_text(), 60.0), log.read_text()
        procs.append(spawn([str(binary), "--model", "motorboat", "--speedup", "1", "-I", str(instance),
                            "--home=-35.363261,149.165230,584,353", "-w",
                            "--defaults", f"{params / 'rover.parm'},{params / 'motorboat.parm'}"],
                           tmp_path / "ardurover.log", cwd=tmp_path))
        # its HEARTBEAT: booting (INITIALISING, 16), then MANUAL (0)
        assert wait_for(lambda: "autopilot mode 16 -> 0" in log.read_text(), 30.0), log.read_text()
    finally:
        stop_all(procs)
    st = json.loads((tmp_path / "stats.json").read_text())
    text = log.read_text()
    assert "retrying in" in text and f"connected to tcp:127.0.0.1:{port}" in text
    assert st["link"]["connect_failures"] >= 1 and st["link"]["connects"] == 1
    assert st["link"]["received"]["HEARTBEAT"] >= 1 and st["target_system"] == 1


def test_that_a_mission_changed_in_the_middle_of_an_encounter_is_taken_and_avoidance_goes_on(tmp_path):
    # Expected: the new goal is read and steered for at once (the old one holds while it is read, so
    # commanding never pauses), the take-over stays, and nothing is handed back while the contact is in band.
    ap = Autopilot()
    ap.mode = 10                                               # AUTO, a mission 100 m north
    ap.mission = {1: (100.0, 0.0)}
    comp = start_companion(tmp_path, ap.port, guided_always=False)
    contact = lambda: [ap.ais(235012345, 16.0, 0.0)]           # noqa: E731  static, 16 m ahead: colregs band
    try:
        ap.boot()
        assert ap.sail_until(lambda: ap.mode == 15 and ap.of("MISSION_REQUEST_INT"), 60.0, extra=contact,
                             obey=True), "no take-over, or the mission item was not read"
        ap.sail(1.0, extra=contact, obey=True)
        before = ap.of("SET_POSITION_TARGET_LOCAL_NED")[-5:]
        changed_ms, seen = round(ap.t_s * 1000), len(ap.received)
        ap.mission = {1: (0.0, -100.0), 2: (-100.0, -100.0)}    # a GCS uploads a new mission: 100 m west first
        assert ap.sail_until(lambda: [m for m in ap.of("MISSION_REQUEST_INT", seen) if m.seq == 1], 60.0,
                             extra=contact, obey=True), "the new mission was not read"
        ap.sail(3.0, extra=contact, obey=True)
    finally:
        st, text = finish(comp, ap, tmp_path)
    after = [m for m in ap.of("SET_POSITION_TARGET_LOCAL_NED", seen) if m.time_boot_ms > changed_ms + 1500]
    gap_ms = max(b.time_boot_ms - a.time_boot_ms for a, b in zip(ap.of("SET_POSITION_TARGET_LOCAL_NED", seen),
                                                                 ap.of("SET_POSITION_TARGET_LOCAL_NED", seen)[1:]))
    modes = [m.param2 for m in ap.of("COMMAND_LONG", seen) if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert all(m.vy >= -0.05 for m in before)                  # before: not heading west
    assert len(after) >= 10 and sum(m.vy for m in after) / len(after) < -0.2   # after: the new goal, west
    assert gap_ms <= 300                                       # commanding never paused for the change
    assert ap.mode == 15 and modes == []                       # in band: the take-over stays, no hand-back
    assert st["counters"]["mission_goal_changes"] == 1 and "the mission changed (total 2)" in text
    assert not [c for c in st["mode_changes"] if c[1] == "free"]   # avoidance went on throughout


@pytest.mark.slow   # ~20 s wall here (40 s of autopilot time at 4x): over the default suite's budget
def test_that_an_ais_feed_that_stops_ages_the_track_grows_its_disc_then_drops_it_and_says_so(tmp_path):
    # Expected: while silent the contact's prediction goes on and its disc grows with the uncertainty
    # (COLAV_SEP, the least disc separation, falls for a contact that does not move); after
    # [tracking] expiry_s (30 s) of autopilot time it is dropped, said in a STATUSTEXT, and counted.
    ap = Autopilot()
    comp = start_companion(tmp_path, ap.port)
    contact = lambda: [ap.ais(235012345, 0.0, 50.0)]           # noqa: E731  static, 50 m abeam: out of band
    try:
        ap.boot()
        assert ap.sail_until(lambda: len(ap.of("NAMED_VALUE_FLOAT")) >= 4, 60.0, extra=contact)
        ap.sail(2.0, extra=contact)
        silent_ms = round(ap.t_s * 1000)                       # the AIS feed stops here; telemetry goes on
        ap.sail(36.0)
        assert wait_for(lambda: (ap.poll() or True) and any("dropped" in t for t in ap.texts()), 30.0)
        ap.sail(4.0)
    finally:
        st, text = finish(comp, ap, tmp_path)
    seps = [(m.time_boot_ms, m.value) for m in ap.of("NAMED_VALUE_FLOAT") if m.name.startswith("COLAV_SEP")]
    heard = [v for t, v in seps if t <= silent_ms]
    silent = [(t, v) for t, v in seps if t > silent_ms + 1000]
    assert heard and 40.0 < heard[-1] < 46.0                  # 50 m less both discs
    aged = [v for t, v in silent if t < silent_ms + 29_000]
    assert len(aged) >= 20 and all(b <= a + 1e-3 for a, b in zip(aged, aged[1:]))   # never grows back
    assert aged[-1] < heard[-1] - 5.0                          # the disc grew by metres while silent
    drop = "COLAV MMSI 235012345 not heard 30 s: dropped"
    assert ap.texts().count(drop) == 1 and "contact mmsi:235012345 not heard for 30 s: dropped" in text
    assert not [t for t, v in silent if t > silent_ms + 31_500]   # nothing left to be near: no COLAV_SEP
    assert st["tracker"]["expired"] == 1 and st["position_ok"]
