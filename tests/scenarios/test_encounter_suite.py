"""The Imazu encounter suite and random campaigns: no disc overlap, every vessel arrives, rule-
compliant passing sides. A fast subset by default; the whole suite and the campaigns with -m slow."""

import json
from pathlib import Path

import pytest

from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import campaign, make_imazu
from tools.perception import NoisyAis, campaign_noise
from tools.run_scenario import run, summarize

SUITE = Path("config/scenarios/encounters")
ALL = sorted(SUITE.glob("imazu_*.toml"))
FAST = [SUITE / f"imazu_{c:02d}_{v}.toml" for c in (1, 2, 5, 13) for v in ("traffic", "all")]
SETTINGS = load_settings()


def check(summary):
    assert summary["min_separation_m"] >= 0.0, summary["min_separation_m"]
    assert summary["collisions"] == 0
    for name, v in summary["vessels"].items():
        assert not v["controlled"] or v["arrived"], f"{name} did not arrive"


def test_that_the_suite_files_are_what_the_generator_writes():
    assert len(ALL) == 44
    for case in make_imazu.IMAZU_COURSES_DEG:
        for variant in ("traffic", "all"):
            assert (SUITE / f"imazu_{case:02d}_{variant}.toml").read_text() == make_imazu.imazu_toml(case, variant)


@pytest.mark.parametrize("path", FAST, ids=[p.stem for p in FAST])
def test_that_an_imazu_encounter_keeps_discs_apart_and_passes_by_the_rules(path):
    summary = summarize(run(load_scenario(path), SETTINGS))
    check(summary)
    for role in ("head_on", "give_way"):
        agg = summary["colregs"][role]
        assert agg["compliant"] == agg["judged"], [e for e in summary["encounters"] if e["compliant"] is False]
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
def test_that_a_200_encounter_random_campaign_passes(tmp_path):
    code = campaign.main(["--random", "200", "--seed", "1", "--out", str(tmp_path), "--jobs", "2", "--quiet"])
    tot = json.loads((tmp_path / "campaign.json").read_text())
    assert tot["collisions"] == 0 and tot["min_separation_m"] >= 0.0 and tot["arrived_fraction"] == 1.0, tot["failed"]
    assert code == 0


@pytest.mark.slow
def test_that_a_200_encounter_random_campaign_with_ais_noise_has_no_hull_collision(tmp_path):
    campaign.main(["--random", "200", "--seed", "1", "--noise", "--out", str(tmp_path), "--jobs", "2", "--quiet"])
    tot = json.loads((tmp_path / "campaign.json").read_text())
    assert tot["collisions"] == 0, tot["failed"]
