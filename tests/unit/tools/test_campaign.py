"""The campaign tool: random encounters on collision courses, built per (seed, index); the result
store's crash repair; the CLI's outputs, resume and exit codes; the collision-rate bound."""

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

from companion.scenario import load_scenario
from companion.settings import load_settings
from tests.tiny_campaign import tiny
from tools import campaign, campaign_random, run_scenario
from tools.campaign_store import ResultStore, StoreError, read_rows

OWN_TOP_SPEED_MPS = 0.55   # config/companion.toml guidance.max_speed_mps


def write_tiny(folder: Path, n: int, **kw) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        (folder / f"t{i}.toml").write_text(tiny(f"t{i}", 6.0 + i, **kw))
    return folder


def straight_line_cpa_m(p_a, v_a, p_b, v_b, horizon_s: float = 600.0) -> float:
    """Least centre distance of two constant-velocity tracks, sampled every 0.05 s (no closed form)."""
    t = np.arange(0.0, horizon_s, 0.05)
    rel = (np.asarray(p_b) - np.asarray(p_a))[:, None] + np.outer(np.asarray(v_b) - np.asarray(v_a), t)
    return float(np.hypot(*rel).min())


def stable(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "cpu_s", "worker")} for r in rows]


# -- random encounters --------------------------------------------------------------------------
@pytest.mark.parametrize("family", campaign_random.FAMILIES)
def test_that_every_pair_of_a_random_encounter_file_is_on_a_collision_course_and_starts_apart(tmp_path, family):
    sizes = set()
    for i in range(30):
        path = tmp_path / f"{i}.toml"
        path.write_text(campaign_random.encounter_toml(family, 11, i))
        sc = load_scenario(path)   # the file as a user re-runs it, not the generator's objects
        sizes.add(len(sc.vessel))
        assert sc.vessel[0].controlled
        for a, b in itertools.combinations(sc.vessel, 2):
            assert straight_line_cpa_m(a.pos_ned_m, a.vel_ned_mps, b.pos_ned_m, b.vel_ned_mps) \
                < a.disc_radius_m + b.disc_radius_m
            assert np.hypot(*(a.pos_ned_m - b.pos_ned_m)) >= a.disc_radius_m + b.disc_radius_m + 2.0 - 0.02
        for s in sc.controlled:   # the target lies ahead on the vessel's own straight line
            d = np.asarray(s.target_m) - s.pos_ned_m
            assert abs(d[0] * s.vel_ned_mps[1] - d[1] * s.vel_ned_mps[0]) < 0.02 * np.hypot(*d)
            assert float(d @ s.vel_ned_mps) > 0
        if family == "fast":
            for t in sc.vessel[1:]:
                assert (0.25 <= t.speed_mps <= 0.4) if t.controlled else \
                    (0.3 * OWN_TOP_SPEED_MPS - 1e-3 <= t.speed_mps <= 2.0 * OWN_TOP_SPEED_MPS + 1e-3)
    assert sizes <= (set(range(2, 9)) if family == "meet" else {2, 3, 4}) and len(sizes) >= 3


def test_that_run_i_is_built_from_its_seed_and_index_alone():
    forward = [campaign_random.encounter_toml("fast", 5, i) for i in range(5)]
    backward = [campaign_random.encounter_toml("fast", 5, i) for i in reversed(range(5))][::-1]
    assert forward == backward                       # no run depends on the ones drawn before it
    assert len(set(forward)) == 5
    assert campaign_random.encounter_toml("fast", 6, 0) != forward[0]
    assert campaign_random.encounter_toml("meet", 5, 0) != forward[0]
    with pytest.raises(ValueError):
        campaign_random.run_rng("fast", -1, 0)


