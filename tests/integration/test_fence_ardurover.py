"""Real ArduRover SITL keeps the scenario's zones as its fence: tools.sitl --ardupilot uploads them with the
mission protocol (MISSION_TYPE_FENCE), downloads them back from the firmware and compares item by item,
and the companion on SERIAL1 reads its zones from the firmware's fence (no --hazards file).
SITL instances -I 40..49 (this file's block). Skipped where the binary is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from tools import ardupilot as ap
from tools.sitl import run_ardupilot

BINARY = ap.find_binary()
pytestmark = [pytest.mark.integration, pytest.mark.ardupilot,
              pytest.mark.skipif(BINARY is None, reason="no ArduRover SITL binary: set $ARDUROVER or provide "
                                                        "../shared/ardupilot/bin/ardurover")]
SCENARIOS = CONFIG_DIR / "scenarios"


@pytest.mark.slow   # ~60-100 s of wall time: two SITL instances boot, arm and sail 15 s
def test_that_ardurover_stores_the_zones_as_its_fence_and_the_companion_reads_them_from_it(tmp_path: Path):
    # buoyed_channel: an inclusion polygon (4 x 5001, param1 4) and three exclusion circles (5004, param1 1 m)
    s = run_ardupilot(SCENARIOS / "buoyed_channel.toml", tmp_path, binary=BINARY, speedup=5.0, duration_s=15.0,
                      first_instance=40, quiet=True)
    assert "failure" not in s["sitl"], s["sitl"]["failure"]
    for name in ("craft",):
        fence = s["sitl"]["ardupilot"]["fence"][name]
        assert fence["items"] == 7 and fence["read_back"] == 7 and fence["commands_equal"]
        assert fence["max_error_m"] < 0.02          # degE7 storage: about a centimetre
    log = (tmp_path / "craft.log").read_text()
    assert "fence: 4 zones from 7 items" in log, log   # downloaded by the companion from the firmware


@pytest.mark.slow   # two real-firmware runs of ~60-80 s wall each
def test_that_ardurover_alone_with_oa_dijkstra_and_our_companion_both_round_the_fenced_bay(tmp_path: Path):
    """The side-by-side of the README (static zones): the same fence, ArduRover alone in AUTO with its
    own planner (OA_TYPE 2, config/ardupilot/oa_dijkstra.parm) against our companion in GUIDED."""
    bay = SCENARIOS / "concave_bay.toml"
    oa = run_ardupilot(bay, tmp_path / "oa_dijkstra", binary=BINARY, speedup=8.0, first_instance=40, quiet=True,
                       companions=False, extra_parms=[CONFIG_DIR / "ardupilot" / "oa_dijkstra.parm"])
    ours = run_ardupilot(bay, tmp_path / "companion", binary=BINARY, speedup=8.0, first_instance=40, quiet=True)
    for s in (oa, ours):
        assert "failure" not in s["sitl"], s["sitl"]["failure"]
        assert s["sitl"]["ardupilot"]["fence"]["craft"]["commands_equal"]
        assert s["vessels"]["craft"]["arrived"]
        # The straight line (60 m) runs into the bay's back wall: arriving at all means going round it.
        assert s["vessels"]["craft"]["path_length_m"] > 80.0
    assert ours["sitl"]["ardupilot"]["takeovers"]["craft"] >= 1              # the companion steered it round
    assert sum(oa["sitl"]["ardupilot"]["takeovers"].values()) == 0         # AUTO all the way, no companion
