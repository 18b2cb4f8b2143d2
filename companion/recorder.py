"""rerun adapter: the flight-data log of a run or of one live process (.rrd files).

The core never calls this module; drivers do (tools/run_scenario, companion/node, sim_bridge).

Chart coordinates: every 2D map entity is logged at (x, y) = (east_m, -north_m). The rerun 2D
view's y axis points down, so north is UP and east is right, as on a chart.

Entity paths (stable; see the README section "Recordings"):

    /world/<ship>/{hull,disc,path,target}      truth map (record_run, or sim_bridge via log_world)
    /world/zones/<name>                        static polygons of the scenario's zones (when it has any)
    /world/<ship>/eta                          Scalars [north_m, east_m, heading_rad]
    /world/<ship>/info                         static AnyValues: disc/hull radius, controlled, target
    /world/info                                static AnyValues: scenario (record_run)
    /world/events                              TextLog
    /separations/<a>~<b>, /separations/zero    Scalars: disc separation Delta (eq. 8), zero line
    /bookmarks                                 TextLog: each pair's closest approach (the worst one first in text)
    /vessels/<v>/map/{hull,disc,path,via_point,desired_vel,chosen_vel,target}
    /vessels/<v>/map/{contacts,contact_discs,contact_sigma}   tracked traffic (labels, dashed discs, 2 sigma)
    /vessels/<v>/{eta,vel_ned,mode,nearest_separation_m,tau}
    /vessels/<v>/colregs/<contact>             Scalars role code (ROLE_CODES) + AnyValues "role"
    /vessels/<v>/separations/<contact>         Scalars: Delta to each contact as perceived (live)
    /vessels/<v>/thrusters/{force_n,azimuth_deg}, /vessels/<v>/allocation/solve_us
    /vessels/<v>/qp/{solve_us,status,fallback}
    /vessels/<v>/events                        TextLog + AnyValues "kind" (mode|role|fallback|arrival|...)
    /vessels/<v>/bookmarks                     TextLog: fallbacks, perceived closest approaches (live)
    /vessels/<v>/info                          static AnyValues

Chart style: a disc is an outline in its vessel's colour, red (OVERLAP_RGB) while it overlaps
another disc; a hull is drawn to scale (length 2 r) and labelled with the vessel's name;
tracked contacts are dashed grey discs labelled with their ident (MMSI or sysid).

Timeline ``sim_time`` (a duration, seconds of the simulator's or the autopilot's clock).
Several processes record to their own files under one ``recording_id``; the viewer opens
them together as one encounter; with ``viewer`` a process also streams to a running viewer (rerun
gRPC), where all processes of one recording id show as one recording. Each process owns one
sub-tree: sim_bridge /world, /separations and /bookmarks, companion <v> /vessels/<v>.
"""

from __future__ import annotations

import atexit
import collections
import math
import sys
import threading
import time
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from companion.geometry import rotate

if TYPE_CHECKING:  # the recorder is a leaf: it reads PilotOutput/RunResult by duck typing
    from companion.obstacle import Obstacle
    from companion.pilot import PilotOutput

TIMELINE = "sim_time"
MODE_CODES = {"free": 0, "colregs": 1, "emergency": 2, "arrived": 3}
# companion.guidance.colregs.Role, as numbers for the plot (the role text is recorded beside it)
ROLE_CODES = {"none": 0, "stand_on": 1, "stand_on_acting": 2, "give_way": 3, "head_on": 4,
              "overtaking": 5, "overtaken": 6}
ROLE_OTHER = 9
QP_NONE, QP_SOLVED, QP_FALLBACK = 0, 1, 2
PATH_PERIOD_S = 1.0          # record_run: one path-so-far strip a second of sim time
PATH_MAX_POINTS = 600        # paths are decimated to at most this many points
LIVE_BATCH_SIM_S = 10.0      # LiveRecorder: one batch per this much sim time (without a viewer) ...
LIVE_BATCH_MAX_WAIT_S = 10.0  # ... or per this much wall time, whichever comes first
CHART_CONTACT_RANGE_M = 100.0  # live: perceived contacts are drawn on the chart within this disc separation
SEGMENT_MAX_CHUNKS = 10_000  # LiveRecorder: a new file segment after this many chunks (see LiveRecorder)
SIGMA_SCALE = 2.0            # contact uncertainty drawn as a 2-sigma circle
CIRCLE_SEGMENTS = 40         # a disc outline is a closed polygon of this many sides
CONTACT_DASHES = 18          # a tracked contact's disc: this many dashes
HULL_HALF_BEAM = 0.25        # hull outline half-beam as a fraction of the hull radius (Cybership II L/B ~ 4)
OVERLAP_RGB = (230, 0, 0)    # a disc overlapping another; no vessel colour is red (see _PALETTE)
CONTACT_RGB = (90, 90, 90)
SIGMA_RGB = (230, 170, 0)       # a contact's 2-sigma position uncertainty
ZERO_LINE_RGB = (40, 40, 40)
OUTLINE_PT, OVERLAP_PT = 1.5, 3.0   # line widths in UI points (negative radii in rerun)
# Tableau 10 without its red and pink (red means only "discs overlap") and grey (tracked contacts),
# first; then darker and lighter shades of the same hues, so that a name hash (which every process
# computes alike) rarely gives two vessels of one scenario one colour (2 of the 65 shipped do).
_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75),
            (188, 189, 34), (23, 190, 207),
            (15, 70, 120), (200, 105, 0), (20, 100, 20), (90, 50, 140), (90, 50, 40), (120, 120, 10), (10, 120, 140),
            (174, 199, 232), (255, 187, 120), (152, 223, 138), (197, 176, 213), (196, 156, 148), (219, 219, 141),
            (158, 218, 229)]


def pair_key(a: str, b: str) -> str:
    """Separation entity name of a pair, the same key as tools.plots.FigureData.separations."""
    return f"{a}~{b}"


def role_code(role: str) -> int:
    """Numeric code of a COLREGs role for the time-series plot (the text is recorded beside it)."""
    return ROLE_CODES.get(role.lower().replace("-", "_").replace(" ", "_"), ROLE_OTHER)


def chart_xy(north_m, east_m) -> np.ndarray:
    """(..., 2) chart coordinates (east, -north): north up in rerun's y-down 2D view."""
    return np.stack([np.asarray(east_m, dtype=float), -np.asarray(north_m, dtype=float)], axis=-1)


def hull_outlines(eta: np.ndarray, hull_radius_m: np.ndarray | float) -> np.ndarray:
    """(T, 6, 2) closed hull outlines in chart coordinates, to scale: the hull fills its circle of
    radius r, bow at +r and transom corners on the circle at -0.968 r (length ~2 r), beam
    2 * HULL_HALF_BEAM * r; eta (T, 3)."""
    eta = np.atleast_2d(eta)
    r = np.broadcast_to(np.asarray(hull_radius_m, dtype=float), (len(eta),))[:, None]
    aft = -math.sqrt(1.0 - HULL_HALF_BEAM ** 2)
    fwd = np.array([1.0, 0.35, aft, aft, 0.35, 1.0])
    stb = HULL_HALF_BEAM * np.array([0.0, 1.0, 1.0, -1.0, -1.0, 0.0])
    c, s = np.cos(eta[:, 2:3]), np.sin(eta[:, 2:3])
    north = eta[:, 0:1] + r * (c * fwd - s * stb)
    east = eta[:, 1:2] + r * (s * fwd + c * stb)
    return chart_xy(north, east)