# -- the collision-rate bound ---------------------------------------------------------------------
def test_that_the_upper_bound_is_the_clopper_pearson_one():
    assert campaign.upper_bound(0, 10_000) == pytest.approx(1 - 0.05 ** (1 / 10_000), rel=1e-9)  # "rule of 3"
    assert campaign.upper_bound(0, 10_000) == pytest.approx(3.0 / 10_000, rel=0.01)
    for k, n in ((1, 10), (3, 50), (20, 1000)):
        p = campaign.upper_bound(k, n)
        assert binom.cdf(k, n, p) == pytest.approx(0.05, abs=1e-9)   # P(X <= k | p_upper) = 5 %
    assert campaign.upper_bound(0, 0) is None and campaign.upper_bound(4, 4) == 1.0


# -- the store ------------------------------------------------------------------------------------
FIELDS, EFIELDS = ("run_id", "x"), ("run_id", "contact")


def test_that_a_torn_line_and_the_encounters_of_an_uncommitted_run_are_dropped_on_resume(tmp_path):
    with ResultStore(tmp_path, FIELDS, EFIELDS).open(resume=False) as s:
        s.append({"run_id": "a", "x": 1}, [{"contact": "c1"}, {"contact": "c2"}])
        s.append({"run_id": "b", "x": 2}, [{"contact": "c1"}])
    # a crash while storing run c: its encounter rows went out, its run row only half
    with open(tmp_path / "encounters.csv", "a") as f:
        f.write("c,c1\nc,c2\n")
    with open(tmp_path / "runs.csv", "a") as f:
        f.write("c,")
    store = ResultStore(tmp_path, FIELDS, EFIELDS)
    with pytest.raises(StoreError, match="--resume"):
        store.open(resume=False)
    with ResultStore(tmp_path, FIELDS, EFIELDS).open(resume=True) as s:
        assert s.done == {"a", "b"}
        assert s.repaired == {"torn_bytes": 2, "orphan_encounters": 2, "error_rows": 0}
        s.append({"run_id": "c", "x": 3}, [{"contact": "c9"}])
        with pytest.raises(StoreError, match="stored already"):
            s.append({"run_id": "a", "x": 1}, [])
    assert [r["run_id"] for r in read_rows(tmp_path / "runs.csv")] == ["a", "b", "c"]
    assert [(r["run_id"], r["contact"]) for r in read_rows(tmp_path / "encounters.csv")] == \
        [("a", "c1"), ("a", "c2"), ("b", "c1"), ("c", "c9")]


def test_that_rows_naming_an_error_are_dropped_only_when_asked(tmp_path):
    fields = ("run_id", "error")
    with ResultStore(tmp_path, fields, EFIELDS).open(resume=False) as s:
        s.append({"run_id": "a", "error": ""}, [{"contact": "c1"}])
        s.append({"run_id": "b", "error": "FileNotFoundError: [Errno 2] No such file or directory"}, [])
        s.append({"run_id": "c", "error": ""}, [])
    with ResultStore(tmp_path, fields, EFIELDS).open(resume=True) as s:
        assert s.done == {"a", "b", "c"} and s.errored == {"b"} and s.repaired["error_rows"] == 0
    with ResultStore(tmp_path, fields, EFIELDS).open(resume=True, retry_errors=True) as s:
        assert s.done == {"a", "c"} and s.errored == set() and s.repaired["error_rows"] == 1
        s.append({"run_id": "b", "error": ""}, [{"contact": "c2"}])
    assert [(r["run_id"], r["error"]) for r in read_rows(tmp_path / "runs.csv")] == [("a", ""), ("c", ""), ("b", "")]
    assert [(r["run_id"], r["contact"]) for r in read_rows(tmp_path / "encounters.csv")] == [("a", "c1"), ("b", "c2")]


def test_that_a_second_writer_and_other_columns_are_refused(tmp_path):
    with ResultStore(tmp_path, FIELDS, EFIELDS).open(resume=False):
        with pytest.raises(StoreError, match="another campaign"):
            ResultStore(tmp_path, FIELDS, EFIELDS).open(resume=True)
    with pytest.raises(StoreError, match="columns"):
        ResultStore(tmp_path, ("run_id", "y"), EFIELDS).open(resume=True)


