"""pymavlink adapter: one ArduRover-like MAVLink 2 TCP server per controlled vessel.

An :class:`Endpoint` owns a listening socket, its clients (any number, reconnects welcome),
and the vessel's :class:`~sim_bridge.autopilot.AutopilotState`. The bridge loop calls
:meth:`Endpoint.on_readable` when a socket has data and :meth:`Endpoint.tick` once per
physics step; everything is non-blocking and single-threaded. Every client is its own
MAVLink channel (sequence numbers, SET_MESSAGE_INTERVAL rates), like a serial port of
ArduPilot. Bytes that do not parse are dropped; a client that errors or stops reading
(more than ``MAX_BACKLOG`` bytes queued) is disconnected; the bridge never stops for it.

Signing (``signing_key``, the companion's semantics: companion/link/signing.py): everything sent is
signed, and a received frame that is unsigned, wrongly signed or replayed is dropped before it is
handled (``allow_unsigned`` lets unsigned ones in, never wrongly signed ones); the endpoint counts
them by reason in :attr:`Endpoint.signing` (summed over its clients).

Units of the telemetry are those of the captures (see tests/unit/sim_bridge/test_autopilot.py):
degE7, mm, cm/s and cdeg in GLOBAL_POSITION_INT, m and m/s in LOCAL_POSITION_NED (origin
= home), rad in ATTITUDE, us in SERVO_OUTPUT_RAW, m/s, deg and % in VFR_HUD.
"""

from __future__ import annotations

import math
import os
import socket
import sys
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.geodesy import geodetic_to_ned, ned_to_geodetic  # noqa: E402
from companion.geometry import wrap_pi  # noqa: E402
from companion.link.fence import MISSION_TYPE_FENCE, FenceItem  # noqa: E402
from companion.link.signing import SignedMAVLink, SigningCounters, timestamp_now  # noqa: E402
from sim_bridge import autopilot as ap  # noqa: E402
from sim_bridge.traffic import AisReport  # noqa: E402

MAX_BACKLOG = 1 << 20
MAV_TYPE_SURFACE_BOAT = 11
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
COMPONENT_ID = 1

# default stream intervals in s when a client asks nothing: the MAV1_* = 1 Hz streams of the captures
DEFAULT_INTERVALS_S: dict[int, float | None] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 1.0,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0,
    mavlink.MAVLINK_MSG_ID_RC_CHANNELS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: None,
    mavlink.MAVLINK_MSG_ID_AIS_VESSEL: None,  # MAV1_ADSB = 0: only when asked, as on the real boat
}
STREAMABLE = frozenset(DEFAULT_INTERVALS_S)

# read-only parameters answered to PARAM_REQUEST_*; name -> (value getter, MAV_PARAM_TYPE)
_REAL32, _INT16, _INT8 = 9, 4, 2

# what the captures' SYS_STATUS says once armed with GPS (sensor bitmaps, battery)
_SENSORS = (322034735, 320986159, 322034991)


class GeoBatch:
    """lat/lon of several NED points, computed in one pymap3d call on first use (most steps need none)."""

    def __init__(self, north_m: np.ndarray, east_m: np.ndarray, home):
        self._n, self._e, self._home = north_m, east_m, home
        self._latlon: tuple[np.ndarray, np.ndarray] | None = None

    def __getitem__(self, i: int) -> tuple[float, float]:
        if self._latlon is None:
            self._latlon = ned_to_geodetic(np.asarray(self._n, float), np.asarray(self._e, float), self._home)
        return float(self._latlon[0][i]), float(self._latlon[1][i])


@dataclass(frozen=True, slots=True)
class ShipView:
    """What telemetry needs of one vessel at one instant (built by the bridge once per step)."""

    t_s: float
    eta: np.ndarray  # [north_m, east_m, heading_rad]
    nu: np.ndarray  # [u, v, r]
    vel_ned_mps: np.ndarray  # (2,)
    geo: GeoBatch
    index: int = 0

    @property
    def lat_deg(self) -> float:
        return self.geo[self.index][0]

    @property
    def lon_deg(self) -> float:
        return self.geo[self.index][1]

    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000.0)


