"""Time-based collision risk: time to disc contact under constant velocity, and the hull's
escape time that sizes the time band of Algorithm 1 (issue 10).

Algorithm 1 switches on distance only; a contact closing at 1 m/s crosses d_CR = 10 m about
10 s before contact, less than our hull needs to get out of its way. The time rule adds: the
COLREGs band is also entered when the discs would touch within ``band_time_s`` if both vessels
held their velocities (own: the present velocity or the desired one, whichever is sooner).

The band time comes from the hull and the controller limits, not from a tuning run:

    a_surge   = tau_max_u / (m - X_udot)                 surge acceleration at full force (m/s^2)
    alpha_yaw = tau_max_r / (I_z - N_rdot)               yaw acceleration at full moment (rad/s^2)
    t_turn    = 2 sqrt((pi/2) / alpha_yaw)               bang-bang 90 deg turn (s)
    t_escape  = t_turn + v_max / a_surge                 turn onto the beam and reach top speed (s)
    band_time = t_escape + risk_lead_s                   [guidance] risk_lead_s: the rule layer's lead

For Cybership II at 2 N / 2 N m: a_surge = 0.078 m/s^2, alpha_yaw = 0.72 rad/s^2, t_turn = 2.9 s,
t_escape = 2.9 + 0.55 / 0.078 = 10.0 s (the pilot in open water measures 10 s from 0.4 m/s north
to 0.52 m/s east). ``risk_lead_s`` = 15 s makes band_time 25 s: a contact from dead astern at 2x
our top speed (1.1 m/s, closing at 0.7 m/s) then enters the band 17.5 m of separation away, where
the collision cone's half-angle still leaves a beam escape (sin a = R / D < v_max / v_contact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.feedback_linearization import ControlSettings
from companion.vessel import Hydrodynamics


@dataclass(frozen=True, slots=True)
class HullEnvelope:
    """What the hull can do, from its mass, added mass and force limits (module docstring)."""

    max_speed_mps: float
    surge_accel_mps2: float
    yaw_accel_radps2: float
    turn_90_s: float
    escape_time_s: float


def hull_envelope(hydro: Hydrodynamics, control: ControlSettings, max_speed_mps: float) -> HullEnvelope:
    """The envelope of one hull under the controller's force limits."""
    a = control.tau_max[0] / (hydro.m_kg - hydro.X_udot_kg)
    alpha = control.tau_max[2] / (hydro.I_z_kgm2 - hydro.N_rdot_kgm2)
    t_turn = 2.0 * math.sqrt((math.pi / 2.0) / alpha)
    return HullEnvelope(max_speed_mps, a, alpha, t_turn, t_turn + max_speed_mps / a)


def time_to_contact_s(own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray, other_pos_ned_m: np.ndarray,
                      other_vel_ned_mps: np.ndarray, radius_m: float) -> float:
    """Time (s) until the centres come within ``radius_m`` at constant velocities.

    0 if they already are; inf if they never do (opening, parallel, or passing wide).
    """
    # plain floats (numpy scalars' arithmetic costs 3x; the same IEEE operations)
    px, py = float(other_pos_ned_m[0]) - float(own_pos_ned_m[0]), float(other_pos_ned_m[1]) - float(own_pos_ned_m[1])
    vx = float(other_vel_ned_mps[0]) - float(own_vel_ned_mps[0])
    vy = float(other_vel_ned_mps[1]) - float(own_vel_ned_mps[1])
    c = px * px + py * py - radius_m * radius_m
    if c <= 0.0:
        return 0.0
    a = vx * vx + vy * vy
    b = px * vx + py * vy
    if a < 1e-12 or b >= 0.0:
        return math.inf
    disc = b * b - a * c
    if disc < 0.0:
        return math.inf
    return (-b - math.sqrt(disc)) / a