def circle_outlines(center_xy: np.ndarray, radius_m, n: int = CIRCLE_SEGMENTS) -> np.ndarray:
    """(K, n + 1, 2) closed circles around chart points center_xy (K, 2)."""
    center_xy = np.atleast_2d(np.asarray(center_xy, dtype=float))
    r = np.broadcast_to(np.asarray(radius_m, dtype=float), (len(center_xy),))[:, None]
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    a[-1] = 0.0   # exactly closed
    return np.stack([center_xy[:, 0:1] + r * np.cos(a), center_xy[:, 1:2] + r * np.sin(a)], axis=-1)


def dashed_circles(center_xy: np.ndarray, radius_m, dashes: int = CONTACT_DASHES) -> np.ndarray:
    """(K * dashes, 5, 2): each circle as ``dashes`` arcs covering half its circumference."""
    center_xy = np.atleast_2d(np.asarray(center_xy, dtype=float))
    r = np.broadcast_to(np.asarray(radius_m, dtype=float), (len(center_xy),))[:, None, None]
    start = np.arange(dashes)[:, None] * (2.0 * math.pi / dashes)
    a = start + np.linspace(0.0, math.pi / dashes, 5)[None, :]            # (dashes, 5)
    xy = np.stack([np.cos(a), np.sin(a)], axis=-1)[None] * r[..., None]   # (K, dashes, 5, 2)
    return (xy + center_xy[:, None, None, :]).reshape(-1, 5, 2)


def disc_overlaps(eta: dict[str, np.ndarray], disc_m: dict[str, float]) -> dict[str, np.ndarray]:
    """(T,) bool per ship: its disc overlaps another's (Delta_ij < 0, eq. 8) at that sample; eta (T, 3)."""
    names = list(eta)
    out = {n: np.zeros(len(eta[n]), dtype=bool) for n in names}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            hit = np.hypot(*(eta[a][:, :2] - eta[b][:, :2]).T) < disc_m[a] + disc_m[b]
            out[a] |= hit
            out[b] |= hit
    return out


def viewer_url(addr: str) -> str:
    """A rerun gRPC proxy URL from ``PORT``, ``HOST:PORT`` or a full ``rerun+http://HOST:PORT/proxy``."""
    addr = addr.strip()
    if "://" in addr:
        return addr
    host, _, port = addr.rpartition(":")
    if not port.isdigit():
        raise ValueError(f"viewer address {addr!r}: expected PORT, HOST:PORT or rerun+http://HOST:PORT/proxy")
    return f"rerun+http://{host or '127.0.0.1'}:{port}/proxy"


def color_of(name: str) -> tuple[int, int, int]:
    """A colour stable across processes (a hash of the name, not the order of appearance)."""
    return _PALETTE[zlib.crc32(name.encode()) % len(_PALETTE)]


def _tcol(t_s) -> list:
    # Round to the nearest ns: rerun truncates float seconds, so 3.4999999999995 would read back 3.499999999.
    ns = np.rint(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64).astype("timedelta64[ns]")
    return [rr.TimeColumn(TIMELINE, duration=ns)]


def _scalars(rec: rr.RecordingStream, path: str, t_s, values) -> None:
    """Send (T,) or (T, k) scalars as one column batch."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return
    col = rr.Scalars.columns(scalars=v.reshape(-1))
    if v.ndim == 2:
        col = col.partition(np.full(len(v), v.shape[1]))
    rec.send_columns(path, indexes=_tcol(t_s), columns=col)


def _decimate(points: np.ndarray) -> np.ndarray:
    if len(points) <= PATH_MAX_POINTS:
        return points
    stride = int(math.ceil(len(points) / PATH_MAX_POINTS))
    return np.vstack([points[::stride], points[-1:]])


def _send_map_pose(rec, prefix: str, t_s, eta: np.ndarray, disc_m: float, hull_m: float, color,
                   overlap: np.ndarray | None = None) -> None:
    """Hull outline (to scale) and safety disc (an outline, red and thicker while ``overlap``) of one
    ship over a batch of times; eta (T, 3), overlap (T,) bool. No fill: rerun draws filled 2D points
    as opaque shaded balls, which hide each other."""
    n = len(eta)
    hit = np.zeros(n, dtype=bool) if overlap is None else np.asarray(overlap, dtype=bool)
    pos = chart_xy(eta[:, 0], eta[:, 1])
    rec.send_columns(f"{prefix}/hull", indexes=_tcol(t_s), columns=rr.LineStrips2D.columns(
        strips=hull_outlines(eta, hull_m), colors=[color] * n))
    rec.send_columns(f"{prefix}/disc", indexes=_tcol(t_s), columns=rr.LineStrips2D.columns(
        strips=circle_outlines(pos, disc_m), colors=[OVERLAP_RGB if h else color for h in hit],
        radii=np.where(hit, -OVERLAP_PT, -OUTLINE_PT)))


def _static_map_style(rec, prefix: str, label: str) -> None:
    """Static style of a ship's chart entities: the hull's label (its name), widths, draw order."""
    rec.log(f"{prefix}/disc", rr.LineStrips2D.from_fields(draw_order=20.0), static=True)
    rec.log(f"{prefix}/hull", rr.LineStrips2D.from_fields(labels=[label], show_labels=True, radii=[-OUTLINE_PT],
                                                          draw_order=30.0), static=True)


def _send_paths(rec, path: str, t_rows: Sequence[float], strips: Sequence[np.ndarray], color) -> None:
    if not len(t_rows):
        return
    rec.send_columns(path, indexes=_tcol(t_rows),
                     columns=rr.LineStrips2D.columns(strips=[np.asarray(s, dtype=np.float32) for s in strips], colors=[color] * len(strips)))


def _send_events(rec, path: str, events: Sequence[tuple[float, str, str, str]]) -> None:
    """events: (t_s, level, kind, text)."""
    if not events:
        return
    t, level, kind, text = zip(*events)
    rec.send_columns(path, indexes=_tcol(t),
                     columns=[*rr.TextLog.columns(text=list(text), level=list(level)),
                              *rr.AnyValues.columns(kind=list(kind))])


def _send_separations(rec, t_s, names: Sequence[str], eta: dict[str, np.ndarray], disc: dict[str, float],
                      controlled: set[str] | None, named: set[str] | None = None) -> dict[str, np.ndarray]:
    """Delta_ij (eq. 8) of every pair (with a controlled vessel, when that set is known); returns
    them by pair key. Each new pair (not in ``named``, which is updated) gets its series name."""
    out = {}
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
             if controlled is None or a in controlled or b in controlled]
    for k, (a, b) in enumerate(pairs):
        key = pair_key(a, b)
        if named is None or key not in named:   # colours by pair order: distinct for up to 7 pairs
            rec.log(f"/separations/{key}", rr.SeriesLines(names=[f"Delta {a} - {b}"],
                                                          colors=[_PALETTE[k % 7]], widths=[2.0]),
                    static=True)
            if named is not None:
                named.add(key)
        out[key] = np.hypot(*(eta[a][:, :2] - eta[b][:, :2]).T) - disc[a] - disc[b]
        _scalars(rec, f"/separations/{key}", t_s, out[key])
    return out


def _static_zero_line(rec) -> None:
    rec.log("/separations/zero", rr.SeriesLines(names=["Delta = 0: discs touch"], colors=[ZERO_LINE_RGB],
                                                widths=[1.5]), static=True)


def zone_polygons(zones, sides: int = 40) -> dict[str, np.ndarray]:
    """companion.zones.Zone -> name: (K, 2) NED outline; a circle as a ``sides``-gon."""
    out = {}
    for i, z in enumerate(zones):
        name = z.name or f"zone{i}"
        if z.is_circle:
            a = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
            out[name] = z.center_ned_m + z.radius_m * np.column_stack([np.cos(a), np.sin(a)])
        else:
            out[name] = np.asarray(z.vertices_ned_m)
    return out


def _send_zones(rec, zones_ned_m: Mapping[str, np.ndarray]) -> None:
    """Static zone polygons: name -> (K, 2) NED vertices [north_m, east_m] (closed here)."""
    for name, poly in zones_ned_m.items():
        p = np.asarray(poly, dtype=float).reshape(-1, 2)
        xy = chart_xy(p[:, 0], p[:, 1])
        rec.log(f"/world/zones/{_ident_path(name)}", rr.LineStrips2D([np.vstack([xy, xy[:1]])], colors=[(60, 60, 200)],
                                                                    radii=-OUTLINE_PT, labels=[name], draw_order=1.0),
                static=True)


def _least(t_s, d) -> tuple[float, float] | None:
    """(least value, its time) of a series, None if it has no number."""
    d = np.asarray(d, dtype=float)
    if not len(d) or np.all(np.isnan(d)):
        return None
    i = int(np.nanargmin(d))
    return float(d[i]), float(np.asarray(t_s, dtype=float)[i])


def _closest_approaches(minima: Mapping[str, tuple[float, float]], hull_gap_of=None) -> list[tuple[float, str, str, str]]:
    """Bookmark events (t_s, level, kind, text) from each pair's (least Delta, its time), worst first;
    the worst pair's text starts with "WORST". ``hull_gap_of(key, delta)``: the hull gap, if known."""
    ev = []
    for k, (key, (d, t)) in enumerate(sorted(minima.items(), key=lambda kv: kv[1][0])):
        a, _, b = key.partition("~")
        gap = f", hull gap {hull_gap_of(key, d):+.2f} m" if hull_gap_of else ""
        ev.append((t, "ERROR" if d < 0 else "INFO", "closest_approach",
                   f"{'WORST ' if k == 0 else ''}closest approach {a} - {b}: Delta {d:+.2f} m{gap}"
                   f" ({'DISCS OVERLAP' if d < 0 else 'clear'})"))
    return ev


