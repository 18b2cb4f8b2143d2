"""companion.exact_hypot: CPython's math.hypot to the bit in numba, and the self-check that guards its use."""

import math

import numba
import numpy as np
import pytest

from companion import exact_hypot
from companion.exact_hypot import check_pairs, hypot, mismatches, self_check


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


@pytest.mark.skipif(not exact_hypot.EXACT, reason="this interpreter's math.hypot is not CPython 3.10/3.11's")
def test_that_the_kernel_gives_math_hypots_bits_on_a_million_pairs_over_every_magnitude():
    xs, ys = check_pairs(1_000_000, seed=2026)
    got = np.empty_like(xs)
    exact_hypot.hypot_many(xs, ys, got)
    want = np.array([math.hypot(x, y) for x, y in zip(xs.tolist(), ys.tolist())])
    nan = np.isnan(want)
    assert np.array_equal(np.isnan(got), nan)
    assert np.array_equal(_bits(got[~nan]), _bits(want[~nan]))
    assert len(xs) > 1_000_000 and np.isinf(want).any() and (want == 0.0).any()


@pytest.mark.skipif(not exact_hypot.EXACT, reason="this interpreter's math.hypot is not CPython 3.10/3.11's")
def test_that_special_values_and_subnormals_come_out_as_math_hypots():
    vals = [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, 1e-310, -3e-320, 2.2250738585072014e-308,
            1.7976931348623157e308, 1e308, 3.0, -4.0]
    for x in vals:
        for y in vals:
            got, want = hypot(x, y), math.hypot(x, y)
            assert (math.isnan(got) and math.isnan(want)) or _bits(got) == _bits(want), (x, y, got, want)
    assert hypot(3.0, 4.0) == 5.0 and hypot(-0.0, -0.0) == 0.0 and math.copysign(1.0, hypot(-0.0, -0.0)) == 1.0
    assert hypot(1e308, 1e308) == math.hypot(1e308, 1e308) and hypot(math.nan, math.inf) == math.inf


@pytest.mark.skipif(not exact_hypot.EXACT, reason="this interpreter's math.hypot is not CPython 3.10/3.11's")
def test_that_libms_hypot_differs_where_the_kernel_does_not():
    """The reason for the kernel: numba's math.hypot (libm) is not CPython's on the same pairs."""
    @numba.njit
    def libm_hypot(x, y):
        return math.hypot(x, y)

    assert mismatches(libm_hypot) > 100      # 434 of the 100 529 check pairs here
    assert mismatches(math.hypot) == 0


def test_that_the_self_check_fails_against_another_hypot():
    """The fallback's trigger: a math.hypot that rounds otherwise (as CPython 3.12's may) fails the check."""
    def one_ulp_up_sometimes(x, y):
        h = math.hypot(x, y)
        return math.nextafter(h, math.inf) if math.isfinite(h) and h > 0.0 and int(abs(x) * 1e6) % 97 == 0 else h

    assert not self_check(one_ulp_up_sometimes)
    assert not self_check(lambda x, y: math.sqrt(x * x + y * y))
    assert self_check(math.hypot) is exact_hypot.EXACT


def test_that_a_reference_that_raises_fails_the_check_instead_of_the_import():
    def broken(x, y):
        raise OverflowError("no")

    assert self_check(broken) is False
