"""The look-ahead escape's tracks and clearances compiled, bit for bit those of its numpy code (issue 14).

companion/guidance/escape.py scores ~147 candidate manoeuvres over 101 times against each contact: in numpy,
~15k cos/sin and ~15k hypots per contact per call, and more array passes than arithmetic. Here:

- :func:`tracks` is ``escape._unicycle_tracks_numpy`` element for element (same operations in the same order,
  numpy's clip/minimum/sign semantics, the cumulative sum sequential as ``np.cumsum`` is), with each cos/sin
  taken once per distinct angle: an angle bit-identical to one already computed (the candidate's own last one:
  the course once the turn is done; or, per turn direction and time, another candidate's: every candidate
  turning the same way has the same heading until its turn ends) reuses that cos/sin. A memo, so the same bits.
- :func:`clearances` is the contact branch of ``escape._track_clearances_numpy`` (least of hypot(rel) - radii
  over the times, per candidate), calling hypot only where its value can be the least: a squared distance
  above (least so far + radii)^2 by a 1e-6 relative margin (far more than the few ulps between sqrt(x*x + y*y)
  and hypot) skips it (it cannot lower a minimum, and a minimum does not depend on the order it is taken in).
  NaN propagates as numpy's min does.

Both use libm's cos, sin and hypot (numba's math.cos/sin/hypot; no fastmath, so no contraction or reassociation).
The numpy code's np.cos/np.sin/np.hypot are libm's only where numpy takes no SIMD variant of its own (numpy may,
e.g. float64 sin/cos on AVX-512): :data:`EXACT` is an import-time check that they give libm's bits here, on
arrays, and that both kernels reproduce the numpy code on random scenes. escape.py uses the kernels only when
it holds. Tests: tests/unit/companion/guidance/test_escape_kernel.py.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_MARGIN = 1.0 + 1e-6       # relative margin of the hypot screen (libm's hypot is within an ulp: ~1e-16)
_D2_MIN, _D2_MAX = 1e-250, 1e250   # squared distances where the screen holds (no underflow, no overflow)


@numba.njit(cache=True)
def _same(a, b):  # pragma: no cover (compiled)
    """a and b the same bits (a NaN never: it is recomputed)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@numba.njit(cache=True)
def _sign(x):  # pragma: no cover (compiled)
    """np.sign for a float: 1, -1, 0 (for either zero), NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@numba.njit(cache=True)
def _maximum(a, b):  # pragma: no cover (compiled)
    """np.maximum (NaN-propagating)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True)
def _minimum(a, b):  # pragma: no cover (compiled)
    """np.minimum (NaN-propagating)."""
    return a if (a <= b or a != a) else b


@numba.njit(cache=True)
def tracks(px, py, heading, speed, P, S, D, turn_rate, accel, lag, t, dt, out):  # pragma: no cover (compiled)
    """escape._unicycle_tracks_numpy into out (M, K, 2): P, S, D (M,) course change, target speed, delay; t (K,);
    dt its first step (0 for one time). Returns the number of cos/sin evaluations (the memo's misses)."""
    M = P.shape[0]
    K = t.shape[0]
    memo_psi = np.full((3, K), np.nan)      # per turn direction (sign class) and time: the last angle, cos, sin
    memo_c = np.empty((3, K))
    memo_s = np.empty((3, K))
    calls = 0
    for m in range(M):
        sp = _sign(P[m])
        ap = abs(P[m])
        dS = S[m] - speed
        ss = _sign(dS)
        adS = abs(dS)
        cls = 1 if sp == 0.0 else (2 if sp > 0.0 else 0)
        last_psi = np.nan
        last_c = 0.0
        last_s = 0.0
        cx = 0.0
        cy = 0.0
        vx0 = 0.0
        vy0 = 0.0
        for k in range(K):
            tm = _maximum((t[k] - D[m]) - lag, 0.0)
            psi = heading + sp * _minimum(turn_rate * tm, ap)
            u = speed + ss * _minimum(accel * tm, adS)
            if _same(psi, last_psi):
                c, s = last_c, last_s
            elif _same(psi, memo_psi[cls, k]):
                c, s = memo_c[cls, k], memo_s[cls, k]
            else:
                c, s = math.cos(psi), math.sin(psi)
                calls += 1
                memo_psi[cls, k] = psi
                memo_c[cls, k] = c
                memo_s[cls, k] = s
            last_psi, last_c, last_s = psi, c, s
            vx = u * c
            vy = u * s
            if k == 0:
                out[m, 0, 0] = px
                out[m, 0, 1] = py
            else:
                ix = 0.5 * (vx + vx0) * dt
                iy = 0.5 * (vy + vy0) * dt
                if k == 1:                  # np.cumsum starts from its first term (not 0.0 + it: -0.0 stays)
                    cx, cy = ix, iy
                else:
                    cx += ix
                    cy += iy
                out[m, k, 0] = px + cx
                out[m, k, 1] = py + cy
            vx0, vy0 = vx, vy
    return calls


@numba.njit(cache=True)
def _skip_above(thr, radii):  # pragma: no cover (compiled)
    """A squared distance above this has hypot - radii >= thr (so it cannot lower a least thr): ((thr + radii)
    (1 + 1e-6))^2, at least _D2_MIN; inf (skip nothing) unless thr + radii > 0. With q = fl(x*x + y*y) > it,
    |(x, y)| > (thr + radii)(1 + 0.9e-6), and libm's hypot, within a few ulps, is above thr + radii: fl(hypot -
    radii) >= thr (rounding is monotone)."""
    T = thr + radii
    if not T > 0.0:
        return np.inf
    T *= _MARGIN
    return max(T * T, _D2_MIN)