def _static_info(rec, prefix: str, target_path: str, name: str, disc_m: float, hull_m: float,
                 controlled: bool | None, target) -> None:
    """Static radii/target info, the target marker and the eta series names under ``prefix``."""
    info: dict[str, Any] = {"disc_radius_m": float(disc_m), "hull_radius_m": float(hull_m)}
    if controlled is not None:
        info["controlled"] = bool(controlled)
    if target is not None:
        info["target_ned_m"] = [float(target[0]), float(target[1])]
        rec.log(target_path, rr.Points2D(chart_xy(target[0], target[1])[None], radii=0.5,
                                         colors=[color_of(name)]), static=True)
    rec.log(f"{prefix}/info", rr.AnyValues(**info), static=True)
    rec.log(f"{prefix}/eta", rr.SeriesLines(names=[f"{name} north_m", f"{name} east_m", f"{name} heading_rad"]),
            static=True)
    _static_map_style(rec, prefix if prefix.startswith("/world") else f"{prefix}/map", name)


def _static_world(rec, name: str, disc_m: float, hull_m: float, controlled: bool | None, target) -> None:
    _static_info(rec, f"/world/{name}", f"/world/{name}/target", name, disc_m, hull_m, controlled, target)


def _static_vessel(rec, name: str, disc_m: float, hull_m: float, n_thrusters: int, target) -> None:
    v = f"/vessels/{name}"
    _static_info(rec, v, f"{v}/map/target", name, disc_m, hull_m, True, target)
    rec.log(f"{v}/vel_ned", rr.SeriesLines(names=["north_mps", "east_mps"]), static=True)
    rec.log(f"{v}/tau", rr.SeriesLines(names=["tau_u_n", "tau_v_n", "tau_r_nm"]), static=True)
    rec.log(f"{v}/mode", rr.SeriesLines(names=[f"{name} mode"], colors=[color_of(name)], widths=[2.0]), static=True)
    rec.log(f"{v}/nearest_separation_m", rr.SeriesLines(names=[f"{name} nearest Delta"], colors=[color_of(name)]),
            static=True)
    rec.log(f"{v}/map/contact_discs", rr.LineStrips2D.from_fields(draw_order=15.0), static=True)
    rec.log(f"{v}/map/contacts", rr.Points2D.from_fields(draw_order=25.0, show_labels=True), static=True)
    if n_thrusters:
        rec.log(f"{v}/thrusters/force_n", rr.SeriesLines(names=[f"f{i + 1}_n" for i in range(n_thrusters)]), static=True)
        rec.log(f"{v}/thrusters/azimuth_deg",
                rr.SeriesLines(names=[f"theta{i + 1}_deg" for i in range(n_thrusters)]), static=True)


class _VesselEvents:
    """Detects mode and role changes, fallbacks and arrival across successive PilotOutputs."""

    def __init__(self) -> None:
        self.mode: str | None = None
        self.roles: dict[str, str] = {}
        self.fallback = False

    def update(self, out) -> list[tuple[float, str, str, str]]:
        t, ev = float(out.t_s), []
        if out.mode != self.mode:
            if out.mode == "arrived":
                ev.append((t, "INFO", "arrival", f"arrived (mode {self.mode} -> arrived)"))
            else:
                level = "WARN" if out.mode == "emergency" else "INFO"
                ev.append((t, level, "mode", f"mode {self.mode or 'start'} -> {out.mode} "
                                             f"(nearest {out.nearest_id}, {out.nearest_separation_m:.2f} m)"))
            self.mode = out.mode
        roles = dict(out.roles) if out.roles else {}
        for ident in sorted(set(roles) | set(self.roles)):
            old, new = self.roles.get(ident, "none"), roles.get(ident, "none")
            if old != new:
                ev.append((t, "INFO", "role", f"role {ident}: {old} -> {new}"))
        self.roles = roles
        fb = bool(out.avoidance is not None and out.avoidance.fallback)
        if fb and not self.fallback:
            ev.append((t, "WARN", "fallback", f"fallback: {out.avoidance.status}"))
        elif self.fallback and not fb:
            ev.append((t, "INFO", "fallback_end", "QP feasible again"))
        self.fallback = fb
        return ev


