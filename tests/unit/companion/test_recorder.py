"""companion.recorder: recordings read back with rerun.chunk.RrdReader and checked against the run."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from companion import recorder
from companion.control.allocation import AllocationResult
from companion.guidance import colregs
from companion.guidance.avoidance import AvoidanceResult
from companion.obstacle import Obstacle
from companion.pilot import PilotOutput
from companion.scenario import load_scenario
from companion.settings import load_settings
from tools.sitl import free_base_port

REPO = Path(__file__).resolve().parents[3]


def make_output(t_s: float, mode: str = "free", roles=None, fallback: bool | None = None,
                tau=(1.0, 0.0, 0.1)) -> PilotOutput:
    """A hand-made PilotOutput (fallback None: no QP this cycle)."""
    alloc = AllocationResult(force_n=np.array([0.5, -0.5, 0.1]), azimuth_rad=np.radians([10.0, -20.0, 0.0]),
                             tau_achieved=np.array(tau), residual=np.zeros(3), status="optimal", iterations=1,
                             solve_us=12.0)
    avoid = None if fallback is None else AvoidanceResult(np.array([0.2, 0.1]),
                                                          "fallback(infeasible)" if fallback else "optimal",
                                                          fallback, 1, 5.0)
    return PilotOutput(t_s, mode, "x", 3.0, np.array([0.3, 0.0]), np.array([0.3, 0.0]), np.array([0.2, 0.1]),
                       np.array([1.0, 2.0, 0.0]), 0.5, np.array(tau), np.array(tau), alloc, avoid, roles or {})


def read(path: Path) -> dict[str, list[pa.RecordBatch]]:
    """Temporal chunks by (unescaped) entity path."""
    out: dict[str, list] = {}
    for ch in RrdReader(path).stream():
        out.setdefault(ch.entity_path.replace("\\", ""), []).append(ch)
    return out


def series(chunks, component="Scalars:scalars"):
    """(t_s (N,), rows) of one entity's temporal chunks, sorted by sim_time."""
    t, rows = [], []
    for ch in chunks:
        if ch.is_static:
            continue
        b = ch.to_record_batch()
        t.extend(b.column("sim_time").cast(pa.int64()).to_numpy() / 1e9)
        rows.extend(b.column(component).to_pylist())
    order = np.argsort(t, kind="stable")
    return np.asarray(t)[order], [rows[i] for i in order]


@pytest.fixture(scope="module")
def case1(tmp_path_factory):
    from tools.run_scenario import run
    res = run(load_scenario(REPO / "config/scenarios/paper_case1.toml"), load_settings())
    path = tmp_path_factory.mktemp("rec") / "recording.rrd"
    recorder.record_run(res, path, recording_id="case1-test")
    return res, path, read(path)


def test_that_chart_coordinates_put_north_up_and_east_right():
    xy = recorder.chart_xy(np.array([10.0, 0.0]), np.array([0.0, 4.0]))
    # rerun's 2D y axis points down: north must be negative y, east positive x.
    assert xy.tolist() == [[0.0, -10.0], [4.0, -0.0]]


def test_that_a_hull_outline_is_to_scale_along_the_heading():
    hull = recorder.hull_outlines(np.array([[0.0, 0.0, 0.0], [10.0, 5.0, math.pi / 2]]), 2.0)
    assert hull.shape == (2, 6, 2)
    np.testing.assert_allclose(hull[:, 0], hull[:, -1])                # closed strip
    np.testing.assert_allclose(hull[0, 0], [0.0, -2.0], atol=1e-12)    # heading north: bow up, r ahead
    # Heading east from (north 10, east 5): bow 2 m east (x 7), transom 2 m west (x 3), y = -10.
    np.testing.assert_allclose(hull[1, 0], [7.0, -10.0], atol=1e-12)
    # Transom corners on the hull circle, 0.5 m either side: 2 sqrt(1 - 0.25^2) = 1.936 m aft.
    np.testing.assert_allclose(hull[1, 2:4, 0], [5.0 - 1.936492, 5.0 - 1.936492], atol=1e-6)
    np.testing.assert_allclose(sorted(hull[1, 2:4, 1]), [-10.5, -9.5], atol=1e-12)
    # Beam 2 * 0.25 r = 1 m, and the outline fills the hull circle without leaving it.
    xs, ys = hull[0, :, 0], hull[0, :, 1]
    assert xs.max() - xs.min() == pytest.approx(1.0)
    assert np.all(np.hypot(xs, ys) <= 2.0 + 1e-9) and np.hypot(xs, ys).max() == pytest.approx(2.0)