# -- the command ----------------------------------------------------------------------------------
def test_that_a_campaign_writes_rows_totals_and_exits_0_when_every_run_passes(tmp_path, capsys):
    scen = write_tiny(tmp_path / "sc", 2)
    code = campaign.main([str(scen), "--out", str(tmp_path / "out"), "--jobs", "1", "--quiet"])
    assert code == 0
    out = tmp_path / "out"
    rows = read_rows(out / "runs.csv")
    assert [r["run_id"] for r in rows] == ["t0", "t1"]
    encs = read_rows(out / "encounters.csv")
    assert [(e["run_id"], e["vessel"], e["contact"]) for e in encs] == [("t0", "own", "drifter"), ("t1", "own", "drifter")]
    tot = json.loads((out / "campaign.json").read_text())
    summary = json.loads((out / "runs" / "t1" / "summary.json").read_text())
    assert tot["runs"] == 2 and tot["collisions"] == 0 and tot["arrived_fraction"] == 1.0
    assert tot["min_separation_m"] == pytest.approx(min(float(r["min_separation_m"]) for r in rows))
    assert float(rows[1]["min_separation_m"]) == pytest.approx(summary["min_separation_m"])
    assert tot["collision_rate_upper_95"] == pytest.approx(1 - 0.05 ** 0.5)
    assert list(tot["methods"]) == ["default"]
    assert [r["escapability"] for r in rows] == ["escapable"] * 2 and tot["overlaps_escapable"] == 0
    assert not list((out / "runs" / "t0").glob("*.png"))   # no figures by default
    printed = capsys.readouterr().out
    assert "t1" in printed and "collision rate, 95 % upper bound" in printed


def test_that_a_local_cluster_campaign_with_a_failing_run_exits_1(tmp_path):
    scen = write_tiny(tmp_path / "sc", 2)
    (scen / "short.toml").write_text(tiny("short", 10.0, duration_s=5.0))   # 5 s is too short to arrive
    code = campaign.main([str(scen), "--out", str(tmp_path / "out"), "--jobs", "2", "--quiet"])
    assert code == 1
    tot = json.loads((tmp_path / "out" / "campaign.json").read_text())
    assert tot["failed"] == ["short"] and tot["arrived_fraction"] == pytest.approx(2 / 3)
    workers = {r["worker"] for r in read_rows(tmp_path / "out" / "runs.csv")}
    assert len(workers) <= 2 and all(w.split(":")[1] != str(__import__("os").getpid()) for w in workers)


def test_that_an_interrupted_campaign_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path, monkeypatch):
    scen = write_tiny(tmp_path / "sc", 5)
    assert campaign.main([str(scen), "--out", str(tmp_path / "whole"), "--jobs", "1", "--quiet"]) == 0
    real, calls = campaign.run_one, []

    def ctrl_c_on_the_fourth(spec):
        calls.append(spec.run_id)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(spec)

    monkeypatch.setattr(campaign, "run_one", ctrl_c_on_the_fourth)
    argv = [str(scen), "--out", str(tmp_path / "cut"), "--jobs", "1", "--quiet"]
    assert campaign.main(argv) == 130
    assert [r["run_id"] for r in read_rows(tmp_path / "cut" / "runs.csv")] == ["t0", "t1", "t2"]
    monkeypatch.setattr(campaign, "run_one", real)
    assert campaign.main(argv) == 2                       # not over a stored campaign without --resume
    assert campaign.main(["--out", str(tmp_path / "cut"), "--resume", "--jobs", "1", "--quiet"]) == 0
    for name in ("runs.csv", "encounters.csv"):
        assert stable(read_rows(tmp_path / "cut" / name)) == stable(read_rows(tmp_path / "whole" / name))
    whole = json.loads((tmp_path / "whole" / "campaign.json").read_text())
    cut = json.loads((tmp_path / "cut" / "campaign.json").read_text())
    assert cut["runs"] == whole["runs"] == 5 and cut["min_separation_m"] == whole["min_separation_m"]


