"""The paper's cases over real sockets: sim_bridge and one companion process per vessel (tools.sitl)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from tools import run_scenario
from tools.sitl import run_sitl

pytestmark = pytest.mark.integration
CASE1 = CONFIG_DIR / "scenarios" / "paper_case1.toml"
CASE2 = CONFIG_DIR / "scenarios" / "paper_case2.toml"
SUMMARY_KEYS = {"scenario", "sim_time_s", "min_separation_m", "min_hull_gap_m", "collisions", "vessels", "qp",
                "allocation", "wall_time_s", "realtime_factor", "encounters", "colregs"}


def check(summary: dict, out: Path, n_controlled: int) -> None:
    assert "failure" not in summary["sitl"], summary["sitl"].get("failure")
    assert SUMMARY_KEYS <= set(summary)
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["min_separation_m"] >= 0.0 and summary["collisions"] == 0
    controlled = {n: v for n, v in summary["vessels"].items() if v["controlled"]}
    assert len(controlled) == n_controlled
    for name, v in controlled.items():
        assert v["arrived"], name
        assert v["path_length_m"] > 20.0
        assert v["arrival_time_s"] <= summary["sim_time_s"]
    assert summary["qp"]["solves"] > 0 and summary["allocation"]["calls"] > 0
    assert run_scenario.passed(summary)


def test_that_case_1_passes_over_mavlink_in_guided_mode(tmp_path):
    summary = run_sitl(CASE1, tmp_path, speedup=20.0, output="guided", quiet=True)
    check(summary, tmp_path, 2)
    for name in ("craft1", "craft2"):
        st = json.loads((tmp_path / f"{name}.stats.json").read_text())
        assert st["link"]["received"]["GLOBAL_POSITION_INT"] > 100
        assert st["commands_sent"] > 100 and st["link_losses"] == 0
        assert any(mode == "colregs" for _, mode, _ in st["mode_changes"])   # it did avoid something


@pytest.mark.slow
def test_that_case_1_passes_over_mavlink_with_actuator_output(tmp_path):
    check(run_sitl(CASE1, tmp_path, speedup=20.0, output="actuators", quiet=True), tmp_path, 2)


@pytest.mark.slow
def test_that_case_2_passes_over_mavlink_in_guided_mode(tmp_path):
    check(run_sitl(CASE2, tmp_path, speedup=10.0, output="guided", quiet=True), tmp_path, 4)


@pytest.mark.slow
def test_that_case_2_passes_over_mavlink_with_actuator_output(tmp_path):
    check(run_sitl(CASE2, tmp_path, speedup=10.0, output="actuators", quiet=True), tmp_path, 4)


OWN_SCENARIOS = ["head_on", "crossing", "overtaking", "circle8", "traffic_crossing", "head_on_traffic",
                 pytest.param("static_cluster", marks=pytest.mark.xfail(strict=True,
                     reason="over MAVLink the rocks are AIS contacts: each tracked disc grows by 2 sigma of the "
                            "3 m report noise, which closes the cluster's 10 m gaps (a local minimum, not a "
                            "collision: min separation stays > 2 m). The same rocks as charted zones pass over MAVLink: "
                            "static_cluster_zones in tests/integration/test_zones_over_mavlink.py."))]


@pytest.mark.slow
@pytest.mark.parametrize("output", ["guided", "actuators"])
@pytest.mark.parametrize("name", OWN_SCENARIOS)
def test_that_our_scenarios_pass_over_mavlink(tmp_path, name, output):
    path = CONFIG_DIR / "scenarios" / f"{name}.toml"
    n = sum(1 for v in run_scenario.load_scenario(path).vessel if v.controlled)
    check(run_sitl(path, tmp_path, speedup=10.0, output=output, quiet=True), tmp_path, n)
