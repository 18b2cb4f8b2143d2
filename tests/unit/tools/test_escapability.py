
import numpy as np
import pytest

from companion import config
from companion.scenario import Scenario
from companion.settings import load_settings
from companion.vessel import load_vessel
from tools.escapability import (Envelope, Verdict, best_separation_m, envelopes, late_tracks, manoeuvre_tracks,
                                perception_limited, run_label, scenario_verdict, scenario_verdicts)

SETTINGS = load_settings()
INNER, OUTER = envelopes(SETTINGS, load_vessel("cybership2"))


def scenario(*targets, own_speed=0.4, duration=120.0, first=()):
    vessels = [*first, {"name": "own", "position_m": [0.0, 0.0], "heading_deg": 0.0, "speed_mps": own_speed,
                        "target_m": [60.0, 0.0], "disc_radius_m": 3.5, "hull_radius_m": 2.0}]
    for i, (pos, heading, speed) in enumerate(targets):
        vessels.append({"name": f"ts{i}", "controlled": False, "position_m": list(pos), "heading_deg": heading,
                        "speed_mps": speed, "disc_radius_m": 3.5, "hull_radius_m": 2.0})
    return config.from_mapping(Scenario, {"name": "t", "duration_s": duration, "vessel": vessels}, source="test")


def test_that_a_static_contact_ahead_is_trivially_escapable():
    # 30 m ahead, discs touch at 23 m: stopping from 0.4 m/s at the inner 0.039 m/s^2 takes 0.4^2 / (2 a) = 2 m
    assert 0.4 ** 2 / (2 * INNER.accel_mps2) < 23.0
    v = scenario_verdict(scenario(((30.0, 0.0), 0.0, 0.0)), SETTINGS)
    assert v.label == "escapable" and v.inner_best_m > 0.0


def test_that_a_contact_too_close_and_too_fast_is_provably_unescapable():
    # 9 m dead astern at 1.5 m/s: it reaches own's start at 6 s; no hull at <= 0.61 m/s (outer top speed)
    # gets 7 m (the disc sum) from there in 6 s, so its disc sweeps over own's whatever own does
    assert OUTER.top_speed_mps * 9.0 / 1.5 < 7.0
    v = scenario_verdict(scenario(((-9.0, 0.0), 0.0, 1.5)), SETTINGS)
    assert v.label == "unescapable" and v.outer_best_m < 0.0


def test_that_a_faster_overtaker_is_escaped_only_by_turning():
    # 20 m astern at 0.9 m/s: running straight at any speed it catches up (0.9 > top speed), a turn escapes
    sc = scenario(((-20.0, 0.0), 0.0, 0.9))
    assert scenario_verdict(sc, SETTINGS).label == "escapable"
    straight = Envelope(0.0, INNER.accel_mps2, OUTER.top_speed_mps)       # no turn at all
    best = best_separation_m(np.zeros(2), 0.0, 0.4, 3.5, [(np.array([-20.0, 0.0]), np.array([0.9, 0.0]), 3.5)],
                             straight, 100.0)
    assert best < 0.0


def test_that_the_tracks_start_at_own_state_and_respect_the_envelope():
    pos, t = manoeuvre_tracks(np.array([1.0, 2.0]), 0.3, 0.4, INNER, 30.0)
    assert np.allclose(pos[:, 0], [1.0, 2.0])
    step = np.hypot(*np.diff(pos, axis=1).transpose(2, 0, 1)) / np.diff(t)
    assert step.max() <= max(INNER.top_speed_mps, 0.4) + 1e-9


@pytest.mark.parametrize("goal,axis,sign", [((80.0, 0.0), 0, 1), ((0.0, 80.0), 1, 1), ((-80.0, 0.0), 0, -1)],
                         ids=["ahead", "abeam", "astern"])