def test_that_circle_outlines_and_dashes_lie_on_the_disc():
    ring = recorder.circle_outlines(np.array([[3.0, -4.0]]), 2.5, n=8)
    assert ring.shape == (1, 9, 2)
    np.testing.assert_allclose(np.hypot(ring[0, :, 0] - 3.0, ring[0, :, 1] + 4.0), 2.5)
    np.testing.assert_array_equal(ring[0, 0], ring[0, -1])
    dash = recorder.dashed_circles(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([1.0, 2.0]), dashes=6)
    assert dash.shape == (12, 5, 2)
    np.testing.assert_allclose(np.hypot(*dash[:6].reshape(-1, 2).T), 1.0)
    np.testing.assert_allclose(np.hypot(dash[6:, :, 0] - 10.0, dash[6:, :, 1]).ravel(), 2.0)
    # Each dash spans pi/6 of the 2 pi/6 between dash starts: half the circumference is drawn.
    a = np.arctan2(dash[0, :, 1], dash[0, :, 0])
    assert a[-1] - a[0] == pytest.approx(math.pi / 6)


def test_that_a_disc_overlaps_exactly_when_the_centres_are_closer_than_the_radii_sum():
    eta = {"a": np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
           "b": np.array([[6.9, 0.0, 0.0], [7.1, 0.0, 0.0]]),     # radii 3.5 + 3.5 = 7
           "c": np.array([[0.0, 40.0, 0.0], [0.0, 40.0, 0.0]])}
    hit = recorder.disc_overlaps(eta, {"a": 3.5, "b": 3.5, "c": 3.5})
    assert hit["a"].tolist() == [True, False] and hit["b"].tolist() == [True, False]
    assert hit["c"].tolist() == [False, False]


def is_overlap_red(rgb) -> bool:
    """The screenshot test's rule for the overlap marker's pixels."""
    r, g, b = rgb[:3]
    return r >= 170 and g <= 80 and b <= 80


def test_that_no_vessel_colour_can_be_taken_for_the_overlap_red():
    assert is_overlap_red(recorder.OVERLAP_RGB)
    for c in [*recorder._PALETTE, recorder.CONTACT_RGB, recorder.ZERO_LINE_RGB]:
        assert not is_overlap_red(c), c


