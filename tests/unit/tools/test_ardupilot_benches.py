"""The figures of the real-firmware benches (tools.ardupilot_tune, tools.ardupilot_guided), from hand-made truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tools import ardupilot_guided as guided
from tools.ardupilot_tune import leg_metrics


def rows_from(t_s, eta):
    return [{"t_s": float(t), "ships": {"boat": {"eta": [float(x) for x in e]}}} for t, e in zip(t_s, eta)]


def test_that_the_leg_metrics_measure_a_sine_weave_about_a_north_east_leg():
    # 45 m leg to (36, 27); the boat weaves 0.5 m to the left and right of it and arrives at t = 100 s.
    t = np.arange(0.0, 110.0, 0.1)
    d = np.array([36.0, 27.0]) / 45.0
    left = np.array([d[1], -d[0]])            # north-west of a north-east leg
    along = np.minimum(t / 100.0, 1.0) * 45.0
    off = 0.5 * np.sin(2 * math.pi * t / 40.0)
    pos = along[:, None] * d + off[:, None] * left
    heading = math.atan2(d[1], d[0]) + np.radians(10.0) * np.sin(2 * math.pi * t / 40.0)
    m = leg_metrics(rows_from(t, np.column_stack([pos, heading])), (0.0, 0.0), (36.0, 27.0), 1.0)
    assert m["max_xte_m"] == pytest.approx(0.5, abs=1e-3)
    # within 1 m: 45 - along <= sqrt(1 - off^2) first just before t = 98 s
    assert 97.5 < m["arrival_s"] < 98.5
    assert m["heading_p2p_deg"] == pytest.approx(20.0, abs=0.05)
    assert m["mean_speed_mps"] == pytest.approx(45.0 / m["arrival_s"])


def test_that_the_guided_tolerance_is_the_disc_margin_over_the_hold():
    assert guided.TOLERANCE_MPS == pytest.approx((3.5 - 2.0) / 30.0)
    s = guided.schedule([(0.3, 0.0), (0.2, 45.0)], 50.0)
    assert s[1].t0_s == 50.0 and s[1].vel_ned_mps == pytest.approx((0.2 / math.sqrt(2), 0.2 / math.sqrt(2)))
    assert guided.target_at(s, 49.9) == s[0].vel_ned_mps and guided.target_at(s, 100.0) == (0.0, 0.0)


def test_that_segment_metrics_split_speed_and_course_error_and_find_the_settling_time():
    # Target 0.3 m/s east; the boat ramps from rest to 0.32 m/s at course 95 deg by t = 20 s, then holds it.
    seg = guided.Segment(0.0, 60.0, (0.0, 0.3))
    t = np.arange(0.0, 60.0, 0.1)
    speed = np.minimum(t / 20.0, 1.0) * 0.32
    course = np.radians(95.0)
    vel = np.column_stack([speed * math.cos(course), speed * math.sin(course)])
    m = guided.segment_metrics(t, vel, seg, settle_s=25.0, tolerance_mps=0.05)
    steady = math.sqrt(0.32 ** 2 + 0.3 ** 2 - 2 * 0.32 * 0.3 * math.cos(math.radians(5.0)))   # law of cosines
    assert m["speed_err_median_mps"] == pytest.approx(0.02, abs=1e-9)
    assert m["course_err_median_deg"] == pytest.approx(5.0, abs=1e-6)
    assert m["vel_err_median_mps"] == pytest.approx(steady, abs=1e-9) and steady < 0.05
    # on the ramp |v - v_cmd|^2 = s^2 - 2 (0.3 cos 5 deg) s + 0.09 = 0.05^2 at s = 0.2562 m/s, i.e. t = 16.02 s
    s_in = 0.3 * math.cos(math.radians(5.0)) - math.sqrt((0.3 * math.cos(math.radians(5.0))) ** 2 - 0.09 + 0.0025)
    assert s_in == pytest.approx(0.2562, abs=1e-4)
    assert m["settling_s"] == pytest.approx(s_in / 0.32 * 20.0, abs=0.1)
    assert m["samples"] == int((t >= 25.0).sum())


def test_that_a_segment_ending_outside_the_tolerance_has_no_settling_time():
    seg = guided.Segment(0.0, 30.0, (0.3, 0.0))
    t = np.arange(0.0, 30.0, 0.1)
    vel = np.column_stack([np.full_like(t, 0.2), np.zeros_like(t)])   # 0.1 m/s slow throughout
    m = guided.segment_metrics(t, vel, seg, settle_s=10.0, tolerance_mps=0.05)
    assert m["settling_s"] is None and m["vel_err_worst_mps"] == pytest.approx(0.1)


def test_that_motorboat_truth_puts_the_autopilot_and_the_traffic_on_the_scenarios_clock():
    from companion.config import CONFIG_DIR
    from companion.scenario import load_scenario
    from tools.ardupilot_motorboat import truth_rows

    scenario = load_scenario(CONFIG_DIR / "scenarios" / "traffic" / "motorboat_crossing.toml")
    # AUTO (scenario t = 0) at boot 50 s: the traffic's first round says so (clock 52, t 2).
    traffic = [{"clock_s": 52.0, "t_s": 2.0, "ships": {"ship": [142.0, 144.0, -1.5708]}},
               {"clock_s": 54.0, "t_s": 4.0, "ships": {"ship": [142.0, 138.0, -1.5708]}}]
    # own boat north at 3 m/s from boot 50 s, heading 0 (SIMSTATE samples, boot s / n / e / yaw rad)
    own = [(50.0 + k, -7.4 + 3.0 * k, 0.0, 0.0) for k in range(5)]
    rows = truth_rows(scenario, "own", own, traffic, duration_s=200.0)
    assert rows[0]["t_s"] == 0.0 and rows[-1]["t_s"] == pytest.approx(4.0)
    at3 = next(r for r in rows if abs(r["t_s"] - 3.0) < 1e-9)["ships"]
    assert at3["own"]["eta"][:2] == pytest.approx([-7.4 + 9.0, 0.0])
    assert at3["own"]["vel_ned"] == pytest.approx([3.0, 0.0])
    assert at3["ship"]["eta"][:2] == pytest.approx([142.0, 141.0])       # 3 m/s west, between the rounds
    assert at3["ship"]["vel_ned"] == pytest.approx([0.0, -3.0])