def _send_vessel_cycles(rec, name: str, cycles: Sequence[tuple], events: _VesselEvents,
                        path_pts: list, path_times: Sequence[float], own_pose: bool = True,
                        named: set[str] | None = None) -> dict[str, list]:
    """Columns of one vessel's cycles. cycle = (t_s, eta (3,), vel_ned (2,), disc_m, hull_m, out, obstacles).

    ``path_pts`` accumulates the own path across batches; one path strip is sent at each time in
    ``path_times`` (which must be cycle times of this batch). ``own_pose``: draw the own hull and disc
    (red where a perceived contact's disc overlaps it); record_run leaves them to the truth map,
    where they would be the same. ``named``: perceived-separation series already named. Returns the perceived separations {contact ident: [(t_s, Delta)]} of this batch.
    """
    if not cycles:
        return
    v = f"/vessels/{name}"
    col = color_of(name)
    t = np.array([c[0] for c in cycles])
    eta = np.array([c[1] for c in cycles], dtype=float).reshape(-1, 3)
    vel = np.array([c[2] for c in cycles], dtype=float).reshape(-1, 2)
    outs = [c[5] for c in cycles]
    disc_m, hull_m = cycles[-1][3], cycles[-1][4]
    pos = chart_xy(eta[:, 0], eta[:, 1])
    _scalars(rec, f"{v}/eta", t, eta)
    _scalars(rec, f"{v}/vel_ned", t, vel)
    # Perceived separations to the contacts (live only: record_run passes no obstacles).
    seps: dict[str, list] = collections.defaultdict(list)
    perceived_hit = np.zeros(len(cycles), dtype=bool)
    for k, c in enumerate(cycles):
        for ob in c[6] or ():
            d = math.hypot(c[1][0] - ob.pos_ned_m[0], c[1][1] - ob.pos_ned_m[1]) - c[3] - ob.disc_radius_m
            seps[str(ob.ident)].append((c[0], d))
            perceived_hit[k] |= d < 0.0
    if own_pose:
        _send_map_pose(rec, f"{v}/map", t, eta, disc_m, hull_m, col, overlap=perceived_hit)

    # Path so far, a strip at each requested time.
    k_of = {float(tt): k for k, tt in enumerate(t)}
    strips, t_rows, start = [], [], len(path_pts)
    path_pts.extend(pos)
    all_pts = np.asarray(path_pts)
    for tp in path_times:
        k = k_of.get(float(tp))
        if k is not None and start + k >= 1:
            strips.append(_decimate(all_pts[:start + k + 1]))
            t_rows.append(tp)
    _send_paths(rec, f"{v}/map/path", t_rows, strips, col)

    to = np.array([o.t_s for o in outs])
    U = np.array([o.desired_vel_ned_mps for o in outs], dtype=float).reshape(-1, 2)
    V = np.array([o.chosen_vel_ned_mps for o in outs], dtype=float).reshape(-1, 2)
    ref = np.array([o.eta_ref for o in outs], dtype=float).reshape(-1, 3)
    rec.send_columns(f"{v}/map/via_point", indexes=_tcol(to),
                     columns=rr.Points2D.columns(positions=chart_xy(ref[:, 0], ref[:, 1]),
                                                 radii=np.full(len(to), 0.3), colors=[col] * len(to)))
    for ent, vec, c in (("desired_vel", U, (160, 160, 160)), ("chosen_vel", V, col)):
        rec.send_columns(f"{v}/map/{ent}", indexes=_tcol(to),
                         columns=rr.Arrows2D.columns(origins=pos, vectors=chart_xy(vec[:, 0], vec[:, 1]),
                                                     colors=[c] * len(to)))
    _scalars(rec, f"{v}/mode", to, [MODE_CODES.get(o.mode, -1) for o in outs])
    _scalars(rec, f"{v}/nearest_separation_m", to,
             [o.nearest_separation_m if math.isfinite(o.nearest_separation_m) else np.nan for o in outs])
    _scalars(rec, f"{v}/tau", to, np.array([o.tau_body for o in outs], dtype=float).reshape(-1, 3))
    force = np.array([o.allocation.force_n for o in outs], dtype=float).reshape(len(outs), -1)
    az = np.degrees(np.array([o.allocation.azimuth_rad for o in outs], dtype=float).reshape(len(outs), -1))
    _scalars(rec, f"{v}/thrusters/force_n", to, force)
    _scalars(rec, f"{v}/thrusters/azimuth_deg", to, az)
    _scalars(rec, f"{v}/allocation/solve_us", to, [o.allocation.solve_us for o in outs])
    qp = [(o.t_s, o.avoidance) for o in outs if o.avoidance is not None]
    _scalars(rec, f"{v}/qp/status", to, [QP_NONE if o.avoidance is None else
                                         (QP_FALLBACK if o.avoidance.fallback else QP_SOLVED) for o in outs])
    _scalars(rec, f"{v}/qp/fallback", to, [float(o.avoidance is not None and o.avoidance.fallback) for o in outs])
    if qp:
        _scalars(rec, f"{v}/qp/solve_us", [q[0] for q in qp], [q[1].solve_us for q in qp])
        rec.send_columns(f"{v}/qp/status_text", indexes=_tcol([q[0] for q in qp]),
                         columns=rr.AnyValues.columns(status=[q[1].status for q in qp]))

    # COLREGs role per contact: only the cycles where the contact has a role.
    roles: dict[str, list] = collections.defaultdict(list)
    for o in outs:
        for ident, role in (o.roles or {}).items():
            roles[ident].append((o.t_s, role))
    for ident, rows in roles.items():
        tr, rl = zip(*rows)
        rec.log(f"{v}/colregs/{_ident_path(ident)}", rr.SeriesLines(names=[f"{name} role to {ident}"]), static=True)
        rec.send_columns(f"{v}/colregs/{_ident_path(ident)}", indexes=_tcol(tr),
                         columns=[*rr.Scalars.columns(scalars=[float(role_code(r)) for r in rl]),
                                  *rr.AnyValues.columns(role=list(rl))])

    # Contacts as the companion sees them: dashed grey discs (red while overlapping the own disc).
    # Only those within CHART_CONTACT_RANGE_M (disc separation): a full table of far ships drawn 10 times
    # a second was 1.2 GB of recording an hour; their separation series above are kept whole.
    obs_rows = [(c[0], c[1], c[3], [ob for ob in c[6] if math.hypot(c[1][0] - ob.pos_ned_m[0], c[1][1] - ob.pos_ned_m[1])
                                    - c[3] - ob.disc_radius_m <= CHART_CONTACT_RANGE_M])
                for c in cycles if c[6] is not None]
    if obs_rows:
        lengths = [len(o) for *_, o in obs_rows]
        flat = [(ob, eta_c, disc_c) for _, eta_c, disc_c, o in obs_rows for ob in o]
        tt = [r[0] for r in obs_rows]
        p = np.array([ob.pos_ned_m for ob, *_ in flat], dtype=float).reshape(-1, 2)
        xy = chart_xy(p[:, 0], p[:, 1])
        r_c = np.array([float(ob.disc_radius_m) for ob, *_ in flat])
        hit = [math.hypot(e[0] - ob.pos_ned_m[0], e[1] - ob.pos_ned_m[1]) < dc + ob.disc_radius_m for ob, e, dc in flat]
        rec.send_columns(f"{v}/map/contacts", indexes=_tcol(tt), columns=rr.Points2D.columns(
            positions=xy, radii=np.full(len(flat), 0.15), labels=[str(ob.ident) for ob, *_ in flat],
            colors=[CONTACT_RGB] * len(flat)).partition(lengths))
        dash = dashed_circles(xy, r_c) if len(flat) else np.zeros((0, 5, 2))
        rec.send_columns(f"{v}/map/contact_discs", indexes=_tcol(tt), columns=rr.LineStrips2D.columns(
            strips=dash, colors=[OVERLAP_RGB if h else CONTACT_RGB for h in hit for _ in range(CONTACT_DASHES)],
            radii=np.full(len(dash), -OUTLINE_PT)).partition(np.asarray(lengths) * CONTACT_DASHES))
        sigma = np.array([max(SIGMA_SCALE * float(ob.pos_sigma_m), 0.05) for ob, *_ in flat])
        rec.send_columns(f"{v}/map/contact_sigma", indexes=_tcol(tt), columns=rr.LineStrips2D.columns(
            strips=circle_outlines(xy, sigma, n=24) if len(flat) else np.zeros((0, 25, 2)),
            colors=[SIGMA_RGB] * len(flat), radii=np.full(len(flat), -1.0)).partition(lengths))
        for ident, rows in seps.items():
            tr, dr = zip(*rows)
            ent = f"{v}/separations/{_ident_path(ident)}"
            if named is None or ident not in named:
                rec.log(ent, rr.SeriesLines(names=[f"Delta {name} - {ident} (perceived)"],
                                            colors=[color_of(f"{name}~{ident}")]), static=True)
                if named is not None:
                    named.add(ident)
            _scalars(rec, ent, tr, dr)

    evs = [e for o in outs for e in events.update(o)]
    _send_events(rec, f"{v}/events", evs)
    _send_events(rec, f"{v}/bookmarks", [(t_e, lv, kd, f"{name} {tx}") for t_e, lv, kd, tx in evs if kd == "fallback"])
    return seps