@numba.njit(cache=True)
def _fold(tr, m, t, ox, oy, vx, vy, radii, k0, k1, thr, d2):  # pragma: no cover (compiled)
    """Least of hypot(rel) - radii over k in [k0, k1) of track m against one contact, no larger than thr (thr
    itself when none is below; NaN if any is NaN): hypot first at the least squared distance, then only where
    the squared distance is not provably above the least so far (:func:`_skip_above`). Returns (least, hypot
    calls)."""
    if k1 <= k0:
        return thr, 0
    kb = k0
    best = np.inf
    for k in range(k0, k1):
        rx = tr[m, k, 0] - (ox + vx * t[k])
        ry = tr[m, k, 1] - (oy + vy * t[k])
        q = rx * rx + ry * ry
        d2[k] = q
        if q < best:
            best = q
            kb = k
    calls = 0
    nan = thr != thr
    above = _skip_above(thr, radii)
    for i in range(k0 - 1, k1):
        k = kb if i < k0 else i
        if i >= k0 and k == kb:
            continue
        q = d2[k]
        if above < q < _D2_MAX:     # (never while thr is NaN: above is inf)
            continue
        rx = tr[m, k, 0] - (ox + vx * t[k])
        ry = tr[m, k, 1] - (oy + vy * t[k])
        sep = math.hypot(rx, ry) - radii
        calls += 1
        if sep != sep:
            nan = True
            thr = sep
            above = np.inf
        elif not nan and sep < thr:
            thr = sep
            above = _skip_above(thr, radii)
    return thr, calls


@numba.njit(cache=True)
def clearances(tr, t, own_radius, obs_pos, obs_vel, obs_radius, from_index, worst, later):  # pragma: no cover
    """escape._track_clearances_numpy's contact branch, folded into worst (M,) (all times) and, with
    from_index >= 0, later (M,) (times from_index on; 0 <= from_index < K), in place; worst <= later on entry
    (a least over all times is never above one over some: the later times' least bounds both). Returns the
    hypot calls."""
    M = tr.shape[0]
    K = t.shape[0]
    d2 = np.empty(K)
    calls = 0
    f = from_index if from_index >= 0 else K
    for m in range(M):
        w = worst[m]
        lt = later[m] if from_index >= 0 else np.inf
        for j in range(obs_pos.shape[0]):
            radii = own_radius + obs_radius[j]
            ox, oy, vx, vy = obs_pos[j, 0], obs_pos[j, 1], obs_vel[j, 0], obs_vel[j, 1]
            if f < K:      # the later times first, against the later least (never below the overall one)
                lt, c = _fold(tr, m, t, ox, oy, vx, vy, radii, f, K, lt, d2)
                calls += c
                w = _minimum(w, lt)
            if f > 0:
                w, c = _fold(tr, m, t, ox, oy, vx, vy, radii, 0, f, w, d2)
                calls += c
        worst[m] = w
        if from_index >= 0:
            later[m] = lt
    return calls


@numba.njit(cache=True)
def _trig_many(x, c, s):  # pragma: no cover (compiled)
    for i in range(x.shape[0]):
        c[i] = math.cos(x[i])
        s[i] = math.sin(x[i])


@numba.njit(cache=True)
def _hypot_many(x, y, h):  # pragma: no cover (compiled)
    for i in range(x.shape[0]):
        h[i] = math.hypot(x[i], y[i])


def _bits_equal(a, b) -> bool:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))


def libm_agrees(n: int = 20_000, seed: int = 14, cos=np.cos, sin=np.sin, hypot=np.hypot) -> bool:
    """numpy's np.cos, np.sin (on contiguous and strided arrays) and np.hypot (or the array functions given)
    give the kernels' (libm's) bits on n random angles (the look-ahead's headings, and wide ones) and n pairs
    (the look-ahead's distances, wide)."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-2.0 * math.pi, 2.0 * math.pi, n // 2), rng.uniform(-1e4, 1e4, n // 4),
                        rng.normal(0.0, 1.0, n // 4) * 10.0 ** rng.integers(-300, 300, n // 4),
                        [0.0, -0.0, math.pi, -math.pi, 0.5 * math.pi, 1e-310]])
    c, s = np.empty_like(x), np.empty_like(x)
    _trig_many(x, c, s)
    if not (_bits_equal(cos(x), c) and _bits_equal(sin(x), s)):
        return False
    if not (_bits_equal(cos(x[::3]), c[::3]) and _bits_equal(sin(x[1::2]), s[1::2])):
        return False
    if not all(_bits_equal(cos(x[i:i + 101]), c[i:i + 101]) and _bits_equal(sin(x[i:i + 101]), s[i:i + 101])
               for i in range(0, 64)):   # short arrays at every alignment
        return False
    hx = np.concatenate([rng.uniform(-200.0, 200.0, n), rng.normal(0.0, 1.0, n // 4) * 10.0 ** rng.integers(-300, 300, n // 4)])
    hy = np.concatenate([rng.uniform(-200.0, 200.0, n), rng.normal(0.0, 1.0, n // 4) * 10.0 ** rng.integers(-300, 300, n // 4)])
    h = np.empty_like(hx)
    _hypot_many(hx, hy, h)
    return _bits_equal(hypot(hx, hy), h)
