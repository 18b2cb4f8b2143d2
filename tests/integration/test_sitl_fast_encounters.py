"""The fast-traffic suite (issue 10, config/scenarios/encounters_fast) over MAVLink: sim_bridge and one
companion process per controlled vessel (tools.sitl), the traffic reaching the companion as AIS_VESSEL.

The simulator holds every ship at its initial state until the companion has armed its vessel and
commands it (``hold=True``, sim_bridge ``--hold-until-commanded``): these encounters are staged for
the first minute, and a companion still importing its libraries would otherwise meet a fast overtaker
with a drifting hull (on this 2-core machine under load: 68 s of simulated time lost at 10x, a hull
collision in astern_20_o1).
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from companion.scenario import load_scenario
from tools.sitl import run_sitl
from tools.summary import passed

pytestmark = pytest.mark.integration
SUITE = CONFIG_DIR / "scenarios" / "encounters_fast"
ALL = sorted(SUITE.glob("*.toml"))
# dead astern at 2x our top speed, and from the port quarter at 1.8x: the two overtaking geometries
DEFAULT = [SUITE / "astern_20_o1.toml", SUITE / "quarter_port160_18.toml"]
SPEEDUP = 10.0      # 20x lost commands to the load here: 0.15 s of wall stall is a 3 s GUIDED timeout


def run(path: Path, out: Path) -> dict:
    return run_sitl(path, out, speedup=SPEEDUP, output="guided", quiet=True, record=False, hold=True)


def check_held_then_clear(path: Path, out: Path, summary: dict) -> None:
    """The ships waited for the companion, then the encounter went as the pass criterion asks."""
    assert "failure" not in summary["sitl"], summary["sitl"].get("failure")
    released = summary["sitl"]["released_t_s"]
    assert released is not None and released > 0.0
    sc = load_scenario(path)
    rows = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()[1:]]
    held = [r for r in rows if "t_s" in r and r["t_s"] < released - 0.05]
    assert held, "no truth sample before the release"
    for v in sc.vessel:                 # nothing moved while held
        assert held[-1]["ships"][v.name]["eta"][:2] == pytest.approx(list(v.position_m), abs=1e-6), v.name
    assert summary["escapability"]["label"] == "escapable"
    assert summary["min_separation_m"] >= 0.0 and summary["collisions"] == 0, summary["min_separation_m"]
    assert all(v["arrived"] for v in summary["vessels"].values() if v["controlled"])
    assert passed(summary)
    tracked = summary["sitl"]["companions"]["own"]["tracker"]["accepted"]
    assert tracked > 10, "the companion never tracked the traffic"


def test_that_fast_overtakers_are_kept_clear_of_over_mavlink(tmp_path):
    # both scenarios at once: the companions' start-ups (most of the wall time) overlap
    outs = [tmp_path / p.stem for p in DEFAULT]
    with ThreadPoolExecutor(len(DEFAULT)) as pool:
        summaries = list(pool.map(run, DEFAULT, outs))
    for path, out, summary in zip(DEFAULT, outs, summaries):
        check_held_then_clear(path, out, summary)


@pytest.mark.slow
@pytest.mark.parametrize("path", ALL, ids=[p.stem for p in ALL])
def test_that_every_fast_encounter_passes_over_mavlink_or_is_said(tmp_path, path):
    summary = run(path, tmp_path)
    assert "failure" not in summary["sitl"], summary["sitl"].get("failure")
    if summary["escapability"]["label"] == "escapable":
        check_held_then_clear(path, tmp_path, summary)
    else:   # physics: the companion says so (STATUSTEXT, logged), and arrives anyway
        assert "cannot clear" in (tmp_path / "own.log").read_text()
        assert all(v["arrived"] for v in summary["vessels"].values() if v["controlled"])
