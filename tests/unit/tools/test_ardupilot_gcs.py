"""tools.ardupilot.Gcs's mission upload against an in-memory autopilot that answers at once."""

from __future__ import annotations

import collections

import companion.link  # noqa: F401  (MAVLINK20 before pymavlink)

from pymavlink import mavutil

from tools import ardupilot as ap

mav = mavutil.mavlink


class InstantAutopilot:
    """A pymavlink connection stand-in: every request of the mission protocol is answered before the sender
    reads again, with a HEARTBEAT ahead of it (telemetry keeps flowing on a real link)."""

    def __init__(self):
        self.inbox: collections.deque = collections.deque()
        self.items: dict[int, tuple[int, int]] = {}
        self.count = 0
        self.mav = self
        self._packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)   # packing gives each its sender

    def _answer(self, msg) -> None:
        for m in (mav.MAVLink_heartbeat_message(mav.MAV_TYPE_SURFACE_BOAT, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 10, 0,
                                                3), msg):
            m.pack(self._packer)
            self.inbox.append(m)

    def heartbeat_send(self, *args) -> None:
        pass

    def mission_count_send(self, ts, tc, count, mission_type) -> None:
        self.count = count
        self._answer(mav.MAVLink_mission_request_int_message(255, 190, 0, mission_type))

    def mission_item_int_send(self, ts, tc, seq, frame, command, current, auto, p1, p2, p3, p4, x, y, z,
                              mission_type) -> None:
        self.items[seq] = (x, y)
        if seq + 1 < self.count:
            self._answer(mav.MAVLink_mission_request_int_message(255, 190, seq + 1, mission_type))
        else:
            self._answer(mav.MAVLink_mission_ack_message(255, 190, mav.MAV_MISSION_ACCEPTED, mission_type))

    def recv_match(self, type=None, blocking=False, timeout=None):
        """pymavlink's: the next message of ``type``, discarding the others on the way."""
        while self.inbox:
            msg = self.inbox.popleft()
            if type is None or msg.get_type() in (type if isinstance(type, (list, tuple)) else [type]):
                return msg
        return None


def test_that_a_mission_upload_answered_at_once_is_not_lost_to_the_telemetry_reader():
    """Before, the upload loop read the telemetry first (Gcs.poll), which took the request already waiting and
    dropped it; every repeat went the same way and the upload timed out (a loaded Case 2 run)."""
    gcs = ap.Gcs.__new__(ap.Gcs)
    gcs.m, gcs.ts, gcs._last_hb = InstantAutopilot(), 1, 0.0
    gcs.mode = gcs.clock_ms = None
    gcs.armed, gcs.companion_seen, gcs.ekf_flags, gcs.texts = False, False, 0, []
    gcs.upload_mission([(-35.29, 149.13), (-35.28, 149.14)], timeout_s=3.0)
    assert gcs.m.items == {0: (0, 0), 1: (-352900000, 1491300000), 2: (-352800000, 1491400000)}
    assert gcs.mode == 10      # the telemetry on the way was read, not dropped
