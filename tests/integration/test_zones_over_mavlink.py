"""The zone scenarios over real sockets (tools.sitl): sim_bridge serves each scenario's zones as the
autopilot's fence, every companion reads them from there (no --hazards), routes round them, and the run
passes: no disc-zone overlap, no grounding, every vessel arrives, no disc-disc overlap."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from companion.scenario import load_scenario
from tools.sitl import run_sitl
from tools.summary import passed

pytestmark = pytest.mark.integration


def check(name: str, out: Path, speedup: float) -> dict:
    path = CONFIG_DIR / "scenarios" / f"{name}.toml"
    scenario = load_scenario(path)
    s = run_sitl(path, out, speedup=speedup, output="guided", quiet=True, record=False)
    assert "failure" not in s["sitl"], s["sitl"]["failure"]
    for v in scenario.controlled:
        world = json.loads((out / f"{v.name}.stats.json").read_text())["static_world"]
        # the zones came over the mission protocol: as many as the scenario has, none failed
        assert world["zones"] == len(scenario.zones) and world["fence_downloads"] >= 1, (v.name, world)
        assert world["fence_failures"] == 0
        log = (out / f"{v.name}.log").read_text().splitlines()
        fence_at = next(i for i, line in enumerate(log) if "fence: " in line)
        guided_at = next(i for i, line in enumerate(log) if "autopilot mode" in line and line.endswith("-> 15"))
        assert fence_at < guided_at, log[:12]   # it took GUIDED (steered) only with the fence in
        assert s["vessels"][v.name]["arrived"], (v.name, s["vessels"][v.name])
    assert s["groundings"] == 0 and s["min_zone_clearance_m"] >= 0.0, s["min_zone_clearance_m"]
    assert s["min_separation_m"] >= 0.0 and passed(s)
    return s


def test_that_the_static_cluster_as_zones_passes_over_mavlink(tmp_path):
    # The rocks as charted zones, not AIS contacts: test_sitl's static_cluster xfail does not apply.
    check("static_cluster_zones", tmp_path, speedup=10.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["harbour_entrance", "concave_bay", "buoyed_channel"])
def test_that_the_zone_scenarios_pass_over_mavlink(tmp_path, name):
    check(name, tmp_path, speedup=8.0)