def test_that_runs_that_raised_run_again_with_retry_errors_and_only_then(tmp_path, monkeypatch, capsys):
    scen = write_tiny(tmp_path / "sc", 3)
    assert campaign.main([str(scen), "--out", str(tmp_path / "whole"), "--jobs", "1", "--quiet"]) == 0
    real = run_scenario.run

    def machine_failure_on_t1(scenario, *args, **kw):   # as a worker's scratch directory removed under it
        if scenario.name == "t1":
            raise FileNotFoundError(2, "No such file or directory")
        return real(scenario, *args, **kw)

    monkeypatch.setattr(run_scenario, "run", machine_failure_on_t1)
    cut = tmp_path / "cut"
    assert campaign.main([str(scen), "--out", str(cut), "--jobs", "1", "--quiet"]) == 1
    assert [r["error"] for r in read_rows(cut / "runs.csv")] == ["", "FileNotFoundError: [Errno 2] No such file or directory", ""]
    monkeypatch.setattr(run_scenario, "run", real)
    capsys.readouterr()
    assert campaign.main(["--out", str(cut), "--resume", "--jobs", "1", "--quiet"]) == 1   # kept: nothing re-run
    assert "1 of them name an error (--retry-errors" in capsys.readouterr().err
    assert campaign.main(["--out", str(cut), "--resume", "--retry-errors", "--jobs", "1", "--quiet"]) == 0
    rows = read_rows(cut / "runs.csv")
    assert [r["run_id"] for r in rows] == ["t0", "t2", "t1"]          # every run exactly once, t1 run again
    by_id = lambda rs: sorted(stable(rs), key=lambda r: (r["run_id"], r.get("contact", "")))
    for name in ("runs.csv", "encounters.csv"):
        assert by_id(read_rows(cut / name)) == by_id(read_rows(tmp_path / "whole" / name))


@pytest.mark.parametrize("argv", [["no/such/dir/*.toml"], [], ["config/scenarios/head_on.toml", "--jobs", "0"],
                                  ["config/scenarios/head_on.toml", "--set", "guidance.no_such_key=1"],
                                  ["config/scenarios/head_on.toml", "--set", "guidance.d_cr_m=-3"],
                                  ["--resume"], ["config/scenarios/head_on.toml", "--ais-warmup", "30"],
                                  ["config/scenarios/head_on.toml", "--noise", "--ais-warmup", "-1"],
                                  ["config/scenarios/head_on.toml", "--retry-errors"]])
def test_that_bad_input_exits_2(tmp_path, argv):
    assert campaign.main([*argv, "--out", str(tmp_path), "--quiet"]) == 2
    assert not (tmp_path / "runs.csv").exists()


