"""What the node did, for the stats JSON written at exit (tools/sitl.py and the benches read it).

Memory stays flat however long the process runs: timings go into fixed-size reservoirs
(:class:`Timing`), and the mode-change log keeps its first ``MODE_CHANGES_KEPT`` entries and
counts the rest; per-hour figures (cycle time, time in each mode, by the autopilot clock's hour)
are kept for the last ``HOURS_KEPT`` hours.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from companion.guidance.supervisor import MODES
from companion.pilot import PilotOutput
from companion.qp import percentile_us

RESERVOIR_SIZE = 4096
MODE_CHANGES_KEPT = 10_000
HOURLY_RESERVOIR_SIZE = 1024
HOURS_KEPT = 48             # per-hour figures of the last this many hours of autopilot time


class Timing:
    """Durations (us) in a uniform reservoir of at most ``size`` samples (Vitter's algorithm R):
    the count, mean and maximum are exact; percentiles are exact up to ``size`` samples and a
    uniform-sample estimate beyond. Seeded, so a run's figures are reproducible."""

    __slots__ = ("size", "n", "total_us", "max_us", "samples", "_rng")

    def __init__(self, size: int = RESERVOIR_SIZE, seed: int = 0):
        self.size, self.n, self.total_us, self.max_us = size, 0, 0.0, 0.0
        self.samples: list[float] = []
        self._rng = random.Random(seed)

    def add(self, us: float) -> None:
        self.n += 1
        self.total_us += us
        if us > self.max_us:
            self.max_us = us
        if len(self.samples) < self.size:
            self.samples.append(us)
        else:
            j = self._rng.randrange(self.n)
            if j < self.size:
                self.samples[j] = us

    def percentile(self, q: float) -> float:
        return percentile_us(self.samples, q)

    def summary(self) -> dict:
        """{"n", "median", "p99", "mean", "max"} (us)."""
        return {"n": self.n, "median": self.percentile(50), "p99": self.percentile(99),
                "mean": self.total_us / self.n if self.n else 0.0, "max": self.max_us}


@dataclass
class NodeStats:
    counters: dict[str, int] = field(default_factory=dict)
    time_in_mode_s: dict[str, float] = field(default_factory=lambda: {m: 0.0 for m in MODES})
    arrival_time_s: float | None = None
    first_control_s: float | None = None
    last_control_s: float | None = None
    max_abs_tau: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    max_abs_force_n: float = 0.0
    max_abs_azimuth_deg: float = 0.0
    max_allocation_residual: float = 0.0
    min_separation_m: float = math.inf
    qp_us: Timing = field(default_factory=lambda: Timing(seed=1))
    alloc_us: Timing = field(default_factory=lambda: Timing(seed=2))
    cycle_us: Timing = field(default_factory=lambda: Timing(seed=3))
    qp_fallbacks: int = 0
    mode_changes: list[tuple[float, str, str]] = field(default_factory=list)
    mode_changes_dropped: int = 0
    cycle_us_hourly: dict[int, Timing] = field(default_factory=dict)
    mode_s_hourly: dict[int, dict[str, float]] = field(default_factory=dict)

    def add_cycle(self, t_s: float, us: float) -> None:
        """One control step's wall time (us) at autopilot time t_s: overall and in its hour."""
        self.cycle_us.add(us)
        h = int(t_s // 3600.0)
        if h not in self.cycle_us_hourly:
            self.cycle_us_hourly[h] = Timing(HOURLY_RESERVOIR_SIZE, seed=100 + h)
            _keep_last(self.cycle_us_hourly)
        self.cycle_us_hourly[h].add(us)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def record_mode_change(self, t_s: float, mode: str, text: str) -> None:
        if len(self.mode_changes) < MODE_CHANGES_KEPT:
            self.mode_changes.append((t_s, mode, text))
        else:
            self.mode_changes_dropped += 1

    def clock_restarted(self) -> None:
        """The autopilot's clock started again (a reboot): the gap counts for no mode."""
        self.last_control_s = None

    def record_step(self, out: PilotOutput, previous_mode: str, t_s: float) -> None:
        """Account one pilot step at autopilot time t_s; the time since the last step goes to ``previous_mode``."""
        if self.last_control_s is not None:
            self.time_in_mode_s[previous_mode] += t_s - self.last_control_s
            h = int(t_s // 3600.0)
            if h not in self.mode_s_hourly:
                self.mode_s_hourly[h] = {m: 0.0 for m in MODES}
                _keep_last(self.mode_s_hourly)
            self.mode_s_hourly[h][previous_mode] += t_s - self.last_control_s
        if self.first_control_s is None:
            self.first_control_s = t_s
        self.last_control_s = t_s
        if out.mode == "arrived" and self.arrival_time_s is None:
            self.arrival_time_s = t_s
        # plain floats: this runs every control cycle, and numpy calls on 3-vectors cost ~1 us each
        self.max_abs_tau = [max(m, abs(x)) for m, x in zip(self.max_abs_tau, out.tau_body.tolist())]
        a = out.allocation
        self.max_abs_force_n = max(self.max_abs_force_n, *map(abs, a.force_n.tolist()))
        self.max_abs_azimuth_deg = max(self.max_abs_azimuth_deg,
                                       *(math.degrees(abs(x)) for x in a.azimuth_rad.tolist()))
        self.max_allocation_residual = max(self.max_allocation_residual, *map(abs, a.residual.tolist()))
        self.alloc_us.add(a.solve_us)
        if out.avoidance is not None:
            self.qp_us.add(out.avoidance.solve_us)
            self.qp_fallbacks += int(out.avoidance.fallback)
        if math.isfinite(out.nearest_separation_m):
            self.min_separation_m = min(self.min_separation_m, out.nearest_separation_m)

    def to_dict(self) -> dict:
        """The JSON-ready part of the stats file that this object holds."""
        return {
            "arrived": self.arrival_time_s is not None, "arrival_time_s": self.arrival_time_s,
            "first_control_s": self.first_control_s, "last_control_s": self.last_control_s,
            "time_in_mode_s": {m: self.time_in_mode_s[m] for m in ("free", "colregs", "emergency")},
            "time_arrived_s": self.time_in_mode_s["arrived"],
            "max_abs_tau": list(self.max_abs_tau), "max_abs_force_n": self.max_abs_force_n,
            "max_abs_azimuth_deg": self.max_abs_azimuth_deg, "max_allocation_residual": self.max_allocation_residual,
            "min_separation_seen_m": self.min_separation_m if math.isfinite(self.min_separation_m) else None,
            # the reservoirs themselves (all samples when fewer than RESERVOIR_SIZE), and exact counts
            "qp_us": [round(x, 2) for x in self.qp_us.samples], "qp_solves": self.qp_us.n,
            "alloc_us": [round(x, 2) for x in self.alloc_us.samples], "alloc_calls": self.alloc_us.n,
            "qp": self.qp_us.summary(), "alloc": self.alloc_us.summary(), "cycle_us": self.cycle_us.summary(),
            "cycle_us_per_hour": {str(h): t.summary() for h, t in sorted(self.cycle_us_hourly.items())},
            "time_in_mode_s_per_hour": {str(h): dict(m) for h, m in sorted(self.mode_s_hourly.items())},
            "qp_fallbacks": self.qp_fallbacks,
            "mode_changes": self.mode_changes, "mode_changes_dropped": self.mode_changes_dropped,
            "counters": dict(sorted(self.counters.items())),
        }


def _keep_last(hourly: dict) -> None:
    """Drop the oldest hours past HOURS_KEPT (a process may run for months)."""
    while len(hourly) > HOURS_KEPT:
        del hourly[min(hourly)]