def test_that_a_viewer_address_becomes_a_grpc_proxy_url():
    assert recorder.viewer_url("9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert recorder.viewer_url("10.0.0.2:25876") == "rerun+http://10.0.0.2:25876/proxy"
    assert recorder.viewer_url("rerun+http://h:1/proxy") == "rerun+http://h:1/proxy"
    with pytest.raises(ValueError, match="viewer address"):
        recorder.viewer_url("localhost")


def test_that_the_role_table_covers_every_colregs_role():
    from typing import get_args
    roles = get_args(colregs.Role)
    codes = [recorder.role_code(r) for r in roles]
    assert recorder.ROLE_OTHER not in codes
    assert len(set(codes)) == len(roles)


def test_that_a_run_recording_has_the_entities_timeline_and_blueprint(case1):
    res, path, ents = case1
    for e in ("/world/craft1/eta", "/world/craft3/disc", "/world/craft2/hull", "/world/craft1/path",
              "/vessels/craft1/mode", "/vessels/craft1/tau", "/vessels/craft2/thrusters/force_n",
              "/vessels/craft1/map/chosen_vel", "/vessels/craft1/map/desired_vel", "/vessels/craft1/map/via_point",
              "/vessels/craft1/qp/status", "/separations/craft1~craft2", "/separations/zero", "/vessels/craft1/events"):
        assert e in ents, e
    assert "/vessels/craft3/mode" not in ents          # craft3 is not controlled
    temporal = [ch for ch in ents["/world/craft1/eta"] if not ch.is_static]
    assert temporal and all(ch.timeline_names == ["sim_time"] for ch in temporal)
    reader = RrdReader(path)
    assert [r.recording_id for r in reader.recordings()] == ["case1-test"]
    assert len(reader.blueprints()) == 1
    t, rows = series(ents["/world/craft2/eta"])
    np.testing.assert_allclose(t, res.t_s, atol=1e-9)
    np.testing.assert_allclose(np.array(rows), res.array("craft2"))


def test_that_the_recorded_separations_give_the_summary_minimum(case1):
    from tools.run_scenario import summarize
    res, _, ents = case1
    seps = res.separations()
    lows = []
    for (a, b), s in seps.items():
        t, rows = series(ents[f"/separations/{a}~{b}"])
        np.testing.assert_allclose(np.array(rows)[:, 0], s, atol=1e-9)
        lows.append(min(r[0] for r in rows))
    assert "/separations/craft1~craft3" in ents and len(seps) == 3
    assert abs(min(lows) - summarize(res)["min_separation_m"]) <= 1e-6


def test_that_mode_and_tau_series_match_the_pilot_outputs(case1):
    res, _, ents = case1
    outs = res.outputs["craft1"]
    t, rows = series(ents["/vessels/craft1/mode"])
    assert [recorder.MODE_CODES[o.mode] for o in outs] == [r[0] for r in rows]
    _, tau = series(ents["/vessels/craft1/tau"])
    np.testing.assert_allclose(np.array(tau), np.array([o.tau_body for o in outs]))
    _, az = series(ents["/vessels/craft1/thrusters/azimuth_deg"])
    np.testing.assert_allclose(np.array(az), np.degrees([o.allocation.azimuth_rad for o in outs]))


def test_that_mode_change_and_arrival_events_are_recorded_in_order(case1):
    res, _, ents = case1
    for name, outs in res.outputs.items():
        expected = [(o.t_s, o.mode) for prev, o in zip([None] + outs[:-1], outs)
                    if prev is None or prev.mode != o.mode]
        t, text = series(ents[f"/vessels/{name}/events"], "TextLog:text")
        _, kind = series(ents[f"/vessels/{name}/events"], "kind")
        got = [(tt, tx[0]) for tt, tx, k in zip(t, text, kind) if k[0] in ("mode", "arrival")]
        assert [g[0] for g in got] == pytest.approx([e[0] for e in expected])
        assert all(f"-> {m}" in tx for (_, tx), (_, m) in zip(got, expected))
        assert list(t) == sorted(t)
        if name in res.arrival_time_s:
            arrivals = [tt for tt, k in zip(t, kind) if k[0] == "arrival"]
            assert arrivals == pytest.approx([res.arrival_time_s[name]], abs=1e-9)


def _live_session(path: Path, **kw) -> recorder.LiveRecorder:
    rec = recorder.LiveRecorder(path, app_id="usv_companion", recording_id="live-test", vessel_name="own",
                                period_s=0.05, **kw)
    obs = [Obstacle("mmsi:235000001", np.array([10.0, 0.0]), np.zeros(2), 3.0, 2.0, pos_sigma_m=0.5),
           Obstacle("sysid:2", np.array([0.0, -8.0]), np.zeros(2), 3.0, 2.0, pos_sigma_m=1.5)]
    plan = [("free", {}, None), ("free", {}, None), ("colregs", {"mmsi:235000001": "give_way"}, False),
            ("emergency", {"mmsi:235000001": "give_way"}, True), ("colregs", {}, False), ("arrived", {}, None)]
    for k, (mode, roles, fb) in enumerate(plan):
        t = 0.5 * k
        rec.log_cycle(t, np.array([float(k), 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 3.5, 2.0,
                      make_output(t, mode, roles, fb), obs if k != 1 else obs[:1])
        if k == 2:
            rec.log_event(t, "warn", "link lost: no HEARTBEAT for 2.0 s", kind="link")
        time.sleep(0.02)
    return rec


def test_that_a_live_recording_has_contacts_separations_and_events_in_order(tmp_path):
    path = tmp_path / "own.rrd"
    rec = _live_session(path)
    rec.close()
    rec.close()     # idempotent
    ents = read(path)
    # Contacts: two, one, then two again; the uncertainty circle is 2 sigma.
    t, pos = series(ents["/vessels/own/map/contacts"], "Points2D:positions")
    assert [len(p) for p in pos] == [2, 1, 2, 2, 2, 2]
    assert pos[0][0] == pytest.approx([0.0, -10.0])
    _, rings = series(ents["/vessels/own/map/contact_sigma"], "LineStrips2D:strips")
    # 2-sigma circles around mmsi:235000001 at chart (0, -10) (sigma 0.5) and sysid:2 at (-8, 0) (sigma 1.5).
    assert np.hypot(*(np.array(rings[0][0]) - [0.0, -10.0]).T) == pytest.approx(np.full(25, 1.0), abs=1e-5)
    assert np.hypot(*(np.array(rings[0][1]) - [-8.0, 0.0]).T) == pytest.approx(np.full(25, 3.0), abs=1e-5)
    _, dashes = series(ents["/vessels/own/map/contact_discs"], "LineStrips2D:strips")
    assert [len(d) for d in dashes] == [2 * recorder.CONTACT_DASHES, recorder.CONTACT_DASHES] + \
        [2 * recorder.CONTACT_DASHES] * 4
    # Perceived separation to mmsi:235000001 at cycle k: |(k,0)-(10,0)| - 3.5 - 3.0.
    t, sep = series(ents["/vessels/own/separations/mmsi_235000001"])
    assert [s[0] for s in sep] == pytest.approx([abs(k - 10.0) - 6.5 for k in range(6)])
    _, role = series(ents["/vessels/own/colregs/mmsi_235000001"], "role")
    assert [r[0] for r in role] == ["give_way", "give_way"]
    t, text = series(ents["/vessels/own/events"], "TextLog:text")
    _, kind = series(ents["/vessels/own/events"], "kind")
    kinds = [k[0] for k in kind]
    assert list(t) == sorted(t)
    assert kinds == ["mode", "mode", "role", "link", "mode", "fallback", "mode", "role", "fallback_end", "arrival"]
    assert "link lost" in text[kinds.index("link")][0]
    _, nu = series(ents["/vessels/own/nu"])
    assert nu[0] == [1.0, 0.0, 0.0]


def test_that_log_world_records_truth_and_pair_separations(tmp_path):
    path = tmp_path / "world.rrd"
    rec = recorder.LiveRecorder(path, app_id="usv_companion", recording_id="live-test", vessel_name=None,
                                period_s=0.05, controlled=["a"])
    for k in range(5):
        rec.log_world(0.1 * k, [("a", np.array([0.0, float(k), 0.0]), 2.0, 1.0),
                                ("b", np.array([6.0, 0.0, 0.0]), 1.5, 1.0),
                                ("c", np.array([0.0, 20.0, 0.0]), 1.0, 0.5)])
    rec.log_event(0.4, "info", "arrived")
    rec.close()
    ents = read(path)
    _, ab = series(ents["/separations/a~b"])
    assert [r[0] for r in ab] == pytest.approx([math.hypot(6.0, k) - 3.5 for k in range(5)])
    assert "/separations/b~c" not in ents       # neither is controlled
    _, eta = series(ents["/world/a/eta"])
    assert eta[-1] == [0.0, 4.0, 0.0]
    _, path_pts = series(ents["/world/a/path"], "LineStrips2D:strips")
    assert path_pts[-1][0][-1] == pytest.approx([4.0, 0.0])
    assert "/world/events" in ents


def test_that_log_cycle_does_not_wait_for_a_busy_writer(tmp_path):
    import threading
    rec = recorder.LiveRecorder(tmp_path / "busy.rrd", app_id="a", recording_id="r", vessel_name="own",
                                period_s=0.01)
    out = make_output(0.0)

    def control_loop():
        for k in range(200):
            rec.log_cycle(0.1 * k, np.zeros(3), np.zeros(3), 3.5, 2.0, out, ())

    loop = threading.Thread(target=control_loop)
    with rec._write_lock:        # the writer is stuck mid-batch for as long as this block lasts
        loop.start()
        loop.join(timeout=30.0)
        assert not loop.is_alive()          # all 200 cycles were taken while the writer was stuck
        assert rec.batches == 0
    rec.close()
    t, _ = series(read(tmp_path / "busy.rrd")["/vessels/own/mode"])
    assert len(t) == 200


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_that_a_signalled_sim_bridge_leaves_a_complete_recording(tmp_path, sig):
    """The real process: its SIGTERM/SIGINT handler ends the loop and it closes the recorder; every
    truth sample it wrote is in the recording, with the closest-approach bookmark."""
    truth, rrd = tmp_path / "truth.jsonl", tmp_path / "world.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", str(REPO / "config/scenarios/head_on.toml"),
                             "--speedup", "100", "--base-port", str(free_base_port(2)), "--truth", str(truth),
                             "--record", str(rrd), "--recording-id", "sig"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "sim_bridge:" in proc.stdout.readline(), proc.stderr.read()
        deadline = time.monotonic() + 60.0
        while not truth.exists() or truth.stat().st_size == 0:    # its first 64 kB block of samples
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.05)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    import json
    rows = [json.loads(line) for line in truth.read_text().splitlines()[1:]]
    assert len(rows) > 10
    ents = read(rrd)
    t, eta = series(ents["/world/north_bound/eta"])
    assert list(np.round(t, 6)) == [r["t_s"] for r in rows]
    assert eta[-1] == rows[-1]["ships"]["north_bound"]["eta"]
    _, marks = series(ents["/bookmarks"], "TextLog:text")
    assert len(marks) == 1 and "closest approach north_bound - south_bound" in marks[0][0]


def test_that_a_disc_is_red_exactly_while_it_overlaps_another(tmp_path):
    # b closes on a from 10 m to 4 m and opens again, 1 m a sample; discs 2.5 + 2.0 = 4.5 m.
    gaps = [10.0, 8.0, 6.0, 5.0, 4.0, 5.0, 7.0]
    rec = recorder.LiveRecorder(tmp_path / "w.rrd", app_id="a", recording_id="r", vessel_name=None, period_s=0.05)
    for k, g in enumerate(gaps):
        rec.log_world(float(k), [("a", np.array([0.0, 0.0, 0.0]), 2.5, 1.0), ("b", np.array([g, 0.0, 0.0]), 2.0, 1.0)])
    rec.close()
    ents = read(tmp_path / "w.rrd")
    for ship in ("a", "b"):
        _, colors = series(ents[f"/world/{ship}/disc"], "LineStrips2D:colors")
        red = [c[0] == rr_rgba(recorder.OVERLAP_RGB) for c in colors]
        assert red == [False, False, False, False, True, False, False], ship
    _, strips = series(ents["/world/b/disc"], "LineStrips2D:strips")
    ring = np.array(strips[4][0])         # b at north 4 m: chart (0, -4), radius 2.0
    assert np.hypot(ring[:, 0], ring[:, 1] + 4.0) == pytest.approx(np.full(len(ring), 2.0), abs=1e-5)
    _, marks = series(ents["/bookmarks"], "TextLog:text")
    assert marks == [["WORST closest approach a - b: Delta -0.50 m, hull gap +2.00 m (DISCS OVERLAP)"]]


def rr_rgba(rgb) -> int:
    """rerun's packed 0xRRGGBBAA of an opaque colour."""
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def test_that_record_run_bookmarks_each_pairs_closest_approach_and_names_its_series(case1):
    res, _, ents = case1
    seps = res.separations()
    t, marks = series(ents["/bookmarks"], "TextLog:text")
    assert len(marks) == len(seps) == 3
    worst = min(seps, key=lambda k: seps[k].min())
    i = int(np.argmin(seps[worst]))
    k = [n for n, m in enumerate(marks) if m[0].startswith("WORST")]
    assert len(k) == 1 and t[k[0]] == pytest.approx(res.t_s[i], abs=1e-9)
    assert f"{worst[0]} - {worst[1]}: Delta {seps[worst][i]:+.2f} m" in marks[k[0]][0]
    for (a, b), s in seps.items():
        j = int(np.argmin(s))
        assert any(tt == pytest.approx(res.t_s[j], abs=1e-9) and f"{a} - {b}" in m[0] for tt, m in zip(t, marks))
    names = [ch.to_record_batch().column("SeriesLines:names").to_pylist()[0]
             for ch in ents["/separations/craft1~craft3"] if ch.is_static]
    assert names == [["Delta craft1 - craft3"]]
    labels = [ch.to_record_batch().column("LineStrips2D:labels").to_pylist()[0]
              for ch in ents["/world/craft2/hull"] if ch.is_static]
    assert labels == [["craft2"]]


def _views(container):
    for x in container.contents:
        yield from ([x] if isinstance(x, recorder.rrb.View) else _views(x))


def test_that_the_layout_shows_whole_runs_and_selects_the_worst_moment():
    bp = recorder.blueprint(["c1"], worst_t_s=12.5)
    panel = bp.time_panel
    assert panel.timeline == "sim_time" and panel.loop_mode == "selection"
    sel = panel.time_selection
    assert (sel.min.value, sel.max.value) == (int(8.5e9), int(16.5e9))      # 12.5 s +- 4 s, in ns
    plots = [v for v in _views(bp.root_container) if isinstance(v, recorder.rrb.TimeSeriesView)]
    assert len(plots) == 6       # separations, modes, and c1's tau, thrusters, QP and roles
    for v in plots:
        ranges = v.properties["VisibleTimeRanges"].ranges.as_arrow_array()
        assert ranges.field("timeline").to_pylist() == ["sim_time"]
        for end in ("start", "end"):      # union code 3: Infinite, i.e. the whole run
            assert ranges.field("range").field(end).type_codes.to_pylist() == [3]
    marks = [v for v in _views(bp.root_container) if isinstance(v, recorder.rrb.TextLogView)][0]
    assert "bookmarks" in marks.name
    assert getattr(recorder.blueprint(["c1"]), "time_panel", None) is None


def test_that_the_vessels_of_the_paper_cases_and_the_head_on_pair_get_distinct_colours():
    import tomllib
    for name in ("paper_case1", "paper_case2", "head_on", "crossing", "overtaking"):
        with open(REPO / f"config/scenarios/{name}.toml", "rb") as f:
            ships = [v["name"] for v in tomllib.load(f)["vessel"]]
        assert len({recorder.color_of(n) for n in ships}) == len(ships), name


def test_that_scenario_zones_become_outlines_of_the_right_shape():
    from companion.recorder import zone_polygons
    from companion.zones import circle_zone, polygon_zone
    polys = zone_polygons([polygon_zone("exclusion", [[0, 0], [10, 0], [0, 10]], "pier"), circle_zone("exclusion", [5, 5], 2.0)])
    assert set(polys) == {"pier", "zone1"} and polys["pier"].shape == (3, 2)
    assert np.allclose(np.hypot(*(polys["zone1"] - [5, 5]).T), 2.0)


def test_that_a_long_live_recording_goes_on_in_segments_of_bounded_chunks_that_read_back_as_one(tmp_path):
    # rerun keeps an index entry of every chunk of the open file in memory: the open file's chunks are the bound
    path = tmp_path / "own.rrd"
    # the writer thread never wakes by itself (period_s): the test drains as it would, every 2 s of sim time, so
    # the batches do not depend on the machine's load (a loaded machine let the queue grow into one big batch)
    rec = recorder.LiveRecorder(path, app_id="usv_companion", recording_id="seg", vessel_name="own", period_s=1e6,
                                batch_sim_s=2.0, max_wait_s=1e6, segment_chunks=150)
    obs = [Obstacle("mmsi:235000001", np.array([10.0, 0.0]), np.zeros(2), 3.0, 2.0, pos_sigma_m=0.5)]
    n = 600
    for k in range(n):
        t = 0.1 * k
        rec.log_cycle(t, np.array([0.05 * k, 0.0, 0.0]), np.array([0.5, 0.0, 0.0]), 3.5, 2.0, make_output(t), obs)
        if k % 20 == 19:
            rec._drain()           # the writer's batch (every 2 s of sim time: 20 cycles)
    rec.close()
    assert rec.paths[0] == path and rec.paths[1] == tmp_path / "own-002.rrd"
    assert len(rec.paths) >= 3 and set(tmp_path.glob("own*.rrd")) == set(rec.paths)
    chunks = [sum(1 for _ in RrdReader(f).stream()) for f in rec.paths]
    one_batch = 40     # chunks of one batch here (~30 entities), the most a segment can run past the bound
    assert max(chunks) <= 150 + one_batch, chunks
    t_all = np.concatenate([series(read(f)["/vessels/own/eta"])[0] for f in rec.paths])
    assert np.sort(t_all) == pytest.approx([0.1 * k for k in range(n)])       # every cycle, once
    for f in rec.paths:    # each segment has its own static styles: it can be opened alone
        assert any(ch.is_static for ch in read(f)["/vessels/own/map/hull"])


def test_that_a_file_only_live_recording_batches_by_sim_time_not_wall_time(tmp_path):
    rec = recorder.LiveRecorder(tmp_path / "own.rrd", app_id="a", recording_id="r", vessel_name="own",
                                period_s=1e6, batch_sim_s=5.0, max_wait_s=1e6)
    for k in range(49):
        rec.log_cycle(0.1 * k, np.zeros(3), np.zeros(3), 3.5, 2.0, make_output(0.1 * k), [])
    assert not rec._due()                      # 4.8 s of sim time queued
    rec.log_cycle(5.0, np.zeros(3), np.zeros(3), 3.5, 2.0, make_output(5.0), [])
    assert rec._due()
    rec.close()


def test_that_a_live_path_stays_bounded_evenly_spaced_and_ends_at_the_latest_point():
    keeper = recorder._PathKeeper()
    for start in range(0, 10_000, 37):     # batches of 37 points, x = point index
        keeper.add([np.array([float(i), 0.0]) for i in range(start, min(start + 37, 10_000))])
    pts = keeper.points()
    assert len(pts) <= 2 * recorder.PATH_MAX_POINTS + 1
    x = np.array([p[0] for p in pts])
    assert x[0] == 0.0 and x[-1] == 9999.0
    gaps = np.diff(x[:-1])
    assert np.all(gaps == keeper.stride) and keeper.stride >= 8


def test_that_far_contacts_are_not_drawn_on_the_live_chart_but_their_separations_are_recorded(tmp_path):
    rec = recorder.LiveRecorder(tmp_path / "own.rrd", app_id="a", recording_id="r", vessel_name="own", period_s=1e6)
    near = Obstacle("mmsi:1", np.array([20.0, 0.0]), np.zeros(2), 3.0, 2.0, pos_sigma_m=0.5)
    far = Obstacle("mmsi:2", np.array([0.0, 3.5 + 3.0 + recorder.CHART_CONTACT_RANGE_M + 1.0]), np.zeros(2), 3.0, 2.0,
                   pos_sigma_m=0.5)
    for k in range(3):
        rec.log_cycle(0.1 * k, np.zeros(3), np.zeros(3), 3.5, 2.0, make_output(0.1 * k), [near, far])
    rec.close()
    ents = read(tmp_path / "own.rrd")
    _, labels = series(ents["/vessels/own/map/contacts"], "Points2D:labels")
    assert labels == [["mmsi:1"]] * 3
    _, sep = series(ents["/vessels/own/separations/mmsi_2"])
    assert [s[0] for s in sep] == pytest.approx([recorder.CHART_CONTACT_RANGE_M + 1.0] * 3)
