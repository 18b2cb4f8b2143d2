"""companion.guidance.escape_kernel: the look-ahead's tracks and clearances compiled, against the numpy code.

Every comparison is bit for bit (int64 views): the kernels are the numpy code's operations in its order with the
same libm functions, the trig memo reuses only bit-identical angles and the hypot screen skips only times whose
separation provably cannot be the least, so nothing may round apart.
"""

import math

import numpy as np
import pytest

from companion.guidance import escape, escape_kernel
from companion.guidance.escape import (SPEED_FRACTIONS, Envelope, _track_clearances_numpy, _unicycle_tracks_numpy,
                                       escape_velocity, track_clearances_m, unicycle_tracks)
from companion.obstacle import Obstacle
from companion.zones import ZONE_IDENT_PREFIX

COMPILED_AT_IMPORT = escape.COMPILED
pytestmark = pytest.mark.skipif(not escape_kernel.libm_agrees(), reason="numpy's trig/hypot are not libm's here")


@pytest.fixture(autouse=True)
def _compiled(monkeypatch):
    """The kernels answer in every test (even if the import-time check turned them off: the tests say why)."""
    monkeypatch.setattr(escape, "COMPILED", True)


def test_that_the_import_time_check_passed_and_the_kernels_answer():
    assert escape._kernels_agree(scenes=20, seed=3)
    assert COMPILED_AT_IMPORT is True


def _bits(a):
    a = np.asarray(a, np.float64)
    return a.view(np.int64)


