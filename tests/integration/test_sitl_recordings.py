"""Every SITL run leaves rerun recordings (sim_bridge's truth and one per companion) under one recording
id, and tools.review of those files alone gives the run's summary.json numbers."""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from companion.config import CONFIG_DIR
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import review
from tools.sitl import (WORLD_RECORDING, TruthReader, arrivals, free_base_port, sim_command, spawn, stop_all,
                        wait_listening)

pytestmark = pytest.mark.integration
CASE1 = CONFIG_DIR / "scenarios" / "paper_case1.toml"
CASE2 = CONFIG_DIR / "scenarios" / "paper_case2.toml"


def sitl_run(scenario: Path, out: Path, speedup: float) -> dict:
    """``hold``: the ships move once every companion commands (the scenario's t = 0 met under control). Without it
    each ship waited for its own companion's start-up (30-55 s simulated at 20x) and the crafts started up to 6 s
    apart; paper Case 1 with craft1 3 s or more behind craft2 took the slow mode (min +1.1 m, craft1 arriving at
    271-284 s of the 300, and once not at all), on every code measured (docs/history/issue10.md, "Session 14's fixes:
    withdrawn, then re-landed")."""
    from tools.sitl import run_sitl
    summary = run_sitl(scenario, out, speedup=speedup, output="guided", quiet=True, hold=True)
    assert "failure" not in summary["sitl"], summary["sitl"].get("failure")
    return summary


def truth_rows(out: Path) -> list[dict]:
    lines = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines() if line.strip()]
    return [row for row in lines if "t_s" in row]


def brute_force_pair_minima(scenario_path: Path, rows: list[dict]) -> dict[str, float]:
    """Least disc separation of each pair with a controlled vessel, sample by sample with math.hypot."""
    vs = load_scenario(scenario_path).vessel
    out = {}
    for i, a in enumerate(vs):
        for b in vs[i + 1:]:
            if a.controlled or b.controlled:
                out[f"{a.name}~{b.name}"] = min(
                    math.hypot(r["ships"][a.name]["eta"][0] - r["ships"][b.name]["eta"][0],
                               r["ships"][a.name]["eta"][1] - r["ships"][b.name]["eta"][1])
                    - a.disc_radius_m - b.disc_radius_m for r in rows)
    return out


def check_recordings(scenario_path: Path, out: Path, summary: dict) -> None:
    scenario = load_scenario(scenario_path)
    expected = [WORLD_RECORDING] + [f"{v.name}.rrd" for v in scenario.controlled]
    assert summary["sitl"]["recordings"] == expected
    files = [out / name for name in expected]
    rid = summary["sitl"]["recording_id"]
    for f in files:
        assert [r.recording_id for r in RrdReader(str(f)).recordings()] == [rid], f.name
    report = review.review(files)
    assert report.recording_ids == [rid]
    assert report.separation_source == "truth"
    assert abs(report.min_separation_m - summary["min_separation_m"]) <= 1e-6
    minima = brute_force_pair_minima(scenario_path, truth_rows(out))
    assert set(report.pairs) == set(minima)
    for key, m in minima.items():
        assert abs(report.pairs[key].min_separation_m - m) <= 1e-9, key
    assert set(report.arrivals) == {v.name for v in scenario.controlled}   # each companion's own arrival event


@pytest.fixture(scope="module")
def case1(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sitl_case1")
    return out, sitl_run(CASE1, out, speedup=20.0)


def test_that_a_case_1_run_leaves_one_recording_per_process_that_review_turns_into_its_min_separation(case1):
    out, summary = case1
    check_recordings(CASE1, out, summary)


def test_that_the_world_recording_holds_every_truth_sample_of_every_ship(case1):
    out, _ = case1
    rows = truth_rows(out)
    rec = review.load([out / WORLD_RECORDING])
    t_truth = np.array([r["t_s"] for r in rows])
    assert np.allclose(np.diff(t_truth), 0.1, atol=1e-6)   # 0.1 s simulated
    for name in rows[0]["ships"]:
        t, eta = rec.scalars[f"/world/{name}/eta"]
        np.testing.assert_allclose(t, t_truth, atol=1e-9)
        np.testing.assert_array_equal(eta, np.array([r["ships"][name]["eta"] for r in rows]))
    assert not any(k.startswith("/vessels/") for k in rec.scalars)   # the companions own /vessels


def test_that_each_companion_recording_holds_only_its_own_vessel(case1):
    out, _ = case1
    for name in ("craft1", "craft2"):
        rec = review.load([out / f"{name}.rrd"])
        owners = {k.split("/")[2] for k in rec.scalars if k.startswith("/vessels/")}
        assert owners == {name}
        assert len(rec.scalars[f"/vessels/{name}/eta"][0]) > 100


def test_that_the_world_recording_marks_each_arrival_when_the_truth_first_comes_within_the_radius(case1):
    out, _ = case1
    scenario = load_scenario(CASE1)
    radius = load_settings().guidance.arrival_radius_m
    truth = arrivals(scenario, truth_rows(out), radius)
    rec = review.load([out / WORLD_RECORDING])
    recorded = {e.text.split()[0]: e.t_s for e in rec.events if e.source == "world" and e.kind == "arrival"}
    assert set(recorded) == set(truth) == {"craft1", "craft2"}
    for name, t in truth.items():
        assert recorded[name] == pytest.approx(t, abs=1e-6)


@pytest.mark.slow
def test_that_a_case_2_run_with_four_companions_leaves_recordings_review_turns_into_its_min_separation(tmp_path):
    summary = sitl_run(CASE2, tmp_path, speedup=10.0)
    assert sum(v["controlled"] for v in summary["vessels"].values()) == 4
    check_recordings(CASE2, tmp_path, summary)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_that_sim_bridge_stopped_by_a_signal_leaves_a_complete_recording_of_every_truth_sample(tmp_path, sig):
    base = free_base_port(2)
    rrd, truth = tmp_path / "world.rrd", tmp_path / "truth.jsonl"
    sim = spawn(sim_command(CASE1, base, truth, 20.0, ["--record", str(rrd), "--recording-id", "signal-test"]),
                tmp_path / "sim_bridge.log")
    try:
        wait_listening(base, 20.0, sim)
        deadline = time.monotonic() + 20.0
        reader = TruthReader(truth)   # reads whole lines only, while the file grows
        while len(reader.rows) < 60 and time.monotonic() < deadline:   # 6 s simulated at least
            reader.read()
            time.sleep(0.1)
        sim.send_signal(sig)
        assert sim.wait(timeout=10.0) == 0
    finally:
        stop_all([sim])
    rows = truth_rows(tmp_path)
    rec = review.load([rrd])
    assert rec.recording_ids == {"signal-test"}
    assert len(rows) >= 60
    for name in ("craft1", "craft2", "craft3"):
        t, eta = rec.scalars[f"/world/{name}/eta"]
        assert len(t) == len(rows), name
        np.testing.assert_array_equal(eta, np.array([r["ships"][name]["eta"] for r in rows]))
