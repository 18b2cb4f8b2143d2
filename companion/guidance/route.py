"""A global route around static zones: a visibility graph searched with A*.

The paper's method is reactive, so a concave shore or a bay between start and target traps it.
The route gives the pilot's desired velocity U a corner to head for instead of the target itself.

Construction (exact for the clearance it promises): every boundary corner that bulges into the
free side gets nodes on a polygon circumscribing the arc of radius ``clearance_m`` around it
(so a chord between two nodes never comes closer than ``clearance_m`` to that corner); exclusion
circles get a circumscribed ring. An edge of the graph is kept only if the segment keeps at least
``clearance_m`` from every zone boundary and stays on the free side. A* (Euclidean heuristic,
admissible) then gives the shortest such path over the graph. Like ArduRover's OA Dijkstra, it
is shortest over its graph, not over the plane: corners are rounded by a polygon of
``arc_step_deg`` steps.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.zones import Zone, clearance_m, signed_area_m2

_TOL = 1e-6
# Share of its clearance a followed leg may lose before the route is planned again, measured from
# the clearance the leg had when it was accepted (capped at the route's clearance): a leg from a
# vessel already pushed near the shore is held to what it had then, not to the full clearance.
# Heading for a corner past one within the switch radius cuts the rounded corner (the arc's chord),
# some tenths of a metre: without the slack every control step replanned there (~0.1 s each, which
# over MAVLink left the autopilot on a stale course). Measured against the full clearance, a vessel
# pushed along the shore inside it replanned every few steps (114 replans in 800 steps, 0.04 m a
# step, 3 m off a square with 4.5 m clearance); measured from the acceptance, a handful.
LEG_SLACK = 0.25


@dataclass(frozen=True, slots=True, eq=False)
class Route:
    """waypoints_ned_m (n, 2) from start to goal; found False if no path keeps the clearance."""

    waypoints_ned_m: np.ndarray
    length_m: float
    found: bool
    nodes: int = 0


def plan_route(start_ned_m, goal_ned_m, zones: Sequence[Zone], clearance_m_: float, *,
               arc_step_deg: float = 30.0) -> Route:
    """The shortest graph path from start to goal keeping ``clearance_m_`` from every zone boundary.

    A start or goal closer than the clearance to a boundary (a boat leaving a pier) is allowed:
    segments touching it need only keep that endpoint's own clearance.
    """
    start = np.asarray(start_ned_m, dtype=float)
    goal = np.asarray(goal_ned_m, dtype=float)
    segments, circles = _boundaries(zones)
    c_start = min([clearance_m_] + [clearance_m(z, start) for z in zones])
    c_goal = min([clearance_m_] + [clearance_m(z, goal) for z in zones])

    def free(p: np.ndarray, q: np.ndarray, need: float) -> bool:
        return _segment_clear(p, q, segments, circles, zones, need)

    direct_need = min(c_start, c_goal)
    if direct_need > 0 and free(start, goal, direct_need):
        pts = np.array([start, goal])
        return Route(pts, float(np.hypot(*(goal - start))), True, 2)

    corner_nodes = [p for p in _corner_nodes(zones, clearance_m_, arc_step_deg)
                    if all(clearance_m(z, p) >= clearance_m_ - _TOL for z in zones)]
    nodes = [start, goal] + corner_nodes
    pts = np.array(nodes)
    n = len(nodes)

    def need_for(i: int, j: int) -> float:
        need = clearance_m_
        if 0 in (i, j):
            need = min(need, c_start)
        if 1 in (i, j):
            need = min(need, c_goal)
        return need

    if c_start <= 0 or c_goal <= 0:
        return Route(np.array([start, goal]), float("inf"), False, n)
    g = np.full(n, np.inf)
    g[0] = 0.0
    parent = np.full(n, -1)
    closed = np.zeros(n, dtype=bool)
    h = np.hypot(*(pts - goal).T)
    heap = [(h[0], 0)]
    while heap:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == 1:
            break
        d = np.hypot(*(pts - pts[u]).T)
        for v in np.flatnonzero(~closed & (g[u] + d < g)):
            if free(pts[u], pts[v], need_for(u, v)):
                g[v] = g[u] + d[v]
                parent[v] = u
                heapq.heappush(heap, (g[v] + h[v], int(v)))
    if not np.isfinite(g[1]):
        return Route(np.array([start, goal]), float("inf"), False, n)
    path = [1]
    while path[-1] != 0:
        path.append(int(parent[path[-1]]))
    return Route(pts[path[::-1]], float(g[1]), True, n)


def next_waypoint_index(route: Route, pos_ned_m: np.ndarray, index: int, switch_radius_m: float) -> int:
    """The waypoint to head for: advance past waypoints within ``switch_radius_m`` or already passed.

    A waypoint counts as passed once the vessel is beyond the line through it perpendicular to
    the leg it ends (the projection onto the leg exceeds the leg's length). Never past the goal.
    """
    w = route.waypoints_ned_m
    p = np.asarray(pos_ned_m, dtype=float)
    i = max(1, index)
    while i < len(w) - 1:
        leg = w[i] - w[i - 1]
        leg_len = math.hypot(*leg)
        along = float(np.dot(p - w[i - 1], leg)) / leg_len if leg_len > 0 else 0.0
        if math.hypot(*(w[i] - p)) <= switch_radius_m or along >= leg_len:
            i += 1
        else:
            break
    return min(i, len(w) - 1)


def _boundaries(zones: Sequence[Zone]) -> tuple[np.ndarray, np.ndarray]:
    """All polygon edges as (E, 2, 2) and all circles as (C, 3) [north, east, radius]."""
    segs = [np.stack([z.vertices_ned_m, np.roll(z.vertices_ned_m, -1, axis=0)], axis=1)
            for z in zones if not z.is_circle]
    circ = [[*z.center_ned_m, z.radius_m] for z in zones if z.is_circle]
    return (np.concatenate(segs) if segs else np.empty((0, 2, 2)),
            np.array(circ) if circ else np.empty((0, 3)))


def _corner_nodes(zones: Sequence[Zone], c: float, arc_step_deg: float):
    """Nodes circumscribing the clearance arc around each corner that bulges into free space."""
    step = math.radians(arc_step_deg)
    for z in zones:
        if z.is_circle:
            if z.kind == "exclusion":
                m = max(6, math.ceil(2 * math.pi / step))
                r = (z.radius_m + c) / math.cos(math.pi / m)
                for k in range(m):
                    a = 2 * math.pi * k / m
                    yield z.center_ned_m + r * np.array([math.cos(a), math.sin(a)])
            continue
        v = z.vertices_ned_m
        # Orient so that the free side is on the right of each directed edge. With (north, east)
        # read as math (x, y), a positive shoelace area is counter-clockwise: interior on the left,
        # which is right for an exclusion zone (free outside) and reversed for an inclusion zone.
        if (signed_area_m2(v) > 0) != (z.kind == "exclusion"):
            v = v[::-1]
        k = len(v)
        for i in range(k):
            e_in, e_out = v[i] - v[i - 1], v[(i + 1) % k] - v[i]
            turn = math.atan2(e_in[0] * e_out[1] - e_in[1] * e_out[0], float(np.dot(e_in, e_out)))
            # Free side on the right: the corner bulges into it where the boundary turns left.
            if turn <= 1e-9:
                continue
            n_in = np.array([e_in[1], -e_in[0]]) / math.hypot(*e_in)      # right normal
            a0 = math.atan2(n_in[1], n_in[0])
            m = max(1, math.ceil(turn / step))
            s = turn / m
            # Tangent points of the clearance arc at both ends (on the edges' offset lines), and
            # the crossings of consecutive tangents in between: chords never cut into the arc.
            yield v[i] + (c + 10 * _TOL) * np.array([math.cos(a0), math.sin(a0)])
            yield v[i] + (c + 10 * _TOL) * np.array([math.cos(a0 + turn), math.sin(a0 + turn)])
            r = c / math.cos(s / 2) + 10 * _TOL
            for j in range(m):
                a = a0 + s * (j + 0.5)
                yield v[i] + r * np.array([math.cos(a), math.sin(a)])


def _segment_clear(p: np.ndarray, q: np.ndarray, segs: np.ndarray, circles: np.ndarray,
                   zones: Sequence[Zone], need: float) -> bool:
    """Whether segment pq keeps ``need`` from every boundary and stays on the free side."""
    if len(segs):
        if np.min(_seg_seg_distance(p, q, segs[:, 0], segs[:, 1])) < need - _TOL:
            return False
    if len(circles):
        d = _point_seg_distance(circles[:, :2], p[None, :], q[None, :])
        for (cn, ce, r), dc in zip(circles, d):
            far = max(math.hypot(p[0] - cn, p[1] - ce), math.hypot(q[0] - cn, q[1] - ce))
            # Distance to a circle's boundary along the segment: outside parts r..., inside parts
            if dc >= r:
                if dc - r < need - _TOL:
                    return False
            elif far <= r:
                if r - far < need - _TOL:
                    return False
            else:
                return False  # the segment crosses the circle
    # Clear of every boundary by need > 0: the whole segment is on one side, that of p.
    mid = 0.5 * (p + q)
    return all(clearance_m(z, mid) > 0 for z in zones)


def _point_seg_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    e = b - a
    ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", x - a, e) / ee, 0.0, 1.0)
    return np.hypot(*(x - (a + t[:, None] * e)).T)


def _seg_seg_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from segment pq to each segment a_i b_i (0 where they cross), (E,)."""
    P, Q = np.broadcast_to(p, a.shape), np.broadcast_to(q, a.shape)
    d = np.minimum.reduce([_point_seg_distance(P, a, b), _point_seg_distance(Q, a, b),
                           _point_seg_distance(a, P, Q), _point_seg_distance(b, P, Q)])

    def cross(o, u, w):
        return (u[:, 0] - o[:, 0]) * (w[:, 1] - o[:, 1]) - (u[:, 1] - o[:, 1]) * (w[:, 0] - o[:, 0])

    d1, d2, d3, d4 = cross(a, b, P), cross(a, b, Q), cross(P, Q, a), cross(P, Q, b)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.where(crossing, 0.0, d)


def leg_is_clear(pos_ned_m, waypoint_ned_m, zones: Sequence[Zone], clearance_m_: float) -> bool:
    """Whether the straight leg from the vessel to its waypoint keeps ``clearance_m_`` (or the
    vessel's own smaller clearance) from every zone: if not, replan from where the vessel is."""
    p, q = np.asarray(pos_ned_m, dtype=float), np.asarray(waypoint_ned_m, dtype=float)
    own = min([clearance_m_] + [clearance_m(z, p) for z in zones])
    if own <= 0:
        return False
    segments, circles = _boundaries(zones)
    return _segment_clear(p, q, segments, circles, zones, own)


def leg_clearance_m(pos_ned_m, waypoint_ned_m, zones: Sequence[Zone]) -> float:
    """Least distance (m) of the straight leg from every zone boundary; 0 where it touches or crosses
    one or runs on the forbidden side (inf without zones)."""
    p, q = np.asarray(pos_ned_m, dtype=float), np.asarray(waypoint_ned_m, dtype=float)
    segments, circles = _boundaries(zones)
    d = math.inf
    if len(segments):
        d = float(np.min(_seg_seg_distance(p, q, segments[:, 0], segments[:, 1])))
    if len(circles):
        dc = _point_seg_distance(circles[:, :2], p[None, :], q[None, :])
        for (cn, ce, r), dci in zip(circles, dc):
            far = max(math.hypot(p[0] - cn, p[1] - ce), math.hypot(q[0] - cn, q[1] - ce))
            d = min(d, dci - r if dci >= r else (r - far if far <= r else 0.0))
    if d > 0 and not all(clearance_m(z, 0.5 * (p + q)) > 0 for z in zones):
        return 0.0
    return max(d, 0.0)


@dataclass(frozen=True, slots=True, eq=False)
class RouteState:
    """A vessel's route, the index of the waypoint it heads for (1 = the first corner), the replans so
    far, and the clearance (m) the leg to that waypoint had when it was accepted."""

    route: Route
    index: int = 1
    replans: int = 0
    leg_clearance_m: float = math.inf


def follow_route(state: RouteState | None, zones: Sequence[Zone], pos_ned_m, goal_ned_m, *,
                 clearance_m_: float, switch_radius_m: float) -> tuple[RouteState, np.ndarray]:
    """(new state, the waypoint the pilot's U heads for). Pure.

    Plans on first call, and again when the goal moved or the leg to the next waypoint is no
    longer clear (the vessel was pushed aside by traffic). With no route found, the goal itself
    (the reactive method alone) is the waypoint.
    """
    pos, goal = np.asarray(pos_ned_m, dtype=float), np.asarray(goal_ned_m, dtype=float)
    replan = state is None or not np.allclose(state.route.waypoints_ned_m[-1], goal)
    if not replan:
        index = next_waypoint_index(state.route, pos, state.index, switch_radius_m)
        accepted = state.leg_clearance_m
        if state.route.found and zones:
            c = leg_clearance_m(pos, state.route.waypoints_ned_m[index], zones)
            if index != state.index:   # a new leg: held to the vessel's own clearance, as a new plan is
                own = min([clearance_m_] + [clearance_m(z, pos) for z in zones])
                accepted = min(c, clearance_m_)
                replan = c < (1.0 - LEG_SLACK) * own - _TOL
            else:                      # the leg followed: may lose LEG_SLACK of what it had
                replan = c < (1.0 - LEG_SLACK) * accepted - _TOL
        state = RouteState(state.route, index, state.replans, accepted)
    if replan:
        route = plan_route(pos, goal, zones, clearance_m_)
        # A corner of the new route within reach counts as reached, or the pilot would stop at it.
        index = next_waypoint_index(route, pos, 1, switch_radius_m) if route.found else 1
        accepted = min(clearance_m_, leg_clearance_m(pos, route.waypoints_ned_m[index], zones)) \
            if route.found and zones else math.inf
        state = RouteState(route, index, 0 if state is None else state.replans + 1, accepted)
    return state, state.route.waypoints_ned_m[min(state.index, len(state.route.waypoints_ned_m) - 1)]
