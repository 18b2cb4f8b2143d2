"""``math.hypot(x, y)`` to the bit, for numba kernels (issue 14).

CPython does not call the C library's hypot: ``math.hypot`` is its own ``vector_norm`` (Modules/mathmodule.c),
which scales by a power of two taken from the larger magnitude (frexp/ldexp), squares exactly (Veltkamp-Dekker
splitting), sums the squares with compensation and corrects the square root once. libm's hypot, the one numba's
``math.hypot`` and numpy's ``np.hypot`` call, rounds 1 ulp apart from it in up to ~0.6 % of pairs, which is why
the step's compiled kernels hand decisions near a hypot threshold back to Python. :func:`hypot` is CPython
3.10/3.11's vector_norm for two coordinates, operation for operation (no fused multiply-add: numba's default
``fastmath=False`` keeps LLVM from contracting), so a kernel that uses it computes what the Python code computes.

CPython 3.12 changed the algorithm (an fma-based square, two fraction accumulators), so :data:`EXACT` says
whether this interpreter's ``math.hypot`` is the one coded here: :func:`self_check` compares the two on random
pairs over the whole exponent range, pairs of the step's magnitudes, and every pair of special values (zeros,
infinities, NaN, subnormals, the extremes), bit for bit. Callers take their compiled path only when it holds,
and today's Python code otherwise. Tests: tests/unit/companion/test_exact_hypot.py.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_T27 = 134217729.0   # 2**27 + 1: Veltkamp-Dekker split into 26 + 27 bits


@numba.njit(cache=True)
def hypot(x, y):  # pragma: no cover (compiled)
    """CPython 3.11's ``math.hypot(x, y)``: math_hypot_impl's max and NaN scan, then vector_norm (n = 2)."""
    a, b = abs(x), abs(y)
    mx = 0.0
    if a > mx:
        mx = a
    if b > mx:
        mx = b
    if math.isinf(mx):
        return mx
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if mx == 0.0:
        return mx
    _m, max_e = math.frexp(mx)
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    if max_e >= -1023:
        scale = math.ldexp(1.0, -max_e)
        for k in range(2):
            v = (a if k == 0 else b) * scale
            t = v * _T27
            hi = t - (t - v)
            lo = v - hi
            v = hi * hi
            oldcsum = csum
            csum += v
            frac1 += (oldcsum - csum) + v
            v = 2.0 * hi * lo
            oldcsum = csum
            csum += v
            frac2 += (oldcsum - csum) + v
            frac3 += lo * lo
        h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
        v = h
        t = v * _T27
        hi = t - (t - v)
        lo = v - hi
        v = -hi * hi
        oldcsum = csum
        csum += v
        frac1 += (oldcsum - csum) + v
        v = -2.0 * hi * lo
        oldcsum = csum
        csum += v
        frac2 += (oldcsum - csum) + v
        v = -lo * lo
        oldcsum = csum
        csum += v
        frac3 += (oldcsum - csum) + v
        v = csum - 1.0 + (frac1 + frac2 + frac3)
        return (h + v / (2.0 * h)) / scale
    # max_e < -1023 (both subnormal and tiny): ldexp(1.0, -max_e) would overflow; divide by the max instead
    for k in range(2):
        v = (a if k == 0 else b) / mx
        v = v * v
        oldcsum = csum
        csum += v
        frac1 += (oldcsum - csum) + v
    return mx * math.sqrt(csum - 1.0 + frac1)


@numba.njit(cache=True)
def hypot_many(xs, ys, out):  # pragma: no cover (compiled)
    """out[i] = hypot(xs[i], ys[i]) (the self-check's loop)."""
    for i in range(xs.shape[0]):
        out[i] = hypot(xs[i], ys[i])


SPECIAL = (0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, -5e-324, 2.2250738585072014e-308 / 3.0,
           2.2250738585072014e-308, -2.2250738585072014e-308, 1e-300, 1.0, -1.0, 0.5, 3.0, 4.0, 1e-9, 1e16, 1e300,
           1.7976931348623157e308, -1.7976931348623157e308, 2.0 ** 512, 2.0 ** -537)


def check_pairs(n_random: int = 100_000, seed: int = 14) -> tuple[np.ndarray, np.ndarray]:
    """The self-check's pairs: every ordered pair of SPECIAL, random bit patterns over the whole exponent
    range (finite), pairs of the step's magnitudes (metres and m/s, |x| < 1e3, down to 1e-12), and pairs
    near a tie (y within a few ulps of x, or tiny beside x)."""
    rng = np.random.default_rng(seed)
    sx, sy = np.meshgrid(np.array(SPECIAL), np.array(SPECIAL))
    q = n_random // 4
    bits = rng.integers(0, 2 ** 63 - 2 ** 52, size=(2, q), dtype=np.int64)   # every finite magnitude, below inf
    wide = bits.view(np.float64) * rng.choice((-1.0, 1.0), size=(2, q))
    step = rng.uniform(-1.0, 1.0, (2, q)) * 10.0 ** rng.uniform(-12.0, 3.0, (2, q))
    near_x = rng.uniform(-50.0, 50.0, q)
    near_y = near_x * (1.0 + rng.integers(-8, 9, q) * 2.0 ** -52)
    far_x = rng.uniform(-50.0, 50.0, q)
    far_y = far_x * 10.0 ** rng.uniform(-20.0, -6.0, q)
    xs = np.concatenate([sx.ravel(), wide[0], step[0], near_x, far_x])
    ys = np.concatenate([sy.ravel(), wide[1], step[1], near_y, far_y])
    return xs, ys


def mismatches(reference=math.hypot, n_random: int = 100_000, seed: int = 14) -> int:
    """How many of :func:`check_pairs` :func:`hypot` gives other bits for than ``reference`` (NaN: any NaN)."""
    xs, ys = check_pairs(n_random, seed)
    got = np.empty_like(xs)
    hypot_many(xs, ys, got)
    want = np.array([reference(x, y) for x, y in zip(xs.tolist(), ys.tolist())], dtype=np.float64)
    same = (got.view(np.int64) == want.view(np.int64)) | (np.isnan(got) & np.isnan(want))
    return int(np.count_nonzero(~same))


def self_check(reference=math.hypot) -> bool:
    """True when :func:`hypot` gives ``reference``'s bits (this interpreter's math.hypot) on every check pair."""
    try:
        return mismatches(reference) == 0
    except Exception:   # a kernel that does not compile or run here: the Python code answers
        return False


EXACT: bool = self_check()
"""Whether the compiled paths built on :func:`hypot` may replace the Python code (checked once, at import)."""
