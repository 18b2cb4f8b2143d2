"""The compiled twins of guidance code give the same numbers as the Python they stand in for.

The Python functions are the definitions (readable, tested by the rule tests); the numba kernels
are their hot-path copies. Equality is exact (==), not approximate: a 1-ulp difference in hypot is
handed back to Python by the kernel (a tie), so no decision differs.
"""

import math

import numpy as np

from companion.guidance import colregs
from companion.guidance.colregs import ColregsSettings, _alteration_rad, _alteration_rad_python, _clears_code


def _grid(settings):
    lo, hi, step = (math.radians(a) for a in (settings.min_alteration_deg, settings.max_alteration_deg,
                                              settings.alteration_step_deg))
    return lo, hi, step, int(math.floor((hi - lo) / step + 1e-9))


def test_that_the_compiled_alteration_search_equals_the_python_one_on_random_encounters():
    rng = np.random.default_rng(11)
    settings = ColregsSettings()
    lo, hi, step, n = _grid(settings)
    seen = set()
    for _ in range(3000):
        U = rng.uniform(-0.5, 0.5, 2)
        own = rng.uniform(-5, 5, 2)
        other = own + rng.uniform(-40, 40, 2)
        vel = rng.uniform(-1.2, 1.2, 2)
        radii = rng.uniform(4.0, 9.0)
        side = int(rng.choice([-1, 1]))
        astern = bool(rng.integers(2))
        got = _alteration_rad(settings, U, own, other, vel, radii, side, astern)
        want = _alteration_rad_python(settings, U, own, other, vel, radii, side, astern, lo, hi, step, n)
        assert got == want
        seen.add("min" if abs(want) == lo else "max" if abs(want) == hi else "refined")
    assert seen == {"min", "max", "refined"}  # the three exits of the search were all exercised


def test_that_a_clearance_tie_is_handed_back_to_python():
    settings = ColregsSettings()
    # own at rest, the other 10 m north and exactly radii + clearance east, crossing westward: the CPA
    # clearance is risk_clearance_m to the bit
    radii = 7.0
    e0 = radii + settings.risk_clearance_m
    assert _clears_code(0.0, 0.0, 0.0, 10.0, e0, 0.0, 0.0, 10.0, e0, -1.0, 0.0, radii, False,
                        settings.risk_tcpa_s, settings.risk_clearance_m) == -1
    assert _clears_code(0.0, 0.0, 0.0, 10.0, e0 + 0.01, 0.0, 0.0, 10.0, e0 + 0.01, -1.0, 0.0, radii, False,
                        settings.risk_tcpa_s, settings.risk_clearance_m) == 1
    assert _clears_code(0.0, 0.0, 0.0, 10.0, e0 - 0.01, 0.0, 0.0, 10.0, e0 - 0.01, -1.0, 0.0, radii, False,
                        settings.risk_tcpa_s, settings.risk_clearance_m) == 0
    lo, hi, step, n = _grid(settings)
    U, own, other, vel = np.zeros(2), np.zeros(2), np.array([10.0, e0]), np.array([-1.0, 0.0])
    assert colregs._alteration_search(0.0, 0.0, 0.0, 0.0, 10.0, e0, -1.0, 0.0, radii, 1, False, lo, hi, step, n,
                                      settings.risk_tcpa_s, settings.risk_clearance_m, 6)[1] is False
    assert _alteration_rad(settings, U, own, other, vel, radii, 1, False) == _alteration_rad_python(
        settings, U, own, other, vel, radii, 1, False, lo, hi, step, n)
