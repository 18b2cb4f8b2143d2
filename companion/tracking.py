"""Traffic tracks from AIS and peer telemetry: one constant-velocity Kalman filter per contact.

State per contact is x = [n, e, v_n, v_e] (local NED, m and m/s) with covariance P (4, 4).
The process model is constant velocity driven by continuous white acceleration noise of
spectral density q (``accel_psd_m2ps3``), discretised exactly (filterpy's
``Q_continuous_white_noise``). Each report is applied at its own source timestamp.

- Gating: the Mahalanobis distance of the innovation (position, plus velocity when the report
  has it) against chi2(gate_probability, dof = measurement size). A gated report is not
  applied; ``reinit_after`` consecutive gated reports that agree with one another (each passes
  the gate of a candidate filter started from the first of them) replace the track.
- Out of order: the last ``history_length`` reports are kept with the state before each; a
  report older than the newest one is slotted in by restoring the state before it and
  replaying the later reports. A report older than the whole history is dropped (``too_old``).
- Duplicates: a report whose timestamp matches one already in the history is dropped.
- Bounded table: at most ``max_tracks`` contacts (a flood of 10^4 MMSIs must not make the control
  cycle O(10^4)). When a report of a new contact arrives at a full table, every contact and the
  newcomer are ranked by threat to own ship (:func:`threat_keys`, constant velocity from the
  reference own ship the node gives with :meth:`Tracker.set_own`): first the time until the two
  discs touch (0 if they overlap now; never, or later than ``cap_horizon_s``, ranks as never),
  then the disc separation now. The least threatening of them is not kept: the newcomer is
  dropped (``capped``), or it replaces that contact (``evicted``). So the table keeps the
  contacts that overlap or will soonest, then the nearest.
- Plausibility (before everything else; :meth:`Tracker.implausible`): a report that no real vessel
  can make is refused and counted by reason. ``implausible_inside_hull``: its position (hull centre,
  or the AIS antenna it was derived from) lies inside our own hull (radius from
  :meth:`Tracker.set_own`, our position carried to the report's time at our velocity; only for reports
  within OWN_CARRY_MAX_S of that position, where the carry is exact to centimetres): two hulls
  cannot overlap, so it is our own echo or a forgery. ``implausible_jump``: it lies farther from its
  track's newest report than ``max_jump_speed_mps`` times the time between them plus 3 sigma of
  each report's position: a teleport. Such a report is not even a candidate for restarting the
  track (the innovation gate's job, for reports that are merely unlikely). Reported speeds above the
  link's ``max_speed_mps`` and impossible AIS dimensions are refused earlier, by the decoder.
- Output: :meth:`Tracker.obstacles_at` predicts every track to the control time without
  changing it, and enlarges the disc to R + k * sigma_pos, sigma_pos = sqrt(max eigenvalue of
  P_pos), so that the QP's disc constraints (paper eq. 8-10) hold for the true position with
  the probability that k buys (2-D Gaussian: 1 - exp(-k^2 / 2), 86 % for k = 2).

The filter arithmetic is filterpy's functional ``predict``/``update`` (Joseph form) over
immutable (x, P) snapshots: replay needs the state before each report, and reports differ in
size (with or without velocity), which one fixed-size ``KalmanFilter`` object does not allow.
:func:`predict_state`, :func:`kalman_update` and :func:`process_noise` are those three functions'
own operations without their argument handling (the same numbers to the bit, checked against
filterpy in test_tracking): filterpy's Q costs a Python loop over 16 entries per report. A tracker
runs them compiled (:func:`_gate_update`: the same BLAS and LAPACK calls through numba, which gave numpy's bits on
every case measured, ~12 us a report instead of ~30 us of numpy calls; test_tracking compares them). A report whose
update comes out not finite (a NaN or an infinity in the track or the report: none of the decoders let one through)
is refused and counted ``not_finite``, and the track stays as it was: it would otherwise carry NaNs into every
control step until it expired.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Collection

import numba
import numpy as np
from scipy.stats import chi2

from companion.config import spec
from companion.obstacle import Obstacle
from companion.records import fast_init


OWN_CARRY_MAX_S = 1.0   # s: the inside-our-hull check only for reports this close in time to our known position


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackingSettings:
    """Config section ``[tracking]``."""

    accel_psd_m2ps3: float = spec(0.005, unit="m^2/s^3", lo=0.0, lo_open=True,
                                  doc="spectral density q of the white acceleration driving each track")
    default_pos_sigma_m: float = spec(3.0, unit="m", lo=0.0, lo_open=True,
                                      doc="position noise (1 sigma, per axis) of a report that gives none")
    default_vel_sigma_mps: float = spec(0.3, unit="m/s", lo=0.0, lo_open=True,
                                        doc="velocity noise (1 sigma, per axis) of a report that gives none")
    initial_vel_sigma_mps: float = spec(3.0, unit="m/s", lo=0.0, lo_open=True,
                                        doc="velocity prior (1 sigma) of a track started from a position only")
    gate_probability: float = spec(0.9999, lo=0.5, hi=0.999999,
                                   doc="chi2 probability of the innovation gate")
    expiry_s: float = spec(30.0, unit="s", lo=0.0, lo_open=True,
                           doc="a contact silent for longer than this is dropped (unless inside the COLREGs band)")
    lost_hold_max_s: float = spec(120.0, unit="s", lo=0.0,
                                  doc="a silent contact inside the COLREGs band is held at most this long")
    disc_sigma_factor: float = spec(2.0, lo=0.0, hi=10.0,
                                    doc="k in disc = R + k * sigma_pos")
    reinit_after: int = spec(3, lo=2, hi=100,
                             doc="consecutive mutually consistent gated reports that restart a track")
    history_length: int = spec(8, lo=1, hi=1000,
                               doc="reports kept per track for duplicate detection and out-of-order replay")
    duplicate_tolerance_s: float = spec(1e-3, unit="s", lo=0.0,
                                        doc="reports this close in time to a kept one are duplicates")
    max_tracks: int = spec(32, lo=1, hi=100_000,
                           doc="most contacts tracked at once; a new one at a full table replaces the least "
                               "threatening (time to disc contact, then distance), or is dropped")
    cap_horizon_s: float = spec(600.0, unit="s", lo=0.0, lo_open=True,
                                doc="a disc contact predicted later than this ranks as never in the table cap")
    max_jump_speed_mps: float = spec(60.0, unit="m/s", lo=1.0, hi=1000.0,
                                     doc="a report farther from its track's newest than this speed allows (plus 3 "
                                         "sigma of each) is a teleport: refused, counted implausible_jump")
    source_hold_s: float = spec(30.0, unit="s", lo=0.0,
                                doc="a contact the preferred source (direct AIS) reported this recently takes no "
                                    "report from another source (AIS_VESSEL): those are duplicates")


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class Report:
    """One position report of one contact, in local NED at its source timestamp.

    ident: stable contact name, e.g. ``"mmsi:235012345"`` or ``"sysid:2"``. pos_ned_m (2,);
    vel_ned_mps (2,) or None (AIS: from COG/SOG, see :func:`cog_sog_velocity`). Noise: pos_sigma_m
    and vel_sigma_mps are 1-sigma per axis (None: the settings' defaults); vel_cov_ned_mps2 (2, 2),
    when given, replaces vel_sigma_mps (COG/SOG noise is not isotropic).
    """

    ident: str
    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray | None
    disc_radius_m: float
    hull_radius_m: float
    pos_sigma_m: float | None = None
    vel_sigma_mps: float | None = None
    vel_cov_ned_mps2: np.ndarray | None = None
    antenna_ned_m: np.ndarray | None = None   # (2,) the reported point, when pos_ned_m is a hull centre derived from it


def cog_sog_velocity(cog_rad: float, sog_mps: float, cog_sigma_rad: float,
                     sog_sigma_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """NED velocity (2,) and its covariance (2, 2) from course and speed over ground.

    First-order propagation: along-track variance sog_sigma^2, cross-track (sog * cog_sigma)^2.
    """
    c, s = math.cos(cog_rad), math.sin(cog_rad)
    vel = np.array([sog_mps * c, sog_mps * s])
    jac = np.array([[c, -sog_mps * s], [s, sog_mps * c]])  # d(v_n, v_e) / d(sog, cog)
    cov = jac @ np.array([[sog_sigma_mps**2, 0.0], [0.0, cog_sigma_rad**2]]) @ jac.T   # np.diag's matrix
    return vel, cov


@dataclass(frozen=True, slots=True)
class TrackerCounters:
    """Diagnostics since the tracker was made. ``out_of_order`` counts reports slotted in by
    replay (they are also ``accepted``); ``too_old`` those older than the kept history; ``capped``
    reports of a new contact refused at a full table, ``evicted`` contacts they replaced there;
    ``cleared`` tracks dropped by :meth:`Tracker.clear` (an autopilot reboot); ``implausible_*``
    reports no real vessel can make (module docstring), refused before anything else; ``not_finite`` reports
    whose Kalman update had a number that is not finite (or a singular innovation covariance), refused (the track
    unchanged)."""

    accepted: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    too_old: int = 0
    gated: int = 0
    reinitialised: int = 0
    expired: int = 0
    capped: int = 0
    evicted: int = 0
    cleared: int = 0
    implausible_inside_hull: int = 0
    implausible_jump: int = 0
    not_finite: int = 0


class _NotFinite(ArithmeticError):
    """A Kalman update's answer (or its matrices) not finite: the report is refused, the track left as it was."""


@dataclass(frozen=True, slots=True, eq=False)
class _Snapshot:
    """A report and the track state (time, x, P) just before it was applied (None: it began the track)."""

    report: Report
    t_before_s: float | None
    x_before: np.ndarray | None
    p_before: np.ndarray | None


@dataclass(slots=True, eq=False)
class _Track:
    t_s: float
    x: np.ndarray
    p: np.ndarray
    last: Report
    history: deque = field(default_factory=deque)
    candidate: _Track | None = None
    candidate_count: int = 0


_EYE2, _EYE4, _H_POS = np.eye(2), np.eye(4), np.eye(2, 4)   # read-only: built once, not four times a report
for _a in (_EYE2, _EYE4, _H_POS):
    _a.setflags(write=False)


def transition(dt_s: float) -> np.ndarray:
    """Constant-velocity transition F(dt) (4, 4) for x = [n, e, v_n, v_e]."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def process_noise(dt_s: float, accel_psd_m2ps3: float) -> np.ndarray:
    """Exact discrete Q(dt) (4, 4) of white acceleration noise, per axis q [[dt^3/3, dt^2/2], [dt^2/2, dt]].

    filterpy's ``Q_continuous_white_noise(dim=2, dt=|dt|, spectral_density=q, block_size=2,
    order_by_dim=False)``, entry by entry with its own float operations (the same numbers to the bit,
    test_tracking checks it): filterpy builds it with a Python loop over 16 entries, ~10 us a report."""
    dt = abs(dt_s)
    q = accel_psd_m2ps3
    c, h, v = (dt**3) / 3. * q, (dt**2) / 2. * q, dt * q
    return np.array([[c, 0.0, h, 0.0], [0.0, c, 0.0, h], [h, 0.0, v, 0.0], [0.0, h, 0.0, v]])


def predict_state(x: np.ndarray, p: np.ndarray, dt_s: float, accel_psd_m2ps3: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, P) predicted by dt_s (negative dt extrapolates back, still adding |dt| of noise).

    filterpy's ``predict(x, P, F, Q)`` (u = 0, alpha = 1) with its own products, without its argument handling."""
    f = transition(dt_s)
    return np.dot(f, x) + 0.0, np.dot(np.dot(f, p), f.T) + process_noise(dt_s, accel_psd_m2ps3)


