"""The control schedule on the autopilot's clock, a reboot, and forged times that must not be one."""

from __future__ import annotations

from companion.node.autopilot_clock import CONFIRM_FRAMES, START_SERIES, AutopilotClock, ClockStep


def started(t_s: float, dt_s: float = 0.1) -> AutopilotClock:
    """A clock confirmed by CONFIRM_FRAMES fixes dt_s apart, the last at t_s."""
    c = AutopilotClock(10.0)
    for k in range(CONFIRM_FRAMES - 1, -1, -1):
        c.advance(t_s - k * dt_s)
    assert c.t_s == t_s
    return c


def test_that_telemetry_at_50_hz_gives_steps_at_the_10_hz_control_rate():
    c = AutopilotClock(10.0)
    due = [c.advance(1.0 + k * 0.02).due for k in range(100)]   # 2 s of 50 Hz telemetry
    assert sum(due) == 20      # the first once the clock is confirmed (its fifth fix), then every 5th
    assert [k for k, d in enumerate(due) if d] == list(range(CONFIRM_FRAMES - 1, 100, 5))


def test_that_time_never_goes_back_for_small_reordering():
    c = started(5.0)
    assert c.advance(4.5) == ClockStep(True)
    assert c.t_s == 5.0


def test_that_a_clock_back_for_five_fixes_in_a_row_is_a_reboot_and_restarts_the_schedule():
    c = started(100.0)
    held = [c.advance(0.1 * k) for k in range(1, CONFIRM_FRAMES)]
    assert all(not s.accepted for s in held) and c.t_s == 100.0    # not yet: a candidate
    step = c.advance(0.1 * CONFIRM_FRAMES)
    assert step.accepted and step.rebooted and step.due and c.t_s == 0.5
    assert c.advance(0.55) == ClockStep(True) and c.advance(0.6) == ClockStep(True, due=True)
    assert c.counters["candidate_frames"] == CONFIRM_FRAMES and c.counters["candidates_refuted"] == 0


def test_that_forged_times_between_the_autopilots_own_never_make_a_reboot():
    # The fuzz attack: frames claiming 0, 1 ms or any uint32 time, interleaved with the real 10 Hz clock.
    c = started(100.0)
    forged = [0.0, 0.001, 3.0, 4.0e6, 2.5, 2.6, 2.7, 2.8]            # even a consistent run of four
    t = 100.0
    for k in range(200):
        t += 0.1
        assert c.advance(t).accepted
        step = c.advance(forged[k % len(forged)])
        assert not step.accepted and not step.rebooted
    assert c.t_s == t and c.counters["candidates_refuted"] > 0


def test_that_one_far_ahead_time_does_not_move_the_clock_but_a_confirmed_jump_ahead_does():
    c = started(100.0)
    assert not c.advance(4.0e6).accepted and c.t_s == 100.0            # forged: the next real fix refutes it
    assert c.advance(100.1).accepted
    steps = [c.advance(160.0 + 0.1 * k) for k in range(CONFIRM_FRAMES)]   # telemetry back after a 60 s outage
    assert [s.accepted for s in steps] == [False] * (CONFIRM_FRAMES - 1) + [True]
    assert steps[-1].jumped and not steps[-1].rebooted and steps[-1].due
    assert c.t_s == 160.0 + 0.1 * (CONFIRM_FRAMES - 1) and c.counters["jumps_ahead"] == 1


def test_that_a_candidate_with_inconsistent_times_starts_over():
    c = started(100.0)
    for t in (0.1, 0.2, 0.3, 0.25, 0.35, 0.45):       # 0.25 goes back within the candidate: it restarts there
        assert not c.advance(t).accepted
    assert c.advance(0.55).accepted is False and c.advance(0.65).rebooted   # 0.25 .. 0.65: five in a row


def test_that_one_forged_fix_at_start_up_does_not_set_the_clock_the_real_series_does():
    c = AutopilotClock(10.0)
    assert c.advance(4.0e6) == ClockStep(False)                        # forged first: a start series of one
    steps = [c.advance(50.0 + 0.1 * k) for k in range(CONFIRM_FRAMES)]    # the real autopilot at 10 Hz
    assert [s.accepted for s in steps] == [False] * (CONFIRM_FRAMES - 1) + [True]
    assert steps[-1].due and not steps[-1].rebooted and not steps[-1].jumped
    assert c.t_s == 50.0 + 0.1 * (CONFIRM_FRAMES - 1) and c.counters["start_series_dropped"] == 1
    assert not c.advance(4.0e6 + 0.1).accepted                         # and the forged one is a candidate now


def test_that_forged_times_interleaved_at_start_up_never_win_against_the_real_clock():
    # every real fix followed by a forged one: random times, or a consistent series slower than the real one
    c = AutopilotClock(10.0)
    rng_times = [0.0, 0.001, 3.0e5, 7.0, 1.0e9, 42.0]
    taken = []
    for k in range(CONFIRM_FRAMES):
        taken.append(c.advance(200.0 + 0.1 * k).accepted)
        c.advance(rng_times[k % len(rng_times)])
        if k % 2:
            c.advance(9000.0 + k)       # a forger's own consistent series, at half the real rate
    assert taken == [False] * (CONFIRM_FRAMES - 1) + [True] and c.t_s == 200.0 + 0.1 * (CONFIRM_FRAMES - 1)
    assert c.counters["start_series_dropped"] >= START_SERIES - 1
