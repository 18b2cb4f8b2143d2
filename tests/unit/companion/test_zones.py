"""Zones: validation, containment and clearance against hand numbers and dense sampling."""


import numpy as np
import pytest

from companion.zones import circle_zone, clearance_m, contains, polygon_problem, polygon_zone, zone_rows

SQUARE = [[0, 0], [10, 0], [10, 10], [0, 10]]


def _boundary_samples(vertices, n=4000):
    v = np.asarray(vertices, float)
    pts = [a + t * (b - a) for a, b in zip(v, np.roll(v, -1, axis=0)) for t in np.linspace(0, 1, n // len(v))]
    return np.array(pts)


@pytest.mark.parametrize("vertices, words", [
    ([[0, 0], [1, 1]], "at least 3 vertices"),
    ([[0, 0], [10, 10], [10, 0], [0, 12]], "intersects itself"),
    ([[0, 0], [1, 0], [2, 0]], "zero area"),
    ([[0, 0], [5, 0], [5, 0], [0, 5]], "repeats a vertex"),
])
def test_that_a_bad_polygon_is_refused_with_its_reason(vertices, words):
    assert words in polygon_problem(np.array(vertices, float))
    with pytest.raises(ValueError, match=words):
        polygon_zone("exclusion", vertices, name="pier")


def test_that_a_closed_ring_and_either_orientation_are_accepted():
    assert polygon_problem(np.array(SQUARE + [SQUARE[0]], float)) is None
    assert polygon_zone("exclusion", SQUARE[::-1]).vertices_ned_m.shape == (4, 2)


def test_that_clearance_of_a_square_matches_hand_numbers():
    ex, inc = polygon_zone("exclusion", SQUARE), polygon_zone("inclusion", SQUARE)
    assert contains(ex, np.array([5.0, 5.0])) and not contains(ex, np.array([15.0, 5.0]))
    assert clearance_m(ex, np.array([5.0, 5.0])) == pytest.approx(-5.0)
    assert clearance_m(inc, np.array([5.0, 5.0])) == pytest.approx(5.0)
    assert clearance_m(ex, np.array([15.0, 5.0])) == pytest.approx(5.0)
    assert clearance_m(ex, np.array([13.0, 14.0])) == pytest.approx(5.0)   # 3-4-5 from corner (10, 10)
    assert clearance_m(inc, np.array([-3.0, 5.0])) == pytest.approx(-3.0)


def test_that_clearance_agrees_with_dense_boundary_sampling_for_a_concave_polygon():
    bay = [[0, 0], [20, 0], [20, 20], [15, 20], [15, 5], [5, 5], [5, 20], [0, 20]]   # a U
    zone = polygon_zone("exclusion", bay)
    samples = _boundary_samples(bay, 20000)
    rng = np.random.default_rng(3)
    for p in rng.uniform(-5, 25, size=(200, 2)):
        brute = np.min(np.hypot(*(samples - p).T))
        assert abs(clearance_m(zone, p)) == pytest.approx(brute, abs=0.02)
    assert clearance_m(zone, np.array([10.0, 12.0])) == pytest.approx(5.0)  # inside the bay: free
    assert clearance_m(zone, np.array([10.0, 2.0])) < 0                     # in the land


def test_that_a_circle_zone_gives_signed_clearance():
    buoy = circle_zone("exclusion", [0.0, 0.0], 2.0)
    assert clearance_m(buoy, np.array([3.0, 4.0])) == pytest.approx(3.0)
    assert clearance_m(buoy, np.array([1.0, 0.0])) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="radius"):
        circle_zone("exclusion", [0, 0], 0.0)


def test_that_an_edge_row_is_eq9_for_a_static_obstacle():
    """At (15, 5) beside the square's north edge (n = 10): Delta = 5 - R and n = (1, 0)."""
    ex = polygon_zone("exclusion", SQUARE)
    A, lo, c = zone_rows([ex], np.array([15.0, 5.0]), 1.0, h_s=6.0, margin_m=0.3, range_m=100.0)
    i = int(np.argmin(c))
    assert A[i] == pytest.approx([1.0, 0.0])
    assert lo[i] == pytest.approx((0.3 - (5.0 - 1.0)) / 6.0)
    # Each row keeps its edge's separation non-negative to first order: V = 0 satisfies all of them
    # when the disc is clear, and heading into the wall at lo/h is the limit.
    assert np.all(A @ np.zeros(2) >= lo)


def test_that_an_inclusion_row_points_inwards():
    inc = polygon_zone("inclusion", SQUARE)
    A, lo, c = zone_rows([inc], np.array([9.0, 5.0]), 0.5, h_s=6.0, margin_m=0.0, range_m=2.0)
    assert len(A) == 1 and A[0] == pytest.approx([-1.0, 0.0]) and c[0] == pytest.approx(1.0)
    assert lo[0] == pytest.approx(-(1.0 - 0.5) / 6.0)


def test_that_zone_obstacles_give_eq9_the_edge_half_plane():
    """The pseudo-obstacle's eq. 9 row equals zone_rows' row, on both sides of the boundary."""
    from companion.guidance.avoidance import constraint_rows
    from companion.zones import zone_obstacles

    ex = polygon_zone("exclusion", SQUARE)
    for pos in ([15.0, 5.0], [10.4, 5.0], [9.0, 5.0], [13.0, 14.0]):   # far, close, inside, off a corner
        p = np.array(pos)
        obs = zone_obstacles([ex], p, 1.0, range_m=100.0)
        A1, lo1 = constraint_rows(p, 1.0, obs, 6.0, 0.3)
        A2, lo2, _ = zone_rows([ex], p, 1.0, h_s=6.0, margin_m=0.3, range_m=100.0)
        assert np.allclose(A1, A2) and np.allclose(lo1, lo2)
        assert all(o.disc_radius_m >= 0 and np.all(o.vel_ned_mps == 0) for o in obs)
    inside = zone_obstacles([ex], np.array([9.0, 5.0]), 1.0, range_m=100.0)
    north = min(inside, key=lambda o: o.pos_ned_m[0] if o.pos_ned_m[1] == 5.0 else 1e9)
    # Inside the land by 1 m: eq. 8 separation -1 - R, and the normal points out, north.
    assert np.hypot(*(np.array([9.0, 5.0]) - north.pos_ned_m)) - 1.0 - north.disc_radius_m == pytest.approx(-2.0)


def _in_closed_boxes(p, boxes):
    return any(n0 - 1e-9 <= p[0] <= n1 + 1e-9 and e0 - 1e-9 <= p[1] <= e1 + 1e-9 for n0, n1, e0, e1 in boxes)


def _in_closed_triangle(p, tri):
    (a, b, c), p = np.asarray(tri, float), np.asarray(p, float)
    m = np.column_stack([b - a, c - a])
    s, t = np.linalg.solve(m, p - a)
    return bool(s >= -1e-9 and t >= -1e-9 and s + t <= 1.0 + 1e-9)


def test_that_containment_and_the_clearance_sign_agree_with_an_independent_rule_on_a_grid_through_the_vertices():
    """The U as the union of its three closed rectangles (spine e 0-5, arms n 0-5 and 15-20), and a slanted
    triangle by barycentric coordinates: on a 0.5 m grid that runs through every vertex's north and east (the
    ray-casting's ties) and over the edges (the boundary counts as inside). The clearance of an exclusion is
    negative exactly where the point is inside and off the boundary."""
    bay = polygon_zone("exclusion", [[0, 0], [20, 0], [20, 20], [15, 20], [15, 5], [5, 5], [5, 20], [0, 20]])
    boxes = [(0, 20, 0, 5), (0, 5, 0, 20), (15, 20, 0, 20)]
    tri_v = [[0.0, 0.0], [10.0, 2.0], [3.0, 9.0]]
    tri = polygon_zone("exclusion", tri_v)
    grid = np.arange(-2.0, 22.5, 0.5)
    inside_seen = 0
    for n in grid:
        for e in grid:
            p = np.array([n, e])
            for zone, truth in ((bay, _in_closed_boxes(p, boxes)), (tri, _in_closed_triangle(p, tri_v))):
                assert contains(zone, p) is truth, (zone.vertices_ned_m.tolist(), p)
                c = clearance_m(zone, p)
                assert (c < -1e-9) == (truth and abs(c) > 1e-9), (p, c)
                inside_seen += truth
    assert inside_seen > 800
    assert clearance_m(bay, np.array([2.0, 5.0])) == pytest.approx(-2.0)    # in the land, at a vertex's east


def test_that_the_boundary_of_a_circle_is_inside_and_its_rows_point_to_the_free_side():
    ex, inc = circle_zone("exclusion", [1.0, -2.0], 2.0), circle_zone("inclusion", [1.0, -2.0], 10.0)
    assert contains(ex, np.array([1.0, 0.0])) and not contains(ex, np.array([1.0, 1e-6]))
    # own disc R = 1 at centre + (3, 4): 5 m off; exclusion: free side outward, clearance 3; inclusion: inward, 5
    A, lo, c = zone_rows([ex, inc], np.array([4.0, 2.0]), 1.0, h_s=6.0, margin_m=0.3, range_m=100.0)
    assert np.allclose(A, [[0.6, 0.8], [-0.6, -0.8]]) and c.tolist() == pytest.approx([3.0, 5.0])
    assert lo.tolist() == pytest.approx([(0.3 - (3.0 - 1.0)) / 6.0, (0.3 - (5.0 - 1.0)) / 6.0])


@pytest.mark.parametrize("vertices", [SQUARE, SQUARE[::-1]], ids=["north-east-turning", "reversed"])
def test_that_a_point_on_an_edge_gets_that_edges_unit_normal_to_the_free_side(vertices):
    """On the north edge (n = 10) of the square, either orientation: the edge's own row has c = 0 and the
    unit normal north for an exclusion (out of the land), south for an inclusion (into the area)."""
    for kind, normal in (("exclusion", [1.0, 0.0]), ("inclusion", [-1.0, 0.0])):
        A, lo, c = zone_rows([polygon_zone(kind, vertices)], np.array([10.0, 5.0]), 1.0, h_s=6.0, margin_m=0.0,
                             range_m=100.0)
        i = int(np.argmin(np.abs(c)))
        assert c[i] == 0.0 and A[i].tolist() == pytest.approx(normal) and lo[i] == pytest.approx(1.0 / 6.0)
