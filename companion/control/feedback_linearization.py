"""PD feedback linearization (paper eq. 4-5) tracking the via-point reference of eq. 12.

    tau = -R^T b + C(nu) nu + D(nu) nu + M R^T (eta_ref_ddot - K_d e_dot - K_p e - R_dot nu)

with e = eta - eta_ref (heading error wrapped to (-pi, pi]), K_p = omega^2, K_d = 2 zeta omega,
so that without saturation the closed loop is e_ddot + K_d e_dot + K_p e = 0 (eq. 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import spec
from companion.geometry import rotate, wrap_pi
from companion.vessel import VesselModel, coriolis_damping_force


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlSettings:
    """Gains and limits of the PD feedback-linearization controller (config section [control])."""

    zeta: float = spec(1.0, lo=0.0, lo_open=True, hi=2.0, doc="damping ratio of eq. 5")
    omega_free_radps: float = spec(4.0, unit="rad/s", lo=0.0, lo_open=True, doc="natural frequency, no obstacle near")
    omega_near_radps: float = spec(0.8, unit="rad/s", lo=0.0, lo_open=True, doc="natural frequency near an obstacle")
    tau_max: tuple[float, float, float] = spec((2.0, 2.0, 2.0), unit="N, N, N m", lo=0.0, lo_open=True)
    heading_hold_radius_m: float = spec(0.02, unit="m", lo=0.0,
                                        doc="via-point this close to the vessel: hold heading, do not chase it")
    via_point_lead_s: float | None = spec(None, unit="s", lo=0.0, lo_open=True,
                                          doc="q_ref = q + lead V; unset: 2 zeta / omega (see via_point_lead_s())")

    def lead_s(self, omega_radps: float) -> float:
        """The via-point lead in use at natural frequency ``omega_radps``."""
        return via_point_lead_s(omega_radps, self.zeta) if self.via_point_lead_s is None else self.via_point_lead_s


def via_point_lead_s(omega_radps: float, zeta: float) -> float:
    """Lead time that makes the via-point loop settle at the chosen velocity V.

    With q_ref = q + T V carried along with the vessel, eq. 5 settles where
    K_d q_dot = K_p T V, i.e. q_dot = (omega T / 2 zeta) V. T = 2 zeta / omega gives q_dot = V;
    the paper's T = h (1 s at omega = 4) would drive the hull at 2 V, faster than the QP approved.
    """
    return 2.0 * zeta / omega_radps


def via_point(eta: np.ndarray, vel_ned_mps: np.ndarray, lead_s: float, heading_hold_radius_m: float) -> np.ndarray:
    """eta_ref of eq. 12, (3,): q + lead * V, heading toward it (held when the via-point is near)."""
    dn, de = lead_s * vel_ned_mps[0], lead_s * vel_ned_mps[1]
    if math.hypot(dn, de) < heading_hold_radius_m:
        heading = eta[2]
    else:
        heading = math.atan2(de, dn)
    return np.array([eta[0] + dn, eta[1] + de, heading])


def pd_feedback_linearization(model: VesselModel, eta: np.ndarray, nu: np.ndarray, eta_ref: np.ndarray,
                              omega_radps: float, settings: ControlSettings,
                              eta_ref_dot: np.ndarray | None = None, eta_ref_ddot: np.ndarray | None = None,
                              b_ned: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Generalized force of eq. 4 in the body frame.

    Returns (tau_sat (3,), tau_unsat (3,)): saturated at +-settings.tau_max, and before saturation.
    """
    kp = omega_radps * omega_radps
    kd = 2.0 * settings.zeta * omega_radps
    psi = float(eta[2])
    u, v, r = float(nu[0]), float(nu[1]), float(nu[2])
    c, s = math.cos(psi), math.sin(psi)
    e0, e1, e2 = float(eta[0] - eta_ref[0]), float(eta[1] - eta_ref[1]), wrap_pi(float(eta[2] - eta_ref[2]))
    ed0, ed1 = rotate(u, v, psi)                  # e_dot = R nu (- eta_ref_dot)
    ed2 = r
    if eta_ref_dot is not None:
        ed0, ed1, ed2 = ed0 - eta_ref_dot[0], ed1 - eta_ref_dot[1], ed2 - eta_ref_dot[2]
    # accel_ned = eta_ref_ddot - K_d e_dot - K_p e - R_dot nu, with R_dot nu = r [-s u - c v, c u - s v, 0]
    a0 = -kd * ed0 - kp * e0 - r * (-s * u - c * v)
    a1 = -kd * ed1 - kp * e1 - r * (c * u - s * v)
    a2 = -kd * ed2 - kp * e2
    if eta_ref_ddot is not None:
        a0, a1, a2 = a0 + eta_ref_ddot[0], a1 + eta_ref_ddot[1], a2 + eta_ref_ddot[2]
    body = np.array([*rotate(a0, a1, -psi), a2])  # R' accel
    tau = model.M @ body + coriolis_damping_force(model, nu)
    if b_ned is not None:
        tau = tau - np.array([*rotate(float(b_ned[0]), float(b_ned[1]), -psi), float(b_ned[2])])
    lim = settings.tau_max
    t0, t1, t2 = tau.tolist()    # plain floats for the clipping (numpy scalars cost 3x)
    return np.array([min(max(t0, -lim[0]), lim[0]), min(max(t1, -lim[1]), lim[1]),
                     min(max(t2, -lim[2]), lim[2])]), tau
