"""companion.geometry: the rotation's array form is rotate's, to the bit."""

import math

import numpy as np

from companion.geometry import body_to_ned, ned_to_body, rotate


def test_that_body_to_ned_is_rotate_as_an_array_to_the_bit():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        v = rng.normal(size=3) * rng.choice([1e-6, 1.0, 1e3])
        h = float(rng.uniform(-4.0 * math.pi, 4.0 * math.pi))
        got = body_to_ned(v, h)
        assert got.shape == (2,) and got.dtype == np.float64
        assert got.tolist() == list(rotate(float(v[0]), float(v[1]), h))
    assert body_to_ned([1, 0], 0.0).tolist() == [1.0, 0.0]           # any sequence, plain ints too
    assert body_to_ned(np.array([0.3, 0.0, 0.1]), np.float64(0.5)).tolist() == list(rotate(0.3, 0.0, 0.5))


def test_that_ned_to_body_undoes_body_to_ned():
    v = np.array([0.4, -0.2])
    back = ned_to_body(body_to_ned(v, 1.1), 1.1)
    assert np.allclose(back, v, atol=1e-15)
