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
    # hold: the crafts start together (a start-up offset of 3 s or more took Case 1's slow mode: test_sitl_recordings)
    summary = run_sitl(CASE1, tmp_path, speedup=20.0, output="guided", quiet=True, hold=True)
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


def _processes_naming(text: str) -> list[int]:
    """PIDs whose command line contains ``text`` (from /proc; zombies have none and do not count)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def test_that_a_sitl_run_stopped_by_sigterm_stops_every_process_it_started(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2]), "MAVLINK20": "1"}
    tool = subprocess.Popen([sys.executable, "-m", "tools.sitl", str(CASE1), "--out", str(out), "--no-record"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60.0
    while len(_processes_naming(str(out))) < 3 and time.monotonic() < deadline:   # sim_bridge + companions up
        time.sleep(0.2)
    assert len(_processes_naming(str(out))) >= 3
    # ... and each companion has written its first line: the run is under way (a SIGTERM taken inside spawn,
    # before Popen returns, is held until the child is in the run's list: tests/unit/tools/test_sitl_spawn.py)
    logs = [out / f"{name}.log" for name in ("craft1", "craft2")]
    while not all(p.exists() and p.stat().st_size for p in logs) and time.monotonic() < deadline:
        time.sleep(0.2)
    tool.send_signal(signal.SIGTERM)
    assert tool.wait(timeout=60) == 1
    assert b"interrupted: all processes stopped" in tool.stderr.read()
    deadline = time.monotonic() + 10.0
    while _processes_naming(str(out)) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _processes_naming(str(out))
    for pid in left:   # do not leave them running when this fails
        os.kill(pid, signal.SIGKILL)
    assert left == []
