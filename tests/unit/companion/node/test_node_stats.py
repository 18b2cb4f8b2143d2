"""The node's stats: time per mode, extremes and the JSON the tools read."""

from __future__ import annotations

import json
import math
import random
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from companion.node.node_stats import NodeStats, Timing


def step(mode, sep=math.inf, tau=(0.0, 0.0, 0.0), force=(0.0, 0.0, 0.0), az_deg=(0.0, 0.0, 0.0), qp_us=None,
         fallback=False):
    alloc = SimpleNamespace(force_n=np.array(force), azimuth_rad=np.radians(az_deg), residual=np.zeros(3),
                            solve_us=50.0)
    avoid = None if qp_us is None else SimpleNamespace(solve_us=qp_us, fallback=fallback)
    return SimpleNamespace(mode=mode, tau_body=np.array(tau), allocation=alloc, avoidance=avoid,
                           nearest_separation_m=sep)


def test_that_time_goes_to_the_mode_that_was_in_force_and_extremes_are_kept():
    st = NodeStats()
    st.record_step(step("free", tau=(1.0, -0.5, 0.2)), "free", 1.0)
    st.record_step(step("colregs", 6.0, tau=(-2.0, 0.1, 0.0), force=(1.5, -1.9, 0.3), az_deg=(-35, 10, 0),
                        qp_us=8.0), "free", 1.5)
    st.record_step(step("colregs", 4.0, qp_us=9.0, fallback=True), "colregs", 3.5)
    st.record_step(step("arrived"), "colregs", 4.0)
    d = json.loads(json.dumps(st.to_dict()))
    assert d["first_control_s"] == 1.0 and d["last_control_s"] == 4.0
    assert d["time_in_mode_s"] == {"free": 0.5, "colregs": 2.5, "emergency": 0.0}
    assert d["arrived"] and d["arrival_time_s"] == 4.0
    assert d["max_abs_tau"] == [2.0, 0.5, 0.2]
    assert d["max_abs_force_n"] == 1.9 and d["max_abs_azimuth_deg"] == pytest.approx(35.0)
    assert d["min_separation_seen_m"] == 4.0 and d["qp_fallbacks"] == 1
    assert d["qp_us"] == [8.0, 9.0] and d["alloc_us"] == [50.0] * 4
    assert d["qp_solves"] == 2 and d["alloc_calls"] == 4 and d["qp"]["median"] == 8.5 and d["qp"]["max"] == 9.0


def test_that_arrival_is_the_first_arrived_step_and_nothing_else():
    st = NodeStats()
    st.record_step(step("free"), "free", 1.0)
    st.record_step(step("colregs"), "free", 2.0)
    d = st.to_dict()
    assert d["arrived"] is False and d["arrival_time_s"] is None      # under way: not arrived
    st.record_step(step("arrived"), "colregs", 4.0)
    st.record_step(step("arrived"), "arrived", 4.5)
    st.record_step(step("free"), "arrived", 5.0)                        # a new goal, then there again
    st.record_step(step("arrived"), "free", 6.0)
    d = st.to_dict()
    assert d["arrived"] is True and d["arrival_time_s"] == 4.0
    assert d["time_arrived_s"] == pytest.approx(1.0) and d["time_in_mode_s"]["free"] == pytest.approx(1.0 + 1.0)


def test_that_stats_of_no_step_are_zeros_and_nones():
    d = NodeStats().to_dict()
    assert d["max_abs_tau"] == [0.0, 0.0, 0.0] and d["max_abs_force_n"] == 0.0 == d["max_abs_azimuth_deg"]
    assert d["max_allocation_residual"] == 0.0 and d["qp_fallbacks"] == 0 and d["qp_solves"] == 0
    assert d["arrived"] is False and d["first_control_s"] is None and d["min_separation_seen_m"] is None
    assert d["cycle_us"] == {"n": 0, "median": 0.0, "p99": 0.0, "mean": 0.0, "max": 0.0}
    assert sum(d["time_in_mode_s"].values()) == 0.0


def test_that_counters_add_up_and_come_out_sorted():
    st = NodeStats()
    st.count("z")
    st.count("a", 3)
    st.count("z")
    assert list(st.to_dict()["counters"].items()) == [("a", 3), ("z", 2)]
    assert st.to_dict()["min_separation_seen_m"] is None


def test_that_a_timing_is_exact_below_its_size_and_a_uniform_sample_above():
    t = Timing(size=100)
    for k in range(100):
        t.add(float(k))
    assert t.summary() == {"n": 100, "median": 49.5, "p99": pytest.approx(98.01), "mean": 49.5, "max": 99.0}
    t = Timing(size=1000, seed=7)
    for k in range(100_000):                       # uniform 0..99999: median 50000, p99 99000
        t.add(float(k))
    s = t.summary()
    assert len(t.samples) == 1000 and s["n"] == 100_000 and s["max"] == 99_999.0
    assert s["median"] == pytest.approx(50_000, abs=5_000) and s["p99"] == pytest.approx(99_000, abs=1_000)