class Client:
    """One TCP connection: its parser, its encoders (one per source system id) and its stream schedule."""

    def __init__(self, sock: socket.socket, sysid: int, signing_key: bytes | None = None,
                 allow_unsigned: bool = False, signing_counters: SigningCounters | None = None):
        self.sock = sock
        self.signing_key, self.allow_unsigned = signing_key, allow_unsigned
        self.signing_counters = signing_counters if signing_counters is not None else SigningCounters()
        self.new_parser()
        self._encoders: dict[int, mavlink.MAVLink] = {}
        self.sysid = sysid
        self.out = bytearray()
        self.intervals_s: dict[int, float | None] = dict(DEFAULT_INTERVALS_S)
        self.next_due_s: dict[int, float] = {}
        self.ais_pending: dict[int, AisReport] = {}
        self.closed = False

    def new_parser(self) -> None:
        """A fresh parser (also after pymavlink raised on garbage); with a key it checks signatures."""
        if self.signing_key is None:
            self.parser = mavlink.MAVLink(None)
        else:
            self.parser = SignedMAVLink(None)
            self.parser.setup(self.signing_key, allow_unsigned=self.allow_unsigned)
            self.parser.signing_counters = self.signing_counters    # the endpoint's totals
        self.parser.robust_parsing = True

    def encoder(self, sysid: int) -> mavlink.MAVLink:
        enc = self._encoders.get(sysid)
        if enc is None:
            enc = self._encoders[sysid] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=COMPONENT_ID)
            if self.signing_key is not None:      # each source system its own signed stream
                enc.signing.secret_key = self.signing_key
                enc.signing.timestamp = timestamp_now()
                enc.signing.sign_outgoing = True
        return enc

    def send(self, msg, sysid: int | None = None) -> None:
        if self.closed:
            return
        self.out += msg.pack(self.encoder(self.sysid if sysid is None else sysid))
        self.flush()

    def flush(self) -> None:
        if self.closed or not self.out:
            return
        try:
            n = self.sock.send(self.out)
            del self.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self.close()
            return
        if len(self.out) > MAX_BACKLOG:
            self.close()

    def due(self, msgid: int, t_s: float) -> bool:
        """True when stream ``msgid`` should go out at ``t_s`` (and schedules the next one)."""
        iv = self.intervals_s.get(msgid)
        if iv is None:
            return False
        nxt = self.next_due_s.get(msgid, 0.0)
        if t_s + 1e-9 < nxt:
            return False
        self.next_due_s[msgid] = nxt + iv if nxt + iv > t_s else t_s + iv
        return True

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.sock.close()
            except OSError:
                pass