def kalman_update(x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray,
                  h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, P) after measurement z (m,) with noise r (m, m) through h (m, 4), Joseph form: filterpy's
    ``update(x, P, z, R, H)`` with its own products, without its argument handling (x 1-D, z (m,))."""
    y = z - np.dot(h, x)
    s_mat = np.dot(np.dot(h, p), h.T) + r
    return _gain_update(x, p, y, s_mat, r, h)


def _gain_update(x: np.ndarray, p: np.ndarray, y: np.ndarray, s_mat: np.ndarray, r: np.ndarray,
                 h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rest of :func:`kalman_update` from its innovation y (m,) and innovation covariance s_mat (m, m),
    which the gate has computed already (the same products)."""
    k = np.dot(np.dot(p, h.T), np.linalg.inv(s_mat))
    x = x + np.dot(k, y)
    i_kh = _EYE4 - np.dot(k, h)
    return x, np.dot(np.dot(i_kh, p), i_kh.T) + np.dot(np.dot(k, r), k.T)


@numba.njit(cache=True)
def _gate_update(x, p, dt, q, z, cov, h, gate, threshold):  # pragma: no cover (compiled)
    """predict_state (q: its process_noise), the gate's Mahalanobis test and _gain_update in one compiled call, their
    products in their order: numba's np.dot and np.linalg.solve call the same BLAS and LAPACK routines as numpy's
    (gemm / gemv / dot, gesv; inv is gesv against the identity), which give the same bits (test_tracking checks
    them against the numpy functions). Returns [d2, x (4), P (16, row-major), finite] (22,); d2 > threshold: gated (x and P
    not computed), d2 is 0.0 where ``gate`` is False; out[21] is 1.0 where every number it answers with is finite,
    else 0.0 (numba's solve raises LinAlgError on non-finite arguments itself)."""
    f = np.eye(4)
    f[0, 2] = dt
    f[1, 3] = dt
    out = np.zeros(22)
    xp = np.dot(f, x) + 0.0
    pp = np.dot(np.dot(f, p), f.T) + q
    y = z - np.dot(h, xp)
    s_mat = np.dot(np.dot(h, pp), h.T) + cov
    d2 = 0.0
    if gate:
        d2 = np.dot(y, np.linalg.solve(s_mat, y))
        out[0] = d2
        if d2 > threshold:
            out[21] = 1.0 if math.isfinite(d2) else 0.0
            return out
    k = np.dot(np.dot(pp, h.T), np.linalg.solve(s_mat, np.eye(s_mat.shape[0])))
    x_new = xp + np.dot(k, y)
    i_kh = np.eye(4) - np.dot(k, h)
    p_new = np.dot(np.dot(i_kh, pp), i_kh.T) + np.dot(np.dot(k, cov), k.T)
    out[1:5] = x_new
    out[5:21] = p_new.ravel()
    finite = math.isfinite(d2)
    for i in range(1, 21):
        finite = finite and math.isfinite(out[i])
    out[21] = 1.0 if finite else 0.0
    return out


