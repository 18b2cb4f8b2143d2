"""Real ArduRover SITL firmware for tools.sitl: finding the binary, its command line, and the GCS.

The GCS is the tool itself on each instance's SERIAL0: it uploads the vessel's target as a
one-waypoint mission (the MAVLink mission protocol, MISSION_COUNT / MISSION_REQUEST_INT /
MISSION_ITEM_INT / MISSION_ACK), waits until the EKF uses GPS, arms and switches mode. It asks
for EKF_STATUS_REPORT only, by SET_MESSAGE_INTERVAL: config/ardupilot/boat.parm keeps SERIAL0's
stream rates at 0 so that AP_AIS's AIS_VESSEL messages go to the companion (see that file).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Sequence

from pymavlink import mavutil

from companion.config import CONFIG_DIR, REPO_ROOT
from companion.geodesy import Home, ned_to_geodetic

PARM_DIR = CONFIG_DIR / "ardupilot"
LAYOUT_PARMS = {"guided": "rudder_throttle.parm", "actuators": "actuators.parm"}
PHYSICS_LAYOUTS = {"guided": "rudder-bow-throttle", "actuators": "channel-table"}   # sim_bridge --outputs
SHARED_BINARY = REPO_ROOT.parent / "shared" / "ardupilot" / "bin" / "ardurover"
GCS_SYSID = 250          # the tool's system id; the companion is MAV_GCS_SYSID 255 (RC overrides)
PHYSICS_RATE_HZ = 200    # JSON frames per simulated second (SITL's default 1200 costs sim_bridge 6x the CPU)
EKF_READY = 8 | 16       # EKF_STATUS_REPORT: horizontal position relative and absolute
EKF_CONST_POS = 128
ROVER_MODES = {"MANUAL": 0, "HOLD": 4, "AUTO": 10, "GUIDED": 15}


def find_binary(arg: str | Path | None = None) -> Path | None:
    """The ArduRover SITL binary: ``arg``, else $ARDUROVER, else ../shared/ardupilot/bin/ardurover
    beside the repository; None if that file does not exist."""
    for cand in (arg, os.environ.get("ARDUROVER"), SHARED_BINARY):
        if cand:
            p = Path(cand).expanduser()
            return p if p.is_file() and os.access(p, os.X_OK) else None
    return None


def no_binary_message(arg: str | Path | None = None) -> str:
    """The one line every tool prints when :func:`find_binary` finds nothing, naming where it looked."""
    where = arg or "$ARDUROVER or ../shared/ardupilot/bin/ardurover"
    return f"error: no ArduRover SITL binary at {where} (give --ardupilot BIN or set $ARDUROVER)"


@dataclass(frozen=True)
class InstancePorts:
    """Ports of ArduRover SITL instance ``-I i`` (SITL adds 10 i to each)."""

    instance: int

    @property
    def serial0(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def serial1(self) -> int:
        return 5762 + 10 * self.instance

    @property
    def json_udp(self) -> int:
        return 9002 + 10 * self.instance


def parm_files(output: str) -> list[Path]:
    return [PARM_DIR / "boat.parm", PARM_DIR / LAYOUT_PARMS[output]]


def ardurover_command(binary: Path, instance: int, sysid: int, home: Home, heading_deg: float, speedup: float,
                      output: str, ais_port: int | None, extra_parms: Sequence[Path] = ()) -> list[str]:
    """One SITL instance: JSON physics from sim_bridge, eeprom wiped, our parameter files (then
    ``extra_parms``, which override them), AIS on SERIAL5."""
    cmd = [str(binary), "--model", "JSON:127.0.0.1", "--speedup", f"{speedup:g}", "-I", str(instance),
           "--rate", str(PHYSICS_RATE_HZ),
           f"--home={home.lat_deg:.8f},{home.lon_deg:.8f},{home.alt_m:g},{heading_deg % 360.0:g}", "-w",
           "--sysid", str(sysid), "--defaults", ",".join(str(p) for p in [*parm_files(output), *extra_parms])]
    if ais_port is not None:
        cmd.append(f"--serial5=tcpclient:127.0.0.1:{ais_port}")
    return cmd


class MissionRefused(RuntimeError):
    pass


class Gcs:
    """The tool's MAVLink link to one instance's SERIAL0."""

    def __init__(self, port: int, target_system: int, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=GCS_SYSID,
                                                    source_component=190, autoreconnect=False)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"ArduRover SERIAL0 tcp:127.0.0.1:{port} never opened")
                time.sleep(0.2)
        self.ts = target_system
        self.ekf_flags = 0
        self.mode: int | None = None
        self.armed = False
        self.texts: list[str] = []
        self._last_hb = 0.0
        self.clock_ms: int | None = None          # newest SYSTEM_TIME.time_boot_ms (see request_clock)
        self.companion_lag_s: list[float] = []    # autopilot clock minus the companion's COLAV_SEP stamp
        self.companion_seen = False               # a HEARTBEAT of the companion, routed here by ArduPilot

    def _heartbeat(self) -> None:
        """Our HEARTBEAT, once a second."""
        now = time.monotonic()
        if now - self._last_hb > 1.0:
            self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._last_hb = now

    def poll(self, timeout_s: float = 0.0) -> None:
        """Read what has arrived; heartbeat once a second."""
        self._heartbeat()
        msg = self.m.recv_match(blocking=timeout_s > 0, timeout=timeout_s or None)
        while msg is not None:
            self._on(msg)
            msg = self.m.recv_match(blocking=False)

    def _on(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcSystem() == self.ts and msg.get_srcComponent() == 1:
            self.mode = msg.custom_mode
            self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "HEARTBEAT" and msg.get_srcComponent() == mavutil.mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE:
            self.companion_seen = True   # its link is up: it compiled its kernels and connected (companion.kernels)
        elif t == "EKF_STATUS_REPORT":
            self.ekf_flags = msg.flags
        elif t == "STATUSTEXT":
            self.texts.append(msg.text)
        elif t == "SYSTEM_TIME" and msg.get_srcSystem() == self.ts:
            self.clock_ms = msg.time_boot_ms
        elif t == "NAMED_VALUE_FLOAT" and msg.name == "COLAV_SEP" and self.clock_ms is not None:
            # the companion stamps it with the autopilot time of the fix it acted on; ArduPilot routes it here
            self.companion_lag_s.append((self.clock_ms - msg.time_boot_ms) / 1000.0)

    def wait(self, what: str, cond, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise RuntimeError(f"system {self.ts}: {what} not within {timeout_s:g} s (last texts: {self.texts[-3:]})")
            self.poll(0.1)

    def request_clock(self, rate_hz: float = 10.0) -> None:
        """SYSTEM_TIME at ``rate_hz``: with the companion's COLAV_SEP it measures how far behind the companion runs."""
        self.m.mav.command_long_send(self.ts, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     mavutil.mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6 / rate_hz, 0, 0, 0, 0, 0)

    def request_ekf_status(self, rate_hz: float = 2.0) -> None:
        self.m.mav.command_long_send(self.ts, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     193, 1e6 / rate_hz, 0, 0, 0, 0, 0)

    def upload_mission(self, waypoints_latlon: list[tuple[float, float]], timeout_s: float = 60.0) -> None:
        """Home (seq 0, replaced by the autopilot) and one NAV_WAYPOINT per point, by the mission protocol.
        Retried while refused: right after boot the mission storage is not ready yet (MAV_MISSION_NO_SPACE)."""
        mav = mavutil.mavlink
        items = [(0.0, 0.0)] + list(waypoints_latlon)

        def item(seq: int) -> None:
            lat, lon = items[seq]
            self.m.mav.mission_item_int_send(
                self.ts, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT,
                0, 1, 0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 0.0, mav.MAV_MISSION_TYPE_MISSION)
        self._upload_retried(len(items), item, mav.MAV_MISSION_TYPE_MISSION, timeout_s)

    def upload_fence(self, items, timeout_s: float = 60.0) -> None:
        """The fence (MISSION_TYPE_FENCE): ``items`` are companion.link.fence.FenceItem (polygon vertices
        with the vertex count in param1, circles with the radius), stored as ArduRover keeps them."""
        mav = mavutil.mavlink

        def item(seq: int) -> None:
            it = items[seq]
            self.m.mav.mission_item_int_send(
                self.ts, 1, seq, mav.MAV_FRAME_GLOBAL, it.command, 0, 1, float(it.param1), 0.0, 0.0, 0.0,
                round(it.lat_deg * 1e7), round(it.lon_deg * 1e7), 0.0, mav.MAV_MISSION_TYPE_FENCE)
        self._upload_retried(len(items), item, mav.MAV_MISSION_TYPE_FENCE, timeout_s)

    def download(self, mission_type: int, timeout_s: float = 30.0) -> list:
        """Every MISSION_ITEM_INT of ``mission_type`` as the autopilot holds them (list, items, ack)."""
        mav = mavutil.mavlink
        deadline = time.monotonic() + timeout_s
        count = None
        while count is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"system {self.ts}: no MISSION_COUNT for mission type {mission_type}")
            self.m.mav.mission_request_list_send(self.ts, 1, mission_type)
            msg = self.m.recv_match(type="MISSION_COUNT", blocking=True, timeout=1.0)
            if msg is not None and msg.mission_type == mission_type:
                count = msg.count
        got: dict[int, object] = {}
        while len(got) < count:
            if time.monotonic() > deadline:
                raise RuntimeError(f"system {self.ts}: download of mission type {mission_type} timed out")
            seq = next(s for s in range(count) if s not in got)
            self.m.mav.mission_request_int_send(self.ts, 1, seq, mission_type)
            msg = self.m.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=1.0)
            if msg is not None and msg.mission_type == mission_type:
                got[msg.seq] = msg
        self.m.mav.mission_ack_send(self.ts, 1, mav.MAV_MISSION_ACCEPTED, mission_type)
        return [got[s] for s in range(count)]

    def _upload_retried(self, count: int, send_item, mission_type: int, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self._upload(count, send_item, mission_type, max(deadline - time.monotonic(), 1.0))
            except MissionRefused:
                if time.monotonic() > deadline:
                    raise
                self.poll(1.0)

    def _upload(self, count: int, send_item, mission_type: int, timeout_s: float) -> None:
        mav = mavutil.mavlink
        self.m.mav.mission_count_send(self.ts, 1, count, mission_type)
        deadline = time.monotonic() + timeout_s
        count_sent, requested = time.monotonic(), False
        protocol = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        while time.monotonic() < deadline:
            # One reader for everything: a poll() before this read used to swallow a request or the ACK that had
            # already arrived, and the upload then waited for a repeat (a loaded Case 2 run: timed out at 60 s).
            self._heartbeat()
            msg = self.m.recv_match(blocking=True, timeout=0.5)
            if msg is not None and msg.get_type() not in protocol:
                self._on(msg)
                msg = None
            if msg is None or getattr(msg, "mission_type", 0) != mission_type:
                # The protocol's sender repeats MISSION_COUNT until the first request comes (a busy or
                # just-booted autopilot can miss it); one lost COUNT used to time the whole upload out.
                if not requested and time.monotonic() - count_sent > 2.0:
                    self.m.mav.mission_count_send(self.ts, 1, count, mission_type)
                    count_sent = time.monotonic()
                continue
            requested = True
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mav.MAV_MISSION_ACCEPTED:
                    raise MissionRefused(f"system {self.ts}: mission type {mission_type} refused "
                                         f"(MAV_MISSION_RESULT {msg.type})")
                return
            send_item(msg.seq)
        raise RuntimeError(f"system {self.ts}: upload of mission type {mission_type} timed out")

    def arm(self) -> None:
        # Forced (21196): SITL's pre-arm checks know nothing of this hull's outputs; the EKF is ready by now.
        self.m.mav.command_long_send(self.ts, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     1, 21196, 0, 0, 0, 0, 0)

    def set_mode(self, name: str) -> None:
        self.m.mav.set_mode_send(self.ts, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ROVER_MODES[name])

    def set_param(self, name: str, value: float) -> None:
        self.m.mav.param_set_send(self.ts, 1, name.encode(), float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)

    def close(self) -> None:
        self.m.close()


def mission_latlon(target_m: tuple[float, float], home: Home) -> tuple[float, float]:
    lat, lon = ned_to_geodetic(float(target_m[0]), float(target_m[1]), home)
    return float(lat), float(lon)
