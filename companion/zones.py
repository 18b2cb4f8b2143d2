"""Static zones: areas to stay out of (exclusion) or inside (inclusion), in local NED metres.

They come from ArduRover's fence (MISSION_TYPE_FENCE polygons and circles), charted hazards and
scenario files. A zone is a simple polygon (vertices (k, 2) [north, east]) or a circle. Its
boundary is what the guidance keeps the safety disc clear of: every boundary edge near the
vessel gives one half-plane of the avoidance QP, eq. 9 of the paper for a static obstacle
(v_j = 0) with the edge's nearest point in place of the obstacle's centre.

Frame: local NED, x north, y east. "Free side" is outside an exclusion zone and inside an
inclusion zone; a signed clearance is positive on the free side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

ZoneKind = Literal["exclusion", "inclusion"]
_EPS = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class Zone:
    """One zone. Exactly one of ``vertices_ned_m`` (k, 2) or (``center_ned_m`` (2,), ``radius_m``)."""

    kind: ZoneKind
    vertices_ned_m: np.ndarray | None = None
    center_ned_m: np.ndarray | None = None
    radius_m: float | None = None
    name: str = ""

    @property
    def is_circle(self) -> bool:
        return self.vertices_ned_m is None


def polygon_problem(vertices_ned_m: np.ndarray) -> str | None:
    """Why these vertices do not make a simple polygon, or None if they do."""
    v = np.asarray(vertices_ned_m, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2:
        return f"expected a list of [north, east] pairs, got shape {v.shape}"
    if len(v) >= 2 and np.allclose(v[0], v[-1]):
        v = v[:-1]  # a closed ring (GeoJSON style) repeats its first vertex
    if len(v) < 3:
        return f"a polygon needs at least 3 vertices, got {len(v)}"
    if not np.all(np.isfinite(v)):
        return "vertices must be finite numbers"
    if abs(signed_area_m2(v)) < _EPS:
        return "the polygon has zero area"
    a, b = v, np.roll(v, -1, axis=0)
    if np.any(np.hypot(*(b - a).T) < _EPS):
        return "the polygon repeats a vertex"
    k = len(v)
    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue  # neighbours through the closing edge
            if _segments_intersect(a[i], b[i], a[j], b[j]):
                return f"the polygon intersects itself (edges {i} and {j})"
    return None


def polygon_zone(kind: ZoneKind, vertices_ned_m, name: str = "") -> Zone:
    """A validated polygon zone; ValueError names what is wrong."""
    problem = polygon_problem(np.asarray(vertices_ned_m, dtype=float))
    if problem:
        raise ValueError(f"zone {name!r}: {problem}" if name else problem)
    v = np.asarray(vertices_ned_m, dtype=float)
    if np.allclose(v[0], v[-1]):
        v = v[:-1]
    v = v.copy()
    v.setflags(write=False)
    return Zone(kind=kind, vertices_ned_m=v, name=name)


def circle_zone(kind: ZoneKind, center_ned_m, radius_m: float, name: str = "") -> Zone:
    """A validated circular zone."""
    c = np.asarray(center_ned_m, dtype=float).reshape(2).copy()
    if not (math.isfinite(radius_m) and radius_m > 0.0) or not np.all(np.isfinite(c)):
        raise ValueError(f"zone {name!r}: a circle needs a finite centre and a radius > 0, got {radius_m}")
    c.setflags(write=False)
    return Zone(kind=kind, center_ned_m=c, radius_m=float(radius_m), name=name)


def signed_area_m2(vertices_ned_m: np.ndarray) -> float:
    """Shoelace area in the (north, east) plane: > 0 when the vertices turn north -> east -> ..."""
    x, y = vertices_ned_m[:, 0], vertices_ned_m[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def contains(zone: Zone, pos_ned_m: np.ndarray) -> bool:
    """Whether the point lies inside the zone's area (the boundary counts as inside)."""
    p = np.asarray(pos_ned_m, dtype=float)
    if zone.is_circle:
        return math.hypot(*(p - zone.center_ned_m)) <= zone.radius_m
    if _boundary_distance(zone, p)[0] < _EPS:
        return True
    v = zone.vertices_ned_m
    a, b = v, np.roll(v, -1, axis=0)
    crosses = (a[:, 1] > p[1]) != (b[:, 1] > p[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (p[1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(crosses & (p[0] < x_at)) % 2)


def clearance_m(zone: Zone, pos_ned_m: np.ndarray) -> float:
    """Signed distance from the point to the zone's boundary: > 0 on the free side, < 0 on the other."""
    p = np.asarray(pos_ned_m, dtype=float)
    dist = _boundary_distance(zone, p)[0]
    inside = contains(zone, p)
    free = (not inside) if zone.kind == "exclusion" else inside
    return dist if free else -dist


def zone_rows(zones: Sequence[Zone], own_pos_ned_m: np.ndarray, own_disc_radius_m: float, *,
              h_s: float, margin_m: float, range_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half-planes A V >= lo keeping the disc clear of every zone edge within ``range_m`` (eq. 9, v_j = 0).

    For the nearest point b of an edge, n is the unit normal towards the free side and the
    separation is Delta = c - R (c the point's clearance to that edge):
    Delta - m + h n . V >= 0. Returns (A (k, 2), lo (k,), clearance (k,) m of each row's edge).
    """
    p = np.asarray(own_pos_ned_m, dtype=float)
    rows_a, rows_lo, rows_c = [], [], []
    for zone in zones:
        for n, c in _edge_normals_and_clearances(zone, p):
            if c - own_disc_radius_m > range_m:
                continue
            rows_a.append(n)
            rows_lo.append((margin_m - (c - own_disc_radius_m)) / h_s)
            rows_c.append(c)
    if not rows_a:
        return np.empty((0, 2)), np.empty(0), np.empty(0)
    return np.array(rows_a), np.array(rows_lo), np.array(rows_c)


def _edge_normals_and_clearances(zone: Zone, p: np.ndarray):
    """(unit normal towards the free side, signed clearance) for each boundary edge of the zone."""
    if zone.is_circle:
        d = p - zone.center_ned_m
        r = math.hypot(*d)
        out = d / r if r > _EPS else np.array([1.0, 0.0])
        if zone.kind == "exclusion":
            yield out, r - zone.radius_m
        else:
            yield -out, zone.radius_m - r
        return
    inside = contains(zone, p)
    free_here = (not inside) if zone.kind == "exclusion" else inside
    v = zone.vertices_ned_m
    a, b = v, np.roll(v, -1, axis=0)
    # The polygon's outward edge normals, to orient a normal when the point sits on an edge.
    sign = 1.0 if signed_area_m2(v) > 0 else -1.0
    e = b - a
    outward = sign * np.column_stack([e[:, 1], -e[:, 0]]) / np.hypot(e[:, 0], e[:, 1])[:, None]
    free_dir = outward if zone.kind == "exclusion" else -outward
    near, dist = _nearest_on_edges(a, b, p)
    for i in range(len(a)):
        d = p - near[i]
        if dist[i] > _EPS:
            n = d / dist[i] if free_here else -d / dist[i]
        else:
            n = free_dir[i]
        yield n, (dist[i] if free_here else -dist[i])


def _nearest_on_edges(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = b - a
    ee = np.einsum("ij,ij->i", e, e)
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.maximum(ee, _EPS), 0.0, 1.0)
    near = a + t[:, None] * e
    return near, np.hypot(*(p - near).T)


def _boundary_distance(zone: Zone, p: np.ndarray) -> tuple[float, np.ndarray]:
    if zone.is_circle:
        d = p - zone.center_ned_m
        r = math.hypot(*d)
        u = d / r if r > _EPS else np.array([1.0, 0.0])
        return abs(r - zone.radius_m), zone.center_ned_m + zone.radius_m * u
    v = zone.vertices_ned_m
    near, dist = _nearest_on_edges(v, np.roll(v, -1, axis=0), p)
    i = int(np.argmin(dist))
    return float(dist[i]), near[i]


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _segments_intersect(p1, p2, q1, q2) -> bool:
    """Closed segments p1p2 and q1q2 share a point (touching counts)."""
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 != 0 and d2 != 0 and d3 != 0 and d4 != 0:
        return True

    def on(a, b, c, d):  # c on segment ab, given collinear (|d| tiny)
        return abs(d) < _EPS and min(a[0], b[0]) - _EPS <= c[0] <= max(a[0], b[0]) + _EPS \
            and min(a[1], b[1]) - _EPS <= c[1] <= max(a[1], b[1]) + _EPS

    return on(q1, q2, p1, d1) or on(q1, q2, p2, d2) or on(p1, p2, q1, d3) or on(p1, p2, q2, d4)


ZONE_IDENT_PREFIX = "zone:"


def is_zone_ident(ident: str) -> bool:
    """True for the ident of a zone edge made by :func:`zone_obstacles` (the guidance keeps clear of those first)."""
    return ident.startswith(ZONE_IDENT_PREFIX)


def zone_obstacles(zones: Sequence[Zone], own_pos_ned_m: np.ndarray, own_disc_radius_m: float,
                   range_m: float) -> list:
    """Every zone edge within ``range_m`` of the disc as a motionless Obstacle for the guidance.

    The obstacle sits on the edge's normal through the vessel, a distance L = max(c, 1 m) from it
    towards the boundary, with disc radius L - c (c the signed clearance to that edge). Its
    separation is then exactly c - R and its eq. 9 normal the edge's normal towards the free side,
    so eq. 9's row is :func:`zone_rows`' half-plane, and the supervisor's bands, the rule layer
    (a motionless contact gets no role) and the velocity-obstacle form all see the shore as they
    see a static obstacle. On the wrong side (c < 0) the normal still points to the free side.
    """
    from companion.obstacle import Obstacle  # a leaf too; imported here to keep zones free of it at load

    p = np.asarray(own_pos_ned_m, dtype=float)
    out = []
    for zi, zone in enumerate(zones):
        label = zone.name or f"zone{zi}"
        for ei, (n, c) in enumerate(_edge_normals_and_clearances(zone, p)):
            if c - own_disc_radius_m > range_m:
                continue
            L = max(c, 1.0)
            out.append(Obstacle(f"{ZONE_IDENT_PREFIX}{label}:{ei}", p - n * L, np.zeros(2), L - c, 0.0))
    return out


def min_clearance_m(zones: Sequence[Zone], pos_ned_m: np.ndarray) -> float:
    """Least signed clearance of a point over the zones (inf without zones)."""
    return min((clearance_m(z, pos_ned_m) for z in zones), default=math.inf)