class Endpoint:
    """ArduRover-like MAVLink server of one controlled vessel (system id ``params.sysid``, component 1).

    ``fence``: the items it serves for MISSION_TYPE_FENCE downloads (companion.link.fence), as
    ArduRover stores them; read-only, like the mission.
    """

    def __init__(self, name: str, params: ap.AutopilotParams, host: str, port: int,
                 fence: Sequence[FenceItem] = (), signing_key: bytes | None = None, allow_unsigned: bool = False):
        self.name = name
        self.signing_key, self.allow_unsigned = signing_key, allow_unsigned
        self.signing = SigningCounters()          # refused / accepted frames of all clients (with a key)
        self.params = params
        self.state = ap.AutopilotState()
        self.listen = socket.create_server((host, port))
        self.listen.setblocking(False)
        self.clients: list[Client] = []
        self._next_heartbeat_s = 0.0
        self._origin_sent = False
        self._mission = ap.mission_items(params)
        self._fence = tuple(fence)
        self._view: ShipView | None = None
        self._msg_cache: dict[int, object] = {}
        self.on_client_change: Callable[[Client, bool], None] | None = None
        self.errors: dict[str, int] = {}  # "MESSAGE_TYPE: ExceptionType" (or "parser: ...") -> count

    @property
    def sysid(self) -> int:
        return self.params.sysid

    @property
    def port(self) -> int:
        return self.listen.getsockname()[1]

    # ------------------------------------------------------------ sockets
    def accept(self) -> Client | None:
        try:
            sock, _ = self.listen.accept()
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = Client(sock, self.sysid, self.signing_key, self.allow_unsigned, self.signing)
        self.clients.append(c)
        if self._view is not None:
            self._send_heartbeat(c)
        if self.on_client_change:
            self.on_client_change(c, True)
        return c

    def on_readable(self, c: Client, t_s: float) -> None:
        """Read what ``c`` sent and act on every message; garbage is skipped, errors disconnect."""
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.drop(c)
            return
        try:
            msgs = c.parser.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises on some malformed input even when robust
            self._count_error("parser", exc)
            c.new_parser()
            return
        for m in msgs:
            try:
                self.handle(c, m, t_s)
            except Exception as exc:  # one bad message must not take the endpoint down: counted, reported
                self._count_error(m.get_type(), exc)

    def _count_error(self, where: str, exc: Exception) -> None:
        """Count a failure by where it happened and its exception type; say the first of each kind."""
        key = f"{where}: {type(exc).__name__}"
        self.errors[key] = self.errors.get(key, 0) + 1
        if self.errors[key] == 1:
            print(f"sim_bridge: {self.name}: {key} ({exc}); counted from now on", file=sys.stderr, flush=True)

    def drop(self, c: Client) -> None:
        c.close()
        if c in self.clients:
            self.clients.remove(c)
            if self.on_client_change:
                self.on_client_change(c, False)

    def close(self) -> None:
        for c in list(self.clients):
            self.drop(c)
        self.listen.close()

    # ------------------------------------------------------------ incoming
    def handle(self, c: Client, m, t_s: float) -> None:
        """Dispatch one decoded message from client ``c`` at sim time ``t_s``."""
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            return
        target = getattr(m, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            return
        st, p = self.state, self.params
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(c, m, t_s)
        elif mtype == "SET_MODE":
            st, result = ap.set_mode(p, st, m.custom_mode, t_s)
            self._set_state(st)
            # ArduPilot acks SET_MODE with command = the message id (11)
            c.send(mavlink.MAVLink_command_ack_message(mavlink.MAVLINK_MSG_ID_SET_MODE, int(result), 0, 0,
                                                      m.get_srcSystem(), m.get_srcComponent()))
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            eta = self._eta()
            self.state = ap.set_position_target_local_ned(
                p, st, m.coordinate_frame, m.type_mask, (m.x, m.y, m.z), (m.vx, m.vy, m.vz), m.yaw, m.yaw_rate,
                eta, t_s)
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            if m.coordinate_frame not in (5, 6, 11):  # GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT
                return
            n, e = geodetic_to_ned(m.lat_int * 1e-7, m.lon_int * 1e-7, p.home)
            self.state = ap.set_position_target_local_ned(
                p, st, ap.FRAME_LOCAL_NED, m.type_mask, (n, e, 0.0), (m.vx, m.vy, m.vz), m.yaw, m.yaw_rate,
                self._eta(), t_s)
        elif mtype == "RC_CHANNELS_OVERRIDE":
            chans = tuple(getattr(m, f"chan{i}_raw") for i in range(1, ap.RC_CHANNELS + 1))
            self.state = ap.rc_override(p, st, m.get_srcSystem(), chans, t_s)
        elif mtype == "MISSION_REQUEST_LIST":
            if getattr(m, "mission_type", 0) == 0:
                c.send(mavlink.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(),
                                                             len(self._mission), 0))
            else:
                n = len(self._fence) if m.mission_type == MISSION_TYPE_FENCE else 0
                c.send(mavlink.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), n,
                                                             m.mission_type))
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._mission_item(c, m, as_int=mtype == "MISSION_REQUEST_INT")
        elif mtype == "MISSION_COUNT":  # uploads are not emulated: the mission is the scenario's target
            c.send(mavlink.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                       mavlink.MAV_MISSION_DENIED, m.mission_type))
        elif mtype == "TIMESYNC":
            if m.tc1 == 0:
                c.send(mavlink.MAVLink_timesync_message(int(t_s * 1e9), m.ts1))
        elif mtype == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self._params()):
                self._send_param(c, name, i)
        elif mtype in ("PARAM_REQUEST_READ", "PARAM_SET"):
            names = list(self._params())
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="ignore")
            pid = pid.rstrip("\x00")
            if mtype == "PARAM_REQUEST_READ" and pid == "" and 0 <= m.param_index < len(names):
                pid = names[m.param_index]
            if pid in names:  # read-only: a PARAM_SET is answered with the value kept
                self._send_param(c, pid, names.index(pid))

    def _command(self, c: Client, m, t_s: float) -> None:
        cmd = m.command
        p, st = self.params, self.state
        result = ap.Result.ACCEPTED
        after: list = []
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            st, result, texts = ap.arm_disarm(p, st, m.param1 >= 0.5, int(round(m.param2)) == 21196, t_s)
            self.state = st
            after = [("text", t) for t in texts]
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if int(m.param1) & ap.CUSTOM_MODE_ENABLED:
                st, result = ap.set_mode(p, st, int(m.param2), t_s)
                self._set_state(st)
            else:
                result = ap.Result.FAILED
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid, us = int(m.param1), m.param2
            if us < 0:
                c.intervals_s[msgid] = None
            elif us == 0:
                c.intervals_s[msgid] = DEFAULT_INTERVALS_S.get(msgid)
            else:
                c.intervals_s[msgid] = us * 1e-6
            c.next_due_s[msgid] = 0.0
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(m.param1)
            msg = self._one_off(msgid, t_s)
            if msg is None:
                result = ap.Result.FAILED
            else:
                after = [("msg", msg)]
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            after = [("msg", self._home_position(t_s))]
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after = [("msg", self._autopilot_version())]
        elif cmd == mavlink.MAV_CMD_DO_SEND_BANNER:
            after = [("text", (ap.SEV_INFO, "ArduRover V4.7.0-dev (sim_bridge)")),
                     ("text", (ap.SEV_INFO, f"sim_bridge vessel {self.name}"))]
        else:
            result = ap.Result.UNSUPPORTED
        c.send(mavlink.MAVLink_command_ack_message(cmd, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        for kind, item in after:
            if kind == "msg":
                c.send(item)
            else:
                self.statustext(*item)

    def _set_state(self, st: ap.AutopilotState) -> None:
        changed = st.mode != self.state.mode
        self.state = st
        if changed:  # ArduPilot sends a HEARTBEAT at once after a mode change (capture, 44.50 s)
            for c in self.clients:
                self._send_heartbeat(c)

    def _mission_item(self, c: Client, m, as_int: bool) -> None:
        seq = m.seq
        if getattr(m, "mission_type", 0) == MISSION_TYPE_FENCE:
            self._fence_item(c, m, as_int)
            return
        if getattr(m, "mission_type", 0) != 0 or not 0 <= seq < len(self._mission):
            c.send(mavlink.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                       mavlink.MAV_MISSION_INVALID_SEQUENCE, 0))
            return
        lat, lon, alt = self._mission[seq]
        frame = mavlink.MAV_FRAME_GLOBAL if seq == 0 else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        current = 1 if seq == 0 else 0
        if as_int:
            frame = mavlink.MAV_FRAME_GLOBAL_INT if seq == 0 else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            c.send(mavlink.MAVLink_mission_item_int_message(
                m.get_srcSystem(), m.get_srcComponent(), seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, current, 1,
                0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0))
        else:
            c.send(mavlink.MAVLink_mission_item_message(
                m.get_srcSystem(), m.get_srcComponent(), seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, current, 1,
                0.0, 0.0, 0.0, 0.0, lat, lon, alt, 0))

    def _fence_item(self, c: Client, m, as_int: bool) -> None:
        """One fence item as ArduRover sends it (MissionItemProtocol_Fence: frame 0, param1, x/y, z 0)."""
        if not 0 <= m.seq < len(self._fence):
            c.send(mavlink.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                       mavlink.MAV_MISSION_INVALID_SEQUENCE, MISSION_TYPE_FENCE))
            return
        it = self._fence[m.seq]
        if as_int:
            c.send(mavlink.MAVLink_mission_item_int_message(
                m.get_srcSystem(), m.get_srcComponent(), it.seq, mavlink.MAV_FRAME_GLOBAL, it.command, 0, 0,
                it.param1, 0.0, 0.0, 0.0, int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)), 0.0,
                MISSION_TYPE_FENCE))
        else:
            c.send(mavlink.MAVLink_mission_item_message(
                m.get_srcSystem(), m.get_srcComponent(), it.seq, mavlink.MAV_FRAME_GLOBAL, it.command, 0, 0,
                it.param1, 0.0, 0.0, 0.0, it.lat_deg, it.lon_deg, 0.0, MISSION_TYPE_FENCE))

    def _params(self) -> dict[str, tuple[float, int]]:
        p = self.params
        return {
            "FRAME_CLASS": (2.0, _INT8), "MAV_SYSID": (float(p.sysid), _INT16),
            "MAV_GCS_SYSID": (float(p.gcs_sysid), _INT16), "RC_OVERRIDE_TIME": (p.rc_override_time_s, _REAL32),
            "WP_SPEED": (p.wp_speed_mps, _REAL32), "WP_RADIUS": (p.wp_radius_m, _REAL32),
            "GUID_TIMEOUT": (p.guided_timeout_s, _REAL32),
        }

    def _send_param(self, c: Client, name: str, index: int) -> None:
        params = self._params()
        value, ptype = params[name]
        c.send(mavlink.MAVLink_param_value_message(name.encode(), value, ptype, len(params), index))

    # ------------------------------------------------------------ outgoing
    def statustext(self, severity: int, text: str) -> None:
        msg = mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)
        for c in self.clients:
            c.send(msg)

    def _send_heartbeat(self, c: Client) -> None:
        base, custom, status = ap.heartbeat_fields(self.state)
        c.send(mavlink.MAVLink_heartbeat_message(MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom,
                                                 status, 3))

    def tick(self, view: ShipView, peers: Sequence[tuple[int, object]], ais: Sequence[AisReport],
             texts: Sequence[tuple[int, str]], mode_changed: bool) -> None:
        """After a physics step: STATUSTEXTs, HEARTBEAT, due streams, peer GLOBAL_POSITION_INT, AIS_VESSEL.

        ``peers``: (sysid, GLOBAL_POSITION_INT message) of the other controlled vessels, due now.
        """
        self._view = view
        self._msg_cache.clear()
        t = view.t_s
        for sev, text in texts:
            self.statustext(sev, text)
        beat = mode_changed or t + 1e-9 >= self._next_heartbeat_s
        if beat and not mode_changed:
            self._next_heartbeat_s += 1.0
            if self._next_heartbeat_s <= t:
                self._next_heartbeat_s = t + 1.0
        origin_now = not self._origin_sent and ap.ekf_flags(self.params, t) & 16
        if origin_now:
            self._origin_sent = True
        for c in list(self.clients):
            if beat:
                self._send_heartbeat(c)
            if origin_now:  # EKF origin and home are set together once GPS is used
                c.send(self._gps_origin(t))
                c.send(self._home_position(t))
            for msgid in STREAMABLE:
                if msgid != mavlink.MAVLINK_MSG_ID_AIS_VESSEL and c.due(msgid, t):
                    msg = self._stream_msg(msgid, t)
                    if msg is not None:
                        c.send(msg)
            for sysid, msg in peers:
                c.send(msg, sysid)
            if c.intervals_s.get(mavlink.MAVLINK_MSG_ID_AIS_VESSEL) is not None:
                for r in ais:
                    c.ais_pending[r.MMSI] = r
                # like AP_AIS::send: one vessel with new data per stream tick
                if c.ais_pending and c.due(mavlink.MAVLINK_MSG_ID_AIS_VESSEL, t):
                    mmsi = next(iter(c.ais_pending))
                    c.send(ais_vessel_msg(c.ais_pending.pop(mmsi)))
            if c.closed:
                self.drop(c)

    def _eta(self) -> np.ndarray:
        return self._view.eta if self._view is not None else np.zeros(3)

    def _stream_msg(self, msgid: int, t_s: float):
        msg = self._msg_cache.get(msgid)
        if msg is None:
            msg = self._build(msgid, t_s)
            self._msg_cache[msgid] = msg
        return msg

    def _one_off(self, msgid: int, t_s: float):
        if msgid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position(t_s)
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if msgid == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return self._gps_origin(t_s)
        if msgid in STREAMABLE and msgid != mavlink.MAVLINK_MSG_ID_AIS_VESSEL and self._view is not None:
            return self._build(msgid, t_s)
        return None

    def _build(self, msgid: int, t_s: float):
        v, st, p = self._view, self.state, self.params
        if v is None:
            return None
        if msgid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return global_position_int_msg(v, p.home.alt_m)
        if msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not ap.ekf_flags(p, t_s) & 16:
                return None  # no EKF origin yet (capture: first one after GPS)
            return mavlink.MAVLink_local_position_ned_message(
                v.time_boot_ms, float(v.eta[0]), float(v.eta[1]), 0.0, float(v.vel_ned_mps[0]),
                float(v.vel_ned_mps[1]), 0.0)
        if msgid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return mavlink.MAVLink_attitude_message(v.time_boot_ms, 0.0, 0.0, wrap_pi(float(v.eta[2])), 0.0, 0.0,
                                                    float(v.nu[2]))
        if msgid == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            speed = float(math.hypot(v.vel_ned_mps[0], v.vel_ned_mps[1]))
            heading_deg = int(math.degrees(v.eta[2]) % 360.0)
            return mavlink.MAVLink_vfr_hud_message(speed, speed, heading_deg, abs(st.throttle_pct), p.home.alt_m, 0.0)
        if msgid == mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            # uint32 us: wraps every 71.6 min, as ArduPilot's micros() does (the soak crashed here at 1.19 h)
            return mavlink.MAVLink_servo_output_raw_message(int(t_s * 1e6) & 0xFFFFFFFF, 0, *st.servo_us)
        if msgid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return mavlink.MAVLink_sys_status_message(*_SENSORS, 0, 12600, 0, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        if msgid == mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            return mavlink.MAVLink_ekf_status_report_message(ap.ekf_flags(p, t_s), 0.005, 0.002, 0.002, 0.027,
                                                             0.0, 0.0)
        if msgid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return mavlink.MAVLink_mission_current_message(*ap.mission_current(st))
        if msgid == mavlink.MAVLINK_MSG_ID_RC_CHANNELS:
            return mavlink.MAVLink_rc_channels_message(v.time_boot_ms, 8, *ap.rc_channels_us(p, st, t_s), 255)
        if msgid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position(t_s)
        return None

    def _home_position(self, t_s: float):
        h = self.params.home
        nan = float("nan")  # the capture's q (and x, y, z) are NaN
        return mavlink.MAVLink_home_position_message(
            int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)), int(round(h.alt_m * 1000)),
            nan, nan, nan, [nan] * 4, 0.0, 0.0, 0.0, int(t_s * 1e6))

    def _gps_origin(self, t_s: float):
        h = self.params.home
        return mavlink.MAVLink_gps_global_origin_message(int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)),
                                                         int(round(h.alt_m * 1000)), int(t_s * 1e6))

    def _autopilot_version(self):
        # values of the capture's AUTOPILOT_VERSION: 4.7.0 dev, capabilities 0xf1ef
        return mavlink.MAVLink_autopilot_version_message(
            0xF1EF, 0x04070000, 0, 0, 0, list(b"90700977"), [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)


def global_position_int_msg(v: ShipView, home_alt_m: float):
    """GLOBAL_POSITION_INT: lat/lon degE7, alt mm (on the water: home's), relative_alt mm, vx/vy cm/s, hdg cdeg."""
    hdg = int(round(math.degrees(v.eta[2]) * 100.0)) % 36000
    return mavlink.MAVLink_global_position_int_message(
        v.time_boot_ms, int(round(v.lat_deg * 1e7)), int(round(v.lon_deg * 1e7)), int(round(home_alt_m * 1000)), 0,
        int(round(v.vel_ned_mps[0] * 100.0)), int(round(v.vel_ned_mps[1] * 100.0)), 0, hdg)


def ais_vessel_msg(r: AisReport):
    return mavlink.MAVLink_ais_vessel_message(
        r.MMSI, r.lat, r.lon, r.COG, r.heading, r.velocity, r.turn_rate, r.navigational_status, r.type,
        r.dimension_bow, r.dimension_stern, r.dimension_port, r.dimension_starboard, r.callsign.encode()[:7],
        r.name.encode()[:20], r.tslc, r.flags)