def deep_size(obj, seen=None) -> int:
    """Bytes held by obj and everything it refers to (containers, dataclass fields, slots)."""
    seen = set() if seen is None else seen
    if id(obj) in seen or isinstance(obj, (type, random.Random)):
        return 0
    seen.add(id(obj))
    size = sys.getsizeof(obj)
    if isinstance(obj, dict):
        return size + sum(deep_size(k, seen) + deep_size(v, seen) for k, v in obj.items())
    if isinstance(obj, (list, tuple, set)):
        return size + sum(deep_size(x, seen) for x in obj)
    fields = getattr(obj, "__dict__", None) or {n: getattr(obj, n) for n in getattr(type(obj), "__slots__", ())}
    return size + sum(deep_size(v, seen) for v in fields.values())


def run_cycles(st: NodeStats, n: int, *, full: bool, marks: tuple[int, ...]) -> dict[int, int]:
    """n cycles of accounting with a mode change every 10; deep size of the stats at each of ``marks``.
    ``full``: the whole per-step accounting, else only the timing reservoir and the mode log."""
    outs = {"free": step("free", 8.0, qp_us=5.0), "colregs": step("colregs", 3.0, qp_us=6.0, tau=(1.0, 0.0, 0.0))}
    sizes = {}
    previous = "free"
    for k in range(1, n + 1):
        out = outs["colregs" if (k // 10) % 2 else "free"]
        st.cycle_us.add(float(k % 977))
        if full:
            st.record_step(out, previous, k * 0.1)
        if out.mode != previous:
            st.record_mode_change(k * 0.1, out.mode, "COLAV colregs: MMSI 235012345 at 3.0 m")
        previous = out.mode
        if k in marks:
            sizes[k] = deep_size(st)
    return sizes


def test_that_the_timing_reservoir_and_the_mode_log_stay_flat_over_a_million_cycles():
    st = NodeStats()
    sizes = run_cycles(st, 1_000_000, full=False, marks=(200_000, 1_000_000))
    d = st.to_dict()
    assert d["cycle_us"]["n"] == 1_000_000 and len(st.cycle_us.samples) == 4096
    assert len(d["mode_changes"]) == 10_000 and d["mode_changes_dropped"] == 100_000 - 10_000
    assert sizes[200_000] > 1_000_000                            # it does measure the reservoir and the log
    assert abs(sizes[1_000_000] - sizes[200_000]) < 1024, sizes   # bytes: no growth with the cycle count


@pytest.mark.slow
def test_that_the_whole_stats_stay_flat_over_a_million_recorded_steps():
    st = NodeStats()
    sizes = run_cycles(st, 1_000_000, full=True, marks=(200_000, 1_000_000))
    d = st.to_dict()
    assert d["alloc_calls"] == d["qp_solves"] == 1_000_000
    assert abs(sizes[1_000_000] - sizes[200_000]) < 1024, sizes


def test_that_cycle_time_and_mode_time_are_also_kept_per_hour_for_the_last_hours_only():
    from companion.node.node_stats import HOURS_KEPT, NodeStats
    st = NodeStats()
    for h in range(HOURS_KEPT + 5):
        st.add_cycle(3600.0 * h + 10.0, 100.0 + h)
        st.add_cycle(3600.0 * h + 20.0, 300.0 + h)
    d = st.to_dict()["cycle_us_per_hour"]
    assert len(d) == HOURS_KEPT and min(map(int, d)) == 5          # the oldest five dropped
    assert d["7"]["n"] == 2 and d["7"]["max"] == 307.0
    assert st.cycle_us.n == 2 * (HOURS_KEPT + 5)                     # the whole-run figure is not pruned


def test_that_time_in_each_mode_is_split_by_the_hour_it_was_spent_in():
    st = NodeStats()
    st.record_step(step("free"), "free", 3590.0)
    st.record_step(step("colregs"), "free", 3600.5)        # 10.5 s free, counted in hour 1 (its end)
    st.record_step(step("colregs"), "colregs", 3620.5)     # 20 s colregs in hour 1
    per_hour = st.to_dict()["time_in_mode_s_per_hour"]
    assert per_hour["1"]["free"] == pytest.approx(10.5) and per_hour["1"]["colregs"] == pytest.approx(20.0)
    assert sum(st.time_in_mode_s.values()) == pytest.approx(30.5)
