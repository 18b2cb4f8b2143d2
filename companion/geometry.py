"""The one planar rotation and the one angle wrap of the project.

Frames: local NED (x north, y east; headings and bearings clockwise from north, rad) and the
body frame (x forward, y starboard). A vector with body components (u, v) has NED components
R(psi) (u, v) with R(psi) = [[cos psi, -sin psi], [sin psi, cos psi]], the upper-left block
of the paper's eq. 2. The same matrix turns an NED vector clockwise (to starboard) by psi.
"""

from __future__ import annotations

import math

import numpy as np


def rotate(x: float, y: float, angle_rad: float) -> tuple[float, float]:
    """R(angle) (x, y): body components to NED at heading angle_rad, or an NED vector turned
    clockwise (to starboard) by angle_rad. Plain floats, for inner loops."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return c * x - s * y, s * x + c * y


def body_to_ned(vec_body: np.ndarray, heading_rad: float) -> np.ndarray:
    """(2,) NED components of the body vector vec_body (2,) [forward, starboard] at heading_rad."""
    # rotate's operations, inline and filled into np.empty: a fifth cheaper than np.array of rotate's tuple (asked
    # once a pilot step and once a vessel a world step)
    x, y = float(vec_body[0]), float(vec_body[1])
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    out = np.empty(2)
    out[0] = c * x - s * y
    out[1] = s * x + c * y
    return out


def ned_to_body(vec_ned: np.ndarray, heading_rad: float) -> np.ndarray:
    """(2,) body components [forward, starboard] of the NED vector vec_ned (2,) at heading_rad: R(psi)' v."""
    return np.array(rotate(float(vec_ned[0]), float(vec_ned[1]), -heading_rad))


def wrap_pi(angle_rad: float) -> float:
    """The angle wrapped to (-pi, pi] (pi stays pi, -pi becomes pi)."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


__all__ = ["body_to_ned", "ned_to_body", "rotate", "wrap_pi"]
