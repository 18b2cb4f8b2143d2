"""Per-encounter metrics on hand-made trajectories with hand-computed answers."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from companion.scenario import Scenario, ScenarioVessel
from companion.settings import load_settings
from tools.encounters import aggregate, encounter, encounter_metrics, own_astern, passing_side
from tools.run_scenario import RunResult

DT = 0.5
SETTINGS = load_settings()


def straight(start, course_deg, speed, n):
    """(n, 3) eta and (n, 2) velocity of a vessel on a straight line."""
    c = math.radians(course_deg)
    u = np.array([math.cos(c), math.sin(c)])
    t = np.arange(n) * DT
    pos = np.asarray(start, float) + np.outer(t, u * speed)
    return np.column_stack([pos, np.full(n, c)]), np.tile(u * speed, (n, 1))


def fake_run(tracks, roles_of_own, modes=None):
    """A RunResult of vessel 'own' (controlled) and others (traffic) on the given (eta, vel) tracks."""
    n = len(next(iter(tracks.values()))[0])
    vessels = []
    for name, (eta, _) in tracks.items():
        ctrl = name == "own"
        vessels.append(ScenarioVessel(name=name, position_m=tuple(eta[0, :2]), disc_radius_m=3.5, hull_radius_m=2.0,
                                      controlled=ctrl, target_m=(100.0, 0.0) if ctrl else None, speed_mps=0.3))
    sc = Scenario(name="hand", duration_s=n * DT, vessel=tuple(vessels))
    modes = modes or ["colregs"] * n
    outs = [SimpleNamespace(t_s=k * DT, mode=modes[k], nearest_id=None,
                            roles={c: r[k] for c, r in roles_of_own.items()}) for k in range(n - 1)]
    return RunResult(sc, SETTINGS, t_s=list(np.arange(n) * DT),
                     eta={k: list(v[0]) for k, v in tracks.items()}, vel_ned={k: list(v[1]) for k, v in tracks.items()},
                     outputs={"own": outs})


@pytest.mark.parametrize("east_offset_m, side, verdict", [(-3.0, "port", True), (3.0, "starboard", False)])
def test_that_a_head_on_pass_is_compliant_only_port_to_port(east_offset_m, side, verdict):
    n = 200  # own north at 0.4 m/s, the other south at 0.4 m/s: they meet at t = 50 s (step 100)
    own = straight((0.0, 0.0), 0.0, 0.4, n)
    other = straight((40.0, east_offset_m), 180.0, 0.4, n)
    res = fake_run({"own": own, "other": other}, {"other": ["head_on"] * n})
    [e], agg = encounter_metrics(res)
    assert (e["vessel"], e["contact"], e["first_role"]) == ("own", "other", "head_on")
    assert e["passing_side"] == side
    assert e["compliant"] is verdict
    assert e["cpa_time_s"] == pytest.approx(50.0)
    assert e["cpa_distance_m"] == pytest.approx(3.0)
    assert e["cpa_separation_m"] == pytest.approx(3.0 - 7.0)
    assert agg["head_on"] == {"judged": 1, "compliant": int(verdict), "rate": float(verdict)}


@pytest.mark.parametrize("own_speed, t_cpa, astern", [(0.2, 60.0, True), (0.8, 30.0, False)])
def test_that_giving_way_to_a_crosser_from_starboard_must_pass_astern(own_speed, t_cpa, astern):
    # Other from (20, 20) west at 0.4 m/s crosses own's line at (20, 0) at t = 50 s. |r|^2 is least at
    # 0.2: t = 60 s, r = own - other = (-8, 4) (east of her, abaft her beam); 0.8: t = 30 s, r = (4, -8).
    n = 300
    own = straight((0.0, 0.0), 0.0, own_speed, n)
    other = straight((20.0, 20.0), 270.0, 0.4, n)
    res = fake_run({"own": own, "other": other}, {"other": ["give_way"] * n})
    [e], agg = encounter_metrics(res)
    assert e["cpa_time_s"] == pytest.approx(t_cpa)
    assert e["cpa_distance_m"] == pytest.approx(math.hypot(8.0, 4.0))
    assert e["own_astern"] is astern
    assert e["compliant"] is astern
    assert agg["give_way"]["rate"] == float(astern)


def test_that_passing_astern_means_crossing_the_others_track_after_her_for_perpendicular_lines():
    rng = np.random.default_rng(5)
    for _ in range(200):
        va, vb = rng.uniform(0.1, 1.0, 2)
        ta, tb = rng.uniform(10.0, 90.0, 2)   # times at which own and other reach the crossing point (0, 0)
        if abs(ta - tb) < 3.0:   # away from the tie, where the sampled CPA (DT) could fall either side
            continue
        n = int(200 / DT)
        own = straight((-va * ta, 0.0), 0.0, va, n)          # north through the origin at ta
        other = straight((0.0, vb * tb), 270.0, vb, n)       # west through the origin at tb
        e = encounter(np.arange(n) * DT, own[0], own[1], other[0], 7.0, [], [], [])
        assert e["own_astern"] is bool(ta > tb)


def test_that_the_course_change_is_measured_from_the_manoeuvre_start_and_signed_to_starboard():
    n = 200
    t = np.arange(n) * DT
    course = np.where(t < 20.0, 0.0, np.radians(np.minimum(40.0, 4.0 * (t - 20.0))))   # 40 deg to starboard
    vel = 0.4 * np.column_stack([np.cos(course), np.sin(course)])
    pos = np.vstack([[0.0, 0.0], np.cumsum(vel[:-1] * DT, axis=0)])
    own = (np.column_stack([pos, course]), vel)
    other = straight((200.0, 200.0), 0.0, 0.0, n)   # far off: the CPA is at the end, not passed
    modes = ["free"] * 30 + ["colregs"] * (n - 30)
    e = encounter(t, own[0], own[1], other[0], 7.0, modes, ["give_way"] * n, [False] * n)
    assert e["manoeuvre_start_s"] == pytest.approx(15.0)
    assert e["max_course_change_deg"] == pytest.approx(40.0)
    assert e["passed"] is False and e["compliant"] is None and e["rule_8"] is None   # not passed: not judged
    port = (np.column_stack([pos * [1, -1], -course]), vel * [1, -1])
    e = encounter(t, port[0], port[1], other[0] * [1, -1, 1], 7.0, modes, ["give_way"] * n, [False] * n)
    assert e["max_course_change_deg"] == pytest.approx(-40.0)


def test_that_a_far_vessel_without_a_role_is_no_contact_and_stand_on_is_not_judged():
    n = 200
    own = straight((0.0, 0.0), 0.0, 0.4, n)
    far = straight((0.0, 60.0), 0.0, 0.4, n)
    crosser = straight((20.0, -20.0), 90.0, 0.4, n)   # from port: own stands on
    res = fake_run({"own": own, "far": far, "crosser": crosser},
                   {"far": ["none"] * n, "crosser": ["stand_on"] * n})
    encs, agg = encounter_metrics(res)
    assert [e["contact"] for e in encs] == ["crosser"]
    assert encs[0]["compliant"] is None
    assert agg["all"] == {"judged": 0, "compliant": 0, "rate": None}


def test_that_the_side_and_astern_helpers_follow_the_ned_conventions():
    own = np.array([0.0, 0.0, 0.0])                     # heading north
    assert passing_side(own, np.array([0.0, -5.0])) == "port"   # west of a north-going vessel
    assert passing_side(own, np.array([1.0, 5.0])) == "starboard"
    other = np.array([0.0, 0.0, math.pi / 2])            # heading east
    assert own_astern(np.array([3.0, -1.0]), other) is True
    assert own_astern(np.array([3.0, 1.0]), other) is False


def test_that_the_aggregate_counts_verdicts_per_first_role():
    encs = [{"first_role": "head_on", "compliant": True}, {"first_role": "head_on", "compliant": False},
            {"first_role": "give_way", "compliant": True}, {"first_role": "stand_on", "compliant": None}]
    agg = aggregate(encs)
    assert agg["head_on"] == {"judged": 2, "compliant": 1, "rate": 0.5}
    assert agg["give_way"] == {"judged": 1, "compliant": 1, "rate": 1.0}
    assert agg["overtaking"]["rate"] is None
    assert agg["all"] == {"judged": 3, "compliant": 2, "rate": pytest.approx(2 / 3)}


# -- issue 10: Rule 8 and the route metrics ----------------------------------------------------
def turning_track(change_deg, start_turn_s, n):
    """Own north at 0.4 m/s, turning to starboard by change_deg at start_turn_s (instantly)."""
    t = np.arange(n) * DT
    course = np.where(t >= start_turn_s, math.radians(change_deg), 0.0)
    vel = 0.4 * np.column_stack([np.cos(course), np.sin(course)])
    pos = np.vstack([np.zeros(2), np.cumsum(vel[:-1] * DT, axis=0)])
    return np.column_stack([pos, course]), vel


@pytest.mark.parametrize("change,start,expected", [(40.0, 10.0, True), (20.0, 10.0, False), (40.0, 80.0, False)],
                         ids=["apparent-and-early", "too-small", "too-late"])
def test_that_rule_8_wants_a_large_and_early_course_change(change, start, expected):
    n = 301                                       # 150 s
    own_eta, own_vel = turning_track(change, start, n)
    other_eta, _ = straight((60.0, 0.0), 180.0, 0.2, n)
    dist = np.hypot(*(own_eta[:, :2] - other_eta[:, :2]).T)
    t_cpa = int(np.argmin(dist)) * DT
    assert t_cpa < 145.0 and (t_cpa - start >= 20.0) == (start < 50.0)   # early is 20 s or more before the CPA
    modes = ["free" if k * DT < start - DT else "colregs" for k in range(n)]   # the band one step before the turn
    e = encounter(np.arange(n) * DT, own_eta, own_vel, other_eta, 7.0, modes, ["give_way"] * n, [True] * n)
    assert e["rule_8"] is expected
    assert e["max_course_change_deg"] == pytest.approx(change)


def test_that_the_undisturbed_time_is_the_route_at_cruise_then_the_exponential_slowdown():
    from tools.encounters import undisturbed_time_s
    # 40 m at 0.4 m/s, |U| = d / 5 s inside 2 m: 38 / 0.4 + 5 ln(2 / 0.5)
    assert undisturbed_time_s(40.0, 0.4, 5.0, 0.5) == pytest.approx(95.0 + 5.0 * math.log(4.0))
    assert undisturbed_time_s(1.0, 0.4, 5.0, 0.5) == pytest.approx(5.0 * math.log(2.0))


def test_that_an_undisturbed_run_has_route_ratio_one_and_no_delay():
    # the real pilot alone on a 40 m route: the formula's time is what the hull takes (within 2 s),
    # and the path is the straight line
    from companion import config
    from tools.encounters import route_metrics
    from tools.run_scenario import run
    sc = config.from_mapping(Scenario, {"name": "alone", "duration_s": 150.0, "vessel": [
        {"name": "own", "position_m": [0.0, 0.0], "heading_deg": 0.0, "speed_mps": 0.4, "target_m": [40.0, 0.0],
         "disc_radius_m": 3.5, "hull_radius_m": 2.0}]}, source="test")
    m = route_metrics(run(sc, SETTINGS))["own"]
    assert m["path_ratio"] == pytest.approx(1.0, abs=0.02)
    assert abs(m["delay_s"]) < 2.0
    assert m["max_course_change_deg"] < 2.0


def test_that_the_side_and_astern_come_from_own_position_and_heading_not_the_origin():
    # own at (0, 10) heading north, the other at (0, 5): west of her, port (the offset is other - own)
    assert passing_side(np.array([0.0, 10.0, 0.0]), np.array([0.0, 5.0])) == "port"
    east = np.array([0.0, 0.0, math.pi / 2])            # heading east: north of her is port, south starboard
    assert passing_side(east, np.array([5.0, 0.0])) == "port" and passing_side(east, np.array([-5.0, 0.0])) == "starboard"
    # 2 m south of a ship heading north from (10, 0), 30 m to the east of her: still abaft her beam
    assert own_astern(np.array([8.0, 30.0]), np.array([10.0, 0.0, 0.0])) is True


def test_that_overtaking_is_compliant_while_the_discs_stay_apart_touching_included():
    from tools.encounters import compliant
    kw = {"passed": True, "side": "starboard", "astern": False}
    assert compliant("overtaking", min_separation_m=0.0, **kw) is True     # eq. 8: Delta >= 0
    assert compliant("overtaking", min_separation_m=-0.01, **kw) is False
    assert compliant("overtaking", min_separation_m=1.0, passed=False, side="port", astern=False) is None
    assert compliant("stand_on", min_separation_m=-5.0, **kw) is None


def test_that_an_encounter_is_a_contact_within_the_band_or_one_given_a_role():
    # band = d_CR + hysteresis = 10.5 m of disc separation (discs 3.5 + 3.5): a ship passing 17 m abeam
    # (least separation 10.0 m) is an encounter, one 18 m abeam (11.0 m) is not, a far one with a role is.
    g = SETTINGS.guidance
    assert g.d_cr_m + g.hysteresis_m == 10.5
    n = 200
    own = straight((0.0, 0.0), 0.0, 0.4, n)
    tracks = {"own": own, "near": straight((40.0, 17.0), 180.0, 0.4, n), "far": straight((40.0, 18.0), 180.0, 0.4, n),
              "seen": straight((40.0, -40.0), 180.0, 0.4, n)}
    res = fake_run(tracks, {"near": ["none"] * n, "far": ["none"] * n, "seen": ["give_way"] * n})
    encs, _ = encounter_metrics(res)
    assert [e["contact"] for e in encs] == ["near", "seen"]
    assert encs[0]["cpa_separation_m"] == pytest.approx(10.0) and encs[0]["first_role"] is None
