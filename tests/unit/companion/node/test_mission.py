"""The mission's goal item and what to ask the autopilot for."""

from __future__ import annotations

from companion.link.decode import MissionItem
from companion.node.mission import Mission

WAYPOINT, DO_JUMP = 16, 177


def test_that_an_empty_mission_asks_for_the_list_and_falls_back_to_the_given_goal():
    m = Mission()
    assert m.goal_seq() is None and m.missing() == ("list", None)
    assert m.goal_latlon_deg((1.0, 2.0)) == (1.0, 2.0)


def test_that_the_goal_is_item_one_until_the_autopilot_names_the_current_item():
    m = Mission()
    m.on_count(3)                                   # home + two waypoints
    assert m.goal_seq() == 1 and m.missing() == ("item", 1)
    m.on_item(MissionItem(1, WAYPOINT, -35.0, 149.0))
    assert m.missing() is None and m.goal_latlon_deg() == (-35.0, 149.0)
    assert m.on_current(2) and not m.on_current(2)  # a new leg once
    # item 2 not read yet: the goal last used holds (never no goal, nor the fallback, mid-encounter)
    assert m.missing() == ("item", 2) and m.reading and m.goal_latlon_deg((0.5, 0.5)) == (-35.0, 149.0)
    m.on_item(MissionItem(2, DO_JUMP, -35.1, 149.1))
    assert m.goal_latlon_deg() is None              # not a waypoint: no goal from it


def test_that_mission_current_zero_is_home_and_its_total_sets_the_count():
    m = Mission()
    assert m.on_current(0, total=2)
    assert m.count == 2 and m.goal_seq() == 1


def test_that_a_new_plan_drops_the_items_read_and_holds_the_last_goal_until_its_item_is_read():
    m = Mission()
    assert m.on_current(1, total=2)
    m.on_item(MissionItem(1, WAYPOINT, -35.0, 149.0))
    assert m.goal_latlon_deg() == (-35.0, 149.0) and not m.on_current(1, total=2)
    assert m.on_current(1, total=4)                 # a GCS uploaded a new mission: same seq, new total
    assert m.changes == 1 and m.items == {} and m.missing() == ("item", 1)
    assert m.goal_latlon_deg() == (-35.0, 149.0)    # the old goal until the new item 1 is read
    m.on_item(MissionItem(1, WAYPOINT, -35.2, 149.2))
    assert m.goal_latlon_deg() == (-35.2, 149.2) and not m.reading
