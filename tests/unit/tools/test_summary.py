"""One summary for every driver: the in-process runner and the SITL driver give the same schema, and the
SITL path (truth rows + stats file) reproduces the in-process run's encounters from the truth alone."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.config import CONFIG_DIR, ConfigError
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import run_scenario, sitl
from tools.summary import PilotFigures, passed, summarize

CASE1 = load_scenario(CONFIG_DIR / "scenarios" / "paper_case1.toml")
SETTINGS = load_settings()


@pytest.fixture(scope="module")
def case1():
    res = run_scenario.run(CASE1, SETTINGS)
    return res, run_scenario.summarize(res)


def truth_rows(res) -> list[dict]:
    """The run as sim_bridge's truth.jsonl rows."""
    return [{"t_s": t, "ships": {n: {"eta": res.eta[n][k].tolist(), "vel_ned": res.vel_ned[n][k].tolist()}
                                 for n in res.names}} for k, t in enumerate(res.t_s)]


def stats_file(res, summary: dict, name: str) -> dict:
    """What a companion's stats file would hold for the same pilot outputs (companion/node.py's keys)."""
    outs, v = res.outputs[name], summary["vessels"][name]
    changes, prev = [], "free"
    for o in outs:
        if o.mode != prev:
            changes.append((o.t_s, o.mode, "")); prev = o.mode
    return {**{k: v[k] for k in ("arrived", "arrival_time_s", "max_abs_tau", "max_abs_force_n", "max_abs_azimuth_deg",
                                 "max_allocation_residual", "time_in_mode_s", "time_arrived_s")},
            "qp_us": [o.avoidance.solve_us for o in outs if o.avoidance is not None],
            "alloc_us": [o.allocation.solve_us for o in outs], "qp_fallbacks": 0, "mode_changes": changes}


def keys(obj, prefix=""):
    """Every key path of a nested dict (list items by their first element's keys)."""
    if isinstance(obj, dict):
        return {p for k, v in obj.items() for p in {prefix + k} | keys(v, prefix + k + ".")}
    if isinstance(obj, list) and obj and isinstance(obj[0], dict):
        return keys(obj[0], prefix + "[].")
    return set()


def test_that_both_drivers_write_the_same_schema_and_figures(case1):
    res, ours = case1
    stats = {n: stats_file(res, ours, n) for n in res.outputs}
    theirs = sitl.summarize_sitl(CASE1, SETTINGS, truth_rows(res), stats, res.wall_s, speedup=1.0, output="guided")
    assert keys(theirs) - keys(theirs["sitl"], "sitl.") - {"sitl"} == keys(ours)
    for key in ("min_separation_m", "min_hull_gap_m", "collisions", "sim_time_s"):
        assert theirs[key] == ours[key], key
    assert theirs["qp"]["solves"] == ours["qp"]["solves"] > 0
    for name, v in ours["vessels"].items():
        assert theirs["vessels"][name]["path_length_m"] == pytest.approx(v["path_length_m"])
    assert passed(theirs) == passed(ours) is True


def test_that_the_truth_alone_gives_the_in_process_encounters(case1):
    """The SITL driver has no pilot outputs: roles come from the rule layer on the truth. The in-process
    pilots saw the truth (perfect knowledge), so roles, CPAs and verdicts must agree."""
    res, ours = case1
    stats = {n: stats_file(res, ours, n) for n in res.outputs}
    theirs = sitl.summarize_sitl(CASE1, SETTINGS, truth_rows(res), stats, res.wall_s, speedup=1.0, output="guided")
    assert ours["encounters"], "case 1 has encounters"
    pick = ("vessel", "contact", "first_role", "cpa_time_s", "passing_side", "own_astern", "compliant")
    assert [{k: e[k] for k in pick} for e in theirs["encounters"]] == [{k: e[k] for k in pick} for e in ours["encounters"]]
    assert theirs["colregs"] == ours["colregs"]


def test_that_the_centralized_form_reports_its_solves_and_fallbacks():
    central = replace(SETTINGS, guidance=replace(SETTINGS.guidance, form="centralized"))
    res = run_scenario.run(CASE1, central)
    s = run_scenario.summarize(res)
    assert s["qp"]["form"] == "centralized"
    assert s["qp"]["solves"] == len(res.shared_qp) > 0
    assert s["qp"]["fallbacks"] == sum(fb for _, fb in res.shared_qp)