def _ident_path(ident: str) -> str:
    """A contact ident as one path part ("mmsi:235" would otherwise be escaped by rerun)."""
    return "".join(ch if ch.isalnum() or ch in "_-." else "_" for ch in str(ident))


WORST_WINDOW_S = 4.0   # the time selection around the worst moment: +- this
FOCUS_MIN_HALF_M = 12.0  # the chart opens on at least +- this around the worst moment's ships


def focus_bounds(points_xy: np.ndarray, radius_m: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square chart bounds (x_range, y_range) around chart points (K, 2), each a disc of ``radius_m``."""
    pts = np.atleast_2d(np.asarray(points_xy, dtype=float))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c = (lo + hi) / 2.0
    half = max(float((hi - lo).max()) / 2.0 + radius_m + 3.0, FOCUS_MIN_HALF_M)
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


def blueprint(vessels: Iterable[str] = (), *, perceived: bool = False, worst_t_s: float | None = None,
              t_range_s: tuple[float, float] | None = None,
              focus: tuple[tuple[float, float], tuple[float, float]] | None = None,
              least_delta_m: float | None = None) -> rrb.Blueprint:
    """Default layout: the chart, the separations and the modes at once; bookmarks, events, forces,
    thrusters, QP and roles in tabs. Every time plot shows the whole run (``t_range_s``, when known,
    else all data). ``vessels``: controlled vessels whose series to show. ``worst_t_s``: the run's
    worst moment, selected on the time panel and played in a loop; rerun 0.41's blueprint cannot
    place the time cursor itself. ``focus``: chart bounds (x_range, y_range) to open on.
    ``least_delta_m``: the separation plot opens on [min(-1, least - 1), 10 m or more], where the
    approach is, not on the far-apart start and end."""
    vessels = list(vessels)
    inf = rrb.TimeRangeBoundary.infinite()
    whole = [rrb.VisibleTimeRange(TIMELINE, start=inf, end=inf)]
    if t_range_s is not None:
        axis = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=t_range_s[0]),
                                                     end=rrb.TimeRangeBoundary.absolute(seconds=t_range_s[1])))
    else:
        axis = rrb.TimeAxis(view_range=rrb.TimeRange(start=inf, end=inf))
    plot = lambda **kw: rrb.TimeSeriesView(time_ranges=whole, axis_x=axis,  # noqa: E731
                                           plot_legend=rrb.PlotLegend(corner="RightTop"), **kw)
    sep_axis = None
    if least_delta_m is not None and math.isfinite(least_delta_m):
        lo = min(-1.0, least_delta_m - 1.0)
        sep_axis = rrb.ScalarAxis(range=(lo, max(10.0, 10.0 - 4.0 * lo)))
    sep = ["+ /separations/**"] + ([f"+ /vessels/{n}/separations/**" for n in vessels] if perceived else [])
    per_vessel = lambda leaf, title: [plot(name=f"{n} {title}", origin=f"/vessels/{n}/{leaf}")  # noqa: E731
                                      for n in vessels]
    marks = ["+ /bookmarks/**"] + [f"+ /vessels/{n}/bookmarks/**" for n in vessels]
    parts: list = [rrb.Horizontal(
        rrb.Spatial2DView(name="chart (north up; red disc: overlap; dashed: tracked contact)", origin="/",
                          contents=["+ /world/**", "+ /vessels/**"],
                          visual_bounds=rrb.VisualBounds2D(x_range=focus[0], y_range=focus[1]) if focus else None),
        rrb.Vertical(
            plot(name="disc separation Delta (m): below 0 the discs overlap", origin="/", contents=sep,
                 axis_y=sep_axis),
            plot(name="mode (0 free, 1 colregs, 2 emergency, 3 arrived)", origin="/",
                 contents=[f"+ /vessels/{n}/mode" for n in vessels] or ["+ /vessels/**"]),
            rrb.Tabs(rrb.TextLogView(name="bookmarks: closest approaches, fallbacks", origin="/", contents=marks),
                     rrb.TextLogView(name="events", origin="/"),
                     *per_vessel("tau", "tau"), *per_vessel("thrusters", "thrusters"),
                     *per_vessel("qp", "QP"), *per_vessel("colregs", "COLREGs roles")),
            row_shares=[2, 1, 2]),
        column_shares=[3, 2])]
    if worst_t_s is not None:
        lo, hi = (float(worst_t_s) + d for d in (-WORST_WINDOW_S, WORST_WINDOW_S))
        parts.append(rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="playing", loop_mode="selection",
                                   time_selection=rrb.components.AbsoluteTimeRange(
                                       min=rr.TimeInt(seconds=max(lo, 0.0)), max=rr.TimeInt(seconds=hi))))
    return rrb.Blueprint(*parts, collapse_panels=True)


def _open(path: str | Path, app_id: str, recording_id: str | None, bp: rrb.Blueprint,
          viewer: str | None = None) -> rr.RecordingStream:
    """A stream to the file ``path`` and, with ``viewer`` (see viewer_url), to a running viewer too."""
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    _set_file(rec, path, bp, viewer)
    return rec


def _set_file(rec: rr.RecordingStream, path: str | Path, bp: rrb.Blueprint, viewer: str | None) -> None:
    """Point ``rec`` at the file ``path`` (and the viewer); a file it wrote before is finished (footer written)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sinks = [rr.FileSink(str(path))] + ([rr.GrpcSink(viewer_url(viewer))] if viewer else [])
    rec.set_sinks(*sinks, default_blueprint=bp)


class _ChunkCounter:
    """A RecordingStream that counts the chunks sent through it (each send_columns or log is one).

    rerun's file sink keeps an index entry (~3 KB measured) of every chunk in memory until the file
    is finished, to write the file's footer: a process's memory grows with the chunks of its open file."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.chunks = 0

    def send_columns(self, *a, **kw):
        self.chunks += 1
        return self.rec.send_columns(*a, **kw)

    def log(self, *a, **kw):
        self.chunks += 1
        return self.rec.log(*a, **kw)

    def __getattr__(self, name):
        return getattr(self.rec, name)


def segment_path(path: str | Path, k: int) -> Path:
    """File of a live recording's k-th segment (k = 1: ``path`` itself; then ``name-002.rrd``, ...)."""
    path = Path(path)
    return path if k <= 1 else path.with_name(f"{path.stem}-{k:03d}{path.suffix}")


def record_run(res, path: str | Path, recording_id: str | None = None, *, app_id: str = "usv_companion",
               zones_ned_m: Mapping[str, np.ndarray] | None = None) -> Path:
    """Write a whole in-process run (tools.run_scenario.RunResult) to ``path``, batched.

    Truth of every vessel under /world, each controlled vessel's pilot under /vessels/<v>,
    the pair separations under /separations (the same numbers as RunResult.separations()), each
    pair's closest approach and each fallback as bookmarks; the default layout opens on the
    worst moment. ``zones_ned_m``: name -> (K, 2) polygon vertices, drawn under /world/zones.
    """
    vessels = list(res.scenario.vessel)
    names = [v.name for v in vessels]
    controlled = [v.name for v in vessels if v.controlled]
    t = np.asarray(res.t_s, dtype=float)
    eta = {n: np.asarray(res.eta[n], dtype=float).reshape(-1, 3) for n in names}
    disc = {v.name: float(v.disc_radius_m) for v in vessels}
    hull = {v.name: float(v.hull_radius_m) for v in vessels}
    seps = {pair_key(a, b): np.hypot(*(eta[a][:, :2] - eta[b][:, :2]).T) - disc[a] - disc[b]
            for i, a in enumerate(names) for b in names[i + 1:] if a in controlled or b in controlled}
    minima = {k: m for k, d in seps.items() if (m := _least(t, d)) is not None}
    marks = _closest_approaches(minima, lambda key, d: d + sum(disc[n] - hull[n] for n in key.split("~")))
    layout: dict[str, Any] = {"t_range_s": (float(t[0]), float(t[-1]))} if len(t) else {}
    if minima:
        worst = min(minima, key=lambda k: minima[k][0])
        i = int(np.argmin(seps[worst]))
        layout.update(worst_t_s=minima[worst][1], least_delta_m=minima[worst][0], focus=focus_bounds(
            np.array([chart_xy(*eta[n][i, :2]) for n in worst.split("~")]), max(disc.values())))
    rec = _open(path, app_id, recording_id, blueprint(controlled, **layout))
    rec.log("/world/info", rr.AnyValues(scenario=str(res.scenario.name)), static=True)
    _send_zones(rec, zones_ned_m if zones_ned_m is not None else zone_polygons(getattr(res.scenario, "zones", ())))
    overlap = disc_overlaps(eta, disc) if len(t) else {}
    # Path-so-far strips once a second of sim time and at the end.
    marks_i = np.flatnonzero(np.diff(np.floor(t / PATH_PERIOD_S + 1e-9)) > 0) + 1 if len(t) > 1 else np.zeros(0, int)
    path_idx = np.unique(np.r_[marks_i, len(t) - 1]) if len(t) > 1 else marks_i
    path_times = t[path_idx]
    for v in vessels:
        _static_world(rec, v.name, v.disc_radius_m, v.hull_radius_m, v.controlled, v.target_m)
        if not len(t):
            continue
        col = color_of(v.name)
        _scalars(rec, f"/world/{v.name}/eta", t, eta[v.name])
        _send_map_pose(rec, f"/world/{v.name}", t, eta[v.name], v.disc_radius_m, v.hull_radius_m, col,
                       overlap=overlap[v.name])
        pos = chart_xy(eta[v.name][:, 0], eta[v.name][:, 1])
        _send_paths(rec, f"/world/{v.name}/path", path_times, [_decimate(pos[:k + 1]) for k in path_idx], col)
    if len(t):
        _send_separations(rec, t, names, eta, disc, set(controlled))
        _static_zero_line(rec)
        _scalars(rec, "/separations/zero", [t[0], t[-1]], [0.0, 0.0])
    _send_events(rec, "/bookmarks", marks)
    world_events = []
    for v in vessels:
        if not v.controlled:
            continue
        outs = res.outputs.get(v.name, [])
        n_thr = len(np.atleast_1d(outs[0].allocation.force_n)) if outs else 0
        _static_vessel(rec, v.name, v.disc_radius_m, v.hull_radius_m, n_thr, v.target_m)
        vel = res.vel_ned[v.name]
        cycles = [(o.t_s, eta[v.name][k], vel[k], v.disc_radius_m, v.hull_radius_m, o, None)
                  for k, o in enumerate(outs)]
        _send_vessel_cycles(rec, v.name, cycles, _VesselEvents(), [], path_times[path_idx < len(outs)],
                            own_pose=False)
        world_events += [(float(o.t_s), "WARN", "colav", f"{v.name}: {m}") for o in outs for m in o.messages]
        if v.name in res.arrival_time_s:
            world_events.append((float(res.arrival_time_s[v.name]), "INFO", "arrival", f"{v.name} arrived"))
    _send_events(rec, "/world/events", sorted(world_events))
    rec.flush()
    rec.disconnect()
    return Path(path)


class _PathKeeper:
    """A live path in bounded memory: every ``stride``-th point (at most 2 * PATH_MAX_POINTS of them,
    evenly spaced: the stride doubles when they would be more) and the latest point."""

    def __init__(self) -> None:
        self.kept: list = []
        self.stride = 1
        self.n = 0
        self.last = None

    def add(self, points) -> None:
        for p in points:
            if self.n % self.stride == 0:
                self.kept.append(p)
            self.n += 1
            self.last = p
        while len(self.kept) > 2 * PATH_MAX_POINTS:
            self.kept = self.kept[::2]
            self.stride *= 2

    def points(self) -> list:
        """A new list: the kept points and the latest."""
        tail = [self.last] if self.last is not None and (not self.kept or self.kept[-1] is not self.last) else []
        return self.kept + tail


class LiveRecorder:
    """Recorder for a real-time process. The caller only appends to a queue; a writer thread
    batches into send_columns: with a ``viewer``, every ``period_s`` (default 0.5 s) of wall time;
    to a file alone, once the queue spans ``batch_sim_s`` of sim time or ``max_wait_s`` of wall time
    has passed (few, large chunks: each chunk costs ~1.7 kB of file and ~3 kB of memory, below).

    Bounded memory: rerun keeps an index entry of every chunk of the open file until it is finished,
    so after ``segment_chunks`` chunks the recording goes on in a new file, ``name-002.rrd``,
    ``name-003.rrd`` ... (:func:`segment_path`; ``paths`` lists them), the same recording id, each
    with its own static styles and layout: open them together (``rerun own*.rrd``,
    ``python -m tools.review own*.rrd``) and they are one recording. The own path drawn is thinned
    to at most 2 * PATH_MAX_POINTS evenly spaced points (:class:`_PathKeeper`).

    ``vessel_name`` is the companion's own vessel (None for sim_bridge, which calls log_world).
    ``controlled``: names of controlled vessels, so log_world records only pairs with one of them
    (all pairs when empty). ``fleet``: vessel names for the default layout's per-vessel panels.
    ``viewer``: also stream to a running viewer at this address (``PORT``, ``HOST:PORT`` or a
    rerun+http URL; start one with ``rerun`` or ``rerun --serve-web``). At close the closest
    approaches are bookmarked and the layout is sent again, selecting the worst moment.
    Arrays passed to the log_* methods are copied (eta, nu) or must not be mutated afterwards
    (PilotOutput and Obstacle are frozen).
    """

    def __init__(self, path: str | Path, *, app_id: str, recording_id: str | None, vessel_name: str | None,
                 period_s: float = 0.5, controlled: Sequence[str] = (), fleet: Sequence[str] = (),
                 target_ned_m: Sequence[float] | None = None, viewer: str | None = None,
                 batch_sim_s: float = LIVE_BATCH_SIM_S, max_wait_s: float = LIVE_BATCH_MAX_WAIT_S,
                 segment_chunks: int = SEGMENT_MAX_CHUNKS) -> None:
        self.path = Path(path)
        self.paths = [self.path]
        self.vessel_name = vessel_name
        self.period_s = float(period_s)
        self.batch_sim_s = 0.0 if viewer else float(batch_sim_s)   # live viewing: every period_s
        self.max_wait_s = float(max_wait_s)
        self.segment_chunks = int(segment_chunks)
        self._viewer = viewer
        self._last_write_wall = time.monotonic()
        self._controlled = set(controlled) or None
        self._layout_names = list(fleet) or ([vessel_name] if vessel_name else [])
        self._rec = _ChunkCounter(_open(path, app_id, recording_id, self._blueprint(None), viewer))
        self._named: set[str] = set()
        self._least: dict[str, tuple[float, float]] = {}    # series key -> (least Delta, its t_s)
        self._hull_margin: dict[str, float] = {}            # ship -> disc radius - hull radius
        self._disc_m: dict[str, float] = {}
        self._focus_pts: dict[str, np.ndarray] = {}         # series key -> chart points at its least
        self._t_range: tuple[float, float] | None = None
        self._target = target_ned_m
        self._queue: collections.deque = collections.deque()
        self._write_lock = threading.RLock()   # re-entrant: close() may run in a signal handler
        self._closed = False
        self._close_lock = threading.Lock()
        self._stop = threading.Event()
        self._events = _VesselEvents()
        self._static_done: set[str] = set()
        self._paths: dict[str, _PathKeeper] = collections.defaultdict(_PathKeeper)
        self.writer_cpu_s = 0.0          # CPU time of the writer's batches (thread time)
        self.batches = 0
        self._thread = threading.Thread(target=self._run, name=f"recorder-{vessel_name or 'world'}", daemon=True)
        self._thread.start()
        atexit.register(self.close)      # a normal exit still ends the file complete

    # -- caller side: cheap appends only ---------------------------------------------------
    def log_cycle(self, t_s: float, eta: np.ndarray, nu: np.ndarray, disc_radius_m: float, hull_radius_m: float,
                  output: "PilotOutput", obstacles: Sequence["Obstacle"]) -> None:
        """One control cycle of the own vessel (eta (3,) NED, nu (3,) body [u, v, r])."""
        self._queue.append(("c", float(t_s), np.array(eta, dtype=float), np.array(nu, dtype=float),
                            disc_radius_m, hull_radius_m, output, tuple(obstacles)))

    def log_world(self, t_s: float, ships: Sequence[tuple[str, np.ndarray, float, float]]) -> None:
        """Truth of every ship: (name, eta (3,), disc_radius_m, hull_radius_m)."""
        self._queue.append(("w", float(t_s), [(n, np.array(e, dtype=float), d, h) for n, e, d, h in ships]))

    def log_event(self, t_s: float, level: str, text: str, kind: str = "info") -> None:
        """A text event (level one of rerun's TextLogLevel names: INFO, WARN, ERROR, ...)."""
        self._queue.append(("e", float(t_s), level.upper(), kind, text))

    # -- writer side ---------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if self._due():
                self._drain()

    def _due(self) -> bool:
        """A batch is due: the queue spans batch_sim_s of sim time, or max_wait_s of wall time went by."""
        q = self._queue
        if not q:
            return False
        try:
            span = q[-1][1] - q[0][1]
        except IndexError:    # emptied meanwhile
            return False
        return span >= self.batch_sim_s or time.monotonic() - self._last_write_wall >= self.max_wait_s

    def _next_segment(self) -> None:
        """Finish the file and go on in the next one (static styles and series names sent again there)."""
        self.paths.append(segment_path(self.path, len(self.paths) + 1))
        _set_file(self._rec.rec, self.paths[-1], self._blueprint(None), self._viewer)
        self._rec.chunks = 0
        self._static_done.clear()
        self._named.clear()

    def _drain(self) -> None:
        with self._write_lock:
            self._last_write_wall = time.monotonic()
            if self._rec.chunks >= self.segment_chunks and self._queue:
                self._next_segment()
            c0 = time.thread_time()
            items = []
            while True:
                try:
                    items.append(self._queue.popleft())
                except IndexError:
                    break
            if items:
                self._write(items)
                self.batches += 1
            self.writer_cpu_s += time.thread_time() - c0

    def _write(self, items: list) -> None:
        rec = self._rec
        cycles = [it for it in items if it[0] == "c"]
        worlds = [it for it in items if it[0] == "w"]
        events = [(it[1], it[2], it[3], it[4]) for it in items if it[0] == "e"]
        if cycles and self.vessel_name:
            name = self.vessel_name
            if name not in self._static_done:
                first = cycles[0][6]
                _static_vessel(rec, name, cycles[0][4], cycles[0][5], len(np.atleast_1d(first.allocation.force_n)),
                               self._target)
                self._static_done.add(name)
            rows = []
            for _, t, eta, nu, disc, hull, out, obs in cycles:
                vel = rotate(float(nu[0]), float(nu[1]), float(eta[2]))
                rows.append((t, eta, vel, disc, hull, out, obs))
            _scalars(rec, f"/vessels/{name}/nu", [r[0] for r in rows], [c[3] for c in cycles])
            seps = _send_vessel_cycles(rec, name, rows, self._events, self._paths[name].points(), [rows[-1][0]],
                                       named=self._named)
            eta_b = np.array([r[1] for r in rows], dtype=float).reshape(-1, 3)
            self._paths[name].add(chart_xy(eta_b[:, 0], eta_b[:, 1]))
            for ident, pts in seps.items():
                tr, dr = zip(*pts)
                self._note_least(f"{name}~{ident}", np.asarray(tr), np.asarray(dr))
        if worlds:
            self._write_world(worlds)
        if events:
            where = f"/vessels/{self.vessel_name}/events" if self.vessel_name else "/world/events"
            _send_events(rec, where, sorted(events, key=lambda e: e[0]))

    def _write_world(self, worlds: list) -> None:
        rec = self._rec
        names = [s[0] for s in worlds[-1][2]]
        series = {n: [] for n in names}
        tt = {n: [] for n in names}
        radii = {}
        for _, tw, ships in worlds:
            for n, e, d, h in ships:
                if n in series:
                    series[n].append(e)
                    tt[n].append(tw)
                    radii[n] = (d, h)
        # Overlaps and pairs only over the times where all ships are present.
        full = [w for w in worlds if all(n in {s[0] for s in w[2]} for n in names)]
        tf = [w[1] for w in full]
        eta_full = {n: np.array([next(s[1] for s in w[2] if s[0] == n) for w in full]).reshape(-1, 3) for n in names}
        hit_at = {n: dict(zip(tf, h)) for n, h in disc_overlaps(eta_full, {n: radii[n][0] for n in names}).items()}
        for n in names:
            if n not in self._static_done:
                _static_world(rec, n, radii[n][0], radii[n][1],
                              (n in self._controlled) if self._controlled else None, None)
                self._static_done.add(n)
                self._hull_margin[n] = radii[n][0] - radii[n][1]
                self._disc_m[n] = radii[n][0]
            eta = np.array(series[n]).reshape(-1, 3)
            col = color_of(n)
            _scalars(rec, f"/world/{n}/eta", tt[n], eta)
            _send_map_pose(rec, f"/world/{n}", tt[n], eta, *radii[n], col,
                           overlap=np.array([hit_at[n].get(x, False) for x in tt[n]], dtype=bool))
            xy = chart_xy(eta[:, 0], eta[:, 1])
            pts = self._paths[n].points() + list(xy)
            if len(pts) > 1:
                _send_paths(rec, f"/world/{n}/path", [tt[n][-1]], [_decimate(np.asarray(pts))], col)
            self._paths[n].add(xy)
        if full:
            seps = _send_separations(rec, tf, names, eta_full, {n: radii[n][0] for n in names}, self._controlled,
                                     self._named)
            for key, d in seps.items():
                a, _, b = key.partition("~")
                self._note_least(key, np.asarray(tf), d, lambda i, a=a, b=b: np.array(
                    [chart_xy(*eta_full[a][i, :2]), chart_xy(*eta_full[b][i, :2])]))
            if "zero" not in self._named:
                _static_zero_line(rec)
                self._named.add("zero")
            _scalars(rec, "/separations/zero", tf[-1:], [0.0])

    def _note_least(self, key: str, t_s: np.ndarray, d: np.ndarray, points_at=None) -> None:
        """Keep each series' least value and time; ``points_at(i)``: chart points to focus on there."""
        if len(t_s):
            lo, hi = self._t_range or (math.inf, -math.inf)
            self._t_range = (min(lo, float(np.min(t_s))), max(hi, float(np.max(t_s))))
        m = _least(t_s, d)
        if m is not None and (key not in self._least or m[0] < self._least[key][0]):
            self._least[key] = m
            if points_at is not None:
                self._focus_pts[key] = points_at(int(np.nanargmin(d)))

    def _blueprint(self, worst: str | None) -> rrb.Blueprint:
        kw: dict[str, Any] = {}
        if worst is not None:
            kw.update(worst_t_s=self._least[worst][1], t_range_s=self._t_range, least_delta_m=self._least[worst][0])
            if worst in self._focus_pts:
                kw["focus"] = focus_bounds(self._focus_pts[worst], max((m for m in self._disc_m.values()), default=5.0))
        return blueprint(self._layout_names, perceived=self.vessel_name is not None, **kw)

    def _finish(self) -> None:
        """Bookmark each pair's closest approach and select the worst moment in the layout."""
        if not self._least:
            return
        margin = self._hull_margin
        known = all(n in margin for k in self._least for n in k.split("~"))
        marks = _closest_approaches(self._least, (lambda key, d: d + sum(margin[n] for n in key.split("~")))
                                    if known else None)
        where = f"/vessels/{self.vessel_name}/bookmarks" if self.vessel_name else "/bookmarks"
        _send_events(self._rec, where, sorted(marks))
        worst = min(self._least, key=lambda k: self._least[k][0])
        self._rec.send_blueprint(self._blueprint(worst), make_active=False, make_default=True)

    def flush(self) -> None:
        """Write everything queued so far (from any thread but a signal handler)."""
        self._drain()
        try:
            self._rec.flush()
        except RuntimeError as exc:         # an unreachable viewer
            print(f"recorder: {exc}", file=sys.stderr)

    def close(self) -> None:
        """Stop the writer, write what is queued and the bookmarks, flush and close the file.
        Idempotent; safe from atexit and from a signal handler. Each process closes its recorder
        when it stops (SIGINT and SIGTERM end its loop; it closes in a ``finally``), and atexit
        covers any other normal exit."""
        if self._closed or not self._close_lock.acquire(blocking=False):
            return
        try:
            self._closed = True
            self._stop.set()
            if self._thread.is_alive() and threading.current_thread() is not self._thread:
                self._thread.join(timeout=5.0)
            self._drain()
            with self._write_lock:
                self._finish()
            try:
                self._rec.flush()
            except RuntimeError as exc:     # an unreachable viewer; the file sink is flushed regardless
                print(f"recorder: {exc}", file=sys.stderr)
            self._rec.disconnect()
        finally:
            self._close_lock.release()

    def __enter__(self) -> "LiveRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