def test_that_the_inner_envelope_is_within_what_the_real_hull_does(goal, axis, sign):
    # the pilot on the real model, from 0.4 m/s north, sent ahead / onto the beam / astern at top speed:
    # every 5 s it is at least as far that way as the best inner unicycle manoeuvre
    from tools.run_scenario import run
    sc = config.from_mapping(Scenario, {"name": "go", "duration_s": 25.0, "vessel": [
        {"name": "own", "position_m": [0.0, 0.0], "heading_deg": 0.0, "speed_mps": 0.4, "target_m": list(goal),
         "disc_radius_m": 3.5, "hull_radius_m": 2.0, "cruise_speed_mps": 0.55}]}, source="test")
    real = run(sc, SETTINGS).array("own")
    tracks, t = manoeuvre_tracks(np.zeros(2), 0.0, 0.4, INNER, 25.0)
    for t_s in (5.0, 10.0, 15.0, 20.0, 25.0):
        k_real, k_env = int(round(t_s / 0.1)), int(round(t_s / (t[1] - t[0])))
        inner_best = (sign * tracks[:, k_env, axis]).max()
        assert sign * real[k_real, axis] >= inner_best, (t_s, real[k_real, :2], inner_best)


FAR_COOPERATOR = {"name": "coop", "position_m": [0.0, 200.0], "heading_deg": 90.0, "speed_mps": 0.3,
                  "target_m": [0.0, 260.0], "disc_radius_m": 3.5, "hull_radius_m": 2.0}


def test_that_every_controlled_vessel_gets_its_own_label():
    # the cooperator 200 m abeam, opening: nothing comes near it (escapable, by the static-contact argument);
    # own has the 9 m / 1.5 m/s rammer astern of the unescapable test above; traffic gets no label
    sc = scenario(((-9.0, 0.0), 0.0, 1.5), first=(FAR_COOPERATOR,))
    verdicts = scenario_verdicts(sc, SETTINGS)
    assert {n: v.label for n, v in verdicts.items()} == {"coop": "escapable", "own": "unescapable"}
    assert scenario_verdict(sc, SETTINGS).label == "escapable"          # the first controlled: coop
    with pytest.raises(ValueError, match="traffic"):
        scenario_verdict(sc, SETTINGS, "ts0")


def test_that_a_run_is_labelled_by_the_vessels_of_its_overlaps():
    v = {"a": Verdict("escapable", 5.0, 5.0), "b": Verdict("unescapable", -2.0, -1.0),
         "c": Verdict("marginal", -1.0, 1.0)}
    # overlap a-b: a could have kept clear whatever b did -> ours
    assert run_label(v, {("a", "b"): -0.5, ("a", "c"): 3.0, ("b", "c"): 2.0}) == ("escapable", "a")
    # overlap of b with traffic only: physics, although a and c were escapable / marginal
    assert run_label(v, {("a", "b"): 1.0, ("b", "t"): -0.5, ("a", "t"): 4.0}) == ("unescapable", "b")
    assert run_label(v, {("c", "t"): -0.5, ("b", "t"): -0.1}) == ("marginal", "c")
    # no overlap: the best label over the controlled vessels (an overlap would have been ours)
    assert run_label(v, {("a", "b"): 1.0}) == ("escapable", "a")
    assert run_label({"b": v["b"]}, {("b", "t"): 2.0}) == ("unescapable", "b")


def test_that_the_summary_splits_an_overlap_by_the_overlapping_vessel():
    # own at rest, rammed at 2.5 m/s from 32 m ahead (the campaign test's reach bound: <= 5 m of the 7 m disc
    # sum in 10 s), the escapable cooperator listed first: the overlap is own's, so the run is unescapable
    from tools.run_scenario import run, summarize
    sc = scenario(((32.0, 0.0), 180.0, 2.5), own_speed=0.0, duration=30.0, first=(FAR_COOPERATOR,))
    summary = summarize(run(sc, SETTINGS))
    assert summary["min_separation_m"] < 0.0
    esc = summary["escapability"]
    assert {n: e["label"] for n, e in esc["vessels"].items()} == {"coop": "escapable", "own": "unescapable"}
    assert (esc["label"], esc["vessel"]) == ("unescapable", "own")


def head_on_run(tracked_from):
    """Own at rest at the origin, ts0 from 30 m dead ahead at 0.5 m/s straight at it: the discs (7 m) touch
    at t = 23 / 0.5 = 46 s. ``tracked_from``: the steps' times own has a track of ts0 (a predicate)."""
    from tools.run_scenario import RunResult
    sc = scenario(((30.0, 0.0), 180.0, 0.5), own_speed=0.0, duration=60.0)
    t = np.round(np.arange(0.0, 60.0 + 1e-9, 0.1), 6)
    res = RunResult(sc, SETTINGS, t_s=list(t), eta={"own": [np.zeros(3)] * len(t),
                                                   "ts0": [np.array([30.0 - 0.5 * x, 0.0, np.pi]) for x in t]},
                    vel_ned={"own": [np.zeros(2)] * len(t), "ts0": [np.array([-0.5, 0.0])] * len(t)})
    res.tracked = {"own": [("ts0",) if tracked_from(x) else () for x in t]}
    return res


