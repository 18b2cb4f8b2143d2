"""The soak tool end to end, short: sim_bridge + companion + traffic over TCP. The 6 h run is
``python -m tools.soak --hours 6`` (README: Soak); this checks the tool and its figures on 0.05 h."""

from __future__ import annotations

import pytest

from tools.soak import run_soak

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_that_a_short_soak_reports_response_times_rss_and_counters(tmp_path):
    res = run_soak(0.05, 4.0, 2, tmp_path)
    assert res["alive_to_the_end"] and res["sim_hours"] >= 0.05
    hour0 = res["response_us_per_hour"]["0"]
    assert hour0["n"] > 300 and 0 < hour0["median_us"] <= hour0["p99_us"]
    start, end = res["rss_kb_companion"]
    assert start > 50_000 and end < start + 100_000              # a companion, not the launcher; no runaway
    assert res["recording_bytes"] > 0 and res["companion"]["commands_sent"] > 300
    assert res["companion"]["link_losses"] == 0 and res["companion"]["tracker"]["accepted"] > 50
