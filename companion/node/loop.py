"""The companion's real-time loop: MAVLink in, own-ship state and traffic tracks, the pilot, commands out.

Each piece is its own module: receive dispatch (dispatch.py), the link watchdog (watchdog.py),
own ship and its origin (own_ship.py), the autopilot's clock and the control schedule
(autopilot_clock.py), the mission (mission.py), when to take over and hand back (takeover.py),
what is sent (output.py) and the stats (node_stats.py). :class:`Node` wires them together.

Clocks: dynamics and tracks run on the autopilot's ``time_boot_ms``; the watchdog, heartbeats and
request retries run on the wall clock (a silent link does not advance the autopilot's time).
A pilot step runs each time own-ship telemetry advances the autopilot clock by one control period
(``[link] control_rate_hz``), and every step sends one command while the link is up.
"""

from __future__ import annotations

import companion.link  # noqa: F401  (MAVLINK20=1 before pymavlink)

import dataclasses
import json
import math
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import all as mavlink

from companion.link import decode, encode
from companion.link.connection import Link
from companion.node import takeover
from companion.node.ais_feeds import AUTOPILOT, DIRECT, AisFeeds
from companion.node.autopilot_clock import CONFIRM_FRAMES, JUMP_AHEAD_S, AutopilotClock
from companion.node.dispatch import Dispatcher
from companion.node.mission import Mission
from companion.node.node_stats import NodeStats
from companion.node.options import NodeOptions
from companion.node.output import SEVERITY, Output, contact_name, mode_text
from companion.node.own_ship import OwnShip
from companion.node.position_watch import PositionWatch
from companion.node.static_world import StaticWorld
from companion.node.watchdog import LinkWatchdog
from companion.geometry import body_to_ned, wrap_pi
from companion.guided_turn import GuidedTurn
from companion.obstacle import disc_separation_m
from companion.pilot import PilotMemory, PilotOutput, PilotParams, pilot_step
from companion.settings import CompanionSettings
from companion.tracking import Tracker
from companion.vessel import VesselConfig

TELEMETRY = (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
             mavlink.MAVLINK_MSG_ID_ATTITUDE)
HEALTH = (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT)
HEALTH_RATE_HZ = 2.0