def test_that_an_overlap_before_the_contact_was_tracked_in_time_is_perception_limited():
    # from t = 0 own escapes (a turn and 23 s of the inner envelope's acceleration clears 7 m abeam)
    assert scenario_verdict(head_on_run(lambda t: True).scenario, SETTINGS).label == "escapable"
    assert late_tracks(head_on_run(lambda t: True), SETTINGS) == []
    # first tracked 2 s before the discs touch: the inner envelope's 3 s lag alone leaves own where it is
    [late] = late_tracks(head_on_run(lambda t: t >= 44.0), SETTINGS)
    assert (late.vessel, late.contact) == ("own", "ts0")
    assert late.overlap_t_s == pytest.approx(46.1) and late.first_tracked_t_s == pytest.approx(44.0)
    assert late.inner_best_m < 0.0
    [never] = late_tracks(head_on_run(lambda t: False), SETTINGS)
    assert never.first_tracked_t_s is None and never.inner_best_m == -np.inf
    # tracked early, dropped, found again 2 s before: it counts from the first track (a drop is ours)
    assert late_tracks(head_on_run(lambda t: t < 10.0 or t >= 44.0), SETTINGS) == []
    # without a perception model every contact is known from the start
    res = head_on_run(lambda t: False)
    res.tracked = {}
    assert late_tracks(res, SETTINGS) == []


def test_that_a_run_is_perception_limited_only_when_every_escapable_overlap_was_late():
    v = {"a": Verdict("escapable", 5.0, 5.0), "b": Verdict("unescapable", -2.0, -1.0),
         "c": Verdict("escapable", 3.0, 3.0)}
    assert perception_limited(v, {("a", "t"): -0.5, ("b", "c"): 2.0}, {("a", "t")})
    assert not perception_limited(v, {("a", "t"): -0.5}, set())                          # a had a track: ours
    assert not perception_limited(v, {("a", "t"): -0.5, ("c", "u"): -0.2}, {("a", "t")})  # c's overlap is ours
    assert not perception_limited(v, {("b", "t"): -0.5}, {("b", "t")})     # b unescapable: apart already
    assert not perception_limited(v, {("a", "t"): 0.5}, {("a", "t")})      # no overlap
    # a pair of two escapable vessels is ours unless both were late
    assert not perception_limited(v, {("a", "c"): -0.5}, {("a", "c")})
    assert perception_limited(v, {("a", "c"): -0.5}, {("a", "c"), ("c", "a")})


class BlindUntil:
    """Perfect perception, but no contact at all before t_s (every report of it lost)."""

    def __init__(self, t_s):
        self.t_s = t_s

    def obstacles(self, world, own, t_s):
        from tools.run_scenario import obstacles_for
        return obstacles_for(world, own) if t_s >= self.t_s - 1e-9 else []


def test_that_the_summary_reports_an_overlap_with_a_contact_seen_too_late_apart():
    # own 0.4 m/s north, ts0 head-on from 40 m at 0.5 m/s: escapable from the start; blind until t = 34 s,
    # when ts0 is 40 - 0.9 * 34 = 9.4 m off (2.4 m of separation, closing 0.9 m/s: 2.7 s, inside the lag)
    from tools.run_scenario import run, summarize
    sc = scenario(((40.0, 0.0), 180.0, 0.5), duration=50.0)
    res = run(sc, SETTINGS, perception=BlindUntil(34.0))
    assert res.tracked["own"][0] == () and res.tracked["own"][-1] == ("ts0",)
    esc = summarize(res)["escapability"]
    assert summarize(res)["min_separation_m"] < 0.0
    assert esc["label"] == "escapable" and esc["perception_limited"] is True
    [late] = esc["late_tracks"]
    assert (late["vessel"], late["contact"], late["first_tracked_t_s"]) == ("own", "ts0", pytest.approx(34.0))
