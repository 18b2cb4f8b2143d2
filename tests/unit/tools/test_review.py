"""tools.review: encounter reports and figures from recordings alone, checked against the run."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from companion import recorder
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools import review

REPO = Path(__file__).resolve().parents[3]
_spec = importlib.util.spec_from_file_location("trec", REPO / "tests/unit/companion/test_recorder.py")
trec = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(trec)


@pytest.fixture(scope="module")
def case1(tmp_path_factory):
    from tools.run_scenario import run
    res = run(load_scenario(REPO / "config/scenarios/paper_case1.toml"), load_settings())
    path = tmp_path_factory.mktemp("rev") / "recording.rrd"
    recorder.record_run(res, path)
    return res, path


def test_that_review_finds_the_summary_minimum_and_each_pairs_closest_approach(case1):
    from tools.run_scenario import summarize
    res, path = case1
    r = review.review([path])
    assert abs(r.min_separation_m - summarize(res)["min_separation_m"]) <= 1e-6
    assert r.separation_source == "truth"
    # The paper's claim for Case 1 (every disc separation stays non-negative), not the code's rule.
    assert r.verdict == "SAFE" and r.min_separation_m > 0.0
    hulls = res.separations(hull=True)
    for (a, b), s in res.separations().items():
        p = r.pairs[f"{a}~{b}"]
        i = int(np.argmin(s))
        assert p.min_separation_m == pytest.approx(s[i], abs=1e-9)
        assert p.t_s == pytest.approx(res.t_s[i], abs=1e-9)
        assert p.min_hull_gap_m == pytest.approx(hulls[(a, b)][i], abs=1e-9)


def test_that_review_lists_arrivals_and_mode_changes_of_the_run(case1):
    res, path = case1
    r = review.review([path])
    assert r.arrivals == pytest.approx(res.arrival_time_s, abs=1e-9)
    for name, outs in res.outputs.items():
        changes = sum(1 for prev, o in zip([None] + outs[:-1], outs) if prev is None or prev.mode != o.mode)
        assert sum(1 for e in r.mode_changes if e.source == name) == changes
    fallbacks = sum(1 for outs in res.outputs.values() for prev, o in zip([None] + outs[:-1], outs)
                    if o.avoidance is not None and o.avoidance.fallback
                    and not (prev is not None and prev.avoidance is not None and prev.avoidance.fallback))
    assert len(r.fallbacks) == fallbacks
    assert [e.t_s for e in r.events] == sorted(e.t_s for e in r.events)


def test_that_figure_data_from_the_recording_equals_the_runs(case1):
    from tools.plots import from_run
    res, path = case1
    got = review.figure_data(review.load([path]))
    want = from_run(res)
    assert set(got.eta) == set(want.eta) and got.controlled == want.controlled
    assert got.targets == {k: tuple(v) for k, v in want.targets.items()}
    np.testing.assert_allclose(got.t_s, want.t_s, atol=1e-9)
    for n in want.eta:
        np.testing.assert_allclose(got.eta[n], want.eta[n])
        assert got.disc_radius_m[n] == want.disc_radius_m[n]
    for n in want.tau:
        np.testing.assert_allclose(got.tau[n], want.tau[n])
        np.testing.assert_allclose(got.force_n[n], want.force_n[n])
        np.testing.assert_allclose(got.azimuth_deg[n], want.azimuth_deg[n])
    for k in want.separations:
        np.testing.assert_allclose(got.separations[k], want.separations[k], atol=1e-9)


def test_that_the_command_prints_the_verdict_and_writes_the_figures(case1, tmp_path, capsys):
    _, path = case1
    code = review.main([str(path), "--png", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0                      # SAFE, as the paper reports for Case 1
    assert "verdict: SAFE" in out and "craft1 - craft3" in out
    assert {p.name for p in tmp_path.glob("*.png")} >= {"paths.png", "separations.png", "tau_craft1.png",
                                                         "thrusters_craft2.png"}


def _world_file(path: Path, gap_m: float) -> None:
    """Two ships closing head-on to a centre distance of gap_m at t = 1.0 s, then opening."""
    rec = recorder.LiveRecorder(path, app_id="usv_companion", recording_id="merge", vessel_name=None,
                                period_s=0.05, controlled=["own"])
    for k in range(21):
        t = 0.1 * k
        d = gap_m + abs(t - 1.0) * 10.0
        rec.log_world(t, [("own", np.array([0.0, 0.0, 0.0]), 3.5, 2.0),
                          ("other", np.array([d, 0.0, math.pi]), 3.5, 2.0)])
    rec.log_event(1.5, "warn", "link lost: AIS silent 3 s", kind="link")
    rec.close()


def test_that_an_overlap_of_discs_is_judged_unsafe_with_its_time(tmp_path):
    _world_file(tmp_path / "w.rrd", gap_m=5.0)
    r = review.review([tmp_path / "w.rrd"])
    p = r.pairs["own~other"]
    assert p.min_separation_m == pytest.approx(5.0 - 7.0)
    assert p.t_s == pytest.approx(1.0)
    assert p.min_hull_gap_m == pytest.approx(5.0 - 4.0)
    assert r.verdict == "UNSAFE"
    assert review.main([str(tmp_path / "w.rrd")]) == 1


def test_that_files_of_several_processes_merge_into_one_encounter(tmp_path):
    _world_file(tmp_path / "world.rrd", gap_m=8.0)
    own = trec._live_session(tmp_path / "own.rrd")
    own.close()
    r = review.review([tmp_path / "world.rrd", tmp_path / "own.rrd"])
    assert r.recording_ids == ["live-test", "merge"]      # the helper session uses its own id
    assert r.separation_source == "truth" and r.min_separation_m == pytest.approx(1.0)
    assert {e.source for e in r.events} == {"world", "own"}
    assert [e.kind for e in r.events if e.kind == "link"] == ["link", "link"]
    assert [e.text for e in r.role_changes] == ["role mmsi:235000001: none -> give_way",
                                                "role mmsi:235000001: give_way -> none"]
    assert r.arrivals == {"own": pytest.approx(2.5)}
    assert len(r.fallbacks) == 1


def test_that_without_truth_the_perceived_separations_are_judged(tmp_path):
    own = trec._live_session(tmp_path / "own.rrd")
    own.close()
    r = review.review([tmp_path / "own.rrd"])
    assert r.separation_source == "perceived"
    # Contact sysid:2 at (0, -8), disc 3.0; own at (k, 0), disc 3.5: least at k = 0.
    assert r.pairs["own~sysid_2"].min_separation_m == pytest.approx(8.0 - 6.5)
    # mmsi:235000001 at (10, 0), disc 3.0, seen every cycle: least at k = 5, |5 - 10| - 6.5.
    assert r.pairs["own~mmsi_235000001"].min_separation_m == pytest.approx(-1.5)
    assert r.min_separation_m == pytest.approx(-1.5) and r.verdict == "UNSAFE"


def test_that_an_unreadable_file_is_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.rrd"
    bad.write_text("not a recording")
    assert review.main([str(bad)]) == 2
    assert "error:" in capsys.readouterr().err


def test_that_the_verdict_is_safe_while_discs_touch_and_no_data_without_pairs():
    def report(pairs):
        lo = min((p.min_separation_m for p in pairs.values()), default=math.inf)
        return review.ReviewReport(lo, pairs, [], "truth", {}, ["x"])
    touch = review.PairMinimum("a~b", 0.0, 12.0, 1.5)
    assert report({"a~b": touch}).verdict == "SAFE"                      # eq. 8: Delta >= 0
    assert report({"a~b": review.PairMinimum("a~b", -1e-6, 12.0, 1.5)}).verdict == "UNSAFE"
    assert report({}).verdict == "NO DATA" and report({}).min_separation_m == math.inf
