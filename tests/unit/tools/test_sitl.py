"""tools.sitl's pure parts (the processes are tested in tests/integration/test_sitl*.py)."""

from __future__ import annotations

import pytest

from tools.sitl import delays_from_release


def test_that_a_held_start_is_not_counted_as_delay():
    # own arrived at 475.4 s of simulated time after a 245.3 s hold; undisturbed it takes 162.0 s
    colav = {"routes": {"own": {"route_m": 64.0, "path_ratio": 1.2, "delay_s": 475.4 - 162.0},
                        "ts9": {"route_m": 10.0, "path_ratio": None, "delay_s": None}},
             "rule_8": {"judged": 1, "compliant": 1, "rate": 1.0}}
    out = delays_from_release(colav, 245.3)
    assert out["routes"]["own"]["delay_s"] == pytest.approx(475.4 - 245.3 - 162.0)
    assert out["routes"]["ts9"]["delay_s"] is None          # did not arrive: still no delay
    assert out["routes"]["own"]["path_ratio"] == 1.2 and out["rule_8"] == colav["rule_8"]
    assert colav["routes"]["own"]["delay_s"] == pytest.approx(313.4)    # the input is left as it was


@pytest.mark.parametrize("released", [None, 0.0])
def test_that_without_a_hold_the_delays_are_unchanged(released):
    colav = {"routes": {"own": {"delay_s": 12.5}}}
    assert delays_from_release(colav, released) == colav
