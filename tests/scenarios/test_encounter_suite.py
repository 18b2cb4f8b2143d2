"""The Imazu encounter suite and random campaigns: no disc overlap, every vessel arrives, rule-
compliant passing sides. A fast subset by default; the whole suite and the campaigns with -m slow."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import campaign
from tools.perception import NoisyAis, campaign_noise
from tools.run_scenario import run, summarize

SUITE = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "encounters"
ALL = sorted(SUITE.glob("imazu_*.toml"))
FAST = [SUITE / f"imazu_{c:02d}_{v}.toml" for c in (1, 2, 5, 13) for v in ("traffic", "all")]
SETTINGS = load_settings()
# Known misses of the default (velocity-obstacle) method, safe but on the wrong side: in Imazu 13 with
# every ship cooperating, ts2 (give-way to own) passes ahead of own at 0.53 m of separation while own
# and ts3 manoeuvre too (the paper's method passes it astern). Not yet understood.
KNOWN_RULE_MISSES = {"imazu_13_all": [("ts2", "own")]}


def check(summary):
    assert summary["min_separation_m"] >= 0.0, summary["min_separation_m"]
    assert summary["collisions"] == 0
    for name, v in summary["vessels"].items():
        assert not v["controlled"] or v["arrived"], f"{name} did not arrive"


# Target courses of Imazu's 22 cases as published (Sawada, Sato & Majima 2021, the encounters
# README's table), typed here independently of tools.make_imazu.
PUBLISHED_COURSES_DEG = {
    1: (180,), 2: (270,), 3: (0,), 4: (45,), 5: (180, 270), 6: (350, 315), 7: (0, 315), 8: (180, 270),
    9: (330, 270), 10: (270, 15), 11: (90, 330), 12: (315, 350), 13: (180, 10, 45), 14: (350, 315, 270),
    15: (0, 315, 270), 16: (45, 90, 270), 17: (0, 10, 315), 18: (225, 345, 330), 19: (15, 345, 225),
    20: (0, 345, 270), 21: (345, 15, 270), 22: (0, 315, 270),
}
OVERTAKING_CASES = (3, 7, 15, 17, 20, 22)


def test_that_every_suite_file_has_the_published_courses_and_meets_at_m():
    assert len(ALL) == 44
    for case, courses in PUBLISHED_COURSES_DEG.items():
        t_meet = 120.0 if case == 18 else 80.0
        for variant in ("traffic", "all"):
            sc = load_scenario(SUITE / f"imazu_{case:02d}_{variant}.toml")
            own, *targets = sc.vessel
            assert own.heading_deg == 0.0 and own.speed_mps == pytest.approx(0.4)
            assert [t.heading_deg % 360 for t in targets] == [float(c) for c in courses]
            for i, t in enumerate(targets):
                slow = case in OVERTAKING_CASES and i == 0
                assert t.speed_mps == pytest.approx(0.15 if slow else 0.3)
                assert t.controlled == (variant == "all")
            for v in sc.vessel:   # every ship at M = [0, 0] at T on its straight line (2 cm: file rounding)
                at_m = v.pos_ned_m + v.vel_ned_mps * t_meet
                assert np.hypot(*at_m) < 0.02, (case, variant, v.name, at_m)


@pytest.mark.parametrize("path", FAST, ids=[p.stem for p in FAST])
def test_that_an_imazu_encounter_keeps_discs_apart_and_passes_by_the_rules(path):
    summary = summarize(run(load_scenario(path), SETTINGS))
    check(summary)
    misses = [e for e in summary["encounters"] if e["first_role"] in ("head_on", "give_way") and e["compliant"] is False]
    if path.stem in KNOWN_RULE_MISSES:   # strict: once it passes by the rules, this entry must go
        assert [(e["vessel"], e["contact"]) for e in misses] == KNOWN_RULE_MISSES[path.stem]
    else:
        assert not misses, misses
    assert summary["colregs"]["all"]["judged"] >= 1


@pytest.mark.slow
@pytest.mark.parametrize("path", ALL, ids=[p.stem for p in ALL])
def test_that_every_imazu_encounter_keeps_discs_apart(path):
    check(summarize(run(load_scenario(path), SETTINGS)))


@pytest.mark.slow
@pytest.mark.parametrize("path", ALL, ids=[p.stem for p in ALL])
def test_that_every_imazu_encounter_is_free_of_hull_collisions_with_ais_noise(path):
    summary = summarize(run(load_scenario(path), SETTINGS, perception=NoisyAis(campaign_noise(1), SETTINGS.tracking)))
    assert summary["collisions"] == 0


@pytest.mark.slow
@pytest.mark.timeout(1800)   # 200 runs: past the default 300 s on a loaded 2-core machine
def test_that_a_200_encounter_random_campaign_passes(tmp_path):
    code = campaign.main(["--random", "200", "--seed", "1", "--out", str(tmp_path), "--jobs", "2", "--quiet"])
    tot = json.loads((tmp_path / "campaign.json").read_text())
    assert tot["collisions"] == 0 and tot["min_separation_m"] >= 0.0 and tot["arrived_fraction"] == 1.0, tot["failed"]
    assert code == 0


@pytest.mark.slow
@pytest.mark.timeout(1800)   # 200 runs: past the default 300 s on a loaded 2-core machine
def test_that_a_200_encounter_random_campaign_with_ais_noise_has_no_hull_collision(tmp_path):
    campaign.main(["--random", "200", "--seed", "1", "--noise", "--out", str(tmp_path), "--jobs", "2", "--quiet"])
    tot = json.loads((tmp_path / "campaign.json").read_text())
    assert tot["collisions"] == 0, tot["failed"]


# -- issue 10: traffic faster than us that does not give way ---------------------------------------
FAST_SUITE = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "encounters_fast"
FAST_ALL = sorted(FAST_SUITE.glob("*.toml"))
FAST_SUBSET = [FAST_SUITE / f"{n}.toml" for n in ("astern_20_o1", "quarter_port160_18", "crossing_30_20")]
NEW = replace(SETTINGS, guidance=replace(SETTINGS.guidance, method="velocity_obstacle", trigger="risk"))


def test_that_the_fast_suite_files_are_what_the_generator_writes_and_meet_at_m():
    from tools.make_fast_encounters import suite
    files = suite()
    assert len(FAST_ALL) == len(files) >= 60
    for p in FAST_ALL:
        assert p.read_text() == files[p.stem]
    for p in FAST_ALL:   # independent of the generator: every target's line meets own's near M
        sc = load_scenario(p)
        own = sc.vessel[0]
        for v in sc.vessel[1:]:
            r, w = v.pos_ned_m - own.pos_ned_m, v.vel_ned_mps - own.vel_ned_mps
            t = -float(r @ w) / float(w @ w)
            assert t > 0 and np.hypot(*(r + w * t)) < v.disc_radius_m + own.disc_radius_m, (p.stem, v.name)


@pytest.mark.parametrize("path", FAST_SUBSET, ids=[p.stem for p in FAST_SUBSET])
def test_that_faster_traffic_that_does_not_give_way_is_kept_clear_of(path):
    summary = summarize(run(load_scenario(path), NEW))
    assert summary["escapability"]["label"] == "escapable"
    check(summary)


@pytest.mark.slow
@pytest.mark.parametrize("path", FAST_ALL, ids=[p.stem for p in FAST_ALL])
def test_that_every_escapable_fast_encounter_is_kept_clear_and_the_rest_is_said(path):
    summary = summarize(run(load_scenario(path), NEW))
    if summary["escapability"]["label"] == "escapable" or summary["min_separation_m"] >= 0.0:
        check(summary)   # a marginal encounter kept clear (popup_astern_16 +0.83 m) owes no 'cannot clear'
    else:   # physics: report it, early, and arrive anyway
        assert summary["colav"]["messages"], "no 'cannot clear' message"
        assert summary["colav"]["messages"][0]["t_s"] <= 2.0
        assert all(v["arrived"] for v in summary["vessels"].values() if v["controlled"])


# -- escapable overlaps found by the random campaigns (issue 10), regenerated from (family, seed, index) --
# Each overlapped with the velocity-obstacle default before the fix named (min disc separation, m; n: AIS noise).
# Fixed by the planned-motion 'past' (colregs.manoeuvre on the planned motion):
PAST_REGRESSIONS = [
    ("fast", 3, 851, False),   # -0.055: two cooperating vessels side by side, bias toggled each step ('past'
                               # judged on the measured velocities; now on the planned motion)
    ("fast", 3, 1958, False),  # -0.051: the same, found later by the 10^4 campaign (fixed by the same change)
]
# Fixed by the look-ahead escape (companion/guidance/escape.py, pilot._escape_faster): each ran ahead of 2-3
# targets faster than our top speed inside the cone truncated at the band time, and was caught after it.
ESCAPE_REGRESSIONS = [
    ("fast", 3, 215, False), ("fast", 3, 942, False), ("fast", 3, 1663, False), ("fast", 3, 1968, False),
    ("fast", 3, 2682, False), ("fast", 3, 3242, False),          # -0.38, -0.63, -0.33, -1.57, -1.95, -1.32
    ("fast", 3, 2531, False),    # -0.033 (two cooperating vessels and faster traffic)
    ("fast", 30, 84, False),     # +0.29 but no arrival (two cooperating vessels kept biased; arrives now)
    ("fast", 31, 140, True), ("fast", 31, 168, True), ("fast", 21, 91, True), ("fast", 21, 27, True),
                                 # noise: -0.64, -0.81, -1.41, -0.33
    # kept clear before and after (a whole-cone change broke them): cooperating ts1 against a faster target
    ("fast", 20, 59, False), ("fast", 20, 78, False),
    ("fast", 20, 3, False),      # +0.005 with the first look-ahead: slow escapes toggled course every 2 s (the
                                 # escape held is now a commitment: +1.75)
    # two faster targets converging: the escape set closed before either was one band time away; a faster
    # contact now enters the band at two band times (companion.pilot.plan_velocity)
    ("fast", 30, 86, False),     # -0.18 (+0.31 before the look-ahead), +2.94 now
]
# Broken (or not fixed) by the look-ahead under AIS noise (10^4 campaign of seed 4), fixed by holding the max-CPA
# answer within the slack and latching "faster than our top speed" with 0.1 m/s of hysteresis:
NOISE_ESCAPE_REGRESSIONS = [
    ("fast", 4, 357, True),      # -1.157: max-CPA answers swapped sides with each AIS report
    ("fast", 4, 451, True),      # -1.895: cooperating ts1 vs ts2 (0.51 m/s read 0.62): max-CPA answers swapped sides
    ("fast", 4, 609, True),      # -0.175 (three controlled: max-CPA answers swapped sides)
    ("fast", 4, 930, True),      # -0.640: a 0.55 m/s contact read 0.46-0.61 m/s switched the look-ahead on and off
    ("fast", 4, 280, True),      # -0.488 (failed before the look-ahead too)
    ("fast", 4, 2147, True), ("fast", 4, 2427, True), ("fast", 4, 2574, True), ("fast", 4, 2622, True),
                                 # later finds of the same campaign: -1.58, -0.27, -0.89, -1.89 (+2.7 to +4.1 now)
    # the campaign's AIS model dropped a contact silent for 30 s even inside the band; the node holds it
    # (tools.perception.NoisyAis hold_band_m, as companion.node.loop):
    ("fast", 4, 1172, True),     # -0.563: ts2 (0.36 m/s) 6 m off, 44 s between its reports: dropped, re-found at 0 m
    ("fast", 4, 1230, True),     # +1.82 but no arrival
    # the max-CPA hold of 1 m kept a course 1 m worse than the best to the overlap; 0.3 m (ESCAPE_MAX_CPA_HOLD_M):
    ("fast", 4, 1775, True),     # -0.486 with the 1 m hold (-0.308 on 523c9a9), +0.285 then; -0.516 since
                                 # the grown disc; +2.108 with escape_keeps_side (session 21; SIDE_REGRESSIONS)
    ("fast", 4, 2815, True), ("fast", 4, 3184, True),
                                 # later finds of the seed-4 campaign on 523c9a9: -1.08, -0.16 (+3.97, +3.37 now)
]
# The seed-5 noise campaign (code 3cf58f4, README issue 10). Non-arrivals (path ratio 2.8-3.1) and overlaps
# fixed by the early band for faster traffic (companion.pilot.plan_velocity, 554d5e0):
EARLY_BAND_REGRESSIONS = [
    ("fast", 5, 161, True), ("fast", 5, 1346, True), ("fast", 5, 2248, True),   # no arrival
    ("fast", 5, 963, True), ("fast", 5, 1807, True),                            # -0.407, -0.321
]
# ... and by the disc as it will have grown h_s later, at most 0.7 m (companion.pilot._grown_discs): the cone
# held the disc of now while it grew between AIS reports. No arrival with the early band: 100, 221, 2452 (each
# arrived with the early band reverted); 550 (same-speed port crosser run beside for 230 s) failed before it too.
GROWTH_REGRESSIONS = [
    ("fast", 5, 100, True), ("fast", 5, 221, True), ("fast", 5, 2452, True), ("fast", 5, 550, True),
    ("fast", 31, 50, True),      # no arrival with the growth uncapped: a stopped vessel's disc walled off our target
    ("fast", 31, 272, True),     # no arrival with a 1 m cap (late after 250 s beside slow traffic)
    ("fast", 5, 3070, True),     # -0.338: cooperating ts2 vs ts3 read 0.44 m/s for 0.53, perceived separation -0.8 m
                                 # (+0.60 now)
    ("fast", 5, 3202, True),     # no arrival (1 of 2)
]
# Session 14's two fixes, opt-in ([guidance] keys, default off until a 10^4 proof runs on them): these cases run
# with both keys on (SESSION_14_FIXES).
SESSION_14_FIXES = ("guidance.max_cpa_apart_later=true", "guidance.escape_out_of_path=true")
# The seed-8 noise proof (snapshot 031ff54): with every velocity overlapping (the tracked disc came up around us),
# the max-CPA ties went to the nearest U', which opened the range at a few cm/s (companion.guidance.escape,
# avoidance.max_cpa_velocity: with max_cpa_apart_later to the velocity apart again over the horizon's second half).
# No arrival:
MAX_CPA_TIE_REGRESSIONS = [
    ("fast", 8, 969, True), ("fast", 8, 1267, True),     # 1 of 2 arrived each (both arrive now)
]
# No arrival: the look-ahead ran ahead on the track of a contact about as fast as us (clear over its horizon, so
# held for 100-200 s); with escape_out_of_path a clear escape also ends out of the faster contacts' path
# (escape.escape_velocity terminal_s, Rule 17(b)). The seed-5 ones of session 13 (224, 410, 1425 open since the early band; 4174, 5511
# found later) and the seed-8 proof's:
TERMINAL_REGRESSIONS = [
    ("fast", 5, 224, True), ("fast", 5, 410, True), ("fast", 5, 1425, True), ("fast", 5, 4174, True),
    ("fast", 5, 5511, True),
    ("fast", 8, 542, True),      # 1 of 2 arrived
    ("fast", 8, 1796, True),
    ("fast", 8, 3285, True),     # 1 of 2 arrived (found later; arrives with the out-of-path check, not traced further)
]
# In the default run (a few seconds each): the hull collision and the seed-30 overlap of the last measurement,
# and the seed-5 overlap the grown disc fixed.
DEFAULT_REGRESSIONS = [
    ("fast", 3, 2075, False),    # -3.761: the hulls touched (3 targets faster than our top speed)
    ("fast", 30, 60, False),     # -0.914
    ("fast", 5, 1998, True),     # -0.018: 40 s 1-3 m beside a slow contact, its disc grew ~2 m between reports
                                 # and the perceived separation sank to -0.8 m (+2.87 with the grown disc)
]
# In the default run with SESSION_14_FIXES: the seed-8 overlap of the max-CPA tie, the look-ahead's non-arrival.
DEFAULT_FIXES_REGRESSIONS = [
    ("fast", 8, 1415, True),     # -0.544: ts2 first tracked inside its 4 m (2 sigma) disc; every look-ahead candidate
                                 # scored the overlap of now and the hold kept a near-stop 15 s (+0.51 with the fix)
    ("fast", 8, 2171, True),     # no arrival: 180 s at top speed ahead of ts2 (0.53 m/s, read faster) on its track
]
# The fresh seed-10 side by side (AIS noise, contacts heard 60 s before the start): the default's one escapable
# overlap, -0.441 m, the same with the role hold. ts2 (cooperating, 0.365 m/s) must cross the track of ts1 (0.75
# m/s, holding course) to reach its target; the look-ahead's clear answer changed side five times in 27 s, across
# ts1's track ahead of it and back, and ts2 ended 6.6 m off the track as ts1 passed (README, Open). +3.13 with
# escape_out_of_path (a clear escape ends out of ts1's path). Each case here runs with the 60 s warm-up
# (tools.campaign --ais-warmup 60).
WARMUP_FIXES_REGRESSIONS = [
    ("fast", 10, 275, True),
]
# ... and by the default since session 21 ([guidance] escape_keeps_side): a held look-ahead escape that ends out of
# a faster contact's path keeps to its side of that track while one candidate there is clear, where U leads across
NO_SIDE = ("guidance.escape_keeps_side=false",)
SIDE_REGRESSIONS = [
    ("fast", 10, 275, True, 60.0),   # -0.441: the look-ahead's clear answer changed side five times (+3.05 now)
    ("fast", 4, 1775, True, 0.0),    # -0.516: two of ts2's reports lost in a row, then no clear candidate (+2.11)
]
NO_SIDE_BROKEN = ("without escape_keeps_side: fast-10-00275 -0.441 (seed 10, AIS noise, 60 s warm-up; the look-ahead's "
                  "clear answer changed side five times across a faster contact's track ahead of it), fast-4-01775 "
                  "-0.516 (AIS noise, cold start: 26 s unheard, then no clear candidate)")
# The keys' 10^4 proof's one overlap, keys on and off alike (-0.201): two of ts2's speed reports read -2.8 and -3.8
# sigma low, the track took ~90 % of each and read ts2 stopped (0.016 m/s), a static contact had no role, and ts1
# crossed its bow. With the role hold ([colregs] stopped_role_hold_s = 30, the default since session 19) the role
# outlasts that reading: +0.144, keys off and on. Run with the 60 s warm-up; without the hold (0) it stays a strict
# xfail (NO_HOLD_BROKEN).
STOPPED_ROLE_REGRESSIONS = [
    ("fast", 11, 5956, True),
]
ROLE_HOLD = ("colregs.stopped_role_hold_s=30",)
NO_HOLD = ("colregs.stopped_role_hold_s=0",)
NO_HOLD_BROKEN = ("-0.201 without the role hold, keys on and off (the keys' 10^4 proof, seed 11, AIS noise, 60 s "
                  "warm-up): two of ts2's speed reports read -2.8 and -3.8 sigma low, the track read ts2 stopped, its "
                  "role ended and ts1 crossed its bow; +0.144 with the hold (the default)")

# The default's noisy 10^4 proof's one overlap (session 20, seed 13, AIS noise, 60 s warm-up): ts1 heard nothing of own
# for 34 s (reports lost), its track's disc grew to R + 16 m around a mean position 3-9 m off, no velocity kept that
# disc clear, and the max-CPA answer over enlarged discs ran from it into ts2 (-0.452). [guidance]
# relax_uncertainty_margin (the default since session 21) ranks the max-CPA fallback by the tracks' own discs:
# +4.24 alone; max_cpa_weighs_all (ties in the phantom's overlap go to the next worst, ts2): +2.95 alone; both +4.28.
MARGIN_REGRESSIONS = [
    ("fast", 13, 7156, True),
]
EACH_FALLBACK_FIX = [("guidance.max_cpa_weighs_all=false",), ("guidance.relax_uncertainty_margin=false",)]
NO_RELAX = ("guidance.relax_uncertainty_margin=false", "guidance.max_cpa_weighs_all=false")
NO_RELAX_BROKEN = ("-0.452 without both fallback keys (seed 13, AIS noise, 60 s warm-up): a 34 s gap in ts1's reports "
                   "of own grew own's disc to R + 16 m and the max-CPA answer ran from it into ts2; +4.28 with both")


def _regression_id(case):
    family, seed, index, noise = case
    return f"{family}-{seed}-{index:05d}" + ("-noise" if noise else "")


# Broken by a later change, kept visible: strict, so fixing it turns the xfail into a failure to remove it here.
KNOWN_BROKEN = {   # (fast-4-01775, the last overlap here, is kept clear by escape_keeps_side since session 21)
    ("fast", 5, 2248, True): "no arrival since escape_keeps_side (session 21; +3.36 m, clear): three of its steps chose "
                             "another clear escape and the slow run's path (237 s of delay before) diverged",
    ("fast", 5, 100, True): "one of 3 vessels short of its target since the role hold became the default (session 19, "
                            "found in session 21; +2.48 m, clear): it arrives with colregs.stopped_role_hold_s = 0",
}


def _params(cases):
    return [pytest.param(*c, id=_regression_id(c), marks=pytest.mark.xfail(strict=True, reason=KNOWN_BROKEN[c]))
            if c in KNOWN_BROKEN else pytest.param(*c, id=_regression_id(c)) for c in cases]


def _run_campaign_case(family, seed, index, noise, overrides=(), ais_warmup_s=0.0):
    import zlib
    from tools import campaign_random
    stem = campaign_random.scenario_name(family, seed, index)
    spec = campaign.RunSpec(stem, "default", campaign.settings_for(None, list(overrides)), f"{family}:{seed}:{index}",
                            None,
                            (seed ^ zlib.crc32(stem.encode())) if noise else None,   # tools.campaign.plan's seed
                            ais_warmup_s=ais_warmup_s)
    row = campaign.run_one(spec)["row"]
    assert not row["error"], row["error"]
    assert row["escapability"] == "escapable"
    assert row["min_separation_m"] >= 0.0 and row["collisions"] == 0, row["min_separation_m"]
    assert row["arrived"] == row["controlled"]


@pytest.mark.parametrize("family,seed,index,noise", DEFAULT_REGRESSIONS,
                         ids=[_regression_id(c) for c in DEFAULT_REGRESSIONS])
def test_that_faster_traffic_from_the_campaigns_is_escaped_sideways(family, seed, index, noise):
    _run_campaign_case(family, seed, index, noise)


@pytest.mark.parametrize("family,seed,index,noise", DEFAULT_FIXES_REGRESSIONS,
                         ids=[_regression_id(c) for c in DEFAULT_FIXES_REGRESSIONS])
def test_that_session_14s_opt_in_fixes_keep_their_cases_clear_and_arriving(family, seed, index, noise):
    _run_campaign_case(family, seed, index, noise, SESSION_14_FIXES)


@pytest.mark.parametrize("family,seed,index,noise", _params(WARMUP_FIXES_REGRESSIONS))
def test_that_session_14s_opt_in_fixes_keep_the_fresh_seeds_overlap_clear(family, seed, index, noise):
    _run_campaign_case(family, seed, index, noise, SESSION_14_FIXES, ais_warmup_s=60.0)


@pytest.mark.parametrize("family,seed,index,noise,warmup", SIDE_REGRESSIONS,
                         ids=[_regression_id(c[:4]) for c in SIDE_REGRESSIONS])
def test_that_the_default_crossing_a_faster_contacts_track_keeps_to_one_side(family, seed, index, noise, warmup):
    _run_campaign_case(family, seed, index, noise, ais_warmup_s=warmup)   # the default: escape_keeps_side


@pytest.mark.parametrize("family,seed,index,noise,warmup",
                         [pytest.param(*c, id=_regression_id(c[:4]), marks=pytest.mark.xfail(strict=True,
                                                                                              reason=NO_SIDE_BROKEN))
                          for c in SIDE_REGRESSIONS])
def test_that_without_keeping_its_side_the_escape_crosses_a_faster_contacts_track_and_back(family, seed, index, noise,
                                                                                            warmup):
    _run_campaign_case(family, seed, index, noise, NO_SIDE, ais_warmup_s=warmup)


@pytest.mark.parametrize("family,seed,index,noise", MARGIN_REGRESSIONS,
                         ids=[_regression_id(c) for c in MARGIN_REGRESSIONS])
@pytest.mark.parametrize("overrides", [()] + EACH_FALLBACK_FIX, ids=["default", "relax_alone", "weighs_all_alone"])
def test_that_a_stale_tracks_margin_does_not_drive_a_vessel_into_a_fresh_contact(family, seed, index, noise,
                                                                                  overrides):
    _run_campaign_case(family, seed, index, noise, overrides, ais_warmup_s=60.0)


@pytest.mark.parametrize("family,seed,index,noise",
                         [pytest.param(*c, id=_regression_id(c), marks=pytest.mark.xfail(strict=True,
                                                                                         reason=NO_RELAX_BROKEN))
                          for c in MARGIN_REGRESSIONS])
def test_that_without_either_fallback_fix_a_stale_tracks_disc_drives_a_vessel_into_a_fresh_contact(family, seed,
                                                                                                    index, noise):
    _run_campaign_case(family, seed, index, noise, NO_RELAX, ais_warmup_s=60.0)


@pytest.mark.parametrize("family,seed,index,noise",
                         [pytest.param(*c, id=_regression_id(c), marks=pytest.mark.xfail(strict=True,
                                                                                         reason=NO_HOLD_BROKEN))
                          for c in STOPPED_ROLE_REGRESSIONS])
def test_that_without_the_role_hold_a_contact_read_stopped_by_one_speed_report_is_missed(family, seed, index, noise):
    _run_campaign_case(family, seed, index, noise, NO_HOLD, ais_warmup_s=60.0)


@pytest.mark.parametrize("family,seed,index,noise", STOPPED_ROLE_REGRESSIONS,
                         ids=[_regression_id(c) for c in STOPPED_ROLE_REGRESSIONS])
@pytest.mark.parametrize("keys", [(), SESSION_14_FIXES], ids=["keys_off", "keys_on"])
def test_that_the_role_hold_keeps_a_contact_read_stopped_by_one_speed_report_in_its_role(family, seed, index, noise,
                                                                                         keys):
    _run_campaign_case(family, seed, index, noise, tuple(keys), ais_warmup_s=60.0)   # the default: the hold


def test_that_the_role_hold_does_not_keep_own_giving_way_to_a_drifter_at_the_static_threshold():
    # tests/tiny_campaign.py's drifter (0.05 m/s, static_speed_mps) 9 m abeam under the campaign's AIS noise reads
    # slow every other report. Held from a role begun at that speed, the give-way role turned own 90 deg toward
    # it: 14 s in the emergency band, path ratio 3.3, no arrival in 60 s. The hold is for a contact that read
    # clearly underway (at least twice static_speed_mps) when its role began.
    import zlib
    from tests.tiny_campaign import tiny
    spec = campaign.RunSpec("t0", "hold", campaign.settings_for(None, list(ROLE_HOLD)), "t0.toml", tiny("t0", 6.0),
                            zlib.crc32(b"t0"))   # tools.campaign.plan's noise seed of t0 at --seed 0
    row = campaign.run_one(spec)["row"]
    assert not row["error"], row["error"]
    assert row["arrived"] == 1 and row["min_separation_m"] >= 0.0
    assert row["time_emergency_s"] == 0.0 and row["path_ratio"] < 1.2, (row["time_emergency_s"], row["path_ratio"])


@pytest.mark.slow
@pytest.mark.parametrize("family,seed,index,noise", _params(PAST_REGRESSIONS + ESCAPE_REGRESSIONS
                                                             + NOISE_ESCAPE_REGRESSIONS + EARLY_BAND_REGRESSIONS
                                                             + GROWTH_REGRESSIONS))
def test_that_the_campaigns_escapable_overlaps_are_kept_clear(family, seed, index, noise):
    _run_campaign_case(family, seed, index, noise)


@pytest.mark.slow
@pytest.mark.parametrize("family,seed,index,noise", _params(MAX_CPA_TIE_REGRESSIONS + TERMINAL_REGRESSIONS))
def test_that_session_14s_opt_in_fixes_keep_the_campaigns_cases_clear_and_arriving(family, seed, index, noise):
    _run_campaign_case(family, seed, index, noise, SESSION_14_FIXES)