def _same(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a.shape == b.shape and np.array_equal(_bits(a), _bits(b))


def _escape_candidates(heading, top, extra=()):
    """escape_velocity's candidate set: courses every 7.5 deg x speed fractions, a stop, extras."""
    courses = np.radians(np.arange(0.0, 360.0, escape.COURSE_STEP_DEG))
    C, S = np.meshgrid(courses, np.array(SPEED_FRACTIONS) * top, indexing="ij")
    C, S = list(C.ravel()) + [heading], list(S.ravel()) + [0.0]
    for c, s in extra:
        C.append(c)
        S.append(s)
    C, S = np.array(C), np.array(S)
    return (C - heading + math.pi) % (2.0 * math.pi) - math.pi, S


def _scene(rng, i):
    env = Envelope(float(rng.uniform(0.05, 0.6)), float(rng.uniform(0.02, 0.5)), float(rng.uniform(0.2, 1.5)),
                   float(rng.choice([0.0, 0.5, 1.5])))
    heading = float(rng.choice([0.0, -0.0, math.pi, -math.pi, rng.uniform(-4.0, 4.0)]))
    speed = float(rng.choice([0.0, env.top_speed_mps, rng.uniform(0.0, 1.5)]))
    dt = float(rng.choice([0.5, 0.25, 1.0]))
    t = np.arange(0.0, float(rng.choice([0.0, dt, 10.0, 50.0])) + 1e-9, dt)
    if i % 3 == 0:
        P, S = _escape_candidates(heading, env.top_speed_mps, [(float(rng.uniform(-4, 4)), 0.3)])
        D = np.zeros(len(P))
    else:
        m = int(rng.integers(1, 60))
        P = rng.uniform(-math.pi, math.pi, m)
        P[rng.random(m) < 0.15] = rng.choice([0.0, -0.0, math.pi, -math.pi])
        S = rng.choice([0.0, speed, env.top_speed_mps, rng.uniform(0.0, 2.0)], m)
        D = rng.choice([0.0, 0.0, rng.uniform(0.0, 20.0)], m)
    pos = rng.choice([np.zeros(2), np.array([-0.0, 0.0]), rng.normal(0.0, 100.0, 2)])
    return pos, heading, speed, P, S, D, env, t


def test_that_the_compiled_tracks_are_the_numpy_tracks_bit_for_bit_on_random_scenes():
    rng = np.random.default_rng(14)
    sizes = set()
    for i in range(300):
        args = _scene(rng, i)
        want = _unicycle_tracks_numpy(*args)
        got = unicycle_tracks(*args)
        assert _same(got, want), (i, args)
        sizes.add(want.shape[1])
    assert {1, 2}.issubset(sizes) and max(sizes) > 100


def test_that_nan_and_infinite_inputs_come_out_as_numpys():
    t = np.arange(0.0, 5.0 + 1e-9, 0.5)
    env = Envelope(0.3, 0.1, 1.0, 1.5)
    P = np.array([0.5, math.nan, -0.2, math.inf, 0.0])
    S = np.array([1.0, 0.5, math.nan, 0.3, math.inf])
    D = np.array([0.0, 1.0, 0.0, math.nan, 2.0])
    with np.errstate(invalid="ignore"):
        want = _unicycle_tracks_numpy(np.array([1.0, 2.0]), 0.3, 0.4, P, S, D, env, t)
    got = unicycle_tracks(np.array([1.0, 2.0]), 0.3, 0.4, P, S, D, env, t)
    assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(want).any()
    ok = ~np.isnan(want)
    assert np.array_equal(_bits(got[ok]), _bits(want[ok]))


def test_that_the_trig_memo_computes_each_distinct_angle_once():
    """The escape's 147 candidates x 101 times take a few hundred cos/sin, not ~15k (and the bits stay)."""
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    P, S = _escape_candidates(0.4, 0.55)
    out = np.empty((len(P), len(t), 2))
    calls = escape_kernel.tracks(3.0, -2.0, 0.4, 0.3, P, S, np.zeros(len(P)), 0.3, 0.06, 1.5, t, 0.5, out)
    assert _same(out, _unicycle_tracks_numpy(np.array([3.0, -2.0]), 0.4, 0.3, P, S, np.zeros(len(P)),
                                             Envelope(0.3, 0.06, 0.55, 1.5), t))
    assert calls < 0.05 * len(P) * len(t)


def _obstacles(rng, n, zones=0):
    obs = [Obstacle(f"mmsi:{j}", rng.normal(0.0, 60.0, 2), rng.normal(0.0, 1.5, 2), float(rng.uniform(2.0, 9.0)),
                    1.5) for j in range(n)]
    for z in range(zones):
        obs.insert(int(rng.integers(0, len(obs) + 1)),
                   Obstacle(f"{ZONE_IDENT_PREFIX}{z}", rng.normal(0.0, 80.0, 2), np.zeros(2), 0.0, 0.0))
    return obs


def test_that_the_compiled_clearances_are_the_numpy_clearances_bit_for_bit():
    rng = np.random.default_rng(2917)
    for i in range(200):
        args = _scene(rng, i)
        tr = _unicycle_tracks_numpy(*args)
        t = args[-1]
        obs = _obstacles(rng, int(rng.integers(0, 5)), zones=int(rng.integers(0, 2)))
        for f in (None, 0, len(t) // 2, len(t) - 1):
            want = _track_clearances_numpy(tr, t, 3.5, obs, f)
            got = track_clearances_m(tr, t, 3.5, obs, f)
            assert _same(got[0], want[0]), (i, f)
            assert (f is None and got[1] is None and want[1] is None) or _same(got[1], want[1]), (i, f)


def test_that_near_ties_in_the_separation_are_not_screened_away():
    """A contact keeping station beside us (the distance equal to a few ulps at every time) and one whose
    least distance is a long flat valley: the screen must hand each such time to hypot, and the least stays."""
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    for i in range(50):
        v = rng.normal(0.0, 0.5, 2)
        p0 = rng.normal(0.0, 30.0, 2)
        tr = (p0 + v * t[:, None])[None].repeat(4, axis=0)
        tr[1] += rng.normal(0.0, 1e-13, tr[1].shape)           # ulp-level jitter around a constant distance
        tr[2] = tr[2] + np.array([1e-7, 0.0]) * np.cos(t)[:, None]
        tr[3] = tr[3] * (1.0 + 1e-15)
        off = rng.normal(0.0, 20.0, 2)
        obs = [Obstacle("mmsi:9", p0 + off, v, 3.0, 1.0), Obstacle("mmsi:8", p0 + off * 1.0000000001, v, 3.0, 1.0)]
        for f in (None, 50):
            want = _track_clearances_numpy(tr, t, 3.5, obs, f)
            got = track_clearances_m(tr, t, 3.5, obs, f)
            assert _same(got[0], want[0]) and (f is None or _same(got[1], want[1])), i


def test_that_the_screen_skips_most_hypots_and_a_nan_propagates():
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 50.0 + 1e-9, 0.5)
    P, S = _escape_candidates(0.0, 0.55)
    tr = _unicycle_tracks_numpy(np.zeros(2), 0.0, 0.3, P, S, np.zeros(len(P)), Envelope(0.3, 0.06, 0.55, 1.5), t)
    obs = _obstacles(rng, 3)
    w, lt = np.full(len(P), np.inf), np.full(len(P), np.inf)
    calls = escape_kernel.clearances(tr, t, 3.5, np.array([o.pos_ned_m for o in obs]),
                                     np.array([o.vel_ned_mps for o in obs]), np.array([o.disc_radius_m for o in obs]),
                                     50, w, lt)
    want = _track_clearances_numpy(tr, t, 3.5, obs, 50)
    assert _same(w, want[0]) and _same(lt, want[1])
    assert calls < 0.1 * tr.shape[0] * tr.shape[1] * len(obs)
    tr[5, 70, 1] = math.nan
    tr[9, 3, 0] = math.nan
    want = _track_clearances_numpy(tr, t, 3.5, obs, 50)
    got = track_clearances_m(tr, t, 3.5, obs, 50)
    assert np.isnan(want[0][[5, 9]]).all() and np.isnan(want[1][5]) and not np.isnan(want[1][9])
    assert np.array_equal(np.isnan(got[0]), np.isnan(want[0])) and np.array_equal(np.isnan(got[1]), np.isnan(want[1]))
    ok0, ok1 = ~np.isnan(want[0]), ~np.isnan(want[1])
    assert _same(got[0][ok0], want[0][ok0]) and _same(got[1][ok1], want[1][ok1])


def test_that_escape_velocity_chooses_the_same_bits_with_and_without_the_kernels(monkeypatch):
    rng = np.random.default_rng(1415)
    env = Envelope(0.3, 0.06, 0.55, 1.5)
    choices = []
    for i in range(60):
        obs = _obstacles(rng, int(rng.integers(1, 4)), zones=int(i % 7 == 0))
        kw = dict(env=env, horizon_s=50.0, clearance_m=3.0, hold_cost=0.05, hold_clearance_m=1.0,
                  hold_max_cpa_m=0.3, previous=rng.normal(0.0, 0.3, 2) if i % 2 else None,
                  terminal_s=50.0 if i % 3 else 0.0, terminal_obstacles=[o for o in obs if o.ident.startswith("mmsi")],
                  apart_later=bool(i % 4))
        args = (rng.normal(0.0, 0.4, 2), rng.normal(0.0, 20.0, 2), float(rng.uniform(-math.pi, math.pi)),
                rng.normal(0.0, 0.3, 2), 3.5, obs)
        monkeypatch.setattr(escape, "COMPILED", True)
        a = escape_velocity(*args, **kw)
        monkeypatch.setattr(escape, "COMPILED", False)
        b = escape_velocity(*args, **kw)
        assert _same(a.vel_ned_mps, b.vel_ned_mps) and _same(a.clearance_m, b.clearance_m) and a.safe == b.safe, i
        choices.append(a.safe)
    assert any(choices) and not all(choices)


def test_that_without_the_kernels_the_numpy_code_answers(monkeypatch):
    """The fallback (COMPILED False, as where numpy's trig is not libm's): the kernels are not called."""
    def boom(*a):
        raise AssertionError("kernel called")

    monkeypatch.setattr(escape, "COMPILED", False)
    monkeypatch.setattr(escape_kernel, "tracks", boom)
    monkeypatch.setattr(escape_kernel, "clearances", boom)
    t = np.arange(0.0, 10.0 + 1e-9, 0.5)
    tr = unicycle_tracks(np.zeros(2), 0.0, 0.5, np.array([0.3]), np.array([0.5]), np.zeros(1), Envelope(0.3, 0.1, 1.0), t)
    c = track_clearances_m(tr, t, 3.5, [Obstacle("mmsi:1", np.array([5.0, 0.0]), np.zeros(2), 3.0, 1.0)], 10)
    assert _same(tr, _unicycle_tracks_numpy(np.zeros(2), 0.0, 0.5, np.array([0.3]), np.array([0.5]), np.zeros(1),
                                            Envelope(0.3, 0.1, 1.0), t))
    assert c[0][0] < 0.0 and c[1][0] >= c[0][0]


def test_that_the_self_check_fails_against_trig_or_hypot_other_than_libms():
    """The fallback's trigger: numpy functions rounding otherwise (as a SIMD variant may) fail the check."""
    def cos_ulp_off(x):
        c = np.cos(x)
        return np.where(np.abs(x * 1e4) % 97 < 1, np.nextafter(c, np.inf), c)

    def sin_ulp_off(x):
        s = np.sin(x)
        return np.where(np.arange(len(x)) == len(x) // 2, np.nextafter(s, -np.inf), s)

    assert escape_kernel.libm_agrees()
    assert not escape_kernel.libm_agrees(cos=cos_ulp_off)
    assert not escape_kernel.libm_agrees(sin=sin_ulp_off)
    assert not escape_kernel.libm_agrees(hypot=lambda x, y: np.hypot(x, y) * (1.0 + 2.0 ** -52))
    assert escape._kernels_agree()
