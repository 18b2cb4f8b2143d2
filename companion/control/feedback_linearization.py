"""PD feedback linearization (paper eq. 4-5) tracking the via-point reference of eq. 12.

    tau = -R^T b + C(nu) nu + D(nu) nu + M R^T (eta_ref_ddot - K_d e_dot - K_p e - R_dot nu)

with e = eta - eta_ref (heading error wrapped to (-pi, pi]), K_p = omega^2, K_d = 2 zeta omega,
so that without saturation the closed loop is e_ddot + K_d e_dot + K_p e = 0 (eq. 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from companion.config import spec
from companion.vessel import VesselModel, _cd_force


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
    lim = settings.tau_max
    # compiled: the Python version of these few flops cost 5 us a call, as much as an avoidance QP
    out = _pd_fl(model.coeffs, model.M, eta, nu, eta_ref, float(omega_radps), float(settings.zeta),
                 float(lim[0]), float(lim[1]), float(lim[2]),
                 _ZERO3 if eta_ref_dot is None else np.asarray(eta_ref_dot, dtype=float),
                 _ZERO3 if eta_ref_ddot is None else np.asarray(eta_ref_ddot, dtype=float),
                 _ZERO3 if b_ned is None else np.asarray(b_ned, dtype=float))
    return out[:3], out[3:]


_ZERO3 = np.zeros(3)     # never written (writeable: a read-only array would be another compiled signature)


@numba.njit(cache=True)
def _pd_fl(coeffs, M, eta, nu, eta_ref, omega, zeta, lim0, lim1, lim2, eta_ref_dot, eta_ref_ddot,
           b_ned):  # pragma: no cover (compiled)
    """Eq. 4 for :func:`pd_feedback_linearization`: [tau_sat (3), tau_unsat (3)] (6,). A missing eta_ref_dot,
    eta_ref_ddot or b_ned is zeros (x - 0.0 and x + 0.0 are x)."""
    psi = eta[2]
    if math.isinf(psi) or math.isinf(eta[2] - eta_ref[2]):
        raise ValueError("math domain error")    # what math.cos and math.fmod raise there
    kp = omega * omega
    kd = 2.0 * zeta * omega
    u, v, r = nu[0], nu[1], nu[2]
    c, s = math.cos(psi), math.sin(psi)
    e0, e1 = eta[0] - eta_ref[0], eta[1] - eta_ref[1]
    e2 = (eta[2] - eta_ref[2] + math.pi) % (2.0 * math.pi)      # geometry.wrap_pi, (-pi, pi]
    if e2 <= 0.0:
        e2 += 2.0 * math.pi
    e2 -= math.pi
    ed0 = c * u - s * v - eta_ref_dot[0]          # e_dot = R nu - eta_ref_dot
    ed1 = s * u + c * v - eta_ref_dot[1]
    ed2 = r - eta_ref_dot[2]
    # accel_ned = eta_ref_ddot - K_d e_dot - K_p e - R_dot nu, with R_dot nu = r [-s u - c v, c u - s v, 0]
    a0 = -kd * ed0 - kp * e0 - r * (-s * u - c * v) + eta_ref_ddot[0]
    a1 = -kd * ed1 - kp * e1 - r * (c * u - s * v) + eta_ref_ddot[1]
    a2 = -kd * ed2 - kp * e2 + eta_ref_ddot[2]
    cm, sm = math.cos(-psi), math.sin(-psi)
    body = np.empty(3)                             # R' accel
    body[0], body[1], body[2] = cm * a0 - sm * a1, sm * a0 + cm * a1, a2
    d0, d1, d2 = _cd_force(coeffs, u, v, r)
    tau = np.dot(M, body)                          # the BLAS product numpy's M @ body is (same rounding)
    tau[0] += d0
    tau[1] += d1
    tau[2] += d2
    tau[0] -= cm * b_ned[0] - sm * b_ned[1]
    tau[1] -= sm * b_ned[0] + cm * b_ned[1]
    tau[2] -= b_ned[2]
    out = np.empty(6)                              # one array: numba boxes each array it returns (~0.4 us)
    out[0] = min(max(tau[0], -lim0), lim0)
    out[1] = min(max(tau[1], -lim1), lim1)
    out[2] = min(max(tau[2], -lim2), lim2)
    out[3:] = tau
    return out
