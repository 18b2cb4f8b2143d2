"""Algorithm 1's supervisor: the band of the distance to the nearest obstacle picks the mode.

    d > d_CR            free navigation (go to target, omega = omega_free)
    sigma < d <= d_CR   COLREGs band (rule layer + QP with the larger margin, omega = omega_near)
    d <= sigma          emergency QP (eq. 11 with the small margin, omega = omega_near)

d is the disc separation Delta (eq. 8) to the nearest obstacle. A band is left only once d has
passed its threshold by ``hysteresis_m``, so the mode does not chatter on a boundary.

``trigger = "risk"`` (issue 10) adds a time rule to the COLREGs band: it is also entered when
the time to disc contact under constant velocity (companion.guidance.risk) is at most the band
time t_band = t_escape + risk_lead_s, derived from the hull, and left once it exceeds
``1 + TIME_HYSTERESIS`` times that. The distance rule stays for slow and static obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from companion.config import spec
from companion.qp import Backend

Mode = Literal["free", "colregs", "emergency", "arrived"]
Method = Literal["paper", "velocity_obstacle"]
Trigger = Literal["distance", "risk"]
TIME_HYSTERESIS = 0.2
MODES: tuple[Mode, ...] = ("free", "colregs", "emergency", "arrived")


@dataclass(frozen=True, slots=True, kw_only=True)
class GuidanceSettings:
    """Thresholds and horizon of Algorithm 1 and eq. 9-11 (config section [guidance])."""

    h_s: float = spec(6.0, unit="s", lo=0.0, lo_open=True, hi=60.0,
                      doc="horizon of the first-order constraint (eq. 9)")
    d_cr_m: float = spec(10.0, unit="m", lo=0.0, lo_open=True, doc="COLREGs band: sigma < d <= d_CR")
    sigma_m: float = spec(1.5, unit="m", lo=0.0, doc="emergency band: d <= sigma")
    hysteresis_m: float = spec(0.5, unit="m", lo=0.0)
    margin_colregs_m: float = spec(1.0, unit="m", lo=0.0, doc="separation kept by the QP in the COLREGs band")
    margin_emergency_m: float = spec(0.3, unit="m", lo=0.0, doc="separation kept by the QP in the emergency band")
    arrival_radius_m: float = spec(0.5, unit="m", lo=0.0, lo_open=True, doc="epsilon of Algorithm 1")
    # hi = 50 m/s (~100 kn) is a plausibility bound only: a real boat (SITL's motorboat) runs at a few m/s
    cruise_speed_mps: float = spec(0.4, unit="m/s", lo=0.0, lo_open=True, hi=50.0, doc="|U| cap")
    max_speed_mps: float = spec(0.55, unit="m/s", lo=0.0, lo_open=True, hi=50.0,
                                doc="|V| cap: what the hull can reach (Cybership II: ~0.58 m/s at 2 N)")
    slowdown_time_s: float = spec(5.0, unit="s", lo=0.0, lo_open=True,
                                  doc="|U| = min(cruise, distance to target / slowdown_time)")
    sensing_range_m: float = spec(60.0, unit="m", lo=0.0, lo_open=True, doc="obstacles beyond are ignored")
    qp_backend: Backend = "planar"
    form: Literal["decentralized", "centralized"] = "decentralized"
    method: Method = spec("velocity_obstacle", doc="avoidance constraint: paper (eq. 9-11, radial) | "
                          "velocity_obstacle (collision-cone edge, side by the rules)")
    trigger: Trigger = spec("risk", doc="bands of Algorithm 1: distance (paper) | risk (distance or time to contact)")
    risk_lead_s: float = spec(15.0, unit="s", lo=0.0, hi=120.0,
                              doc="band time = hull escape time + this (companion.guidance.risk)")
    # session 14's two fixes, opt-in until a 10^4 proof runs on them (README: issue 10)
    max_cpa_apart_later: bool = spec(False, doc="with every velocity overlapping, the max-CPA tie goes to the velocity "
                                     "apart again over the horizon's second half (Rule 2(b)), not the nearest U'")
    escape_out_of_path: bool = spec(False, doc="a clear look-ahead escape must end out of the faster contacts' path "
                                    "(Rule 17(b)): stopped where its track ends, clear of each for two band times more")

    escape_keeps_side: bool = spec(
        True, doc="where a held look-ahead escape ends out of a faster contact's path and the way to the target leads "
        "across its track, it keeps to its side while a candidate there is clear (Rules 15, 17(b), 8(a); session 21)")
    max_cpa_weighs_all: bool = spec(
        True, doc="the max-CPA fallback weighs every contact, not only those whose cone bites U', and a tie in the "
        "worst separation goes to the next worst before the nearest U' (Rule 2(b); session 21)")
    relax_uncertainty_margin: bool = spec(
        True, doc="where no velocity keeps every track's enlarged disc (R + k sigma) clear, the max-CPA fallback weighs "
        "each track's own disc R at its mean position (Rule 2(b); session 21)")

    def __post_init__(self) -> None:
        if not self.d_cr_m > self.sigma_m:
            raise ValueError(f"guidance: d_cr_m ({self.d_cr_m}) must exceed sigma_m ({self.sigma_m})")
        if self.max_speed_mps < self.cruise_speed_mps:
            raise ValueError("guidance: max_speed_mps must be >= cruise_speed_mps")


def desired_velocity(pos_ned_m: np.ndarray, target_ned_m: np.ndarray, cruise_speed_mps: float,
                     slowdown_time_s: float) -> np.ndarray:
    """U (2,): toward the target, capped at the cruise speed, slowing linearly inside the last stretch.

    The paper's U = q_targ - q is unbounded (5 m/s at 5 m away); the hull reaches ~0.58 m/s, and
    the QP's guarantee is only as good as the hull's ability to follow V, so U is capped.
    """
    dn, de = target_ned_m[0] - pos_ned_m[0], target_ned_m[1] - pos_ned_m[1]
    dist = math.hypot(dn, de)
    if dist < 1e-9:
        return np.zeros(2)
    speed = min(cruise_speed_mps, dist / slowdown_time_s)
    return np.array([dn / dist * speed, de / dist * speed])


def select_mode(settings: GuidanceSettings, previous: Mode, nearest_separation_m: float,
                distance_to_target_m: float, time_to_contact_s: float = math.inf,
                band_time_s: float = 0.0) -> Mode:
    """Algorithm 1 step 2.4-2.6 with hysteresis; ``arrived`` is final.

    ``time_to_contact_s``: the least time to disc contact over the contacts (trigger "risk"
    only); ``band_time_s``: the time band's edge (companion.guidance.risk)."""
    if previous == "arrived" or distance_to_target_m < settings.arrival_radius_m:
        return "arrived"
    d, hy = nearest_separation_m, settings.hysteresis_m
    if d <= settings.sigma_m or (previous == "emergency" and d <= settings.sigma_m + hy):
        return "emergency"
    if d <= settings.d_cr_m or (previous in ("colregs", "emergency") and d <= settings.d_cr_m + hy):
        return "colregs"
    if settings.trigger == "risk" and (time_to_contact_s <= band_time_s or (
            previous in ("colregs", "emergency") and time_to_contact_s <= band_time_s * (1.0 + TIME_HYSTERESIS))):
        return "colregs"
    return "free"
