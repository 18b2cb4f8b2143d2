"""Noisy AIS-like perception for the in-process runner (tools.run_scenario.run(perception=...)).

Every vessel broadcasts a report of itself at random intervals (uniform in ``interval_s``, or a
fixed period when both bounds are equal): its true position plus Gaussian noise (``pos_sigma_m``
per axis), its course and speed over ground plus noise (``cog_sigma_deg``, ``sog_sigma_mps``).
Each receiver loses each report independently with ``loss_probability``; the others arrive
``latency_s`` late, stamped with the true time they were taken. Each receiver sees the others
only through its own :class:`companion.tracking.Tracker`, fed with the reports as they arrive
and asked for its tracks at the control time. Deterministic for a given seed and call order.

Reports are taken on the runner's clock: a report due between two control steps is taken at
the next one, so its noise is about the state at its own timestamp.

``warmup_s`` > 0: the ships were heard before the run began, as real traffic is heard from
kilometres off. At the first step each ship's reports of the last ``warmup_s`` (same intervals,
noise, loss and latency) are taken along its start velocity held backwards, the only past a run
without earlier truth has; with 0 the first report comes within one interval after the start, so a
contact placed near starts untracked (what the oracle calls perception-limited is then mostly that).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from companion.obstacle import Obstacle, disc_separation_m
from companion.tracking import Report, Tracker, TrackingSettings, cog_sog_velocity

# Least 1-sigma noise declared to the tracker, so a noise-free report does not make its filter singular.
MIN_POS_SIGMA_M = 0.05
MIN_COG_SIGMA_RAD = math.radians(0.5)
MIN_SOG_SIGMA_MPS = 0.01
TIME_TOL_S = 1e-9


@dataclass(frozen=True, slots=True, kw_only=True)
class PerceptionSettings:
    """The AIS link: report interval (s, uniform [lo, hi]), noise (1 sigma), loss, latency."""

    interval_s: tuple[float, float] = (2.0, 10.0)
    pos_sigma_m: float = 0.0
    cog_sigma_deg: float = 0.0
    sog_sigma_mps: float = 0.0
    loss_probability: float = 0.0
    latency_s: float = 0.0
    seed: int = 0
    warmup_s: float = 0.0   # reports heard before the run's start (see NoisyAis); 0: the first at t = 0

    def __post_init__(self) -> None:
        lo, hi = self.interval_s
        if not 0.0 < lo <= hi:
            raise ValueError(f"interval_s must be 0 < lo <= hi, got {self.interval_s}")
        if min(self.pos_sigma_m, self.cog_sigma_deg, self.sog_sigma_mps, self.latency_s, self.warmup_s) < 0.0:
            raise ValueError("noise sigmas, latency_s and warmup_s must be >= 0")
        if not 0.0 <= self.loss_probability < 1.0:
            raise ValueError(f"loss_probability must be in [0, 1), got {self.loss_probability}")


def campaign_noise(seed: int = 0, warmup_s: float = 0.0) -> PerceptionSettings:
    """The campaign's --noise: 2 m position, 3 deg course, 0.05 m/s speed, 20 % loss, 1 s latency, 2-10 s
    intervals; ``warmup_s`` of reports before the start (--ais-warmup)."""
    return PerceptionSettings(pos_sigma_m=2.0, cog_sigma_deg=3.0, sog_sigma_mps=0.05, loss_probability=0.2,
                              latency_s=1.0, seed=seed, warmup_s=warmup_s)


@dataclass(frozen=True, slots=True)
class PerceptionCounters:
    """Per run: reports sent (one per receiver of a broadcast), of them lost, delivered to a tracker."""

    sent: int = 0
    lost: int = 0
    delivered: int = 0


class NoisyAis:
    """AIS broadcast, per-receiver loss and latency, one Tracker per receiver."""

    def __init__(self, settings: PerceptionSettings, tracking: TrackingSettings, hold_band_m: float | None = None):
        """``hold_band_m``: a silent contact within this disc separation of the receiver is held up to
        tracking.lost_hold_max_s instead of dropped at expiry_s, as the node does (companion.node.loop:
        d_CR + hysteresis); None drops every silent contact at expiry_s."""
        self.settings = settings
        self.tracking = tracking
        self.hold_band_m = hold_band_m
        self._rng = np.random.default_rng(settings.seed)
        self._next_tx: dict[str, float] = {}
        self._queue: dict[str, list[tuple[float, Report]]] = defaultdict(list)   # receiver -> (deliver_at, report)
        self._trackers: dict[str, Tracker] = {}
        self._t_done = -math.inf
        self._counts = {"sent": 0, "lost": 0, "delivered": 0}
        self.reports: list[tuple[str, float, Report]] = []   # (receiver, delivered at, report) if keep_reports
        self.keep_reports = False

    @property
    def counters(self) -> PerceptionCounters:
        return PerceptionCounters(**self._counts)

    def tracker(self, own: str) -> Tracker:
        if own not in self._trackers:
            self._trackers[own] = Tracker(self.tracking)
        return self._trackers[own]

    def _interval(self) -> float:
        lo, hi = self.settings.interval_s
        return lo if lo == hi else float(self._rng.uniform(lo, hi))

    def _broadcast(self, world) -> None:
        """Take every report due by world.t_s (once per time) and queue it for every other vessel."""
        t = world.t_s
        if t <= self._t_done:
            return
        self._t_done = t
        s = self.settings
        for ship in world.ships:
            if ship.name not in self._next_tx:   # first report at a random phase within one interval
                self._next_tx[ship.name] = t - s.warmup_s + float(self._rng.uniform(0.0, self._interval()))
                while self._next_tx[ship.name] < t - TIME_TOL_S:
                    at = self._next_tx[ship.name]
                    self._send(world, ship, self._report(ship, at, back_s=t - at))
                    self._next_tx[ship.name] += self._interval()
            if self._next_tx[ship.name] > t + TIME_TOL_S:
                continue
            while self._next_tx[ship.name] <= t + TIME_TOL_S:
                self._next_tx[ship.name] += self._interval()
            self._send(world, ship, self._report(ship, t))

    def _send(self, world, ship, report: Report) -> None:
        """Queue ``report`` of ``ship`` for every controlled vessel but itself, each losing it with the loss rate."""
        s = self.settings
        for rx in world.ships:
            if rx.name == ship.name or not rx.controlled:   # traffic has no receiver
                continue
            self._counts["sent"] += 1
            if s.loss_probability > 0.0 and self._rng.random() < s.loss_probability:
                self._counts["lost"] += 1
                continue
            self._queue[rx.name].append((report.t_s + s.latency_s, report))

    def _noise(self, sigma: float, n: int) -> np.ndarray:
        """(n,) Gaussian draws of 1-sigma sigma; zeros, drawing nothing, when sigma is 0."""
        return self._rng.normal(0.0, sigma, n) if sigma > 0.0 else np.zeros(n)

    def _report(self, ship, t_s: float, back_s: float = 0.0) -> Report:
        """The report of ``ship`` taken at t_s; ``back_s`` > 0 (a warm-up report before the start): where it
        was that long before its state now, had it held its velocity (the run has no earlier truth)."""
        s = self.settings
        vel = ship.vel_ned_mps
        pos = ship.eta[:2] - back_s * vel + self._noise(s.pos_sigma_m, 2)
        cog = math.atan2(vel[1], vel[0]) + float(self._noise(math.radians(s.cog_sigma_deg), 1)[0])
        sog = max(0.0, math.hypot(vel[0], vel[1]) + float(self._noise(s.sog_sigma_mps, 1)[0]))
        cog_sigma = max(math.radians(s.cog_sigma_deg), MIN_COG_SIGMA_RAD)
        vel_ned, vel_cov = cog_sog_velocity(cog, sog, cog_sigma, max(s.sog_sigma_mps, MIN_SOG_SIGMA_MPS))
        return Report(ident=ship.name, t_s=t_s, pos_ned_m=np.asarray(pos, float), vel_ned_mps=vel_ned,
                      disc_radius_m=ship.disc_radius_m, hull_radius_m=ship.hull_radius_m,
                      pos_sigma_m=max(s.pos_sigma_m, MIN_POS_SIGMA_M), vel_cov_ned_mps2=vel_cov)

    def obstacles(self, world, own: str, t_s: float) -> list[Obstacle]:
        """What ``own`` knows of the others at t_s: its tracks after every report delivered by then."""
        self._broadcast(world)
        tracker = self.tracker(own)
        queue = self._queue[own]
        due = sorted((item for item in queue if item[0] <= t_s + TIME_TOL_S), key=lambda it: (it[0], it[1].ident))
        if due:
            self._queue[own] = [item for item in queue if item[0] > t_s + TIME_TOL_S]
            for at, report in due:
                tracker.update(report)
                self._counts["delivered"] += 1
                if self.keep_reports:
                    self.reports.append((own, t_s, report))
        if self.hold_band_m is None:
            tracker.expire(t_s)
            return tracker.obstacles_at(t_s)
        obs = tracker.obstacles_at(t_s)
        ship = next(sh for sh in world.ships if sh.name == own)
        keep = {ob.ident for ob in obs if disc_separation_m(ship.eta[:2], ship.disc_radius_m, ob.pos_ned_m,
                                                             ob.disc_radius_m) <= self.hold_band_m}
        gone = set(tracker.expire(t_s, keep=keep))
        return [ob for ob in obs if ob.ident not in gone] if gone else obs
