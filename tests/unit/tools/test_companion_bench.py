"""tools.companion_bench's in-process cycle: the node's real code, one receive pass per control cycle."""

from __future__ import annotations

from companion.node.autopilot_clock import CONFIRM_FRAMES
from tools.companion_bench import cycles_in_process


def test_that_every_timed_pass_is_one_control_cycle_that_tracks_every_contact_and_sends_its_command():
    sent = []
    r = cycles_in_process(6, cycles=40, warm=10, sent=sent)
    assert r["steps"] == r["cycles"] == 40          # each timed pass ran the pilot and sent one command
    assert r["tracks"] == 6
    targets = [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    # warm-up cycles too: one per cycle once the autopilot clock is confirmed, none lost or doubled
    assert len(targets) == 50 - (CONFIRM_FRAMES - 1)
    assert 0.0 < r["cpu"]["median"] <= r["cpu"]["p99"]
    assert 0.0 < r["step_cpu"]["median"]
