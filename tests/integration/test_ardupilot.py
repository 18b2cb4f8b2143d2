"""Real ArduRover SITL firmware sails our scenarios (tools.sitl --ardupilot): sim_bridge is the JSON physics
of every instance in one world, traffic goes as NMEA AIS into SERIAL5, one companion per vessel on SERIAL1.

A run passes when every disc separation >= 0 by sim_bridge's truth, every vessel reaches its waypoint
and the companion hands AUTO back after each takeover (guided output). Skipped, with the reason, where
the binary is absent ($ARDUROVER, else ../shared/ardupilot/bin/ardurover beside the repository).
SITL instances -I 0..9 (this file's block); the runs are sequential.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from tools import ardupilot as ap
from tools import ardupilot_guided as guided
from tools.ardupilot_tune import LEG, leg_metrics, parm_value
from tools.sitl import run_ardupilot
from tools.summary import passed

BINARY = ap.find_binary()
pytestmark = [pytest.mark.integration, pytest.mark.ardupilot,
              pytest.mark.skipif(BINARY is None, reason="no ArduRover SITL binary: set $ARDUROVER or provide "
                                                        "../shared/ardupilot/bin/ardurover")]
CASE1 = CONFIG_DIR / "scenarios" / "paper_case1.toml"
CASE2 = CONFIG_DIR / "scenarios" / "paper_case2.toml"
SPEEDUP = 10.0


def check(summary: dict, out: Path, n: int, *, handbacks: bool) -> None:
    """Everything but the disc separation first, so that a failure names what went wrong."""
    assert json.loads(json.dumps(summary)) == json.loads((out / "summary.json").read_text())
    assert "failure" not in summary["sitl"], summary["sitl"]["failure"]
    controlled = {k: v for k, v in summary["vessels"].items() if v["controlled"]}
    assert len(controlled) == n
    assert all(v["arrived"] for v in controlled.values()), {k: v["arrival_time_s"] for k, v in controlled.items()}
    if handbacks:
        a = summary["sitl"]["ardupilot"]
        assert sum(a["takeovers"].values()) > 0
        for name, modes in a["modes"].items():
            assert modes[-1][1] == "AUTO", (name, modes)              # handed back after the last encounter
            assert a["handbacks"][name] == a["takeovers"][name], (name, modes)
    assert summary["min_separation_m"] >= 0.0, summary["min_separation_m"]
    assert passed(summary)


def test_that_ardurover_alone_sails_the_45_m_leg_in_auto_within_1_m_of_the_line(tmp_path):
    """Issue 9's goal for config/ardupilot/rudder_throttle.parm, from sim_bridge's truth: cross-track error
    <= 1 m on the whole leg and arrival within WP_RADIUS, at the cruise speed. Measured (tools.ardupilot_tune,
    4 runs): max XTE 0.37-0.38 m, arrival at 118 s (closest 0.32-0.34 m), heading swing 23-24 deg peak to
    peak; before PSC_VEL_D the hull made a limit cycle of 53 deg and 1.09 m, which the swing bound catches."""
    s = run_ardupilot(LEG, tmp_path, binary=BINARY, speedup=SPEEDUP, companions=False, quiet=True)
    assert "failure" not in s["sitl"], s["sitl"]["failure"]
    rows = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()[1:]]
    from companion.scenario import load_scenario
    v = load_scenario(LEG).vessel[0]
    layout = ap.PARM_DIR / ap.LAYOUT_PARMS["guided"]
    wp_radius = parm_value(layout, "WP_RADIUS")
    cruise = parm_value(layout, "CRUISE_SPEED")
    m = leg_metrics(rows, v.position_m, v.target_m, wp_radius)
    assert m["arrival_s"] is not None and m["closest_m"] <= wp_radius, m
    assert m["max_xte_m"] <= 1.0, m
    assert 0.75 * cruise <= m["mean_speed_mps"] <= 1.1 * cruise, m   # start from rest, then CRUISE_SPEED
    assert m["heading_p2p_deg"] <= 40.0, m


def check_guided_following(m: dict) -> None:
    """Every segment after its settling time: the velocity-vector error median within the hull-derived
    tolerance (tools.ardupilot_guided: 1.5 m of disc margin over a 30 s hold = 0.05 m/s), its worst within
    twice that, the course error median within asin(tolerance / speed); the run stayed in GUIDED (no
    "target not received" fallback to loiter) with targets at ~10 Hz as the companion sends them."""
    assert m["failure"] is None, m["failure"]
    assert [mode for _, mode in m["modes"]["boat"]] == ["GUIDED"], m["modes"]
    assert m["sent_per_s"] >= 5.0, m["sent_per_s"]
    tol = m["tolerance_mps"]
    for seg in m["segments"]:
        assert seg["samples"] >= 100, seg
        assert seg["settling_s"] is not None, seg                      # ends inside the tolerance
        assert seg["vel_err_median_mps"] <= tol, seg
        assert seg["vel_err_worst_mps"] <= 2.0 * tol, seg
        assert seg["speed_err_median_mps"] <= tol, seg
        assert seg["course_err_median_deg"] <= math.degrees(math.asin(tol / seg["speed_mps"])), seg


def test_that_ardurover_follows_the_companions_guided_velocity_targets_quick(tmp_path):
    """The companion's own message (SET_POSITION_TARGET_LOCAL_NED, type_mask 3527) on SERIAL1: 0.3 m/s north,
    then 0.2 m/s north-east, 50 s each. Measured (python -m tools.ardupilot_guided --schedule quick): settling
    18.5 / 27.5 s, vector error median 0.019 / 0.040 m/s (worst 0.021 / 0.056), course error median 0.6 / 9.2 deg."""
    check_guided_following(guided.run(tmp_path, binary=BINARY, segments=guided.SCHEDULES["quick"], speedup=SPEEDUP,
                                      first_instance=1))


@pytest.mark.slow
def test_that_ardurover_follows_the_companions_guided_velocity_targets_through_a_90_deg_turn(tmp_path):
    """0.3 m/s north, 0.3 m/s east, 0.2 m/s north-east, 70 s each (python -m tools.ardupilot_guided). Measured:
    after the 90 deg turn the hull crabs (sway v -0.03 m/s decays over minutes: heading held to ~1 deg, course
    7.9 deg off, median), vector error median 0.049 m/s against the 0.05 tolerance: the tightest segment."""
    check_guided_following(guided.run(tmp_path, binary=BINARY, segments=guided.SCHEDULES["full"], speedup=SPEEDUP,
                                      first_instance=2))


def test_that_case_1_passes_on_ardurover_in_guided_mode(tmp_path):
    """config/ardupilot/companion.toml (AIS sigma 0.3 m, AP_AIS scale undone, margins 2.5 / 1.5 m for ArduRover's
    velocity-following error, d_CR 6 m) on rudder_throttle.parm: 9 consecutive passes at 10x, min separation
    2.10-2.28 m, arrivals craft1 127-143 s, craft2 198-240 s, 83-241 s wall on the shared machine (45-90 s CPU
    for all processes). Before, with the defaults: -2.14 m, -1.25 m, or a boat orbiting its goal in GUIDED.
    With [guided_turn] and reopen_goal_m, 2 runs: 2.21, 2.30 m, arrivals 165.6-180.1 s, 4 / 4. That version failed
    in CI: craft1's goal is in static craft3's COLREGs band, so it arrives in GUIDED, and it passed 0.74-1.03 m from
    it (6 runs; radius 1.0) and once orbited it to the end. With [link] final_approach_m 5 (the goal handed to
    ArduRover's waypoint navigation for the last metres): 0.19-0.21 m, 12 of 13 runs passed (the last 5 in a row);
    the failure was another mode (craft1 south of craft3, squeezed between craft2 and craft3: -0.82 m) after a long-way
    loop in front of craft3; with [guided_turn] short_way_clear_m 1.5 too: 10 of 10, 2.23-2.34 m, craft1 157.7-159.8 s,
    39-86 s wall at load 9-11; and with sim_bridge's AIS static data from the first report (before, craft3 was drawn
    with the default 10 m hull for 30 s): 13 of 13, 2.24-2.26 m, arrivals 115.7-118.5 / 108.9-109.4 s, 2 / 2, 53-109 s
    wall at load 9-16. README "With real ArduRover SITL"."""
    check(run_ardupilot(CASE1, tmp_path, binary=BINARY, speedup=SPEEDUP, output="guided", quiet=True), tmp_path, 2,
          handbacks=True)


@pytest.mark.slow
def test_that_case_1_passes_on_ardurover_in_actuators_mode(tmp_path):
    """Slow, at 3x: the companion closes the PD loop (eq. 4-5) itself over MAVLink, with
    config/ardupilot/companion_actuators.toml (no GUIDED margins: with them the boats deadlocked near their
    starts). Measured, 2 runs: PASS, min separation 0.75 / 0.45 m, arrivals 147.5, 141.2 / 210.3, 203.3 s, 109 / 97 s
    wall (47 / 52 s CPU)."""
    check(run_ardupilot(CASE1, tmp_path, binary=BINARY, speedup=3.0, output="actuators", quiet=True), tmp_path,
          2, handbacks=False)


@pytest.mark.slow
def test_that_case_2_passes_on_four_ardurover_instances(tmp_path):
    """Slow (100-260 s wall at 10x). With config/ardupilot/companion.toml's [guided_turn] (a target far off the
    bow asked in steps, the side by the predicted arc) and [link] reopen_goal_m (an arrived boat loitering off its
    goal avoids again), 6 consecutive runs: least separation 2.47, 2.52, 2.40, 2.56, 0.86, 0.01 m; 5 passed, the
    third failed here: craft3 passed 1.04 m from its goal (radius 1.0) and circled it between its parked
    neighbours (12 takeovers, 11 hand-backs). 12 runs with both fixes: no overlap (0.01-2.56 m). Before them:
    1 of 3 passed (-2.01, -1.43 m: a boat asked for a velocity behind its beam turned at speed into the other),
    then -3.90 m (an arrived boat's loiter). With [link] final_approach_m, short_way_clear_m and sim_bridge's AIS static
    data from the first report, 7 consecutive runs: all passed, 1.32-1.75 m, 5 / 5 to 7 / 7, 94-182 s wall; in 3 of
    them craft4 orbited its goal for 110 s before arriving at 218 s. README "With real ArduRover SITL"."""
    check(run_ardupilot(CASE2, tmp_path, binary=BINARY, speedup=SPEEDUP, output="guided", quiet=True), tmp_path, 4,
          handbacks=True)


MOTORBOAT_CROSSING = CONFIG_DIR / "scenarios" / "traffic" / "motorboat_crossing.toml"


@pytest.mark.slow  # ~35 s wall at 8x: over this file's default-run budget (the leg and the quick GUIDED run use it)
def test_that_a_crossing_on_the_stock_motorboat_passes(tmp_path):
    """Issue 9's fourth scenario through tools.sitl --ardupilot --model motorboat: ArduRover SITL's own boat
    physics, the ship from sim_bridge --traffic-only as NMEA AIS on SERIAL5, the companion on SERIAL1
    (config/companion_motorboat.toml), truth from SITL's SIMSTATE and the traffic truth. Measured: min disc
    separation 23.4 m, one takeover and one hand-back, arrival at 145 s, 30 s wall at 8x."""
    from tools.ardupilot_motorboat import run_motorboat

    s = run_motorboat(MOTORBOAT_CROSSING, tmp_path, binary=BINARY, speedup=8.0, instance=3, quiet=True)
    check(s, tmp_path, 1, handbacks=True)
    assert s["encounters"] and all(e["passed"] for e in s["encounters"]), s["encounters"]

