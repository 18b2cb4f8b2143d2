"""What the guidance knows of one other vessel or static obstacle at the control time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.records import fast_init


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class Obstacle:
    """One obstacle in local NED.

    pos_ned_m (2,) and vel_ned_mps (2,) are predicted to the control time; disc_radius_m is
    R_j (hull radius plus safety margin, enlarged by the track's position uncertainty);
    hull_radius_m is r_j. disc_growth_mps: how fast disc_radius_m grows with the track's
    uncertainty until its next report (m/s, >= 0; 0 for a known position). ``ident`` is stable across cycles (e.g. ``"mmsi:235012345"``,
    ``"sysid:2"`` or a scenario vessel name).
    """

    ident: str
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    disc_radius_m: float
    hull_radius_m: float
    pos_sigma_m: float = 0.0
    disc_growth_mps: float = 0.0

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vel_ned_mps[0], self.vel_ned_mps[1])

    @property
    def course_rad(self) -> float:
        """Course over ground, clockwise from north."""
        return math.atan2(self.vel_ned_mps[1], self.vel_ned_mps[0])


def disc_separation_m(pos_a_ned_m: np.ndarray, radius_a_m: float, pos_b_ned_m: np.ndarray, radius_b_m: float) -> float:
    """Delta_ij = ||q_i - q_j|| - (R_i + R_j) (paper eq. 8)."""
    return math.hypot(pos_a_ned_m[0] - pos_b_ned_m[0], pos_a_ned_m[1] - pos_b_ned_m[1]) - (radius_a_m + radius_b_m)