class Node:
    """One vessel's companion around a :class:`Link`. ``clock`` is the wall clock (monotonic s)."""

    def __init__(self, link: Link, settings: CompanionSettings, vessel: VesselConfig, options: NodeOptions, *,
                 clock: Callable[[], float] = time.monotonic, log: Callable[[str], None] | None = None,
                 recorder=None, ais_inputs: Sequence = ()):
        if settings.guidance.form != "decentralized":
            raise ValueError(f"[guidance] form = {settings.guidance.form!r}: a node steers one boat (decentralized only)")
        self.link, self.settings, self.vessel, self.options = link, settings, vessel, options
        self.ls = settings.link
        self.clock = clock
        self.log = log or (lambda text: print(f"[companion {options.name}] {text}", file=sys.stderr, flush=True))
        self.recorder = recorder
        self.params = PilotParams.build(settings, vessel, disc_radius_m=options.disc_radius_m,
                                        hull_radius_m=options.hull_radius_m)
        self.memory = PilotMemory()
        self.tracker = Tracker(settings.tracking)
        self.stats = NodeStats()
        self.own = OwnShip()
        self.autopilot_clock = AutopilotClock(self.ls.control_rate_hz)
        self.mission = Mission()
        self.static = StaticWorld(options.hazards_path, log=self.log)   # fence + charted hazards, the route
        self.ais = AisFeeds(self.ls, settings.tracking, ais_inputs)   # direct NMEA (--ais) beside AIS_VESSEL
        self.watchdog = LinkWatchdog(self.ls.heartbeat_timeout_s, options.target_system)
        self.output = Output(link, self.ls.command_retry_s, clock)
        self.guided_turn = GuidedTurn(settings.guided_turn)   # targets far off the bow asked in steps
        self.approach = False              # [link] final_approach_m: the goal is the autopilot's position target
        self._approach_sent_at = -float("inf")   # wall clock of the last position target sent
        self._approach_confirmed = False   # the autopilot reported it (POSITION_TARGET_GLOBAL_INT in GUIDED)
        self.position = PositionWatch(self.ls.position_timeout_s)
        self.position_problem: str | None = None    # why commanding is held (own position not usable)
        self._position_was_ok = False
        self._pilot_failing = False
        self.resume_mode: int | None = None       # the mode to hand back after avoiding (guided output)
        self.operator_mode: int | None = None     # the operator took the helm in this mode: hands off
        self.last_output: PilotOutput | None = None
        self._next_heartbeat = -float("inf")
        self._telemetry_asked_at: float | None = None
        self._goal_key, self._goal_ned = None, (0.0, 0.0)   # goal_ned_m's last conversion
        self._peer_disc = self.ls.peer_disc_radius_m or options.disc_radius_m
        self._peer_hull = self.ls.peer_hull_radius_m or options.hull_radius_m
        self.dispatcher = Dispatcher({
            "HEARTBEAT": self._on_heartbeat, "GLOBAL_POSITION_INT": self._on_global_position,
            "LOCAL_POSITION_NED": self._on_local_position, "ATTITUDE": self._on_attitude,
            "HOME_POSITION": self._on_home, "AIS_VESSEL": self._on_ais, "MISSION_CURRENT": self._on_mission_current,
            "MISSION_COUNT": self._on_mission_count, "MISSION_ITEM_INT": self._on_mission_item,
            "GPS_RAW_INT": lambda m: self.position.on_gps_raw(m.fix_type, self.clock()),
            "EKF_STATUS_REPORT": lambda m: self.position.on_ekf_status(m.flags, self.clock()),
            "SYSTEM_TIME": self._on_system_time, "PARAM_VALUE": self._on_param_value,
            "POSITION_TARGET_GLOBAL_INT": self._on_position_target,
        }, self._on_peer, count=self.stats.count, log=self.log)

    # -- views of the pieces' state ------------------------------------------------------------
    @property
    def target_system(self) -> int | None:
        return self.watchdog.target_system

    @property
    def link_ok(self) -> bool:
        return self.watchdog.ok

    @property
    def autopilot(self) -> decode.Heartbeat | None:
        return self.watchdog.autopilot

    @property
    def t_s(self) -> float | None:
        """Autopilot clock of the newest own-ship message (s)."""
        return self.autopilot_clock.t_s

    # -- receive -------------------------------------------------------------------------------
    def handle(self, msg) -> None:
        """Dispatch one received message; a bad field is counted, never raised."""
        self.dispatcher.route(msg, self.watchdog.target_system)

    def _on_heartbeat(self, msg) -> None:
        ev = self.watchdog.on_heartbeat(decode.decode_heartbeat(msg), self.clock())
        if ev is None:
            return
        if ev.found:
            self.log(f"autopilot is system {self.target_system}")
        if ev.mode_change is not None:
            old, new = ev.mode_change
            self.log(f"autopilot mode {old} -> {new}")
            commanding = self.ls.output == "guided" and (self.ls.guided_always or self.resume_mode is not None)
            if takeover.operator_took_over(old, new, commanding):
                self.operator_mode, self.resume_mode = new, None
                self.stats.count("operator_took_over")
                self.log(f"operator chose mode {new}: not commanding until GUIDED or AUTO")
                self.output.say(mavlink.MAV_SEVERITY_WARNING, f"COLAV operator mode {new}: not commanding")
        if ev.link_up:
            if ev.back:
                self.log("autopilot heartbeat back: commanding resumes")
                self.output.say(mavlink.MAV_SEVERITY_NOTICE, "COLAV link back: commanding resumes")
            self._ask_telemetry()

    def _on_global_position(self, msg) -> None:
        fix = decode.decode_global_position(msg, self.ls)
        step = self.autopilot_clock.advance(fix.t_boot_s)
        if not step.accepted:        # off the clock's series: a forged frame, or a new series not yet confirmed
            return
        if self.own.set_home(fix.lat_deg, fix.lon_deg):
            self.log(f"origin from the first fix {fix.lat_deg:.7f}, {fix.lon_deg:.7f}")
            self.static.set_home(self.own.home)
        previous = self.own.fix
        self.own.fix = fix
        self.position.on_fix(self.clock())
        if previous is not None and 3.0 * self.autopilot_clock.period_s < fix.t_boot_s - previous.t_boot_s < 10.0:
            self._slow_telemetry(fix.t_boot_s - previous.t_boot_s)
        if step.rebooted:
            self._autopilot_rebooted(fix.t_boot_s)
        elif step.jumped:
            self.log(f"autopilot clock jumped ahead to {fix.t_boot_s:.2f} s (confirmed by {CONFIRM_FRAMES} fixes)")
        if step.due:
            self.control_step(self.t_s)

    def _slow_telemetry(self, gap_s: float) -> None:
        """Fixes further apart than three control periods: each step then acts on older data; said once."""
        self.stats.count("telemetry_gaps")
        if self.stats.counters["telemetry_gaps"] == 1:
            self.log(f"own position came {gap_s:.1f} s after the last: control runs at the telemetry's rate")
            if self.link_ok:
                self.output.say(mavlink.MAV_SEVERITY_WARNING, f"COLAV telemetry slow: fix gap {gap_s:.1f} s")

    def _autopilot_rebooted(self, t_boot_s: float) -> None:
        """time_boot_ms went back: a new time base. Tracks, the pilot's memory and the mission as
        read are of the old one; the autopilot forgot the message rates we asked for."""
        self.stats.count("autopilot_reboots")
        self.log(f"autopilot clock went back to {t_boot_s:.2f} s ({CONFIRM_FRAMES} fixes in a row, none of the old "
                 "clock): a reboot; tracks, pilot memory and mission cleared")
        self.tracker.clear()           # its counters go on: nothing lost from the stats
        self.ais.clock_restarted(self.settings.tracking)
        self.memory = PilotMemory()
        self.mission = Mission()
        self.static.restart()
        self.output.clock_restarted()
        self.stats.clock_restarted()
        if self.link_ok:
            self.output.say(mavlink.MAV_SEVERITY_WARNING, "COLAV autopilot rebooted: tracks cleared")
            self._ask_telemetry()

    def _on_local_position(self, msg) -> None:
        self.own.local = decode.decode_local_position(msg, self.ls)

    def _on_attitude(self, msg) -> None:
        self.own.attitude = decode.decode_attitude(msg)

    def _on_home(self, msg) -> None:
        lat, lon = decode.decode_home(msg)
        if self.own.set_home(lat, lon):
            self.log(f"origin from HOME_POSITION {lat:.7f}, {lon:.7f}")
            self.static.set_home(self.own.home)

    def _on_ais(self, msg) -> None:
        self.on_ais_contact(decode.decode_ais_vessel(msg, self.ls), AUTOPILOT)

    def poll_ais(self) -> None:
        """Every report the direct AIS inputs (``--ais``) received, into the tracks."""
        for contact in self.ais.poll(self.t_s):
            self.on_ais_contact(contact, DIRECT)

    def _on_param_value(self, msg) -> None:
        name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        if name.rstrip("\x00") == "AIS_TYPE":
            if self.ais.ais_type is None:
                self.log(f"autopilot AIS_TYPE {int(msg.param_value)}")
            self.ais.ais_type = int(msg.param_value)

    def _ask_ais_type(self) -> None:
        """AIS_TYPE by PARAM_REQUEST_READ until it answers (at most 5 times: an autopilot without AP_AIS never will)."""
        if self.ais.ais_type is not None or self.ais.ais_type_asks >= 5 or not self.link_ok:
            return
        mav, ts = self.link.mav, self.target_system

        def build():
            self.ais.ais_type_asks += 1
            return mav.param_request_read_encode(ts, 1, b"AIS_TYPE", -1)
        self.output.request("ais_type", build)

    def _on_system_time(self, msg) -> None:
        t_boot_s = int(msg.time_boot_ms) * 1e-3
        if self.t_s is not None and abs(t_boot_s - self.t_s) > JUMP_AHEAD_S:   # not on our clock: not believed
            self.stats.count("system_time_off_clock")
            return
        self.ais.on_system_time(int(msg.time_unix_usec), int(msg.time_boot_ms))

    def on_ais_contact(self, contact: decode.AisContact, source: str = AUTOPILOT) -> None:
        """One AIS report, from AIS_VESSEL or the direct feed, into the tracks (on our clock); a ship
        the direct feed hears is not taken from AIS_VESSEL as well (counted duplicates)."""
        if self.own.home is None or self.t_s is None:
            self.stats.count("ais_before_origin")
            return
        if contact.dimensions_clamped:
            self.stats.count("ais_dimensions_clamped")
        if not self.ais.accept(contact.ident, source, self.t_s):
            self.stats.count(f"ais_duplicate.{source}")
            return
        try:
            report = decode.ais_report(contact, self.own.to_ned, self.t_s, self.ls)
        except decode.Rejected as exc:
            self.stats.count(f"rejected.ais_{source}.{exc.field}")
            return
        self.tracker.update(report)

    def _on_peer(self, msg) -> None:
        fix = decode.decode_global_position(msg, self.ls)
        if self.own.home is None or self.t_s is None:
            self.stats.count("peer_before_origin")
            return
        self.tracker.update(decode.peer_report(fix, msg.get_srcSystem(), self.own.to_ned, self.t_s,
                                               self._peer_disc, self._peer_hull, self.ls))

    def _on_mission_current(self, msg) -> None:
        changes = self.mission.changes
        if not self.mission.on_current(int(msg.seq), int(getattr(msg, "total", 0) or 0)):
            return
        if self.mission.changes != changes:
            self.log(f"the mission changed (total {self.mission.total}): reading item {self.mission.goal_seq()}")
        if self.mission.reading:
            self.stats.count("mission_goal_changes")
            self._retry_mission()         # at once: the old goal holds until the new item is read
        if self.memory.mode == "arrived":
            self.memory = PilotMemory()   # a new leg: the pilot's "arrived" is final per goal

    def _on_position_target(self, msg) -> None:
        """ArduRover reports the destination it navigates to; in GUIDED, our final approach's goal confirms it."""
        if not self.approach or self.autopilot is None or self.autopilot.custom_mode != takeover.GUIDED:
            return
        goal = self.mission.goal_latlon_deg(self.options.goal_latlon_deg)
        if (goal is not None and abs(msg.lat_int - round(goal[0] * 1e7)) <= 2
                and abs(msg.lon_int - round(goal[1] * 1e7)) <= 2):
            self._approach_confirmed = True

    def _on_mission_count(self, msg) -> None:
        if int(getattr(msg, "mission_type", 0)) == mavlink.MAV_MISSION_TYPE_FENCE:
            self.static.on_count(int(msg.count))
            return
        self.mission.on_count(int(msg.count))

    def _on_mission_item(self, msg) -> None:
        if int(getattr(msg, "mission_type", 0)) == mavlink.MAV_MISSION_TYPE_FENCE:
            self.static.on_item(msg)
            return
        self.mission.on_item(decode.decode_mission_item(msg))

    # -- control -------------------------------------------------------------------------------
    def goal_ned_m(self) -> np.ndarray | None:
        if self.own.home is None:
            return None
        latlon = self.mission.goal_latlon_deg(self.options.goal_latlon_deg)
        if latlon is None:
            return None
        key = (self.own.home, latlon)
        if self._goal_key != key:    # converted once per goal (and origin), not every cycle
            self._goal_key, self._goal_ned = key, self.own.to_ned(*latlon)
        return np.array(self._goal_ned)

    def control_step(self, t_s: float) -> PilotOutput | None:
        """One pilot step at autopilot time t_s and the command it gives (if the link is up)."""
        state = self.own.state()
        goal = self.goal_ned_m()
        if state is None or goal is None:
            if goal is None:
                self._retry_mission()
            self.stats.count("no_state" if state is None else "no_goal")
            return None
        if self._check_position(self.clock()):
            self.stats.count("no_position")
            return None
        if self.static.reading_fence:   # the autopilot's fence is on its way: do not steer without it
            self.stats.count("reading_fence")
            return None
        wall0 = time.perf_counter()
        eta, nu = state
        self.tracker.set_own(eta[:2], body_to_ned(nu[:2], eta[2]), self.options.disc_radius_m,   # the cap's ranking,
                             self.options.hull_radius_m, t_s)                                  # inside-hull refusal
        obstacles = self.tracker.obstacles_at(t_s)
        last_s = self.tracker.last_reports_s()
        g, expiry_s = self.settings.guidance, self.settings.tracking.expiry_s
        own_ne, band_m = (float(eta[0]), float(eta[1])), g.d_cr_m + g.hysteresis_m   # once, not per contact
        # a contact lost in the band is held, not dropped: the band is asked of the contacts silent past expiry_s
        # only, the one question expire's keep and ais.account ask of it (not 20 separations a cycle for none)
        in_band = {ob.ident for ob in obstacles if t_s - last_s[ob.ident] > expiry_s
                   and disc_separation_m(own_ne, self.options.disc_radius_m, ob.pos_ned_m, ob.disc_radius_m) <= band_m}
        gone = set(self.tracker.expire(t_s, keep=in_band))
        for ident in sorted(gone):
            self.log(f"contact {ident} not heard for {self.settings.tracking.expiry_s:g} s: dropped")
        if gone and self.link_ok:     # one line per cycle, however many went (a flood must not flood STATUSTEXT)
            what = contact_name(min(gone)) if len(gone) == 1 else f"{len(gone)} contacts"
            self.output.say(mavlink.MAV_SEVERITY_INFO,
                            f"COLAV {what} not heard {self.settings.tracking.expiry_s:g} s: dropped")
        if gone:
            obstacles = [ob for ob in obstacles if ob.ident not in gone]
            last_s = {i: v for i, v in last_s.items() if i not in gone}
        for severity, text in self.ais.account(t_s, last_s, in_band):
            self.log(text)
            if self.link_ok:
                self.output.say(severity, text)
        self._reopen_goal(eta, goal, obstacles)
        waypoint, shore = self.static.steer(eta[:2], goal, self.params.disc_radius_m, self.params.route_clearance_m,
                                            self.params.waypoint_switch_radius_m, g.sensing_range_m)
        previous = self.memory.mode
        try:
            out, self.memory = pilot_step(self.params, self.memory, eta, nu, [*obstacles, *shore], waypoint, t_s)
        except Exception:  # noqa: BLE001 - a failing step must not end the node; it stops commanding, said once
            self._pilot_failed(t_s)
            return None
        if self._pilot_failing:
            self._pilot_failing = False
            self.log(f"pilot step works again after {self.stats.counters['pilot_error']} errors in all")
        self.last_output = out
        if self.link_ok:
            self._command(out, eta, nu, [*obstacles, *shore], final_goal=goal if _allclose(waypoint, goal) else None)
        self.stats.add_cycle(t_s, (time.perf_counter() - wall0) * 1e6)
        self.stats.record_step(out, previous, t_s)
        if out.mode != previous:
            self._mode_changed(out, t_s)
        for text in out.messages:   # the pilot's warnings (e.g. no safe velocity), each said once
            self.log(text)
            if self.link_ok:
                self.output.say(mavlink.MAV_SEVERITY_WARNING, text)
            if self.recorder is not None:
                self.recorder.log_event(t_s, "WARN", text, kind="colav")
        if self.link_ok:
            self.output.separation(t_s, out.nearest_separation_m)
        if self.recorder is not None:
            self.recorder.log_cycle(t_s, eta, nu, self.options.disc_radius_m, self.options.hull_radius_m, out,
                                    obstacles)
        return out

    def _reopen_goal(self, eta: np.ndarray, goal: np.ndarray, obstacles: Sequence) -> None:
        """[link] reopen_goal_m: arrived, drifted (or loitering back) that far off the goal, and a contact's disc
        separation within reopen_separation_m: the pilot's "arrived" is let go, so it avoids (and arrives again)."""
        if self.memory.mode != "arrived" or not self.ls.reopen_goal_m > 0.0:
            return
        off_m = float(np.hypot(*(eta[:2] - goal)))
        r = self.options.disc_radius_m
        near_m = min((disc_separation_m(eta[:2], r, ob.pos_ned_m, ob.disc_radius_m) for ob in obstacles),
                     default=np.inf)
        if off_m > self.ls.reopen_goal_m and near_m <= self.ls.reopen_separation_m:
            self.memory = PilotMemory()
            self.stats.count("goal_reopened")
            self.log(f"{off_m:.1f} m off the goal after arriving, a contact at {near_m:.1f} m: the goal is open again")

    def _pilot_failed(self, t_s: float) -> None:
        self.stats.count("pilot_error")
        if self.stats.counters["pilot_error"] == 1:   # the traceback once; then the count in the stats
            self.log(f"pilot step failed at t = {t_s:.2f} s, no command sent:\n{traceback.format_exc().rstrip()}")
        if not self._pilot_failing:
            self._pilot_failing = True
            if self.link_ok:
                self.output.say(mavlink.MAV_SEVERITY_CRITICAL, "COLAV pilot error: commanding stopped")

    def _check_position(self, now: float) -> str | None:
        """Own position's problem now (None if usable); says it when it is lost and when it is back."""
        problem = self.position.problem(now)
        if problem is None and self.own.fix is not None:
            was_ok, self._position_was_ok = self._position_was_ok, True
        else:
            was_ok = self._position_was_ok
        if problem == self.position_problem:
            return problem
        was, self.position_problem = self.position_problem, problem
        if problem is not None and was is None:
            if self._position_was_ok:
                self.stats.count("position_lost")
                self.log(f"own position lost ({problem}): commanding stopped")
                if self.link_ok:
                    self.output.say(mavlink.MAV_SEVERITY_CRITICAL, f"COLAV position lost: {problem}")
            else:
                self.log(f"waiting for own position ({problem})")
        elif problem is None:
            if was_ok:
                self.log("own position back: commanding resumes")
                if self.link_ok:
                    self.output.say(mavlink.MAV_SEVERITY_NOTICE, "COLAV position back: commanding resumes")
            else:
                self.log("own position usable: commanding")
        return problem

    def _mode_changed(self, out: PilotOutput, t_s: float) -> None:
        text = mode_text(out)
        self.stats.record_mode_change(t_s, out.mode, text)
        self.log(text)
        if self.link_ok:
            self.output.say(SEVERITY[out.mode], text)
        if self.recorder is not None:
            self.recorder.log_event(t_s, "WARN" if out.mode == "emergency" else "INFO", text, kind="mode")

    def _command(self, out: PilotOutput, eta: np.ndarray, nu: np.ndarray, obstacles: Sequence, *,
                 final_goal: np.ndarray | None = None) -> None:
        mav, ts, mode = self.link.mav, self.target_system, self.autopilot.custom_mode
        if self.operator_mode is not None:
            if mode not in takeover.TAKEOVER_MODES:
                self.stats.count("no_takeover_in_operator_mode")
                return
            self.operator_mode = None             # the operator gave GUIDED or AUTO back
        if self.ls.output == "actuators":
            decision = takeover.actuators(mode)
        else:
            decision = takeover.guided(mode, out.mode, self.resume_mode, self.ls.guided_always)
            self.resume_mode = decision.resume_mode
        if decision.refused:
            self.stats.count("no_takeover_in_operator_mode")
        if not decision.command or decision.set_mode is not None:
            self._end_approach(out)
        if decision.set_mode is not None:
            target_mode = decision.set_mode
            self.output.request("mode", lambda: encode.set_mode(mav, ts, target_mode))
        if not decision.command:
            return
        if self.ls.arm and not self.autopilot.armed:
            self.output.request("arm", lambda: encode.arm(mav, ts, True))
        if self.ls.output == "actuators":
            alloc = out.allocation
            chans = encode.rc_channels(self.vessel.actuator, self.vessel.pwm, alloc.force_n, alloc.azimuth_rad)
            self.output.command(encode.rc_override(mav, ts, 1, chans))
        else:
            if final_goal is not None and self.ls.final_approach_m > 0.0 and self._final_approach(out, eta, final_goal):
                return
            vel = np.zeros(2) if out.mode == "arrived" else self._guided_velocity(out, eta, nu, obstacles)
            self.output.command(encode.velocity_target(mav, ts, 1, int(self.t_s * 1000), vel))

    def _final_approach(self, out: PilotOutput, eta: np.ndarray, goal: np.ndarray) -> bool:
        """[link] final_approach_m (takeover.final_approach): True while the goal is the autopilot's position
        target, sent once (again each command_retry_s until the autopilot reports it); False: send velocity."""
        in_guided = self.autopilot.custom_mode == takeover.GUIDED
        to_goal = goal - eta[:2]
        dist = float(np.hypot(*to_goal))
        offset = wrap_pi(float(np.arctan2(to_goal[1], to_goal[0])) - float(eta[2]))
        gap = float(np.hypot(*(out.chosen_vel_ned_mps - out.desired_vel_ned_mps)))
        on = in_guided and takeover.final_approach(self.approach, out.mode, self.ls.final_approach_m, dist, offset, gap)
        if not on:
            self._end_approach(out)
            return False
        if not self.approach:
            self.approach, self._approach_confirmed = True, False
            self._approach_sent_at = -float("inf")
            self.stats.count("final_approaches")
            text = f"COLAV final approach: goal {dist:.1f} m ahead as the autopilot's waypoint"
            self.log(text)
            if self.recorder is not None:
                self.recorder.log_event(self.t_s, "INFO", text, kind="colav")
        latlon = self.mission.goal_latlon_deg(self.options.goal_latlon_deg)
        now = self.clock()
        if latlon is not None and not self._approach_confirmed and now - self._approach_sent_at >= self.ls.command_retry_s:
            self._approach_sent_at = now
            self.output.command(encode.position_target(self.link.mav, self.target_system, 1, int(self.t_s * 1000),
                                                       *latlon))
        return True

    def _end_approach(self, out: PilotOutput) -> None:
        if self.approach:
            self.approach = False
            self.log(f"COLAV final approach ended ({out.mode}): velocity targets again")

    def _guided_velocity(self, out: PilotOutput, eta: np.ndarray, nu: np.ndarray, obstacles: Sequence) -> np.ndarray:
        """The pilot's velocity, or with [guided_turn] the step toward it the autopilot can turn to."""
        was = self.guided_turn.side
        step = self.guided_turn.step(out.chosen_vel_ned_mps, eta[:2], float(eta[2]), float(np.hypot(nu[0], nu[1])),
                                     self.options.disc_radius_m, obstacles)
        if step.side != was and step.side != 0:
            self.stats.count("guided_turn_steps")
            short = (step.side > 0) == (step.offset_rad > 0)
            text = (f"COLAV turn to {'starboard' if step.side > 0 else 'port'} in steps "
                    f"({'short' if short else 'long'} way): target {np.degrees(abs(step.offset_rad)):.0f} deg off the bow")
            self.log(text + (f", arcs {step.arc_separation_m[0]:.1f} / {step.arc_separation_m[1]:.1f} m"
                             if step.side != 0 and np.isfinite(step.arc_separation_m).all() else ""))
            if self.recorder is not None:
                self.recorder.log_event(self.t_s, "INFO", text, kind="colav")
        return step.vel_ned_mps

    # -- wall-clock duties ---------------------------------------------------------------------
    def tick(self) -> None:
        """Heartbeat (1 Hz), link watchdog, telemetry and mission requests."""
        now = self.clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.output.send(encode.heartbeat(self.link.mav))
        if self.watchdog.check(now):
            self.log(f"no autopilot heartbeat for {self.ls.heartbeat_timeout_s:g} s: commanding stopped, listening")
        if self.link_ok:
            self._check_position(now)
        if self.link_ok and self.own.fix is None and self._telemetry_asked_at is not None \
                and now - self._telemetry_asked_at > 5 * self.ls.command_retry_s:
            self._ask_telemetry()
        missing = self.mission.missing()       # a known item not read yet is read even with a --goal fallback
        if self.link_ok and self.own.home is not None and missing is not None \
                and (missing[0] == "item" or self.goal_ned_m() is None):
            self._retry_mission()
        self._ask_ais_type()
        if self.link_ok and self.target_system is not None:
            fence_msg = self.static.fence_request(now, self.link.mav, self.target_system)
            if fence_msg is not None:
                self.output.send(fence_msg)

    def _ask_telemetry(self) -> None:
        self._telemetry_asked_at = self.clock()
        mav, ts, send = self.link.mav, self.target_system, self.output.send
        for msg_id in (*TELEMETRY, mavlink.MAVLINK_MSG_ID_AIS_VESSEL):
            send(encode.message_interval(mav, ts, msg_id, self.ls.telemetry_rate_hz))
        for msg_id in HEALTH:
            send(encode.message_interval(mav, ts, msg_id, HEALTH_RATE_HZ))
        send(encode.message_interval(mav, ts, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0))   # UTC for direct AIS
        send(encode.command_long(mav, ts, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION))
        send(encode.mission_request_list(mav, ts))

    def _retry_mission(self) -> None:
        if not self.link_ok or self.target_system is None:
            return
        missing = self.mission.missing()
        mav, ts = self.link.mav, self.target_system
        if missing is None:
            return
        if missing[0] == "list":
            self.output.request("mission_list", lambda: encode.mission_request_list(mav, ts))
        else:
            seq = missing[1]
            self.output.request("mission_item", lambda: encode.mission_request_int(mav, ts, seq))

    def run(self, duration_s: float | None = None, should_stop: Callable[[], bool] = lambda: False) -> None:
        """Receive, dispatch and tick until ``duration_s`` (wall) passes or ``should_stop()``."""
        end = float("inf") if duration_s is None else self.clock() + duration_s
        while self.clock() < end and not should_stop():
            self.serve()
            self.link.wait(0.02)

    def serve(self) -> None:
        """One pass of the receive loop, without waiting: every message readable now (a control step when own
        telemetry makes one due), the direct AIS inputs, the wall-clock duties. tools.companion_bench times this."""
        for msg in self.link.poll():
            self.handle(msg)
        self.poll_ais()
        self.tick()

    def shutdown(self) -> None:
        """Hand control back: release RC channels, or the mode we took over from."""
        if not self.link_ok or self.target_system is None:
            return
        if self.ls.output == "actuators":
            self.output.send(encode.rc_override(self.link.mav, self.target_system, 1,
                                                encode.rc_release(self.vessel.pwm)))
        elif self.resume_mode is not None:
            self.output.send(encode.set_mode(self.link.mav, self.target_system, self.resume_mode))
        self.output.say(mavlink.MAV_SEVERITY_INFO, "COLAV companion stopping")

    # -- report --------------------------------------------------------------------------------
    def stats_dict(self) -> dict:
        """The stats JSON: extremes, mode times, timings and every counter."""
        c = self.link.counters
        return {
            "name": self.options.name, "output": self.ls.output, "target_system": self.target_system,
            **self.stats.to_dict(), "qp_backend": self.settings.guidance.qp_backend,
            "commands_sent": self.output.commands_sent, "link_losses": self.watchdog.losses, "link_ok": self.link_ok,
            "position_ok": self.position_problem is None, "position_problem": self.position_problem,
            "tracker": {k: getattr(self.tracker.counters, k) for k in self.tracker.counters.__slots__},
            "autopilot_clock": dict(self.autopilot_clock.counters),
            "ais": self.ais.stats(),
            "static_world": {"zones": len(self.static.zones), **self.static.counters},
            "link": {"received": dict(sorted(c.received.items())), "bad_data": c.bad_data,
                     "unknown_type": c.unknown_type, "io_errors": c.io_errors, "sent": c.sent,
                     "connects": c.connects, "connect_failures": c.connect_failures},
            "signing": None if self.link.signing is None else dataclasses.asdict(self.link.signing),
        }

    def write_stats(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.stats_dict(), indent=1) + "\n")
        tmp.replace(path)


def _allclose(a: np.ndarray, b: np.ndarray) -> bool:
    """np.allclose(a, b) of two equal-length vectors (rtol 1e-5, atol 1e-8; equal infinities close, NaN never)
    in plain floats: numpy's costs ~8 us, once per cycle."""
    return all(abs(x - y) <= 1e-8 + 1e-5 * abs(y) if math.isfinite(x) and math.isfinite(y) else x == y
               for x, y in zip(a.tolist(), b.tolist()))
