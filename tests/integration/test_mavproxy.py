"""MAVProxy as the router: paper Case 1 with one MAVProxy per vessel between sim_bridge (--master tcp:)
and the companion (--out udpout: to the companion's udpin:), in guided mode."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR, REPO_ROOT
from tools.sitl import mavproxy_script, run_sitl

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(mavproxy_script() is None,
                                 reason="mavproxy.py is neither beside the interpreter nor on PATH "
                                        "(pip install MAVProxy)")]
CASE1 = CONFIG_DIR / "scenarios" / "paper_case1.toml"


def processes_mentioning(text: str) -> list[int]:
    """Live processes whose command line contains ``text`` (Linux /proc)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text.encode() in (d / "cmdline").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def test_that_case_1_passes_through_mavproxy_in_guided_mode(tmp_path):
    repo_before = {p.name for p in REPO_ROOT.iterdir()}
    summary = run_sitl(CASE1, tmp_path, speedup=20.0, output="guided", via_mavproxy=True, quiet=True)
    assert "failure" not in summary["sitl"], summary["sitl"].get("failure")
    assert summary["sitl"]["via_mavproxy"] is True
    assert summary["min_separation_m"] >= 0.0 and summary["collisions"] == 0
    for name in ("craft1", "craft2"):
        v = summary["vessels"][name]
        assert v["arrived"] and v["path_length_m"] > 20.0, name
        st = json.loads((tmp_path / f"{name}.stats.json").read_text())
        # the autopilot's telemetry reached the companion through MAVProxy ...
        assert st["link"]["received"]["GLOBAL_POSITION_INT"] > 100 and st["link_losses"] == 0
        # ... and the companion's arm, mode and guided targets reached the autopilot: MAVProxy printed the
        # autopilot's answers (it is the one link to sim_bridge), and the boat drove to its target
        log = (tmp_path / f"mavproxy-{name}.log").read_text()
        assert "COMPONENT_ARM_DISARM: ACCEPTED" in log and "Mode GUIDED" in log, log
        assert st["commands_sent"] > 100
        assert summary["sitl"]["mavproxy"][name]["cpu_s"] is not None
    assert processes_mentioning(str(tmp_path)) == []               # every MAVProxy (and the rest) stopped
    assert not list(tmp_path.rglob("*.tlog")) and not list(tmp_path.rglob("*.parm"))   # no logs anywhere
    assert {p.name for p in REPO_ROOT.iterdir()} <= repo_before    # nothing new in the repository