def test_that_a_broken_scenario_file_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration_s = -1.0\n')
    assert campaign.main([str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2


def test_that_variants_run_side_by_side_from_one_command(tmp_path, capsys):
    scen = write_tiny(tmp_path / "sc", 1)
    # d_CR = 5 m puts the drifter (~8 m disc separation at CPA) outside the COLREGs band: no time in it
    assert campaign.main([str(scen), "--out", str(tmp_path / "o"), "--jobs", "1", "--quiet",
                          "--set", "guidance.hysteresis_m=0.5", "--variant", "near:guidance.d_cr_m=5.0",
                          "--variant", "default"]) == 0
    rows = {r["run_id"]: r for r in read_rows(tmp_path / "o" / "runs.csv")}
    assert set(rows) == {"near/t0", "default/t0"} and rows["near/t0"]["method"] == "near"
    assert float(rows["near/t0"]["time_colregs_s"]) == 0.0 < float(rows["default/t0"]["time_colregs_s"])
    tot = json.loads((tmp_path / "o" / "campaign.json").read_text())
    assert list(tot["methods"]) == ["near", "default"] and tot["runs"] == 2
    header = next(line for line in capsys.readouterr().out.splitlines() if "near" in line and "default" in line)
    assert header.split() == ["near", "default"]
    assert (tmp_path / "o" / "runs" / "near" / "t0" / "summary.json").exists()
    # --report of a campaign cut between the two variants of a scenario: only complete pairs count
    lines = (tmp_path / "o" / "runs.csv").read_text().splitlines(keepends=True)
    (tmp_path / "o" / "runs.csv").write_text("".join(lines[:2]))
    capsys.readouterr()
    assert campaign.main(["--out", str(tmp_path / "o"), "--report"]) == 0
    assert "1 runs stored" in capsys.readouterr().out
    assert campaign.paired([{"source": "a", "method": "p"}, {"source": "a", "method": "n"},
                            {"source": "b", "method": "p"}]) == [{"source": "a", "method": "p"}, {"source": "a", "method": "n"}]


def test_that_method_names_the_guidance_method_of_each_variant(tmp_path):
    scen = write_tiny(tmp_path / "sc", 1)
    assert campaign.main([str(scen), "--out", str(tmp_path / "bad"), "--quiet", "--method", "no_such_method"]) == 2
    assert campaign.main([str(scen), "--out", str(tmp_path / "o"), "--jobs", "1", "--quiet",
                          "--method", "paper", "--method", "velocity_obstacle"]) == 0
    spec = {s.run_id: s for s in campaign.plan(campaign._parser().parse_args(
        [str(scen), "--out", str(tmp_path / "x"), "--method", "paper", "--method", "velocity_obstacle"]))}
    assert {k: s.settings["guidance"]["method"] for k, s in spec.items()} == \
        {"paper/t0": "paper", "velocity_obstacle/t0": "velocity_obstacle"}
    assert {r["run_id"] for r in read_rows(tmp_path / "o" / "runs.csv")} == set(spec)


RAM = """name = "ram"
duration_s = 30.0
[[vessel]]
name = "own"
position_m = [0.0, 0.0]
heading_deg = 0.0
target_m = [30.0, 0.0]
disc_radius_m = 3.5
hull_radius_m = 2.0
[[vessel]]
name = "rammer"
controlled = false
position_m = [32.0, 0.0]
heading_deg = 180.0
speed_mps = 2.5
disc_radius_m = 3.5
hull_radius_m = 2.0
"""


def test_that_an_overlap_no_hull_could_escape_is_reported_apart(tmp_path):
    # Own starts at rest; the discs touch after (32 - 7) / 2.5 = 10 s. Even at 0.1 m/s^2 (more than the
    # 0.078 m/s^2 of full surge force) the hull moves at most 0.1 * 10^2 / 2 = 5 m < 7 m, the disc sum.
    (tmp_path / "ram.toml").write_text(RAM)
    assert campaign.main([str(tmp_path / "ram.toml"), "--out", str(tmp_path / "o"), "--jobs", "1", "--quiet"]) == 1
    [row] = read_rows(tmp_path / "o" / "runs.csv")
    assert row["escapability"] == "unescapable" and float(row["min_separation_m"]) < 0.0
    tot = json.loads((tmp_path / "o" / "campaign.json").read_text())
    assert (tot["overlaps_escapable"], tot["overlaps_unescapable"], tot["unescapable_runs"]) == (0, 1, 1)
    # one run: Clopper-Pearson's 95 % bound is 1 with its hull collision, 1 - 0.05^(1/1) without (the
    # velocity-obstacle default keeps the hulls apart here though the discs overlap)
    assert tot["collision_rate_upper_95"] == pytest.approx(1.0 if tot["runs_with_collision"] else 0.95)
    [enc] = read_rows(tmp_path / "o" / "encounters.csv")
    assert (enc["vessel"], enc["contact"]) == ("own", "rammer") and float(enc["cpa_separation_m"]) < 0.0


def test_that_a_random_encounter_passes_and_its_file_reruns_to_the_same_figures(tmp_path):
    # meet seed 11 run 0: two companions crossing; it passes (the README's random campaigns pass)
    code = campaign.main(["--random", "1", "--seed", "11", "--out", str(tmp_path), "--jobs", "1", "--quiet"])
    assert code == 0
    [row] = read_rows(tmp_path / "runs.csv")
    assert row["run_id"] == "random-11-00000" and row["passed"] == "True" and row["source"] == "meet:11:0"
    path = tmp_path / "scenarios" / "random-11-00000.toml"
    again = run_scenario.summarize(run_scenario.run(load_scenario(path), load_settings()))
    assert again["min_separation_m"] == pytest.approx(float(row["min_separation_m"]), abs=1e-9)
    assert again["collisions"] == 0 and math.isfinite(again["min_separation_m"])


def test_that_escapable_overlaps_with_a_contact_not_tracked_in_time_are_counted_apart():
    def row(run_id, sep, late, collisions=0, label="escapable"):
        return {"run_id": run_id, "method": "default", "passed": str(sep >= 0.0), "error": "",
                "min_separation_m": str(sep), "min_hull_gap_m": str(sep + 3.0), "collisions": str(collisions),
                "arrived": "1", "controlled": "1", "qp_fallbacks": "0", "time_colregs_s": "0",
                "time_emergency_s": "0", "cpu_s": "1", "sim_time_s": "60", "escapability": label,
                "perception_limited": str(late)}
    rows = [row("ours", -0.5, False), row("late", -1.0, True, collisions=1), row("clear", 2.0, False),
            row("phys", -2.0, False, label="unescapable"),
            {**row("old", 1.0, False), "perception_limited": ""}]   # a runs.csv from before the column
    tot = campaign.totals(rows, [])
    assert (tot["overlaps_escapable"], tot["escapable_runs"]) == (1, 4)
    assert (tot["overlaps_perception"], tot["collisions_perception"], tot["collisions_escapable"]) == (1, 1, 0)
    assert tot["overlaps_unescapable"] == 1 and tot["runs_with_disc_overlap"] == 3
    table = campaign.table({"methods": {"default": tot}})
    assert "contact untracked in time (perception): overlaps / collisions" in table


def test_that_a_noise_campaign_with_a_warm_up_sees_its_contact_from_the_start_and_an_older_store_resumes(tmp_path):
    scen = write_tiny(tmp_path / "sc", 1)
    warm, cold = tmp_path / "warm", tmp_path / "cold"
    assert campaign.main([str(scen), "--out", str(warm), "--jobs", "1", "--quiet", "--noise", "--ais-warmup", "30"]) == 0
    assert campaign.main([str(scen), "--out", str(cold), "--jobs", "1", "--quiet", "--noise"]) == 0
    assert json.loads((warm / "campaign.json").read_text())["ais_warmup_s"] == 30.0
    spec = json.loads((cold / campaign.SPEC_FILE).read_text())
    del spec["ais_warmup"]                                  # a store written before the option
    (cold / campaign.SPEC_FILE).write_text(json.dumps(spec))
    assert campaign.main(["--out", str(cold), "--resume", "--quiet"]) == 0
    assert len(read_rows(cold / "runs.csv")) == 1
    from companion.settings import load_settings
    from tools import run_scenario as rs
    from tools.perception import NoisyAis, campaign_noise
    sc, settings = load_scenario(scen / "t0.toml"), load_settings()
    first = {w: rs.run(sc, settings, perception=NoisyAis(campaign_noise(5, w), settings.tracking)).tracked["own"][0]
             for w in (0.0, 30.0)}
    assert first == {0.0: (), 30.0: ("drifter",)}           # at the first step: unknown without, tracked with