def predicted_position(x: np.ndarray, p: np.ndarray, dt_s: float,
                       accel_psd_m2ps3: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Position (2,), velocity (2,) and sigma_pos = sqrt(largest eigenvalue of the 2x2 position
    covariance) after dt_s: the position block of :func:`predict_state` in closed form.

    The control loop calls this for every track on every cycle; the full 4x4 predict and a
    general eigen-solver cost ~30 us a track, this ~3 us.
    """
    dt = dt_s
    x0, x1, x2, x3 = x.tolist()
    pos = np.array([x0 + dt * x2, x1 + dt * x3])
    qn = accel_psd_m2ps3 * abs(dt) ** 3 / 3.0
    # P_pos(dt) = P_pp + dt (P_pv + P_vp) + dt^2 P_vv + q |dt|^3 / 3 I
    a = p[0, 0] + dt * (p[0, 2] + p[2, 0]) + dt * dt * p[2, 2] + qn
    d = p[1, 1] + dt * (p[1, 3] + p[3, 1]) + dt * dt * p[3, 3] + qn
    b = p[0, 1] + dt * (p[0, 3] + p[2, 1]) + dt * dt * p[2, 3]
    lam = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
    return pos, np.array([x2, x3]), math.sqrt(max(lam, 0.0))


@numba.njit(cache=True)
def _predicted_discs(x, p, dt, qn, accel_psd_m2ps3, k):  # pragma: no cover (compiled)
    """Predicted position and sigma_pos of N tracks, the predicted position covariance's entries and the disc's
    growth: (N, 7) [n, e, sigma, a = P_nn, d = P_ee, b = P_ne, d(k sigma)/dt m/s]. x (N, 4), p (N, 16) row-major
    P, dt (N,) s, qn (N,) = q |dt|^3 / 3, q = accel_psd_m2ps3, k the disc's sigma factor. The numpy column
    formulas it replaced, operation for operation (the same numbers to the bit, test_tracking checks them; numba
    contracts no multiply-add): ~75 numpy calls on (N,) columns, ~50 us a cycle.

    Growth until the next report: d lambda_max/dt = (a' + d') / 2 + ((a - d)(a' - d') / 4 + b b') / root,
    root = sqrt((a - d)^2 / 4 + b^2) (root 0: the derivative matrix's own largest eigenvalue);
    sigma' = lambda' / 2 sigma, 0 where sigma is 0 and never negative."""
    n = x.shape[0]
    out = np.empty((n, 7))
    for i in range(n):
        t = dt[i]
        out[i, 0] = x[i, 0] + t * x[i, 2]
        out[i, 1] = x[i, 1] + t * x[i, 3]
        a = p[i, 0] + t * (p[i, 2] + p[i, 8]) + t * t * p[i, 10] + qn[i]
        d = p[i, 5] + t * (p[i, 7] + p[i, 13]) + t * t * p[i, 15] + qn[i]
        b = p[i, 1] + t * (p[i, 3] + p[i, 9]) + t * t * p[i, 11]
        h = a - d
        root = math.sqrt(0.25 * (h * h) + b * b)
        lam = 0.5 * (a + d) + root
        sigma = math.sqrt(lam if lam >= 0.0 or math.isnan(lam) else 0.0)   # np.maximum(lam, 0.0): NaN stays
        out[i, 2] = sigma
        out[i, 3] = a
        out[i, 4] = d
        out[i, 5] = b
        qd = accel_psd_m2ps3 * t * abs(t)
        da = p[i, 2] + p[i, 8] + 2.0 * t * p[i, 10] + qd
        dd = p[i, 7] + p[i, 13] + 2.0 * t * p[i, 15] + qd
        db = p[i, 3] + p[i, 9] + 2.0 * t * p[i, 11]
        hd = da - dd
        if root < 1e-12:
            dlam = 0.5 * (da + dd) + math.sqrt(0.25 * (hd * hd) + db * db)
        else:
            dlam = 0.5 * (da + dd) + (0.25 * h * hd + b * db) / root
        g = 0.0
        if sigma > 1e-12:
            g = k * dlam / (2.0 * sigma)
            if not (g > 0.0 or math.isnan(g)):   # np.maximum(g, 0.0): NaN stays, -0.0 becomes +0.0
                g = 0.0
        out[i, 6] = g
    return out


def threat_keys(rel_pos_m: np.ndarray, rel_vel_mps: np.ndarray, reach_m: np.ndarray,
                horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(time to disc contact (N,) s, disc separation now (N,) m) of N contacts; smaller is more threatening.

    rel_pos_m, rel_vel_mps (N, 2): contact minus own ship (NED); reach_m (N,): sum of the two disc
    radii. Under constant velocity the discs touch at the first t >= 0 with |p + v t| = reach:
    0 if they overlap now, +inf if never or after ``horizon_s``.
    """
    p, v, reach = np.asarray(rel_pos_m, float), np.asarray(rel_vel_mps, float), np.asarray(reach_m, float)
    dist = np.hypot(p[:, 0], p[:, 1])
    a = np.einsum("ij,ij->i", v, v)
    b = np.einsum("ij,ij->i", p, v)                       # half the linear coefficient
    c = dist * dist - reach * reach
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((a > 0) & (disc >= 0) & (b < 0), (-b - np.sqrt(np.maximum(disc, 0.0))) / a, np.inf)
    t = np.where(c <= 0, 0.0, t)
    t = np.where(t > horizon_s, np.inf, t)
    return t, dist - reach


@functools.lru_cache(maxsize=8)
def gate_threshold(probability: float, dof: int) -> float:
    """chi2 quantile of the innovation gate (scipy's ppf costs ~100 us; it is called per report)."""
    return float(chi2.ppf(probability, df=dof))


class Tracker:
    """Traffic tracks keyed by report ident; see the module docstring for the rules."""

    def __init__(self, settings: TrackingSettings):
        self.settings = settings
        self._tracks: dict[str, _Track] = {}
        self._counts = dict.fromkeys(TrackerCounters.__slots__, 0)
        self._own_pos_ned_m = np.zeros(2)          # reference for the table cap's threat ranking
        self._own_vel_ned_mps = np.zeros(2)
        self._own_disc_radius_m = 0.0
        self._own_hull_radius_m = 0.0              # 0: no inside-our-hull check
        self._own_t_s: float | None = None

    def set_own(self, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray, disc_radius_m: float,
                hull_radius_m: float = 0.0, t_s: float | None = None) -> None:
        """Own ship (NED position (2,) m, velocity (2,) m/s, disc radius m) for the table cap's ranking;
        with its hull radius (m) and the time of that position (s), reports inside our hull are refused."""
        self._own_pos_ned_m = np.asarray(pos_ned_m, float)[:2].copy()
        self._own_vel_ned_mps = np.asarray(vel_ned_mps, float)[:2].copy()
        self._own_disc_radius_m = float(disc_radius_m)
        self._own_hull_radius_m = float(hull_radius_m)
        self._own_t_s = t_s

    def clear(self) -> None:
        """Drop every track (a new autopilot time base); the counters go on (counted ``cleared``)."""
        self._counts["cleared"] += len(self._tracks)
        self._tracks.clear()

    @property
    def counters(self) -> TrackerCounters:
        return TrackerCounters(**self._counts)

    @property
    def idents(self) -> list[str]:
        return sorted(self._tracks)

    def __len__(self) -> int:
        return len(self._tracks)

    def state(self, ident: str) -> tuple[float, np.ndarray, np.ndarray]:
        """(t_s, x (4,), P (4, 4)) of one track at its last report (copies)."""
        tr = self._tracks[ident]
        return tr.t_s, tr.x.copy(), tr.p.copy()

    # -- measurement model ------------------------------------------------------------------
    def _measurement(self, r: Report) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.settings
        pos_var = (s.default_pos_sigma_m if r.pos_sigma_m is None else r.pos_sigma_m) ** 2
        if r.vel_ned_mps is None:
            return np.asarray(r.pos_ned_m, float), _H_POS, pos_var * _EYE2
        if r.vel_cov_ned_mps2 is not None:
            vel_cov = np.asarray(r.vel_cov_ned_mps2, float)
        else:
            vel_cov = (s.default_vel_sigma_mps if r.vel_sigma_mps is None else r.vel_sigma_mps) ** 2 * _EYE2
        cov = np.zeros((4, 4))
        cov[:2, :2] = pos_var * _EYE2
        cov[2:, 2:] = vel_cov
        z = np.concatenate([np.asarray(r.pos_ned_m, float), np.asarray(r.vel_ned_mps, float)])
        return z, _EYE4, cov

    def _initial(self, r: Report) -> tuple[np.ndarray, np.ndarray]:
        z, h, cov = self._measurement(r)
        x = np.zeros(4)
        p = np.zeros((4, 4))
        x[:2] = z[:2]
        p[:2, :2] = cov[:2, :2]
        if h.shape[0] == 4:
            x[2:] = z[2:]
            p[2:, 2:] = cov[2:, 2:]
        else:
            p[2:, 2:] = self.settings.initial_vel_sigma_mps ** 2 * np.eye(2)
        return x, p

    def _gate_and_update(self, t_s: float, x: np.ndarray, p: np.ndarray, r: Report, *, gate: bool = True
                         ) -> tuple[np.ndarray, np.ndarray] | None:
        """Predict (x, P) from t_s to r.t_s and apply r (:func:`_gate_update`, compiled); None if gated.
        Raises :class:`_NotFinite` where a number of the answer is not finite (:meth:`update` refuses the report)."""
        z, h, cov = self._measurement(r)
        dt = r.t_s - t_s
        threshold = gate_threshold(self.settings.gate_probability, len(z)) if gate else 0.0
        asc = np.ascontiguousarray      # (one compiled signature: the arrays as compile_kernels gives them)
        try:
            out = _gate_update(asc(x, float), asc(p, float), float(dt), process_noise(dt, self.settings.accel_psd_m2ps3),
                               asc(z, float), cov, h, bool(gate), float(threshold))
        except np.linalg.LinAlgError:   # numba's solve refuses non-finite arguments (and a singular matrix)
            raise _NotFinite from None
        if out[21] != 1.0:
            raise _NotFinite
        if gate and out[0] > threshold:
            return None
        return out[1:5], out[5:21].reshape(4, 4)

    def _new_track(self, r: Report) -> _Track:
        x, p = self._initial(r)
        tr = _Track(t_s=r.t_s, x=x, p=p, last=r, history=deque(maxlen=self.settings.history_length))
        tr.history.append(_Snapshot(r, None, None, None))
        return tr

    # -- public -----------------------------------------------------------------------------
    def implausible(self, r: Report) -> str | None:
        """Why no real vessel can have made report r ("inside_hull", "jump"), or None (module docstring)."""
        if self._own_hull_radius_m > 0.0 and self._own_t_s is not None and \
                abs(r.t_s - self._own_t_s) <= OWN_CARRY_MAX_S:
            own = self._own_pos_ned_m + (r.t_s - self._own_t_s) * self._own_vel_ned_mps
            for p in (r.pos_ned_m, r.antenna_ned_m):
                if p is not None and math.hypot(p[0] - own[0], p[1] - own[1]) < self._own_hull_radius_m:
                    return "inside_hull"
        tr = self._tracks.get(r.ident)
        if tr is not None:
            last, default = tr.last, self.settings.default_pos_sigma_m
            sigmas = sum(default if s is None else s for s in (r.pos_sigma_m, last.pos_sigma_m))
            reach = self.settings.max_jump_speed_mps * abs(r.t_s - last.t_s) + 3.0 * sigmas
            if math.hypot(r.pos_ned_m[0] - last.pos_ned_m[0], r.pos_ned_m[1] - last.pos_ned_m[1]) > reach:
                return "jump"
        return None

    def update(self, report: Report) -> bool:
        """Apply one report; True if it now shapes the track (accepted, slotted in, or restarted it). A report whose
        update has a number that is not finite is refused, the track as it was (counted ``not_finite``)."""
        reason = self.implausible(report)
        if reason is not None:
            self._counts[f"implausible_{reason}"] += 1
            return False
        try:
            return self._apply(report)
        except _NotFinite:
            self._counts["not_finite"] += 1
            return False

    def _apply(self, report: Report) -> bool:
        tr = self._tracks.get(report.ident)
        if tr is None:
            if len(self._tracks) >= self.settings.max_tracks and not self._make_room(report):
                self._counts["capped"] += 1
                return False
            self._tracks[report.ident] = self._new_track(report)
            self._counts["accepted"] += 1
            return True
        tol = self.settings.duplicate_tolerance_s
        if any(abs(snap.report.t_s - report.t_s) <= tol for snap in tr.history):
            self._counts["duplicates"] += 1
            return False
        if report.t_s < tr.t_s:
            return self._out_of_order(tr, report)
        result = self._gate_and_update(tr.t_s, tr.x, tr.p, report)
        if result is None:
            return self._gated(tr, report)
        tr.history.append(_Snapshot(report, tr.t_s, tr.x, tr.p))
        tr.t_s, (tr.x, tr.p), tr.last = report.t_s, result, report
        tr.candidate, tr.candidate_count = None, 0
        self._counts["accepted"] += 1
        return True

    def _make_room(self, r: Report) -> bool:
        """Full table, new contact r: evict the least threatening track if r ranks above it (module
        docstring); False if r itself ranks last. O(max_tracks), vectorized."""
        idents = list(self._tracks)
        tracks = [self._tracks[i] for i in idents]
        x = np.array([tr.x for tr in tracks])                                  # (N, 4)
        dt = r.t_s - np.array([tr.t_s for tr in tracks])
        pos = np.vstack([x[:, :2] + dt[:, None] * x[:, 2:], np.asarray(r.pos_ned_m, float)[None, :]])
        vel_r = np.zeros(2) if r.vel_ned_mps is None else np.asarray(r.vel_ned_mps, float)
        vel = np.vstack([x[:, 2:], vel_r[None, :]])
        reach = np.array([tr.last.disc_radius_m for tr in tracks] + [r.disc_radius_m]) + self._own_disc_radius_m
        t_hit, sep = threat_keys(pos - self._own_pos_ned_m, vel - self._own_vel_ned_mps, reach,
                                 self.settings.cap_horizon_s)
        order = np.lexsort((sep, t_hit))            # most threatening first; the newcomer (last) loses ties
        worst = int(order[-1])
        if worst == len(tracks):
            return False
        del self._tracks[idents[worst]]
        self._counts["evicted"] += 1
        return True

    def _out_of_order(self, tr: _Track, r: Report) -> bool:
        later = [i for i, snap in enumerate(tr.history) if snap.report.t_s > r.t_s]
        k = later[0]
        snap = tr.history[k]
        if snap.t_before_s is None or snap.t_before_s > r.t_s:
            self._counts["too_old"] += 1
            return False
        result = self._gate_and_update(snap.t_before_s, snap.x_before, snap.p_before, r)
        if result is None:
            self._counts["gated"] += 1
            return False
        replay = [s.report for s in list(tr.history)[k:]]
        kept = list(tr.history)[:k]
        t_s, (x, p) = r.t_s, result
        new_hist = kept + [_Snapshot(r, snap.t_before_s, snap.x_before, snap.p_before)]
        for rep in replay:  # already accepted once: re-applied without the gate
            new_hist.append(_Snapshot(rep, t_s, x, p))
            x, p = self._gate_and_update(t_s, x, p, rep, gate=False)
            t_s = rep.t_s
        tr.history = deque(new_hist, maxlen=self.settings.history_length)
        tr.t_s, tr.x, tr.p = t_s, x, p
        self._counts["out_of_order"] += 1
        self._counts["accepted"] += 1
        return True

    def _gated(self, tr: _Track, r: Report) -> bool:
        self._counts["gated"] += 1
        cand = tr.candidate
        upd = None if cand is None else self._gate_and_update(cand.t_s, cand.x, cand.p, r)
        if upd is None:
            tr.candidate, tr.candidate_count = self._new_track(r), 1
        else:
            cand.history.append(_Snapshot(r, cand.t_s, cand.x, cand.p))
            cand.t_s, (cand.x, cand.p), cand.last = r.t_s, upd, r
            tr.candidate_count += 1
        if tr.candidate_count < self.settings.reinit_after:
            return False
        self._tracks[r.ident] = tr.candidate
        self._counts["reinitialised"] += 1
        return True

    def obstacles_at(self, t_s: float) -> list[Obstacle]:
        """Every track predicted to t_s (tracks unchanged), disc enlarged by k * sigma_pos; sorted by ident.

        :func:`predicted_position` for all tracks at once (the control loop calls this every cycle:
        per track in Python it cost ~4 us a track, ~0.9 ms at 200 contacts)."""
        if not self._tracks:
            return []
        idents = sorted(self._tracks)
        tracks = [self._tracks[i] for i in idents]
        x = np.array([tr.x for tr in tracks])                      # (N, 4)
        p = np.array([tr.p for tr in tracks]).reshape(-1, 16)      # (N, 16): row-major (4, 4)
        dt = t_s - np.array([tr.t_s for tr in tracks])             # (N,)
        # numpy's array power (a SIMD pow: not libm's, not x*x*x, to the last bit), so it stays numpy's
        qn = self.settings.accel_psd_m2ps3 * np.abs(dt) ** 3 / 3.0
        k = self.settings.disc_sigma_factor
        pos_sigma = _predicted_discs(x, p, dt, qn, float(self.settings.accel_psd_m2ps3), float(k))   # (N, 7)
        sigma, growth = pos_sigma[:, 2].tolist(), pos_sigma[:, 6].tolist()
        # rows by iteration (views, as pos[i] and x[i, 2:] were; a third of the cost at 20 contacts)
        return [Obstacle(ident, pos_i, vel_i, tr.last.disc_radius_m + k * s_i, tr.last.hull_radius_m, s_i, g_i)
                for ident, tr, pos_i, vel_i, s_i, g_i in zip(idents, tracks, pos_sigma[:, :2], x[:, 2:], sigma,
                                                             growth)]

    def last_report_s(self, ident: str) -> float:
        """Source time of the newest report applied to a track (s)."""
        return self._tracks[ident].t_s

    def last_reports_s(self) -> dict[str, float]:
        """{ident: :meth:`last_report_s`} of every track, in ident order (the node's per-cycle account)."""
        tracks = self._tracks
        return {i: tracks[i].t_s for i in sorted(tracks)}

    def expire(self, t_s: float, keep: Collection[str] = ()) -> list[str]:
        """Drop contacts whose last report is older than t_s - expiry_s; returns their idents.

        A contact in ``keep`` (the caller's: inside the COLREGs band) is not dropped for silence until
        ``lost_hold_max_s``: lost mid-encounter, it keeps its last prediction, whose disc keeps growing
        with the uncertainty, until it is reacquired or predicted clear of the band.
        """
        s = self.settings
        gone = sorted(i for i, tr in self._tracks.items() if t_s - tr.t_s > s.expiry_s
                      and (i not in keep or t_s - tr.t_s > s.lost_hold_max_s))
        for ident in gone:
            del self._tracks[ident]
        self._counts["expired"] += len(gone)
        return gone


class SourcePreference:
    """One track per contact when several sources report it (direct NMEA AIS and AIS_VESSEL).

    Reports of one contact carry one ident (``mmsi:N``) whatever their source, so the Tracker never
    holds a ship twice; but the same transmission heard twice would be applied twice, as if it were
    two independent measurements. So the ``preferred`` source (the direct feed, which gets every
    report at once) owns a contact while it has reported it within ``hold_s`` (source clock of the
    tracker); a report from any other source then is a duplicate, dropped and counted. A contact the
    preferred source has not heard (out of its range) is tracked from the others.
    """

    def __init__(self, preferred: str, hold_s: float):
        self.preferred, self.hold_s = preferred, hold_s
        self._last_preferred_s: dict[str, float] = {}
        self._prune_at = 1024                # entries past hold_s are dropped when the dict grows past this
        self.duplicates: dict[str, int] = {}

    def accept(self, ident: str, source: str, t_s: float) -> bool:
        """Should this report of ``ident`` from ``source``, heard at ``t_s``, reach the tracker?"""
        if source == self.preferred:
            self._last_preferred_s[ident] = max(t_s, self._last_preferred_s.get(ident, -math.inf))
            if len(self._last_preferred_s) > self._prune_at:   # bounded under a flood of MMSIs, amortized O(1)
                self._last_preferred_s = {i: t for i, t in self._last_preferred_s.items() if t_s - t <= self.hold_s}
                self._prune_at = max(1024, 2 * len(self._last_preferred_s))
            return True
        if t_s - self._last_preferred_s.get(ident, -math.inf) <= self.hold_s:
            self.duplicates[source] = self.duplicates.get(source, 0) + 1
            return False
        return True