def test_that_the_sitl_driver_refuses_the_centralized_form():
    central = replace(SETTINGS, guidance=replace(SETTINGS.guidance, form="centralized"))
    with pytest.raises(ConfigError, match="decentralized"):
        sitl.check_form(central)
    sitl.check_form(SETTINGS)


def test_that_the_pass_criterion_fails_on_each_of_its_conditions(case1):
    _, ok = case1
    assert passed(ok)
    assert not passed({**ok, "min_separation_m": -0.01})
    assert not passed({**ok, "collisions": 1})
    assert not passed({**ok, "sitl": {"failure": "companion exited with 1"}})
    first = next(n for n, v in ok["vessels"].items() if v["controlled"])
    assert not passed({**ok, "vessels": {**ok["vessels"], first: {**ok["vessels"][first], "arrived": False}}})
    assert np.isfinite(ok["min_separation_m"])
    # Eq. 8 asks Delta >= 0: discs that touch (and a disc touching a zone) pass; a grounding fails.
    assert passed({**ok, "min_separation_m": 0.0}) and passed({**ok, "min_zone_clearance_m": 0.0})
    assert not passed({**ok, "min_zone_clearance_m": -0.01}) and not passed({**ok, "groundings": 1})


def test_that_the_figures_of_a_hand_made_run_are_the_hand_numbers():
    """Three steps of Case 1's vessels (discs 3.5 m, hulls 2.0 m) placed by hand; craft3 (traffic) stays at (3, 7)."""
    from tools.run_scenario import RunResult
    eta = {"craft1": [[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 0.0]],       # 3-4-5, then still: 5 m
           "craft2": [[3.0, 11.0, 0.0], [3.0, 15.0, 0.0], [6.0, 4.0, 0.0]],     # 4 m, then hypot(3, 11)
           "craft3": [[3.0, 7.0, 0.0]] * 3}
    res = RunResult(CASE1, SETTINGS, [0.0, 1.0, 2.0], {n: [np.array(e) for e in v] for n, v in eta.items()},
                    {n: [np.zeros(2)] * 3 for n in eta}, wall_s=4.0)
    pilots = {"craft1": PilotFigures(qp_us=[1.0, 2.0, 3.0], qp_fallbacks=1, alloc_us=[10.0, 30.0], alloc_calls=7),
              "craft2": PilotFigures(qp_us=[4.0], qp_solves=10, alloc_us=[20.0])}
    s = summarize(res, pilots, shared_qp=[(5.0, True), (6.0, False)])
    assert s["sim_time_s"] == 2.0 and s["realtime_factor"] == 2.0 / 4.0
    assert s["vessels"]["craft1"]["path_length_m"] == pytest.approx(5.0)
    assert s["vessels"]["craft2"]["path_length_m"] == pytest.approx(4.0 + np.hypot(3.0, 11.0))
    assert s["vessels"]["craft3"] == {"controlled": False, "path_length_m": 0.0}
    # craft1 is 3 m from craft2 (t = 2) and from craft3 (t = 1, 2): Delta = 3 - 7, hull gap 3 - 4. craft2 and
    # craft3 are 4 m apart at t = 0: hulls touching (gap 0), which is no collision.
    assert s["min_separation_m"] == pytest.approx(-4.0) and s["min_hull_gap_m"] == pytest.approx(-1.0)
    assert res.separations(hull=True)[("craft2", "craft3")][0] == 0.0
    assert s["collisions"] == 2
    # QP samples 1..6 us (np.percentile, linear): median 3.5, p99 1 + 0.99 * 5; solves 3 + 10 (counted) + 2 shared.
    assert s["qp"]["solves"] == 15 and s["qp"]["fallbacks"] == 1 + 0 + 1
    assert s["qp"]["median_us"] == pytest.approx(3.5) and s["qp"]["p99_us"] == pytest.approx(5.95)
    assert s["allocation"] == {"calls": 7 + 1, "median_us": pytest.approx(20.0), "p99_us": pytest.approx(29.8)}
    assert summarize(RunResult(CASE1, SETTINGS, res.t_s, res.eta, res.vel_ned), {})["realtime_factor"] == 0.0
