"""The companion's static world: the autopilot's fence and charted hazards as zones, and the route.

Zones come from two sources, merged: ``--hazards FILE.geojson`` (charted hazards, read once the
local origin is known) and the autopilot's fence, downloaded with the mission protocol
(MISSION_REQUEST_LIST / MISSION_REQUEST_INT with mission_type FENCE, retried as the protocol's GCS
side does) at start, again every ``poll_s`` to see a changed fence, and after a reboot. Each control
step, :meth:`StaticWorld.steer` turns the goal into the route's next corner
(companion.guidance.route) and gives the zone edges near as obstacles (companion.zones).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from companion.geodesy import Home
from companion.guidance.route import RouteState, follow_route
from companion.hazards import load_hazards
from companion.link.fence import MISSION_TYPE_FENCE, FenceDownload, FenceItem, zones_from_fence
from companion.obstacle import Obstacle
from companion.zones import Zone, zone_obstacles


class StaticWorld:
    """Zones, their source, and the route state of one vessel."""

    def __init__(self, hazards_path: str | Path | None, *, log: Callable[[str], None], poll_s: float = 30.0,
                 fence: bool = True):
        self.hazards_path = Path(hazards_path) if hazards_path else None
        self.log, self.poll_s, self.use_fence = log, poll_s, fence
        self.hazard_zones: tuple[Zone, ...] = ()
        self.fence_zones: tuple[Zone, ...] = ()
        self.fence_items: tuple[FenceItem, ...] | None = None
        self.download: FenceDownload | None = None
        self.next_poll_s = -float("inf")
        self.route: RouteState | None = None
        self.home: Home | None = None
        self.counters = {"fence_downloads": 0, "fence_changes": 0, "fence_failures": 0, "route_replans": 0}

    @property
    def zones(self) -> tuple[Zone, ...]:
        return self.hazard_zones + self.fence_zones

    @property
    def reading_fence(self) -> bool:
        """The first download of the autopilot's fence is under way: the node does not steer until the
        fence is in, the autopilot says it has none (a count of 0), or the download fails. An autopilot
        that never answers the list is waited for only as long as the protocol's retries last
        (``FenceDownload``: 6 requests 1.5 s apart, 9 s), not for ever."""
        over = self.counters["fence_downloads"] + self.counters["fence_failures"] > 0   # once, whatever its outcome
        if not self.use_fence or self.home is None or over:
            return False
        d = self.download     # None: home just came, the list request goes out at the next tick
        return d is None or (not d.failed and not d.done and (d.count is None or d.count > 0))

    def set_home(self, home: Home) -> None:
        """The local origin is known: read the hazards in NED around it."""
        if self.home is not None:
            return
        self.home = home
        if self.hazards_path is not None:
            self.hazard_zones = load_hazards(self.hazards_path, home)
            self.log(f"{len(self.hazard_zones)} charted hazards from {self.hazards_path}")

    def restart(self) -> None:
        """Autopilot rebooted: read its fence again."""
        self.download, self.next_poll_s = None, -float("inf")

    # -- fence download over the mission protocol ------------------------------------------------
    def fence_request(self, now_s: float, mav, target_system: int):
        """The next fence message to send (pymavlink message) or None."""
        if not self.use_fence or self.home is None:
            return None
        if self.download is None:
            if now_s < self.next_poll_s:
                return None
            self.download = FenceDownload()
        ask = self.download.request(now_s)
        if self.download.failed:
            self.counters["fence_failures"] += 1
            self.log("fence download got no answer: keeping the zones we have")
            self.download, self.next_poll_s = None, now_s + self.poll_s
            return None
        if ask is None:
            return None
        kind, seq = ask
        if kind == "list":
            return mav.mission_request_list_encode(target_system, 1, MISSION_TYPE_FENCE)
        if kind == "item":
            return mav.mission_request_int_encode(target_system, 1, seq, MISSION_TYPE_FENCE)
        self._finish()
        self.download, self.next_poll_s = None, now_s + self.poll_s
        return mav.mission_ack_encode(target_system, 1, 0, MISSION_TYPE_FENCE)

    def on_count(self, count: int) -> None:
        if self.download is not None:
            self.download.on_count(count)

    def on_item(self, msg) -> None:
        if self.download is not None:
            self.download.on_item(FenceItem(int(msg.seq), int(msg.command), float(msg.param1),
                                            msg.x / 1e7, msg.y / 1e7))

    def _finish(self) -> None:
        items = self.download.result()
        self.counters["fence_downloads"] += 1
        if items == self.fence_items:
            return
        try:
            zones = zones_from_fence(items, self.home)
        except ValueError as exc:
            self.log(f"fence not usable ({exc}): keeping the zones we have")
            return
        if self.fence_items is not None:
            self.counters["fence_changes"] += 1
        self.fence_items, self.fence_zones = items, zones
        self.route = None   # plan again around the new fence
        self.log(f"fence: {len(zones)} zones from {len(items)} items")

    # -- each control step ----------------------------------------------------------------------
    def steer(self, pos_ned_m: np.ndarray, goal_ned_m: np.ndarray, disc_radius_m: float, clearance_m: float,
              switch_radius_m: float, range_m: float) -> tuple[np.ndarray, Sequence[Obstacle]]:
        """(the waypoint to head for, the zone edges near as obstacles); the goal itself without zones."""
        zones = self.zones
        if not zones:
            return goal_ned_m, ()
        before = self.route.replans if self.route is not None else 0
        self.route, wp = follow_route(self.route, zones, pos_ned_m, goal_ned_m, clearance_m_=clearance_m,
                                      switch_radius_m=switch_radius_m)
        self.counters["route_replans"] += max(0, self.route.replans - before)
        return wp, zone_obstacles(zones, pos_ned_m, disc_radius_m, range_m)
