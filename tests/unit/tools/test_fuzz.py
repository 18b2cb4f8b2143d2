"""tools.fuzz's in-process pilot target: the adversarial table really is adversarial, and the pilot survives it."""

import math
import random

from tools.fuzz import adversarial_obstacles, fuzz_pilot


def test_that_the_adversarial_table_puts_contacts_on_our_hull_and_keeps_some_idents_from_step_to_step():
    rng = random.Random(3)
    first = adversarial_obstacles(rng, 32)
    second = adversarial_obstacles(rng, 32, [ob.ident for ob in first])
    assert len(first) == len(second) == 32
    assert sum(math.hypot(*ob.pos_ned_m) < 3.5 + ob.disc_radius_m for ob in first) >= 16   # discs overlapping ours
    assert any(math.hypot(*ob.vel_ned_mps) > 10.0 for ob in first + second)
    kept = {ob.ident for ob in first} & {ob.ident for ob in second}
    assert 8 <= len(kept) < 32


def test_that_the_pilot_fuzz_runs_every_step_in_the_emergency_band_without_an_exception():
    res = fuzz_pilot(15, seed=5)
    assert res["crashes"] == 0, res["crash_details"]
    assert res["modes"] == {"emergency": 15}
    assert res["cycle_us_during"]["n"] == res["cycle_us_before"]["n"] == 15
