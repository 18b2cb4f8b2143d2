"""The autopilot's mission as the companion knows it: item count, current item, items read so far,
and the goal they give (seq 0 is home; the goal is the current item, else item 1).

A mission changed under way (a new current item, or a new plan: MISSION_CURRENT's ``total``
changes, and the items read are then of the old plan) is read again; until the new goal item has
been read, the goal last used stays the goal, so a change in the middle of an encounter never
leaves the pilot without a goal (which would stop commanding mid-avoidance)."""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.link.decode import MissionItem


@dataclass
class Mission:
    count: int = 0
    current: int | None = None
    items: dict[int, MissionItem] = field(default_factory=dict)
    total: int | None = None                          # MISSION_CURRENT's total, as last heard
    last_goal: tuple[float, float] | None = None      # (lat, lon) of the goal item last used
    changes: int = 0                                  # new plans heard (total changed)

    def on_current(self, seq: int, total: int = 0) -> bool:
        """MISSION_CURRENT; True when the current item or the plan changed (a new leg)."""
        new_plan = bool(total) and self.total is not None and total != self.total
        if total:
            self.count, self.total = total, total
        if new_plan:
            self.items.clear()
            self.changes += 1
        if seq == self.current and not new_plan:
            return False
        self.current = seq
        return True

    def on_count(self, count: int) -> None:
        self.count = count

    def on_item(self, item: MissionItem) -> None:
        self.items[item.seq] = item

    def goal_seq(self) -> int | None:
        """The mission item to head for: the current one (seq 0 is home), else item 1 if there is one."""
        if self.current is not None and self.current >= 1:
            return self.current
        return 1 if self.count >= 2 else None

    def goal_latlon_deg(self, fallback: tuple[float, float] | None = None) -> tuple[float, float] | None:
        """(lat, lon) of the goal item if it has been read and is a waypoint, else ``fallback``."""
        seq = self.goal_seq()
        item = self.items.get(seq) if seq is not None else None
        if item is not None and item.is_goal:
            self.last_goal = (item.lat_deg, item.lon_deg)
            return self.last_goal
        if self.reading:
            return self.last_goal
        return fallback

    @property
    def reading(self) -> bool:
        """The goal item changed and is not read yet: the last goal holds meanwhile."""
        seq = self.goal_seq()
        return self.last_goal is not None and seq is not None and seq not in self.items

    def missing(self) -> tuple[str, int | None] | None:
        """What to ask the autopilot for: ("list", None), ("item", seq), or None if nothing."""
        seq = self.goal_seq()
        if seq is None:
            return "list", None
        if seq not in self.items:
            return "item", seq
        return None
