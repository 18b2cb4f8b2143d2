"""The campaign tool: random encounters on collision courses, the CLI's outputs and exit codes."""

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from companion.scenario import load_scenario
from tools import campaign
from tools.campaign import random_encounter_toml, random_ships, straight_line_cpa_m


def test_that_every_pair_of_a_random_encounter_is_on_a_collision_course_and_starts_apart():
    rng = np.random.default_rng(11)
    sizes = set()
    for _ in range(40):
        ships = random_ships(rng)
        sizes.add(len(ships))
        assert 2 <= len(ships) <= 8
        assert ships[0].controlled
        for a, b in itertools.combinations(ships, 2):
            assert straight_line_cpa_m(a, b) < a.disc_radius_m + b.disc_radius_m
            assert np.hypot(*(a.start_m - b.start_m)) >= a.disc_radius_m + b.disc_radius_m + 2.0
        ctrl = [s for s in ships if s.controlled]
        for a, b in itertools.combinations(ctrl, 2):
            assert np.hypot(*(a.target_m - b.target_m)) >= a.disc_radius_m + b.disc_radius_m + 2.0
        for s in ctrl:   # the target lies ahead on the vessel's own straight line
            d = s.target_m - s.start_m
            assert abs(d[0] * s.vel_ned_mps[1] - d[1] * s.vel_ned_mps[0]) < 1e-9 and float(d @ s.vel_ned_mps) > 0
    assert len(sizes) >= 4


def test_that_straight_line_cpa_matches_a_brute_force_search():
    rng = np.random.default_rng(12)
    a, b = random_ships(rng, n_vessels=2)
    t = np.arange(0.0, 400.0, 0.01)
    d = np.hypot(*((b.start_m - a.start_m)[:, None] + np.outer(b.vel_ned_mps - a.vel_ned_mps, t)))
    assert straight_line_cpa_m(a, b) == pytest.approx(d.min(), abs=1e-3)


def test_that_the_same_seed_writes_the_same_loadable_scenarios(tmp_path):
    a = campaign.write_random(tmp_path / "a", 3, seed=7)
    b = campaign.write_random(tmp_path / "b", 3, seed=7)
    assert [p.read_text() for p in a] == [p.read_text() for p in b]
    for p in a:
        sc = load_scenario(p)
        assert sc.controlled and 2 <= len(sc.vessel) <= 8


def test_that_a_campaign_writes_rows_totals_and_exits_0_when_every_run_passes(tmp_path, capsys):
    code = campaign.main(["config/scenarios/head_on_traffic.toml", "--out", str(tmp_path), "--jobs", "1",
                          "--quiet"])
    assert code == 0
    rows = list(csv.DictReader(open(tmp_path / "campaign.csv")))
    assert [r["scenario"] for r in rows] == ["head-on-traffic"]
    tot = json.loads((tmp_path / "campaign.json").read_text())
    summary = json.loads((tmp_path / "runs" / "head_on_traffic" / "summary.json").read_text())
    assert tot["runs"] == 1 and tot["collisions"] == 0 and tot["arrived_fraction"] == 1.0
    assert tot["min_separation_m"] == pytest.approx(summary["min_separation_m"])
    assert tot["compliance"]["head_on"] == summary["colregs"]["head_on"]
    assert not list((tmp_path / "runs" / "head_on_traffic").glob("*.png"))   # no figures by default
    assert "head-on-traffic" in capsys.readouterr().out


def test_that_a_pool_campaign_with_a_failing_run_exits_1(tmp_path):
    short = tmp_path / "short.toml"   # 5 s is too short to arrive
    short.write_text(Path("config/scenarios/head_on_traffic.toml").read_text().replace("duration_s = 300.0",
                                                                                        "duration_s = 5.0"))
    code = campaign.main([str(tmp_path / "*.toml"), "--out", str(tmp_path / "out"), "--jobs", "2", "--quiet"])
    assert code == 1
    tot = json.loads((tmp_path / "out" / "campaign.json").read_text())
    assert tot["failed"] == ["head-on-traffic"] and tot["arrived_fraction"] == 0.0


@pytest.mark.parametrize("argv", [["no/such/dir/*.toml"], [], ["config/scenarios/head_on.toml", "--jobs", "0"]])
def test_that_bad_input_exits_2(tmp_path, argv):
    assert campaign.main([*argv, "--out", str(tmp_path), "--quiet"]) == 2


def test_that_a_broken_scenario_file_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration_s = -1.0\n')
    assert campaign.main([str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2


def test_that_random_encounters_land_in_the_output_for_rerunning(tmp_path):
    code = campaign.main(["--random", "1", "--seed", "11", "--out", str(tmp_path), "--jobs", "1", "--quiet"])
    assert code in (0, 1)
    [path] = sorted((tmp_path / "scenarios").glob("*.toml"))
    assert (tmp_path / "runs" / path.stem / "summary.json").exists()
    assert random_encounter_toml(0, 11, random_ships(np.random.default_rng(11))) == path.read_text()
