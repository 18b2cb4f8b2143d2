"""tools.run_scenario.run: the collector's freeze (the speed cuts' bits are guarded by the fast-vs-reference tests
beside each cut, not by a digest pinned to one platform's libm)."""

import gc

from companion.scenario import load_scenario
from companion.settings import load_settings
from tools.run_scenario import run


def test_that_the_run_freezes_the_heap_before_it_for_its_length_only_and_leaves_a_callers_freeze():
    scenario, settings = load_scenario("config/scenarios/head_on.toml"), load_settings()
    seen = []
    assert gc.get_freeze_count() == 0
    run(scenario, settings, progress=lambda t: seen.append(gc.get_freeze_count()))
    assert seen and min(seen) > 0 and gc.get_freeze_count() == 0
    gc.freeze()   # a caller's own: neither added to nor undone
    try:
        mine = gc.get_freeze_count()
        seen.clear()
        run(scenario, settings, progress=lambda t: seen.append(gc.get_freeze_count()))
        # (the count is of live frozen objects: some die meanwhile, none are added)
        assert seen and max(seen) <= mine and 0 < gc.get_freeze_count() <= mine
    finally:
        gc.unfreeze()
